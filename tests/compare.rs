//! `compare` on a tiny budget writes every file with the right columns, and a rerun reads the
//! finished runs back instead of training again; the interval arithmetic it uses.

mod common;

use std::process::Command;

use common::{check_marl_eval, tiny_config};

use uav_marl::compare::{TABLE_HEADER, train_seconds};
use uav_marl::eval::mean_ci95;
use uav_marl::log::metrics::LogRow;

fn uav_marl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_uav-marl")).args(args).output().expect("binary runs")
}

#[test]
fn confidence_interval_and_training_time_by_hand() {
    // Values 1, 2, 3: mean 2, sample sd 1, t(0.975, 2) = 4.303 -> 4.303 / sqrt(3).
    let (m, h) = mean_ci95(&[1.0, 2.0, 3.0]);
    assert!((m - 2.0).abs() < 1e-12 && (h - 4.303 / 3f64.sqrt()).abs() < 1e-9, "{m} {h}");
    let (m, h) = mean_ci95(&[0.5]);
    assert!(m == 0.5 && h.is_nan());
    let row = |episodes: u64, seconds: f64| {
        LogRow::parse_csv_line(&format!("{episodes},100,0,0,0,0,0,0,0,0,0,0,0,0,{seconds}")).unwrap()
    };
    // A run resumed after 30 s: its clock restarts.
    let rows = [row(100, 10.0), row(200, 30.0), row(300, 5.0), row(400, 12.0)];
    assert!((train_seconds(&rows) - 42.0).abs() < 1e-9);
}

#[test]
fn compare_writes_table_figure_and_marl_eval_json_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(dir.path());
    let out = dir.path().join("cmp");
    let (cfg, out_s) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    let args = [
        "compare",
        "--config",
        cfg,
        "--episodes",
        "200",
        "--seeds",
        "2",
        "--eval-episodes",
        "20",
        "--out",
        out_s,
        "--backend",
        "ndarray",
    ];
    let res = uav_marl(&args);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let md = std::fs::read_to_string(out.join("table3.md")).unwrap();
    for name in ["MA-SAC", "MADDPG", "COMA", "VDN", "MAPPO", "IPPO", "QMIX", "Oracle", "Random"] {
        assert!(md.contains(&format!("| {name} |")), "{name} row missing:\n{md}");
    }
    let csv = std::fs::read_to_string(out.join("table3.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), TABLE_HEADER);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 9);
    let columns = TABLE_HEADER.split(',').count();
    for r in &rows {
        assert_eq!(r.len(), columns, "{r:?}");
        assert_eq!(r[1], "2", "two seeds: {r:?}");
        let completion: f64 = r[2].parse().unwrap();
        assert!((0.0..=1.0).contains(&completion));
    }
    let oracle = rows.iter().find(|r| r[0] == "Oracle").unwrap();
    assert!(oracle[2].parse::<f64>().unwrap() > 0.9, "{oracle:?}");
    let img = image::open(out.join("fig3.png")).unwrap();
    assert_eq!((img.width(), img.height()), (900, 1560), "three panels: against episodes, steps and time");
    // marl-eval reads both files as they are: the trained algorithms with their steps, the
    // references (no training) on their own, at the same step counts.
    let algos = check_marl_eval(&out.join("results.json"));
    assert_eq!(algos, ["COMA", "IPPO", "MA-SAC", "MADDPG", "MAPPO", "QMIX", "VDN"]);
    assert_eq!(check_marl_eval(&out.join("references.json")), ["Oracle", "Random"]);
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let run = &doc["uav_marl"]["uavs2_tasks2_obstacles1"]["VDN"]["run_1"];
    assert_eq!(run["absolute_metrics"]["completion_rate"].as_array().unwrap().len(), 20, "one value per test episode");
    assert!(run["step_0"]["step_count"].as_u64().unwrap() >= 100, "{run}");
    let refs: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("references.json")).unwrap()).unwrap();
    let oracle = &refs["uav_marl"]["uavs2_tasks2_obstacles1"]["Oracle"]["run_1"];
    let first = &doc["uav_marl"]["uavs2_tasks2_obstacles1"]["MA-SAC"]["run_0"];
    assert_eq!(oracle["step_1"]["step_count"], first["step_1"]["step_count"], "the first algorithm's step counts");
    let mean = |v: &serde_json::Value| v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).sum::<f64>() / 20.0;
    let flat = oracle["step_1"]["completion_rate"][0].as_f64().unwrap();
    assert!((flat - mean(&oracle["absolute_metrics"]["completion_rate"])).abs() < 1e-12, "the test mean at every step");
    // A rerun trains nothing and writes the same table, also when the saved config predates a
    // key (here `train.critic_state`, whose default it then has).
    let saved = std::fs::read_to_string(out.join("config.toml")).unwrap();
    let older: String = saved.lines().filter(|l| !l.starts_with("critic_state")).map(|l| format!("{l}\n")).collect();
    assert!(older.len() < saved.len());
    std::fs::write(out.join("config.toml"), older).unwrap();
    let again = uav_marl(&args);
    assert!(again.status.success());
    let log = String::from_utf8_lossy(&again.stderr);
    assert_eq!(log.matches("done, read back").count(), 14, "{log}");
    assert_eq!(std::fs::read_to_string(out.join("table3.csv")).unwrap(), csv);
    // Another config in the same folder is refused.
    let res = uav_marl(&["compare", "--episodes", "200", "--seeds", "2", "--out", out_s]);
    assert!(!res.status.success());
    assert!(String::from_utf8_lossy(&res.stderr).contains("another config"));
}
