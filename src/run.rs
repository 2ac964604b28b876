//! One training run folder: train (or resume), log, draw and record along the way, evaluate;
//! what `train` does, and what `compare` does per algorithm and seed.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::tensor::Device;

use crate::algo::Learner;
use crate::config::Config;
use crate::env::{BatchedEnv, Engine, EnvParams};
use crate::eval::{EvalRun, evaluate, test_seed, write_episodes};
use crate::log::mcap::{self as mcap_log, RunInfo};
use crate::log::metrics::{LogRow, read_csv, read_csv_for_resume};
use crate::log::render::{self, title};
use crate::log::rollout::{self, Episode};
use crate::oracle::Policy;
use crate::train::{Greedy, Resume, read_checkpoint, train};

/// What one run does (see `uav-marl train --help` for each option).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The run's config (for a resumed run: the folder's `config.toml`).
    pub cfg: Config,
    /// The run folder.
    pub out: PathBuf,
    /// Continue from the folder's last checkpoint instead of starting fresh.
    pub resume: bool,
    /// Episodes to reach.
    pub episodes: usize,
    /// Seed of the layouts, the initialization and all sampling.
    pub seed: u64,
    /// Environment engine.
    pub engine: Engine,
    /// Test episodes of the final evaluation.
    pub eval_episodes: usize,
    /// Episode counts at which to draw the greedy policy on the first test layout.
    pub render_at: Vec<u64>,
    /// Record test episodes into `rollouts/` every this many episodes.
    pub mcap_every: Option<u64>,
    /// Episodes per recording.
    pub mcap_episodes: usize,
    /// Progress bars and a line per log row on stderr.
    pub progress: bool,
}

impl RunOptions {
    /// A run of a batch (`compare`, `sweep`): no progress lines beyond `progress`, the first test
    /// layout drawn before training and at the end, no recordings.
    #[allow(clippy::too_many_arguments)]
    pub fn unattended(
        cfg: Config,
        out: PathBuf,
        status: Status,
        episodes: usize,
        seed: u64,
        engine: Engine,
        eval_episodes: usize,
        progress: bool,
    ) -> Self {
        Self {
            cfg,
            out,
            resume: matches!(status, Status::Partial(_)),
            episodes,
            seed,
            engine,
            eval_episodes,
            render_at: vec![0],
            mcap_every: None,
            mcap_episodes: 1,
            progress,
        }
    }
}

/// Where a run folder stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Evaluated at the full episode count.
    Finished,
    /// Has a checkpoint at this many episodes.
    Partial(u64),
    /// Not started.
    New,
}

/// Where the run folder `dir` stands against a target of `episodes` (`eval_episodes.csv` is the
/// last file [`run`] writes).
pub fn status(dir: &Path, episodes: usize) -> Status {
    match checkpoint_episodes(dir) {
        Some(e) if e >= episodes as u64 && dir.join("eval_episodes.csv").is_file() => Status::Finished,
        Some(e) => Status::Partial(e),
        None => Status::New,
    }
}

/// Episodes of the run folder's last checkpoint, if it has one (also one a kill left as
/// `checkpoint.old`, see [`crate::train::recover_checkpoint`]).
pub fn checkpoint_episodes(dir: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(dir.join("checkpoint/meta.json"))
        .or_else(|_| std::fs::read_to_string(dir.join("checkpoint.old/meta.json")))
        .ok()?;
    serde_json::from_str::<serde_json::Value>(&text).ok()?["episodes"].as_u64()
}

/// Trains (or resumes) the run of `o` on `device`, writing its folder (`config.toml`,
/// `metrics.csv`, `reward_curve.png`, `checkpoint/`, renderings, recordings, `eval.json` and
/// `eval_episodes.csv`), and returns the final evaluation.
pub fn run(o: &RunOptions, device: &Device) -> Result<EvalRun> {
    anyhow::ensure!(o.episodes >= 1, "--episodes must be at least 1 (got {})", o.episodes);
    anyhow::ensure!(o.mcap_every != Some(0), "--mcap-every must be at least 1");
    anyhow::ensure!(o.mcap_episodes >= 1, "--mcap-episodes must be at least 1");
    anyhow::ensure!(o.eval_episodes >= 1, "--eval-episodes must be at least 1");
    let (cfg, out, seed, engine, episodes) = (&o.cfg, o.out.as_path(), o.seed, o.engine, o.episodes);
    let resume = match o.resume {
        true => read_checkpoint(cfg, out, device)?,
        false => {
            device.seed(seed);
            Resume::fresh(cfg, device)
        }
    };
    let start = resume.counts.episodes;
    if o.resume {
        device.seed(seed ^ start);
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let csv_path = out.join("metrics.csv");
    let mut csv = if o.resume {
        if o.progress {
            eprintln!("resuming {} at episode {start} of {episodes}", out.display());
        }
        // Rows logged after the checkpoint are trained again: drop them so none counts twice.
        let kept: Vec<LogRow> = read_csv_for_resume(&csv_path)?.into_iter().filter(|r| r.episodes <= start).collect();
        let mut text = format!("{}\n", LogRow::CSV_HEADER);
        kept.iter().for_each(|r| text += &format!("{}\n", r.csv_line()));
        let tmp = out.join("metrics.csv.tmp");
        std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, &csv_path)).context("rewriting metrics.csv")?;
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
    // Renderings and recordings of the greedy policy on the first test layouts.
    let mut render_at: Vec<u64> = o.render_at.iter().copied().filter(|&k| k >= start && k <= episodes as u64).collect();
    render_at.sort_unstable();
    let mut next_mcap = o.mcap_every.map(|k| (start / k + 1) * k);
    let label = cfg.algorithm.label();
    let snapshot = |learner: &dyn Learner, at: u64, render: bool, mcap: bool| -> Result<()> {
        if render {
            let eps = record_test_episodes(cfg, device, engine, seed, 1, &mut Greedy(learner))?;
            let what = format!("{label} after {at} training episodes");
            draw(&out.join(format!("trajectory_ep{at:06}.png")), cfg, &eps[0], &what, 800)?;
        }
        if mcap {
            let dir = out.join("rollouts");
            std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
            let eps = record_test_episodes(cfg, device, engine, seed, o.mcap_episodes, &mut Greedy(learner))?;
            let info = RunInfo {
                config_toml: cfg.to_toml(),
                seed,
                policy: cfg.algorithm.name().into(),
                checkpoint: Some(format!("{} at episode {at}", out.display())),
            };
            mcap_log::write(&dir.join(format!("ep{at:06}.mcap")), &EnvParams::from_config(cfg), &eps, &info)?;
        }
        Ok(())
    };
    if render_at.first() == Some(&start) && start == 0 {
        snapshot(resume.learner.as_ref(), 0, true, false)?;
        render_at.remove(0);
    }
    let on_row = |row: &LogRow, learner: &dyn Learner| -> Result<()> {
        // One write per row, so that a kill leaves at most one torn last line.
        csv.write_all(format!("{}\n", row.csv_line()).as_bytes())?;
        csv.flush()?;
        // Redrawn from the whole log, so that a resumed run's curve starts at episode 0.
        let rows = read_csv(&csv_path)?;
        crate::log::reward_curve(&rows, label, &out.join("reward_curve.png"))?;
        if o.progress {
            eprintln!(
                "episodes {:>7}  return {:>8.2}  completion {:.3}  crash {:.3}  alpha {:.4}  critic {:.4}  {:.0} s",
                row.episodes,
                row.mean_return,
                row.completion_rate,
                row.crash_rate,
                row.alpha,
                row.critic_loss,
                row.seconds
            );
        }
        let last = row.episodes >= episodes as u64;
        let render = last || render_at.first().is_some_and(|&k| row.episodes >= k);
        render_at.retain(|&k| k > row.episodes);
        let mcap = match (o.mcap_every, next_mcap) {
            (Some(every), Some(k)) if last || row.episodes >= k => {
                next_mcap = Some((row.episodes / every + 1) * every);
                true
            }
            _ => false,
        };
        snapshot(learner, row.episodes, render, mcap)
    };
    let learner = train(cfg, seed, device, engine, episodes, o.progress, Some(out), Some(resume), on_row)?;
    let mut env = BatchedEnv::new(cfg, o.eval_episodes.min(256), test_seed(seed), device, engine)?;
    let run = evaluate(&mut env, &mut Greedy(learner.as_ref()), o.eval_episodes, o.progress)?;
    std::fs::write(out.join("eval.json"), serde_json::to_string(&run.metrics)?).context("writing eval.json")?;
    write_episodes(&out.join("eval_episodes.csv"), &run.episodes)?;
    Ok(run)
}

/// Records `n` episodes of `policy` on the first `n` test layouts of `seed`.
pub fn record_test_episodes(
    cfg: &Config,
    device: &burn::tensor::Device,
    engine: Engine,
    seed: u64,
    n: usize,
    policy: &mut dyn Policy,
) -> Result<Vec<Episode>> {
    let mut env = BatchedEnv::new(cfg, n, test_seed(seed), device, engine)?;
    rollout::record(&mut env, policy)
}

/// Draws `episode` to `png` and to the .svg beside it.
pub fn draw(png: &Path, cfg: &Config, episode: &Episode, what: &str, size: u32) -> Result<()> {
    let p = EnvParams::from_config(cfg);
    let heading = title(what, &p, episode);
    render::render(png, &p, episode, &heading, size)?;
    render::render(&png.with_extension("svg"), &p, episode, &heading, size)
}
