//! `uav-marl curves`: training curves of finished or running runs, side by side.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use uav_marl::compare::{CurveMetric, CurveSet, train_seconds, write_curves};
use uav_marl::log::metrics::read_csv_for_resume;

#[derive(Debug, clap::Args)]
pub struct CurvesArgs {
    /// One curve: `LABEL=DIR[,DIR..]`, the run folders of its seeds (`train --out` folders, or
    /// their `metrics.csv` files); its band is the 95% interval over them. Repeatable.
    #[arg(long = "run", value_name = "LABEL=DIR[,DIR..]", required = true)]
    runs: Vec<String>,
    /// What to plot: the training episodes' mean team reward (the paper's Fig. 3) or their task
    /// completion rate.
    #[arg(long, value_enum, default_value_t = CurveMetric::Return)]
    metric: CurveMetric,
    /// The PNG to write: three panels, against training episodes, environment steps and
    /// training wall time.
    #[arg(long, default_value = "curves.png")]
    out: PathBuf,
}

pub fn curves(args: CurvesArgs) -> Result<()> {
    let sets = args.runs.iter().map(|r| curve_set(r)).collect::<Result<Vec<_>>>()?;
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    }
    write_curves(&args.out, &sets, args.metric)?;
    let w = sets.iter().map(|s| s.label.chars().count()).max().unwrap_or(0).max(5);
    println!(
        "{:<w$} {:>5} {:>12} {:>14} {:>10} {:>12} {:>11}",
        "curve", "seeds", "episodes", "env steps", "seconds", "mean return", "completion"
    );
    for set in &sets {
        let n = set.logs.len() as f64;
        let last =
            |f: &dyn Fn(&[uav_marl::log::metrics::LogRow]) -> f64| set.logs.iter().map(|l| f(l)).sum::<f64>() / n;
        println!(
            "{:<w$} {:>5} {:>12.0} {:>14.0} {:>10.0} {:>12.1} {:>11.3}",
            set.label,
            set.logs.len(),
            last(&|l| l[l.len() - 1].episodes as f64),
            last(&|l| l[l.len() - 1].env_steps),
            last(&|l| train_seconds(l)),
            last(&|l| l[l.len() - 1].mean_return),
            last(&|l| l[l.len() - 1].completion_rate),
        );
    }
    println!("(last logged row of each seed, mean over seeds) -> {}", args.out.display());
    Ok(())
}

/// The curve `LABEL=DIR[,DIR..]` names.
fn curve_set(spec: &str) -> Result<CurveSet> {
    let Some((label, dirs)) = spec.split_once('=') else {
        bail!("--run {spec:?}: expected LABEL=DIR[,DIR..], e.g. --run MAPPO=runs/mappo_0,runs/mappo_1");
    };
    let label = label.trim();
    if label.is_empty() {
        bail!("--run {spec:?}: the label before '=' is empty");
    }
    let dirs: Vec<&str> = dirs.split(',').map(str::trim).filter(|d| !d.is_empty()).collect();
    if dirs.is_empty() {
        bail!("--run {spec:?}: no run folder after '='");
    }
    let logs = dirs
        .iter()
        .map(|d| {
            let path = Path::new(d);
            let csv = if path.is_dir() { path.join("metrics.csv") } else { path.to_path_buf() };
            // A running training may be writing its last line.
            let rows = read_csv_for_resume(&csv).with_context(|| format!("--run {label}: {d} is not a run folder"))?;
            if rows.is_empty() {
                bail!("--run {label}: {} has no logged rows yet", csv.display());
            }
            Ok(rows)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(CurveSet { label: label.to_string(), logs })
}
