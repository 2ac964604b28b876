//! The command line: `eval --json` prints one JSON object with the documented keys; bad input
//! is a clear error and a failing exit status.

use std::process::Command;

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
