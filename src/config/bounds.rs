//! The bounds of every config value: [`Config::validate`] and the intervals it checks
//! against, each with the reason it has in the error.

use std::fmt::Write as _;

use anyhow::{Result, bail};

use super::Config;
use crate::algo::Algorithm;
use crate::algo::mlp_or_attention::NetKind;
use crate::env::LayoutMode;

impl Config {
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
        check(s.obstacles <= 64, "scenario.obstacles", s.obstacles.to_string(), "must be in 0..=64");
        check(
            s.max_steps >= 1 && s.max_steps <= 100_000,
            "scenario.max_steps",
            s.max_steps.to_string(),
            "must be in 1..=100000",
        );
        // Every float: NaN never compares equal (a batch's runs could not share the config) and
        // infinities poison the kernels' sums.
        for (key, value) in non_finite(&toml::Value::try_from(self).expect("a config always serializes"), "") {
            check(false, &key, value, "must be a finite number");
        }
        let pos = |v: f32| v.is_finite() && v > 0.0;
        let nonneg = |v: f32| v.is_finite() && v >= 0.0;
        let within = |v: f32, hi: f32| pos(v) && v <= hi;
        let a = &self.arena;
        // The f32 kernels square distances (eqs. 4-5: d^2 of up to 2 size^2 + h^2) and sum them
        // over the team; 1,000 km keeps those, and positions to the centimetre, inside f32.
        check(within(a.size_m, MAX_LENGTH_M), "arena.size_m", a.size_m.to_string(), LENGTH_REASON);
        check(
            nonneg(a.altitude_m) && a.altitude_m <= MAX_LENGTH_M,
            "arena.altitude_m",
            a.altitude_m.to_string(),
            "must be in [0, 1e6] m (squared with the distances in eqs. 4-5, in f32)",
        );
        let d = &self.dynamics;
        // Speeds times steps and accelerations times steps squared stay lengths the kernels hold.
        check(within(d.dt_s, 3600.0), "dynamics.dt_s", d.dt_s.to_string(), "must be a time in (0, 3600] s");
        check(
            within(d.accel_mps2, 1e5),
            "dynamics.accel_mps2",
            d.accel_mps2.to_string(),
            "must be in (0, 1e5] m/s^2 (integrated in f32 over dynamics.dt_s)",
        );
        check(
            within(d.max_speed_mps, 1e5),
            "dynamics.max_speed_mps",
            d.max_speed_mps.to_string(),
            "must be in (0, 1e5] m/s (integrated in f32 over dynamics.dt_s)",
        );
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
        check(
            r.shaping_discount.is_finite() && r.shaping_discount > 0.0 && r.shaping_discount <= 1.0,
            "reward.shaping_discount",
            r.shaping_discount.to_string(),
            "must be in (0, 1] (the learner's discount)",
        );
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
            t.imitation_episodes == 0 || self.algorithm == Algorithm::Masac,
            "train.imitation_episodes",
            t.imitation_episodes.to_string(),
            "only MA-SAC imitates the oracle: set it to 0 for the other algorithms",
        );
        check(
            t.imitation_anchor_episodes == 0 || t.imitation_episodes > 0,
            "train.imitation_anchor_episodes",
            t.imitation_anchor_episodes.to_string(),
            "keeps the pull of an imitation toward the oracle: it needs train.imitation_episodes > 0",
        );
        check(
            t.imitation_anchor_weight.is_finite() && (0.0..=1e4).contains(&t.imitation_anchor_weight),
            "train.imitation_anchor_weight",
            t.imitation_anchor_weight.to_string(),
            "is a loss weight: between 0 and 10,000",
        );
        check(
            (0.0..=1.0).contains(&t.stop_at_completion),
            "train.stop_at_completion",
            t.stop_at_completion.to_string(),
            "is a completion rate: between 0 (off) and 1",
        );
        check(
            t.stop_test_episodes <= 100_000,
            "train.stop_test_episodes",
            t.stop_test_episodes.to_string(),
            "is a count of test episodes evaluated at every log row: between 0 (judge the training episodes) and 100,000",
        );
        check(
            t.max_seconds.is_finite() && t.max_seconds >= 0.0,
            "train.max_seconds",
            t.max_seconds.to_string(),
            "is a training time in seconds: 0 (no limit) or more",
        );
        let ppo = matches!(self.algorithm, Algorithm::Mappo | Algorithm::Ippo);
        let attention = self.net_kinds() != (NetKind::Mlp, NetKind::Mlp);
        let masac_attention = self.algorithm == Algorithm::Masac && self.masac.actor == NetKind::Attention;
        let relations = [
            (
                "ppo",
                self.ppo.task_relations,
                self.ppo.task_claims,
                ppo && attention,
                "the attention networks' tasks",
                "algorithm = \"mappo\" or \"ippo\" with ppo.actor or ppo.critic = \"attention\"",
            ),
            (
                "masac",
                self.masac.task_relations,
                self.masac.task_claims,
                masac_attention,
                "the attention actor's tasks",
                "algorithm = \"masac\" with masac.actor = \"attention\"",
            ),
        ];
        for (section, relate, claims, served, what, needs) in relations {
            check(
                !relate || served,
                &format!("{section}.task_relations"),
                relate.to_string(),
                &format!("relates {what} to the teammates: it needs {needs}"),
            );
            check(
                !claims || relate,
                &format!("{section}.task_claims"),
                claims.to_string(),
                &format!(
                    "adds a greedy matching's claims to the task relations: it needs {section}.task_relations = true"
                ),
            );
        }
        let c = &self.curriculum;
        check(
            c.advance_at > 0.0 && c.advance_at <= 1.0,
            "curriculum.advance_at",
            c.advance_at.to_string(),
            "is a completion rate: above 0, at most 1",
        );
        if !c.uavs.is_empty() {
            let uavs = format!("{:?}", c.uavs);
            check(
                self.net_kinds().0 == NetKind::Attention,
                "curriculum.uavs",
                uavs.clone(),
                "a curriculum over team size needs an attention actor, the one network that runs at every team size: algorithm = \"masac\" with masac.actor = \"attention\", or \"mappo\" or \"ippo\" with ppo.actor = \"attention\"",
            );
            check(
                c.uavs.windows(2).all(|w| w[0] < w[1]) && c.uavs[0] >= 1 && *c.uavs.last().unwrap() < s.uavs,
                "curriculum.uavs",
                uavs.clone(),
                &format!("must rise from at least 1 and stay below scenario.uavs = {}", s.uavs),
            );
            check(
                s.layout != LayoutMode::Fixed,
                "curriculum.uavs",
                uavs,
                "a fixed layout has one team size: use scenario.layout = \"random\"",
            );
            check(
                c.stage_episodes >= 1,
                "curriculum.stage_episodes",
                c.stage_episodes.to_string(),
                "must be at least 1",
            );
        }
        let pace = self.replay_pace();
        let (batch_key, capacity_key) = (pace.batch_key, pace.capacity_key);
        check(
            pace.batch_size <= pace.buffer_capacity,
            batch_key,
            pace.batch_size.to_string(),
            &format!("must not exceed {capacity_key} ({})", pace.buffer_capacity),
        );
        check(
            t.warmup_transitions <= pace.buffer_capacity,
            "train.warmup_transitions",
            t.warmup_transitions.to_string(),
            &format!("must not exceed {capacity_key} ({})", pace.buffer_capacity),
        );
        let rows = self.envs().saturating_mul(self.ppo.rollout_steps);
        check(
            self.ppo.minibatches <= rows,
            "ppo.minibatches",
            self.ppo.minibatches.to_string(),
            &format!(
                "must not exceed the rollout's rows per UAV ({} x ppo.rollout_steps = {rows}): each minibatch needs one",
                self.envs_key()
            ),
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
        const MIXER_LR: (I, &str) = (
            I::closed(0.0, 1.0),
            "the mixer's learning rate, 0 = vdn.lr; above 1 Adam moves every weight by more than its scale per step",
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
        const RATIO_CLIP: (I, &str) = (
            I::open_closed(0.0, 1.0),
            "the ratio clip; at 1 or more the lower clip bound reaches 0 and the objective is no longer clipped below",
        );
        const VALUE_CLIP: (I, &str) =
            (I::closed(0.0, 100.0), "the value clip in normalised units, 0 turns it off; above 100 it never clips");
        const HUBER: (I, &str) = (
            I::closed(0.0, 1000.0),
            "the Huber delta in normalised units, 0 = the squared loss; above 1000 it is the squared loss",
        );
        let (a, d, c, v, p) = (&self.masac, &self.maddpg, &self.coma, &self.vdn, &self.ppo);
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
            ("qmix.lr", g(self.qmix.lr), MIXER_LR),
            ("vdn.gamma", f(v.gamma), GAMMA),
            ("vdn.tau", f(v.tau), TAU),
            ("vdn.epsilon_start", f(v.epsilon_start), PROB),
            ("vdn.epsilon_end", f(v.epsilon_end), PROB),
            ("vdn.grad_clip_norm", f(v.grad_clip_norm), CLIP),
            ("ppo.lr_actor", g(p.lr_actor), LR),
            ("ppo.lr_critic", g(p.lr_critic), LR),
            ("ppo.gamma", f(p.gamma), GAMMA),
            ("ppo.gae_lambda", f(p.gae_lambda), LAMBDA),
            ("ppo.clip", f(p.clip), RATIO_CLIP),
            ("ppo.value_clip", f(p.value_clip), VALUE_CLIP),
            ("ppo.huber_delta", f(p.huber_delta), HUBER),
            ("ppo.entropy_coef", f(p.entropy_coef), ENTROPY_COEF),
            ("ppo.grad_clip_norm", f(p.grad_clip_norm), CLIP),
        ];
        for (key, (value, text), (range, why)) in reals {
            check(range.contains(value), key, text, &format!("must be in {range}: {why}"));
        }
        for (key, value) in [
            ("masac.hidden", a.hidden),
            ("maddpg.hidden", d.hidden),
            ("coma.hidden", c.hidden),
            ("vdn.hidden", v.hidden),
            ("ppo.hidden", p.hidden),
            ("qmix.mixing_embed", self.qmix.mixing_embed),
            ("qmix.hypernet_embed", self.qmix.hypernet_embed),
        ] {
            let (lo, hi, why) = HIDDEN;
            check((lo..=hi).contains(&value), key, value.to_string(), &format!("must be in {lo}..={hi}: {why}"));
        }
        for (key, value, hi, why) in [
            ("coma.rollout_steps", c.rollout_steps, 100_000, "lockstep steps per on-policy update"),
            ("coma.critic_passes", c.critic_passes, 100, "sweeps of the critic fit per rollout; each costs a full fit"),
            ("ppo.epochs", p.epochs, 100, "sweeps over each rollout; each costs a full pass of every network"),
            ("ppo.minibatches", p.minibatches, 4096, "minibatches per sweep"),
            ("ppo.rollout_steps", p.rollout_steps, 100_000, "lockstep steps per on-policy update"),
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

/// The longest arena side and altitude, m.
const MAX_LENGTH_M: f32 = 1e6;

/// Why lengths are bounded by [`MAX_LENGTH_M`].
const LENGTH_REASON: &str =
    "must be a length in (0, 1e6] m (the f32 kernels square distances, eqs. 4-5, and sum them over the team)";

/// The dotted keys (under `prefix`) of `value`'s non-finite floats, with their values.
fn non_finite(value: &toml::Value, prefix: &str) -> Vec<(String, String)> {
    let key = |k: &str| if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") };
    match value {
        toml::Value::Float(f) if !f.is_finite() => vec![(prefix.to_string(), f.to_string())],
        toml::Value::Table(t) => t.iter().flat_map(|(k, v)| non_finite(v, &key(k))).collect(),
        toml::Value::Array(a) => a.iter().flat_map(|v| non_finite(v, prefix)).collect(),
        _ => Vec::new(),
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
