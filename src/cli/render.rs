//! `uav-marl render`: one test episode drawn as a top view (the paper's Figs. 4-6).

use std::path::PathBuf;

use anyhow::Result;

use uav_marl::run::{draw, record_test_episodes};

use super::*;

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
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

pub fn render_cmd(args: RenderArgs) -> Result<()> {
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
