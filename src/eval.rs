//! Test episodes and their metrics (docs/design.md section 4).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::env::{BatchedEnv, NUM_INFO, info};
use crate::oracle::Policy;

/// Domain tag mixed into evaluation seeds so test layouts never coincide with training ones.
const EVAL_STREAM: u64 = 0x7E57_0000_0000_0000;

/// The layout-stream seed of test episodes for a user-facing `seed`.
pub fn test_seed(seed: u64) -> u64 {
    seed ^ EVAL_STREAM
}

/// Metrics over a set of finished test episodes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalMetrics {
    /// Episodes evaluated.
    pub episodes: usize,
    /// Completed tasks / tasks, averaged over episodes (paper Table 3).
    pub completion_rate: f64,
    /// Fraction of episodes in which every task was completed.
    pub all_done_rate: f64,
    /// Fraction of episodes with at least one crash.
    pub crash_rate: f64,
    /// Crashed UAVs per episode.
    pub mean_crashes: f64,
    /// Team return (sum over UAVs and steps), averaged over episodes.
    pub mean_return: f64,
    /// Team communication energy E_com (eq. 7) per episode, J.
    pub mean_energy_j: f64,
    /// Episode length in steps.
    pub mean_steps: f64,
}

impl EvalMetrics {
    /// Aggregates per-episode info rows (`[episodes][5]`, see [`info`]) for `n_tasks` tasks.
    pub fn from_episodes(rows: &[[f32; NUM_INFO]], n_tasks: usize) -> Self {
        let n = rows.len().max(1) as f64;
        let mean = |f: &dyn Fn(&[f32; NUM_INFO]) -> f64| rows.iter().map(f).sum::<f64>() / n;
        Self {
            episodes: rows.len(),
            completion_rate: mean(&|r| f64::from(r[info::COMPLETED]) / n_tasks as f64),
            all_done_rate: mean(&|r| f64::from(r[info::COMPLETED] as usize >= n_tasks)),
            crash_rate: mean(&|r| f64::from(r[info::CRASHES] > 0.0)),
            mean_crashes: mean(&|r| f64::from(r[info::CRASHES])),
            mean_return: mean(&|r| f64::from(r[info::RETURN])),
            mean_energy_j: mean(&|r| f64::from(r[info::ENERGY])),
            mean_steps: mean(&|r| f64::from(r[info::STEPS])),
        }
    }
}

/// Result of [`evaluate`]: the metrics and the raw per-episode rows.
#[derive(Debug, Clone)]
pub struct EvalRun {
    /// Aggregated metrics.
    pub metrics: EvalMetrics,
    /// Per-episode info rows, in (env, episode) order.
    pub episodes: Vec<[f32; NUM_INFO]>,
    /// Environment steps taken (all environments), including steps of environments that had
    /// already delivered their share of episodes.
    pub env_steps: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Runs `policy` on the first `episodes` held-out test layouts of `seed` ([`test_seed`]) of the
/// scenario of `cfg`, in at most 256 environments: what `eval`, a run's final evaluation and
/// `train.stop_test_episodes` score.
pub fn on_test_layouts(
    cfg: &crate::config::Config,
    seed: u64,
    episodes: usize,
    (device, engine): (&burn::tensor::Device, crate::env::Engine),
    policy: &mut dyn Policy,
    progress: bool,
) -> Result<EvalRun> {
    let mut env = BatchedEnv::new(&cfg.env_params()?, episodes.min(256), test_seed(seed), device, engine)?;
    evaluate(&mut env, policy, episodes, progress)
}

/// Runs `episodes` test episodes of `policy` on `env`.
///
/// Each environment contributes a fixed share of episodes (its first ones), so that short
/// episodes are not over-represented as they would be by taking the first finishers.
pub fn evaluate(env: &mut BatchedEnv, policy: &mut dyn Policy, episodes: usize, progress: bool) -> Result<EvalRun> {
    ensure!(episodes >= 1, "--episodes must be at least 1");
    let n_envs = env.n_envs();
    let quota: Vec<usize> = (0..n_envs).map(|e| episodes / n_envs + usize::from(e < episodes % n_envs)).collect();
    let mut taken = vec![0usize; n_envs];
    let mut rows: Vec<Vec<[f32; NUM_INFO]>> = vec![Vec::new(); n_envs];
    let bar = if progress { ProgressBar::new(episodes as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{spinner} eval [{elapsed_precise}] {wide_bar} {pos}/{len} episodes ({eta} left)")
            .expect("valid template"),
    );
    let start = Instant::now();
    let mut obs = env.observe();
    let mut collected = 0;
    let mut env_steps = 0u64;
    while collected < episodes {
        let actions = policy.act(env, &obs);
        let out = env.step(actions);
        env_steps += n_envs as u64;
        let done = out.done.clone().try_into_vec_as::<f32>()?;
        if done.iter().any(|&d| d != 0.0) {
            let ep = out.episode.clone().try_into_vec_as::<f32>()?;
            for e in 0..n_envs {
                if done[e] == 0.0 || taken[e] >= quota[e] {
                    continue;
                }
                let mut row = [0.0; NUM_INFO];
                row.copy_from_slice(&ep[e * NUM_INFO..(e + 1) * NUM_INFO]);
                rows[e].push(row);
                taken[e] += 1;
                collected += 1;
                bar.inc(1);
            }
        }
        obs = out.obs;
    }
    bar.finish_and_clear();
    let episodes: Vec<[f32; NUM_INFO]> = rows.into_iter().flatten().collect();
    Ok(EvalRun {
        metrics: EvalMetrics::from_episodes(&episodes, env.params().n_tasks),
        episodes,
        env_steps,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Column names of the per-episode CSV: the [`info`] values in their order.
pub const EPISODES_HEADER: &str = "completed,crashes,energy_j,steps,return";

/// Writes per-episode info rows (one test episode per line) as CSV.
pub fn write_episodes(path: &Path, rows: &[[f32; NUM_INFO]]) -> Result<()> {
    let mut text = format!("{EPISODES_HEADER}\n");
    for r in rows {
        let fields: Vec<String> = r.iter().map(f32::to_string).collect();
        text += &fields.join(",");
        text.push('\n');
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Reads a CSV written by [`write_episodes`].
pub fn read_episodes(path: &Path) -> Result<Vec<[f32; NUM_INFO]>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some(EPISODES_HEADER) {
        bail!("{} is not a per-episode evaluation file (header `{EPISODES_HEADER}`)", path.display());
    }
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let v: Vec<f32> = l
                .split(',')
                .map(|x| x.trim().parse::<f32>())
                .collect::<Result<_, _>>()
                .with_context(|| format!("{} line {}: not {NUM_INFO} numbers", path.display(), i + 2))?;
            let row: [f32; NUM_INFO] = v
                .try_into()
                .map_err(|_| anyhow::anyhow!("{} line {}: not {NUM_INFO} values", path.display(), i + 2))?;
            Ok(row)
        })
        .collect()
}

/// Two-sided 95% Student-t quantiles for 1..=30 degrees of freedom.
const T95: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131, 2.120,
    2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
];

/// Mean and half-width of the 95% confidence interval of the mean (Student t over the values,
/// e.g. one per seed); the half-width is NaN for fewer than two values.
pub fn mean_ci95(values: &[f64]) -> (f64, f64) {
    let n = values.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::NAN);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let df = n - 1;
    // Beyond the table: the large-df expansion 1.96 + 2.4 / df (within 0.002 of the exact value).
    let t = if df <= T95.len() { T95[df - 1] } else { 1.96 + 2.4 / df as f64 };
    (mean, t * (var / n as f64).sqrt())
}
