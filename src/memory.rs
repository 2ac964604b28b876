//! Memory asked for before it is taken: the environments and the replay buffer estimate their
//! bytes from the config, and a training or evaluation that would not fit in the memory the
//! machine has available is refused with the figures instead of aborting in the allocator.
//!
//! The check is against host memory (`MemAvailable` of `/proc/meminfo`), which is the device
//! memory of the CPU backends; on a GPU the device's own limits apply on top of it.

use anyhow::{Result, bail};
use burn::tensor::Device;

/// The most bytes one tensor of the replay ring may take on a GPU: half of the smallest
/// single-buffer limit a wgpu device may have (WebGPU's minimum `max_storage_buffer_binding_size`,
/// 128 MiB; Mesa's lavapipe refuses a 168 MB buffer), so that the ring fits every device.
pub const GPU_TENSOR_BYTES: u64 = 64 << 20;

/// The most bytes one tensor may take on `device`: [`GPU_TENSOR_BYTES`] on a GPU device,
/// unlimited on the CPU backends.
pub fn max_tensor_bytes(device: &Device) -> u64 {
    if crate::backend::is_gpu(device) { GPU_TENSOR_BYTES } else { u64::MAX }
}

/// Bytes the machine has available now, where the system says (Linux); `None` elsewhere, and
/// then nothing is refused.
pub fn available_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// `bytes` as gigabytes (or megabytes below 1 GB) for messages.
pub fn human(bytes: u64) -> String {
    match bytes {
        b if b >= 1_000_000_000 => format!("{:.1} GB", b as f64 / 1e9),
        b => format!("{:.1} MB", b as f64 / 1e6),
    }
}

/// Refuses when the `parts` (what, bytes, the keys or flags that size it) need more together
/// than `available` bytes; the error gives each figure and what to lower.
pub fn ensure_fits(parts: &[(&str, u64, &str)], available: Option<u64>) -> Result<()> {
    let need: u64 = parts.iter().map(|p| p.1).fold(0, u64::saturating_add);
    let Some(have) = available else { return Ok(()) };
    if need <= have {
        return Ok(());
    }
    let parts: Vec<_> = parts.iter().filter(|p| p.1 > 0).collect();
    let each: Vec<String> = parts
        .iter()
        .enumerate()
        .map(|(i, (what, bytes, _))| format!("{what} {}{}", if i == 0 { "would take " } else { "" }, human(*bytes)))
        .collect();
    let total = if parts.len() > 1 { format!(", {} in all,", human(need)) } else { String::new() };
    let knobs: Vec<&str> = parts.iter().map(|p| p.2).collect();
    bail!(
        "not enough memory: {}{total} but the machine has {} available; lower {}",
        each.join(" and "),
        human(have),
        knobs.join(" or ")
    )
}

/// Keeps freed blocks of up to 1 GiB in the process's heap instead of handing them back to the
/// kernel (glibc's `M_MMAP_THRESHOLD` and `M_TRIM_THRESHOLD`; elsewhere a no-op). burn's CPU
/// backends allocate every op's output afresh: with glibc's defaults each block over its
/// sliding threshold is a fresh `mmap` whose pages fault in one by one, about a third of an
/// attention-actor update at N = 10. Returns whether the allocator took the settings.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes two thresholds of glibc's allocator; it is called once,
        // before the training allocates.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30) == 1 && libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
