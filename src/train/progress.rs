//! The training's progress bar and lines, and the clock of the phase split (`--profile`).

use std::time::Instant;

use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};

/// The training's progress bar over `len` episodes (hidden unless `shown`), at `position`.
pub(super) fn progress_bar(shown: bool, len: u64, position: u64) -> ProgressBar {
    let bar = if shown { ProgressBar::new(len) } else { ProgressBar::hidden() };
    bar.set_position(position);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} train [{elapsed_precise}] {wide_bar} {pos}/{len} episodes ({eta} left) {msg}",
        )
        .expect("valid template"),
    );
    bar
}

/// Prints `line` above the progress bar, or on stderr where the bar is not drawn (stderr is
/// not a terminal).
pub(super) fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() { eprintln!("{line}") } else { bar.println(line) }
}

/// The clock of the phase split (`--profile`): the time and kernel launches since the last
/// lap. Where launches are counted it waits for the device first, so that each phase's device
/// work finishes inside the phase.
pub(super) struct PhaseClock<'a> {
    device: &'a Device,
    counting: bool,
    mark: Instant,
    launched: u64,
}

impl<'a> PhaseClock<'a> {
    /// Starts the clock now.
    pub(super) fn new(device: &'a Device) -> Self {
        Self { device, counting: crate::launches::active(), mark: Instant::now(), launched: crate::launches::count() }
    }

    /// Seconds and launches since the last lap.
    pub(super) fn lap(&mut self) -> (f64, u64) {
        if self.counting {
            let _ = self.device.sync();
        }
        let (now, total) = (Instant::now(), crate::launches::count());
        let lapped = ((now - self.mark).as_secs_f64(), total - self.launched);
        (self.mark, self.launched) = (now, total);
        lapped
    }
}
