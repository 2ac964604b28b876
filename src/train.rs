//! The lockstep training loop (paper Algorithm 1): act -> step -> store -> update over E
//! environments. Episode statistics accumulate on the device and are read back once per
//! `SYNC_STEPS` lockstep steps (progress, logging, stopping); `act` and `update` never read back.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::tensor::{Device, Tensor};
use indicatif::{ProgressBar, ProgressStyle};

use crate::algo::{Learner, load_learner, new_learner};
use crate::config::Config;
use crate::env::{BatchedEnv, Engine, NUM_TERMS, info};
pub use crate::log::metrics::LogRow;
use crate::oracle::{Policy, RandomPolicy};
use crate::replay::{Batch, ReplayBuffer};

/// Lockstep steps between two read-backs of the episode counters.
const SYNC_STEPS: usize = 8;

/// Indices into the device-side accumulator `[ACC]`.
mod acc {
    pub const EPISODES: usize = 0;
    pub const RETURN: usize = 1;
    pub const COMPLETED: usize = 2;
    pub const CRASHED: usize = 3;
    pub const ENERGY: usize = 4;
    /// R_F, R_L, R_c follow.
    pub const TERMS: usize = 5;
    pub const LEN: usize = 8;
}

/// Puts `dir/checkpoint.old` back as `dir/checkpoint` when a run was killed between the two
/// renames of [`write_checkpoint`] (the old one moved aside, the new one not yet in place).
pub fn recover_checkpoint(dir: &Path) -> Result<()> {
    let (old, target) = (dir.join("checkpoint.old"), dir.join("checkpoint"));
    if !target.exists() && old.join("meta.json").is_file() {
        std::fs::rename(&old, &target).context("restoring the previous checkpoint")?;
    }
    Ok(())
}

/// Writes a checkpoint of `learner` to `dir/checkpoint` atomically: into `checkpoint.tmp`, then
/// swapped in, so that a killed run always leaves the last complete checkpoint (as
/// `checkpoint`, or as `checkpoint.old` for [`recover_checkpoint`]).
pub fn write_checkpoint(learner: &dyn Learner, dir: &Path, counts: Counts) -> Result<()> {
    recover_checkpoint(dir)?;
    let tmp = dir.join("checkpoint.tmp");
    let old = dir.join("checkpoint.old");
    let target = dir.join("checkpoint");
    for d in [&tmp, &old] {
        if d.exists() {
            std::fs::remove_dir_all(d).with_context(|| format!("removing {}", d.display()))?;
        }
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    learner.save(&tmp)?;
    let meta = serde_json::json!({
        "algorithm": learner.algorithm().name(),
        "episodes": counts.episodes,
        "updates": counts.updates,
        "transitions": counts.transitions,
        "seconds": counts.seconds,
    });
    std::fs::write(tmp.join("meta.json"), meta.to_string()).context("writing meta.json")?;
    if target.exists() {
        std::fs::rename(&target, &old).context("moving the previous checkpoint aside")?;
    }
    std::fs::rename(&tmp, &target).context("moving the new checkpoint in place")?;
    if old.exists() {
        std::fs::remove_dir_all(&old).context("removing the previous checkpoint")?;
    }
    Ok(())
}

/// How far a training has come.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counts {
    /// Episodes finished (all environments).
    pub episodes: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Transitions collected (all environments).
    pub transitions: u64,
    /// Training wall time so far, s (over every resumed part).
    pub seconds: f64,
}

/// Where a training starts: a learner restored from a checkpoint with the counts it had reached,
/// or a fresh one at zero.
pub struct Resume {
    /// The learner (networks, targets, temperature, optimizer states).
    pub learner: Box<dyn Learner>,
    /// Its counts.
    pub counts: Counts,
}

impl Resume {
    /// A fresh learner of `cfg.algorithm` at zero.
    pub fn fresh(cfg: &Config, device: &Device) -> Self {
        Self { learner: new_learner(cfg, device), counts: Counts::default() }
    }
}

/// Reads `dir/checkpoint` (written by [`write_checkpoint`]) for a run of `cfg`.
pub fn read_checkpoint(cfg: &Config, dir: &Path, device: &Device) -> Result<Resume> {
    recover_checkpoint(dir)?;
    let ckpt = dir.join("checkpoint");
    let meta_path = ckpt.join("meta.json");
    let text = std::fs::read_to_string(&meta_path)
        .with_context(|| format!("no checkpoint to resume from: cannot read {}", meta_path.display()))?;
    let meta: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("corrupt checkpoint metadata {}", meta_path.display()))?;
    let count = |key: &str| {
        meta[key]
            .as_u64()
            .with_context(|| format!("corrupt checkpoint metadata {}: no `{key}` count", meta_path.display()))
    };
    let algorithm = meta["algorithm"].as_str().unwrap_or("masac");
    if algorithm != cfg.algorithm.name() {
        bail!(
            "the checkpoint in {} was trained with {algorithm}, but the config names {}",
            ckpt.display(),
            cfg.algorithm.name()
        );
    }
    let learner = load_learner(cfg, device, &ckpt, false)?;
    let counts = Counts {
        episodes: count("episodes")?,
        updates: count("updates")?,
        transitions: meta["transitions"].as_u64().unwrap_or(0),
        seconds: meta["seconds"].as_f64().unwrap_or(0.0),
    };
    Ok(Resume { learner, counts })
}

/// Trains `cfg.algorithm` on `cfg` until `episodes` episodes have finished (counting those of `resume`,
/// which may also hold a fresh learner at episode 0); calls `on_row` with each log row and the
/// learner at that point and, when
/// `checkpoints` names a folder, writes a checkpoint there every
/// `train.checkpoint_every_episodes` episodes and at the end.
#[allow(clippy::too_many_arguments)]
pub fn train(
    cfg: &Config,
    seed: u64,
    device: &Device,
    engine: Engine,
    episodes: usize,
    progress: bool,
    checkpoints: Option<&Path>,
    resume: Option<Resume>,
    mut on_row: impl FnMut(&LogRow, &dyn Learner) -> Result<()>,
) -> Result<Box<dyn Learner>> {
    let t = &cfg.train;
    let counts = resume.as_ref().map_or(Counts::default(), |r| r.counts);
    let first = counts.episodes;
    // A resumed run goes on with fresh layouts, not the ones its first part already saw.
    let env_seed = if first == 0 { seed } else { crate::env::layout::SplitMix64::keyed(&[seed, first]).next_u64() };
    let mut env = BatchedEnv::new(cfg, t.envs, env_seed, device, engine)?;
    let (e, n, d) = (t.envs, env.params().n_uavs, env.params().obs_dim());
    let m = env.params().n_tasks as f64;
    let mut learner = match resume {
        Some(r) => r.learner,
        None => new_learner(cfg, device),
    };
    let on_policy = learner.on_policy();
    // Updates start once the buffer holds the warm-up transitions (Algorithm 1, line 11), which
    // random actions collect; after a resume the restored policy collects them (the buffer is
    // not saved). On-policy learners keep no buffer.
    let warmup = if on_policy { 0 } else { t.warmup_transitions };
    let random_warmup = if first == 0 { warmup } else { 0 };
    let mut buffer = (!on_policy).then(|| ReplayBuffer::new(t.buffer_capacity, n, d, device));
    let bar = if progress { ProgressBar::new(episodes as u64) } else { ProgressBar::hidden() };
    bar.set_position(first.min(episodes as u64));
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} train [{elapsed_precise}] {wide_bar} {pos}/{len} episodes ({eta} left) {msg}",
        )
        .expect("valid template"),
    );
    let start = Instant::now();
    let mut obs = env.observe();
    // Per-env running sums of the team reward terms in the current episode [E, 3].
    let mut ep_terms = Tensor::<2>::zeros([e, 3], device);
    // Episode sums on the device since the last read-back, added into f64 host sums there.
    let mut totals = Tensor::<1>::zeros([acc::LEN], device);
    let mut now = vec![0.0f64; acc::LEN];
    let mut last_row = vec![0.0f64; acc::LEN];
    let mut stats = None;
    let (mut updates, mut steps, mut transitions) = (counts.updates, 0usize, counts.transitions);
    let after = |every: usize| (first / every as u64 + 1) * every as u64;
    let mut next_row = after(t.log_every_episodes);
    let mut next_checkpoint = after(t.checkpoint_every_episodes);
    if first >= episodes as u64 {
        return Ok(learner);
    }
    loop {
        let stored = buffer.as_ref().map_or(0, ReplayBuffer::len);
        learner.set_progress(transitions);
        let actions =
            if stored < random_warmup { RandomPolicy.act(&env, &obs) } else { learner.act(obs.clone(), true) };
        let out = env.step(actions.clone());
        transitions += e as u64;
        let step = Batch::transition(obs, actions, &out);
        match &mut buffer {
            // On-policy: the learner collects its rollout and updates when it is complete.
            None => {
                if let Some(s) = learner.update_on_policy(&step, &out.done) {
                    stats = Some(s);
                    updates += 1;
                }
            }
            Some(buffer) => {
                buffer.push(&step);
                if buffer.len() >= warmup.max(t.batch_size) {
                    for _ in 0..t.updates_per_step {
                        stats = Some(learner.update(&buffer.sample(t.batch_size)));
                        updates += 1;
                    }
                }
            }
        }
        // Episode statistics, on the device.
        let done = out.done.clone().reshape([e, 1]);
        ep_terms = ep_terms + out.terms.clone().sum_dim(1).reshape([e, NUM_TERMS]).narrow(1, 0, 3);
        let ep = out.episode.clone();
        let col = |k: usize| ep.clone().narrow(1, k, 1);
        let row = Tensor::cat(
            vec![
                done.clone(),
                col(info::RETURN),
                col(info::COMPLETED),
                col(info::CRASHES).greater_elem(0.0).float(),
                col(info::ENERGY),
                ep_terms.clone(),
            ],
            1,
        ) * done.clone();
        totals = totals + row.sum_dim(0).reshape([acc::LEN]);
        ep_terms = ep_terms * (done.neg() + 1.0);
        obs = out.obs;
        steps += 1;
        if steps % SYNC_STEPS != 0 {
            continue;
        }
        let delta = totals.try_into_vec_as::<f32>()?;
        totals = Tensor::<1>::zeros([acc::LEN], device);
        now.iter_mut().zip(delta).for_each(|(a, d)| *a += f64::from(d));
        let finished = first + now[acc::EPISODES] as u64;
        bar.set_position(finished.min(episodes as u64));
        let stop = finished >= episodes as u64;
        let row_due = finished >= next_row || stop;
        let checkpoint_due = checkpoints.is_some() && (finished >= next_checkpoint || stop);
        if !(row_due || checkpoint_due) {
            continue;
        }
        // Losses are read back only here, once per row or checkpoint; a non-finite one stops
        // the run before anything is logged or saved, so the last checkpoint stays good.
        let read = |t: &Tensor<1>| f64::from(t.clone().into_scalar::<f32>());
        let opt = |t: &Option<Tensor<1>>| t.as_ref().map_or(f64::NAN, read);
        let (alpha, critic_loss, actor_loss, entropy) = match &stats {
            Some(s) => (opt(&s.alpha), read(&s.critic_loss), opt(&s.actor_loss), opt(&s.entropy)),
            None => (f64::NAN, f64::NAN, f64::NAN, f64::NAN),
        };
        let has_actor = stats.as_ref().is_some_and(|s| s.actor_loss.is_some());
        if stats.is_some() && !(critic_loss.is_finite() && (actor_loss.is_finite() || !has_actor)) {
            bail!(
                "training diverged after {updates} updates: critic loss {critic_loss}, actor loss {actor_loss}{}",
                checkpoints.map_or(String::new(), |d| format!("; the last good checkpoint is kept in {}", d.display()))
            );
        }
        if row_due {
            let count = now[acc::EPISODES] - last_row[acc::EPISODES];
            let mean = |k: usize| if count > 0.0 { (now[k] - last_row[k]) / count } else { f64::NAN };
            let row = LogRow {
                episodes: finished,
                row_episodes: count as u64,
                mean_return: mean(acc::RETURN),
                r_f: mean(acc::TERMS),
                r_l: mean(acc::TERMS + 1),
                r_c: mean(acc::TERMS + 2),
                energy_j: mean(acc::ENERGY),
                completion_rate: mean(acc::COMPLETED) / m,
                crash_rate: mean(acc::CRASHED),
                alpha,
                critic_loss,
                actor_loss,
                entropy,
                updates,
                seconds: counts.seconds + start.elapsed().as_secs_f64(),
            };
            bar.set_message(format!("return {:.1} completion {:.3}", row.mean_return, row.completion_rate));
            on_row(&row, learner.as_ref())?;
            last_row.clone_from(&now);
            next_row = after_now(next_row, t.log_every_episodes, finished);
        }
        if let (true, Some(dir)) = (checkpoint_due, checkpoints) {
            let seconds = counts.seconds + start.elapsed().as_secs_f64();
            write_checkpoint(learner.as_ref(), dir, Counts { episodes: finished, updates, transitions, seconds })?;
            next_checkpoint = after_now(next_checkpoint, t.checkpoint_every_episodes, finished);
        }
        if stop {
            break;
        }
    }
    bar.finish_and_clear();
    Ok(learner)
}

/// The first multiple of `every` (counting on from `next`) beyond `finished`.
fn after_now(mut next: u64, every: usize, finished: u64) -> u64 {
    while next <= finished {
        next += every as u64;
    }
    next
}

/// The greedy policy of a trained learner (evaluation: the most probable action).
pub struct Greedy<'a>(pub &'a dyn Learner);

impl Policy for Greedy<'_> {
    fn act(&mut self, _env: &BatchedEnv, obs: &Tensor<3>) -> Tensor<2, burn::tensor::Int> {
        self.0.act(obs.clone(), false)
    }
}
