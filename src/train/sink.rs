//! Where a training reports: rows, checkpoints, finished seeds and the time per phase.

use std::path::Path;

use anyhow::Result;

use crate::algo::Learner;
use crate::checkpoint::Counts;
use crate::checkpoint::write_checkpoint;
use crate::log::metrics::LogRow;
use crate::state_file::StateFile;

/// What a training reports to, per seed of its batch. The learner passed is the whole batch's
/// (see [`Learner::seed_slice`] for one seed's part).
pub trait Sink {
    /// A log row of seed number `s`.
    fn row(&mut self, s: usize, row: &LogRow, learner: &dyn Learner) -> Result<()>;
    /// A checkpoint of the whole batch, `counts` per seed: periodic, or where a signal stopped
    /// the training; `exact` is the loop's state beside the learner's (at a stop, and
    /// periodically with `train.exact_checkpoints`), from which a resumed run goes on exactly.
    fn checkpoint(&mut self, learner: &dyn Learner, counts: &[Counts], exact: Option<&StateFile>) -> Result<()>;
    /// Seed number `s` reached its episode target (it is not reported on again; the batch may
    /// go on training the others).
    fn finished(&mut self, s: usize, learner: &dyn Learner, counts: Counts) -> Result<()>;
    /// Where this part of the training spent its wall time (at its end).
    fn phases(&mut self, _phases: &Phases) {}
}

/// The phases of a lockstep step of the training loop, in [`Phases`]' order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Choosing the actions (the actors' forward pass, or the warm-up draws).
    Act,
    /// The environment step (and the layout rows for the entity state).
    Step,
    /// Storing the transitions in the replay ring.
    Store,
    /// Sampling the batches and the gradient updates (COMA: collecting its rollout and its
    /// update).
    Update,
    /// Episode statistics, read-backs, log rows, curves, checkpoints.
    Bookkeeping,
}

impl Phase {
    /// Every phase, in order.
    pub const ALL: [Phase; 5] = [Phase::Act, Phase::Step, Phase::Store, Phase::Update, Phase::Bookkeeping];

    /// The phase's name in the table.
    pub fn name(self) -> &'static str {
        ["act", "env step", "replay push", "update", "bookkeeping"][self as usize]
    }
}

/// Where the wall time of a training went, per phase of its lockstep steps (`train
/// --profile`). On the CPU backends every op runs when it is called, so each phase's time is
/// its own. On a GPU the device works behind the host, so where launches are counted
/// ([`crate::launches`], `train --profile` on wgpu) the loop waits for the device at every
/// phase boundary, and each phase's time and launches are its own there too.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Phases {
    /// Seconds per phase, in [`Phase::ALL`] order.
    pub seconds: [f64; 5],
    /// GPU kernel launches per phase (zeros where they are not counted).
    pub launches: [u64; 5],
    /// Lockstep steps.
    pub steps: u64,
    /// Gradient updates.
    pub updates: u64,
}

impl Phases {
    /// Adds a lap of `seconds` and `launches` to `phase`.
    pub(super) fn add(&mut self, phase: Phase, (seconds, launches): (f64, u64)) {
        self.seconds[phase as usize] += seconds;
        self.launches[phase as usize] += launches;
    }

    /// The split as a table: seconds, share of the total, milliseconds per lockstep step (and
    /// launches per lockstep step, where counted).
    pub fn table(&self) -> String {
        let total: f64 = self.seconds.iter().sum();
        let counted = self.launches.iter().any(|&l| l > 0);
        let steps = self.steps.max(1) as f64;
        let mut text = format!("{:<12} {:>10} {:>7} {:>14}", "phase", "seconds", "share", "ms per step");
        text += if counted { "  launches per step\n" } else { "\n" };
        let rows = Phase::ALL.iter().map(|&p| (p.name(), self.seconds[p as usize], self.launches[p as usize]));
        for (name, v, l) in rows.chain([("total", total, self.launches.iter().sum())]) {
            text += &format!("{name:<12} {v:>10.2} {:>6.1}% {:>14.3}", 100.0 * v / total.max(1e-12), 1e3 * v / steps);
            text += &if counted { format!(" {:>18.1}\n", l as f64 / steps) } else { "\n".into() };
        }
        let update = self.seconds[Phase::Update as usize];
        text += &format!(
            "{} lockstep steps, {} updates ({:.3} ms each, sampling included",
            self.steps,
            self.updates,
            1e3 * update / self.updates.max(1) as f64
        );
        if counted {
            let per = self.launches[Phase::Update as usize] as f64 / self.updates.max(1) as f64;
            text += &format!("; {per:.0} launches each");
        }
        text + ")\n"
    }
}

/// A [`Sink`] for a training of one seed: rows to a closure, checkpoints (when `dir` is given)
/// into `dir/checkpoint` every `train.checkpoint_every_episodes` episodes and at the end.
pub struct SoloSink<'a, F> {
    /// Checkpoint folder.
    pub dir: Option<&'a Path>,
    /// The seed.
    pub seed: u64,
    /// Called with each row and the learner at that point.
    pub on_row: F,
}

impl<F: FnMut(&LogRow, &dyn Learner) -> Result<()>> Sink for SoloSink<'_, F> {
    fn row(&mut self, _s: usize, row: &LogRow, learner: &dyn Learner) -> Result<()> {
        (self.on_row)(row, learner)
    }

    fn checkpoint(&mut self, learner: &dyn Learner, counts: &[Counts], exact: Option<&StateFile>) -> Result<()> {
        match self.dir {
            Some(dir) => write_checkpoint(learner, dir, &[self.seed], counts, None, exact),
            None => Ok(()),
        }
    }

    fn finished(&mut self, _s: usize, learner: &dyn Learner, counts: Counts) -> Result<()> {
        self.checkpoint(learner, &[counts], None)
    }
}
