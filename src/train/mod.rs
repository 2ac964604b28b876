//! The lockstep training loop (paper Algorithm 1): act -> step -> store -> update over E
//! environments per seed, for one seed or several seeds trained as one batch. Episode
//! statistics accumulate on the device and are read back once per `SYNC_STEPS` lockstep steps
//! (progress, logging, stopping); `act` and `update` never read back.

use std::time::Instant;

use anyhow::Result;
use burn::tensor::{Device, Tensor};
use indicatif::{ProgressBar, ProgressStyle};

use crate::algo::Learner;
use crate::algo::critic_state::CriticState;
use crate::checkpoint::{Counts, Resume};
use crate::config::Config;
use crate::env::{BatchedEnv, Engine, NUM_ACTIONS};
pub use crate::log::metrics::LogRow;
use crate::oracle::{OraclePolicy, Policy};
use crate::replay::{self, Batch, ReplayBuffer};
use crate::rng::{Purpose, SeedStreams};

mod sink;
mod stats;

pub use sink::{Phase, Phases, Sink, SoloSink};
use stats::{EpisodeStats, Losses, SeedLog, acc};

/// Lockstep steps between two read-backs of the episode counters.
const SYNC_STEPS: usize = 8;

/// Most seeds that one batched training takes: each holds `train.envs` environments and a
/// replay buffer of its own.
pub const MAX_BATCH_SEEDS: usize = 1024;

/// Refuses, before anything is built, a training of `seeds` seeds of `cfg` on `engine` whose
/// environments and replay buffers would not fit in memory, or of more than
/// [`MAX_BATCH_SEEDS`] seeds.
pub fn check_fits(cfg: &Config, seeds: usize, engine: Engine) -> Result<()> {
    anyhow::ensure!(
        seeds <= MAX_BATCH_SEEDS,
        "{seeds} seeds in one batch: at most {MAX_BATCH_SEEDS} train as one batch (each seed holds train.envs environments and a replay buffer); run more as a sweep"
    );
    let p = cfg.env_params()?;
    let reads_layouts = cfg.algorithm.reads_critic_state() && cfg.train.critic_state == CriticState::Entities;
    let on_policy = cfg.algorithm.on_policy();
    let layouts = reads_layouts.then(|| p.layout_len());
    let (t, pace) = (&cfg.train, cfg.replay_pace());
    let replay_bytes = if on_policy {
        0
    } else {
        // While imitating, each transition also keeps the oracle's N actions.
        let capacity = pace.buffer_capacity;
        let labels = if t.imitation_episodes > 0 { 4 * p.n_uavs * capacity * seeds } else { 0 };
        replay::bytes_needed(capacity, seeds, p.n_uavs, p.obs_dim(), layouts) + labels as u64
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

/// The training's progress bar over `len` episodes (hidden unless `shown`), at `position`.
fn progress_bar(shown: bool, len: u64, position: u64) -> ProgressBar {
    let bar = if shown { ProgressBar::new(len) } else { ProgressBar::hidden() };
    bar.set_position(position);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} train [{elapsed_precise}] {wide_bar} {pos}/{len} episodes ({eta} left) {msg}",
        )
        .expect("valid template"),
    );
    bar
}

/// Prints `line` above the progress bar, or on stderr where the bar is not drawn (stderr is
/// not a terminal).
fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() { eprintln!("{line}") } else { bar.println(line) }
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

/// The clock of the phase split (`--profile`): the time and kernel launches since the last
/// lap. Where launches are counted it waits for the device first, so that each phase's device
/// work finishes inside the phase.
struct PhaseClock<'a> {
    device: &'a Device,
    counting: bool,
    mark: Instant,
    launched: u64,
}

impl<'a> PhaseClock<'a> {
    /// Starts the clock now.
    fn new(device: &'a Device) -> Self {
        Self { device, counting: crate::launches::active(), mark: Instant::now(), launched: crate::launches::count() }
    }

    /// Seconds and launches since the last lap.
    fn lap(&mut self) -> (f64, u64) {
        if self.counting {
            let _ = self.device.sync();
        }
        let (now, total) = (Instant::now(), crate::launches::count());
        let lapped = ((now - self.mark).as_secs_f64(), total - self.launched);
        (self.mark, self.launched) = (now, total);
        lapped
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
    /// What is due for `logs`, trained to `target` episodes, with the next periodic checkpoint
    /// at `next_checkpoint` episodes of the furthest seed.
    fn of(logs: &[SeedLog], target: u64, next_checkpoint: u64) -> Self {
        let finished: Vec<u64> = logs.iter().map(|l| l.first + l.now[acc::EPISODES] as u64).collect();
        let stops: Vec<bool> = logs.iter().zip(&finished).map(|(l, &f)| l.active && f >= target).collect();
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

/// Trains `cfg.algorithm` on `cfg` for each of `seeds` (one batch, see [`crate::rng`]) until
/// each seed has finished `episodes` episodes, counting those of `resume`; reports rows,
/// periodic checkpoints (every `train.checkpoint_every_episodes` episodes of the furthest
/// seed) and each seed's end to `sink`. Seeds already at the target in `resume` are trained
/// along but not reported on. Returns the learner at the end.
#[allow(clippy::too_many_arguments)]
pub fn train(
    cfg: &Config,
    seeds: &[u64],
    device: &Device,
    engine: Engine,
    episodes: usize,
    progress: bool,
    resume: Resume,
    sink: &mut dyn Sink,
) -> Result<Box<dyn Learner>> {
    let t = &cfg.train;
    let ns = seeds.len();
    anyhow::ensure!(resume.counts.len() == ns, "one count per seed is needed");
    let target = episodes as u64;
    let firsts: Vec<u64> = resume.counts.iter().map(|c| c.episodes).collect();
    let base = resume.counts[0];
    let random_warmup_wanted = resume.random_warmup;
    let mut learner = resume.learner;
    if firsts.iter().all(|&f| f >= target) {
        return Ok(learner);
    }
    let on_policy = learner.on_policy();
    let p = cfg.env_params()?;
    let layouts = learner.needs_layouts().then(|| p.layout_len());
    // check_fits estimates from the config what the learner says: the two must agree.
    debug_assert_eq!(
        (on_policy, layouts.is_some()),
        (
            cfg.algorithm.on_policy(),
            cfg.algorithm.reads_critic_state() && cfg.train.critic_state == CriticState::Entities
        )
    );
    check_fits(cfg, ns, engine)?;
    let e = cfg.envs();
    let mut env = BatchedEnv::with_seeds(&cfg.env_params()?, e, &env_seeds(seeds, &firsts), device, engine)?;
    let (n, d) = (env.params().n_uavs, env.params().obs_dim());
    let se = ns * e;
    let m = env.params().n_tasks as f64;
    learner.streams().restart(&firsts);
    let warmup_actions = SeedStreams::new(seeds, Purpose::Warmup);
    warmup_actions.restart(&firsts);
    // Updates start once the buffer holds the warm-up transitions (Algorithm 1, line 11), which
    // random actions collect; after a resume (or from `--init-from`) the restored policy
    // collects them (the buffer is not saved). On-policy learners keep no buffer.
    let warmup = if on_policy { 0 } else { t.warmup_transitions };
    let pace = cfg.replay_pace();
    let random_warmup = if random_warmup_wanted { warmup } else { 0 };
    // Imitation of the oracle (DAgger) while the furthest seed has finished fewer than
    // `train.imitation_episodes` episodes: the oracle labels every observation and acts for
    // each UAV with probability beta, falling linearly from 1 to 0 over those episodes.
    let imitation = t.imitation_episodes as u64;
    let mut furthest = firsts.iter().copied().max().unwrap_or(0);
    let mut buffer = (!on_policy).then(|| {
        let buffer = replay_buffer(cfg, seeds, &firsts, (n, d), layouts, device);
        if furthest < imitation { buffer.keeping_expert() } else { buffer }
    });
    let bar = progress_bar(progress, target * ns as u64, firsts.iter().map(|&f| f.min(target)).sum());
    let start = Instant::now();
    let mut obs = env.observe();
    let mut episodes_stats = EpisodeStats::new(ns, e, device);
    let mut logs: Vec<SeedLog> = firsts
        .iter()
        .map(|&first| SeedLog::new(first, first_multiple_after(first, t.log_every_episodes), target))
        .collect();
    let mut next_checkpoint = first_multiple_after(
        firsts.iter().copied().filter(|&f| f < target).max().unwrap_or(0),
        t.checkpoint_every_episodes,
    );
    let mut stats = None;
    let (mut updates, mut steps, mut transitions) = (base.updates, 0usize, base.transitions);
    let mut phases = Phases::default();
    let mut clock = PhaseClock::new(device);
    loop {
        phases.add(Phase::Bookkeeping, clock.lap());
        let stored = buffer.as_ref().map_or(0, ReplayBuffer::len);
        learner.set_progress(transitions);
        let imitating = buffer.is_some() && furthest < imitation;
        let expert = imitating.then(|| OraclePolicy.act(&env, &obs));
        let actions = match &expert {
            Some(oracle) => {
                let beta = 1.0 - furthest as f32 / imitation as f32;
                let by_oracle = warmup_actions.uniform([se, n], device).lower_elem(beta);
                learner.act(obs.clone(), true).mask_where(by_oracle, oracle.clone())
            }
            None if stored < random_warmup => warmup_actions.below([se, n], NUM_ACTIONS as u32, device),
            None => learner.act(obs.clone(), true),
        };
        phases.add(Phase::Act, clock.lap());
        // The episodes' layout rows, before the step's auto-resets (critics on the entity state).
        let layout = layouts.map(|_| env.layouts());
        let out = env.step(actions.clone());
        transitions += e as u64;
        // Once imitation is over, a buffer that keeps expert actions gets the actions taken.
        let labels = buffer.as_ref().filter(|b| b.keeps_expert()).map(|_| expert.unwrap_or_else(|| actions.clone()));
        let step = Batch::transition(obs, actions, &out)
            .with_step_limit(t.step_limit, &out)
            .with_layout(layout)
            .with_expert(labels);
        phases.add(Phase::Step, clock.lap());
        phases.steps += 1;
        match &mut buffer {
            // On-policy: the learner collects its rollout and updates when it is complete.
            None => {
                if let Some(s) = learner.update_on_policy(&step, &out.done) {
                    stats = Some(s);
                    updates += 1;
                    phases.updates += 1;
                }
                phases.add(Phase::Update, clock.lap());
            }
            Some(buffer) => {
                buffer.push(&step);
                phases.add(Phase::Store, clock.lap());
                if buffer.len() >= warmup.max(pace.batch_size) {
                    for _ in 0..pace.updates_per_step {
                        let batch = buffer.sample(pace.batch_size);
                        stats = Some(if imitating { learner.imitate(&batch)? } else { learner.update(&batch) });
                        updates += 1;
                        phases.updates += 1;
                    }
                }
                phases.add(Phase::Update, clock.lap());
            }
        }
        episodes_stats.add(&out);
        obs = out.obs;
        steps += 1;
        if steps % SYNC_STEPS != 0 {
            continue;
        }
        episodes_stats.read_into(&mut logs)?;
        let due = Due::of(&logs, target, next_checkpoint);
        if progress && furthest < imitation && due.furthest >= imitation {
            say(
                &bar,
                format!(
                    "episode {}: imitation of the oracle ends; {} goes on alone",
                    due.furthest,
                    cfg.learner_label()
                ),
            );
        }
        furthest = due.furthest;
        bar.set_position(due.finished.iter().map(|&f| f.min(target)).sum());
        if !due.any() {
            continue;
        }
        // Losses are read back only here, once per row or checkpoint; a non-finite one stops
        // the run before anything is logged or saved, so the last checkpoint stays good.
        let losses = Losses::read(stats.as_ref(), ns)?;
        if stats.is_some() {
            losses.ensure_finite(&logs, seeds, updates)?;
        }
        let seconds = base.seconds + start.elapsed().as_secs_f64();
        let counts = |k: usize| Counts { episodes: due.finished[k], updates, transitions, seconds };
        let mut stops = due.stops.clone();
        for k in (0..ns).filter(|&k| due.rows[k]) {
            let row = logs[k].row(due.finished[k], m, &losses, k, updates, seconds, transitions);
            if ns == 1 {
                bar.set_message(format!(
                    "return {:.1} completion {:.3}{}",
                    row.mean_return,
                    row.completion_rate,
                    row.signals()
                ));
            }
            sink.row(k, &row, learner.as_ref())?;
            // `train.stop_at_completion`: the seed ends at its first row past imitation that
            // reaches the rate (the oracle's share of the actions would inflate earlier rows).
            let reached = t.stop_at_completion > 0.0 && row.completion_rate >= t.stop_at_completion;
            if reached && due.finished[k] >= imitation && !stops[k] {
                if progress {
                    say(
                        &bar,
                        format!(
                            "episode {}: training completion {:.3} reaches train.stop_at_completion = {}; the training ends",
                            due.finished[k], row.completion_rate, t.stop_at_completion
                        ),
                    );
                }
                stops[k] = true;
            }
            let log = &mut logs[k];
            log.last_row.clone_from(&log.now);
            log.next_row = after_now(log.next_row, t.log_every_episodes, due.finished[k]);
        }
        for k in (0..ns).filter(|&k| stops[k]) {
            sink.finished(k, learner.as_ref(), counts(k))?;
            logs[k].active = false;
        }
        if due.checkpoint && stops.iter().all(|s| !s) {
            sink.checkpoint(learner.as_ref(), &(0..ns).map(counts).collect::<Vec<_>>())?;
            next_checkpoint = after_now(next_checkpoint, t.checkpoint_every_episodes, due.furthest);
        }
        if logs.iter().all(|l| !l.active) {
            break;
        }
    }
    phases.add(Phase::Bookkeeping, clock.lap());
    sink.phases(&phases);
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
