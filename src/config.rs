//! Run configuration: serde + TOML, validated with errors that name the key and what is allowed.
//!
//! Every section has defaults equal to `configs/paper.toml` (the embedded default config), so a
//! file only needs the keys it changes. Unknown keys are errors.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

pub use crate::algo::Algorithm;
pub use crate::algo::coma::ComaConfig;
pub use crate::algo::critic_state::CriticState;
pub use crate::algo::maddpg::MaddpgConfig;
pub use crate::algo::masac::MasacConfig;
pub use crate::algo::vdn::VdnConfig;

/// The paper's setting, embedded in the binary: the default when no `--config` is given.
pub const PAPER_TOML: &str = include_str!("../configs/paper.toml");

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
    /// The algorithm `train` runs: `masac` (the paper's), `maddpg`, `coma` or `vdn`.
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
}

/// Counts and episode length (paper Table 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Number of UAVs N.
    pub uavs: usize,
    /// Number of task points M (at most N: one task per UAV, eqs. 10-11).
    pub tasks: usize,
    /// Number of circular obstacles K.
    pub obstacles: usize,
    /// Steps per episode.
    pub max_steps: usize,
    /// How each episode's layout is chosen.
    pub layout: LayoutMode,
}

/// How each episode's layout is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LayoutMode {
    /// A new layout per episode, sampled from the seed.
    Random,
    /// The `[fixed_layout]` scene every episode.
    Fixed,
}

/// The arena.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Arena {
    /// Side of the square arena, m.
    pub size_m: f32,
    /// Flight altitude h above the base station, m (eq. 3).
    pub altitude_m: f32,
}

/// Point-mass dynamics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Dynamics {
    /// Time slot delta, s (eq. 6).
    pub dt_s: f32,
    /// Acceleration of the four moving actions, m/s^2.
    pub accel_mps2: f32,
    /// Speed limit, m/s.
    pub max_speed_mps: f32,
    /// Fraction of velocity lost per step, in [0, 1).
    pub drag: f32,
    /// Extra fraction of velocity removed by "hover", in [0, 1].
    pub hover_brake: f32,
}

/// Sensing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sensing {
    /// Range within which obstacles (their buffer edge) and other UAVs are sensed, m.
    pub radius_m: f32,
}

/// Task points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskCfg {
    /// A free UAV whose path in a step passes within this range completes the task, m.
    pub radius_m: f32,
    /// Minimum distance between task points, and from tasks to UAV starts, in sampled layouts, m.
    pub min_separation_m: f32,
}

/// Obstacles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObstacleCfg {
    /// Smallest sampled obstacle radius, m.
    pub radius_min_m: f32,
    /// Largest sampled obstacle radius, m.
    pub radius_max_m: f32,
    /// Safety buffer around each obstacle, m.
    pub buffer_m: f32,
}

/// UAV-UAV distances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Collision {
    /// Below this distance two UAVs get the collision-risk penalty, m.
    pub uav_safety_m: f32,
    /// Below this distance (at any time within a step) two UAVs crash, m.
    pub uav_crash_m: f32,
}

/// Friis free-space link (eqs. 3-7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Comm {
    /// Carrier frequency, Hz (lambda = c / f).
    pub carrier_hz: f64,
    /// Transmit antenna gain G_T, linear.
    pub tx_gain: f64,
    /// Receive antenna gain G_R, linear.
    pub rx_gain: f64,
    /// System loss factor beta (>= 1), linear.
    pub system_loss: f64,
    /// Receiver sensitivity P_R, W.
    pub rx_power_w: f64,
}

/// Reward weights (eq. 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Reward {
    /// R_F, once per completed task.
    pub task_completion: f32,
    /// Weight of R_L = -w * min_j L_ij / arena size.
    pub distance_weight: f32,
    /// R_c per step at full intrusion into an obstacle buffer.
    pub obstacle_buffer_penalty: f32,
    /// R_c per step at full intrusion into another UAV's safety distance.
    pub uav_safety_penalty: f32,
    /// R_c once at a crash.
    pub crash_penalty: f32,
    /// Reward lost per joule of communication energy.
    pub energy_weight_per_j: f32,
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
        }
    }
}

/// A hand-placed scene (`scenario.layout = "fixed"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FixedLayout {
    /// UAV start positions `[x, y]`, one per UAV.
    pub uav_starts: Vec<[f32; 2]>,
    /// Task points `[x, y]`, one per task.
    pub tasks: Vec<[f32; 2]>,
    /// Obstacles `[x, y, radius]`, one per obstacle.
    pub obstacles: Vec<[f32; 3]>,
    /// Base station `[x, y]`.
    pub base: [f32; 2],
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
        }
    }
}

impl Default for Scenario {
    fn default() -> Self {
        Self { uavs: 3, tasks: 3, obstacles: 1, max_steps: 35, layout: LayoutMode::Random }
    }
}

impl Default for Arena {
    fn default() -> Self {
        Self { size_m: 1000.0, altitude_m: 100.0 }
    }
}

impl Default for Dynamics {
    fn default() -> Self {
        Self { dt_s: 1.0, accel_mps2: 30.0, max_speed_mps: 60.0, drag: 0.1, hover_brake: 0.5 }
    }
}

impl Default for Sensing {
    fn default() -> Self {
        Self { radius_m: 200.0 }
    }
}

impl Default for TaskCfg {
    fn default() -> Self {
        Self { radius_m: 30.0, min_separation_m: 100.0 }
    }
}

impl Default for ObstacleCfg {
    fn default() -> Self {
        Self { radius_min_m: 60.0, radius_max_m: 120.0, buffer_m: 50.0 }
    }
}

impl Default for Collision {
    fn default() -> Self {
        Self { uav_safety_m: 40.0, uav_crash_m: 5.0 }
    }
}

impl Default for Comm {
    fn default() -> Self {
        Self { carrier_hz: 2.4e9, tx_gain: 1.0, rx_gain: 1.0, system_loss: 1.0, rx_power_w: 1.0e-12 }
    }
}

impl Default for Reward {
    fn default() -> Self {
        Self {
            task_completion: 100.0,
            distance_weight: 1.0,
            obstacle_buffer_penalty: 5.0,
            uav_safety_penalty: 5.0,
            crash_penalty: 100.0,
            energy_weight_per_j: 100.0,
        }
    }
}

impl Default for FixedLayout {
    fn default() -> Self {
        Self {
            uav_starts: vec![[250.0, 100.0], [500.0, 100.0], [750.0, 100.0]],
            tasks: vec![[200.0, 850.0], [500.0, 900.0], [800.0, 800.0]],
            obstacles: vec![[500.0, 500.0, 100.0]],
            base: [500.0, 0.0],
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

    /// Reads, parses and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read config file {}", path.display()))?;
        Self::from_toml_str(&text, &path.display().to_string())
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

    /// The config as TOML text (saved next to run artifacts).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serializes")
    }

    /// Checks every value; the error lists each bad key with what is allowed.
    pub fn validate(&self) -> Result<()> {
        let mut errs = Vec::new();
        let mut check = |ok: bool, key: &str, value: String, allowed: &str| {
            if !ok {
                errs.push(format!("{key} = {value}: {allowed}"));
            }
        };
        let s = &self.scenario;
        check(s.uavs >= 1 && s.uavs <= 64, "scenario.uavs", s.uavs.to_string(), "must be in 1..=64");
        check(s.tasks >= 1, "scenario.tasks", s.tasks.to_string(), "must be at least 1");
        check(
            s.tasks <= s.uavs,
            "scenario.tasks",
            s.tasks.to_string(),
            "must not exceed scenario.uavs (one task per UAV, one UAV per task: eqs. 10-11)",
        );
        check(s.obstacles <= 16, "scenario.obstacles", s.obstacles.to_string(), "must be in 0..=16");
        check(
            s.max_steps >= 1 && s.max_steps <= 100_000,
            "scenario.max_steps",
            s.max_steps.to_string(),
            "must be in 1..=100000",
        );
        let pos = |v: f32| v.is_finite() && v > 0.0;
        let nonneg = |v: f32| v.is_finite() && v >= 0.0;
        let a = &self.arena;
        check(pos(a.size_m), "arena.size_m", a.size_m.to_string(), "must be a positive length in m");
        check(nonneg(a.altitude_m), "arena.altitude_m", a.altitude_m.to_string(), "must be >= 0 m");
        let d = &self.dynamics;
        check(pos(d.dt_s), "dynamics.dt_s", d.dt_s.to_string(), "must be a positive time in s");
        check(pos(d.accel_mps2), "dynamics.accel_mps2", d.accel_mps2.to_string(), "must be > 0");
        check(pos(d.max_speed_mps), "dynamics.max_speed_mps", d.max_speed_mps.to_string(), "must be > 0");
        check(nonneg(d.drag) && d.drag < 1.0, "dynamics.drag", d.drag.to_string(), "must be in [0, 1)");
        check(
            nonneg(d.hover_brake) && d.hover_brake <= 1.0,
            "dynamics.hover_brake",
            d.hover_brake.to_string(),
            "must be in [0, 1]",
        );
        check(nonneg(self.sensing.radius_m), "sensing.radius_m", self.sensing.radius_m.to_string(), "must be >= 0 m");
        let t = &self.task;
        check(pos(t.radius_m), "task.radius_m", t.radius_m.to_string(), "must be a positive length in m");
        check(nonneg(t.min_separation_m), "task.min_separation_m", t.min_separation_m.to_string(), "must be >= 0 m");
        let o = &self.obstacle;
        check(pos(o.radius_min_m), "obstacle.radius_min_m", o.radius_min_m.to_string(), "must be > 0 m");
        check(
            o.radius_max_m.is_finite() && o.radius_max_m >= o.radius_min_m,
            "obstacle.radius_max_m",
            o.radius_max_m.to_string(),
            "must be >= obstacle.radius_min_m",
        );
        check(nonneg(o.buffer_m), "obstacle.buffer_m", o.buffer_m.to_string(), "must be >= 0 m");
        let c = &self.collision;
        check(nonneg(c.uav_crash_m), "collision.uav_crash_m", c.uav_crash_m.to_string(), "must be >= 0 m");
        check(
            c.uav_safety_m.is_finite() && c.uav_safety_m > c.uav_crash_m,
            "collision.uav_safety_m",
            c.uav_safety_m.to_string(),
            "must be greater than collision.uav_crash_m",
        );
        let m = &self.comm;
        let posd = |v: f64| v.is_finite() && v > 0.0;
        check(posd(m.carrier_hz), "comm.carrier_hz", m.carrier_hz.to_string(), "must be > 0 Hz");
        check(posd(m.tx_gain), "comm.tx_gain", m.tx_gain.to_string(), "must be > 0 (linear)");
        check(posd(m.rx_gain), "comm.rx_gain", m.rx_gain.to_string(), "must be > 0 (linear)");
        check(
            m.system_loss.is_finite() && m.system_loss >= 1.0,
            "comm.system_loss",
            m.system_loss.to_string(),
            "must be >= 1 (linear loss factor beta)",
        );
        check(posd(m.rx_power_w), "comm.rx_power_w", m.rx_power_w.to_string(), "must be > 0 W");
        let r = &self.reward;
        for (key, v) in [
            ("reward.task_completion", r.task_completion),
            ("reward.distance_weight", r.distance_weight),
            ("reward.obstacle_buffer_penalty", r.obstacle_buffer_penalty),
            ("reward.uav_safety_penalty", r.uav_safety_penalty),
            ("reward.crash_penalty", r.crash_penalty),
            ("reward.energy_weight_per_j", r.energy_weight_per_j),
        ] {
            check(nonneg(v), key, v.to_string(), "must be a finite value >= 0 (penalties enter with a minus sign)");
        }
        // Geometry: everything must fit in the arena.
        if pos(a.size_m) && o.radius_max_m.is_finite() && nonneg(o.buffer_m) && s.obstacles > 0 {
            let keep_out = o.radius_max_m + o.buffer_m;
            check(
                2.0 * keep_out < 0.6 * a.size_m,
                "obstacle.radius_max_m",
                o.radius_max_m.to_string(),
                "obstacle radius + buffer must be below 30% of arena.size_m so layouts leave free space",
            );
        }
        if pos(a.size_m) && nonneg(t.min_separation_m) {
            // Each task and UAV start claims a disc of radius min_separation/2; they must fill at
            // most a quarter of the arena or rejection sampling cannot place them.
            let discs = (s.tasks + s.uavs) as f32;
            let area = discs * std::f32::consts::PI * (t.min_separation_m * 0.5).powi(2);
            check(
                area <= 0.25 * a.size_m * a.size_m,
                "scenario.tasks",
                s.tasks.to_string(),
                "too many tasks and UAVs for arena.size_m at task.min_separation_m (they would cover over 25% of the arena)",
            );
        }
        let t = &self.train;
        for (key, v, lo) in [
            ("train.episodes", t.episodes, 1),
            ("train.envs", t.envs, 1),
            ("train.batch_size", t.batch_size, 1),
            ("train.buffer_capacity", t.buffer_capacity, 1),
            ("train.log_every_episodes", t.log_every_episodes, 1),
            ("train.checkpoint_every_episodes", t.checkpoint_every_episodes, 1),
        ] {
            check(v >= lo, key, v.to_string(), "must be at least 1");
        }
        check(
            t.updates_per_step >= 1,
            "train.updates_per_step",
            t.updates_per_step.to_string(),
            "must be at least 1: with 0 the replay learners (MA-SAC, MADDPG, VDN) train nothing (COMA ignores it)",
        );
        check(
            t.batch_size <= t.buffer_capacity,
            "train.batch_size",
            t.batch_size.to_string(),
            "must not exceed train.buffer_capacity",
        );
        check(
            t.warmup_transitions <= t.buffer_capacity,
            "train.warmup_transitions",
            t.warmup_transitions.to_string(),
            "must not exceed train.buffer_capacity",
        );
        self.validate_hyper_parameters(&mut check);
        if s.layout == LayoutMode::Fixed {
            self.validate_fixed(&mut errs);
        }
        match errs.as_slice() {
            [] => return Ok(()),
            [one] => bail!("{one}"),
            _ => {}
        }
        let mut msg = String::new();
        for e in &errs {
            let _ = writeln!(msg, "  - {e}");
        }
        bail!("{} bad value(s):\n{}", errs.len(), msg.trim_end())
    }

    /// Checks every algorithm's hyper-parameters against its [`Interval`], with the reason
    /// the bound has in the error.
    fn validate_hyper_parameters(&self, check: &mut impl FnMut(bool, &str, String, &str)) {
        use Interval as I;
        const LR: (I, &str) = (
            I::open_closed(0.0, 1.0),
            "a learning rate; above 1 Adam moves every weight by more than its scale per step",
        );
        const GAMMA: (I, &str) = (I::closed(0.0, 1.0), "a discount factor");
        const TAU: (I, &str) = (I::open_closed(0.0, 1.0), "the share of the online weights a target takes per update");
        const PROB: (I, &str) = (I::closed(0.0, 1.0), "a probability");
        const CLIP: (I, &str) = (I::at_least(0.0), "a gradient-norm limit, 0 turns clipping off");
        const ALPHA: (I, &str) = (
            I::open_closed(0.0, 100.0),
            "the entropy temperature; above 100 alpha times the entropy (at most ln 5 = 1.6 nats) outweighs every reward term of eq. 8",
        );
        const ENTROPY_RATIO: (I, &str) =
            (I::open_closed(0.0, 1.0), "the target entropy as a share of the uniform policy's ln 5");
        const GUMBEL: (I, &str) = (
            I::closed(0.01, 100.0),
            "below 0.01 the Gumbel-softmax gradients (which scale with 1 / temperature) blow up; above 100 its samples are uniform whatever the logits",
        );
        const LOGIT_REG: (I, &str) = (
            I::closed(0.0, 1.0),
            "the logit penalty (openai/maddpg: 1e-3); above 1 it outweighs the critic's gradient",
        );
        const ENTROPY_COEF: (I, &str) = (
            I::closed(0.0, 10.0),
            "the entropy bonus; above 10 the entropy (at most ln 5 = 1.6 nats) outweighs any advantage of standardised rewards",
        );
        const LAMBDA: (I, &str) = (I::closed(0.0, 1.0), "the TD(lambda) weight");
        const HIDDEN: (usize, usize, &str) = (1, 4096, "units per hidden layer");
        const DECAY: (u64, &str) = (1, "a schedule length in transitions");
        let (a, d, c, v) = (&self.masac, &self.maddpg, &self.coma, &self.vdn);
        // An f32 compares by its shortest decimal form, so `0.01` meets a bound of 0.01.
        let f = |x: f32| (x.to_string().parse().unwrap_or(f64::NAN), x.to_string());
        let g = |x: f64| (x, x.to_string());
        let reals = [
            ("masac.lr", g(a.lr), LR),
            ("masac.gamma", f(a.gamma), GAMMA),
            ("masac.tau", f(a.tau), TAU),
            ("masac.init_alpha", f(a.init_alpha), ALPHA),
            ("masac.target_entropy_ratio", f(a.target_entropy_ratio), ENTROPY_RATIO),
            ("masac.grad_clip_norm", f(a.grad_clip_norm), CLIP),
            ("maddpg.lr", g(d.lr), LR),
            ("maddpg.gamma", f(d.gamma), GAMMA),
            ("maddpg.tau", f(d.tau), TAU),
            ("maddpg.gumbel_temperature", f(d.gumbel_temperature), GUMBEL),
            ("maddpg.logit_reg", f(d.logit_reg), LOGIT_REG),
            ("maddpg.grad_clip_norm", f(d.grad_clip_norm), CLIP),
            ("coma.lr_actor", g(c.lr_actor), LR),
            ("coma.lr_critic", g(c.lr_critic), LR),
            ("coma.gamma", f(c.gamma), GAMMA),
            ("coma.tau", f(c.tau), TAU),
            ("coma.entropy_coef", f(c.entropy_coef), ENTROPY_COEF),
            ("coma.td_lambda", f(c.td_lambda), LAMBDA),
            ("coma.epsilon_start", f(c.epsilon_start), PROB),
            ("coma.epsilon_end", f(c.epsilon_end), PROB),
            ("coma.grad_clip_norm", f(c.grad_clip_norm), CLIP),
            ("vdn.lr", g(v.lr), LR),
            ("vdn.gamma", f(v.gamma), GAMMA),
            ("vdn.tau", f(v.tau), TAU),
            ("vdn.epsilon_start", f(v.epsilon_start), PROB),
            ("vdn.epsilon_end", f(v.epsilon_end), PROB),
            ("vdn.grad_clip_norm", f(v.grad_clip_norm), CLIP),
        ];
        for (key, (value, text), (range, why)) in reals {
            check(range.contains(value), key, text, &format!("must be in {range}: {why}"));
        }
        for (key, value) in [
            ("masac.hidden", a.hidden),
            ("maddpg.hidden", d.hidden),
            ("coma.hidden", c.hidden),
            ("vdn.hidden", v.hidden),
        ] {
            let (lo, hi, why) = HIDDEN;
            check((lo..=hi).contains(&value), key, value.to_string(), &format!("must be in {lo}..={hi}: {why}"));
        }
        for (key, value, hi, why) in [
            ("coma.rollout_steps", c.rollout_steps, 100_000, "lockstep steps per on-policy update"),
            ("coma.critic_passes", c.critic_passes, 100, "sweeps of the critic fit per rollout; each costs a full fit"),
        ] {
            check((1..=hi).contains(&value), key, value.to_string(), &format!("must be in 1..={hi}: {why}"));
        }
        for (key, value) in [
            ("coma.epsilon_anneal_transitions", c.epsilon_anneal_transitions),
            ("vdn.epsilon_decay_transitions", v.epsilon_decay_transitions),
        ] {
            let (lo, why) = DECAY;
            check(value >= lo, key, value.to_string(), &format!("must be at least {lo}: {why}"));
        }
    }

    fn validate_fixed(&self, errs: &mut Vec<String>) {
        let f = &self.fixed_layout;
        let s = &self.scenario;
        let size = self.arena.size_m;
        let mut count = |key: &str, got: usize, want: usize, what: &str| {
            if got != want {
                errs.push(format!(
                    "fixed_layout.{key} has {got} entries: scenario.layout = \"fixed\" needs one per {what} ({want})"
                ));
            }
        };
        count("uav_starts", f.uav_starts.len(), s.uavs, "UAV");
        count("tasks", f.tasks.len(), s.tasks, "task");
        count("obstacles", f.obstacles.len(), s.obstacles, "obstacle");
        let inside = |p: &[f32]| p.iter().take(2).all(|v| v.is_finite() && *v >= 0.0 && *v <= size);
        for (key, pts) in [
            ("uav_starts", f.uav_starts.iter().map(|p| &p[..]).collect::<Vec<_>>()),
            ("tasks", f.tasks.iter().map(|p| &p[..]).collect()),
            ("obstacles", f.obstacles.iter().map(|p| &p[..]).collect()),
            ("base", vec![&f.base[..]]),
        ] {
            for (i, p) in pts.iter().enumerate() {
                if !inside(p) {
                    errs.push(format!(
                        "fixed_layout.{key}[{i}] = {p:?}: x and y must lie in [0, arena.size_m = {size}]"
                    ));
                }
            }
        }
        for (i, o) in f.obstacles.iter().enumerate() {
            if !(o[2].is_finite() && o[2] > 0.0) {
                errs.push(format!("fixed_layout.obstacles[{i}] radius = {}: must be > 0 m", o[2]));
            }
        }
    }
}

/// An interval of allowed values, shown in errors as `(0, 1]`, `[0, 10]` or `[0, inf)`; only
/// finite values are inside.
#[derive(Debug, Clone, Copy)]
struct Interval {
    lo: f64,
    lo_open: bool,
    hi: f64,
}

impl Interval {
    /// `[lo, hi]`.
    const fn closed(lo: f64, hi: f64) -> Self {
        Self { lo, lo_open: false, hi }
    }

    /// `(lo, hi]`.
    const fn open_closed(lo: f64, hi: f64) -> Self {
        Self { lo, lo_open: true, hi }
    }

    /// `[lo, inf)`.
    const fn at_least(lo: f64) -> Self {
        Self { lo, lo_open: false, hi: f64::INFINITY }
    }

    fn contains(self, v: f64) -> bool {
        v.is_finite() && (v > self.lo || (!self.lo_open && v == self.lo)) && v <= self.hi
    }
}

impl std::fmt::Display for Interval {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let open = if self.lo_open { "(" } else { "[" };
        match self.hi.is_finite() {
            true => write!(f, "{open}{}, {}]", self.lo, self.hi),
            false => write!(f, "{open}{}, inf)", self.lo),
        }
    }
}
