//! What a training of a config needs besides its learner (the replay buffer, the layout rows,
//! the warm-up and imitation), read from the config in one place, and the memory check built on
//! it, before anything is built.

use anyhow::Result;

use crate::algo::critic_state::CriticState;
use crate::algo::mlp_or_attention::NetKind;
use crate::config::Config;
use crate::env::{BatchedEnv, Engine};
use crate::replay;

/// Most seeds that one batched training takes: each holds `train.envs` environments and a
/// replay buffer of its own.
pub const MAX_BATCH_SEEDS: usize = 1024;

/// What a training of a config needs besides its learner, read from the config in one place
/// (the memory estimate and the loop both take it from here).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Needs {
    /// The learner trains on its own rollouts: no replay buffer.
    pub on_policy: bool,
    /// Layout values kept per transition, where the critics read the entity state.
    pub layouts: Option<usize>,
    /// Transitions the buffer holds before updates start (Algorithm 1, line 11); 0 on-policy.
    pub warmup: usize,
    /// Episodes of the furthest seed during which the actors imitate the oracle.
    pub imitation: u64,
    /// Episodes after those during which the oracle still labels and the actors are pulled
    /// toward its labels.
    pub anchor: u64,
}

impl Needs {
    /// What a training of `cfg` needs.
    pub fn of(cfg: &Config) -> Result<Self> {
        let p = cfg.env_params()?;
        let on_policy = cfg.algorithm.on_policy();
        // The attention critics (MA-SAC's, MAPPO's) build their state from the layout rows
        // whatever `train.critic_state` says.
        let attention = cfg.net_kinds().1 == NetKind::Attention;
        let entities =
            cfg.algorithm.reads_critic_state() && (cfg.train.critic_state == CriticState::Entities || attention);
        Ok(Self {
            on_policy,
            layouts: entities.then(|| p.layout_len()),
            warmup: if on_policy { 0 } else { cfg.train.warmup_transitions },
            imitation: cfg.train.imitation_episodes as u64,
            anchor: cfg.train.imitation_anchor_episodes as u64,
        })
    }
}

/// Refuses, before anything is built, a training of `seeds` seeds of `cfg` on `engine` whose
/// environments and replay buffers would not fit in memory, or of more than
/// [`MAX_BATCH_SEEDS`] seeds.
pub fn check_fits(cfg: &Config, seeds: usize, engine: Engine) -> Result<()> {
    anyhow::ensure!(
        seeds <= MAX_BATCH_SEEDS,
        "{seeds} seeds in one batch: at most {MAX_BATCH_SEEDS} train as one batch (each seed holds train.envs environments and a replay buffer); run more as a sweep"
    );
    let p = cfg.env_params()?;
    let needs = Needs::of(cfg)?;
    let pace = cfg.replay_pace();
    let replay_bytes = if needs.on_policy {
        0
    } else {
        // While imitating, each transition also keeps the oracle's N actions.
        let capacity = pace.buffer_capacity;
        let labels = if needs.imitation > 0 { 4 * p.n_uavs * capacity * seeds } else { 0 };
        replay::bytes_needed(capacity, seeds, p.n_uavs, p.obs_dim(), needs.layouts) + labels as u64
    };
    crate::memory::ensure_fits(
        &[
            (
                "the environments",
                BatchedEnv::bytes_needed(&p, cfg.envs().saturating_mul(seeds), engine),
                cfg.envs_key(),
            ),
            ("the replay buffer", replay_bytes, pace.capacity_key),
        ],
        crate::memory::available_bytes(),
    )
}
