//! Seeds trained as one batch: each gives the same numbers as that seed trained alone, keeps its
//! own folder, and a batch killed mid-training resumes with nothing lost or counted twice.

mod common;

use std::path::Path;
use std::process::Command;

use common::{cpu, run_options, tiny_config};
use uav_marl::config::Config;
use uav_marl::env::Engine;
use uav_marl::log::metrics::{LogRow, read_csv};
use uav_marl::run::{RunOptions, run, run_seeds};

fn options(cfg: &Config, out: &Path, seed: u64) -> RunOptions {
    run_options(cfg, out, seed, 400, 100, Engine::Fused)
}

fn eval(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

/// One test: network initialization draws from the process-wide device generator, so trainings
/// in parallel test threads would disturb each other.
#[test]
fn a_batched_seed_gives_the_numbers_of_its_solo_run() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Config::from_file(&tiny_config(dir.path())).unwrap();
    let device = cpu();
    let batch = dir.path().join("batch");
    let opts: Vec<RunOptions> = [4, 7].iter().map(|&s| options(&cfg, &batch.join(format!("seed_{s}")), s)).collect();
    let together = run_seeds(&opts, Some(&batch.join("batch")), &device).unwrap();
    let alone = run(&options(&cfg, &dir.path().join("alone_7"), 7), &device).unwrap();
    let (a, b) = (
        read_csv(&batch.join("seed_7/metrics.csv")).unwrap(),
        read_csv(&dir.path().join("alone_7/metrics.csv")).unwrap(),
    );
    assert_eq!(a.len(), b.len(), "as many rows");
    assert!(a.last().unwrap().updates > 50, "the rows cover training: {:?}", a.last());
    let fields = |r: &LogRow| {
        [
            r.mean_return,
            r.r_f,
            r.r_l,
            r.r_c,
            r.energy_j,
            r.completion_rate,
            r.crash_rate,
            r.alpha,
            r.critic_loss,
            r.actor_loss,
            r.entropy,
        ]
    };
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.episodes, x.row_episodes, x.updates), (y.episodes, y.row_episodes, y.updates));
        for (u, v) in fields(x).into_iter().zip(fields(y)) {
            assert!(close(u, v, 1e-3), "row at {} episodes: batched {u} alone {v}\n{x:?}\n{y:?}", x.episodes);
        }
    }
    let (m1, m2) = (&together[1].metrics, &alone.metrics);
    assert!(
        close(m1.completion_rate, m2.completion_rate, 1e-6) && close(m1.mean_return, m2.mean_return, 1e-3),
        "{m1:?}\n{m2:?}"
    );
    assert_eq!(eval(&batch.join("seed_7")), eval(&dir.path().join("alone_7")));
    // The other seed is a run of its own, not a copy.
    let other = read_csv(&batch.join("seed_4/metrics.csv")).unwrap();
    assert!(other.iter().zip(&a).any(|(x, y)| x.mean_return != y.mean_return));
    // The batch checkpoint holds both seeds; each seed folder its own exported part.
    let meta = std::fs::read_to_string(batch.join("batch/checkpoint/meta.json")).unwrap();
    assert!(meta.contains("\"seeds\":[4,7]"), "{meta}");
    let meta = std::fs::read_to_string(batch.join("seed_7/checkpoint/meta.json")).unwrap();
    assert!(meta.contains("\"seeds\":[7]") && meta.contains("exported_from"), "{meta}");
    assert!(batch.join("seed_7/config.toml").is_file() && batch.join("seed_7/reward_curve.png").is_file());
}

#[test]
fn a_killed_batch_resumes_with_nothing_lost_or_counted_twice() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path());
    let out = dir.path().join("out");
    let train = |extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_uav-marl"));
        c.args(["train", "--backend", "ndarray", "--episodes", "500", "--eval-episodes", "20", "--render-at", "0"]);
        c.args(extra);
        c
    };
    let mut child = train(&["--config", config.to_str().unwrap(), "--seeds", "0..3", "--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Kill it after the batch's second checkpoint.
    let meta = out.join("batch/checkpoint/meta.json");
    let mut killed = false;
    while child.try_wait().unwrap().is_none() {
        let text = std::fs::read_to_string(&meta).unwrap_or_default();
        if text.contains("\"episodes\":[") && !text.contains("\"episodes\":[1") {
            child.kill().unwrap();
            killed = true;
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.wait().unwrap();
    assert!(killed, "the batch finished before it could be killed");
    assert!(!out.join("seed_0/eval.json").exists());
    let res = train(&["--resume", out.to_str().unwrap()]).output().unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let log = String::from_utf8_lossy(&res.stderr);
    assert!(log.contains("resuming"), "{log}");
    let printed = String::from_utf8_lossy(&res.stdout);
    assert_eq!(printed.lines().count(), 3, "one result line per seed: {printed}");
    for seed in 0..3 {
        let d = out.join(format!("seed_{seed}"));
        let rows = read_csv(&d.join("metrics.csv")).unwrap();
        assert!(rows.windows(2).all(|w| w[1].episodes > w[0].episodes), "seed {seed}: rows counted twice");
        assert!(rows.windows(2).all(|w| w[1].episodes - w[0].episodes < 200), "seed {seed}: rows lost");
        assert!(rows.last().unwrap().episodes >= 500);
        assert!(d.join("eval.json").is_file() && d.join("eval_episodes.csv").is_file());
        assert_eq!(uav_marl::run::status(&d, 500, 0.0), uav_marl::run::Status::Finished);
    }
    // A seed folder evaluates on its own; the batch folder names the way.
    let res = Command::new(env!("CARGO_BIN_EXE_uav-marl"))
        .args(["eval", "--backend", "ndarray", "--episodes", "10", "--checkpoint"])
        .arg(out.join("batch"))
        .output()
        .unwrap();
    assert!(!res.status.success() && String::from_utf8_lossy(&res.stderr).contains("seed_<s>"));
}
