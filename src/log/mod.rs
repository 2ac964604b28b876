//! What runs write besides checkpoints: the training log (CSV, and TensorBoard's event files),
//! charts (PNG/SVG), recorded rollouts, their MCAP files and their renderings.

pub mod mcap;
pub mod metrics;
pub mod plot;
pub mod render;
pub mod rollout;
pub mod tensorboard;

use std::path::Path;

use anyhow::Result;

use metrics::LogRow;
use plot::{Panel, Series};

/// The paper's Fig. 3 for one run: mean episode reward per logged row against training
/// episodes, and below it the task completion rate; PNG or SVG by the extension of `path`.
pub fn reward_curve(rows: &[LogRow], label: &str, path: &Path) -> Result<()> {
    let line = |f: fn(&LogRow) -> f64| Series {
        label: label.to_string(),
        points: rows.iter().map(|r| (r.episodes as f64, f(r))).collect(),
        band: None,
    };
    let panels = [
        Panel {
            title: "Mean episode reward (paper Fig. 3)".into(),
            x_label: "training episodes".into(),
            y_label: "mean team reward".into(),
            series: vec![line(|r| r.mean_return)],
        },
        Panel {
            title: "Task completion rate".into(),
            x_label: "training episodes".into(),
            y_label: "completed tasks / tasks".into(),
            series: vec![line(|r| r.completion_rate)],
        },
    ];
    plot::save_panels(path, &panels, 900, 420)
}
