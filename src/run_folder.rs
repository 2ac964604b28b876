//! A run folder's guards. One writer per run folder: `train`, `--resume`, `compare` and `sweep`
//! hold a lock file in each run folder they write (`.uav-marl.lock`: the holder's pid, host and
//! process start time); a second writer is refused with the holder named, and a lock whose
//! process is gone (same host, no such process, or another one under a reused pid) is taken
//! over with a note. No run overwritten: [`held_run`] says what a folder holds, which `train
//! --out` refuses to replace unless told to (`--overwrite`, [`remove_run`]).

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// The lock file's name inside a run folder.
pub const LOCK_FILE: &str = ".uav-marl.lock";

/// A held lock on a run folder, released (the file removed) when the last guard of this
/// process on it is dropped: a process may take its own lock again (`train` takes it before
/// reading the folder, the run it starts takes it again).
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

/// The locks this process holds, by lock file, with their guard counts.
static HELD: std::sync::Mutex<BTreeMap<PathBuf, usize>> = std::sync::Mutex::new(BTreeMap::new());

/// Who holds a lock.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct Holder {
    pid: u32,
    host: String,
    /// The process's start time in clock ticks since boot (`/proc/PID/stat`), telling a reused
    /// pid from the holder; 0 where unknown.
    started: u64,
}

impl Holder {
    /// This process.
    fn me() -> Self {
        let pid = std::process::id();
        Self { pid, host: host_name(), started: start_time(pid).unwrap_or(0) }
    }

    /// Whether the holder's process is gone: on this host, with no process of its pid or one
    /// started at another time. A holder on another host is taken as alive.
    fn gone(&self) -> bool {
        if self.host != host_name() {
            return false;
        }
        match start_time(self.pid) {
            None => !Path::new(&format!("/proc/{}", self.pid)).exists(),
            Some(t) => self.started != 0 && t != self.started,
        }
    }
}

/// This machine's host name.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// The start time of process `pid` (field 22 of `/proc/PID/stat`), where readable.
fn start_time(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: count from after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

impl RunLock {
    /// Takes the lock of the run folder `dir` (created if missing) for this process.
    pub fn acquire(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.canonicalize().with_context(|| format!("cannot resolve {}", dir.display()))?.join(LOCK_FILE);
        let mut held = HELD.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(count) = held.get_mut(&path) {
            *count += 1;
            return Ok(Self { path });
        }
        let me = Holder::me();
        for _ in 0..3 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut f) => {
                    f.write_all(serde_json::to_string(&me)?.as_bytes())
                        .and_then(|()| f.sync_all())
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    held.insert(path.clone(), 1);
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(e).with_context(|| format!("cannot create the lock {}", path.display())),
            }
            let text = std::fs::read_to_string(&path).unwrap_or_default();
            let Ok(holder) = serde_json::from_str::<Holder>(&text) else {
                // A lock being written this instant reads empty: look again.
                std::thread::sleep(std::time::Duration::from_millis(50));
                let text = std::fs::read_to_string(&path).unwrap_or_default();
                if serde_json::from_str::<Holder>(&text).is_err() {
                    eprintln!("note: {} is unreadable ({text:?}); taking it over", path.display());
                    let _ = std::fs::remove_file(&path);
                }
                continue;
            };
            if !holder.gone() {
                bail!(
                    "{} is being written by another uav-marl (pid {} on {}): one writer per run folder; \
                     wait for it to end, or, if that process is gone, remove {}",
                    dir.display(),
                    holder.pid,
                    holder.host,
                    path.display()
                );
            }
            eprintln!(
                "note: taking over the lock of {}: its holder (pid {} on {}) is gone",
                dir.display(),
                holder.pid,
                holder.host
            );
            let _ = std::fs::remove_file(&path);
        }
        bail!("cannot take the lock {}: other writers keep taking it", path.display())
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let mut held = HELD.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        match held.get_mut(&self.path) {
            Some(count) if *count > 1 => {
                *count -= 1;
                return;
            }
            _ => {
                held.remove(&self.path);
            }
        }
        // Only our own lock: one taken over from us (we were taken for gone) stays.
        let ours = std::fs::read_to_string(&self.path)
            .ok()
            .and_then(|t| serde_json::from_str::<Holder>(&t).ok())
            .is_some_and(|h| h == Holder::me());
        if ours {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// The names a run writes into its folder (files and folders; `*` ends a prefix).
const RUN_NAMES: [&str; 16] = [
    "config.toml",
    "metrics.csv",
    "metrics.csv.tmp",
    "reward_curve.png",
    "checkpoint",
    "checkpoint.old",
    "checkpoint.tmp",
    "eval.json",
    "eval_episodes.csv",
    "init_from.json",
    "curriculum.json",
    "rollouts",
    "batch",
    "trajectory_ep*",
    "seed_*",
    "stage*",
];

/// The entries of `dir` that a run wrote, by name.
fn run_entries(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            RUN_NAMES.iter().any(|&k| match k.strip_suffix('*') {
                Some(prefix) => name.starts_with(prefix),
                None => name == k,
            })
        })
        .collect();
    found.sort();
    found
}

/// What the folder `dir` holds of a run, in words (a finished run, a checkpoint, or a run's
/// files), or `None` where it holds none.
pub fn held_run(dir: &Path) -> Option<String> {
    let entries = run_entries(dir);
    if entries.is_empty() {
        return None;
    }
    let episodes = checkpoint_episodes(dir);
    Some(match (episodes, dir.join("eval.json").is_file()) {
        (Some(e), true) => format!("a finished run ({e} episodes, evaluated)"),
        (Some(e), false) => format!("a run with a checkpoint at {e} episodes"),
        (None, _) => {
            let names: Vec<String> =
                entries.iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned()).collect();
            format!("a run's files ({})", names.join(", "))
        }
    })
}

/// Removes what a run wrote into `dir` (only the names a run writes; other files stay), for
/// `train --overwrite`, under the folder's lock. Returns what it removed.
pub fn remove_run(dir: &Path) -> Result<Vec<PathBuf>> {
    let _lock = RunLock::acquire(dir)?;
    let entries = run_entries(dir);
    for p in &entries {
        let removed = if p.is_dir() { std::fs::remove_dir_all(p) } else { std::fs::remove_file(p) };
        removed.with_context(|| format!("cannot remove {}", p.display()))?;
    }
    Ok(entries)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_may_retake_its_lock_a_dead_holder_is_taken_over_a_live_one_refused() {
        let dir = std::env::temp_dir().join(format!("uav-marl-lock-{}", std::process::id()));
        let lock = RunLock::acquire(&dir).unwrap();
        let again = RunLock::acquire(&dir).unwrap();
        drop(lock);
        assert!(dir.join(LOCK_FILE).exists(), "held while a guard of this process lives");
        drop(again);
        assert!(!dir.join(LOCK_FILE).exists());
        // A holder on this host whose process is gone (pid beyond pid_max).
        let dead = Holder { pid: u32::MAX - 1, host: host_name(), started: 1 };
        std::fs::write(dir.join(LOCK_FILE), serde_json::to_string(&dead).unwrap()).unwrap();
        let lock = RunLock::acquire(&dir).unwrap();
        drop(lock);
        // A live holder: pid 1 on this host, with its real start time.
        let live = Holder { pid: 1, host: host_name(), started: start_time(1).unwrap_or(0) };
        std::fs::write(dir.join(LOCK_FILE), serde_json::to_string(&live).unwrap()).unwrap();
        let err = RunLock::acquire(&dir).unwrap_err().to_string();
        assert!(err.contains("pid 1 on"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_run_is_seen_and_removed_but_other_files_stay() {
        let dir = std::env::temp_dir().join(format!("uav-marl-held-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(held_run(&dir).is_none());
        std::fs::create_dir_all(dir.join("checkpoint")).unwrap();
        std::fs::write(dir.join("metrics.csv"), "x").unwrap();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        std::fs::write(dir.join("trajectory_ep000000.png"), "x").unwrap();
        let held = held_run(&dir).unwrap();
        assert!(held.contains("checkpoint, metrics.csv, trajectory_ep000000.png"), "{held}");
        assert_eq!(remove_run(&dir).unwrap().len(), 3);
        assert!(held_run(&dir).is_none());
        assert!(dir.join("notes.txt").is_file());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// Episodes of the run folder's last checkpoint, if it has one (also one a kill left as
/// `checkpoint.old`, see [`crate::checkpoint::recover_checkpoint`]).
pub fn checkpoint_episodes(dir: &Path) -> Option<u64> {
    checkpoint_counts(dir).map(|(episodes, _)| episodes)
}

/// Episodes and training seconds of the run folder's last checkpoint (as
/// [`checkpoint_episodes`]; seconds 0 where its meta has none).
pub fn checkpoint_counts(dir: &Path) -> Option<(u64, f64)> {
    let text = std::fs::read_to_string(dir.join("checkpoint/meta.json"))
        .or_else(|_| std::fs::read_to_string(dir.join("checkpoint.old/meta.json")))
        .ok()?;
    let meta = serde_json::from_str::<serde_json::Value>(&text).ok()?;
    Some((meta["episodes"].as_u64()?, meta["seconds"].as_f64().unwrap_or(0.0)))
}

/// Whether `dir` holds a checkpoint (also one a kill left as `checkpoint.old`), of one seed or
/// of a batch.
pub fn has_checkpoint(dir: &Path) -> bool {
    ["checkpoint/meta.json", "checkpoint.old/meta.json"].iter().any(|f| dir.join(f).is_file())
}
