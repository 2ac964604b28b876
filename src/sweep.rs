//! Sweeps (docs/design.md section 7): a grid of config values x seeds expanded into independent runs with
//! stable names, run whole or as one shard of N (for Slurm job arrays or any set of machines),
//! skipping finished runs and resuming interrupted ones; `merge` builds one results table.
//!
//! A sweep file:
//! ```toml
//! base = "configs/smoke.toml"   # optional, relative to the sweep file; default: the paper config
//! seeds = [0, 1, 2]
//! episodes = 20000              # optional; default: the base config's train.episodes
//! eval_episodes = 500           # optional
//! batch_seeds = 3               # optional; train a point's seeds in batches of 3 (MA-SAC)
//! [grid]                        # optional; any config key (dotted), each with a list of values
//! algorithm = ["masac", "vdn"]
//! "masac.target_entropy_ratio" = [0.1, 0.3]
//! ```
//! Runs live in `OUT/<point>/seed_<s>` with `<point>` = `key=value+key=value` in key order
//! (`base` for an empty grid); a batch of seeds keeps its checkpoint in
//! `OUT/<point>/batch_<s1>_<s2>..`; `OUT/sweep.json` records the expansion for `merge`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::compare::{SeedResult, TableRow, fmt_ci, read_run, write_fig3, write_marl_eval};
use crate::config::{Config, Setting};
use crate::env::Engine;
pub use crate::run::Status;
use crate::run::{RunOptions, run, run_seeds, status};

/// A sweep file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// Base config, relative to the sweep file (default: the embedded paper config).
    pub base: Option<PathBuf>,
    /// Training seeds of every grid point.
    pub seeds: Vec<u64>,
    /// Episodes per run (default: the base config's `train.episodes`).
    pub episodes: Option<usize>,
    /// Test episodes per run.
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    /// Seeds of a grid point trained together as one batch (where its algorithm allows, see
    /// [`crate::algo::Algorithm::batches_seeds`]): the point's seeds in chunks of this many.
    #[serde(default = "one")]
    pub batch_seeds: usize,
    /// Config keys and the values each takes.
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<toml::Value>>,
}

fn default_eval_episodes() -> usize {
    500
}

fn one() -> usize {
    1
}

/// One grid point: its name and the values it sets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// Stable name (folder name).
    pub name: String,
    /// `key = value` settings, in key order (values as TOML text).
    pub overrides: Vec<(String, String)>,
}

/// The expansion of a sweep, saved as `OUT/sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The base config as TOML.
    pub base_toml: String,
    /// Grid points in order.
    pub points: Vec<Point>,
    /// Seeds of every point.
    pub seeds: Vec<u64>,
    /// Episodes per run.
    pub episodes: usize,
    /// Test episodes per run.
    pub eval_episodes: usize,
    /// Seeds per batch.
    #[serde(default = "one")]
    pub batch_seeds: usize,
}

/// One run of a sweep.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// Index in the sweep's run order (points outer, seeds inner).
    pub index: usize,
    /// Index of its unit of work: the runs of one unit (one grid point's chunk of
    /// `batch_seeds` seeds) always go to the same shard.
    pub unit: usize,
    /// The batch folder of its unit, when the unit trains its seeds as one batch.
    pub batch: Option<PathBuf>,
    /// Its grid point.
    pub point: Point,
    /// Its config.
    pub cfg: Config,
    /// Its seed.
    pub seed: u64,
    /// Its folder.
    pub dir: PathBuf,
}

/// `I/N`: the I-th (from 0) of N disjoint shares of the runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This share, 0-based.
    pub index: usize,
    /// Number of shares.
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("'{s}' is not I/N (e.g. 0/4)"))?;
        let index: usize = i.trim().parse().map_err(|_| format!("'{i}' in '{s}' is not a number"))?;
        let count: usize = n.trim().parse().map_err(|_| format!("'{n}' in '{s}' is not a number"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {s}: need 0 <= I < N"));
        }
        Ok(Self { index, count })
    }
}

/// The value as it reads in a name: strings without quotes.
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

impl Manifest {
    /// Expands the sweep file at `path` (the base config is checked with every grid value).
    pub fn from_file(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read sweep file {}", path.display()))?;
        let file: SweepFile =
            toml::from_str(&text).with_context(|| format!("cannot parse sweep file {}", path.display()))?;
        let base = match &file.base {
            Some(b) => Config::from_file(&path.parent().unwrap_or(Path::new(".")).join(b))?,
            None => Config::paper(),
        };
        if file.seeds.is_empty() {
            bail!("{}: `seeds` must list at least one seed", path.display());
        }
        let mut points = vec![Point { name: String::new(), overrides: Vec::new() }];
        for (key, values) in &file.grid {
            if values.is_empty() {
                bail!("{}: grid key '{key}' has no values", path.display());
            }
            points = points
                .iter()
                .flat_map(|p| {
                    values.iter().map(move |v| {
                        let mut q = p.clone();
                        q.overrides.push((key.clone(), v.to_string()));
                        let part = format!("{key}={}", value_text(v));
                        q.name = if q.name.is_empty() { part } else { format!("{}+{part}", q.name) };
                        q
                    })
                })
                .collect();
        }
        if file.grid.contains_key("train.episodes") {
            bail!("{}: set the episodes of every run with `episodes`, not as a grid key", path.display());
        }
        for p in &mut points {
            if p.name.is_empty() {
                p.name = "base".into();
            }
            p.name = p.name.replace(['/', ' '], "_");
        }
        let mut names: Vec<&str> = points.iter().map(|p| p.name.as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            bail!("{}: two grid points would share the folder name '{}'", path.display(), w[0]);
        }
        let m = Self {
            episodes: file.episodes.unwrap_or(base.train.episodes),
            base_toml: base.to_toml(),
            points,
            seeds: file.seeds,
            eval_episodes: file.eval_episodes,
            batch_seeds: file.batch_seeds,
        };
        if m.episodes == 0 || m.eval_episodes == 0 || m.batch_seeds == 0 {
            bail!("{}: `episodes`, `eval_episodes` and `batch_seeds` must be at least 1", path.display());
        }
        for p in &m.points {
            m.config(p).with_context(|| format!("{}: grid point {}", path.display(), p.name))?;
        }
        Ok(m)
    }

    /// The config of grid point `p`.
    pub fn config(&self, p: &Point) -> Result<Config> {
        let settings: Vec<Setting> = p.overrides.iter().map(|(key, value)| Setting::new(key, value)).collect();
        Config::from_toml_str(&self.base_toml, "the sweep's base config")?.with_settings(&settings)
    }

    /// Every run, in order, with its folder under `out`.
    pub fn runs(&self, out: &Path) -> Result<Vec<RunSpec>> {
        let mut runs = Vec::new();
        let mut unit = 0;
        for p in &self.points {
            let cfg = self.config(p)?;
            for chunk in self.seeds.chunks(self.batch_seeds.max(1)) {
                let batch = (chunk.len() > 1 && cfg.batches_seeds()).then(|| {
                    let names: Vec<String> = chunk.iter().map(u64::to_string).collect();
                    out.join(&p.name).join(format!("batch_{}", names.join("_")))
                });
                for &seed in chunk {
                    let dir = out.join(&p.name).join(format!("seed_{seed}"));
                    let (index, point, cfg, batch) = (runs.len(), p.clone(), cfg.clone(), batch.clone());
                    runs.push(RunSpec { index, unit, batch, point, cfg, seed, dir });
                }
                unit += 1;
            }
        }
        Ok(runs)
    }

    /// Whether `run` belongs to `shard` (every run without one).
    pub fn in_shard(run: &RunSpec, shard: Option<Shard>) -> bool {
        shard.is_none_or(|s| run.unit % s.count == s.index)
    }

    /// Where a run stands.
    pub fn status(&self, run: &RunSpec) -> Status {
        status(&run.dir, self.episodes, run.cfg.train.max_seconds)
    }

    /// Writes `out/sweep.json`, or checks that the one there is the same sweep.
    pub fn save_or_check(&self, out: &Path) -> Result<()> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let path = out.join("sweep.json");
        if let Ok(text) = std::fs::read_to_string(&path) {
            let old: Manifest = serde_json::from_str(&text).with_context(|| format!("corrupt {}", path.display()))?;
            // The base configs compare as configs, so that keys added since (with their
            // defaults) do not count.
            let parse = |t: &str| Config::from_toml_str(t, "the sweep's base config").ok();
            let same_base = parse(&old.base_toml).is_some() && parse(&old.base_toml) == parse(&self.base_toml);
            if !same_base || (Manifest { base_toml: self.base_toml.clone(), ..old }) != *self {
                bail!("{} holds another sweep ({}); use another --out", out.display(), path.display());
            }
            return Ok(());
        }
        // Shards may start together: each writes its own temporary file and renames it (atomic),
        // so readers see no file or a whole one, and every writer writes the same content.
        let tmp = out.join(format!("sweep.json.{}.tmp", std::process::id()));
        std::fs::write(&tmp, serde_json::to_string_pretty(self)?)?;
        std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))
    }

    /// Reads `out/sweep.json`.
    pub fn read(out: &Path) -> Result<Self> {
        let path = out.join("sweep.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{} is not a sweep folder: cannot read {}", out.display(), path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("corrupt {}", path.display()))
    }
}

/// Runs the runs of `shard` (all when `None`) that are not finished: unit by unit, the seeds of
/// a batched unit together (resumed from the batch's checkpoint when it has one), the others
/// one after another.
pub fn run_sweep(
    m: &Manifest,
    out: &Path,
    shard: Option<Shard>,
    engine: Engine,
    device: &Device,
    progress: bool,
) -> Result<()> {
    m.save_or_check(out)?;
    let runs: Vec<RunSpec> = m.runs(out)?.into_iter().filter(|r| Manifest::in_shard(r, shard)).collect();
    let total = runs.len();
    let mut done = 0;
    for unit in runs.chunk_by(|a, b| a.unit == b.unit) {
        let statuses: Vec<Status> = unit.iter().map(|r| m.status(r)).collect();
        if progress {
            for (r, status) in unit.iter().zip(&statuses) {
                done += 1;
                eprintln!("[{done}/{total}] {} seed {}: {status:?}", r.point.name, r.seed);
            }
        }
        let options = |r: &RunSpec, status: Status| {
            RunOptions::unattended(
                r.cfg.clone(),
                r.dir.clone(),
                status,
                m.episodes,
                r.seed,
                engine,
                m.eval_episodes,
                progress,
            )
        };
        if let Some(batch) = &unit[0].batch {
            if statuses.iter().all(|s| *s == Status::Finished) {
                continue;
            }
            // The batch resumes from its own checkpoint; a unit killed before its first one
            // starts again.
            let resume = crate::run_folder::has_checkpoint(batch);
            let opts: Vec<RunOptions> =
                unit.iter().zip(&statuses).map(|(r, &st)| RunOptions { resume, ..options(r, st) }).collect();
            let seeds: Vec<u64> = unit.iter().map(|r| r.seed).collect();
            run_seeds(&opts, Some(batch), device)
                .with_context(|| format!("run {} seeds {seeds:?}", unit[0].point.name))?;
            continue;
        }
        for (r, &status) in unit.iter().zip(&statuses) {
            if status == Status::Finished {
                continue;
            }
            run(&options(r, status), device).with_context(|| format!("run {} seed {}", r.point.name, r.seed))?;
        }
    }
    Ok(())
}

/// Column names of `results.csv`.
pub const MERGE_HEADER: &str =
    "point,finished_seeds,seeds,completion_rate,completion_ci95,mean_return,return_ci95,train_seconds";

/// Builds `results.md`, `results.csv`, `results.json` (marl-eval layout) and `curves/<point>.png`
/// from the finished runs of the sweep in `out`; incomplete runs are listed, never averaged in.
/// Returns the table rows (points with at least one finished run) and the incomplete runs.
pub fn merge(out: &Path) -> Result<(Vec<TableRow>, Vec<String>)> {
    let m = Manifest::read(out)?;
    let runs = m.runs(out)?;
    let mut by_point: BTreeMap<usize, (String, Vec<SeedResult>)> = BTreeMap::new();
    let mut incomplete = Vec::new();
    for r in &runs {
        let k = m.points.iter().position(|p| p.name == r.point.name).expect("runs come from the points");
        let entry = by_point.entry(k).or_insert_with(|| (r.point.name.clone(), Vec::new()));
        match m.status(r) {
            Status::Finished => entry.1.push(read_run(&r.dir, r.seed, r.cfg.env_params()?.n_tasks)?),
            Status::Partial(e) => incomplete
                .push(format!("{} seed {}: checkpoint at {e} of {} episodes", r.point.name, r.seed, m.episodes)),
            Status::New => incomplete.push(format!("{} seed {}: not started", r.point.name, r.seed)),
        }
    }
    let table: Vec<TableRow> =
        by_point.into_values().filter(|(_, s)| !s.is_empty()).map(|(name, seeds)| TableRow { name, seeds }).collect();
    let mut md = format!(
        "# Sweep: {} grid points x {} seeds, {} episodes per run, {} test episodes per run\n\n\
         Mean over finished seeds; ± is the half-width of the 95% confidence interval (Student t).\n\n\
         | grid point | finished seeds | task completion rate | return | training time (s) |\n|---|---:|---:|---:|---:|\n",
        m.points.len(),
        m.seeds.len(),
        m.episodes,
        m.eval_episodes
    );
    let mut csv = format!("{MERGE_HEADER}\n");
    for row in &table {
        let (c, c_ci) = row.stat(|s| s.metrics.completion_rate);
        let (r, r_ci) = row.stat(|s| s.metrics.mean_return);
        let (t, _) = row.stat(|s| s.train_seconds);
        let n = row.seeds.len();
        md += &format!(
            "| {} | {n}/{} | {} | {} | {t:.0} |\n",
            row.name,
            m.seeds.len(),
            fmt_ci(c, c_ci, 4),
            fmt_ci(r, r_ci, 1)
        );
        csv += &format!("{},{n},{},{c},{c_ci},{r},{r_ci},{t}\n", row.name, m.seeds.len());
    }
    if !incomplete.is_empty() {
        md += "\nIncomplete runs (not in the table):\n\n";
        for line in &incomplete {
            md += &format!("- {line}\n");
        }
    }
    std::fs::write(out.join("results.md"), md).context("writing results.md")?;
    std::fs::write(out.join("results.csv"), csv).context("writing results.csv")?;
    let base = Config::from_toml_str(&m.base_toml, "the sweep's base config")?;
    write_marl_eval(out, &table, &base)?;
    let curves = out.join("curves");
    std::fs::create_dir_all(&curves).with_context(|| format!("cannot create {}", curves.display()))?;
    for row in &table {
        write_fig3(&curves.join(format!("{}.png", row.name)), std::slice::from_ref(row))?;
    }
    Ok((table, incomplete))
}

/// Slurm resources of the job-array script.
#[derive(Debug, Clone)]
pub struct SlurmResources {
    /// Array tasks (shards).
    pub shards: usize,
    /// CPUs per task.
    pub cpus: usize,
    /// Memory per task (Slurm syntax, e.g. `8G`).
    pub mem: String,
    /// Time limit per task (e.g. `04:00:00`).
    pub time: String,
    /// Partition, if any.
    pub partition: Option<String>,
    /// GPUs per task (0: none).
    pub gpus: usize,
}

/// An `sbatch` job-array script running one shard per array task (shard `SLURM_ARRAY_TASK_ID`
/// of the fixed count `r.shards`, so that resubmitting some tasks with `--array=2,5` runs the
/// same shares); merge afterwards with `uav-marl sweep merge OUT`. Each task asks for SIGUSR1
/// two minutes before its time limit and may be requeued: on the warning its shard stops with
/// an exact checkpoint (exit 75) and the task requeues itself; preemption or `scontrol requeue`
/// (SIGTERM to every process of the job) stops it the same way and Slurm requeues it. A
/// requeued task skips its finished runs and resumes the stopped one exactly; `scancel` ends
/// it for good.
pub fn slurm_script(exe: &Path, sweep_file: &Path, out: &Path, backend: &str, r: &SlurmResources) -> String {
    let mut s = String::from("#!/bin/bash\n#SBATCH --job-name=uav-marl-sweep\n");
    s += &format!("#SBATCH --array=0-{}\n", r.shards.saturating_sub(1));
    s += &format!("#SBATCH --cpus-per-task={}\n#SBATCH --mem={}\n#SBATCH --time={}\n", r.cpus, r.mem, r.time);
    s += &format!("#SBATCH --output={}/slurm-%A_%a.out\n#SBATCH --open-mode=append\n", out.display());
    s += "#SBATCH --signal=B:USR1@120\n#SBATCH --requeue\n";
    if let Some(p) = &r.partition {
        s += &format!("#SBATCH --partition={p}\n");
    }
    if r.gpus > 0 {
        s += &format!("#SBATCH --gres=gpu:{}\n", r.gpus);
    }
    s += "set -uo pipefail\n";
    s += &format!(
        "'{}' sweep '{}' --out '{}' --backend {backend} --shard \"${{SLURM_ARRAY_TASK_ID}}/{}\" &\n",
        exe.display(),
        sweep_file.display(),
        out.display(),
        r.shards
    );
    s += r#"pid=$!
# The time-limit warning reaches this shell only: pass it on. SIGTERM (preemption, requeue,
# scancel) reaches every process of the job, uav-marl too: the shell only waits for it.
warned=0
trap 'warned=1; kill -USR1 "$pid" 2>/dev/null' USR1
trap ':' TERM
rc=0
wait "$pid" || rc=$?
while kill -0 "$pid" 2>/dev/null; do rc=0; wait "$pid" || rc=$?; done
# Stopped with an exact checkpoint before the time limit: back into the queue to go on.
if [ "$rc" -eq 75 ] && [ "$warned" -eq 1 ]; then scontrol requeue "$SLURM_JOB_ID"; fi
exit "$rc"
"#;
    s
}
