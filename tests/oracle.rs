//! Feasibility: the oracle completes every task in at least 99% of sampled default layouts
//! within 35 steps; the random policy completes far fewer; likewise on the large team
//! (`configs/large.toml`).

mod common;

use common::*;
use uav_marl::config::Config;
use uav_marl::env::Engine;
use uav_marl::eval::{evaluate, test_seed};
use uav_marl::oracle::{OraclePolicy, RandomPolicy};

#[test]
fn oracle_solves_99_percent_of_default_layouts() {
    let cfg = Config::paper();
    let mut env = batch(&cfg, 250, test_seed(0), Engine::Fused);
    let run = evaluate(&mut env, &mut OraclePolicy, 1000, false).unwrap();
    let m = run.metrics;
    assert_eq!(m.episodes, 1000);
    assert!(m.all_done_rate >= 0.99, "oracle solved only {:.3} of layouts: {m:?}", m.all_done_rate);
    assert!(m.completion_rate >= 0.99, "{m:?}");
    assert!(m.mean_steps <= 35.0);
}

#[test]
fn random_policy_completes_far_fewer() {
    let cfg = Config::paper();
    let device = cpu();
    device.seed(1);
    let mut env = batch(&cfg, 250, test_seed(0), Engine::Fused);
    let run = evaluate(&mut env, &mut RandomPolicy, 1000, false).unwrap();
    let m = run.metrics;
    assert!(m.completion_rate < 0.5, "random completion {:.3} is not far below the oracle", m.completion_rate);
    assert!(m.all_done_rate < 0.1, "{m:?}");
}

#[test]
fn the_large_team_loads_and_the_oracle_solves_it() {
    let cfg = large();
    assert_eq!((cfg.scenario.uavs, cfg.scenario.tasks, cfg.scenario.obstacles), (10, 10, 4));
    let mut env = batch(&cfg, 100, test_seed(0), Engine::Fused);
    let oracle = evaluate(&mut env, &mut OraclePolicy, 500, false).unwrap().metrics;
    assert!(oracle.completion_rate >= 0.99 && oracle.mean_steps < 35.0, "{oracle:?}");
    let device = cpu();
    device.seed(1);
    let mut env = batch(&cfg, 100, test_seed(0), Engine::Fused);
    let random = evaluate(&mut env, &mut RandomPolicy, 500, false).unwrap().metrics;
    assert!(random.completion_rate < 0.2, "{random:?}");
}
