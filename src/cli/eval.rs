//! `uav-marl eval`: a policy on the held-out test layouts, as a table or JSON, optionally recorded to MCAP.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use uav_marl::env::BatchedEnv;
use uav_marl::eval::{EvalMetrics, evaluate, test_seed};
use uav_marl::log::mcap::{self as mcap_log, RunInfo};
use uav_marl::run::record_test_episodes;

use super::*;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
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

pub fn eval(args: EvalArgs) -> Result<()> {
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
    let mut env = BatchedEnv::new(&cfg.env_params()?, envs, test_seed(args.run.seed), &device, engine)?;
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
