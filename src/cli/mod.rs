//! The command line: one file per command, each with its arguments beside its body; here the
//! top-level parser and the options that several commands share.

mod compare;
mod curves;
mod eval;
mod export;
mod inspect;
mod render;
mod sweep;
mod train;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand, ValueEnum};

use compare::CompareArgs;
use curves::CurvesArgs;
use eval::EvalArgs;
use export::ExportArgs;
use inspect::InspectArgs;
use render::RenderArgs;
use sweep::SweepArgs;
use train::TrainArgs;

use uav_marl::algo::Learner;
use uav_marl::backend::BackendKind;
use uav_marl::checkpoint::{load_policy, policy_folders};
use uav_marl::config::{Config, Setting};
use uav_marl::env::Engine;
use uav_marl::oracle::{LocalOraclePolicy, OraclePolicy, Policy, RandomPolicy};
use uav_marl::train::Greedy;

/// Batched multi-UAV cooperative task assignment with multi-agent RL (MA-SAC and baselines).
#[derive(Debug, Parser)]
#[command(name = "uav-marl", version, about)]
pub struct Cli {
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
    /// Draw the training curves of run folders side by side, against episodes, environment steps and wall time.
    Curves(CurvesArgs),
    /// Run a sweep file's grid x seeds (or one shard of it), or `sweep merge DIR` its results.
    Sweep(SweepArgs),
    /// Draw one test episode of a policy as a top view (PNG and SVG): the paper's Figs. 4-6.
    Render(RenderArgs),
    /// Write a trained run's greedy policy as an ONNX file (for ONNX Runtime and other ONNX tools).
    Export(ExportArgs),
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
    /// The oracle's planner on each UAV's own view (itself and the UAVs it senses): a
    /// reference for decentralized execution.
    LocalOracle,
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
        self.checkpoint.as_deref().map(policy_folders)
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
        let cfg = match (&run.config, &path) {
            (None, Some(stored)) => Config::from_run_file(stored)?,
            _ => Config::load(path.as_deref())?,
        };
        Ok((cfg.with_settings(&run.set)?, name))
    }

    /// The checkpoint's learner, if any.
    fn learner(&self, cfg: &Config, device: &burn::tensor::Device) -> Result<Option<Box<dyn Learner>>> {
        self.checkpoint.as_deref().map(|path| load_policy(cfg, path, device, None)).transpose()
    }

    /// The policy's name in reports.
    fn name(&self, cfg: &Config) -> String {
        match &self.checkpoint {
            Some(dir) => format!("{} ({})", cfg.algorithm.name(), dir.display()),
            None => self.policy.to_possible_value().expect("no variant is skipped").get_name().to_owned(),
        }
    }
}

/// The policy to run: the learner's greedy policy if there is one, else the named one.
fn policy_of<'a>(learner: &'a Option<Box<dyn Learner>>, kind: PolicyKind) -> Box<dyn Policy + 'a> {
    match (learner, kind) {
        (Some(l), _) => Box::new(Greedy(l.as_ref())),
        (None, PolicyKind::Oracle) => Box::new(OraclePolicy),
        (None, PolicyKind::Random) => Box::new(RandomPolicy),
        (None, PolicyKind::LocalOracle) => Box::new(LocalOraclePolicy),
    }
}

/// Runs the command that `cli` names.
pub fn run(cli: Cli) -> Result<()> {
    // The training commands stop at a step boundary with an exact checkpoint on SIGTERM, SIGINT
    // or SIGUSR1; the others keep the default actions.
    if matches!(cli.command, Command::Train(_) | Command::Compare(_) | Command::Sweep(_)) {
        uav_marl::signals::install()?;
    }
    match cli.command {
        Command::Eval(args) => eval::eval(args),
        Command::Train(args) => train::train(args),
        Command::Compare(args) => compare::compare(args),
        Command::Curves(args) => curves::curves(args),
        Command::Sweep(args) => sweep::sweep(args),
        Command::Render(args) => render::render_cmd(args),
        Command::Export(args) => export::export(args),
        Command::Inspect(args) => inspect::inspect(args),
        Command::Config => {
            print!("{}", uav_marl::config::PAPER_TOML);
            Ok(())
        }
    }
}
