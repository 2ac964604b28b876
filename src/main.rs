//! `uav-marl`: the command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use serde::Serialize;

use uav_marl::algo::masac::Masac;
use uav_marl::backend::BackendKind;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::eval::{EvalMetrics, evaluate, test_seed};
use uav_marl::oracle::{OraclePolicy, Policy, RandomPolicy};
use uav_marl::train::{Greedy, LogRow};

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
    /// Train MA-SAC (paper Algorithm 1) and evaluate the greedy policy on test episodes.
    Train(TrainArgs),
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
    /// Environment engine (default: fused kernel on CPU backends, tensor ops on wgpu).
    #[arg(long, value_enum)]
    engine: Option<Engine>,
}

#[derive(Debug, clap::Args)]
struct EvalArgs {
    /// Policy to evaluate (ignored with --checkpoint).
    #[arg(long, value_enum, default_value_t = PolicyKind::Oracle)]
    policy: PolicyKind,
    /// A `train --out` folder: evaluate its checkpoint's greedy policy (with its config.toml
    /// unless --config is given).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Number of test episodes.
    #[arg(long, default_value_t = 500)]
    episodes: usize,
    #[command(flatten)]
    run: RunArgs,
    /// Parallel environments (default: min(episodes, 256)).
    #[arg(long)]
    envs: Option<usize>,
    /// Print exactly one JSON object on stdout instead of a table.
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
    /// Output folder: `config.toml`, `metrics.csv` (one row per `train.log_every_episodes`),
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
}

fn train(args: TrainArgs) -> Result<()> {
    use std::io::Write as _;
    let out = args.resume.clone().unwrap_or(args.out.clone());
    let run_config = args.resume.as_ref().map(|d| d.join("config.toml"));
    let cfg = Config::load(args.run.config.as_deref().or(run_config.as_deref()))?;
    let episodes = args.episodes.unwrap_or(cfg.train.episodes);
    anyhow::ensure!(episodes >= 1, "--episodes must be at least 1 (got {episodes})");
    let device = args.run.backend.device()?;
    let engine = args.run.engine.unwrap_or(args.run.backend.default_engine());
    let resume = match &args.resume {
        Some(dir) => Some(uav_marl::train::read_checkpoint(&cfg, dir, &device)?),
        None => None,
    };
    let start = resume.as_ref().map_or(0, |r| r.episodes);
    device.seed(args.run.seed ^ start);
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let csv_path = out.join("metrics.csv");
    let mut csv = if resume.is_some() {
        eprintln!("resuming {} at episode {start} of {episodes}", out.display());
        std::fs::OpenOptions::new()
            .append(true)
            .open(&csv_path)
            .with_context(|| format!("cannot append to {}", csv_path.display()))?
    } else {
        std::fs::write(out.join("config.toml"), cfg.to_toml()).context("writing config.toml")?;
        let mut f =
            std::fs::File::create(&csv_path).with_context(|| format!("cannot create {}", csv_path.display()))?;
        writeln!(f, "{}", LogRow::CSV_HEADER)?;
        f
    };
    let on_row = |row: &LogRow| -> Result<()> {
        writeln!(csv, "{}", row.csv_line())?;
        csv.flush()?;
        eprintln!(
            "episodes {:>7}  return {:>8.2}  completion {:.3}  crash {:.3}  alpha {:.4}  critic {:.4}  {:.0} s",
            row.episodes, row.mean_return, row.completion_rate, row.crash_rate, row.alpha, row.critic_loss, row.seconds
        );
        Ok(())
    };
    let learner =
        uav_marl::train::train(&cfg, args.run.seed, &device, engine, episodes, true, Some(&out), resume, on_row)?;
    let mut env = BatchedEnv::new(&cfg, args.eval_episodes.min(256), test_seed(args.run.seed), &device, engine)?;
    let run = evaluate(&mut env, &mut Greedy(&learner), args.eval_episodes, true)?;
    let text = serde_json::to_string(&run.metrics)?;
    std::fs::write(out.join("eval.json"), &text).context("writing eval.json")?;
    println!("{text}");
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
}

fn eval(args: EvalArgs) -> Result<()> {
    let run_config = args.checkpoint.as_ref().map(|d| d.join("config.toml"));
    let cfg = Config::load(args.run.config.as_deref().or(run_config.as_deref()))?;
    anyhow::ensure!(args.episodes >= 1, "--episodes must be at least 1 (got {})", args.episodes);
    let envs = args.envs.unwrap_or(args.episodes.min(256));
    anyhow::ensure!(envs >= 1, "--envs must be at least 1 (got {envs})");
    let device = args.run.backend.device()?;
    device.seed(args.run.seed);
    let engine = args.run.engine.unwrap_or(args.run.backend.default_engine());
    let mut env = BatchedEnv::new(&cfg, envs, test_seed(args.run.seed), &device, engine)?;
    let learner = match &args.checkpoint {
        Some(dir) => {
            let p = env.params();
            Some(Masac::load_policy(cfg.masac.clone(), p.n_uavs, p.obs_dim(), &device, &dir.join("checkpoint"))?)
        }
        None => None,
    };
    let mut policy: Box<dyn Policy + '_> = match (&learner, args.policy) {
        (Some(l), _) => Box::new(Greedy(l)),
        (None, PolicyKind::Oracle) => Box::new(OraclePolicy),
        (None, PolicyKind::Random) => Box::new(RandomPolicy),
    };
    let run = evaluate(&mut env, policy.as_mut(), args.episodes, !args.json)?;
    let report = EvalReport {
        policy: match &args.checkpoint {
            Some(dir) => format!("masac ({})", dir.display()),
            None => format!("{:?}", args.policy).to_lowercase(),
        },
        backend: args.run.backend.name().to_string(),
        engine: format!("{engine:?}").to_lowercase(),
        envs,
        seed: args.run.seed,
        config: args
            .run
            .config
            .or(run_config)
            .map_or_else(|| "configs/paper.toml (embedded)".into(), |p| p.display().to_string()),
        metrics: run.metrics,
        env_steps: run.env_steps,
        seconds: run.seconds,
        layout_failures: env.layout_failures(),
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
    if report.layout_failures > 0 {
        eprintln!("warning: {} layouts could not be sampled and were reused", report.layout_failures);
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(args) => eval(args),
        Command::Train(args) => train(args),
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
