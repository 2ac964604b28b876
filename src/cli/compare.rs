//! `uav-marl compare`: every algorithm over several seeds, the paper's Table 3 and Fig. 3.

use std::path::PathBuf;

use anyhow::{Context, Result};

use uav_marl::algo::Algorithm;
use uav_marl::backend::BackendKind;
use uav_marl::compare::CompareOptions;
use uav_marl::config::{Config, Setting};
use uav_marl::env::Engine;

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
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

pub fn compare(args: CompareArgs) -> Result<()> {
    // The settings apply to every algorithm's runs, so each algorithm checks them.
    let base = Config::load(args.config.as_deref())?;
    let for_algorithm = |algorithm: Algorithm| {
        let cfg = Config { algorithm, ..base.clone() };
        cfg.with_settings(&args.set).with_context(|| format!("for {}", algorithm.label()))
    };
    let cfg = for_algorithm(args.algos.first().copied().unwrap_or(base.algorithm))?;
    for &algorithm in args.algos.iter().skip(1) {
        for_algorithm(algorithm)?;
    }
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
