//! `uav-marl export`: a trained run's greedy policy as an ONNX file.

use std::path::PathBuf;

use anyhow::Result;

use uav_marl::checkpoint::{episodes_in, load_policy, policy_folders};
use uav_marl::config::Config;
use uav_marl::export::{onnx_policy, write_file};

use super::*;

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// A `train --out` folder (its last checkpoint, with its config.toml), or a checkpoint
    /// folder itself (a run's `checkpoint` or `checkpoint.old`); one seed's.
    run: PathBuf,
    /// The ONNX file to write: input `observations` [batch, N, D] float32, outputs `logits`
    /// [batch, N, 5] float32 and the greedy `actions` [batch, N] int64, the observation layout,
    /// counts and config as metadata (docs/cli.md, "export").
    #[arg(long, value_name = "FILE")]
    onnx: PathBuf,
}

pub fn export(args: ExportArgs) -> Result<()> {
    let (dir, checkpoint, _) = policy_folders(&args.run);
    let stored = dir.join("config.toml");
    anyhow::ensure!(stored.is_file(), "{} is not a run folder (no config.toml)", dir.display());
    let cfg = Config::from_run_file(&stored)?;
    let device = BackendKind::default_cpu().device()?;
    let learner = load_policy(&cfg, &args.run, &device, None)?;
    let bytes = onnx_policy(&cfg, &learner.policy_net(), episodes_in(&checkpoint))?;
    write_file(&args.onnx, &bytes)?;
    let p = cfg.env_params()?;
    println!(
        "wrote {} ({} bytes): the greedy {} policy, observations [batch, {}, {}] -> logits [batch, {}, 5], actions [batch, {}]",
        args.onnx.display(),
        bytes.len(),
        cfg.algorithm.label(),
        p.n_uavs,
        p.obs_dim(),
        p.n_uavs,
        p.n_uavs
    );
    Ok(())
}
