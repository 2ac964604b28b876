//! Run configuration: serde + TOML, validated with errors that name the key and what is allowed.
//!
//! Every section has defaults equal to `configs/paper.toml` (the embedded default config), so a
//! file only needs the keys it changes. Unknown keys are errors; the bounds of every value are
//! in `bounds.rs`.

mod bounds;
mod legacy;
mod scenario;

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::algo::Algorithm;
use crate::algo::coma::ComaConfig;
use crate::algo::critic_state::CriticState;
use crate::algo::maddpg::MaddpgConfig;
use crate::algo::masac::MasacConfig;
use crate::algo::ppo::PpoConfig;
use crate::algo::qmix::QmixConfig;
use crate::algo::vdn::VdnConfig;
use crate::env::{EnvParams, Layout};
use crate::replay::StepLimit;

pub use self::legacy::LEGACY_VALUES;
pub use self::scenario::{
    Arena, Collision, Comm, Dynamics, FixedLayout, ObstacleCfg, Reward, Scenario, Sensing, TaskCfg,
};

/// Speed of light, m/s.
const SPEED_OF_LIGHT: f64 = 299_792_458.0;

/// The paper's setting, embedded in the binary: the default when no `--config` is given.
pub const PAPER_TOML: &str = include_str!("../../configs/paper.toml");

/// One `KEY=VALUE` override (`--set`, a sweep's grid point): a dotted config key and a TOML
/// value.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting {
    /// Dotted key, e.g. `masac.tau`, `train.envs` or `algorithm`.
    pub key: String,
    /// The value.
    pub value: toml::Value,
}

impl Setting {
    /// The setting of `key` to the TOML value written `text` (`0.005`, `true`, `"fixed"`,
    /// `[1, 2]`); a bare word that is no TOML value, such as `vdn` or `rollout`, is a string.
    pub fn new(key: &str, text: &str) -> Self {
        let value = toml::from_str::<toml::Table>(&format!("v = {text}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(text.to_string()));
        Self { key: key.to_string(), value }
    }
}

impl std::str::FromStr for Setting {
    type Err = String;

    /// Parses `KEY=VALUE`.
    fn from_str(text: &str) -> Result<Self, String> {
        match text.split_once('=') {
            Some((key, value)) if !key.trim().is_empty() => Ok(Self::new(key.trim(), value.trim())),
            _ => Err(format!("`{text}` is not KEY=VALUE (for example masac.tau=0.005)")),
        }
    }
}

/// A whole run configuration (one TOML file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// The algorithm `train` runs: `masac` (the paper's), `maddpg`, `coma`, `vdn`, `mappo` or
    /// `ippo` or `qmix`.
    pub algorithm: Algorithm,
    /// Counts of UAVs, tasks and obstacles, episode length, layout mode.
    pub scenario: Scenario,
    /// The arena and flight altitude.
    pub arena: Arena,
    /// Point-mass dynamics of the 5 actions.
    pub dynamics: Dynamics,
    /// What a UAV senses.
    pub sensing: Sensing,
    /// Task points.
    pub task: TaskCfg,
    /// Obstacles and their safety buffer.
    pub obstacle: ObstacleCfg,
    /// UAV-UAV safety and crash distances.
    pub collision: Collision,
    /// Friis free-space link to the base station (eqs. 3-7).
    pub comm: Comm,
    /// Reward weights (eq. 8).
    pub reward: Reward,
    /// The scene used when `scenario.layout = "fixed"`.
    pub fixed_layout: FixedLayout,
    /// The training loop (Algorithm 1).
    pub train: Train,
    /// MA-SAC hyper-parameters (paper section 4.3, Table 2).
    pub masac: MasacConfig,
    /// MADDPG hyper-parameters (baseline).
    pub maddpg: MaddpgConfig,
    /// COMA hyper-parameters (baseline).
    pub coma: ComaConfig,
    /// VDN hyper-parameters (baseline).
    pub vdn: VdnConfig,
    /// MAPPO and IPPO hyper-parameters (baselines).
    pub ppo: PpoConfig,
    /// QMIX's mixer (baseline; its other settings are VDN's).
    pub qmix: QmixConfig,
    /// A curriculum over team size (none by default).
    pub curriculum: Curriculum,
}

/// A curriculum over team size: `train` first trains the scenario with fewer UAVs, stage by
/// stage, each stage starting from the last one's attention actor (and attention critics, with
/// `masac.critic = "attention"`; `--init-from`), then the scenario itself. A stage has its
/// tasks and obstacles in the scenario's proportions and an arena of the scenario's density
/// ([`Config::curriculum_stage`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Curriculum {
    /// Team sizes trained before the scenario's own, smallest first; empty (the default): no
    /// curriculum.
    pub uavs: Vec<usize>,
    /// A stage ends at its first log row (after any imitation) whose training completion rate
    /// (its greedy test completion with `train.stop_test_episodes`) reaches this value...
    pub advance_at: f64,
    /// ...or after this many episodes.
    pub stage_episodes: usize,
}

impl Default for Curriculum {
    fn default() -> Self {
        Self { uavs: Vec::new(), advance_at: 0.9, stage_episodes: 10_000 }
    }
}

/// The lockstep training loop (paper Algorithm 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Train {
    /// Finished episodes over all environments (the paper: 50,000).
    pub episodes: usize,
    /// Environments stepping in lockstep.
    pub envs: usize,
    /// Transitions per gradient update (the paper: not given).
    pub batch_size: usize,
    /// Updates start once the buffer holds this many transitions (Algorithm 1, line 11).
    pub warmup_transitions: usize,
    /// Gradient updates per lockstep step (of `envs` transitions).
    pub updates_per_step: usize,
    /// Replay capacity in transitions (Table 2: 1,000,000).
    pub buffer_capacity: usize,
    /// Episodes per row of the training log (the paper averages per 1,000).
    pub log_every_episodes: usize,
    /// Episodes between two checkpoints (one is also written at the end).
    pub checkpoint_every_episodes: usize,
    /// The global state of the centralized critics (MA-SAC, MADDPG, COMA): `observations`
    /// (every UAV's observation concatenated, the paper's) or `entities` (each entity once,
    /// see [`crate::algo::critic_state`]).
    pub critic_state: CriticState,
    /// Parameter sharing: one actor (and one critic, or one Q network) shared by all UAVs,
    /// with a one-hot UAV id in its input, instead of one network per UAV (every algorithm;
    /// COMA's critic is shared either way).
    pub share_params: bool,
    /// Episodes at the start during which MA-SAC's actors imitate the oracle (DAgger): the
    /// oracle labels every observation and acts for a share of the UAVs that falls from 1 to
    /// 0 over these episodes, the actors learn its actions by cross-entropy and the critics
    /// learn as usual; 0 (the default) imitates nothing.
    pub imitation_episodes: usize,
    /// Episodes after `imitation_episodes` during which MA-SAC's actors keep a decaying pull
    /// toward the oracle: the oracle labels every observation but no longer acts, and the
    /// actors minimize eq. 13 plus `imitation_anchor_weight` times the cross-entropy of its
    /// labels, the weight falling linearly to 0 over these episodes; 0 (the default): the
    /// actors go on by eq. 13 alone at once.
    pub imitation_anchor_episodes: usize,
    /// The cross-entropy's weight at the start of `imitation_anchor_episodes`, on the scale of
    /// the critics' values (eq. 13's gradient per action is a value difference, the
    /// cross-entropy's at most 1).
    pub imitation_anchor_weight: f64,
    /// Ends the training at its first log row (after any imitation) whose training completion
    /// rate reaches this value, before `--episodes`; 0 (the default) trains to the end. A
    /// curriculum's stages end this way at `curriculum.advance_at`.
    pub stop_at_completion: f64,
    /// When more than 0, `stop_at_completion` judges the greedy policy's completion on this many
    /// held-out test episodes (the first of those `eval` scores), evaluated at every log row
    /// after any imitation, instead of the training episodes' completion (sampled actions); so
    /// a curriculum stage advances on its test completion, as VACL's curriculum does. 0 (the
    /// default): the training completion.
    pub stop_test_episodes: usize,
    /// Ends the training once its training time (over every part of a resumed run) reaches
    /// this many seconds, before `--episodes`: the run ends as at its last episode (the final
    /// checkpoint, the test evaluation). Checked at every lockstep step (one past it reads the
    /// episode statistics back at once), so the training ends at the first step at or past it.
    /// 0 (the default): no limit. A wall-clock budget: where it ends depends on the machine and
    /// its load.
    pub max_seconds: f64,
    /// What every learner sees at the step limit: `bootstrap` (a truncation, the value past
    /// it bootstrapped; the default) or `terminal` (as EPyMARL stores it on Gymnasium
    /// environments).
    pub step_limit: StepLimit,
    /// Whether the periodic checkpoints are exact too (the loop's whole state beside the
    /// learner's: the replay ring, the environments, the random streams), so that a run killed
    /// without warning resumes exactly from the last one; false (the default) keeps them light
    /// (the learner only). A stop by signal always writes an exact one. See `docs/cli.md`.
    pub exact_checkpoints: bool,
    /// Whether the run folder also holds TensorBoard's event file of the training log (every
    /// `metrics.csv` column as a scalar, steps = episodes; `tensorboard --logdir runs`).
    pub tensorboard: bool,
}

impl Default for Train {
    fn default() -> Self {
        Self {
            episodes: 50_000,
            envs: 64,
            batch_size: 128,
            warmup_transitions: 10_000,
            updates_per_step: 6,
            buffer_capacity: 1_000_000,
            log_every_episodes: 1000,
            checkpoint_every_episodes: 10_000,
            critic_state: CriticState::Observations,
            share_params: false,
            imitation_episodes: 0,
            imitation_anchor_episodes: 0,
            imitation_anchor_weight: 10.0,
            stop_at_completion: 0.0,
            stop_test_episodes: 0,
            max_seconds: 0.0,
            step_limit: StepLimit::Bootstrap,
            exact_checkpoints: false,
            tensorboard: true,
        }
    }
}

/// How a replay learner draws from its buffer ([`Config::replay_pace`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReplayPace {
    /// Transitions per gradient update.
    pub batch_size: usize,
    /// Gradient updates per lockstep step.
    pub updates_per_step: usize,
    /// Replay capacity in transitions.
    pub buffer_capacity: usize,
    /// The config key `batch_size` comes from (for messages).
    pub batch_key: &'static str,
    /// The config key `buffer_capacity` comes from (for messages).
    pub capacity_key: &'static str,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Masac,
            scenario: Scenario::default(),
            arena: Arena::default(),
            dynamics: Dynamics::default(),
            sensing: Sensing::default(),
            task: TaskCfg::default(),
            obstacle: ObstacleCfg::default(),
            collision: Collision::default(),
            comm: Comm::default(),
            reward: Reward::default(),
            fixed_layout: FixedLayout::default(),
            train: Train::default(),
            masac: MasacConfig::default(),
            maddpg: MaddpgConfig::default(),
            coma: ComaConfig::default(),
            vdn: VdnConfig::default(),
            ppo: PpoConfig::default(),
            qmix: QmixConfig::default(),
            curriculum: Curriculum::default(),
        }
    }
}

impl Config {
    /// Parses and validates a TOML text; `origin` names it in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        let cfg: Config = toml::from_str(text).with_context(|| format!("cannot parse config {origin}"))?;
        cfg.validate().with_context(|| format!("invalid config {origin}"))?;
        Ok(cfg)
    }

    /// Parses and validates the config that a run wrote (its `config.toml`, a whole config):
    /// a key of [`LEGACY_VALUES`] that the text lacks predates the run's writing, and takes the
    /// value that reproduces what the run did, not today's default (with a note on stderr).
    pub fn from_run_toml(text: &str, origin: &str) -> Result<Self> {
        let mut doc: toml::Table = toml::from_str(text).with_context(|| format!("cannot parse config {origin}"))?;
        legacy::fill_legacy_values(&mut doc, origin);
        let cfg: Config =
            toml::Value::Table(doc).try_into().with_context(|| format!("cannot parse config {origin}"))?;
        cfg.validate().with_context(|| format!("invalid config {origin}"))?;
        Ok(cfg)
    }

    /// The dotted keys whose values differ between this config and `other`, each as
    /// `key = this (other)`.
    pub fn differences(&self, other: &Config) -> Vec<String> {
        fn flat(prefix: &str, v: &toml::Value, out: &mut std::collections::BTreeMap<String, String>) {
            match v {
                toml::Value::Table(t) => {
                    for (k, v) in t {
                        flat(&if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") }, v, out);
                    }
                }
                // Most keys are f32: shown as f32, 0.8 reads 0.8 rather than 0.800000011920929.
                toml::Value::Float(f) => {
                    out.insert(prefix.to_string(), (*f as f32).to_string());
                }
                other => {
                    out.insert(prefix.to_string(), other.to_string());
                }
            }
        }
        let [mut a, mut b] = [Default::default(), Default::default()];
        flat("", &toml::Value::try_from(self).expect("a config always serializes"), &mut a);
        flat("", &toml::Value::try_from(other).expect("a config always serializes"), &mut b);
        let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
        let none = "(none)".to_string();
        keys.into_iter()
            .filter(|k| a.get(*k) != b.get(*k))
            .map(|k| format!("{k} = {} ({})", a.get(k).unwrap_or(&none), b.get(k).unwrap_or(&none)))
            .collect()
    }

    /// [`Config::from_run_toml`] of a run's `config.toml` file.
    pub fn from_run_file(path: &Path) -> Result<Self> {
        Self::parse_file(path, Self::from_run_toml)
    }

    /// Reads, parses and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self> {
        Self::parse_file(path, Self::from_toml_str)
    }

    /// `parse` of the text of `path`, named by its path; an unreadable file is an error naming it.
    fn parse_file(path: &Path, parse: fn(&str, &str) -> Result<Self>) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read config file {}", path.display()))?;
        parse(&text, &path.display().to_string())
    }

    /// The embedded paper config.
    pub fn paper() -> Self {
        Self::from_toml_str(PAPER_TOML, "configs/paper.toml (embedded)")
            .expect("the embedded paper config is valid (tested)")
    }

    /// Loads `path` if given, else the embedded paper config.
    pub fn load(path: Option<&Path>) -> Result<Self> {
        match path {
            Some(p) => Self::from_file(p),
            None => Ok(Self::paper()),
        }
    }

    /// This config with each setting's dotted key (e.g. `masac.tau` or `algorithm`) set to its
    /// value, then validated as a whole (so that settings which depend on each other, like
    /// `train.batch_size` and `train.buffer_capacity`, may change together); an unknown key or
    /// a bad value is an error that names it.
    pub fn with_settings(&self, settings: &[Setting]) -> Result<Self> {
        if settings.is_empty() {
            return Ok(self.clone());
        }
        let mut doc = toml::Value::try_from(self).context("a config always serializes")?;
        for Setting { key, value } in settings {
            let mut parts: Vec<&str> = key.split('.').collect();
            let last = parts.pop().filter(|l| !l.is_empty()).with_context(|| format!("empty config key '{key}'"))?;
            let mut table = doc.as_table_mut().expect("a config is a table");
            for part in parts {
                table = table
                    .get_mut(part)
                    .and_then(toml::Value::as_table_mut)
                    .with_context(|| format!("unknown config section '{part}' in key '{key}'"))?;
            }
            let value = match (table.get(last), value) {
                (None, _) => bail!("unknown config key '{key}'"),
                // `--set masac.lr=1` means the float 1.0.
                (Some(toml::Value::Float(_)), toml::Value::Integer(i)) => toml::Value::Float(*i as f64),
                (Some(_), v) => v.clone(),
            };
            table.insert(last.to_string(), value.clone());
            // Each value alone must fit its key's type, so that a bad one is named.
            doc.clone().try_into::<Config>().with_context(|| format!("bad value {value} for config key '{key}'"))?;
        }
        let cfg: Config = doc.try_into().context("the settings give no valid config")?;
        let given: Vec<String> = settings.iter().map(|s| format!("{}={}", s.key, s.value)).collect();
        cfg.validate().with_context(|| format!("invalid config with {}", given.join(" ")))?;
        Ok(cfg)
    }

    /// The config of the curriculum stage with `n` UAVs: the scenario's tasks and obstacles
    /// scaled by `n / N` (rounded; at least one task, and one obstacle where the scenario has
    /// any), the arena's side scaled by the square root of the object count (UAVs, tasks and
    /// obstacles) so that the density stays, no curriculum of its own, and
    /// `train.stop_at_completion = curriculum.advance_at`.
    pub fn curriculum_stage(&self, n: usize) -> Config {
        let s = &self.scenario;
        let scaled = |count: usize| (count as f64 * n as f64 / s.uavs as f64).round() as usize;
        let tasks = scaled(s.tasks).max(1);
        let obstacles = if s.obstacles > 0 { scaled(s.obstacles).max(1) } else { 0 };
        let objects = |u: usize, t: usize, k: usize| (u + t + k) as f64;
        let mut cfg = self.clone();
        cfg.arena.size_m *= (objects(n, tasks, obstacles) / objects(s.uavs, s.tasks, s.obstacles)).sqrt() as f32;
        (cfg.scenario.uavs, cfg.scenario.tasks, cfg.scenario.obstacles) = (n, tasks, obstacles);
        cfg.curriculum = Curriculum::default();
        cfg.train.stop_at_completion = self.curriculum.advance_at;
        cfg
    }

    /// How this config's replay learner draws from its buffer: `train`'s batch size, updates
    /// per lockstep step and buffer capacity, each replaced by VDN's own (`vdn.batch_size`,
    /// `vdn.updates_per_step`, `vdn.buffer_capacity`) where the algorithm is VDN and that key is
    /// not 0 (QMIX, VDN's learner with a mixer, takes VDN's pace too).
    pub fn replay_pace(&self) -> ReplayPace {
        let (t, v) = (&self.train, &self.vdn);
        let vdn = matches!(self.algorithm, Algorithm::Vdn | Algorithm::Qmix);
        let pick = |own: usize, shared: usize, own_key: &'static str, shared_key: &'static str| {
            if vdn && own > 0 { (own, own_key) } else { (shared, shared_key) }
        };
        let (batch_size, batch_key) = pick(v.batch_size, t.batch_size, "vdn.batch_size", "train.batch_size");
        let (updates_per_step, _) =
            pick(v.updates_per_step, t.updates_per_step, "vdn.updates_per_step", "train.updates_per_step");
        let (buffer_capacity, capacity_key) =
            pick(v.buffer_capacity, t.buffer_capacity, "vdn.buffer_capacity", "train.buffer_capacity");
        ReplayPace { batch_size, updates_per_step, buffer_capacity, batch_key, capacity_key }
    }

    /// The environments stepping in lockstep: `ppo.envs` for MAPPO and IPPO where it is not 0,
    /// else `train.envs`.
    pub fn envs(&self) -> usize {
        let ppo = matches!(self.algorithm, Algorithm::Mappo | Algorithm::Ippo);
        if ppo && self.ppo.envs > 0 { self.ppo.envs } else { self.train.envs }
    }

    /// The config key [`Config::envs`] comes from (for messages).
    pub fn envs_key(&self) -> &'static str {
        let ppo = matches!(self.algorithm, Algorithm::Mappo | Algorithm::Ippo);
        if ppo && self.ppo.envs > 0 { "ppo.envs" } else { "train.envs" }
    }

    /// Whether several seeds of this config train as one batch (MA-SAC with stacked MLP
    /// actors and critics; the attention networks train one seed at a time).
    pub fn batches_seeds(&self) -> bool {
        use crate::algo::mlp_or_attention::NetKind::Mlp;
        self.algorithm.batches_seeds() && self.masac.actor == Mlp && self.masac.critic == Mlp
    }

    /// The kinds of this config's actor and critic networks (MLPs for the algorithms that have
    /// no attention networks).
    pub fn net_kinds(&self) -> (crate::algo::mlp_or_attention::NetKind, crate::algo::mlp_or_attention::NetKind) {
        use crate::algo::Algorithm::{Ippo, Mappo, Masac};
        use crate::algo::mlp_or_attention::NetKind::Mlp;
        match self.algorithm {
            Masac => (self.masac.actor, self.masac.critic),
            Mappo | Ippo => (self.ppo.actor, self.ppo.critic),
            _ => (Mlp, Mlp),
        }
    }

    /// A label for this config's learner in messages: the algorithm, with the networks' kinds
    /// where they are not the default.
    pub fn learner_label(&self) -> String {
        use crate::algo::mlp_or_attention::NetKind::{Attention, Mlp};
        let label = self.algorithm.label();
        match self.net_kinds() {
            (Mlp, Mlp) => label.to_string(),
            (Attention, Mlp) => format!("{label} with the attention actor"),
            (Mlp, Attention) => format!("{label} with the attention critics"),
            (Attention, Attention) => format!("{label} with the attention actor and critics"),
        }
    }

    /// The environment's constants of this config (validated first).
    ///
    /// # Errors
    /// If the config is invalid (see [`Config::validate`]).
    pub fn env_params(&self) -> Result<EnvParams> {
        self.validate().context("invalid config")?;
        let (c, f) = (&self.comm, &self.fixed_layout);
        let lambda = SPEED_OF_LIGHT / c.carrier_hz;
        let four_pi_sq = (4.0 * std::f64::consts::PI).powi(2);
        let friis = four_pi_sq * c.system_loss * c.rx_power_w / (c.tx_gain * c.rx_gain * lambda * lambda);
        let keep = 1.0 - self.dynamics.drag;
        Ok(EnvParams {
            n_uavs: self.scenario.uavs,
            n_tasks: self.scenario.tasks,
            n_obstacles: self.scenario.obstacles,
            max_steps: self.scenario.max_steps,
            arena: self.arena.size_m,
            altitude: self.arena.altitude_m,
            dt: self.dynamics.dt_s,
            accel: self.dynamics.accel_mps2,
            max_speed: self.dynamics.max_speed_mps,
            keep,
            keep_hover: keep * (1.0 - self.dynamics.hover_brake),
            sensing: self.sensing.radius_m,
            neighbour_state: self.sensing.neighbour_state,
            task_radius: self.task.radius_m,
            task_separation: self.task.min_separation_m,
            obstacle_radius_min: self.obstacle.radius_min_m,
            obstacle_radius_max: self.obstacle.radius_max_m,
            buffer: self.obstacle.buffer_m,
            uav_safety: self.collision.uav_safety_m,
            uav_crash: self.collision.uav_crash_m,
            friis: friis as f32,
            task_reward: self.reward.task_completion,
            distance_scale: self.reward.distance_weight / self.arena.size_m,
            buffer_penalty: self.reward.obstacle_buffer_penalty,
            safety_penalty: self.reward.uav_safety_penalty,
            crash_penalty: self.reward.crash_penalty,
            energy_weight: self.reward.energy_weight_per_j,
            reward_kind: self.reward.kind,
            shaping_discount: self.reward.shaping_discount,
            layout: self.scenario.layout,
            fixed: Layout {
                uavs: f.uav_starts.clone(),
                tasks: f.tasks.clone(),
                obstacles: f.obstacles.clone(),
                base: f.base,
            },
        })
    }

    /// The config as TOML text (saved next to run artifacts).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serializes")
    }
}
