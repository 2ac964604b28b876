//! `uav-marl`: the command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use serde::Serialize;

use uav_marl::backend::BackendKind;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::eval::{EvalMetrics, evaluate, test_seed};
use uav_marl::oracle::{OraclePolicy, Policy, RandomPolicy};

/// Batched multi-UAV cooperative task assignment with multi-agent RL (MA-SAC and baselines).
#[derive(Debug, Parser)]
#[command(name = "uav-marl", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Evaluate a non-learning policy on test episodes (held-out layout seeds).
    Eval(EvalArgs),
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

#[derive(Debug, clap::Args)]
struct EvalArgs {
    /// Policy to evaluate.
    #[arg(long, value_enum, default_value_t = PolicyKind::Oracle)]
    policy: PolicyKind,
    /// Number of test episodes.
    #[arg(long, default_value_t = 500)]
    episodes: usize,
    /// Config file (TOML); default: the embedded paper config (`uav-marl config` prints it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of the test layouts and of the random policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Backend to run on (default: flex where built in, else ndarray).
    #[arg(long, value_enum, default_value_t = BackendKind::default_cpu())]
    backend: BackendKind,
    /// Parallel environments (default: min(episodes, 256)).
    #[arg(long)]
    envs: Option<usize>,
    /// Environment engine (default: fused kernel on CPU backends, tensor ops on wgpu).
    #[arg(long, value_enum)]
    engine: Option<Engine>,
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    json: bool,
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
    let cfg = Config::load(args.config.as_deref())?;
    anyhow::ensure!(args.episodes >= 1, "--episodes must be at least 1 (got {})", args.episodes);
    let envs = args.envs.unwrap_or(args.episodes.min(256));
    anyhow::ensure!(envs >= 1, "--envs must be at least 1 (got {envs})");
    let device = args.backend.device()?;
    device.seed(args.seed);
    let engine = args.engine.unwrap_or(args.backend.default_engine());
    let mut env = BatchedEnv::new(&cfg, envs, test_seed(args.seed), &device, engine)?;
    let mut policy: Box<dyn Policy> = match args.policy {
        PolicyKind::Oracle => Box::new(OraclePolicy),
        PolicyKind::Random => Box::new(RandomPolicy),
    };
    let run = evaluate(&mut env, policy.as_mut(), args.episodes, !args.json)?;
    let report = EvalReport {
        policy: format!("{:?}", args.policy).to_lowercase(),
        backend: args.backend.name().to_string(),
        engine: format!("{engine:?}").to_lowercase(),
        envs,
        seed: args.seed,
        config: args.config.map_or_else(|| "configs/paper.toml (embedded)".into(), |p| p.display().to_string()),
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
