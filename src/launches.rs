//! GPU kernel launches counted from wgpu-core's API log (`ComputePass::dispatch`, logged at
//! trace level through the `log` facade), for `train --profile` on wgpu: a process-wide
//! counter that a logger of our own feeds. Counting formats every trace record of wgpu's
//! compute passes, so it is only installed where a profile asks for it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Launches counted so far.
static LAUNCHES: AtomicU64 = AtomicU64::new(0);
/// Whether the counter is installed.
static ACTIVE: AtomicBool = AtomicBool::new(false);

/// The module whose trace records are the compute passes' commands.
const COMPUTE_TARGET: &str = "wgpu_core::command::compute";

/// The logger that counts dispatches (and prints nothing).
struct DispatchCounter;

impl ::log::Log for DispatchCounter {
    fn enabled(&self, metadata: &::log::Metadata) -> bool {
        metadata.target() == COMPUTE_TARGET
    }

    fn log(&self, record: &::log::Record) {
        if record.target() == COMPUTE_TARGET && record.args().to_string().starts_with("ComputePass::dispatch") {
            LAUNCHES.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn flush(&self) {}
}

/// Starts counting launches for this process; `false` where another logger is installed
/// already (then nothing is counted).
pub fn install() -> bool {
    if ACTIVE.load(Ordering::Relaxed) {
        return true;
    }
    if ::log::set_logger(&DispatchCounter).is_err() {
        return false;
    }
    ::log::set_max_level(::log::LevelFilter::Trace);
    ACTIVE.store(true, Ordering::Relaxed);
    true
}

/// Whether launches are being counted.
pub fn active() -> bool {
    ACTIVE.load(Ordering::Relaxed)
}

/// Launches counted since [`install`] (0 when not counting).
pub fn count() -> u64 {
    LAUNCHES.load(Ordering::Relaxed)
}
