//! The baselines' building blocks on hand-made tensors: COMA's counterfactual baseline, VDN's
//! sum, the straight-through Gumbel-softmax, VDN's epsilon schedule, and every algorithm's
//! save -> load round trip.

mod common;

use burn::tensor::{Int, Tensor, TensorData};
use common::*;
use uav_marl::algo::Algorithm;
use uav_marl::algo::coma::{Coma, ComaConfig, counterfactual_advantage};
use uav_marl::algo::nets::gumbel_softmax_st;
use uav_marl::algo::vdn::{Vdn, VdnConfig, q_total};
use uav_marl::checkpoint::{load_learner, new_learner};
use uav_marl::config::Config;

fn close(a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= tol, "{a:?} vs {b:?}");
    }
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
