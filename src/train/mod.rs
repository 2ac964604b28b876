//! The lockstep training loop (paper Algorithm 1) over E environments per seed, for one seed or
//! several seeds trained as one batch, as named phases of one lockstep step: act, step, learn
//! (store and update), tally; every `SYNC_STEPS` steps a read-back of the episode statistics
//! and the report (rows, checkpoints, ends, and the stop a signal asked for). `act` and `learn`
//! never read back. A stop writes an exact checkpoint (`state.rs`) from which the run goes on as
//! if it had never stopped.

use std::time::Instant;

use anyhow::Result;
use burn::tensor::{Device, Tensor};
use indicatif::ProgressBar;

use crate::algo::{Learner, UpdateStats};
use crate::checkpoint::{Counts, Resume};
use crate::config::Config;
use crate::env::{BatchedEnv, Engine, NUM_ACTIONS};
pub use crate::log::metrics::LogRow;
use crate::oracle::{OraclePolicy, Policy};
use crate::replay::{Batch, ReplayBuffer};
use crate::rng::{Purpose, SeedStreams};
use crate::signals::Interrupted;

mod needs;
mod progress;
mod sink;
mod state;
mod stats;

pub use needs::{MAX_BATCH_SEEDS, Needs, check_fits};
use progress::{PhaseClock, progress_bar, say};
pub use sink::{Phase, Phases, Sink, SoloSink};
use stats::{EpisodeStats, Losses, SeedLog};

/// Lockstep steps between two read-backs of the episode counters.
const SYNC_STEPS: usize = 8;

/// A training: the config, the seeds of its batch (see [`crate::rng`]), where it runs, how far
/// (episodes per seed) and whether it draws a progress bar.
#[derive(Clone, Copy)]
pub struct Spec<'a> {
    /// The config.
    pub cfg: &'a Config,
    /// The seeds trained as one batch.
    pub seeds: &'a [u64],
    /// The device.
    pub device: &'a Device,
    /// The environment engine.
    pub engine: Engine,
    /// Episodes each seed trains to.
    pub episodes: usize,
    /// A progress bar and progress lines on stderr.
    pub progress: bool,
}

/// The first multiple of `every` after `first`.
fn first_multiple_after(first: u64, every: usize) -> u64 {
    (first / every as u64 + 1) * every as u64
}

/// The layout seeds of a part's environments: a seed that starts afresh keeps its own, a resumed
/// one goes on with fresh layouts and random numbers, not those its first part already saw.
fn env_seeds(seeds: &[u64], firsts: &[u64]) -> Vec<u64> {
    seeds
        .iter()
        .zip(firsts)
        .map(|(&s, &f)| if f == 0 { s } else { crate::rng::SplitMix64::keyed(&[s, f]).next_u64() })
        .collect()
}

/// The replay buffer of `seeds` (resumed at `firsts` episodes) for `n` UAVs with `d`
/// observation values, keeping the layout rows of length `layouts` where the critics need them.
fn replay_buffer(
    cfg: &Config,
    seeds: &[u64],
    firsts: &[u64],
    (n, d): (usize, usize),
    layouts: Option<usize>,
    device: &Device,
) -> ReplayBuffer {
    let streams = SeedStreams::new(seeds, Purpose::Replay);
    streams.restart(firsts);
    let buffer = ReplayBuffer::new(cfg.replay_pace().buffer_capacity, n, d, streams, device);
    match layouts {
        Some(len) => buffer.keeping_layouts(len),
        None => buffer,
    }
}

/// What falls due at a read-back of the episode statistics.
struct Due {
    /// Episodes finished per seed.
    finished: Vec<u64>,
    /// Seeds that reached the target in this read-back (they end).
    stops: Vec<bool>,
    /// Seeds whose row is due (every `train.log_every_episodes`, and at their end).
    rows: Vec<bool>,
    /// Episodes of the furthest seed still trained.
    furthest: u64,
    /// Whether the periodic checkpoint is due (never together with an end: the end writes its own).
    checkpoint: bool,
}

impl Due {
    /// What is due for `logs`, trained to `target` episodes (every seed still trained ends when
    /// `out_of_time`), with the next periodic checkpoint at `next_checkpoint` episodes of the
    /// furthest seed.
    fn of(logs: &[SeedLog], target: u64, next_checkpoint: u64, out_of_time: bool) -> Self {
        let finished: Vec<u64> = logs.iter().map(SeedLog::finished).collect();
        let stops: Vec<bool> =
            logs.iter().zip(&finished).map(|(l, &f)| l.active && (f >= target || out_of_time)).collect();
        let rows = logs
            .iter()
            .zip(&finished)
            .zip(&stops)
            .map(|((l, &f), &stop)| l.active && (f >= l.next_row || stop))
            .collect();
        let furthest = logs.iter().zip(&finished).filter(|(l, _)| l.active).map(|(_, &f)| f).max().unwrap_or(0);
        let checkpoint = furthest >= next_checkpoint && stops.iter().all(|s| !s);
        Self { finished, stops, rows, furthest, checkpoint }
    }

    /// Whether anything is due.
    fn any(&self) -> bool {
        self.rows.contains(&true) || self.checkpoint || self.stops.contains(&true)
    }
}

/// The counters of a training (over every part of a resumed run, but `steps`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Counters {
    /// Gradient updates.
    updates: u64,
    /// Transitions collected per seed.
    transitions: u64,
    /// Lockstep steps of this part (read-backs fall on multiples of `SYNC_STEPS`).
    steps: u64,
    /// Episodes of the furthest seed still trained, at the last read-back.
    furthest: u64,
    /// The furthest seed's episodes at which the next periodic checkpoint falls.
    next_checkpoint: u64,
    /// Transitions collected by uniformly random actions before the policy acts.
    random_warmup: usize,
}

/// The state of a training between two lockstep steps: everything the phases read and write.
struct Training<'a> {
    spec: Spec<'a>,
    needs: Needs,
    /// The environments' layout seeds (one per seed of the batch).
    env_seeds: Vec<u64>,
    env: BatchedEnv,
    obs: Tensor<3>,
    learner: Box<dyn Learner>,
    buffer: Option<ReplayBuffer>,
    warmup_actions: SeedStreams,
    episode_stats: EpisodeStats,
    logs: Vec<SeedLog>,
    /// The last update's statistics (read back at rows only).
    stats: Option<UpdateStats>,
    counters: Counters,
    /// Wall time of the parts before this one, s.
    base_seconds: f64,
    start: Instant,
    bar: ProgressBar,
}

/// What the act phase chose: the actions, the oracle's labels while the actors learn from
/// them, and how they do.
struct Chosen {
    actions: Tensor<2, burn::tensor::Int>,
    expert: Option<Tensor<2, burn::tensor::Int>>,
    guidance: Guidance,
}

/// How the actors learn from the oracle at a lockstep step.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Guidance {
    /// By their own objective alone.
    Alone,
    /// By imitating it (DAgger, `train.imitation_episodes`): it acts for a share of the UAVs.
    Imitate,
    /// By their own objective plus this weight times the cross-entropy of its labels
    /// (`train.imitation_anchor_episodes`); the actors act.
    Anchor(f32),
}

impl<'a> Training<'a> {
    /// The training of `spec` from `resume`: fresh environments and buffer after a light
    /// checkpoint (a resumed seed goes on with fresh layouts and random numbers), or the very
    /// state a stop left after an exact one (`state.rs`).
    fn start(spec: Spec<'a>, resume: Resume) -> Result<Self> {
        let (cfg, seeds, device) = (spec.cfg, spec.seeds, spec.device);
        let t = &cfg.train;
        let ns = seeds.len();
        anyhow::ensure!(resume.counts.len() == ns, "one count per seed is needed");
        let needs = Needs::of(cfg)?;
        anyhow::ensure!(
            (needs.on_policy, needs.layouts.is_some()) == (resume.learner.on_policy(), resume.learner.needs_layouts()),
            "the {} learner does not train as its config says (on-policy or entity critics)",
            cfg.learner_label()
        );
        check_fits(cfg, ns, spec.engine)?;
        let target = spec.episodes as u64;
        let firsts: Vec<u64> = resume.counts.iter().map(|c| c.episodes).collect();
        let base = resume.counts[0];
        let p = cfg.env_params()?;
        let (n, d) = (p.n_uavs, p.obs_dim());
        let e = cfg.envs();
        let mut exact = resume.exact;
        let env_seeds = match &exact {
            Some(file) => state::env_seeds(file, ns)?,
            None => env_seeds(seeds, &firsts),
        };
        let env = BatchedEnv::with_seeds(&p, e, &env_seeds, device, spec.engine)?;
        let learner = resume.learner;
        learner.streams().restart(&firsts);
        let warmup_actions = SeedStreams::new(seeds, Purpose::Warmup);
        warmup_actions.restart(&firsts);
        let furthest = firsts.iter().copied().max().unwrap_or(0);
        let keeps_expert = match &exact {
            Some(file) => state::keeps_expert(file),
            None => furthest < needs.imitation + needs.anchor,
        };
        let buffer = (!needs.on_policy).then(|| {
            let buffer = replay_buffer(cfg, seeds, &firsts, (n, d), needs.layouts, device);
            if keeps_expert { buffer.keeping_expert() } else { buffer }
        });
        let bar = progress_bar(spec.progress, target * ns as u64, firsts.iter().map(|&f| f.min(target)).sum());
        let logs = firsts
            .iter()
            .map(|&first| SeedLog::new(first, first_multiple_after(first, t.log_every_episodes), target))
            .collect();
        // Updates start once the buffer holds the warm-up transitions, which random actions
        // collect; after a light resume (or from `--init-from`) the restored policy collects
        // them (the buffer is not saved there).
        let random_warmup = if resume.random_warmup { needs.warmup } else { 0 };
        let counters = Counters {
            updates: base.updates,
            transitions: base.transitions,
            steps: 0,
            furthest,
            next_checkpoint: first_multiple_after(
                firsts.iter().copied().filter(|&f| f < target).max().unwrap_or(0),
                t.checkpoint_every_episodes,
            ),
            random_warmup,
        };
        let mut run = Self {
            spec,
            needs,
            env_seeds,
            obs: env.observe(),
            env,
            learner,
            buffer,
            warmup_actions,
            episode_stats: EpisodeStats::new(ns, e, device),
            logs,
            stats: None,
            counters,
            base_seconds: base.seconds,
            start: Instant::now(),
            bar,
        };
        if let Some(file) = exact.take() {
            run.restore(file)?;
            run.bar.set_position(run.logs.iter().map(|l| l.finished().min(target)).sum());
        }
        Ok(run)
    }

    /// Whether every seed has reached its target.
    fn done(&self) -> bool {
        self.logs.iter().all(|l| !l.active)
    }

    /// How the actors learn from the oracle now, by the furthest seed's finished episodes:
    /// imitating it during the first `train.imitation_episodes`, then pulled toward it with a
    /// weight falling linearly to 0 over `train.imitation_anchor_episodes`, then alone.
    fn guidance(&self) -> Guidance {
        let (f, imitation, anchor) = (self.counters.furthest, self.needs.imitation, self.needs.anchor);
        if self.buffer.is_none() || f >= imitation + anchor {
            Guidance::Alone
        } else if f < imitation {
            Guidance::Imitate
        } else {
            let left = 1.0 - (f - imitation) as f64 / anchor as f64;
            Guidance::Anchor((self.spec.cfg.train.imitation_anchor_weight * left) as f32)
        }
    }

    /// Act: the actions of every environment, as one batched forward pass (the oracle's mixed
    /// in while imitating, uniformly random ones during the random warm-up).
    fn act(&mut self) -> Chosen {
        let (device, c) = (self.spec.device, &self.counters);
        let [se, n, _] = self.obs.dims();
        let stored = self.buffer.as_ref().map_or(0, ReplayBuffer::len);
        self.learner.set_progress(c.transitions);
        // While the actors learn from the oracle, it labels every observation. DAgger while
        // imitating: it acts for each UAV with probability beta, falling linearly from 1 to 0
        // over `train.imitation_episodes` episodes of the furthest seed.
        let guidance = self.guidance();
        let expert = (guidance != Guidance::Alone).then(|| OraclePolicy.act(&self.env, &self.obs));
        let actions = match &expert {
            Some(oracle) if guidance == Guidance::Imitate => {
                let beta = 1.0 - c.furthest as f32 / self.needs.imitation as f32;
                let by_oracle = self.warmup_actions.uniform([se, n], device).lower_elem(beta);
                self.learner.act(self.obs.clone(), true).mask_where(by_oracle, oracle.clone())
            }
            _ if stored < c.random_warmup => self.warmup_actions.below([se, n], NUM_ACTIONS as u32, device),
            _ => self.learner.act(self.obs.clone(), true),
        };
        Chosen { actions, expert, guidance }
    }

    /// Step: every environment one step (auto-resetting those that end), and the transitions.
    fn step(&mut self, chosen: &Chosen) -> (crate::env::StepOutput, Batch) {
        // The episodes' layout rows, before the step's auto-resets (critics on the entity state).
        let layout = self.needs.layouts.map(|_| self.env.layouts());
        let out = self.env.step(chosen.actions.clone());
        self.counters.transitions += self.spec.cfg.envs() as u64;
        // Once imitation is over, a buffer that keeps expert actions gets the actions taken.
        let labels = self
            .buffer
            .as_ref()
            .filter(|b| b.keeps_expert())
            .map(|_| chosen.expert.clone().unwrap_or_else(|| chosen.actions.clone()));
        let step = Batch::transition(self.obs.clone(), chosen.actions.clone(), &out)
            .with_step_limit(self.spec.cfg.train.step_limit, &out)
            .with_layout(layout)
            .with_expert(labels);
        (out, step)
    }

    /// Store: the step's transitions into the replay ring (replay learners).
    fn store(&mut self, step: &Batch) {
        if let Some(buffer) = &mut self.buffer {
            buffer.push(step);
        }
    }

    /// Learn: replay learners update on sampled batches once the buffer holds the warm-up;
    /// on-policy learners collect the step into their rollout and update when it is complete.
    /// Returns the updates done.
    fn update(&mut self, step: &Batch, out: &crate::env::StepOutput, guidance: Guidance) -> Result<u64> {
        let before = self.counters.updates;
        match &self.buffer {
            None => {
                if let Some(s) = self.learner.update_on_policy(step, &out.done) {
                    self.stats = Some(s);
                    self.counters.updates += 1;
                }
            }
            Some(buffer) => {
                let pace = self.spec.cfg.replay_pace();
                if buffer.len() >= self.needs.warmup.max(pace.batch_size) {
                    for _ in 0..pace.updates_per_step {
                        let batch = buffer.sample(pace.batch_size);
                        let s = match guidance {
                            Guidance::Alone => self.learner.update(&batch),
                            Guidance::Imitate => self.learner.imitate(&batch, None)?,
                            Guidance::Anchor(weight) => self.learner.imitate(&batch, Some(weight))?,
                        };
                        self.stats = Some(s);
                        self.counters.updates += 1;
                    }
                }
            }
        }
        Ok(self.counters.updates - before)
    }

    /// Tally: the step's episode statistics (on the device), and its observations as the next.
    fn tally(&mut self, out: crate::env::StepOutput) {
        self.episode_stats.add(&out);
        self.obs = out.obs;
        self.counters.steps += 1;
    }

    /// Training seconds so far, over every part of a resumed run.
    fn seconds(&self) -> f64 {
        self.base_seconds + self.start.elapsed().as_secs_f64()
    }

    /// Whether the training time has reached `train.max_seconds` (where it is set).
    fn out_of_time(&self) -> bool {
        let limit = self.spec.cfg.train.max_seconds;
        limit > 0.0 && self.seconds() >= limit
    }

    /// The completion rate of seed number `k`'s greedy policy on the first `episodes` of its
    /// held-out test layouts, as `eval --checkpoint RUN --episodes EPISODES` scores it.
    fn test_completion(&self, k: usize, episodes: usize) -> Result<f64> {
        let spec = &self.spec;
        let part = match spec.seeds.len() {
            1 => None,
            _ => Some(self.learner.seed_slice(k)?),
        };
        let policy = part.as_deref().unwrap_or(self.learner.as_ref());
        let on = (spec.device, spec.engine);
        let run = crate::eval::on_test_layouts(spec.cfg, spec.seeds[k], episodes, on, &mut Greedy(policy), false)?;
        Ok(run.metrics.completion_rate)
    }

    /// The counts of seed number `k` at `finished` episodes.
    fn counts(&self, finished: u64) -> Counts {
        let c = &self.counters;
        Counts { episodes: finished, updates: c.updates, transitions: c.transitions, seconds: self.seconds() }
    }

    /// Report, at a read-back: the episode statistics onto the host, then what falls due (rows,
    /// the periodic checkpoint, ends of seeds) to `sink`.
    fn report(&mut self, sink: &mut dyn Sink) -> Result<()> {
        let (cfg, t, seeds) = (self.spec.cfg, &self.spec.cfg.train, self.spec.seeds);
        let (ns, target, progress) = (seeds.len(), self.spec.episodes as u64, self.spec.progress);
        let imitation = self.needs.imitation;
        self.episode_stats.read_into(&mut self.logs)?;
        // In this order, a run out of time reports at least its budget.
        let out_of_time = self.out_of_time();
        let seconds = self.seconds();
        let due = Due::of(&self.logs, target, self.counters.next_checkpoint, out_of_time);
        if progress && out_of_time {
            let line = format!(
                "training time {seconds:.0} s reaches train.max_seconds = {}; the training ends",
                t.max_seconds
            );
            say(&self.bar, line);
        }
        let anchor = self.needs.anchor;
        if progress && self.counters.furthest < imitation && due.furthest >= imitation {
            let line = match anchor {
                0 => format!(
                    "episode {}: imitation of the oracle ends; {} goes on alone",
                    due.furthest,
                    cfg.learner_label()
                ),
                _ => format!(
                    "episode {}: imitation of the oracle ends; {} goes on, pulled toward the oracle's labels for {anchor} more episodes",
                    due.furthest,
                    cfg.learner_label()
                ),
            };
            say(&self.bar, line);
        }
        let released = imitation + anchor;
        if progress && anchor > 0 && self.counters.furthest < released && due.furthest >= released {
            let line = format!(
                "episode {}: the pull toward the oracle ends; {} goes on alone",
                due.furthest,
                cfg.learner_label()
            );
            say(&self.bar, line);
        }
        self.counters.furthest = due.furthest;
        self.bar.set_position(due.finished.iter().map(|&f| f.min(target)).sum());
        if !due.any() {
            return Ok(());
        }
        // Losses are read back only here, once per row or checkpoint; a non-finite one stops
        // the run before anything is logged or saved, so the last checkpoint stays good.
        let losses = Losses::read(self.stats.as_ref(), ns)?;
        if self.stats.is_some() {
            losses.ensure_finite(&self.logs, seeds, self.counters.updates)?;
        }
        let m = self.env.params().n_tasks as f64;
        let mut stops = due.stops.clone();
        for k in (0..ns).filter(|&k| due.rows[k]) {
            let c = self.counts(due.finished[k]);
            let row = self.logs[k].row(due.finished[k], m, &losses, k, c.updates, c.seconds, c.transitions);
            if ns == 1 {
                self.bar.set_message(format!(
                    "return {:.1} completion {:.3}{}",
                    row.mean_return,
                    row.completion_rate,
                    row.signals()
                ));
            }
            sink.row(k, &row, self.learner.as_ref())?;
            // `train.stop_at_completion`: the seed ends at its first row past imitation that
            // reaches the rate (the oracle's share of the actions would inflate earlier rows),
            // on its training episodes or, with `train.stop_test_episodes`, on held-out ones.
            let judged = t.stop_at_completion > 0.0 && due.finished[k] >= imitation && !stops[k];
            if judged {
                let (rate, on) = match t.stop_test_episodes {
                    0 => (row.completion_rate, "training completion".to_string()),
                    n => {
                        let rate = self.test_completion(k, n)?;
                        (rate, format!("greedy completion on {n} held-out test episodes"))
                    }
                };
                if t.stop_test_episodes > 0 && progress {
                    say(&self.bar, format!("episode {}: {on} {rate:.3}", due.finished[k]));
                }
                if rate >= t.stop_at_completion {
                    if progress {
                        say(
                            &self.bar,
                            format!(
                                "episode {}: {on} {rate:.3} reaches train.stop_at_completion = {}; the training ends",
                                due.finished[k], t.stop_at_completion
                            ),
                        );
                    }
                    stops[k] = true;
                }
            }
            let log = &mut self.logs[k];
            log.last_row.clone_from(&log.now);
            log.next_row = after_now(log.next_row, t.log_every_episodes, due.finished[k]);
        }
        for k in (0..ns).filter(|&k| stops[k]) {
            sink.finished(k, self.learner.as_ref(), self.counts(due.finished[k]))?;
            self.logs[k].active = false;
        }
        if due.checkpoint && stops.iter().all(|s| !s) {
            let counts: Vec<Counts> = due.finished.iter().map(|&f| self.counts(f)).collect();
            let exact = if t.exact_checkpoints { Some(self.snapshot()?) } else { None };
            sink.checkpoint(self.learner.as_ref(), &counts, exact.as_ref())?;
            let c = &mut self.counters;
            c.next_checkpoint = after_now(c.next_checkpoint, t.checkpoint_every_episodes, due.furthest);
        }
        Ok(())
    }

    /// Stop: the exact checkpoint of this moment to `sink`; the error that ends the training
    /// ([`Interrupted`], or why the checkpoint could not be written).
    fn stop(&mut self, signal: i32, sink: &mut dyn Sink) -> anyhow::Error {
        say(&self.bar, format!("{}: writing an exact checkpoint", crate::signals::name(signal)));
        let counts: Vec<Counts> = self.logs.iter().map(|l| self.counts(l.finished())).collect();
        let written = self.snapshot().and_then(|exact| sink.checkpoint(self.learner.as_ref(), &counts, Some(&exact)));
        self.bar.finish_and_clear();
        match written {
            Ok(()) => Interrupted { signal, dir: Default::default(), resume: Default::default() }.into(),
            Err(e) => e.context(format!("stopping on {}", crate::signals::name(signal))),
        }
    }
}

/// Trains `spec.cfg.algorithm` for each of `spec.seeds` (one batch, see [`crate::rng`]) until
/// each seed has finished `spec.episodes` episodes, counting those of `resume`; reports rows,
/// periodic checkpoints (every `train.checkpoint_every_episodes` episodes of the furthest
/// seed) and each seed's end to `sink`. Seeds already at the target in `resume` are trained
/// along but not reported on. Returns the learner at the end; a stop signal
/// ([`crate::signals`]) ends it at the next read-back outside a rollout, with an exact
/// checkpoint to `sink` and the error [`Interrupted`].
pub fn train(spec: &Spec<'_>, resume: Resume, sink: &mut dyn Sink) -> Result<Box<dyn Learner>> {
    let target = spec.episodes as u64;
    if resume.counts.iter().all(|c| c.episodes >= target) {
        return Ok(resume.learner);
    }
    let mut run = Training::start(*spec, resume)?;
    let mut phases = Phases::default();
    let mut clock = PhaseClock::new(spec.device);
    loop {
        phases.add(Phase::Bookkeeping, clock.lap());
        let chosen = run.act();
        phases.add(Phase::Act, clock.lap());
        let (out, step) = run.step(&chosen);
        phases.add(Phase::Step, clock.lap());
        phases.steps += 1;
        run.store(&step);
        phases.add(Phase::Store, clock.lap());
        phases.updates += run.update(&step, &out, chosen.guidance)?;
        phases.add(Phase::Update, clock.lap());
        run.tally(out);
        // `train.max_seconds` is checked at every step: its read-back ends the run at once.
        if run.counters.steps % SYNC_STEPS as u64 != 0 && !run.out_of_time() {
            continue;
        }
        run.report(sink)?;
        if run.done() {
            break;
        }
        if let Some(signal) = crate::signals::requested()
            && !run.learner.mid_rollout()
        {
            return Err(run.stop(signal, sink));
        }
    }
    phases.add(Phase::Bookkeeping, clock.lap());
    sink.phases(&phases);
    run.bar.finish_and_clear();
    Ok(run.learner)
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
