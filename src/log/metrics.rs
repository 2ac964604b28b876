//! The training log: one [`LogRow`] per `train.log_every_episodes`, as `metrics.csv`.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::Serialize;

/// One row of the training log: means over the episodes that finished since the last row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogRow {
    /// Episodes finished so far (all environments).
    pub episodes: u64,
    /// Episodes this row averages over.
    pub row_episodes: u64,
    /// Mean team return.
    pub mean_return: f64,
    /// Mean team R_F per episode.
    pub r_f: f64,
    /// Mean team R_L per episode.
    pub r_l: f64,
    /// Mean team R_c per episode.
    pub r_c: f64,
    /// Mean team communication energy per episode, J.
    pub energy_j: f64,
    /// Mean completed tasks / tasks.
    pub completion_rate: f64,
    /// Fraction of episodes with a crash.
    pub crash_rate: f64,
    /// Mean alpha over UAVs at the row's end (NaN before the first update).
    pub alpha: f64,
    /// Critic loss of the last update (NaN before the first update).
    pub critic_loss: f64,
    /// Actor loss of the last update (NaN before the first update).
    pub actor_loss: f64,
    /// Policy entropy of the last update, nats (NaN before the first update).
    pub entropy: f64,
    /// Gradient updates so far.
    pub updates: u64,
    /// Wall-clock seconds since the start.
    pub seconds: f64,
}

impl LogRow {
    /// Column names of [`LogRow::csv_line`].
    pub const CSV_HEADER: &'static str = "episodes,row_episodes,mean_return,r_f,r_l,r_c,energy_j,completion_rate,crash_rate,alpha,critic_loss,actor_loss,entropy,updates,seconds";

    /// The row as one CSV line.
    pub fn csv_line(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3}",
            self.episodes,
            self.row_episodes,
            self.mean_return,
            self.r_f,
            self.r_l,
            self.r_c,
            self.energy_j,
            self.completion_rate,
            self.crash_rate,
            self.alpha,
            self.critic_loss,
            self.actor_loss,
            self.entropy,
            self.updates,
            self.seconds
        )
    }

    /// Parses one line written by [`LogRow::csv_line`].
    pub fn parse_csv_line(line: &str) -> Result<Self> {
        let fields: Vec<&str> = line.trim().split(',').collect();
        let columns = Self::CSV_HEADER.split(',').count();
        if fields.len() != columns {
            bail!("expected {columns} comma-separated values, found {}", fields.len());
        }
        let num = |i: usize| -> Result<f64> {
            fields[i].parse::<f64>().with_context(|| format!("column {} is not a number: '{}'", i + 1, fields[i]))
        };
        let int = |i: usize| -> Result<u64> {
            fields[i].parse::<u64>().with_context(|| format!("column {} is not a count: '{}'", i + 1, fields[i]))
        };
        Ok(Self {
            episodes: int(0)?,
            row_episodes: int(1)?,
            mean_return: num(2)?,
            r_f: num(3)?,
            r_l: num(4)?,
            r_c: num(5)?,
            energy_j: num(6)?,
            completion_rate: num(7)?,
            crash_rate: num(8)?,
            alpha: num(9)?,
            critic_loss: num(10)?,
            actor_loss: num(11)?,
            entropy: num(12)?,
            updates: int(13)?,
            seconds: num(14)?,
        })
    }
}

/// Reads a `metrics.csv` written by `train` (header checked, every row parsed).
pub fn read_csv(path: &Path) -> Result<Vec<LogRow>> {
    parse_csv(path, false)
}

/// As [`read_csv`], but drops an unparsable last line: the row a killed run was writing.
pub fn read_csv_for_resume(path: &Path) -> Result<Vec<LogRow>> {
    parse_csv(path, true)
}

fn parse_csv(path: &Path, drop_torn_last: bool) -> Result<Vec<LogRow>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines: Vec<&str> = text.lines().collect();
    if lines.first().map(|h| h.trim()) != Some(LogRow::CSV_HEADER) {
        bail!("{} is not a training log: its first line is not `{}`", path.display(), LogRow::CSV_HEADER);
    }
    let torn = |l: &str| !text.ends_with('\n') || LogRow::parse_csv_line(l).is_err();
    if drop_torn_last && lines.len() > 1 && torn(lines[lines.len() - 1]) {
        lines.pop();
    }
    lines[1..]
        .iter()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| LogRow::parse_csv_line(l).with_context(|| format!("{} line {}", path.display(), i + 2)))
        .collect()
}
