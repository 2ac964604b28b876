//! The baselines' building blocks on hand-made tensors: COMA's counterfactual baseline, its
//! TD(lambda) targets and target-critic pace, VDN's sum, the straight-through Gumbel-softmax, VDN's epsilon schedule, and every algorithm's
//! save -> load round trip.

mod common;

use burn::tensor::{Int, Tensor, TensorData};
use common::*;
use uav_marl::algo::Algorithm;
use uav_marl::algo::coma::{Coma, ComaConfig, counterfactual_advantage, td_lambda_targets};
use uav_marl::algo::nets::{StackedMlp, gumbel_softmax_st};
use uav_marl::algo::vdn::{Vdn, VdnConfig, q_total};
use uav_marl::checkpoint::{load_learner, new_learner};
use uav_marl::config::Config;
use uav_marl::replay::Batch;

fn close(a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= tol, "{a:?} vs {b:?}");
    }
}

/// The smoke config with COMA, one critic sweep per rollout.
fn smoke_coma() -> Config {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml")).unwrap();
    let mut cfg = Config::from_toml_str(&text, "smoke").unwrap();
    cfg.algorithm = Algorithm::Coma;
    cfg.coma.critic_passes = 1;
    cfg
}

#[test]
fn counterfactual_baseline_is_the_policy_expectation() {
    let dev = cpu();
    // One UAV, two samples.
    let q = Tensor::<3>::from_data(
        TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0, 5.0, 0.0, 0.0, 0.0, 0.0, 10.0], [1, 2, 5]),
        &dev,
    );
    let p = Tensor::<3>::from_data(
        TensorData::new(vec![0.1f32, 0.2, 0.3, 0.2, 0.2, 0.5, 0.0, 0.0, 0.0, 0.5], [1, 2, 5]),
        &dev,
    );
    let taken = Tensor::<3, Int>::from_data(TensorData::new(vec![2i64, 0], [1, 2, 1]), &dev);
    let adv = counterfactual_advantage(q, p, taken).try_into_vec_as::<f32>().unwrap();
    // Sample 0: baseline 0.1 + 0.4 + 0.9 + 0.8 + 1.0 = 3.2, Q(a=2) = 3 -> -0.2.
    // Sample 1: baseline 0.5 * 0 + 0.5 * 10 = 5, Q(a=0) = 0 -> -5.
    close(&adv, &[-0.2, -5.0], 1e-5);
}

#[test]
fn coma_td_lambda_targets_cut_at_episode_ends_and_bootstrap_at_the_rollout_end() {
    let dev = cpu();
    let (gamma, lambda) = (0.9, 0.5);
    // Two UAVs, 3 steps, 4 environments. UAV 0 gets rewards 1, 2, 3 and next-state values 10,
    // 20, 30 in every environment; UAV 1 gets twice those plus the environment's index (so a
    // mixed-up axis shows). Env 0 never ends; env 1 terminates at step 0 (then a new episode);
    // env 2 is truncated at step 1 (done, not terminated); env 3 terminates at the last step.
    let uav0: Vec<f32> = (0..3).flat_map(|t| [t as f32 + 1.0; 4]).collect();
    let uav1: Vec<f32> = uav0.iter().enumerate().map(|(k, r)| 2.0 * r + (k % 4) as f32).collect();
    let reward: Vec<f32> = uav0.iter().chain(&uav1).copied().collect();
    let next_v: Vec<f32> = reward.iter().map(|r| 10.0 * r).collect();
    let flags = |v: [f32; 4]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [4]), &dev);
    let terminated = [flags([0., 1., 0., 0.]), flags([0.; 4]), flags([0., 0., 0., 1.])];
    let done = [flags([0., 1., 0., 0.]), flags([0., 0., 1., 0.]), flags([0., 0., 0., 1.])];
    let t3 = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [2, 3, 4]), &dev);
    let g = td_lambda_targets(t3(reward.clone()), t3(next_v.clone()), &terminated, &done, gamma, lambda);
    // UAV 0, env 0: G2 = 3 + 0.9 * 30 = 30 (the cut bootstraps from V); G1 = 2 + 0.9 (0.5 * 20 +
    // 0.5 * 30) = 24.5; G0 = 1 + 0.9 (0.5 * 10 + 0.5 * 24.5) = 16.525.
    // Env 1: G0 = 1 (terminal: neither V nor the next episode's G1 leaks in); G1, G2 as env 0.
    // Env 2: G1 = 2 + 0.9 * 20 = 20 (truncated: V only, no lambda into the next episode);
    // G0 = 1 + 0.9 (0.5 * 10 + 0.5 * 20) = 14.5.
    // Env 3: G2 = 3; G1 = 2 + 0.9 (0.5 * 20 + 0.5 * 3) = 12.35; G0 = 1 + 0.9 (5 + 6.175) = 11.0575.
    let want0 = [16.525, 1.0, 14.5, 11.0575, 24.5, 24.5, 20.0, 12.35, 30.0, 30.0, 30.0, 3.0];
    // UAV 1, by the same recursion on its own numbers (r, V at step t, env k).
    let (r, v) = (|t: usize, k: usize| reward[12 + 4 * t + k], |t: usize, k: usize| next_v[12 + 4 * t + k]);
    let mut want1 = [0.0f32; 12];
    for k in 0..4 {
        let term = |t: usize| terminated[t].clone().try_into_vec_as::<f32>().unwrap()[k];
        let end = |t: usize| done[t].clone().try_into_vec_as::<f32>().unwrap()[k];
        let mut next = 0.0;
        for t in (0..3).rev() {
            let cont = if t == 2 { 0.0 } else { lambda * (1.0 - end(t)) };
            let g = r(t, k) + gamma * (1.0 - term(t)) * ((1.0 - cont) * v(t, k) + cont * next);
            want1[4 * t + k] = g;
            next = g;
        }
    }
    // By hand, UAV 1 env 0 (rewards 2, 4, 6, values 20, 40, 60): G2 = 6 + 0.9 * 60 = 60, G1 = 4 +
    // 0.9 (0.5 * 40 + 0.5 * 60) = 49, G0 = 2 + 0.9 (0.5 * 20 + 0.5 * 49) = 33.05.
    assert!((want1[0] - 33.05).abs() < 1e-4 && (want1[4] - 49.0).abs() < 1e-4, "{want1:?}");
    let want: Vec<f32> = want0.iter().chain(&want1).copied().collect();
    close(&g.try_into_vec_as::<f32>().unwrap(), &want, 1e-3);
}

#[test]
fn coma_target_critic_is_a_hard_copy_at_its_interval() {
    let dev = cpu();
    let mut cfg = smoke_coma();
    let mut env = batch(&cfg, 8, 2, uav_marl::env::Engine::Fused);
    let obs = env.observe();
    let a = actions(&dev, 8, cfg.scenario.uavs, &vec![3; 8 * cfg.scenario.uavs]);
    let out = env.step(a.clone());
    let step = Batch::transition(obs, a, &out);
    let read = |dir: &std::path::Path, name: &str| std::fs::read(dir.join(format!("{name}.bpk"))).unwrap();
    // Interval 2: the first one-step rollout leaves the target critic alone, the second copies.
    cfg.coma.target_update_interval = 2;
    dev.seed(5);
    let mut learner = new_learner(&cfg, &[0], &dev).unwrap();
    let dir = tempfile::tempdir().unwrap();
    learner.save(dir.path()).unwrap();
    let initial = read(dir.path(), "critic");
    learner.update(&step);
    learner.save(dir.path()).unwrap();
    assert_eq!(read(dir.path(), "target_critic"), initial, "no copy before the interval");
    assert_ne!(read(dir.path(), "critic"), initial, "the critic took a step");
    // The counters travel with the checkpoint: a learner restored after one critic step copies
    // at its second, as the uninterrupted one does.
    let mut back = load_learner(&cfg, &[0], &dev, dir.path(), false).unwrap();
    for l in [&mut learner, &mut back] {
        l.update(&step);
        let after = tempfile::tempdir().unwrap();
        l.save(after.path()).unwrap();
        assert_eq!(read(after.path(), "target_critic"), read(after.path(), "critic"), "a copy at the interval");
        l.update(&step);
        l.save(after.path()).unwrap();
        assert_ne!(read(after.path(), "target_critic"), read(after.path(), "critic"), "one step after a copy");
    }
    // Interval 0: the soft update moves the target a little after every rollout.
    cfg.coma.target_update_interval = 0;
    dev.seed(5);
    let mut soft = new_learner(&cfg, &[0], &dev).unwrap();
    soft.update(&step);
    soft.save(dir.path()).unwrap();
    let (target, critic) = (read(dir.path(), "target_critic"), read(dir.path(), "critic"));
    assert!(target != initial && target != critic, "soft update: between the initial and the new critic");
}

#[test]
fn coma_mask_leaves_uavs_that_no_longer_work_out_of_the_actor_update() {
    let dev = cpu();
    let mut cfg = smoke_coma();
    let n = cfg.scenario.uavs;
    let mut env = batch(&cfg, 8, 3, uav_marl::env::Engine::Fused);
    let obs = env.observe();
    let a = actions(&dev, 8, n, &(0..8 * n as i64).map(|k| k % 5).collect::<Vec<_>>());
    let out = env.step(a.clone());
    // UAV 1 no longer works in any row (its working flag cleared), the others do.
    let [e, _, d] = obs.dims();
    let mut values = obs.try_into_vec_as::<f32>().unwrap();
    for row in 0..e {
        values[(row * n + 1) * d + uav_marl::env::OBS_WORKING] = 0.0;
    }
    let obs = Tensor::<3>::from_data(TensorData::new(values, [e, n, d]), &dev);
    let step = Batch::transition(obs.clone(), a, &out);
    let probe = obs.swap_dims(0, 1);
    // Each UAV's actor logits on the batch, from a saved learner.
    let hidden = cfg.coma.hidden;
    let logits = |dir: &std::path::Path| {
        let actor = StackedMlp::per_agent(n, n, false, d, hidden, 5, &dev);
        let actor = uav_marl::algo::nets::load_module(dir, "actor", actor).unwrap();
        let l = actor.forward(probe.clone());
        (0..n).map(|i| l.clone().narrow(0, i, 1).try_into_vec_as::<f32>().unwrap()).collect::<Vec<_>>()
    };
    let mut changed = |mask: bool| {
        cfg.coma.mask_inactive = mask;
        dev.seed(7);
        let mut learner = new_learner(&cfg, &[0], &dev).unwrap();
        let before = tempfile::tempdir().unwrap();
        learner.save(before.path()).unwrap();
        learner.update(&step);
        let after = tempfile::tempdir().unwrap();
        learner.save(after.path()).unwrap();
        logits(before.path()).into_iter().zip(logits(after.path())).map(|(b, a)| b != a).collect::<Vec<bool>>()
    };
    let masked = changed(true);
    assert!(masked[0] && !masked[1], "masked: only working UAVs' actors move: {masked:?}");
    let plain = changed(false);
    assert!(plain[0] && plain[1], "unmasked: every actor moves: {plain:?}");
}

#[test]
fn vdn_team_value_is_the_sum_of_chosen_values() {
    let dev = cpu();
    // Two UAVs, one sample: UAV 0 takes action 1 (value 2), UAV 1 takes action 4 (value -7).
    let q = Tensor::<3>::from_data(
        TensorData::new(vec![0.0f32, 2.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, -7.0], [2, 1, 5]),
        &dev,
    );
    let a = Tensor::<3, Int>::from_data(TensorData::new(vec![1i64, 4], [2, 1, 1]), &dev);
    close(&q_total(q, a).try_into_vec_as::<f32>().unwrap(), &[-5.0], 1e-6);
    let cfg = VdnConfig::default();
    assert_eq!(Vdn::epsilon_at(&cfg, 0), 1.0);
    assert!((Vdn::epsilon_at(&cfg, cfg.epsilon_decay_transitions / 2) - 0.525).abs() < 1e-6);
    assert!((Vdn::epsilon_at(&cfg, 10 * cfg.epsilon_decay_transitions) - 0.05).abs() < 1e-6);
}

#[test]
fn coma_exploration_floor_follows_its_schedule() {
    let cfg = ComaConfig::default();
    assert_eq!(Coma::epsilon_at(&cfg, 0), cfg.epsilon_start);
    let half = Coma::epsilon_at(&cfg, cfg.epsilon_anneal_transitions / 2);
    assert!((half - (cfg.epsilon_start + cfg.epsilon_end) / 2.0).abs() < 1e-6, "{half}");
    assert!((Coma::epsilon_at(&cfg, 10 * cfg.epsilon_anneal_transitions) - cfg.epsilon_end).abs() < 1e-6);
}

#[test]
fn straight_through_gumbel_is_one_hot_forward_and_soft_backward() {
    let dev = cpu().autodiff();
    let values: Vec<f32> = (0..40).map(|k| ((k * 7) % 11) as f32 * 0.3 - 1.5).collect();
    let logits = Tensor::<3>::from_data(TensorData::new(values, [2, 4, 5]), &dev).require_grad();
    let noise = || uav_marl::rng::SeedStreams::new(&[3], uav_marl::rng::Purpose::Learner).uniform([2, 4, 5], &dev);
    let y = gumbel_softmax_st(logits.clone(), noise(), 1.0);
    let fwd = y.clone().without_autodiff().try_into_vec_as::<f32>().unwrap();
    for row in fwd.chunks(5) {
        assert_eq!(row.iter().filter(|&&v| (v - 1.0).abs() < 1e-6).count(), 1, "one-hot row: {row:?}");
        assert_eq!(row.iter().filter(|&&v| v.abs() < 1e-6).count(), 4, "one-hot row: {row:?}");
    }
    // A loss that weighs the actions differently gets a non-zero gradient (a hard argmax would
    // give none), and each row's gradient sums to zero as a softmax Jacobian's does.
    let w = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, -2.0, 0.5, 3.0, 0.0], [1, 1, 5]), &dev);
    let grads = (y * w.expand([2, 4, 5])).sum().backward();
    let g = logits.grad(&grads).expect("logits get a gradient").try_into_vec_as::<f32>().unwrap();
    assert!(g.iter().any(|v| v.abs() > 1e-4), "{g:?}");
    for row in g.chunks(5) {
        assert!(row.iter().sum::<f32>().abs() < 1e-5, "{row:?}");
    }
    // Equal weights: the soft part sums to one whatever the logits, so the gradient vanishes.
    let y = gumbel_softmax_st(logits.clone(), noise(), 1.0);
    let grads = y.sum().backward();
    let g = logits.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap();
    assert!(g.iter().all(|v| v.abs() < 1e-5), "{g:?}");
}

#[test]
fn every_algorithm_saves_and_loads_its_policy() {
    let dev = cpu();
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml")).unwrap();
    let mut cfg = Config::from_toml_str(&text, "smoke").unwrap();
    let env = batch(&cfg, 6, 1, uav_marl::env::Engine::Fused);
    let obs = env.observe();
    for algo in Algorithm::ALL {
        cfg.algorithm = algo;
        dev.seed(5);
        let learner = new_learner(&cfg, &[0], &dev).unwrap();
        assert_eq!(learner.algorithm(), algo);
        let dir = tempfile::tempdir().unwrap();
        learner.save(dir.path()).unwrap();
        for policy_only in [true, false] {
            dev.seed(99); // a different initialization: loading must overwrite it
            let back = load_learner(&cfg, &[0], &dev, dir.path(), policy_only).unwrap();
            let a = learner.act(obs.clone(), false).try_into_vec_as::<i64>().unwrap();
            let b = back.act(obs.clone(), false).try_into_vec_as::<i64>().unwrap();
            assert_eq!(a, b, "{algo:?} greedy actions after load (policy only: {policy_only})");
        }
        let err = format!("{:#}", load_learner(&cfg, &[0], &dev, &dir.path().join("missing"), false).err().unwrap());
        assert!(err.contains("is missing"), "{algo:?}: {err}");
    }
}
