//! `uav-marl train`: one seed, or several seeds trained as one batch (MA-SAC).

use std::path::PathBuf;

use anyhow::Result;

use uav_marl::algo::Algorithm;
use uav_marl::config::Config;
use uav_marl::launch::TrainRequest;
use uav_marl::train::MAX_BATCH_SEEDS;

use super::*;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Episodes to train (default: `train.episodes` of the config, the paper's 50,000). A new
    /// run writes the count into its `config.toml` as `train.episodes`, so that `--resume`
    /// without `--episodes` goes on to it.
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
    /// config.toml, up to the same episode count; metrics.csv is appended to. From an exact
    /// checkpoint (a stop by signal, or `train.exact_checkpoints`) the run goes on exactly as if
    /// it had never stopped.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Start a new run (counts at zero) from the learner in this run folder's last checkpoint:
    /// its networks, targets, temperature, optimizer states and reward statistics, under this
    /// run's config (another reward or schedule, say). The networks must have the same shapes
    /// (team, tasks, obstacles, sharing, critic state, width); the replay warm-up is collected
    /// by the loaded policy. One seed; a batched run's seed is its folder `RUN/seed_S`.
    #[arg(long, conflicts_with_all = ["resume", "seeds"])]
    init_from: Option<PathBuf>,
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
    /// Replace the run that `--out` holds: the files a run writes there are removed first (other
    /// files stay). Without it, `train --out DIR` on a folder holding a run is refused.
    #[arg(long, conflicts_with = "resume")]
    overwrite: bool,
}

/// The seeds of `train --seeds`.
#[derive(Debug, Clone, PartialEq)]
struct SeedList(Vec<u64>);

/// Parses `--seeds`: `A..B`, `A..=B` or `A,B,C` (no repeats).
fn parse_seeds(text: &str) -> Result<SeedList, String> {
    let num = |t: &str| t.trim().parse::<u64>().map_err(|_| format!("`{t}` is not a seed (a whole number)"));
    let range = |a: u64, b: u64| -> Result<std::ops::Range<u64>, String> {
        match b.saturating_sub(a) {
            len if len > MAX_BATCH_SEEDS as u64 => Err(format!(
                "`{text}` names {len} seeds: at most {MAX_BATCH_SEEDS} train as one batch; run more as a sweep"
            )),
            _ => Ok(a..b),
        }
    };
    let seeds: Vec<u64> = if let Some((a, b)) = text.split_once("..=") {
        range(num(a)?, num(b)?.saturating_add(1))?.collect()
    } else if let Some((a, b)) = text.split_once("..") {
        range(num(a)?, num(b)?)?.collect()
    } else {
        text.split(',').map(num).collect::<Result<_, _>>()?
    };
    if seeds.is_empty() {
        return Err(format!("`{text}` names no seeds"));
    }
    if seeds.len() > MAX_BATCH_SEEDS {
        return Err(format!("`{text}` names {} seeds: at most {MAX_BATCH_SEEDS} train as one batch", seeds.len()));
    }
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != seeds.len() {
        return Err(format!("`{text}` names a seed twice"));
    }
    Ok(SeedList(seeds))
}

pub fn train(args: TrainArgs) -> Result<()> {
    anyhow::ensure!(
        args.resume.is_none() || args.run.set.is_empty(),
        "--set cannot change the config of a resumed run (its config.toml); start a new run with --out"
    );
    let config = match (&args.run.config, &args.resume) {
        (None, Some(_)) => None,
        // --algo first, so that the settings are checked against the algorithm that trains.
        (given, _) => {
            let mut cfg = Config::load(given.as_deref())?;
            cfg.algorithm = args.algo.unwrap_or(cfg.algorithm);
            Some(cfg.with_settings(&args.run.set)?)
        }
    };
    let request = TrainRequest {
        config,
        algo: args.algo,
        episodes: args.episodes,
        out: args.out,
        resume: args.resume,
        init_from: args.init_from,
        seed: args.run.seed,
        seeds: args.seeds.map(|s| s.0),
        backend: args.run.backend,
        engine: args.run.engine,
        eval_episodes: args.eval_episodes,
        render_at: args.render_at,
        mcap_every: args.mcap_every,
        mcap_episodes: args.mcap_episodes,
        profile: args.profile,
        overwrite: args.overwrite,
        progress: true,
    };
    // One line of JSON per seed; a one-seed run's line is its metrics alone.
    let outcome = uav_marl::launch::train(&request)?;
    for run in &outcome.runs {
        let line = if outcome.batched { serde_json::to_string(run)? } else { serde_json::to_string(&run.metrics)? };
        println!("{line}");
    }
    Ok(())
}
