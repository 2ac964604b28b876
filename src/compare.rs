//! The paper's comparison (Table 3 and Fig. 3): every algorithm trained over several seeds with
//! the same budget, each evaluated on held-out test episodes, with the oracle and the random
//! policy as upper and lower references.
//!
//! Runs go one after another, each in its own run folder `OUT/<algorithm>/seed_<s>`; a rerun
//! skips finished runs and resumes interrupted ones from their last checkpoint, so a long
//! comparison can be stopped and continued. (Seeds batched into one training are the sweeps
//! feature's.)

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use serde_json::{Value, json};

use crate::algo::Algorithm;
use crate::config::Config;
use crate::env::{Engine, NUM_INFO, info};
use crate::eval::{EvalMetrics, mean_ci95, on_test_layouts, read_episodes};
use crate::log::metrics::{LogRow, read_csv};
use crate::log::plot::{Panel, Series, save_panels};
use crate::oracle::{OraclePolicy, Policy, RandomPolicy};
use crate::run::{RunOptions, Status, run, status};

/// What `compare` runs.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// The base config (its `algorithm` is replaced by each of `algorithms`).
    pub cfg: Config,
    /// Algorithms to train.
    pub algorithms: Vec<Algorithm>,
    /// Training seeds (each also names its test layouts).
    pub seeds: Vec<u64>,
    /// Episodes per training run.
    pub episodes: usize,
    /// Output folder.
    pub out: PathBuf,
    /// Test episodes per evaluation.
    pub eval_episodes: usize,
    /// Environment engine.
    pub engine: Engine,
    /// Progress bars and log lines.
    pub progress: bool,
}

/// One evaluated policy for one seed.
#[derive(Debug, Clone)]
pub struct SeedResult {
    /// The seed.
    pub seed: u64,
    /// Metrics on the test episodes.
    pub metrics: EvalMetrics,
    /// Per-episode info rows.
    pub episodes: Vec<[f32; NUM_INFO]>,
    /// Training log (empty for the references).
    pub rows: Vec<LogRow>,
    /// Training wall time, s (0 for the references).
    pub train_seconds: f64,
    /// Tasks per episode of its scenario.
    pub n_tasks: usize,
}

/// A row of Table 3: one algorithm (or reference) over the seeds.
#[derive(Debug, Clone)]
pub struct TableRow {
    /// Display name.
    pub name: String,
    /// Per-seed results.
    pub seeds: Vec<SeedResult>,
}

impl TableRow {
    /// Mean and 95% half-width over the seeds of `f`.
    pub fn stat(&self, f: impl Fn(&SeedResult) -> f64) -> (f64, f64) {
        mean_ci95(&self.seeds.iter().map(f).collect::<Vec<_>>())
    }
}

/// Column names of `table3.csv`.
pub const TABLE_HEADER: &str = "algorithm,seeds,completion_rate,completion_ci95,all_done_rate,crash_rate,mean_energy_j,mean_return,return_ci95,train_completion_rate,train_seconds";

/// Trains and evaluates everything `o` names and writes `table3.md`, `table3.csv`, `fig3.png`,
/// `results.json` and `references.json` (marl-eval layout, [`write_marl_eval`]) into `o.out`;
/// returns the table's rows (algorithms, then oracle and random).
pub fn compare(o: &CompareOptions, device: &Device) -> Result<Vec<TableRow>> {
    if o.algorithms.is_empty() || o.seeds.is_empty() {
        bail!("compare needs at least one algorithm and one seed");
    }
    std::fs::create_dir_all(&o.out).with_context(|| format!("cannot create {}", o.out.display()))?;
    // The base config is kept beside the runs; a rerun must use the same one.
    let base = o.out.join("config.toml");
    let text = o.cfg.to_toml();
    // Compared as configs, so that keys added since count only where they change behaviour.
    match std::fs::read_to_string(&base) {
        Ok(old) => {
            let old = Config::from_run_toml(&old, &base.display().to_string())?;
            if old != o.cfg {
                bail!(
                    "{} holds a comparison with another config ({}: {}, where this one has the values in \
                     parentheses); use another --out or the same config",
                    o.out.display(),
                    base.display(),
                    old.differences(&o.cfg).join(", ")
                );
            }
        }
        Err(_) => std::fs::write(&base, &text).with_context(|| format!("writing {}", base.display()))?,
    }
    let total = o.algorithms.len() * o.seeds.len();
    let mut table = Vec::new();
    for (a, &algo) in o.algorithms.iter().enumerate() {
        let mut seeds = Vec::new();
        for (s, &seed) in o.seeds.iter().enumerate() {
            let k = a * o.seeds.len() + s + 1;
            seeds.push(train_one(o, algo, seed, device, k, total)?);
        }
        table.push(TableRow { name: algo.label().to_string(), seeds });
    }
    for (name, policy) in [("Oracle", &mut OraclePolicy as &mut dyn Policy), ("Random", &mut RandomPolicy)] {
        let mut seeds = Vec::new();
        for &seed in &o.seeds {
            device.seed(seed);
            let r = on_test_layouts(&o.cfg, seed, o.eval_episodes, (device, o.engine), policy, false)?;
            seeds.push(SeedResult {
                seed,
                metrics: r.metrics,
                episodes: r.episodes,
                rows: Vec::new(),
                train_seconds: 0.0,
                n_tasks: o.cfg.scenario.tasks,
            });
        }
        table.push(TableRow { name: name.to_string(), seeds });
    }
    write_table(&o.out, &table, o)?;
    write_fig3(&o.out.join("fig3.png"), &table[..o.algorithms.len()])?;
    write_marl_eval(&o.out, &table, &o.cfg)?;
    Ok(table)
}

/// Trains (or resumes, or just reads) one algorithm and seed.
fn train_one(
    o: &CompareOptions,
    algo: Algorithm,
    seed: u64,
    device: &Device,
    k: usize,
    total: usize,
) -> Result<SeedResult> {
    let dir = o.out.join(algo.name()).join(format!("seed_{seed}"));
    let status = status(&dir, o.episodes, o.cfg.train.max_seconds);
    if o.progress {
        let what = match status {
            Status::Finished => "done, read back",
            Status::Partial(_) => "resuming",
            Status::New => "training",
        };
        eprintln!("[{k}/{total}] {} seed {seed}: {what} ({})", algo.label(), dir.display());
    }
    if status != Status::Finished {
        let mut cfg = o.cfg.clone();
        cfg.algorithm = algo;
        let options =
            RunOptions::unattended(cfg, dir.clone(), status, o.episodes, seed, o.engine, o.eval_episodes, o.progress);
        let start = Instant::now();
        run(&options, device)?;
        if o.progress {
            eprintln!("[{k}/{total}] {} seed {seed}: {:.0} s", algo.label(), start.elapsed().as_secs_f64());
        }
    }
    read_run(&dir, seed, o.cfg.env_params()?.n_tasks)
}

/// Reads a finished run folder's evaluation and training log.
pub fn read_run(dir: &Path, seed: u64, n_tasks: usize) -> Result<SeedResult> {
    let episodes = read_episodes(&dir.join("eval_episodes.csv"))?;
    let rows = read_csv(&dir.join("metrics.csv"))?;
    Ok(SeedResult {
        seed,
        metrics: EvalMetrics::from_episodes(&episodes, n_tasks),
        train_seconds: train_seconds(&rows),
        episodes,
        rows,
        n_tasks,
    })
}

/// Training wall time from a log: the last row's cumulative `seconds` (logs from before resumed
/// runs kept counting restarted at each resume: those parts are added up).
pub fn train_seconds(rows: &[LogRow]) -> f64 {
    cumulative_seconds(rows).last().copied().unwrap_or(0.0)
}

/// Each row's training time counted from the run's start: `seconds` as logged, with the parts of
/// logs from before resumed runs kept counting (restarted at each resume) added up.
pub fn cumulative_seconds(rows: &[LogRow]) -> Vec<f64> {
    let (mut before, mut last) = (0.0, 0.0);
    rows.iter()
        .map(|r| {
            if r.seconds < last {
                before += last;
            }
            last = r.seconds;
            before + last
        })
        .collect()
}

/// `mean ± half` (just the mean without a finite half-width).
pub fn fmt_ci(mean: f64, half: f64, digits: usize) -> String {
    if half.is_finite() { format!("{mean:.digits$} ± {half:.digits$}") } else { format!("{mean:.digits$}") }
}

fn write_table(out: &Path, table: &[TableRow], o: &CompareOptions) -> Result<()> {
    let mut md = format!(
        "# Table 3: {} episodes per run, seeds {:?}, {} test episodes per seed\n\n\
         Greedy policies on the test episodes; mean over seeds, ± the half-width of the 95% confidence\n\
         interval (Student t over seeds). \"training completion\": the exploring policy's completion rate\n\
         in the last logged row of training.\n\n\
         | algorithm | task completion rate | all tasks done | crash rate | energy (J) | return | training completion | training time (s) | seeds |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        o.episodes, o.seeds, o.eval_episodes
    );
    let mut csv = format!("{TABLE_HEADER}\n");
    for row in table {
        let (c, c_ci) = row.stat(|s| s.metrics.completion_rate);
        let (d, _) = row.stat(|s| s.metrics.all_done_rate);
        let (x, _) = row.stat(|s| s.metrics.crash_rate);
        let (e, _) = row.stat(|s| s.metrics.mean_energy_j);
        let (r, r_ci) = row.stat(|s| s.metrics.mean_return);
        let (t, _) = row.stat(|s| s.train_seconds);
        let (tc, _) = row.stat(|s| s.rows.last().map_or(f64::NAN, |r| r.completion_rate));
        let tc_text = if tc.is_finite() { format!("{tc:.3}") } else { "-".into() };
        md += &format!(
            "| {} | {} | {d:.3} | {x:.3} | {e:.4} | {} | {tc_text} | {t:.0} | {} |\n",
            row.name,
            fmt_ci(c, c_ci, 4),
            fmt_ci(r, r_ci, 1),
            row.seeds.len()
        );
        csv += &format!("{},{},{c},{c_ci},{d},{x},{e},{r},{r_ci},{tc},{t}\n", row.name, row.seeds.len());
    }
    std::fs::write(out.join("table3.md"), md).context("writing table3.md")?;
    std::fs::write(out.join("table3.csv"), csv).context("writing table3.csv")
}

/// Fig. 3 of algorithms' seeds: [`write_curves`] of their training logs, mean return.
pub fn write_fig3(path: &Path, algos: &[TableRow]) -> Result<()> {
    let sets: Vec<CurveSet> = algos
        .iter()
        .map(|row| CurveSet { label: row.name.clone(), logs: row.seeds.iter().map(|s| s.rows.clone()).collect() })
        .collect();
    write_curves(path, &sets, CurveMetric::Return)
}

/// One curve of a training-curve figure: its legend label and the training logs of its seeds.
#[derive(Debug, Clone)]
pub struct CurveSet {
    /// Legend text.
    pub label: String,
    /// One training log per seed (`metrics.csv` rows).
    pub logs: Vec<Vec<LogRow>>,
}

/// What a training-curve figure plots against training progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CurveMetric {
    /// The mean team reward of the training episodes (the paper's Fig. 3).
    Return,
    /// The exploring policy's task completion rate on the training episodes.
    Completion,
}

impl CurveMetric {
    fn of(self, r: &LogRow) -> f64 {
        match self {
            CurveMetric::Return => r.mean_return,
            CurveMetric::Completion => r.completion_rate,
        }
    }

    fn label(self) -> &'static str {
        match self {
            CurveMetric::Return => "mean team reward",
            CurveMetric::Completion => "training completion rate",
        }
    }
}

/// Training curves, one per [`CurveSet`]: `metric` per log row, the band a 95% interval over the
/// seeds, against training episodes (the paper's axis) and, below it, against environment steps
/// and against training wall time (the on-policy learners spend far more environment steps per
/// second than the replay learners). Row `k` of every seed makes one point, at the seeds' mean
/// x, up to the shortest log. A set whose logs predate a quantity is left out of that panel.
pub fn write_curves(path: &Path, sets: &[CurveSet], metric: CurveMetric) -> Result<()> {
    let curves = |x_of: &dyn Fn(&[LogRow]) -> Vec<f64>| {
        let mut series = Vec::new();
        for set in sets {
            let xs: Vec<Vec<f64>> = set.logs.iter().map(|rows| x_of(rows)).collect();
            if xs.iter().flatten().any(|x| !x.is_finite()) {
                continue;
            }
            let len = set.logs.iter().map(Vec::len).min().unwrap_or(0);
            let mut points = Vec::new();
            let mut band = Vec::new();
            for k in 0..len {
                let x = xs.iter().map(|x| x[k]).sum::<f64>() / xs.len() as f64;
                let (m, h) = mean_ci95(&set.logs.iter().map(|rows| metric.of(&rows[k])).collect::<Vec<_>>());
                points.push((x, m));
                band.push(if h.is_finite() { (m - h, m + h) } else { (m, m) });
            }
            series.push(Series { label: set.label.clone(), points, band: Some(band) });
        }
        series
    };
    let what = match metric {
        CurveMetric::Return => "Mean episode reward (paper Fig. 3)",
        CurveMetric::Completion => "Task completion of the training episodes",
    };
    let panels = [
        Panel {
            title: format!("{what}, band: 95% interval over seeds"),
            x_label: "training episodes".into(),
            y_label: metric.label().into(),
            series: curves(&|rows| rows.iter().map(|r| r.episodes as f64).collect()),
        },
        Panel {
            title: "The same against environment steps (mean over seeds)".into(),
            x_label: "environment steps (lockstep steps x environments)".into(),
            y_label: metric.label().into(),
            series: curves(&|rows| rows.iter().map(|r| r.env_steps).collect()),
        },
        Panel {
            title: "The same against training wall time (mean over seeds)".into(),
            x_label: "training time (s)".into(),
            y_label: metric.label().into(),
            series: curves(&cumulative_seconds),
        },
    ];
    save_panels(path, &panels, 900, 520)
}

/// The metrics of every step and of `absolute_metrics` in the marl-eval files (marl-eval needs
/// the same names in both). Per test episode: the return, the fraction of tasks completed
/// (1 where all were done), 1 where a UAV crashed, the team's communication energy in J; per
/// step, the training log row's means of the same.
pub const MARL_EVAL_METRICS: [&str; 4] = ["return", "completion_rate", "crash_rate", "energy_j"];

/// The values of [`MARL_EVAL_METRICS`] for one test episode's info row (of `n_tasks` tasks).
fn episode_metrics(e: &[f32; NUM_INFO], n_tasks: usize) -> [f64; 4] {
    [
        f64::from(e[info::RETURN]),
        f64::from(e[info::COMPLETED]) / n_tasks as f64,
        f64::from(e[info::CRASHES] > 0.0),
        f64::from(e[info::ENERGY]),
    ]
}

/// Writes the marl-eval raw-data layout (docs/design.md section 4) into `dir`: `results.json` with the
/// trained rows of `table` (training log rows as evaluation steps, the test episodes as
/// `absolute_metrics`, the metrics of [`MARL_EVAL_METRICS`] in each), and `references.json`
/// with the rows that have no training (the oracle and random policies), when there are any:
/// their test episodes as `absolute_metrics`, and their test means at the trained runs' step
/// counts as steps (a flat line), so that marl-eval reads either file as it is. Returns the
/// paths written.
pub fn write_marl_eval(dir: &Path, table: &[TableRow], cfg: &Config) -> Result<Vec<PathBuf>> {
    let p = cfg.env_params()?;
    let task = format!("uavs{}_tasks{}_obstacles{}", p.n_uavs, p.n_tasks, p.n_obstacles);
    let is_reference = |row: &TableRow| row.seeds.iter().all(|s| s.rows.is_empty());
    let step_counts: Vec<u64> = table
        .iter()
        .find(|row| !is_reference(row))
        .map_or_else(Vec::new, |row| row.seeds[0].rows.iter().map(|r| r.episodes).collect());
    let step = |count: u64, values: [f64; 4]| {
        let mut step = serde_json::Map::from_iter([("step_count".to_string(), json!(count))]);
        step.extend(MARL_EVAL_METRICS.iter().zip(values).map(|(name, v)| (name.to_string(), json!([v]))));
        Value::Object(step)
    };
    let (mut trained, mut references) = (BTreeMap::new(), BTreeMap::new());
    for row in table {
        let mut runs = serde_json::Map::new();
        for s in &row.seeds {
            let per_episode: Vec<[f64; 4]> = s.episodes.iter().map(|e| episode_metrics(e, s.n_tasks)).collect();
            let columns: Vec<Vec<f64>> = (0..4).map(|k| per_episode.iter().map(|v| v[k]).collect()).collect();
            let mut run = serde_json::Map::new();
            if is_reference(row) {
                let means = columns.iter().map(|c| c.iter().sum::<f64>() / c.len().max(1) as f64).collect::<Vec<_>>();
                let means = [means[0], means[1], means[2], means[3]];
                for (k, &count) in step_counts.iter().enumerate() {
                    run.insert(format!("step_{k}"), step(count, means));
                }
            } else {
                for (k, r) in s.rows.iter().enumerate() {
                    run.insert(
                        format!("step_{k}"),
                        step(r.episodes, [r.mean_return, r.completion_rate, r.crash_rate, r.energy_j]),
                    );
                }
            }
            let absolute =
                MARL_EVAL_METRICS.iter().zip(columns).map(|(name, c)| (name.to_string(), json!(c))).collect();
            run.insert("absolute_metrics".into(), Value::Object(absolute));
            runs.insert(format!("run_{}", s.seed), Value::Object(run));
        }
        let to = if is_reference(row) { &mut references } else { &mut trained };
        to.insert(row.name.clone(), Value::Object(runs));
    }
    let mut written = Vec::new();
    for (name, algos) in [("results.json", trained), ("references.json", references)] {
        if algos.is_empty() {
            continue;
        }
        let path = dir.join(name);
        let doc = json!({ "uav_marl": { task.clone(): algos } });
        std::fs::write(&path, serde_json::to_string(&doc)?).with_context(|| format!("writing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}
