//! The training's episode statistics: summed on the device between read-backs, per seed on
//! the host, and the losses of the updates, into log rows.

use anyhow::{Result, bail};
use burn::tensor::{Device, Tensor};

use crate::algo::UpdateStats;
use crate::env::{NUM_TERMS, StepOutput, info};
use crate::log::metrics::LogRow;

/// Indices into the device-side accumulator `[ACC]`.
pub(super) mod acc {
    pub const EPISODES: usize = 0;
    pub const RETURN: usize = 1;
    pub const COMPLETED: usize = 2;
    pub const CRASHED: usize = 3;
    pub const ENERGY: usize = 4;
    /// R_F, R_L, R_c follow.
    pub const TERMS: usize = 5;
    pub const LEN: usize = 8;
}

/// Per-seed bookkeeping of the training loop.
pub(super) struct SeedLog {
    /// Episodes at the start of this part.
    pub(super) first: u64,
    /// Host sums of the accumulator since the start of this part.
    pub(super) now: Vec<f64>,
    /// `now` at the last row.
    pub(super) last_row: Vec<f64>,
    pub(super) next_row: u64,
    /// Still reported on (not at its target yet).
    pub(super) active: bool,
}

impl SeedLog {
    /// The bookkeeping of a seed that starts this part at `first` episodes, its first row due
    /// at `next_row`, trained up to `target`.
    pub(super) fn new(first: u64, next_row: u64, target: u64) -> Self {
        Self { first, now: vec![0.0; acc::LEN], last_row: vec![0.0; acc::LEN], next_row, active: first < target }
    }

    /// Episodes this seed has finished (over every part).
    pub(super) fn finished(&self) -> u64 {
        self.first + self.now[acc::EPISODES] as u64
    }

    /// The log row of this seed (number `k` of the batch, `finished` episodes, `m` tasks per
    /// episode, `env_steps` lockstep steps of its environments) over the episodes since its last
    /// row.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn row(
        &self,
        finished: u64,
        m: f64,
        losses: &Losses,
        k: usize,
        updates: u64,
        seconds: f64,
        env_steps: u64,
    ) -> LogRow {
        let count = self.now[acc::EPISODES] - self.last_row[acc::EPISODES];
        let mean = |i: usize| if count > 0.0 { (self.now[i] - self.last_row[i]) / count } else { f64::NAN };
        LogRow {
            episodes: finished,
            row_episodes: count as u64,
            mean_return: mean(acc::RETURN),
            r_f: mean(acc::TERMS),
            r_l: mean(acc::TERMS + 1),
            r_c: mean(acc::TERMS + 2),
            energy_j: mean(acc::ENERGY),
            completion_rate: mean(acc::COMPLETED) / m,
            crash_rate: mean(acc::CRASHED),
            alpha: losses.alpha[k],
            critic_loss: losses.critic[k],
            actor_loss: losses.actor[k],
            entropy: losses.entropy[k],
            updates,
            seconds,
            epsilon: losses.epsilon[k],
            q_mean: losses.q_mean[k],
            env_steps: env_steps as f64,
        }
    }
}

/// The last update's statistics read back to the host, one value per seed (NaN where the
/// algorithm has none).
pub(super) struct Losses {
    pub(super) critic: Vec<f64>,
    pub(super) actor: Vec<f64>,
    pub(super) alpha: Vec<f64>,
    pub(super) entropy: Vec<f64>,
    pub(super) epsilon: Vec<f64>,
    pub(super) q_mean: Vec<f64>,
    pub(super) has_actor: bool,
}

impl Losses {
    /// Reads `stats` (of `seeds` seeds) back: one read-back per statistic.
    pub(super) fn read(stats: Option<&UpdateStats>, seeds: usize) -> Result<Self> {
        let per_seed = |t: Option<&Tensor<1>>| -> Result<Vec<f64>> {
            Ok(match t {
                Some(t) => t.clone().try_into_vec_as::<f32>()?.into_iter().map(f64::from).collect(),
                None => vec![f64::NAN; seeds],
            })
        };
        Ok(Self {
            critic: per_seed(stats.map(|s| &s.critic_loss))?,
            actor: per_seed(stats.and_then(|s| s.actor_loss.as_ref()))?,
            alpha: per_seed(stats.and_then(|s| s.alpha.as_ref()))?,
            entropy: per_seed(stats.and_then(|s| s.entropy.as_ref()))?,
            epsilon: per_seed(stats.and_then(|s| s.epsilon.as_ref()))?,
            q_mean: per_seed(stats.and_then(|s| s.q_mean.as_ref()))?,
            has_actor: stats.is_some_and(|s| s.actor_loss.is_some()),
        })
    }

    /// Stops a training whose losses turned non-finite for a seed still reported on.
    pub(super) fn ensure_finite(&self, logs: &[SeedLog], seeds: &[u64], updates: u64) -> Result<()> {
        for (k, log) in logs.iter().enumerate() {
            if log.active && !(self.critic[k].is_finite() && (self.actor[k].is_finite() || !self.has_actor)) {
                let which = if seeds.len() > 1 { format!(" (seed {})", seeds[k]) } else { String::new() };
                bail!(
                    "training diverged{which} after {updates} updates: critic loss {}, actor loss {}; the last good checkpoint is kept",
                    self.critic[k],
                    self.actor[k]
                );
            }
        }
        Ok(())
    }
}

/// Episode statistics summed on the device between two read-backs: per environment the
/// running team reward terms of its current episode, per seed the sums over the episodes that
/// ended (see [`acc`]).
pub(super) struct EpisodeStats {
    pub(super) seeds: usize,
    pub(super) envs: usize,
    /// `[S E, 3]` R_F, R_L, R_c so far in each environment's episode.
    pub(super) ep_terms: Tensor<2>,
    /// `[S, ACC]` sums since the last read-back.
    pub(super) totals: Tensor<2>,
}

impl EpisodeStats {
    /// Zero sums for `seeds` seeds of `envs` environments each.
    pub(super) fn new(seeds: usize, envs: usize, device: &Device) -> Self {
        Self {
            seeds,
            envs,
            ep_terms: Tensor::zeros([seeds * envs, 3], device),
            totals: Tensor::zeros([seeds, acc::LEN], device),
        }
    }

    /// Adds one lockstep step: its reward terms, and the episodes that ended in it.
    pub(super) fn add(&mut self, out: &StepOutput) {
        let (ns, e) = (self.seeds, self.envs);
        let se = ns * e;
        let done = out.done.clone().reshape([se, 1]);
        self.ep_terms = self.ep_terms.clone() + out.terms.clone().sum_dim(1).reshape([se, NUM_TERMS]).narrow(1, 0, 3);
        let ep = out.episode.clone();
        let col = |k: usize| ep.clone().narrow(1, k, 1);
        let row = Tensor::cat(
            vec![
                done.clone(),
                col(info::RETURN),
                col(info::COMPLETED),
                col(info::CRASHES).greater_elem(0.0).float(),
                col(info::ENERGY),
                self.ep_terms.clone(),
            ],
            1,
        ) * done.clone();
        self.totals = self.totals.clone() + row.reshape([ns, e, acc::LEN]).sum_dim(1).reshape([ns, acc::LEN]);
        self.ep_terms = self.ep_terms.clone() * (done.neg() + 1.0);
    }

    /// Adds the sums since the last read-back (one read-back of `[S, ACC]`) to each seed's
    /// log, and starts the sums afresh.
    pub(super) fn read_into(&mut self, logs: &mut [SeedLog]) -> Result<()> {
        let device = self.totals.device();
        let totals = std::mem::replace(&mut self.totals, Tensor::zeros([self.seeds, acc::LEN], &device));
        let delta = totals.try_into_vec_as::<f32>()?;
        for (log, delta) in logs.iter_mut().zip(delta.chunks(acc::LEN)) {
            log.now.iter_mut().zip(delta).for_each(|(a, d)| *a += f64::from(*d));
        }
        Ok(())
    }
}
