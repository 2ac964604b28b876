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
    /// Exploration rate at the row's end (VDN's epsilon, COMA's policy floor; NaN otherwise).
    pub epsilon: f64,
    /// Mean greedy team value of the last update: `sum_i max_a Q_i` (VDN), the mixer's `Q_tot`
    /// of those values (QMIX); NaN otherwise.
    pub q_mean: f64,
    /// Lockstep environment steps of this seed's environments so far (each step of one
    /// environment counts once; NaN in logs written before it was logged).
    pub env_steps: f64,
}

impl LogRow {
    /// Column names of [`LogRow::csv_line`].
    pub const CSV_HEADER: &'static str = "episodes,row_episodes,mean_return,r_f,r_l,r_c,energy_j,completion_rate,crash_rate,alpha,critic_loss,actor_loss,entropy,updates,seconds,epsilon,q_mean,env_steps";

    /// The header of logs written before `env_steps` was logged (still read; that column reads
    /// as NaN).
    pub const CSV_HEADER_V2: &'static str = "episodes,row_episodes,mean_return,r_f,r_l,r_c,energy_j,completion_rate,crash_rate,alpha,critic_loss,actor_loss,entropy,updates,seconds,epsilon,q_mean";

    /// The header of logs written before `epsilon` and `q_mean` were logged (still read; those
    /// two columns read as NaN).
    pub const CSV_HEADER_V1: &'static str = "episodes,row_episodes,mean_return,r_f,r_l,r_c,energy_j,completion_rate,crash_rate,alpha,critic_loss,actor_loss,entropy,updates,seconds";

    /// The quantities that show a collapsing policy or value estimate, where the algorithm
    /// has them: temperature, policy entropy, exploration rate, greedy value (`"  alpha 0.2000
    /// ..."`, for progress lines).
    pub fn signals(&self) -> String {
        [("alpha", self.alpha), ("entropy", self.entropy), ("epsilon", self.epsilon), ("q", self.q_mean)]
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(name, v)| format!("  {name} {v:.4}"))
            .collect()
    }

    /// The row as a training's progress line (`"episodes  1000  return ... 12 s"`). A last row
    /// can come with no episode finished since the one before (a stop between rows): its
    /// episode means are NaN, and the line says so in words instead.
    pub fn progress_line(&self) -> String {
        let outcome = if self.row_episodes == 0 {
            "no episode finished since the last row".to_string()
        } else {
            format!(
                "return {:>8.2}  completion {:.3}  crash {:.3}",
                self.mean_return, self.completion_rate, self.crash_rate
            )
        };
        format!(
            "episodes {:>7}  {outcome}{}  critic {:.4}  {:.0} s",
            self.episodes,
            self.signals(),
            self.critic_loss,
            self.seconds
        )
    }

    /// The row as one CSV line.
    pub fn csv_line(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{},{},{}",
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
            self.seconds,
            self.epsilon,
            self.q_mean,
            self.env_steps
        )
    }

    /// Parses one line written by [`LogRow::csv_line`] (or in the older layouts of
    /// [`LogRow::CSV_HEADER_V1`] and [`LogRow::CSV_HEADER_V2`]).
    pub fn parse_csv_line(line: &str) -> Result<Self> {
        let found = line.trim().split(',').count();
        let older = [Self::CSV_HEADER_V1, Self::CSV_HEADER_V2].map(|h| h.split(',').count());
        let columns = if older.contains(&found) { found } else { Self::CSV_HEADER.split(',').count() };
        Self::parse_fields(line, columns)
    }

    /// Parses one line of exactly `columns` values (the layout of the file's header).
    fn parse_fields(line: &str, columns: usize) -> Result<Self> {
        let fields: Vec<&str> = line.trim().split(',').collect();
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
            epsilon: if columns > 15 { num(15)? } else { f64::NAN },
            q_mean: if columns > 16 { num(16)? } else { f64::NAN },
            env_steps: if columns > 17 { num(17)? } else { f64::NAN },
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
    let header = lines.first().map(|h| h.trim());
    let columns = match header {
        Some(LogRow::CSV_HEADER) => LogRow::CSV_HEADER.split(',').count(),
        Some(LogRow::CSV_HEADER_V2) => LogRow::CSV_HEADER_V2.split(',').count(),
        Some(LogRow::CSV_HEADER_V1) => LogRow::CSV_HEADER_V1.split(',').count(),
        _ => bail!("{} is not a training log: its first line is not `{}`", path.display(), LogRow::CSV_HEADER),
    };
    let torn = |l: &str| !text.ends_with('\n') || LogRow::parse_fields(l, columns).is_err();
    if drop_torn_last && lines.len() > 1 && torn(lines[lines.len() - 1]) {
        lines.pop();
    }
    lines[1..]
        .iter()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| LogRow::parse_fields(l, columns).with_context(|| format!("{} line {}", path.display(), i + 2)))
        .collect()
}
