//! The exact checkpoint of a training: everything the loop holds between two lockstep steps
//! that a learner's own checkpoint does not (the environments' states and layout counters, the
//! observations' source, the replay ring, the random streams' positions, the episode sums and
//! log bookkeeping, the counters and the last update's statistics), so that a resumed run goes
//! on exactly as if it had never stopped. Written as a [`StateFile`] inside the checkpoint
//! folder, covered by its checksums.

use anyhow::{Context, Result};
use burn::tensor::{Tensor, TensorData};
use serde_json::{Value, json};

use super::stats::SeedLog;
use super::{Counters, Training};
use crate::algo::UpdateStats;
use crate::env::HostState;
use crate::rng::SeedStreams;
use crate::state_file::StateFile;

/// The environments' layout seeds an exact checkpoint of `seeds` seeds recorded.
pub(super) fn env_seeds(file: &StateFile, seeds: usize) -> Result<Vec<u64>> {
    let v: Vec<u64> = serde_json::from_value(file.meta["env_seeds"].clone()).context("exact checkpoint: env_seeds")?;
    anyhow::ensure!(v.len() == seeds, "exact checkpoint: {} environment seeds for {seeds} seeds", v.len());
    Ok(v)
}

/// Whether the replay buffer of an exact checkpoint keeps expert actions.
pub(super) fn keeps_expert(file: &StateFile) -> bool {
    file.meta["replay"]["expert"].as_bool().unwrap_or(false)
}

/// A stream's position as JSON.
fn position(streams: &SeedStreams) -> Value {
    let (epochs, draws) = streams.position();
    json!({ "epochs": epochs, "draws": draws })
}

/// Puts `streams` where `saved` (from [`position`]) says.
fn seek(streams: &SeedStreams, saved: &Value, what: &str) -> Result<()> {
    let epochs: Vec<u64> =
        serde_json::from_value(saved["epochs"].clone()).with_context(|| format!("exact checkpoint: {what} epochs"))?;
    let draws = saved["draws"].as_u64().with_context(|| format!("exact checkpoint: {what} draws"))?;
    anyhow::ensure!(epochs.len() == streams.len(), "exact checkpoint: {what} has {} seeds", epochs.len());
    streams.seek(&epochs, draws);
    Ok(())
}

/// The f32 fields of [`HostState`], by name.
fn env_fields(h: &mut HostState) -> [(&'static str, &mut Vec<f32>); 13] {
    [
        ("env.pos", &mut h.pos),
        ("env.vel", &mut h.vel),
        ("env.free", &mut h.free),
        ("env.crashed", &mut h.crashed),
        ("env.bound_task", &mut h.bound_task),
        ("env.task_pos", &mut h.task_pos),
        ("env.task_open", &mut h.task_open),
        ("env.obstacles", &mut h.obstacles),
        ("env.base", &mut h.base),
        ("env.steps", &mut h.steps),
        ("env.ep_return", &mut h.ep_return),
        ("env.ep_energy", &mut h.ep_energy),
        ("env.layouts", &mut h.layouts),
    ]
}

/// The statistics of [`UpdateStats`], by name (`critic_loss` always there).
const STATS: [&str; 6] = ["critic_loss", "actor_loss", "alpha", "entropy", "epsilon", "q_mean"];

/// A host vector of f32 from a tensor.
fn host(t: &Tensor<1>) -> Result<Vec<f32>> {
    Ok(t.clone().try_into_vec_as::<f32>()?)
}

/// The bit patterns of f64 sums (kept exactly, where JSON might round).
fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

impl Training<'_> {
    /// The exact checkpoint of this moment (a read-back step, outside a rollout).
    pub(super) fn snapshot(&mut self) -> Result<StateFile> {
        let c = &self.counters;
        let logs: Vec<Value> =
            self.logs.iter().map(|l| json!({ "first": l.first, "next_row": l.next_row, "active": l.active })).collect();
        let replay = match &mut self.buffer {
            Some(b) => Some((b.keeps_expert(), b.to_host()?)),
            None => None,
        };
        let stats =
            self.stats.as_ref().map(|s| STATS.iter().copied().filter(|&k| stat(s, k).is_some()).collect::<Vec<_>>());
        let mut file = StateFile::new(json!({
            "target": self.spec.episodes,
            "counters": {
                "updates": c.updates,
                "transitions": c.transitions,
                "steps": c.steps,
                "furthest": c.furthest,
                "next_checkpoint": c.next_checkpoint,
                "random_warmup": c.random_warmup,
            },
            "env_seeds": self.env_seeds,
            "streams": {
                "learner": position(self.learner.streams()),
                "warmup": position(&self.warmup_actions),
                "replay": self.buffer.as_ref().map(|b| position(b.streams())),
            },
            "logs": logs,
            "replay": replay.as_ref().map(|(expert, r)| json!({ "expert": expert, "head": r.head, "len": r.len })),
            "stats": stats,
        }));
        let mut env = self.env.snapshot();
        file.put_u64("env.resets", env.resets.clone());
        for (name, values) in env_fields(&mut env) {
            file.put_f32(name, std::mem::take(values));
        }
        file.put_f32("episodes.ep_terms", self.episode_stats.ep_terms.clone().try_into_vec_as::<f32>()?);
        file.put_f32("episodes.totals", self.episode_stats.totals.clone().try_into_vec_as::<f32>()?);
        file.put_u64("logs.now", self.logs.iter().flat_map(|l| bits(&l.now)).collect());
        file.put_u64("logs.last_row", self.logs.iter().flat_map(|l| bits(&l.last_row)).collect());
        if let Some((_, r)) = replay {
            for (name, values) in r.fields {
                file.put_f32(&format!("replay.{name}"), values);
            }
        }
        if let Some(s) = &self.stats {
            for k in STATS {
                if let Some(t) = stat(s, k) {
                    file.put_f32(&format!("stats.{k}"), host(t)?);
                }
            }
        }
        Ok(file)
    }

    /// Puts this freshly started training where the exact checkpoint `file` of the same
    /// config and seeds left it.
    pub(super) fn restore(&mut self, mut file: StateFile) -> Result<()> {
        let meta = file.meta.clone();
        let ns = self.spec.seeds.len();
        let device = self.spec.device.clone();
        let c = &meta["counters"];
        let num = |v: &Value, what: &str| v.as_u64().with_context(|| format!("exact checkpoint: no {what}"));
        self.counters = Counters {
            updates: num(&c["updates"], "updates")?,
            transitions: num(&c["transitions"], "transitions")?,
            steps: num(&c["steps"], "steps")?,
            furthest: num(&c["furthest"], "furthest")?,
            next_checkpoint: num(&c["next_checkpoint"], "next_checkpoint")?,
            random_warmup: usize::try_from(num(&c["random_warmup"], "random_warmup")?)?,
        };
        // The environments.
        let n_envs = self.env.n_envs();
        let mut env = HostState::new(self.env.params(), n_envs);
        env.resets = file.take_u64("env.resets", n_envs)?;
        for (name, values) in env_fields(&mut env) {
            let len = values.len();
            *values = file.take_f32(name, len)?;
        }
        self.env.load(env);
        self.obs = self.env.observe();
        // The episode sums and the log bookkeeping.
        let es = &mut self.episode_stats;
        let terms = file.take_f32("episodes.ep_terms", es.ep_terms.dims().iter().product())?;
        es.ep_terms = Tensor::from_data(TensorData::new(terms, es.ep_terms.dims()), &device);
        let totals = file.take_f32("episodes.totals", es.totals.dims().iter().product())?;
        es.totals = Tensor::from_data(TensorData::new(totals, es.totals.dims()), &device);
        let width = self.logs[0].now.len();
        let now = file.take_u64("logs.now", ns * width)?;
        let last = file.take_u64("logs.last_row", ns * width)?;
        let saved_logs = meta["logs"].as_array().filter(|l| l.len() == ns).context("exact checkpoint: logs")?;
        // Resumed to another episode count, a seed trains on while it is short of it (one that
        // had reached the stopped run's count, or its completion goal, goes on too).
        let target = self.spec.episodes as u64;
        let same_target = meta["target"].as_u64() == Some(target);
        for (k, (log, saved)) in self.logs.iter_mut().zip(saved_logs).enumerate() {
            let range = k * width..(k + 1) * width;
            *log = SeedLog {
                first: num(&saved["first"], "logs.first")?,
                now: now[range.clone()].iter().map(|&b| f64::from_bits(b)).collect(),
                last_row: last[range].iter().map(|&b| f64::from_bits(b)).collect(),
                next_row: num(&saved["next_row"], "logs.next_row")?,
                active: saved["active"].as_bool().context("exact checkpoint: logs.active")?,
            };
            if !same_target {
                log.active = log.finished() < target;
            }
        }
        // The random streams.
        seek(self.learner.streams(), &meta["streams"]["learner"], "the learner's stream")?;
        seek(&self.warmup_actions, &meta["streams"]["warmup"], "the warm-up stream")?;
        // The replay ring.
        match (&mut self.buffer, meta["replay"].is_null()) {
            (Some(buffer), false) => {
                seek(buffer.streams(), &meta["streams"]["replay"], "the replay stream")?;
                let r = &meta["replay"];
                let (head, len) = (num(&r["head"], "replay.head")? as usize, num(&r["len"], "replay.len")? as usize);
                buffer.load_host(head, len, |name, n| file.take_f32(&format!("replay.{name}"), n))?;
            }
            (None, true) => {}
            _ => anyhow::bail!("exact checkpoint: its replay buffer does not match this learner's"),
        }
        // The last update's statistics.
        self.stats = match meta["stats"].as_array() {
            None => None,
            Some(present) => {
                let mut take = |k: &str| -> Result<Option<Tensor<1>>> {
                    if !present.iter().any(|p| p == k) {
                        return Ok(None);
                    }
                    let key = format!("stats.{k}");
                    // One value per seed, as the rows read them.
                    let v = file.take_f32(&key, ns)?;
                    Ok(Some(Tensor::from_data(TensorData::new(v, [ns]), &device)))
                };
                Some(UpdateStats {
                    critic_loss: take("critic_loss")?.context("exact checkpoint: no stats.critic_loss")?,
                    actor_loss: take("actor_loss")?,
                    alpha: take("alpha")?,
                    entropy: take("entropy")?,
                    epsilon: take("epsilon")?,
                    q_mean: take("q_mean")?,
                })
            }
        };
        Ok(())
    }
}

/// The statistic `k` of `s`.
fn stat<'s>(s: &'s UpdateStats, k: &str) -> Option<&'s Tensor<1>> {
    match k {
        "critic_loss" => Some(&s.critic_loss),
        "actor_loss" => s.actor_loss.as_ref(),
        "alpha" => s.alpha.as_ref(),
        "entropy" => s.entropy.as_ref(),
        "epsilon" => s.epsilon.as_ref(),
        _ => s.q_mean.as_ref(),
    }
}
