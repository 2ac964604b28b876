//! Stop requests by signal: SIGTERM (what Slurm sends before it preempts or cancels a job),
//! SIGINT (Ctrl-C) and SIGUSR1 (Slurm's `--signal` warning) ask a training to stop at its next
//! step boundary with an exact checkpoint ([`crate::train`]); a second signal a second or more
//! after the first ends the process at once (exit `128 + signal`), leaving the last checkpoint
//! as it was. A repeat within [`REPEAT_WINDOW`] is the same request: GNU `timeout` delivers its
//! signal twice (to the process, then to its process group). The exit codes are in
//! `docs/cli.md`, "Exit codes". A host program with handlers of its own (the Python package)
//! watches SIGINT for one training at a time instead ([`Watch`]).

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, LazyLock, OnceLock};
use std::time::{Duration, Instant};

use anyhow::Result;

/// The exit code of a run stopped by a signal after writing its exact checkpoint (EX_TEMPFAIL:
/// the work is not done, and `--resume` goes on with it).
pub const STOPPED_EXIT: i32 = 75;

/// A stop signal within this time of the first is the same request, not a second one.
pub const REPEAT_WINDOW: Duration = Duration::from_secs(1);

/// The signals that ask a training to stop.
pub const STOP_SIGNALS: [i32; 3] =
    [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT, signal_hook::consts::SIGUSR1];

/// The last stop signal received (0: none).
static REQUESTED: LazyLock<Arc<AtomicUsize>> = LazyLock::new(|| Arc::new(AtomicUsize::new(0)));

/// Whether [`install`] has run.
static INSTALLED: OnceLock<()> = OnceLock::new();

/// Installs the handlers of [`STOP_SIGNALS`] for the whole process (the command line; once,
/// later calls do nothing).
pub fn install() -> Result<()> {
    if INSTALLED.get().is_some() {
        return Ok(());
    }
    // When the first stop signal came: nanoseconds after `epoch`, plus one (0: none yet).
    let first = Arc::new(AtomicU64::new(0));
    let epoch = Instant::now();
    for sig in STOP_SIGNALS {
        let first = Arc::clone(&first);
        let repeat = move || {
            let now = epoch.elapsed().as_nanos() as u64 + 1;
            if let Err(at) = first.compare_exchange(0, now, Ordering::SeqCst, Ordering::SeqCst)
                && now - at >= REPEAT_WINDOW.as_nanos() as u64
            {
                signal_hook::low_level::exit(128 + sig);
            }
        };
        // SAFETY: the action reads the monotonic clock (clock_gettime), compares and swaps an
        // atomic and may call `_exit`: all async-signal-safe; it allocates and locks nothing.
        unsafe { signal_hook::low_level::register(sig, repeat) }?;
        signal_hook::flag::register_usize(sig, Arc::clone(&REQUESTED), sig as usize)?;
    }
    let _ = INSTALLED.set(());
    Ok(())
}

/// The stop signal received so far, if any (never without [`install`] or a [`Watch`]).
pub fn requested() -> Option<i32> {
    let sig = REQUESTED.load(Ordering::Relaxed);
    (sig != 0).then_some(sig as i32)
}

/// SIGINT asks the trainings of this process to stop at their next step boundary for as long as
/// this value lives (from a cleared request), for a host program that keeps its own handlers:
/// the host's SIGINT handler still runs after ours (signal-hook chains to it) and is all that
/// is left once the value is dropped. A second SIGINT does not end the process.
#[derive(Debug)]
pub struct Watch {
    id: signal_hook::SigId,
}

impl Watch {
    /// Starts watching SIGINT.
    pub fn sigint() -> Result<Self> {
        REQUESTED.store(0, Ordering::Relaxed);
        let sig = signal_hook::consts::SIGINT;
        let id = signal_hook::flag::register_usize(sig, Arc::clone(&REQUESTED), sig as usize)?;
        Ok(Self { id })
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        signal_hook::low_level::unregister(self.id);
    }
}

/// The name of signal `sig`.
pub fn name(sig: i32) -> &'static str {
    match sig {
        signal_hook::consts::SIGTERM => "SIGTERM",
        signal_hook::consts::SIGINT => "SIGINT",
        signal_hook::consts::SIGUSR1 => "SIGUSR1",
        _ => "a signal",
    }
}

/// The error of a training stopped by a signal at a step boundary, with an exact checkpoint
/// from which `--resume` goes on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Interrupted {
    /// The signal.
    pub signal: i32,
    /// The folder whose `checkpoint/` holds the exact checkpoint (the run folder, or a batch's
    /// own folder; empty until the run that trained names it).
    pub dir: PathBuf,
    /// The folder to pass to `train --resume` (the run folder; for a batch of seeds, the
    /// folder above its `batch/`).
    pub resume: PathBuf,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "stopped by {} at a step boundary; the exact checkpoint is {}: `uav-marl train --resume {}` (or the same compare or sweep again) goes on from it",
            name(self.signal),
            self.dir.join("checkpoint").display(),
            self.resume.display()
        )
    }
}

impl std::error::Error for Interrupted {}
