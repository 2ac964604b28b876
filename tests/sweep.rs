//! Sweeps: grid expansion with stable names, shards that split the runs, a sweep killed halfway
//! and rerun with nothing lost or counted twice, merge, and the Slurm job-array script.

mod common;

use std::process::Command;

use common::{check_marl_eval, tiny_config};
use uav_marl::algo::Algorithm;
use uav_marl::log::metrics::read_csv;
use uav_marl::sweep::{MERGE_HEADER, Manifest, Shard, SlurmResources, slurm_script};

fn write_sweep(dir: &std::path::Path, body: &str) -> std::path::PathBuf {
    tiny_config(dir);
    let path = dir.join("sweep.toml");
    std::fs::write(&path, format!("base = \"tiny.toml\"\n{body}")).unwrap();
    path
}

#[test]
fn grid_expands_into_named_points_with_their_values() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_sweep(
        dir.path(),
        "seeds = [0, 1]\nepisodes = 300\n[grid]\nalgorithm = [\"masac\", \"vdn\"]\n\"masac.tau\" = [0.01, 0.1]\n",
    );
    let m = Manifest::from_file(&file).unwrap();
    let names: Vec<&str> = m.points.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "algorithm=masac+masac.tau=0.01",
            "algorithm=masac+masac.tau=0.1",
            "algorithm=vdn+masac.tau=0.01",
            "algorithm=vdn+masac.tau=0.1"
        ]
    );
    let cfg = m.config(&m.points[1]).unwrap();
    assert_eq!(cfg.algorithm, Algorithm::Masac);
    assert_eq!(cfg.masac.tau, 0.1);
    assert_eq!(cfg.scenario.uavs, 2, "the base config's values stay");
    let runs = m.runs(dir.path()).unwrap();
    assert_eq!(runs.len(), 8);
    // Three shards are disjoint and cover every run.
    let mut seen = vec![0; runs.len()];
    for i in 0..3 {
        let s: Shard = format!("{i}/3").parse().unwrap();
        for r in runs.iter().filter(|r| Manifest::in_shard(r, Some(s))) {
            seen[r.index] += 1;
        }
    }
    assert!(seen.iter().all(|&c| c == 1), "{seen:?}");
    assert!("3/3".parse::<Shard>().is_err() && "x/2".parse::<Shard>().is_err());
    for (body, needle) in [
        ("seeds = [0]\n[grid]\n\"masac.tua\" = [0.1]\n", "unknown config key 'masac.tua'"),
        ("seeds = [0]\n[grid]\n\"masac.tau\" = [2.0]\n", "masac.tau"),
        ("seeds = []\n", "at least one seed"),
        ("seeds = [0]\n[grid]\nalgorithm = [\"ppo\"]\n", "algorithm"),
        ("seeds = [0]\n[grid]\n\"train.episodes\" = [100]\n", "not as a grid key"),
        ("seeds = [0]\n[grid]\n\"masac.hidden\" = [64, 64]\n", "share the folder name"),
    ] {
        let file = write_sweep(dir.path(), body);
        let e = format!("{:#}", Manifest::from_file(&file).unwrap_err());
        assert!(e.contains(needle), "{body:?}: {e}");
    }
}

#[test]
fn batched_seeds_form_units_that_stay_in_one_shard() {
    let dir = tempfile::tempdir().unwrap();
    let file =
        write_sweep(dir.path(), "seeds = [0, 1, 2]\nbatch_seeds = 2\n[grid]\nalgorithm = [\"masac\", \"vdn\"]\n");
    let m = Manifest::from_file(&file).unwrap();
    let runs = m.runs(dir.path()).unwrap();
    let units: Vec<usize> = runs.iter().map(|r| r.unit).collect();
    assert_eq!(units, [0, 0, 1, 2, 2, 3], "chunks of two seeds per point");
    let batch = |k: usize| runs[k].batch.as_ref().map(|b| b.file_name().unwrap().to_string_lossy().into_owned());
    assert_eq!(batch(0).as_deref(), Some("batch_0_1"));
    assert_eq!(batch(1), batch(0));
    assert_eq!(batch(2), None, "a chunk of one seed trains alone");
    assert_eq!(batch(3), None, "VDN trains its seeds one after another");
    for s in ["0/2", "1/2"] {
        let shard = Some(s.parse::<Shard>().unwrap());
        let mine: Vec<bool> = runs.iter().map(|r| Manifest::in_shard(r, shard)).collect();
        assert_eq!(mine[0], mine[1], "a batch's seeds go to one shard");
    }
    let bad = write_sweep(dir.path(), "seeds = [0]\nbatch_seeds = 0\n");
    assert!(format!("{:#}", Manifest::from_file(&bad).err().unwrap()).contains("batch_seeds"));
}

#[test]
fn the_example_sweep_expands() {
    let m = Manifest::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/sweep-example.toml").as_ref()).unwrap();
    assert_eq!(m.points.len(), 4);
    assert_eq!(m.seeds, [0, 1, 2]);
    assert_eq!(m.episodes, 5000);
    assert_eq!(m.config(&m.points[0]).unwrap().scenario.uavs, 2, "based on smoke.toml");
}

/// Runs a 2 x 3 sweep (`extra` added to the sweep file), kills it once `kill_at` (a file under
/// the output folder) exists, checks the dry-run listing with `listed`, reruns and merges it.
fn kill_rerun_merge(extra: &str, kill_at: &str, listed: impl Fn(&str)) -> String {
    let dir = tempfile::tempdir().unwrap();
    let file = write_sweep(
        dir.path(),
        &format!(
            "seeds = [0, 1, 2]\nepisodes = 400\neval_episodes = 20\n{extra}[grid]\nalgorithm = [\"masac\", \"vdn\"]\n"
        ),
    );
    let out = dir.path().join("out");
    let args = ["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--backend", "ndarray"];
    let mut child = Command::new(env!("CARGO_BIN_EXE_uav-marl"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let kill_at = out.join(kill_at);
    while child.try_wait().unwrap().is_none() {
        if kill_at.is_file() {
            child.kill().unwrap();
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.wait().unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_uav-marl")).args(args).arg("--dry-run").output().unwrap();
    listed(&String::from_utf8_lossy(&status.stdout));
    let res = Command::new(env!("CARGO_BIN_EXE_uav-marl")).args(args).output().unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let log = String::from_utf8_lossy(&res.stderr).to_string();
    assert!(log.contains("resuming"), "{log}");
    for point in ["algorithm=masac", "algorithm=vdn"] {
        for seed in 0..3 {
            let rows = read_csv(&out.join(point).join(format!("seed_{seed}/metrics.csv"))).unwrap();
            assert!(rows.windows(2).all(|w| w[1].episodes > w[0].episodes), "{point} seed {seed}: rows counted twice");
            assert!(rows.windows(2).all(|w| w[1].episodes - w[0].episodes < 200), "{point} seed {seed}: rows lost");
            assert!(rows.last().unwrap().episodes >= 400);
        }
    }
    let res =
        Command::new(env!("CARGO_BIN_EXE_uav-marl")).args(["sweep", "merge", out.to_str().unwrap()]).output().unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), MERGE_HEADER);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2);
    assert!(rows.iter().all(|r| r[1] == "3" && r[2] == "3"), "every seed finished once: {rows:?}");
    assert!(out.join("curves/algorithm=vdn.png").is_file());
    assert_eq!(check_marl_eval(&out.join("results.json")).len(), 2, "both grid points");
    assert!(!out.join("references.json").exists(), "a sweep has no reference rows");
    assert!(!std::fs::read_to_string(out.join("results.md")).unwrap().contains("Incomplete"));
    log
}

#[test]
fn a_sweep_killed_halfway_reruns_and_merges_with_nothing_lost_or_counted_twice() {
    // Killed inside the third run, after its first checkpoint.
    let log = kill_rerun_merge("", "algorithm=masac/seed_2/checkpoint/meta.json", |listing| {
        assert_eq!(listing.matches("Finished").count(), 2, "{listing}");
        assert!(listing.contains("Partial"), "{listing}");
    });
    assert_eq!(log.matches(": Finished").count(), 2, "finished runs are skipped: {log}");
}

#[test]
fn a_sweep_with_batched_seeds_killed_halfway_resumes_the_batch() {
    // MA-SAC's three seeds train as one batch; killed after the batch's first checkpoint.
    let log = kill_rerun_merge("batch_seeds = 3\n", "algorithm=masac/seed_2/checkpoint/meta.json", |listing| {
        assert_eq!(listing.matches("Partial").count(), 3, "{listing}");
        assert_eq!(listing.matches("New").count(), 3, "{listing}");
    });
    assert!(log.contains("training seeds [0, 1, 2] as one batch"), "{log}");
}

#[test]
fn slurm_script_runs_one_shard_per_array_task() {
    let r = SlurmResources {
        shards: 4,
        cpus: 2,
        mem: "8G".into(),
        time: "01:00:00".into(),
        partition: Some("short".into()),
        gpus: 1,
    };
    let s = slurm_script("/opt/uav-marl".as_ref(), "/w/sweep.toml".as_ref(), "/w/out".as_ref(), "wgpu", &r);
    for part in [
        "#!/bin/bash",
        "#SBATCH --array=0-3",
        "#SBATCH --cpus-per-task=2",
        "#SBATCH --partition=short",
        "#SBATCH --gres=gpu:1",
        "--shard \"${SLURM_ARRAY_TASK_ID}/4\"",
        "'/opt/uav-marl' sweep '/w/sweep.toml' --out '/w/out' --backend wgpu",
        "#SBATCH --signal=B:USR1@120",
        "#SBATCH --requeue",
        "trap 'warned=1; kill -USR1 \"$pid\" 2>/dev/null' USR1",
        "if [ \"$rc\" -eq 75 ] && [ \"$warned\" -eq 1 ]; then scontrol requeue \"$SLURM_JOB_ID\"; fi",
    ] {
        assert!(s.contains(part), "{part} missing in:\n{s}");
    }
}
