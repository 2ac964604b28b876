//! `train` as the command line runs it, for the CLI and the Python package (`uav_marl.train`)
//! alike: the request, the checks of the run folder (one writer, no silent replacement, a
//! resumed run's own config and seed), then one seed, a batch of seeds, or a curriculum.

use std::path::PathBuf;

use anyhow::{Context, Result};

use crate::algo::Algorithm;
use crate::backend::BackendKind;
use crate::checkpoint::checkpoint_seeds;
use crate::config::Config;
use crate::env::Engine;
use crate::eval::EvalMetrics;
use crate::run::RunOptions;
use crate::run_folder::{RunLock, held_run, remove_run};

/// One `train` (see `uav-marl train --help` for each field's option).
#[derive(Debug, Clone)]
pub struct TrainRequest {
    /// The config with its `--set` keys applied; `None`: the resumed run's `config.toml`, or
    /// the embedded paper config for a new run.
    pub config: Option<Config>,
    /// The algorithm (`--algo`), over the config's.
    pub algo: Option<Algorithm>,
    /// Episodes to train (`--episodes`), over the config's `train.episodes`.
    pub episodes: Option<usize>,
    /// The run folder of a new run (`--out`).
    pub out: PathBuf,
    /// The run folder to go on with (`--resume`); then `out` is ignored.
    pub resume: Option<PathBuf>,
    /// A run folder whose learner starts this run (`--init-from`).
    pub init_from: Option<PathBuf>,
    /// The seed (`--seed`; a resumed run keeps its own).
    pub seed: u64,
    /// Seeds trained as one batch (`--seeds`), each in `<out>/seed_<s>`.
    pub seeds: Option<Vec<u64>>,
    /// The backend.
    pub backend: BackendKind,
    /// The environment engine (default: the backend's).
    pub engine: Option<Engine>,
    /// Test episodes of the final evaluation.
    pub eval_episodes: usize,
    /// Episode counts at which the greedy policy is drawn.
    pub render_at: Vec<u64>,
    /// Record test episodes every this many episodes.
    pub mcap_every: Option<u64>,
    /// Episodes per recording.
    pub mcap_episodes: usize,
    /// Where the training's time went, printed at its end.
    pub profile: bool,
    /// Replace a run that `out` holds (`--overwrite`).
    pub overwrite: bool,
    /// Progress bars and a line per log row on stderr.
    pub progress: bool,
}

impl TrainRequest {
    /// A new one-seed run of `config` into `out` with the CLI's defaults (500 test episodes,
    /// drawings at 0, 20,000 and 50,000 episodes, progress shown).
    pub fn new(config: Option<Config>, out: PathBuf) -> Self {
        Self {
            config,
            algo: None,
            episodes: None,
            out,
            resume: None,
            init_from: None,
            seed: 0,
            seeds: None,
            backend: BackendKind::default_cpu(),
            engine: None,
            eval_episodes: 500,
            render_at: vec![0, 20_000, 50_000],
            mcap_every: None,
            mcap_episodes: 5,
            profile: false,
            overwrite: false,
            progress: true,
        }
    }
}

/// The evaluation of one trained seed (as JSON: `{"seed": s, "metrics": {...}}`, a line of
/// `train --seeds`' output).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Trained {
    /// The seed.
    pub seed: u64,
    /// Its greedy policy on the test episodes.
    pub metrics: EvalMetrics,
}

/// What a `train` gave: each seed's evaluation.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Whether the seeds trained as one batch (`--seeds`, or a resumed batch), each in its
    /// folder `<out>/seed_<s>`.
    pub batched: bool,
    /// The seeds' evaluations (one for a run that is not batched).
    pub runs: Vec<Trained>,
}

impl Outcome {
    /// The evaluation as JSON: a one-seed run's metrics, or the list of each seed's
    /// [`Trained`] of a batch (what Python's `uav_marl.train` returns).
    pub fn to_json(&self) -> serde_json::Value {
        match (self.batched, self.runs.as_slice()) {
            (false, [one]) => serde_json::json!(one.metrics),
            _ => serde_json::json!(self.runs),
        }
    }
}

/// Trains what `req` asks for and returns each seed's evaluation. A stop by signal is the error [`crate::signals::Interrupted`].
pub fn train(req: &TrainRequest) -> Result<Outcome> {
    let out = req.resume.clone().unwrap_or(req.out.clone());
    // Before the folder is read: one writer per run folder (a folder not made yet is locked
    // when the run makes it, so that a refused run makes nothing).
    anyhow::ensure!(req.resume.as_ref().is_none_or(|d| d.is_dir()), "--resume {}: no such run folder", out.display());
    let _lock = out.is_dir().then(|| RunLock::acquire(&out)).transpose()?;
    // (`--init-from` the output folder itself is refused with its own reason.)
    let init_is_out = req.init_from.as_ref().is_some_and(|i| i.canonicalize().ok() == out.canonicalize().ok());
    if req.resume.is_none()
        && !init_is_out
        && let Some(held) = held_run(&out)
    {
        anyhow::ensure!(
            req.overwrite,
            "{} holds {held}: `--resume {}` goes on with it, another `--out` starts a new run beside it, \
             `--overwrite` replaces it",
            out.display(),
            out.display()
        );
        let removed = remove_run(&out)?;
        eprintln!("--overwrite: removed {} entries of the run in {}", removed.len(), out.display());
    }
    let batch_dir = out.join("batch");
    // A resumed batch names its seeds in its checkpoint.
    let seeds = match (&req.resume, &req.seeds) {
        (Some(_), None) if batch_dir.exists() => Some(checkpoint_seeds(&batch_dir)?),
        (Some(_), Some(seeds)) if batch_dir.exists() => {
            let saved = checkpoint_seeds(&batch_dir)?;
            anyhow::ensure!(&saved == seeds, "{} trains seeds {saved:?}, not {seeds:?}", out.display());
            Some(saved)
        }
        (_, seeds) => seeds.clone(),
    };
    let mut cfg = match (&req.config, &req.resume) {
        (Some(given), _) => given.clone(),
        (None, Some(dir)) => Config::from_run_file(&dir.join("config.toml"))?,
        (None, None) => Config::paper(),
    };
    if let Some(algo) = req.algo {
        anyhow::ensure!(
            req.resume.is_none() || algo == cfg.algorithm,
            "--algo {} does not match the resumed run's algorithm {}",
            algo.name(),
            cfg.algorithm.name()
        );
        cfg.algorithm = algo;
    }
    // A new run's folder records its episode count as `train.episodes`, so that a plain
    // `--resume DIR` (a requeued job, say) goes on to the count the run was started with.
    if let (None, Some(episodes)) = (&req.resume, req.episodes) {
        cfg.train.episodes = episodes;
    }
    // A resumed one-seed run goes on with the seed its checkpoint names.
    let seed = match (&req.resume, &seeds) {
        (Some(dir), None) => match checkpoint_seeds(dir).ok().as_deref() {
            Some(&[saved]) => {
                anyhow::ensure!(
                    req.seed == 0 || req.seed == saved,
                    "{} was trained with --seed {saved}, not {}",
                    dir.display(),
                    req.seed
                );
                saved
            }
            _ => req.seed,
        },
        _ => req.seed,
    };
    let device = req.backend.device()?;
    if req.profile && crate::backend::is_gpu(&device) && !crate::launches::install() {
        eprintln!("note: another logger is installed; --profile will not count kernel launches");
    }
    let options = RunOptions {
        episodes: req.episodes.unwrap_or(cfg.train.episodes),
        cfg,
        out: out.clone(),
        resume: req.resume.is_some(),
        init_from: req.init_from.clone(),
        seed,
        engine: req.engine.unwrap_or(req.backend.default_engine()),
        eval_episodes: req.eval_episodes,
        render_at: req.render_at.clone(),
        mcap_every: req.mcap_every,
        mcap_episodes: req.mcap_episodes,
        progress: req.progress,
        profile: req.profile,
    };
    if !options.cfg.curriculum.uavs.is_empty() {
        anyhow::ensure!(seeds.is_none(), "a curriculum trains one seed: pass --seed S, not --seeds");
        let run = crate::curriculum::run_curriculum(&options, &device)?;
        return Ok(Outcome { batched: false, runs: vec![Trained { seed, metrics: run.metrics }] });
    }
    let Some(seeds) = seeds else {
        let run = crate::run::run(&options, &device)?;
        return Ok(Outcome { batched: false, runs: vec![Trained { seed, metrics: run.metrics }] });
    };
    anyhow::ensure!(
        seeds.len() == 1 || options.cfg.batches_seeds(),
        "{} trains one seed at a time: run `train --seed S` per seed, or a sweep",
        options.cfg.learner_label()
    );
    crate::train::check_fits(&options.cfg, seeds.len(), options.engine)?;
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    if !options.resume {
        std::fs::write(out.join("config.toml"), options.cfg.to_toml()).context("writing config.toml")?;
    }
    let runs: Vec<RunOptions> =
        seeds.iter().map(|&seed| RunOptions { seed, out: seed_dir(&out, seed), ..options.clone() }).collect();
    let results = crate::run::run_seeds(&runs, Some(&batch_dir), &device)?;
    let runs = seeds.iter().zip(results).map(|(&seed, run)| Trained { seed, metrics: run.metrics }).collect();
    Ok(Outcome { batched: true, runs })
}

/// The folder of one seed of a batched `train --seeds` run in `out`.
fn seed_dir(out: &std::path::Path, seed: u64) -> PathBuf {
    out.join(format!("seed_{seed}"))
}
