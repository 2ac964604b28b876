//! One training run folder: train (or resume), log, draw and record along the way, evaluate;
//! what `train` does, and what `compare` does per algorithm and seed.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::tensor::Device;

use crate::algo::Learner;
use crate::checkpoint::{Counts, Resume, load_learner};
use crate::checkpoint::{read_checkpoint, write_checkpoint};
use crate::config::Config;
use crate::env::{BatchedEnv, Engine};
use crate::eval::{EvalRun, on_test_layouts, test_seed, write_episodes};
use crate::log::mcap::{self as mcap_log, RunInfo};
use crate::log::metrics::{LogRow, read_csv, read_csv_for_resume};
use crate::log::render::{self, title};
use crate::log::rollout::{self, Episode};
use crate::log::tensorboard::EventFile;
use crate::oracle::Policy;
use crate::run_folder::{RunLock, checkpoint_counts, checkpoint_episodes};
use crate::signals::Interrupted;
use crate::state_file::StateFile;
use crate::train::{Greedy, Phases, Sink, Spec, train};

/// What one run does (see `uav-marl train --help` for each option).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The run's config (for a resumed run: the folder's `config.toml`).
    pub cfg: Config,
    /// The run folder.
    pub out: PathBuf,
    /// Continue from the folder's last checkpoint instead of starting fresh.
    pub resume: bool,
    /// Start from the learner of this run folder's last checkpoint (`train --init-from`), at
    /// zero counts, instead of a fresh one.
    pub init_from: Option<PathBuf>,
    /// Episodes to reach.
    pub episodes: usize,
    /// Seed of the layouts, the initialization and all sampling (see [`crate::rng`]).
    pub seed: u64,
    /// Environment engine.
    pub engine: Engine,
    /// Test episodes of the final evaluation.
    pub eval_episodes: usize,
    /// Episode counts at which to draw the greedy policy on the first test layout.
    pub render_at: Vec<u64>,
    /// Record test episodes into `rollouts/` every this many episodes.
    pub mcap_every: Option<u64>,
    /// Episodes per recording.
    pub mcap_episodes: usize,
    /// Progress bars and a line per log row on stderr.
    pub progress: bool,
    /// Print where the training's time went at its end ([`crate::train::Phases`]).
    pub profile: bool,
}

impl RunOptions {
    /// A run of a batch (`compare`, `sweep`): no progress lines beyond `progress`, the first test
    /// layout drawn before training and at the end, no recordings.
    #[allow(clippy::too_many_arguments)]
    pub fn unattended(
        cfg: Config,
        out: PathBuf,
        status: Status,
        episodes: usize,
        seed: u64,
        engine: Engine,
        eval_episodes: usize,
        progress: bool,
    ) -> Self {
        Self {
            cfg,
            out,
            resume: matches!(status, Status::Partial(_)),
            init_from: None,
            episodes,
            seed,
            engine,
            eval_episodes,
            render_at: vec![0],
            mcap_every: None,
            mcap_episodes: 1,
            progress,
            profile: false,
        }
    }
}

/// Where a run folder stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Evaluated at the full episode count.
    Finished,
    /// Has a checkpoint at this many episodes.
    Partial(u64),
    /// Not started.
    New,
}

/// Where the run folder `dir` stands against a target of `episodes` or a training time of
/// `max_seconds` (`train.max_seconds`, 0: none): finished once its checkpoint reached either
/// and `eval_episodes.csv`, the last file [`run`] writes, is there.
pub fn status(dir: &Path, episodes: usize, max_seconds: f64) -> Status {
    let evaluated = dir.join("eval_episodes.csv").is_file();
    match checkpoint_counts(dir) {
        Some((e, s)) if evaluated && (e >= episodes as u64 || (max_seconds > 0.0 && s >= max_seconds)) => {
            Status::Finished
        }
        Some((e, _)) => Status::Partial(e),
        None => Status::New,
    }
}

/// Trains (or resumes) the run of `o` on `device`, writing its folder (`config.toml`,
/// `metrics.csv`, `reward_curve.png`, `checkpoint/`, renderings, recordings, `eval.json` and
/// `eval_episodes.csv`), and returns the final evaluation.
pub fn run(o: &RunOptions, device: &Device) -> Result<EvalRun> {
    Ok(run_seeds(std::slice::from_ref(o), None, device)?.remove(0))
}

/// One seed's folder while its batch trains.
struct SeedRun<'a> {
    o: &'a RunOptions,
    csv: Option<std::fs::File>,
    /// TensorBoard's event file beside the log (`train.tensorboard`).
    events: Option<EventFile>,
    render_at: Vec<u64>,
    next_mcap: Option<u64>,
    /// Its policy when it reached the target in this process (batches of several seeds).
    last: Option<Box<dyn Learner>>,
}

/// The [`Sink`] of [`run_seeds`]: per-seed folders, and the batch checkpoint.
struct FolderSink<'a> {
    runs: Vec<SeedRun<'a>>,
    seeds: Vec<u64>,
    /// Where the batch's own checkpoint lives: the run folder for one seed.
    batch_dir: PathBuf,
    device: &'a Device,
}

impl FolderSink<'_> {
    /// Calls `f` with seed number `s`'s part of `learner` (the learner itself for one seed).
    fn with_part(&self, s: usize, learner: &dyn Learner, f: impl FnOnce(&dyn Learner) -> Result<()>) -> Result<()> {
        match self.seeds.len() {
            1 => f(learner),
            _ => f(learner.seed_slice(s)?.as_ref()),
        }
    }

    /// Exports seed number `s`'s part into its own folder's checkpoint (several seeds only).
    fn export(&self, s: usize, part: &dyn Learner, counts: Counts) -> Result<()> {
        let out = &self.runs[s].o.out;
        write_checkpoint(part, out, &self.seeds[s..=s], &[counts], Some(&self.batch_dir), None)
    }
}

impl Sink for FolderSink<'_> {
    fn phases(&mut self, phases: &Phases) {
        if self.runs[0].o.profile {
            eprint!("where the training's time went:\n{}", phases.table());
        }
    }

    fn row(&mut self, s: usize, row: &LogRow, learner: &dyn Learner) -> Result<()> {
        let r = &mut self.runs[s];
        let (o, out) = (r.o, r.o.out.as_path());
        let csv = r.csv.as_mut().context("a finished seed got a log row")?;
        // One write per row, so that a kill leaves at most one torn last line.
        let log = out.join("metrics.csv");
        csv.write_all(format!("{}\n", row.csv_line()).as_bytes())
            .and_then(|()| csv.flush())
            .with_context(|| format!("cannot write a log row to {}", log.display()))?;
        if let Some(events) = r.events.as_mut() {
            events.append(row)?;
        }
        // Redrawn from the whole log, so that a resumed run's curve starts at episode 0.
        let rows = read_csv(&out.join("metrics.csv"))?;
        let curve = out.join("reward_curve.png");
        crate::log::reward_curve(&rows, o.cfg.algorithm.label(), &curve)
            .with_context(|| format!("cannot draw {}", curve.display()))?;
        if o.progress {
            let who = if self.seeds.len() > 1 { format!("seed {:>3}  ", o.seed) } else { String::new() };
            eprintln!("{who}{}", row.progress_line());
        }
        let last = row.episodes >= o.episodes as u64;
        let render = last || r.render_at.first().is_some_and(|&k| row.episodes >= k);
        r.render_at.retain(|&k| k > row.episodes);
        let mcap = match (o.mcap_every, r.next_mcap) {
            (Some(every), Some(k)) if last || row.episodes >= k => {
                r.next_mcap = Some((row.episodes / every + 1) * every);
                true
            }
            _ => false,
        };
        if render || mcap {
            let (device, at) = (self.device, row.episodes);
            self.with_part(s, learner, |part| snapshot(o, device, part, at, render, mcap))?;
        }
        Ok(())
    }

    fn checkpoint(&mut self, learner: &dyn Learner, counts: &[Counts], exact: Option<&StateFile>) -> Result<()> {
        write_checkpoint(learner, &self.batch_dir, &self.seeds, counts, None, exact)?;
        if self.seeds.len() > 1 {
            for s in (0..self.seeds.len()).filter(|&s| self.runs[s].csv.is_some()) {
                self.export(s, learner.seed_slice(s)?.as_ref(), counts[s])?;
            }
        }
        Ok(())
    }

    fn finished(&mut self, s: usize, learner: &dyn Learner, counts: Counts) -> Result<()> {
        (self.runs[s].csv, self.runs[s].events) = (None, None);
        if self.seeds.len() == 1 {
            return write_checkpoint(learner, &self.batch_dir, &self.seeds, &[counts], None, None);
        }
        let part = learner.seed_slice(s)?;
        self.export(s, part.as_ref(), counts)?;
        self.runs[s].last = Some(part);
        Ok(())
    }
}

/// Draws (`render`) and records (`mcap`) the greedy `policy` of the run of `o` on its first test
/// layouts after `at` training episodes.
fn snapshot(o: &RunOptions, device: &Device, policy: &dyn Learner, at: u64, render: bool, mcap: bool) -> Result<()> {
    let (cfg, out, seed) = (&o.cfg, o.out.as_path(), o.seed);
    if render {
        let eps = record_test_episodes(cfg, device, o.engine, seed, 1, &mut Greedy(policy))?;
        let what = format!("{} after {at} training episodes", cfg.algorithm.label());
        draw(&out.join(format!("trajectory_ep{at:06}.png")), cfg, &eps[0], &what, 800)?;
    }
    if mcap {
        let dir = out.join("rollouts");
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let eps = record_test_episodes(cfg, device, o.engine, seed, o.mcap_episodes, &mut Greedy(policy))?;
        let info = RunInfo {
            config_toml: cfg.to_toml(),
            seed,
            policy: cfg.algorithm.name().into(),
            checkpoint: Some(format!("{} at episode {at}", out.display())),
        };
        let file = dir.join(format!("ep{at:06}.mcap"));
        mcap_log::write(&file, &cfg.env_params()?, &eps, &info)
            .with_context(|| format!("cannot write {}", file.display()))?;
    }
    Ok(())
}

/// Checks the options of one run.
fn check_options(o: &RunOptions) -> Result<()> {
    anyhow::ensure!(o.episodes >= 1, "--episodes must be at least 1 (got {})", o.episodes);
    anyhow::ensure!(o.mcap_every != Some(0), "--mcap-every must be at least 1");
    anyhow::ensure!(o.mcap_episodes >= 1, "--mcap-episodes must be at least 1");
    anyhow::ensure!(o.eval_episodes >= 1, "--eval-episodes must be at least 1");
    if let Some(source) = &o.init_from {
        let same = match (source.canonicalize(), o.out.canonicalize()) {
            (Ok(a), Ok(b)) => a == b,
            _ => source == &o.out,
        };
        anyhow::ensure!(!same, "--init-from {} is the output folder: pass another --out", source.display());
    }
    Ok(())
}

/// Prepares the folder of a run that trains from `start` episodes: a fresh one gets its config
/// and an empty log; a resumed one keeps the log rows up to `start` (rows logged after the
/// checkpoint are trained again, so none counts twice). Returns the log, open for appending,
/// and the TensorBoard event file written afresh from the rows kept (`train.tensorboard`).
fn open_log(o: &RunOptions, start: u64) -> Result<(std::fs::File, Option<EventFile>)> {
    let (csv, kept) = open_csv(o, start)?;
    let events = o.cfg.train.tensorboard.then(|| EventFile::create(&o.out, &kept)).transpose()?;
    Ok((csv, events))
}

/// The log part of [`open_log`]: the log open for appending, and the rows it keeps.
fn open_csv(o: &RunOptions, start: u64) -> Result<(std::fs::File, Vec<LogRow>)> {
    let out = o.out.as_path();
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let csv_path = out.join("metrics.csv");
    if o.resume {
        if o.progress {
            eprintln!("resuming {} at episode {start} of {}", out.display(), o.episodes);
        }
        let kept: Vec<LogRow> = read_csv_for_resume(&csv_path)?.into_iter().filter(|r| r.episodes <= start).collect();
        let mut text = format!("{}\n", LogRow::CSV_HEADER);
        kept.iter().for_each(|r| text += &format!("{}\n", r.csv_line()));
        let tmp = out.join("metrics.csv.tmp");
        std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, &csv_path)).context("rewriting metrics.csv")?;
        let f = std::fs::OpenOptions::new()
            .append(true)
            .open(&csv_path)
            .with_context(|| format!("cannot append to {}", csv_path.display()))?;
        Ok((f, kept))
    } else {
        let config = out.join("config.toml");
        std::fs::write(&config, o.cfg.to_toml()).with_context(|| format!("cannot write {}", config.display()))?;
        if let Some(source) = &o.init_from {
            let from = serde_json::json!({
                "run": source.display().to_string(),
                "episodes": checkpoint_episodes(source),
            });
            std::fs::write(out.join("init_from.json"), format!("{from:#}\n")).context("writing init_from.json")?;
        }
        let mut f =
            std::fs::File::create(&csv_path).with_context(|| format!("cannot create {}", csv_path.display()))?;
        writeln!(f, "{}", LogRow::CSV_HEADER).with_context(|| format!("cannot write {}", csv_path.display()))?;
        Ok((f, Vec::new()))
    }
}

/// Trains (or resumes) the runs of `opts` as one batch on `device`: one seed and folder each,
/// the same config, episodes, engine and `resume` flag. Each folder ends up as [`run`] would
/// leave it for that seed alone; a batch of several seeds keeps its own checkpoint (networks
/// and optimizer states of all seeds, what a resume starts from) in `batch_dir`, and exports
/// each seed's networks into the seed's folder at every checkpoint and when the seed reaches
/// its target. Returns the evaluations, in the order of `opts`.
pub fn run_seeds(opts: &[RunOptions], batch_dir: Option<&Path>, device: &Device) -> Result<Vec<EvalRun>> {
    let first = opts.first().context("a batch needs at least one run")?;
    for o in opts {
        check_options(o)?;
        anyhow::ensure!(
            o.cfg == first.cfg
                && o.episodes == first.episodes
                && o.engine == first.engine
                && o.resume == first.resume
                && o.init_from == first.init_from,
            "the runs of one batch must share config, episodes, engine, --resume and --init-from"
        );
    }
    let seeds: Vec<u64> = opts.iter().map(|o| o.seed).collect();
    let batch_dir = match (opts.len(), batch_dir) {
        (1, _) => first.out.clone(),
        (_, Some(dir)) => dir.to_path_buf(),
        (_, None) => anyhow::bail!("a batch of several seeds needs a folder for its checkpoint"),
    };
    let (cfg, episodes, target) = (&first.cfg, first.episodes, first.episodes as u64);
    // One writer per run folder, held to the end (evaluation included): taken before a folder
    // that exists is read, and before one that does not is made (a refused run makes none).
    let mut folders: Vec<&Path> = opts.iter().map(|o| o.out.as_path()).collect();
    if opts.len() > 1 {
        folders.push(&batch_dir);
    }
    let lock = |existing: bool| -> Result<Vec<RunLock>> {
        folders.iter().filter(|d| !existing || d.is_dir()).map(|d| RunLock::acquire(d)).collect()
    };
    let _read_locks = lock(true)?;
    // Before any network, environment or buffer is built.
    crate::train::check_fits(cfg, seeds.len(), first.engine)?;
    let mut resume = match (first.resume, &first.init_from) {
        (true, _) => read_checkpoint(cfg, &batch_dir, &seeds, device)?,
        (false, Some(source)) => Resume::init_from(cfg, &seeds, device, source)?,
        (false, None) => Resume::fresh(cfg, &seeds, device)?,
    };
    let _locks = lock(false)?;
    if opts.len() > 1 {
        // A seed whose own checkpoint reached the target finished before the batch's last
        // checkpoint: it trains along but is not reported on again.
        for (c, o) in resume.counts.iter_mut().zip(opts) {
            if first.resume
                && let Some(e) = checkpoint_episodes(&o.out).filter(|&e| e >= target)
            {
                c.episodes = e;
            }
        }
    }
    let mut runs = Vec::with_capacity(opts.len());
    for (o, c) in opts.iter().zip(&resume.counts) {
        let start = c.episodes;
        let training = start < target;
        let mut render_at: Vec<u64> = o.render_at.iter().copied().filter(|&k| k >= start && k <= target).collect();
        render_at.sort_unstable();
        let (csv, events) = if training { open_log(o, start).map(|(c, e)| (Some(c), e))? } else { (None, None) };
        runs.push(SeedRun {
            o,
            csv,
            events,
            render_at,
            next_mcap: o.mcap_every.map(|k| (start / k + 1) * k),
            last: None,
        });
    }
    let mut sink = FolderSink { runs, seeds: seeds.clone(), batch_dir, device };
    for s in 0..opts.len() {
        let r = &sink.runs[s];
        if r.render_at.first() == Some(&0) && resume.counts[s].episodes == 0 {
            let o = r.o;
            sink.with_part(s, resume.learner.as_ref(), |part| snapshot(o, device, part, 0, true, false))?;
            sink.runs[s].render_at.remove(0);
        }
    }
    if opts.len() > 1 && !first.resume {
        std::fs::create_dir_all(&sink.batch_dir)
            .with_context(|| format!("cannot create {}", sink.batch_dir.display()))?;
        std::fs::write(sink.batch_dir.join("config.toml"), cfg.to_toml()).context("writing the batch's config.toml")?;
    }
    if opts.len() > 1 && first.progress {
        eprintln!("training seeds {seeds:?} as one batch ({} environments)", seeds.len() * cfg.envs());
    }
    let spec = Spec { cfg, seeds: &seeds, device, engine: first.engine, episodes, progress: first.progress };
    let learner = train(&spec, resume, &mut sink).map_err(|e| match e.downcast::<Interrupted>() {
        Ok(stopped) => {
            let resume = match opts.len() {
                1 => sink.batch_dir.clone(),
                _ => sink.batch_dir.parent().map_or_else(|| sink.batch_dir.clone(), Path::to_path_buf),
            };
            Interrupted { dir: sink.batch_dir.clone(), resume, ..stopped }.into()
        }
        Err(e) => e,
    })?;
    let mut results = Vec::with_capacity(opts.len());
    for (s, r) in sink.runs.iter_mut().enumerate() {
        let o = r.o;
        let policy = match (opts.len(), r.last.take()) {
            (1, _) => None,
            (_, Some(p)) => Some(p),
            (_, None) => Some(load_learner(&o.cfg, &seeds[s..=s], device, &o.out.join("checkpoint"), true)?),
        };
        let policy = policy.as_deref().unwrap_or(learner.as_ref());
        let run =
            on_test_layouts(&o.cfg, o.seed, o.eval_episodes, (device, o.engine), &mut Greedy(policy), o.progress)?;
        let eval_json = o.out.join("eval.json");
        std::fs::write(&eval_json, serde_json::to_string(&run.metrics)?)
            .with_context(|| format!("cannot write {}", eval_json.display()))?;
        write_episodes(&o.out.join("eval_episodes.csv"), &run.episodes)?;
        results.push(run);
    }
    Ok(results)
}

/// Records `n` episodes of `policy` on the first `n` test layouts of `seed`.
pub fn record_test_episodes(
    cfg: &Config,
    device: &burn::tensor::Device,
    engine: Engine,
    seed: u64,
    n: usize,
    policy: &mut dyn Policy,
) -> Result<Vec<Episode>> {
    let mut env = BatchedEnv::new(&cfg.env_params()?, n, test_seed(seed), device, engine)?;
    rollout::record(&mut env, policy)
}

/// Draws `episode` to `png` and to the .svg beside it.
pub fn draw(png: &Path, cfg: &Config, episode: &Episode, what: &str, size: u32) -> Result<()> {
    let p = cfg.env_params()?;
    let heading = title(what, &p, episode);
    render::render(png, &p, episode, &heading, size)?;
    render::render(&png.with_extension("svg"), &p, episode, &heading, size)
}
