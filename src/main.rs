//! `uav-marl`: the command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use serde::Serialize;

use uav_marl::algo::{Algorithm, Learner, load_learner};
use uav_marl::backend::BackendKind;
use uav_marl::checkpoint::{checkpoint_seeds, seeds_in};
use uav_marl::compare::CompareOptions;
use uav_marl::config::{Config, Setting};
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::eval::{EvalMetrics, evaluate, test_seed};
use uav_marl::log::mcap::{self as mcap_log, RunInfo};
use uav_marl::oracle::{OraclePolicy, Policy, RandomPolicy};
use uav_marl::run::{RunOptions, draw, record_test_episodes};
use uav_marl::train::Greedy;

/// Batched multi-UAV cooperative task assignment with multi-agent RL (MA-SAC and baselines).
#[derive(Debug, Parser)]
#[command(name = "uav-marl", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Evaluate a policy (oracle, random, or a trained checkpoint) on test episodes (held-out layouts).
    Eval(EvalArgs),
    /// Train MA-SAC (paper Algorithm 1) or a baseline, and evaluate the greedy policy on test episodes.
    Train(TrainArgs),
    /// Train every algorithm over several seeds and write the paper's Table 3 and Fig. 3.
    Compare(CompareArgs),
    /// Run a sweep file's grid x seeds (or one shard of it), or `sweep merge DIR` its results.
    Sweep(SweepArgs),
    /// Draw one test episode of a policy as a top view (PNG and SVG): the paper's Figs. 4-6.
    Render(RenderArgs),
    /// Print the channels, schemas, message counts, time range and `run_config` of an MCAP file.
    Inspect(InspectArgs),
    /// Print the embedded default config (the paper's setting) as TOML.
    Config,
}

/// A policy that needs no training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PolicyKind {
    /// Hungarian assignment plus an obstacle-aware planner: the upper reference.
    Oracle,
    /// Uniformly random actions: the lower reference.
    Random,
}

/// Options that `eval` and `train` share.
#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Config file (TOML); default: the embedded paper config (`uav-marl config` prints it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of the layouts (eval draws test layouts from a stream disjoint from training's), of
    /// the network initialization and of all sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Backend to run on (default: flex where built in, else ndarray).
    #[arg(long, value_enum, default_value_t = BackendKind::default_cpu())]
    backend: BackendKind,
    /// Environment engine (default: the fused kernel on CPU backends, the fused CubeCL kernel (cube) on wgpu).
    #[arg(long, value_enum)]
    engine: Option<Engine>,
    /// Override one config key (dotted, as in sweep grids), repeatable: `--set masac.tau=0.005
    /// --set train.envs=128`; checked like the config file and saved in the run's config.toml.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Setting>,
}

/// Which policy to run: a policy that needs no training, or a checkpoint.
#[derive(Debug, clap::Args)]
struct PolicyArgs {
    /// Policy to run (ignored with --checkpoint).
    #[arg(long, value_enum, default_value_t = PolicyKind::Oracle)]
    policy: PolicyKind,
    /// A `train --out` folder: run its checkpoint's greedy policy (with its config.toml unless
    /// --config is given); or a checkpoint folder itself (a run's `checkpoint` or
    /// `checkpoint.old`, with the run's config.toml).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
}

impl PolicyArgs {
    /// The run folder and the checkpoint folder that --checkpoint names, and whether it named
    /// the checkpoint folder itself.
    fn folders(&self) -> Option<(PathBuf, PathBuf, bool)> {
        let dir = self.checkpoint.as_ref()?;
        if dir.join("meta.json").is_file() && !dir.join("checkpoint").exists() {
            let full = std::path::absolute(dir).unwrap_or_else(|_| dir.clone());
            let run = full.parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf);
            return Some((run, dir.clone(), true));
        }
        Some((dir.clone(), dir.join("checkpoint"), false))
    }

    /// The config: --config, else the checkpoint's, else the embedded paper config.
    fn config(&self, run: &RunArgs) -> Result<(Config, String)> {
        let from_run = self.folders().map(|(d, _, _)| d.join("config.toml"));
        let path = run.config.clone().or(from_run);
        let mut name =
            path.as_ref().map_or_else(|| "configs/paper.toml (embedded)".into(), |p| p.display().to_string());
        for s in &run.set {
            name += &format!(" --set {}={}", s.key, s.value);
        }
        Ok((Config::load(path.as_deref())?.with_settings(&run.set)?, name))
    }

    /// The checkpoint's learner, if any.
    fn learner(&self, cfg: &Config, device: &burn::tensor::Device) -> Result<Option<Box<dyn Learner>>> {
        let Some((dir, checkpoint, itself)) = self.folders() else { return Ok(None) };
        // The seed only steers exploration, which evaluation does not use; without readable
        // metadata the learner files themselves tell what is missing.
        let seeds = if itself { seeds_in(&checkpoint) } else { checkpoint_seeds(&dir) }.unwrap_or_else(|_| vec![0]);
        anyhow::ensure!(
            seeds.len() == 1,
            "{} holds the checkpoint of a batch of seeds {seeds:?}; pass one seed's folder (seed_<s>) instead",
            dir.display()
        );
        Ok(Some(load_learner(cfg, &seeds, device, &checkpoint, true)?))
    }

    /// The policy's name in reports.
    fn name(&self, cfg: &Config) -> String {
        match &self.checkpoint {
            Some(dir) => format!("{} ({})", cfg.algorithm.name(), dir.display()),
            None => format!("{:?}", self.policy).to_lowercase(),
        }
    }
}

/// The policy to run: the learner's greedy policy if there is one, else the named one.
fn policy_of<'a>(learner: &'a Option<Box<dyn Learner>>, kind: PolicyKind) -> Box<dyn Policy + 'a> {
    match (learner, kind) {
        (Some(l), _) => Box::new(Greedy(l.as_ref())),
        (None, PolicyKind::Oracle) => Box::new(OraclePolicy),
        (None, PolicyKind::Random) => Box::new(RandomPolicy),
    }
}

#[derive(Debug, clap::Args)]
struct EvalArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// Number of test episodes.
    #[arg(long, default_value_t = 500)]
    episodes: usize,
    #[command(flatten)]
    run: RunArgs,
    /// Parallel environments (default: min(episodes, 256); never more than --episodes).
    #[arg(long)]
    envs: Option<usize>,
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    json: bool,
    /// Also record test episodes into this MCAP file (for Foxglove; `inspect` lists it).
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Episodes to record with --mcap (the first test layouts; default: min(episodes, 20)).
    #[arg(long)]
    record: Option<usize>,
}

#[derive(Debug, clap::Args)]
struct RenderArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    #[command(flatten)]
    run: RunArgs,
    /// Output picture (.png); an .svg of the same name is written beside it.
    #[arg(long, default_value = "episode.png")]
    out: PathBuf,
    /// Which test layout to draw (0 = the first of the seed's test stream).
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Side of the picture, pixels.
    #[arg(long, default_value_t = 800)]
    size: u32,
}

#[derive(Debug, clap::Args)]
struct CompareArgs {
    /// Algorithms to compare.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = Algorithm::ALL)]
    algos: Vec<Algorithm>,
    /// Number of training seeds: seeds first-seed .. first-seed + seeds.
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// First training seed.
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Episodes per training run (default: `train.episodes` of the config, the paper's 50,000).
    #[arg(long)]
    episodes: Option<usize>,
    /// Output folder: `table3.md`, `table3.csv`, `fig3.png`, `results.json` (marl-eval layout),
    /// `references.json` (the oracle and random rows, test episodes only) and one run folder per
    /// algorithm and seed (`<algo>/seed_<s>`); a rerun skips finished runs and resumes
    /// interrupted ones.
    #[arg(long, default_value = "runs/compare")]
    out: PathBuf,
    /// Test episodes per algorithm and seed (and for the oracle and random rows).
    #[arg(long, default_value_t = 500)]
    eval_episodes: usize,
    /// Config file (TOML); default: the embedded paper config.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Backend to run on (default: flex where built in, else ndarray).
    #[arg(long, value_enum, default_value_t = BackendKind::default_cpu())]
    backend: BackendKind,
    /// Environment engine (default: the fused kernel on CPU backends, the fused CubeCL kernel (cube) on wgpu).
    #[arg(long, value_enum)]
    engine: Option<Engine>,
    /// Override one config key of every algorithm's runs (dotted), repeatable, e.g. `--set
    /// train.envs=128`; saved in the comparison's config.toml, so a rerun must give the same.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Setting>,
}

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
struct SweepArgs {
    #[command(subcommand)]
    action: Option<SweepAction>,
    /// The sweep file (TOML: `base`, `seeds`, `episodes`, `eval_episodes`, `[grid]`).
    file: Option<PathBuf>,
    /// Output folder (default: runs/sweep-<file name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run only the I-th (from 0) of N disjoint shares of the sweep's units (one grid point's
    /// chunk of `batch_seeds` seeds each), e.g. `--shard 2/8`.
    #[arg(long)]
    shard: Option<uav_marl::sweep::Shard>,
    /// List the runs and where each stands; run nothing.
    #[arg(long)]
    dry_run: bool,
    /// Write an sbatch job-array script (one array task per shard) to this file; run nothing.
    #[arg(long)]
    slurm_script: Option<PathBuf>,
    /// Array tasks of the Slurm script.
    #[arg(long, default_value_t = 4)]
    slurm_shards: usize,
    /// CPUs per array task.
    #[arg(long, default_value_t = 2)]
    slurm_cpus: usize,
    /// Memory per array task.
    #[arg(long, default_value = "8G")]
    slurm_mem: String,
    /// Time limit per array task.
    #[arg(long, default_value = "12:00:00")]
    slurm_time: String,
    /// Slurm partition.
    #[arg(long)]
    slurm_partition: Option<String>,
    /// GPUs per array task (adds `--gres=gpu:N`).
    #[arg(long, default_value_t = 0)]
    slurm_gpus: usize,
    /// Backend to run on (default: flex where built in, else ndarray).
    #[arg(long, value_enum, default_value_t = BackendKind::default_cpu())]
    backend: BackendKind,
    /// Environment engine (default: the fused kernel on CPU backends, the fused CubeCL kernel (cube) on wgpu).
    #[arg(long, value_enum)]
    engine: Option<Engine>,
}

#[derive(Debug, Subcommand)]
enum SweepAction {
    /// One table over the finished runs of a sweep folder (`results.md`, `results.csv`,
    /// `results.json` in the marl-eval layout, `curves/<point>.png`).
    Merge {
        /// The sweep's output folder.
        dir: PathBuf,
    },
}

#[derive(Debug, clap::Args)]
struct InspectArgs {
    /// The MCAP file.
    file: PathBuf,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, clap::Args)]
struct TrainArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Episodes to train (default: `train.episodes` of the config, the paper's 50,000).
    #[arg(long)]
    episodes: Option<usize>,
    /// Algorithm to train (default: `algorithm` of the config, the paper's MA-SAC).
    #[arg(long, value_enum)]
    algo: Option<Algorithm>,
    /// Output folder: `config.toml`, `metrics.csv` (one row per `train.log_every_episodes`),
    /// `reward_curve.png` (paper Fig. 3, redrawn at every row),
    /// `checkpoint/` (burn records, every `train.checkpoint_every_episodes` and at the end,
    /// written atomically) and `eval.json` (greedy policy on the test episodes).
    #[arg(long, default_value = "runs/masac")]
    out: PathBuf,
    /// Test episodes of the final evaluation.
    #[arg(long, default_value_t = 500)]
    eval_episodes: usize,
    /// Continue the run in this folder (a former `--out`) from its last checkpoint, with its
    /// config.toml, up to the same episode count; metrics.csv is appended to.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Train several seeds as one batch (MA-SAC): a range `A..B` (B excluded), `A..=B`, or a
    /// list `0,3,7`. Each seed gets the folder `<out>/seed_<s>` with everything a one-seed run
    /// writes (and the same numbers as that seed trained alone); `<out>/batch/checkpoint` holds
    /// the batch's own checkpoint, from which `--resume <out>` continues.
    #[arg(long, value_parser = parse_seeds, conflicts_with = "seed")]
    seeds: Option<SeedList>,
    /// Draw the greedy policy on the first test layout (`trajectory_epNNNNNN.png` and `.svg`)
    /// at these episode counts (each at the first log row at or after it; 0 = before training;
    /// counts beyond the run are skipped) and at the end: the paper's Figs. 4-6.
    #[arg(long, value_delimiter = ',', default_value = "0,20000,50000")]
    render_at: Vec<u64>,
    /// Record test episodes of the greedy policy into `rollouts/epNNNNNN.mcap` every K episodes
    /// (at the first log row at or after each multiple) and at the end.
    #[arg(long)]
    mcap_every: Option<u64>,
    /// Episodes per recording with --mcap-every.
    #[arg(long, default_value_t = 5)]
    mcap_episodes: usize,
    /// At the end of training, print where its wall time went: acting, environment step,
    /// replay push, updates (sampling included) and bookkeeping, with the time per lockstep
    /// step and per update; on a GPU also the kernel launches per step and per update (the
    /// loop then waits for the device at each phase boundary).
    #[arg(long)]
    profile: bool,
}

/// The seeds of `train --seeds`.
#[derive(Debug, Clone, PartialEq)]
struct SeedList(Vec<u64>);

/// Parses `--seeds`: `A..B`, `A..=B` or `A,B,C` (no repeats).
fn parse_seeds(text: &str) -> Result<SeedList, String> {
    let num = |t: &str| t.trim().parse::<u64>().map_err(|_| format!("`{t}` is not a seed (a whole number)"));
    let seeds: Vec<u64> = if let Some((a, b)) = text.split_once("..=") {
        (num(a)?..=num(b)?).collect()
    } else if let Some((a, b)) = text.split_once("..") {
        (num(a)?..num(b)?).collect()
    } else {
        text.split(',').map(num).collect::<Result<_, _>>()?
    };
    if seeds.is_empty() {
        return Err(format!("`{text}` names no seeds"));
    }
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != seeds.len() {
        return Err(format!("`{text}` names a seed twice"));
    }
    Ok(SeedList(seeds))
}

/// The folder of one seed of a batched `train --seeds` run in `out`.
fn seed_dir(out: &std::path::Path, seed: u64) -> PathBuf {
    out.join(format!("seed_{seed}"))
}

fn train(args: TrainArgs) -> Result<()> {
    let out = args.resume.clone().unwrap_or(args.out.clone());
    let batch_dir = out.join("batch");
    // A resumed batch names its seeds in its checkpoint.
    let seeds = match (&args.resume, &args.seeds) {
        (Some(_), None) if batch_dir.exists() => Some(checkpoint_seeds(&batch_dir)?),
        (Some(_), Some(SeedList(seeds))) if batch_dir.exists() => {
            let saved = checkpoint_seeds(&batch_dir)?;
            anyhow::ensure!(&saved == seeds, "{} trains seeds {saved:?}, not {seeds:?}", out.display());
            Some(saved)
        }
        (_, seeds) => seeds.clone().map(|s| s.0),
    };
    let run_config = args.resume.as_ref().map(|d| d.join("config.toml"));
    anyhow::ensure!(
        args.resume.is_none() || args.run.set.is_empty(),
        "--set cannot change the config of a resumed run (its config.toml); start a new run with --out"
    );
    let mut cfg = Config::load(args.run.config.as_deref().or(run_config.as_deref()))?.with_settings(&args.run.set)?;
    if let Some(algo) = args.algo {
        anyhow::ensure!(
            args.resume.is_none() || algo == cfg.algorithm,
            "--algo {} does not match the resumed run's algorithm {}",
            algo.name(),
            cfg.algorithm.name()
        );
        cfg.algorithm = algo;
    }
    // A resumed one-seed run goes on with the seed its checkpoint names.
    let seed = match (&args.resume, &seeds) {
        (Some(dir), None) => match checkpoint_seeds(dir).ok().as_deref() {
            Some(&[saved]) => {
                anyhow::ensure!(
                    args.run.seed == 0 || args.run.seed == saved,
                    "{} was trained with --seed {saved}, not {}",
                    dir.display(),
                    args.run.seed
                );
                saved
            }
            _ => args.run.seed,
        },
        _ => args.run.seed,
    };
    let device = args.run.backend.device()?;
    if args.profile && uav_marl::backend::is_gpu(&device) && !uav_marl::launches::install() {
        eprintln!("note: another logger is installed; --profile will not count kernel launches");
    }
    let options = RunOptions {
        episodes: args.episodes.unwrap_or(cfg.train.episodes),
        cfg,
        out: out.clone(),
        resume: args.resume.is_some(),
        seed,
        engine: args.run.engine.unwrap_or(args.run.backend.default_engine()),
        eval_episodes: args.eval_episodes,
        render_at: args.render_at,
        mcap_every: args.mcap_every,
        mcap_episodes: args.mcap_episodes,
        progress: true,
        profile: args.profile,
    };
    let Some(seeds) = seeds else {
        let run = uav_marl::run::run(&options, &device)?;
        println!("{}", serde_json::to_string(&run.metrics)?);
        return Ok(());
    };
    anyhow::ensure!(
        seeds.len() == 1 || options.cfg.algorithm.batches_seeds(),
        "{} trains one seed at a time: run `train --seed S` per seed, or a sweep",
        options.cfg.algorithm.label()
    );
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    if !options.resume {
        std::fs::write(out.join("config.toml"), options.cfg.to_toml()).context("writing config.toml")?;
    }
    let runs: Vec<RunOptions> =
        seeds.iter().map(|&seed| RunOptions { seed, out: seed_dir(&out, seed), ..options.clone() }).collect();
    let results = uav_marl::run::run_seeds(&runs, Some(&batch_dir), &device)?;
    for (seed, run) in seeds.iter().zip(results) {
        println!("{}", serde_json::json!({ "seed": seed, "metrics": run.metrics }));
    }
    Ok(())
}

/// What `eval --json` prints.
#[derive(Debug, Serialize)]
struct EvalReport {
    policy: String,
    backend: String,
    engine: String,
    envs: usize,
    seed: u64,
    config: String,
    #[serde(flatten)]
    metrics: EvalMetrics,
    env_steps: u64,
    seconds: f64,
    layout_failures: u64,
    /// The --mcap recording, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    recording: Option<Recording>,
}

/// What an `eval --mcap` recording wrote.
#[derive(Debug, Serialize)]
struct Recording {
    file: String,
    episodes: usize,
    bytes: u64,
    seconds: f64,
}

fn eval(args: EvalArgs) -> Result<()> {
    let (cfg, config_name) = args.policy.config(&args.run)?;
    anyhow::ensure!(args.episodes >= 1, "--episodes must be at least 1 (got {})", args.episodes);
    let mut envs = args.envs.unwrap_or(args.episodes.min(256));
    anyhow::ensure!(envs >= 1, "--envs must be at least 1 (got {envs})");
    if envs > args.episodes {
        // Each environment runs one test layout at a time: more would step layouts nobody asked for.
        eprintln!("note: --envs {envs} capped at --episodes {}", args.episodes);
        envs = args.episodes;
    }
    let record = args.record.unwrap_or(args.episodes.min(20));
    anyhow::ensure!(args.mcap.is_none() || record >= 1, "--record must be at least 1 (got {record})");
    let device = args.run.backend.device()?;
    device.seed(args.run.seed);
    let engine = args.run.engine.unwrap_or(args.run.backend.default_engine());
    let mut env = BatchedEnv::new(&cfg, envs, test_seed(args.run.seed), &device, engine)?;
    let learner = args.policy.learner(&cfg, &device)?;
    let mut policy = policy_of(&learner, args.policy.policy);
    let run = evaluate(&mut env, policy.as_mut(), args.episodes, !args.json)?;
    let mut recording = None;
    if let Some(path) = &args.mcap {
        let t = std::time::Instant::now();
        let eps = record_test_episodes(&cfg, &device, engine, args.run.seed, record, policy.as_mut())?;
        let info = RunInfo {
            config_toml: cfg.to_toml(),
            seed: args.run.seed,
            policy: args.policy.name(&cfg),
            checkpoint: args.policy.checkpoint.as_ref().map(|d| d.display().to_string()),
        };
        mcap_log::write(path, env.params(), &eps, &info)?;
        let bytes = std::fs::metadata(path)?.len();
        recording = Some(Recording {
            file: path.display().to_string(),
            episodes: eps.len(),
            bytes,
            seconds: t.elapsed().as_secs_f64(),
        });
    }
    let report = EvalReport {
        policy: args.policy.name(&cfg),
        backend: args.run.backend.name().to_string(),
        engine: format!("{engine:?}").to_lowercase(),
        envs,
        seed: args.run.seed,
        config: config_name,
        metrics: run.metrics,
        env_steps: run.env_steps,
        seconds: run.seconds,
        layout_failures: env.layout_failures(),
        recording,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report).context("serializing the report")?);
        return Ok(());
    }
    let m = &report.metrics;
    println!(
        "policy {} on {} ({} engine), {} envs, seed {}, config {}",
        report.policy, report.backend, report.engine, envs, report.seed, report.config
    );
    println!("{:<18} {:>12}", "metric", "value");
    for (name, v) in [
        ("episodes", m.episodes as f64),
        ("completion_rate", m.completion_rate),
        ("all_done_rate", m.all_done_rate),
        ("crash_rate", m.crash_rate),
        ("mean_crashes", m.mean_crashes),
        ("mean_return", m.mean_return),
        ("mean_energy_j", m.mean_energy_j),
        ("mean_steps", m.mean_steps),
    ] {
        println!("{name:<18} {v:>12.4}");
    }
    println!("{} env steps in {:.2} s", report.env_steps, report.seconds);
    if let Some(r) = &report.recording {
        println!("recorded {} episodes into {} ({} bytes) in {:.2} s", r.episodes, r.file, r.bytes, r.seconds);
    }
    if report.layout_failures > 0 {
        eprintln!("warning: {} layouts could not be sampled and were reused", report.layout_failures);
    }
    Ok(())
}

fn compare(args: CompareArgs) -> Result<()> {
    let cfg = Config::load(args.config.as_deref())?.with_settings(&args.set)?;
    anyhow::ensure!(args.seeds >= 1, "--seeds must be at least 1 (got {})", args.seeds);
    anyhow::ensure!(args.eval_episodes >= 1, "--eval-episodes must be at least 1");
    let device = args.backend.device()?;
    let options = CompareOptions {
        episodes: args.episodes.unwrap_or(cfg.train.episodes),
        cfg,
        algorithms: args.algos,
        seeds: (args.first_seed..args.first_seed + args.seeds).collect(),
        out: args.out.clone(),
        eval_episodes: args.eval_episodes,
        engine: args.engine.unwrap_or(args.backend.default_engine()),
        progress: true,
    };
    uav_marl::compare::compare(&options, &device)?;
    print!("{}", std::fs::read_to_string(args.out.join("table3.md"))?);
    Ok(())
}

fn sweep(args: SweepArgs) -> Result<()> {
    use uav_marl::sweep::{Manifest, SlurmResources, merge, run_sweep, slurm_script};
    if let Some(SweepAction::Merge { dir }) = &args.action {
        let (table, incomplete) = merge(dir)?;
        print!("{}", std::fs::read_to_string(dir.join("results.md"))?);
        eprintln!("{} grid points merged, {} runs incomplete", table.len(), incomplete.len());
        return Ok(());
    }
    let file = args.file.as_ref().context("give a sweep file (or `sweep merge DIR`)")?;
    let manifest = Manifest::from_file(file)?;
    let stem = file.file_stem().map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/sweep-{stem}")));
    if let Some(script) = &args.slurm_script {
        anyhow::ensure!(args.slurm_shards >= 1, "--slurm-shards must be at least 1");
        let abs = |p: &std::path::Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        let exe = std::env::current_exe().context("cannot find this program's path")?;
        let resources = SlurmResources {
            shards: args.slurm_shards,
            cpus: args.slurm_cpus,
            mem: args.slurm_mem.clone(),
            time: args.slurm_time.clone(),
            partition: args.slurm_partition.clone(),
            gpus: args.slurm_gpus,
        };
        manifest.save_or_check(&out)?;
        let text = slurm_script(&exe, &abs(file), &abs(&out), args.backend.name(), &resources);
        std::fs::write(script, text).with_context(|| format!("cannot write {}", script.display()))?;
        println!(
            "wrote {}: {} array tasks over {} runs",
            script.display(),
            args.slurm_shards,
            manifest.runs(&out)?.len()
        );
        println!("submit:  sbatch {}", script.display());
        println!("merge:   {} sweep merge {}   (when every array task has ended)", exe.display(), out.display());
        return Ok(());
    }
    if args.dry_run {
        for r in manifest.runs(&out)? {
            let mine = Manifest::in_shard(&r, args.shard);
            if mine {
                println!(
                    "{:>4}  {:<50} seed {:<4} {:?}  {}",
                    r.index,
                    r.point.name,
                    r.seed,
                    manifest.status(&r),
                    r.dir.display()
                );
            }
        }
        return Ok(());
    }
    let device = args.backend.device()?;
    let engine = args.engine.unwrap_or(args.backend.default_engine());
    run_sweep(&manifest, &out, args.shard, engine, &device, true)
}

fn render_cmd(args: RenderArgs) -> Result<()> {
    let (cfg, _) = args.policy.config(&args.run)?;
    anyhow::ensure!(args.size >= 200, "--size must be at least 200 pixels (got {})", args.size);
    anyhow::ensure!(
        args.out.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")),
        "--out must name a .png file (the .svg is written beside it), got {}",
        args.out.display()
    );
    let device = args.run.backend.device()?;
    device.seed(args.run.seed);
    let engine = args.run.engine.unwrap_or(args.run.backend.default_engine());
    let learner = args.policy.learner(&cfg, &device)?;
    let mut policy = policy_of(&learner, args.policy.policy);
    let eps = record_test_episodes(&cfg, &device, engine, args.run.seed, args.episode + 1, policy.as_mut())?;
    let what = format!("{}, test layout {} of seed {}", args.policy.name(&cfg), args.episode, args.run.seed);
    draw(&args.out, &cfg, &eps[args.episode], &what, args.size)?;
    println!("wrote {} and {}", args.out.display(), args.out.with_extension("svg").display());
    Ok(())
}

fn inspect(args: InspectArgs) -> Result<()> {
    let r = mcap_log::inspect(&args.file)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!("{}: {} messages in {} chunks", args.file.display(), r.messages, r.chunks);
    let (t0, t1) = r.time_range_ns;
    println!("log_time {:.3} s .. {:.3} s ({t0} .. {t1} ns)", t0 as f64 * 1e-9, t1 as f64 * 1e-9);
    println!("{:<12} {:<26} {:<11} {:<9} {:>9}", "topic", "schema", "schema enc", "msg enc", "messages");
    for c in &r.channels {
        println!(
            "{:<12} {:<26} {:<11} {:<9} {:>9}",
            c.topic, c.schema, c.schema_encoding, c.message_encoding, c.messages
        );
    }
    for (name, media, bytes) in &r.attachments {
        println!("attachment {name} ({media}, {bytes} bytes)");
    }
    for (name, entries) in &r.metadata {
        println!("metadata {name}:");
        for (k, v) in entries {
            if v.contains('\n') {
                println!("  {k}: ({} lines)", v.lines().count());
            } else {
                println!("  {k}: {v}");
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    // End quietly when the reader of stdout goes away (`uav-marl inspect F | head`), as other
    // command-line tools do, instead of panicking on the broken pipe.
    #[cfg(unix)]
    // SAFETY: sets the default action of one signal, before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(args) => eval(args),
        Command::Train(args) => train(args),
        Command::Compare(args) => compare(args),
        Command::Sweep(args) => sweep(args),
        Command::Render(args) => render_cmd(args),
        Command::Inspect(args) => inspect(args),
        Command::Config => {
            print!("{}", uav_marl::config::PAPER_TOML);
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
