//! Feasibility: the oracle completes every task in at least 99% of sampled default layouts
//! within 35 steps; the random policy completes far fewer; likewise on the large team
//! (`configs/large.toml`). The local oracle plans on each UAV's own view: by hand, and against
//! the oracle where every UAV senses the whole arena.

mod common;

use common::*;
use uav_marl::config::Config;
use uav_marl::env::Engine;
use uav_marl::eval::{evaluate, test_seed};
use uav_marl::oracle::{LocalOraclePolicy, OraclePolicy, Policy, RandomPolicy, local_oracle_actions, oracle_actions};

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

#[test]
fn the_local_oracle_assigns_only_the_uavs_it_senses() {
    // UAV 0 is nearer task 0 than UAV 1 is, and UAV 1 nearer task 0 than task 1; 400 m apart,
    // they do not sense each other at the paper's 200 m. The obstacle is out of the way.
    let cfg = hand_config(2, 2);
    let env = batch(&cfg, 1, 0, Engine::Fused);
    let s = hand_state(
        &env,
        &[[100.0, 500.0, 0.0, 0.0], [500.0, 500.0, 0.0, 0.0]],
        &[[280.0, 500.0], [900.0, 500.0]],
        [600.0, 900.0, 60.0],
    );
    let (left, right) = (2, 3);
    // The oracle splits them (180 + 400 m against 800 + 220 m): both fly right.
    assert_eq!(oracle_actions(&cfg.env_params().unwrap(), &s), [right, right]);
    // Alone in its view, UAV 1 takes its own nearest task, task 0, to its left.
    assert_eq!(local_oracle_actions(&cfg.env_params().unwrap(), &s), [right, left]);
    // Within sensing range of each other they split as the oracle does.
    let mut near = cfg.clone();
    near.sensing.radius_m = 500.0;
    assert_eq!(local_oracle_actions(&near.env_params().unwrap(), &s), [right, right]);
}

#[test]
fn the_local_oracle_is_the_oracle_when_every_uav_senses_the_whole_arena() {
    let mut cfg = large();
    cfg.sensing.radius_m = 1.0e5;
    let mut env = batch(&cfg, 16, test_seed(0), Engine::Fused);
    let mut obs = env.reset();
    for _ in 0..cfg.scenario.max_steps {
        let global = OraclePolicy.act(&env, &obs);
        let local = LocalOraclePolicy.act(&env, &obs);
        assert_eq!(global.to_data(), local.to_data());
        obs = env.step(global).obs;
    }
}

#[test]
fn the_local_oracle_completes_less_than_the_oracle_on_the_large_team() {
    let cfg = large();
    let run = |policy: &mut dyn Policy| {
        let mut env = batch(&cfg, 100, test_seed(0), Engine::Fused);
        evaluate(&mut env, policy, 300, false).unwrap().metrics
    };
    let (oracle, local) = (run(&mut OraclePolicy), run(&mut LocalOraclePolicy));
    // 0.996 and 0.903 on 500 test episodes (docs/large-teams.md).
    assert!(
        local.completion_rate > 0.85 && local.completion_rate < oracle.completion_rate - 0.05,
        "{local:?} vs {oracle:?}"
    );
}
