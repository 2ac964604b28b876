//! A training's bad days on a cluster: a stop by signal with an exact checkpoint and a resume
//! that equals the uninterrupted run, a second signal, one writer per run folder, no finished
//! run replaced, and a full disk.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const SMOKE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml");

fn uav_marl(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_uav-marl"));
    c.args(args).stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

fn run(args: &[&str]) -> Output {
    uav_marl(args).output().expect("binary runs")
}

/// `train` on the smoke config into `out` with `extra` arguments, `episodes` episodes, rows
/// every 200 episodes.
fn train_args(out: &Path, episodes: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = ["train", "--config", SMOKE, "--episodes", episodes, "--eval-episodes", "60"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    a.extend(["--render-at".into(), episodes.into(), "--set".into(), "train.log_every_episodes=200".into()]);
    a.extend(["--out".into(), out.display().to_string()]);
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

fn as_refs(a: &[String]) -> Vec<&str> {
    a.iter().map(String::as_str).collect()
}

/// Data rows of `dir/metrics.csv` so far.
fn rows(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("metrics.csv")).map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// Waits until `dir/metrics.csv` has `n` data rows (the child still running).
fn wait_for_rows(child: &mut Child, dir: &Path, n: usize) {
    let start = Instant::now();
    while rows(dir) < n {
        assert!(child.try_wait().unwrap().is_none(), "the training ended before {n} rows");
        assert!(start.elapsed() < Duration::from_secs(300), "no {n} rows after 300 s");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: sends a signal to our own child process.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

/// The log without its wall-time column, and the per-episode evaluation.
fn results(dir: &Path) -> (Vec<String>, String) {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let seconds = header.iter().position(|&h| h == "seconds").unwrap();
    let rows = lines
        .map(|l| l.split(',').enumerate().filter(|&(i, _)| i != seconds).map(|(_, v)| v).collect::<Vec<_>>().join(","))
        .collect();
    (rows, std::fs::read_to_string(dir.join("eval_episodes.csv")).unwrap())
}

/// Trains uninterrupted and stopped by `sig` after two rows then resumed: the same log rows
/// and the same evaluation, episode for episode.
fn stop_and_resume_equal_one_run(extra: &[&str], episodes: &str, sig: i32) {
    let dir = tempfile::tempdir().unwrap();
    let (whole, parts) = (dir.path().join("whole"), dir.path().join("parts"));
    let res = run(&as_refs(&train_args(&whole, episodes, extra)));
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let mut child = uav_marl(&as_refs(&train_args(&parts, episodes, extra))).spawn().unwrap();
    wait_for_rows(&mut child, &parts, 2);
    signal(&child, sig);
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(75), "a stop by signal exits 75: {err}");
    assert!(err.contains("exact checkpoint") && err.contains("--resume"), "{err}");
    let meta = std::fs::read_to_string(parts.join("checkpoint/meta.json")).unwrap();
    assert!(meta.contains("\"exact\":true"), "{meta}");
    assert!(!parts.join("eval.json").exists(), "a stopped run is not evaluated");
    // Without --episodes: the run folder's config.toml holds the count it was started with.
    // The CPU run's resume starts no GPU device to load its optimizer state: where Mesa's
    // Vulkan driver is installed, one would print "error: XDG_RUNTIME_DIR is invalid ..."
    // without a session's runtime folder, as on a cluster node.
    let args = ["train", "--resume", parts.to_str().unwrap(), "--eval-episodes", "60", "--render-at", episodes];
    let res = uav_marl(&args).env_remove("XDG_RUNTIME_DIR").output().expect("binary runs");
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "{err}");
    assert!(err.contains("resuming") && !err.lines().any(|l| l.starts_with("error")), "{err}");
    assert_eq!(results(&parts), results(&whole), "the resumed run differs from the uninterrupted one");
}

#[test]
fn masac_stopped_by_sigterm_resumes_to_the_uninterrupted_result() {
    stop_and_resume_equal_one_run(&[], "1400", libc::SIGTERM);
}

#[test]
fn mappo_stopped_by_sigusr1_resumes_to_the_uninterrupted_result() {
    stop_and_resume_equal_one_run(&["--algo", "mappo", "--set", "ppo.envs=64"], "1400", libc::SIGUSR1);
}

#[test]
fn a_kill_after_an_exact_periodic_checkpoint_resumes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (whole, killed) = (dir.path().join("whole"), dir.path().join("killed"));
    let exact = ["--set", "train.exact_checkpoints=true", "--set", "train.checkpoint_every_episodes=400"];
    assert!(run(&as_refs(&train_args(&whole, "1400", &exact))).status.success());
    let mut child = uav_marl(&as_refs(&train_args(&killed, "1400", &exact))).spawn().unwrap();
    // Rows past the first checkpoint: the resumed run drops them and trains them again.
    wait_for_rows(&mut child, &killed, 4);
    signal(&child, libc::SIGKILL);
    child.wait().unwrap();
    let meta = std::fs::read_to_string(killed.join("checkpoint/meta.json")).unwrap();
    assert!(meta.contains("\"exact\":true"), "{meta}");
    let res = run(&[
        "train",
        "--resume",
        killed.to_str().unwrap(),
        "--episodes",
        "1400",
        "--eval-episodes",
        "60",
        "--render-at",
        "1400",
    ]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert_eq!(results(&killed), results(&whole), "the resumed run differs from the uninterrupted one");
}

/// Two signals back to back (GNU `timeout` sends its signal to the process and then to its
/// process group) are one stop request: the run writes its exact checkpoint and exits 75, and
/// that checkpoint evaluates and resumes. (A second signal a second later ends a busy run at
/// once, exit 130; the smoke run's stop is over by then.)
#[test]
fn a_signal_repeated_at_once_is_one_stop_with_an_exact_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let args = train_args(&out, "3000", &["--set", "train.checkpoint_every_episodes=200"]);
    let mut child = uav_marl(&as_refs(&args)).spawn().unwrap();
    wait_for_rows(&mut child, &out, 2);
    signal(&child, libc::SIGINT);
    signal(&child, libc::SIGINT);
    let output = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(75), "one stop, its exact checkpoint written: {err}");
    let meta = std::fs::read_to_string(out.join("checkpoint/meta.json")).unwrap();
    assert!(meta.contains("\"exact\":true"), "{meta}");
    let res = run(&["eval", "--checkpoint", out.to_str().unwrap(), "--episodes", "20", "--json"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let res = run(&["train", "--resume", out.to_str().unwrap(), "--episodes", "3000", "--eval-episodes", "20"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
}

#[test]
fn a_second_writer_is_refused_and_a_dead_writers_lock_is_taken_over() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let args = train_args(&out, "3000", &["--set", "train.checkpoint_every_episodes=200"]);
    let mut first = uav_marl(&as_refs(&args)).spawn().unwrap();
    wait_for_rows(&mut first, &out, 2);
    let res = run(&["train", "--resume", out.to_str().unwrap(), "--episodes", "3000"]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains(&format!("another uav-marl (pid {}", first.id())), "{err}");
    signal(&first, libc::SIGKILL);
    first.wait().unwrap();
    assert!(out.join(".uav-marl.lock").is_file(), "a killed writer leaves its lock");
    let res = run(&["train", "--resume", out.to_str().unwrap(), "--episodes", "3000", "--eval-episodes", "20"]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success() && err.contains("taking over the lock"), "{err}");
    assert!(!out.join(".uav-marl.lock").exists(), "the lock goes with its writer");
}

#[test]
fn train_refuses_to_replace_a_run_unless_told() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let args = train_args(&out, "100", &[]);
    assert!(run(&as_refs(&args)).status.success());
    let before = std::fs::read(out.join("eval.json")).unwrap();
    let res = run(&as_refs(&args));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains("holds a finished run") && err.contains("--resume"), "{err}");
    assert_eq!(std::fs::read(out.join("eval.json")).unwrap(), before, "the finished run is kept");
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let mut again = args.clone();
    again.push("--overwrite".into());
    let res = run(&as_refs(&again));
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(out.join("notes.txt").is_file(), "--overwrite removes only what a run writes");
}

/// A tmpfs of `size` mounted at a fresh folder, unmounted on drop; `None` where this process
/// may not mount (not root, or no CAP_SYS_ADMIN).
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(size: &str) -> Option<Self> {
        let dir = tempfile::tempdir().unwrap().keep();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs", dir.to_str().unwrap()])
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Self(dir))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn a_full_disk_stops_the_run_naming_the_path_and_keeps_the_last_checkpoint() {
    // One light MA-SAC checkpoint of the smoke scenario takes about 2.2 MB: 3 MB hold the first
    // (and the log) but not the second beside it.
    let Some(disk) = SmallDisk::mount("3m") else {
        eprintln!("skipped: this process cannot mount a tmpfs (CI runs as root and can)");
        return;
    };
    let out = disk.0.join("run");
    let args = train_args(&out, "3000", &["--set", "train.checkpoint_every_episodes=400"]);
    let res = run(&as_refs(&args));
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1), "{err}");
    assert!(err.contains("No space left on device") && err.contains(disk.0.to_str().unwrap()), "{err}");
    assert!(!out.join("checkpoint.tmp").exists(), "a failed checkpoint leaves no half-written folder");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("checkpoint/meta.json")).unwrap()).unwrap();
    let episodes = meta["episodes"].as_u64().unwrap();
    assert!((400..800).contains(&episodes), "the last good checkpoint is the first one: {meta}");
    let res = run(&["eval", "--checkpoint", out.to_str().unwrap(), "--episodes", "20", "--json"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
}

/// `train.max_seconds`: a run ends at its training-time budget as at its last episode (final
/// checkpoint, test evaluation, exit 0), well before its episodes; `compare` run again reads
/// that run back instead of training it on.
#[test]
fn a_time_budget_ends_the_run_and_compare_reads_it_back() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cmp");
    let args = [
        "compare",
        "--algos",
        "masac",
        "--seeds",
        "1",
        "--episodes",
        "1000000",
        "--eval-episodes",
        "20",
        "--config",
        SMOKE,
        "--set",
        "train.max_seconds=3",
        "--out",
        out.to_str().unwrap(),
    ];
    let res = run(&args);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "{err}");
    assert!(err.contains("reaches train.max_seconds = 3"), "{err}");
    let seed = out.join("masac/seed_0");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(seed.join("checkpoint/meta.json")).unwrap()).unwrap();
    let (episodes, seconds) = (meta["episodes"].as_u64().unwrap(), meta["seconds"].as_f64().unwrap());
    assert!(episodes < 1_000_000 && (3.0..30.0).contains(&seconds), "ended at {episodes} episodes, {seconds} s");
    let evaluated = std::fs::read(seed.join("eval_episodes.csv")).unwrap();
    let res = run(&args);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success() && err.contains("done, read back"), "{err}");
    assert_eq!(std::fs::read(seed.join("eval_episodes.csv")).unwrap(), evaluated, "not trained again");
}
