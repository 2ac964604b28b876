//! Careless or unlucky input: damaged checkpoints are refused by name, memory is asked for
//! before it is taken, and `--set` overrides are checked and saved like the config file.

mod common;

use std::process::{Command, Output};

use common::tiny_config;
use uav_marl::checkpoint::{Integrity, verify};
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::memory::{ensure_fits, keep_freed_memory};

fn uav_marl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uav-marl")).args(args).output().expect("binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn a_damaged_checkpoint_is_refused_by_name_everywhere_it_is_loaded() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(dir.path());
    let out = dir.path().join("run");
    let (cfg, out_s) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    let common = ["--backend", "ndarray", "--eval-episodes", "10"];
    let train = [&["train", "--config", cfg, "--episodes", "300", "--out", out_s][..], &common[..]].concat();
    // `--set` on the way: saved in the run's config.toml.
    let res = uav_marl(&[&train[..], &["--set", "masac.tau=0.01", "--set", "train.envs=8"]].concat());
    assert!(res.status.success(), "{}", stderr(&res));
    let saved = Config::from_file(&out.join("config.toml")).unwrap();
    assert_eq!((saved.masac.tau, saved.train.envs), (0.01, 8));

    // Every file is listed with its checksum, and the previous checkpoint is kept beside it.
    let ckpt = out.join("checkpoint");
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(ckpt.join("meta.json")).unwrap()).unwrap();
    let files = std::fs::read_dir(&ckpt).unwrap().count() - 1;
    assert_eq!(meta["checksums"].as_object().unwrap().len(), files, "{meta}");
    assert!(meta["checksums"]["actor.bpk"].as_str().unwrap().starts_with("xxh3:"));
    assert_eq!(verify(&ckpt).unwrap(), Integrity::Sound(files));
    assert!(matches!(verify(&out.join("checkpoint.old")).unwrap(), Integrity::Sound(_)));

    // One byte in every 997 flipped, as a disk or copy fault would.
    let actor = ckpt.join("actor.bpk");
    let sound = std::fs::read(&actor).unwrap();
    let mut bad = sound.clone();
    bad.iter_mut().step_by(997).for_each(|b| *b ^= 0xff);
    std::fs::write(&actor, &bad).unwrap();
    let damaged = |o: &Output| {
        let e = stderr(o);
        assert!(!o.status.success() && e.contains("is damaged") && e.contains("actor.bpk"), "{e}");
        e
    };
    damaged(&uav_marl(&["eval", "--checkpoint", out_s, "--episodes", "5", "--backend", "ndarray"]));
    // A checkpoint folder may be named itself: the damaged one is refused, the previous one runs.
    let eval_of = |dir: &std::path::Path| {
        uav_marl(&["eval", "--checkpoint", dir.to_str().unwrap(), "--episodes", "5", "--backend", "ndarray", "--json"])
    };
    damaged(&eval_of(&ckpt));
    let res = eval_of(&out.join("checkpoint.old"));
    assert!(res.status.success(), "{}", stderr(&res));
    let png = dir.path().join("x.png");
    damaged(&uav_marl(&["render", "--checkpoint", out_s, "--out", png.to_str().unwrap(), "--backend", "ndarray"]));
    let e = damaged(&uav_marl(&["train", "--resume", out_s, "--episodes", "400", "--backend", "ndarray"]));
    assert!(e.contains("checkpoint.old (at ") && e.contains("episodes) is sound: move it in place of"), "{e}");
    let res = uav_marl(&["train", "--resume", out_s, "--set", "masac.tau=0.5"]);
    assert!(stderr(&res).contains("--set cannot change the config of a resumed run"), "{}", stderr(&res));

    // A checkpoint from before checksums loads, with a warning.
    std::fs::write(&actor, &sound).unwrap();
    let mut old = meta.clone();
    old.as_object_mut().unwrap().remove("checksums");
    std::fs::write(ckpt.join("meta.json"), old.to_string()).unwrap();
    assert_eq!(verify(&ckpt).unwrap(), Integrity::Unchecked);
    let res = uav_marl(&["eval", "--checkpoint", out_s, "--episodes", "5", "--backend", "ndarray"]);
    assert!(res.status.success(), "{}", stderr(&res));
    assert!(stderr(&res).contains("records no checksums"), "{}", stderr(&res));
    // The run folder and its checkpoint folder run the same policy with the same config.
    let json = |o: Output| -> serde_json::Value {
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let (a, b) = (json(eval_of(&out)), json(eval_of(&ckpt)));
    for key in ["completion_rate", "mean_return", "crash_rate", "config"] {
        assert_eq!(a[key], b[key], "{key}: {a} {b}");
    }
    // The previous checkpoint runs where it is, even with the newest gone, and stays there.
    std::fs::rename(&ckpt, dir.path().join("moved_away")).unwrap();
    let previous = json(eval_of(&out.join("checkpoint.old")));
    assert_eq!(previous["config"], a["config"], "{previous}");
    assert!(out.join("checkpoint.old/meta.json").is_file() && !ckpt.exists(), "nothing was moved");
}

#[test]
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn the_allocator_takes_the_settings_that_keep_freed_blocks() {
    // The CLI calls this first; glibc refuses thresholds it cannot honour (and then the
    // attention actor's update runs about 1.5x slower).
    assert!(keep_freed_memory());
}

#[test]
fn memory_is_estimated_by_hand_and_refused_with_the_figures() {
    // The paper scenario: N = 3, M = 3, K = 1, D = 27, layout rows of 17 values. State
    // 4 (7 N + 3 M + 3 K + 5 + 17) + 8 = 228 bytes, step output 4 (2 N D + 5 N + 2 + 5) = 736,
    // observations 4 N D = 324: 228 + 2 x 736 + 324 = 2,024 bytes per environment fused.
    let p = Config::paper().env_params().unwrap();
    assert_eq!(BatchedEnv::bytes_needed(&p, 1000, Engine::Fused), 2_024_000);
    // The replay buffer: 4 (2 N D + 2 N + 1) = 676 bytes per transition and seed.
    assert_eq!(uav_marl::replay::bytes_needed(1_000_000, 2, 3, 27, None), 1_352_000_000);
    // Critics on the entity state also keep each transition's layout row (17 values here).
    assert_eq!(uav_marl::replay::bytes_needed(1_000_000, 1, 3, 27, Some(17)), 744_000_000);

    let parts = [("the environments", 3_000_000_000, "--envs"), ("the replay buffer", 2_000_000_000, "capacity")];
    assert!(ensure_fits(&parts, Some(6_000_000_000)).is_ok());
    assert!(ensure_fits(&parts, None).is_ok(), "unknown memory refuses nothing");
    let e = format!("{:#}", ensure_fits(&parts, Some(4_000_000_000)).unwrap_err());
    for want in ["3.0 GB", "2.0 GB", "5.0 GB in all", "4.0 GB available", "lower --envs or capacity"] {
        assert!(e.contains(want), "{want:?} in {e}");
    }

    // More environments than episodes are capped, and said so.
    let res = uav_marl(&["eval", "--policy", "random", "--episodes", "2", "--envs", "100000000", "--json"]);
    assert!(res.status.success(), "{}", stderr(&res));
    assert!(stderr(&res).contains("--envs 100000000 capped at --episodes 2"), "{}", stderr(&res));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    assert_eq!((v["envs"].as_u64(), v["episodes"].as_u64()), (Some(2), Some(2)));
    // 20 TB of environments, 68 TB of replay: refused before anything is allocated.
    let res = uav_marl(&["eval", "--policy", "random", "--episodes", "10000000000", "--envs", "10000000000"]);
    assert!(stderr(&res).contains("not enough memory: the environments would take 20240.0 GB"), "{}", stderr(&res));
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let res = uav_marl(&["train", "--set", "train.buffer_capacity=100000000000", "--out", out.to_str().unwrap()]);
    let e = stderr(&res);
    assert!(
        !res.status.success() && e.contains("the replay buffer 67600.0 GB") && e.contains("train.buffer_capacity"),
        "{e}"
    );
    // VDN's buffer is its own key, and the message names it.
    let set = ["--algo", "vdn", "--set", "vdn.buffer_capacity=100000000000", "--out", out.to_str().unwrap()];
    let res = uav_marl(&[&["train"][..], &set[..]].concat());
    let e = stderr(&res);
    assert!(
        !res.status.success() && e.contains("the replay buffer 67600.0 GB") && e.contains("vdn.buffer_capacity"),
        "{e}"
    );
}

#[test]
fn set_overrides_are_checked_like_the_config_file() {
    let eval = |set: &[&str]| {
        let mut args = vec!["eval", "--episodes", "4", "--json"];
        for s in set {
            args.extend(["--set", s]);
        }
        uav_marl(&args)
    };
    let res = eval(&["scenario.obstacles=2", "arena.size_m=1500", "algorithm=vdn"]);
    assert!(res.status.success(), "{}", stderr(&res));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    assert!(v["config"].as_str().unwrap().contains("--set scenario.obstacles=2"), "{v}");
    for (set, want) in [
        ("masac.nope=1", "unknown config key 'masac.nope'"),
        ("nosection.tau=1", "unknown config section 'nosection'"),
        ("masac.lr=x", "bad value \"x\" for config key 'masac.lr'"),
        ("masac.lr=5", "masac.lr = 5: must be in (0, 1]"),
        ("masac.tau", "is not KEY=VALUE"),
        ("=3", "is not KEY=VALUE"),
    ] {
        let res = eval(&[set]);
        assert!(!res.status.success() && stderr(&res).contains(want), "--set {set}: {}", stderr(&res));
    }
    // Keys that depend on each other change together; an integer sets a float key.
    let res =
        eval(&["train.batch_size=2000", "train.buffer_capacity=3000", "train.warmup_transitions=1000", "masac.lr=1"]);
    assert!(res.status.success(), "{}", stderr(&res));
    let cfg = Config::paper()
        .with_settings(&["masac.lr=1".parse().unwrap(), "coma.critic_fit=rollout".parse().unwrap()])
        .unwrap();
    assert_eq!(cfg.masac.lr, 1.0);
    assert_eq!(format!("{:?}", cfg.coma.critic_fit), "Rollout");
}
