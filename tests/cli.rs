//! The command line: `eval --json` prints one JSON object with the documented keys; bad input
//! is a clear error and a failing exit status.

mod common;

use std::process::Command;

use common::tiny_config;

fn uav_marl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_uav-marl")).args(args).output().expect("binary runs")
}

#[test]
fn eval_json_is_one_object_with_the_metrics() {
    let smoke = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml");
    let out = uav_marl(&["eval", "--policy", "oracle", "--episodes", "40", "--envs", "8", "--config", smoke, "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim().lines().count(), 1, "exactly one line: {text}");
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    for key in
        ["episodes", "completion_rate", "all_done_rate", "crash_rate", "mean_return", "mean_energy_j", "mean_steps"]
    {
        assert!(v.get(key).is_some_and(serde_json::Value::is_number), "missing {key}: {v}");
    }
    assert_eq!(v["episodes"], 40);
    assert!(v["completion_rate"].as_f64().unwrap() > 0.9, "{v}");
    assert!(v["mean_energy_j"].as_f64().unwrap() > 0.0);
}

#[test]
fn eval_table_and_errors() {
    let out = uav_marl(&["eval", "--policy", "random", "--episodes", "10", "--envs", "4"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("completion_rate") && text.contains("policy random"), "{text}");
    let out = uav_marl(&["eval", "--config", "/no/such.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read config file /no/such.toml"));
    let out = uav_marl(&["eval", "--episodes", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--episodes must be at least 1"));
    let out = uav_marl(&["eval", "--policy", "greedy"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("oracle"));
}

#[test]
fn train_writes_its_folder_and_eval_reads_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(dir.path());
    let out = dir.path().join("run");
    let (cfg, out_s) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    let res = uav_marl(&[
        "train",
        "--config",
        cfg,
        "--episodes",
        "300",
        "--seed",
        "3",
        "--out",
        out_s,
        "--eval-episodes",
        "20",
        "--backend",
        "ndarray",
        "--render-at",
        "0,150",
        "--mcap-every",
        "200",
        "--mcap-episodes",
        "2",
    ]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    // Renderings at 0, at the first row at or after 150, and at the end; recordings likewise.
    let mut pictures: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("trajectory_ep") && n.ends_with(".png"))
        .collect();
    pictures.sort();
    assert_eq!(pictures.len(), 3, "{pictures:?}");
    let recordings = std::fs::read_dir(out.join("rollouts")).unwrap().count();
    assert_eq!(recordings, 2, "at 200 and at the end");
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    assert!(
        lines.next().unwrap().starts_with("episodes,row_episodes,mean_return,r_f,r_l,r_c,energy_j,completion_rate")
    );
    assert!(lines.count() >= 3, "a row per 100 episodes: {csv}");
    let events = uav_marl::log::tensorboard::event_files(&out).unwrap();
    assert_eq!(events.len(), 1, "one TensorBoard event file: {events:?}");
    for f in [
        "config.toml",
        "eval.json",
        "checkpoint/meta.json",
        "checkpoint/actor.bpk",
        "checkpoint/critic_opt.bpk",
        "reward_curve.png",
        "trajectory_ep000000.png",
        "trajectory_ep000000.svg",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let res = uav_marl(&["eval", "--checkpoint", out_s, "--episodes", "20", "--json", "--backend", "ndarray"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    assert_eq!(v["episodes"], 20);
    assert!(v["policy"].as_str().unwrap().starts_with("masac"));
    // The same checkpoint evaluated twice gives the same numbers.
    let again = uav_marl(&["eval", "--checkpoint", out_s, "--episodes", "20", "--json", "--backend", "ndarray"]);
    let w: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(v["completion_rate"], w["completion_rate"]);
    assert_eq!(v["mean_return"], w["mean_return"]);
    // --resume goes on from the checkpoint's episode count up to the new target.
    let rows_before = csv.lines().count();
    let res =
        uav_marl(&["train", "--resume", out_s, "--episodes", "500", "--eval-episodes", "10", "--backend", "ndarray"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(String::from_utf8_lossy(&res.stderr).contains("resuming"));
    // The resumed run went on with the checkpoint's seed; another seed is refused.
    let meta = std::fs::read_to_string(out.join("checkpoint/meta.json")).unwrap();
    assert!(meta.contains("\"seeds\":[3]"), "{meta}");
    let res = uav_marl(&["train", "--resume", out_s, "--seed", "4", "--backend", "ndarray"]);
    assert!(String::from_utf8_lossy(&res.stderr).contains("was trained with --seed 3"));
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert!(csv.lines().count() >= rows_before + 2, "rows appended: {csv}");
    let last: u64 = csv.lines().last().unwrap().split(',').next().unwrap().parse().unwrap();
    assert!((500..600).contains(&last), "the episode count goes on from 300 to 500: {last}");
    let meta = std::fs::read_to_string(out.join("checkpoint/meta.json")).unwrap();
    assert!(meta.contains(&format!("\"episodes\":{last}")), "{meta}");
    let res = uav_marl(&["train", "--resume", dir.path().to_str().unwrap(), "--config", cfg]);
    assert!(!res.status.success());
    assert!(
        String::from_utf8_lossy(&res.stderr).contains("no checkpoint to resume from"),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let res = uav_marl(&["eval", "--checkpoint", dir.path().to_str().unwrap(), "--config", cfg, "--episodes", "5"]);
    assert!(!res.status.success());
    assert!(
        String::from_utf8_lossy(&res.stderr).contains("checkpoint file"),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
}

#[test]
fn eval_records_an_mcap_that_inspect_lists() {
    let smoke = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("out.mcap");
    let f = file.to_str().unwrap();
    let res = uav_marl(&["eval", "--policy", "oracle", "--episodes", "5", "--mcap", f, "--config", smoke, "--json"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    assert_eq!(v["recording"]["episodes"], 5);
    let res = uav_marl(&["inspect", f]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let text = String::from_utf8(res.stdout).unwrap();
    for part in ["/scene", "foxglove.SceneUpdate", "/uav/1", "/episode", "run_config", "config.toml", "seed: 0"] {
        assert!(text.contains(part), "{part} missing in:\n{text}");
    }
    let res = uav_marl(&["inspect", smoke]);
    assert!(!res.status.success());
    assert!(String::from_utf8_lossy(&res.stderr).contains("not an MCAP file"));
}

#[test]
fn render_writes_png_and_svg() {
    let smoke = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml");
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("fig.png");
    let res =
        uav_marl(&["render", "--policy", "random", "--config", smoke, "--out", png.to_str().unwrap(), "--size", "400"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (400, 400));
    assert!(dir.path().join("fig.svg").is_file());
    let res = uav_marl(&["render", "--out", dir.path().join("fig.gif").to_str().unwrap()]);
    assert!(!res.status.success());
    assert!(String::from_utf8_lossy(&res.stderr).contains(".png"));
}

#[test]
fn a_killed_recording_leaves_no_file_under_the_final_name() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("big.mcap");
    let tmp = dir.path().join("big.mcap.tmp");
    let mut child = Command::new(env!("CARGO_BIN_EXE_uav-marl"))
        .args(["eval", "--policy", "random", "--episodes", "1", "--record", "400", "--mcap", file.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Kill it while it writes (the temporary file exists), or note that it finished first.
    let mut killed = false;
    while child.try_wait().unwrap().is_none() {
        if tmp.exists() {
            child.kill().unwrap();
            killed = true;
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    child.wait().unwrap();
    assert!(killed, "the writer finished before it could be killed; record more episodes");
    assert!(!file.exists(), "a killed writer must not leave {}", file.display());
}

#[test]
fn a_baseline_trains_evaluates_and_refuses_a_mismatched_resume() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(dir.path());
    let out = dir.path().join("vdn");
    let (cfg, out_s) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    let res = uav_marl(&[
        "train",
        "--algo",
        "vdn",
        "--config",
        cfg,
        "--episodes",
        "200",
        "--out",
        out_s,
        "--eval-episodes",
        "10",
    ]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(std::fs::read_to_string(out.join("config.toml")).unwrap().contains("algorithm = \"vdn\""));
    let res = uav_marl(&["eval", "--checkpoint", out_s, "--episodes", "10", "--json"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    assert!(v["policy"].as_str().unwrap().starts_with("vdn"), "{v}");
    let res = uav_marl(&["train", "--resume", out_s, "--algo", "masac", "--episodes", "300"]);
    assert!(!res.status.success());
    assert!(
        String::from_utf8_lossy(&res.stderr).contains("does not match"),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
}

#[test]
fn absurd_seed_lists_are_refused_at_once_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("run");
    let start = std::time::Instant::now();
    // 10^8 seeds: refused while the list is parsed (it aborted allocating 63 GB before).
    let out = uav_marl(&["train", "--seeds", "0..100000000", "--out", out_dir.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("names 100000000 seeds: at most 1024"), "{err}");
    // 1,000 seeds: refused by the memory estimate before any network or folder is made (it
    // built networks for minutes before).
    let out = uav_marl(&["train", "--seeds", "0..1000", "--out", out_dir.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("not enough memory") && err.contains("replay buffer"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    assert!(!out_dir.exists(), "nothing is written for a refused training");
    assert!(start.elapsed().as_secs() < 20, "refused within seconds ({:?})", start.elapsed());
}

#[test]
fn init_from_starts_a_new_run_from_another_runs_learner() {
    use uav_marl::checkpoint::{Resume, load_learner};
    use uav_marl::env::{Engine, RewardKind};
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = tiny_config(dir.path());
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let (cfg_s, a_s, b_s) = (cfg_path.to_str().unwrap(), a.to_str().unwrap(), b.to_str().unwrap());
    let quick = ["--episodes", "100", "--eval-episodes", "10", "--render-at", "0", "--backend", "ndarray"];
    let res = uav_marl(&[&["train", "--config", cfg_s, "--out", a_s][..], &quick].concat());
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    // The learner it starts from is the source's: the same greedy actions, at zero counts, with
    // the warm-up collected by that policy; seed 1 alone would start elsewhere.
    let cfg = uav_marl::config::Config::from_file(&cfg_path).unwrap();
    let mut other = cfg.clone();
    other.reward.kind = RewardKind::Coverage;
    let device = common::cpu();
    let init = Resume::init_from(&other, &[1], &device, &a).unwrap();
    assert!(!init.random_warmup);
    assert_eq!(init.counts[0].episodes, 0);
    let source = load_learner(&cfg, &[0], &device, &a.join("checkpoint"), true).unwrap();
    let fresh = Resume::fresh(&other, &[1], &device).unwrap();
    let obs = common::batch(&cfg, 64, 3, Engine::Fused).observe();
    let acts = |l: &dyn uav_marl::algo::Learner| l.act(obs.clone(), false).try_into_vec_as::<i64>().unwrap();
    assert_eq!(acts(init.learner.as_ref()), acts(source.as_ref()));
    assert_ne!(acts(fresh.learner.as_ref()), acts(source.as_ref()), "a fresh seed-1 learner acts otherwise");
    // Through the command line, under another reward kind.
    let res = uav_marl(
        &[&["train", "--config", cfg_s, "--init-from", a_s, "--set", "reward.kind=coverage", "--out", b_s][..], &quick]
            .concat(),
    );
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let from: serde_json::Value = serde_json::from_slice(&std::fs::read(b.join("init_from.json")).unwrap()).unwrap();
    assert_eq!(from["run"], a_s);
    assert!(from["episodes"].as_u64().unwrap() >= 100, "{from}");
    assert!(b.join("eval.json").is_file());
    // Refused: networks of another shape (naming the key and both values), the source as the
    // output folder, a batch of seeds, a folder without a run.
    let c = dir.path().join("c");
    let c_s = c.to_str().unwrap();
    let refusals: [(&[&str], &str); 4] = [
        (&["--init-from", a_s, "--set", "scenario.obstacles=0", "--out", c_s], "scenario.obstacles = 0 (1)"),
        (&["--init-from", a_s, "--out", a_s], "is the output folder"),
        (&["--init-from", a_s, "--seeds", "0..2", "--out", c_s], "cannot be used with"),
        (&["--init-from", dir.path().to_str().unwrap(), "--out", c_s], "not a run folder"),
    ];
    for (extra, want) in refusals {
        let res = uav_marl(&[&["train", "--config", cfg_s][..], extra, &quick].concat());
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(!res.status.success() && err.contains(want), "{extra:?}: {err}");
    }
    assert!(!c.exists(), "a refused run writes nothing");
    // The width is checked in the section that holds it: MAPPO's in [ppo], QMIX's in [vdn]
    // (the shapes are compared before any checkpoint is read).
    for (algo, key) in
        [(uav_marl::algo::Algorithm::Mappo, "ppo.hidden"), (uav_marl::algo::Algorithm::Qmix, "vdn.hidden")]
    {
        let run = dir.path().join(format!("{}_run", algo.name()));
        std::fs::create_dir_all(&run).unwrap();
        let mut source = cfg.clone();
        source.algorithm = algo;
        std::fs::write(run.join("config.toml"), source.to_toml()).unwrap();
        let mut narrower = source.clone();
        (narrower.ppo.hidden, narrower.vdn.hidden) = (64, 64);
        let err = Resume::init_from(&narrower, &[0], &device, &run).err().expect("refused").to_string();
        assert!(err.contains(&format!("{key} = 64 (128)")), "{err}");
    }
}

#[test]
fn an_attention_actor_trained_on_two_uavs_acts_in_teams_of_five_and_ten() {
    use uav_marl::checkpoint::{Resume, load_learner};
    use uav_marl::env::Engine;
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = tiny_config(dir.path());
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let (cfg_s, a_s, b_s) = (cfg_path.to_str().unwrap(), a.to_str().unwrap(), b.to_str().unwrap());
    let quick = ["--episodes", "100", "--eval-episodes", "10", "--render-at", "0", "--backend", "ndarray"];
    let attention = ["--set", "masac.actor=attention"];
    let res = uav_marl(&[&["train", "--config", cfg_s, "--out", a_s][..], &attention, &quick].concat());
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let team = |n: &str, m: &str, k: &str, arena: &str| {
        ["uavs", "tasks", "obstacles"]
            .iter()
            .zip([n, m, k])
            .map(|(key, v)| format!("scenario.{key}={v}"))
            .chain([format!("arena.size_m={arena}")])
            .flat_map(|s| ["--set".to_string(), s])
            .collect::<Vec<String>>()
    };
    for (n, m, k, arena) in [("5", "4", "2", "1000"), ("10", "10", "4", "2000")] {
        let set = team(n, m, k, arena);
        let set: Vec<&str> = set.iter().map(String::as_str).collect();
        let res = uav_marl(&[&["eval", "--checkpoint", a_s, "--episodes", "20", "--json"][..], &set].concat());
        assert!(res.status.success(), "N = {n}: {}", String::from_utf8_lossy(&res.stderr));
        let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
        assert_eq!(v["episodes"], 20, "N = {n}: {v}");
    }
    // Under a config that builds other networks the checkpoint is refused by the key that
    // differs, not as missing tensors: the tiny config's MLP actors, another width.
    let hidden = uav_marl::config::Config::from_file(&cfg_path).unwrap().masac.hidden;
    let narrower = format!("masac.hidden={}", hidden / 2);
    let refusals: [(&[&str], String); 3] = [
        (&["--config", cfg_s], "masac.actor = \"mlp\" (\"attention\")".into()),
        (&["--set", &narrower], format!("masac.hidden = {} ({hidden})", hidden / 2)),
        (&["--set", "sensing.neighbour_state=true"], "sensing.neighbour_state = true (false)".into()),
    ];
    for (extra, want) in refusals {
        let res = uav_marl(&[&["eval", "--checkpoint", a_s, "--episodes", "5"][..], extra].concat());
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(!res.status.success() && err.contains(&want) && err.contains("without --config"), "{extra:?}: {err}");
    }
    // A new run at N = 5 starts from that actor; its critics (sized by the team) start afresh.
    let set = team("5", "4", "2", "1000");
    let set: Vec<&str> = set.iter().map(String::as_str).collect();
    let res = uav_marl(
        &[&["train", "--config", cfg_s, "--init-from", a_s, "--out", b_s][..], &attention, &set, &quick].concat(),
    );
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(String::from_utf8_lossy(&res.stderr).contains("only its attention actor is loaded"));
    let mut five = uav_marl::config::Config::from_file(&cfg_path).unwrap();
    five.masac.actor = uav_marl::algo::mlp_or_attention::NetKind::Attention;
    (five.scenario.uavs, five.scenario.tasks, five.scenario.obstacles, five.arena.size_m) = (5, 4, 2, 1000.0);
    let device = common::cpu();
    let init = Resume::init_from(&five, &[0], &device, &a).unwrap();
    let source = load_learner(&five, &[0], &device, &a.join("checkpoint"), true).unwrap();
    let obs = common::batch(&five, 32, 3, Engine::Fused).observe();
    let acts = |l: &dyn uav_marl::algo::Learner| l.act(obs.clone(), false).try_into_vec_as::<i64>().unwrap();
    assert_eq!(acts(init.learner.as_ref()), acts(source.as_ref()));
    // MLP actors have the team's size: the same start is refused.
    let res = uav_marl(
        &[
            &[
                "train",
                "--config",
                cfg_s,
                "--init-from",
                a_s,
                "--set",
                "masac.actor=mlp",
                "--out",
                &format!("{b_s}_mlp"),
            ][..],
            &quick,
        ]
        .concat(),
    );
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains("masac.actor = \"mlp\" (\"attention\")"), "{err}");
    // Several seeds of the attention actor do not train as one batch.
    let res = uav_marl(
        &[
            &["train", "--config", cfg_s, "--seeds", "0..2", "--out", dir.path().join("c").to_str().unwrap()][..],
            &attention,
            &quick,
        ]
        .concat(),
    );
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains("one seed at a time"), "{err}");
}

/// `masac.task_relations` and `masac.task_claims`: MA-SAC's attention actor trains with the
/// claims, carries them to another team size, and a start without them is refused by the key.
#[test]
fn masacs_attention_actor_takes_the_task_claims_to_another_team() {
    use uav_marl::algo::PolicyNet;
    use uav_marl::algo::attention::TaskRelations;
    use uav_marl::algo::mlp_or_attention::NetKind;
    use uav_marl::checkpoint::Resume;
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = tiny_config(dir.path());
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    let (cfg_s, a_s, b_s, c_s) =
        (cfg_path.to_str().unwrap(), a.to_str().unwrap(), b.to_str().unwrap(), c.to_str().unwrap());
    let quick = ["--episodes", "40", "--eval-episodes", "10", "--render-at", "0", "--backend", "ndarray"];
    let actor = ["--set", "masac.actor=attention"];
    let claims = ["--set", "masac.task_relations=true", "--set", "masac.task_claims=true"];
    let res = uav_marl(&[&["train", "--config", cfg_s, "--out", a_s][..], &actor, &claims, &quick].concat());
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let three = ["--set", "scenario.uavs=3", "--set", "scenario.tasks=3"];
    let res = uav_marl(
        &[&["train", "--config", cfg_s, "--init-from", a_s, "--out", b_s][..], &actor, &claims, &three, &quick]
            .concat(),
    );
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success() && err.contains("only its attention actor is loaded"), "{err}");
    let mut cfg = uav_marl::config::Config::from_file(&cfg_path).unwrap();
    (cfg.masac.actor, cfg.masac.task_relations, cfg.masac.task_claims) = (NetKind::Attention, true, true);
    (cfg.scenario.uavs, cfg.scenario.tasks) = (3, 3);
    let init = Resume::init_from(&cfg, &[0], &common::cpu(), &a).unwrap();
    let net = init.learner.policy_net();
    assert!(matches!(net, PolicyNet::Attention(net, _) if net.task_relations() == TaskRelations::Claims));
    let refusals: [(&[&str], &str); 3] = [
        // The source's actor has the claims: a start without them is refused, naming the key.
        (&["--init-from", a_s, "--set", "masac.actor=attention", "--out", c_s], "masac.task_claims = false (true)"),
        (
            &["--set", "masac.task_claims=true", "--set", "masac.actor=attention", "--out", c_s],
            "needs masac.task_relations = true",
        ),
        // The relations are the attention actor's.
        (
            &["--set", "masac.task_relations=true", "--out", c_s],
            "it needs algorithm = \"masac\" with masac.actor = \"attention\"",
        ),
    ];
    for (extra, want) in refusals {
        let res = uav_marl(&[&["train", "--config", cfg_s][..], extra, &quick].concat());
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(!res.status.success() && err.contains(want), "{extra:?}: {err}");
    }
}

#[test]
fn attention_critics_come_along_to_another_team_size() {
    use uav_marl::algo::mlp_or_attention::NetKind;
    use uav_marl::checkpoint::Resume;
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = tiny_config(dir.path());
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let (cfg_s, a_s, b_s) = (cfg_path.to_str().unwrap(), a.to_str().unwrap(), b.to_str().unwrap());
    let quick = ["--episodes", "40", "--eval-episodes", "10", "--render-at", "0", "--backend", "ndarray"];
    let nets = ["--set", "masac.actor=attention", "--set", "masac.critic=attention"];
    let res = uav_marl(&[&["train", "--config", cfg_s, "--out", a_s][..], &nets, &quick].concat());
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    // A run of 3 UAVs, 3 tasks starts from both networks of the 2-UAV run.
    let three = ["--set", "scenario.uavs=3", "--set", "scenario.tasks=3"];
    let res = uav_marl(
        &[&["train", "--config", cfg_s, "--init-from", a_s, "--out", b_s][..], &nets, &three, &quick].concat(),
    );
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success() && err.contains("its attention actor and critics are loaded"), "{err}");
    let mut cfg = uav_marl::config::Config::from_file(&cfg_path).unwrap();
    (cfg.masac.actor, cfg.masac.critic) = (NetKind::Attention, NetKind::Attention);
    (cfg.scenario.uavs, cfg.scenario.tasks) = (3, 3);
    let init = Resume::init_from(&cfg, &[0], &common::cpu(), &a).unwrap();
    let saved = dir.path().join("saved");
    std::fs::create_dir(&saved).unwrap();
    init.learner.save(&saved).unwrap();
    for part in ["actor.bpk", "critic.bpk", "target_critic.bpk"] {
        let (got, source) =
            (std::fs::read(saved.join(part)).unwrap(), std::fs::read(a.join("checkpoint").join(part)).unwrap());
        assert!(got == source, "{part}: the 3-UAV learner holds the 2-UAV run's weights");
    }
    // The critics' kind must match the source's.
    let res = uav_marl(
        &[
            &[
                "train",
                "--config",
                cfg_s,
                "--init-from",
                a_s,
                "--set",
                "masac.actor=attention",
                "--out",
                &format!("{b_s}_attention"),
            ][..],
            &quick,
        ]
        .concat(),
    );
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains("masac.critic = \"mlp\" (\"attention\")"), "{err}");
    // Attention critics (beside MLP actors) train one seed at a time.
    let c = dir.path().join("c");
    let res = uav_marl(
        &[
            &[
                "train",
                "--config",
                cfg_s,
                "--seeds",
                "0..2",
                "--set",
                "masac.critic=attention",
                "--out",
                c.to_str().unwrap(),
            ][..],
            &quick,
        ]
        .concat(),
    );
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains("MA-SAC with the attention critics"), "{err}");
}

#[test]
fn a_curriculum_trains_the_smaller_team_first_and_goes_on_from_its_actor() {
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = tiny_config(dir.path());
    let out = dir.path().join("cur");
    let (cfg_s, out_s) = (cfg_path.to_str().unwrap(), out.to_str().unwrap());
    let quick = ["--episodes", "60", "--eval-episodes", "10", "--render-at", "0", "--backend", "ndarray"];
    let set = [
        "masac.actor=attention",
        "curriculum.uavs=[1]",
        "curriculum.advance_at=0.05",
        "curriculum.stage_episodes=400",
        "train.log_every_episodes=32",
    ];
    let set: Vec<&str> = set.iter().flat_map(|s| ["--set", *s]).collect();
    let res = uav_marl(&[&["train", "--config", cfg_s, "--out", out_s][..], &set, &quick].concat());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "{err}");
    assert!(err.contains("curriculum stage 1/2: 1 UAVs, 1 tasks, 1 obstacles") && err.contains("stage 2/2"), "{err}");
    assert!(err.contains("reaches train.stop_at_completion = 0.05"), "{err}");
    // Stage 1: the smoke scene's 2 UAVs, 2 tasks, 1 obstacle at 1 UAV: 1 task, round(0.5) = 1
    // obstacle, in 500 sqrt(3/5) = 387.3 m; it ends at the first row that reaches 0.05.
    let stage = out.join("stage1_n1");
    let stage_cfg = uav_marl::config::Config::from_file(&stage.join("config.toml")).unwrap();
    assert_eq!((stage_cfg.scenario.uavs, stage_cfg.scenario.tasks, stage_cfg.scenario.obstacles), (1, 1, 1));
    assert!((stage_cfg.arena.size_m - 387.30).abs() < 0.01, "{}", stage_cfg.arena.size_m);
    let rows = uav_marl::log::metrics::read_csv(&stage.join("metrics.csv")).unwrap();
    let last = rows.last().unwrap();
    assert!(last.completion_rate >= 0.05 && last.episodes < 400, "{last:?}");
    assert!(rows[..rows.len() - 1].iter().all(|r| r.completion_rate < 0.05), "it ends at the first such row");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("curriculum.json")).unwrap()).unwrap();
    assert_eq!(record[0]["ended_by"], "curriculum.advance_at", "{record}");
    assert_eq!(record[0]["episodes"], last.episodes, "{record}");
    // The scenario itself starts from the stage's actor and trains its own episodes.
    let from: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("init_from.json")).unwrap()).unwrap();
    assert!(from["run"].as_str().unwrap().ends_with("stage1_n1"), "{from}");
    assert!(err.contains("only its attention actor is loaded"), "{err}");
    assert!(out.join("eval.json").is_file());
    let final_rows = uav_marl::log::metrics::read_csv(&out.join("metrics.csv")).unwrap();
    assert!(final_rows.last().unwrap().episodes >= 60);
    // A finished curriculum resumes to nothing new; a fresh start into its folder is refused;
    // so are several seeds and the MLP actor.
    let before = std::fs::read_to_string(stage.join("metrics.csv")).unwrap();
    let res = uav_marl(&[
        "train",
        "--resume",
        out_s,
        "--episodes",
        "60",
        "--eval-episodes",
        "10",
        "--render-at",
        "0",
        "--backend",
        "ndarray",
    ]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert_eq!(std::fs::read_to_string(stage.join("metrics.csv")).unwrap(), before);
    let (b, c) = (dir.path().join("b"), dir.path().join("c"));
    let refusals: [(&[&str], &str); 6] = [
        (&["--out", out_s], "holds a finished run"),
        // The ppo.* relations are PPO's (MA-SAC's attention actor has its own masac.* keys).
        (&["--set", "ppo.task_relations=true", "--out", c.to_str().unwrap()], "ppo.task_relations"),
        // The claims add to the relations.
        (&["--set", "ppo.task_claims=true", "--out", c.to_str().unwrap()], "needs ppo.task_relations = true"),
        (&["--seeds", "0,1", "--out", b.to_str().unwrap()], "one seed"),
        (&["--set", "masac.actor=mlp", "--out", c.to_str().unwrap()], "curriculum.uavs"),
        // MAPPO's MLP actor (ppo.actor's default): checked against --algo.
        (&["--algo", "mappo", "--out", c.to_str().unwrap()], "ppo.actor = \"attention\""),
    ];
    for (extra, want) in refusals {
        let res = uav_marl(&[&["train", "--config", cfg_s][..], &set, extra, &quick].concat());
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(!res.status.success() && err.contains(want), "{extra:?}: {err}");
    }
}

/// `train.stop_test_episodes`: the stop judges the greedy completion on the held-out test
/// episodes at every row, the rate printed there being what `eval` gives the stopped checkpoint.
#[test]
fn a_training_stops_on_its_test_completion() {
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = tiny_config(dir.path());
    let out = dir.path().join("run");
    let (cfg_s, out_s) = (cfg_path.to_str().unwrap(), out.to_str().unwrap());
    // At 0.2 the training completion (sampled actions) reaches the rate at rows whose test
    // completion does not: a stop on the wrong one ends at a row printed below 0.2.
    let set = ["train.stop_at_completion=0.2", "train.stop_test_episodes=20", "train.log_every_episodes=32"];
    let set: Vec<&str> = set.iter().flat_map(|s| ["--set", *s]).collect();
    let quick = ["--episodes", "600", "--eval-episodes", "10", "--render-at", "0", "--backend", "ndarray"];
    let res = uav_marl(&[&["train", "--config", cfg_s, "--out", out_s][..], &set, &quick].concat());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "{err}");
    let judged: Vec<f64> = err
        .lines()
        .filter_map(|l| l.split_once("greedy completion on 20 held-out test episodes "))
        .map(|(_, rest)| rest.split_whitespace().next().unwrap().parse().unwrap())
        .collect();
    let rows = uav_marl::log::metrics::read_csv(&out.join("metrics.csv")).unwrap();
    // Every row's rate is printed, then the stop's once more.
    assert_eq!(judged.len(), rows.len() + 1, "{err}");
    let (last, before) = judged.split_last().unwrap();
    let (stop_row, earlier) = before.split_last().unwrap();
    assert!(*last >= 0.2 && stop_row == last && earlier.iter().all(|&r| r < 0.2), "{judged:?}");
    assert!(!earlier.is_empty(), "the first row did not already stop it: {judged:?}");
    assert!(err.contains("reaches train.stop_at_completion = 0.2; the training ends"), "{err}");
    assert!(rows.last().unwrap().episodes < 600, "it stopped early");
    let res = uav_marl(&["eval", "--checkpoint", out_s, "--episodes", "20", "--json", "--backend", "ndarray"]);
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    let scored = v["completion_rate"].as_f64().unwrap();
    assert!((scored - last).abs() < 5e-4, "eval gives the stopped policy {scored}, the stop judged {last}");
}

#[test]
fn curves_draws_run_folders_side_by_side_and_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let header = "episodes,row_episodes,mean_return,r_f,r_l,r_c,energy_j,completion_rate,crash_rate,alpha,critic_loss,actor_loss,entropy,updates,seconds,epsilon,q_mean,env_steps";
    let write = |name: &str, rows: &[(u64, f64, f64, f64, f64)]| {
        let run = dir.path().join(name);
        std::fs::create_dir_all(&run).unwrap();
        let mut text = format!("{header}\n");
        for (episodes, ret, completion, seconds, steps) in rows {
            text += &format!("{episodes},100,{ret},0,0,0,0,{completion},0,NaN,1,1,1,1,{seconds},NaN,NaN,{steps}\n");
        }
        std::fs::write(run.join("metrics.csv"), text).unwrap();
        run.display().to_string()
    };
    // Seed b was resumed after its second row: its log's seconds restart there, 30 + 10 s in all.
    let a =
        write("a", &[(100, 10.0, 0.2, 10.0, 2000.0), (200, 20.0, 0.4, 20.0, 4000.0), (300, 30.0, 0.6, 30.0, 6000.0)]);
    let b =
        write("b", &[(100, 12.0, 0.3, 10.0, 2000.0), (200, 22.0, 0.5, 30.0, 4000.0), (300, 34.0, 0.8, 10.0, 6000.0)]);
    let c = write("c", &[(500, -5.0, 0.1, 7.0, 9000.0)]);
    let png = dir.path().join("figs/curves.png");
    let out = uav_marl(&[
        "curves",
        "--metric",
        "completion",
        "--run",
        &format!("two seeds={a},{b}"),
        "--run",
        &format!("one={c}/metrics.csv"),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let row = |label: &str| -> Vec<String> {
        let line = text.lines().find(|l| l.starts_with(label)).unwrap_or_else(|| panic!("{text}"));
        line[label.len()..].split_whitespace().map(str::to_string).collect()
    };
    // seeds, episodes, env steps, seconds (30 and 30 + 10), mean return, completion.
    assert_eq!(row("two seeds"), ["2", "300", "6000", "35", "32.0", "0.700"], "{text}");
    assert_eq!(row("one"), ["1", "500", "9000", "7", "-5.0", "0.100"], "{text}");
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (900, 1560), "three panels: against episodes, steps and time");
    for (args, says) in [
        (vec!["curves", "--run", "no label"], "expected LABEL=DIR"),
        (vec!["curves", "--run", "=x"], "label before '=' is empty"),
        (vec!["curves", "--run", "x="], "no run folder"),
        (vec!["curves", "--run", "x=/no/such/run"], "not a run folder"),
    ] {
        let res = uav_marl(&args);
        assert!(!res.status.success());
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
    // A log whose one row comes before any episode ended (a time budget that ended the run
    // first): no finite value to plot, and the figure is still drawn (it used to hang).
    let early = dir.path().join("early");
    std::fs::create_dir_all(&early).unwrap();
    std::fs::write(
        early.join("metrics.csv"),
        format!("{header}\n0,0,NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,1,1,1,7,191.8,NaN,NaN,7168\n"),
    )
    .unwrap();
    let res = uav_marl(&["curves", "--run", &format!("early={}", early.display()), "--out", png.to_str().unwrap()]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let empty = write("empty", &[]);
    let res = uav_marl(&["curves", "--run", &format!("e={empty}"), "--out", png.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&res.stderr).contains("no logged rows"), "{res:?}");
}

#[test]
fn an_imitation_hands_over_through_the_anchor_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(dir.path());
    let out = dir.path().join("run");
    let (cfg, out_s) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    let args = [
        "train",
        "--config",
        cfg,
        "--episodes",
        "300",
        "--out",
        out_s,
        "--eval-episodes",
        "10",
        "--set",
        "train.imitation_episodes=100",
        "--set",
        "train.imitation_anchor_episodes=100",
    ];
    let res = uav_marl(&args);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "{stderr}");
    let switch =
        stderr.find("imitation of the oracle ends; MA-SAC goes on, pulled toward the oracle's labels for 100 more");
    let release = stderr.find("the pull toward the oracle ends; MA-SAC goes on alone");
    assert!(switch.is_some() && release.is_some() && switch < release, "{stderr}");
    let log = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(log.lines().count(), 4, "a header and three rows: {log}");
    // Without imitation the anchor has nothing to keep.
    let other = dir.path().join("other");
    let refused =
        ["train", "--config", cfg, "--out", other.to_str().unwrap(), "--set", "train.imitation_anchor_episodes=100"];
    let res = uav_marl(&refused);
    assert!(!res.status.success());
    assert!(String::from_utf8_lossy(&res.stderr).contains("it needs train.imitation_episodes > 0"));
    assert!(!other.exists(), "a refused config writes no run folder");
}

#[test]
fn compare_checks_its_settings_against_every_algorithm_it_runs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cmp");
    let out_s = out.to_str().unwrap();
    let sets = ["--set", "ppo.actor=attention", "--set", "curriculum.uavs=[2]"];
    // Valid for MAPPO (the settings pass; `--seeds 0` is then the error), though not for the
    // default config's MA-SAC.
    let res = uav_marl(&[&["compare", "--algos", "mappo", "--seeds", "0", "--out", out_s][..], &sets].concat());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains("--seeds must be at least 1"), "{err}");
    // Not valid for VDN, also in the list: refused, naming it.
    let res = uav_marl(&[&["compare", "--algos", "mappo,vdn", "--seeds", "1", "--out", out_s][..], &sets].concat());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains("for VDN") && err.contains("curriculum.uavs"), "{err}");
    assert!(!out.exists(), "nothing is written before the settings are checked");
}
