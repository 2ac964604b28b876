//! Determinism, and the fused CPU kernel against the tensor-op reference.

mod common;

use common::*;
use uav_marl::config::Config;
use uav_marl::env::Engine;
use uav_marl::env::kernels::cpu_step::HostStepOut;
use uav_marl::rng::SplitMix64;

fn rollout(cfg: &Config, engine: Engine, e: usize, seed: u64, steps: usize) -> Vec<Vec<Vec<f32>>> {
    let mut env = batch(cfg, e, seed, engine);
    let n = cfg.scenario.uavs;
    let mut rng = SplitMix64::new(seed);
    (0..steps).map(|_| flat(&env.step(random_actions(&mut rng, &cpu(), e, n)))).collect()
}

#[test]
fn same_seed_gives_identical_numbers() {
    let cfg = Config::paper();
    for engine in [Engine::Fused, Engine::Tensor] {
        let a = rollout(&cfg, engine, 16, 3, 80);
        let b = rollout(&cfg, engine, 16, 3, 80);
        assert_eq!(a, b, "{engine:?}: same seed, same backend, same numbers");
        let c = rollout(&cfg, engine, 16, 4, 80);
        assert_ne!(a, c, "{engine:?}: another seed gives other layouts");
    }
}

#[test]
fn fused_kernel_matches_tensor_reference() {
    // Random actions over several auto-resets (120 steps, episodes of at most 35) on every
    // shape of `parity_configs`.
    for (name, cfg) in parity_configs() {
        let fused = rollout(&cfg, Engine::Fused, 64, 9, 120);
        let tensor = rollout(&cfg, Engine::Tensor, 64, 9, 120);
        let mut dones = 0.0;
        for (t, (a, b)) in fused.iter().zip(&tensor).enumerate() {
            assert_close(a, b, 1e-4, &format!("{name} step {t}"));
            dones += a[4].iter().sum::<f32>();
        }
        assert!(dones >= 64.0, "{name}: the rollout must cover auto-resets (saw {dones} episode ends)");
    }
}

#[test]
fn reward_kinds_match_tensor_reference() {
    // The team (coverage) and shaping (assignment) forms of R_L, on every shape of
    // `parity_configs`, with random actions over auto-resets; the oracle test below drives
    // completions under each kind as well.
    use uav_marl::env::RewardKind;
    for kind in [RewardKind::Coverage, RewardKind::Assignment] {
        for (name, mut cfg) in parity_configs() {
            cfg.reward.kind = kind;
            let fused = rollout(&cfg, Engine::Fused, 32, 9, 80);
            let tensor = rollout(&cfg, Engine::Tensor, 32, 9, 80);
            for (t, (a, b)) in fused.iter().zip(&tensor).enumerate() {
                assert_close(a, b, 1e-4, &format!("{kind:?} {name} step {t}"));
            }
            if cfg.scenario.uavs > 1 {
                // (One UAV covering one task is paid as eq. 8 pays it.)
                cfg.reward.kind = RewardKind::Nearest;
                let eq8 = rollout(&cfg, Engine::Fused, 32, 9, 1);
                assert_ne!(fused[0][3], eq8[0][3], "{kind:?} {name}: the kind changes the reward terms");
            }
        }
    }
}

#[test]
fn oracle_actions_agree_across_engines() {
    // The oracle drives UAVs into tasks, buffers and near each other: binding and penalties
    // are exercised far more than by random actions. Under every reward kind (a coverage
    // completion's R_F is shared, so the team's R_F still counts completions).
    use uav_marl::env::RewardKind;
    use uav_marl::oracle::{OraclePolicy, Policy};
    let kinds = [RewardKind::Nearest, RewardKind::Coverage, RewardKind::Assignment];
    for (name, mut cfg) in [("paper", Config::paper()), ("large", large())].into_iter().flat_map(|(name, cfg)| {
        kinds.into_iter().map(move |kind| {
            let mut cfg = cfg.clone();
            cfg.reward.kind = kind;
            (format!("{name} {kind:?}"), cfg)
        })
    }) {
        cfg.train.envs = 32;
        let mut fused = batch(&cfg, 32, 5, Engine::Fused);
        let mut tensor = batch(&cfg, 32, 5, Engine::Tensor);
        let mut oracle = OraclePolicy;
        let mut obs = fused.observe();
        let mut completed = 0.0;
        for t in 0..100 {
            let a = oracle.act(&fused, &obs);
            let out_f = fused.step(a.clone());
            let out_t = tensor.step(a);
            let (x, y) = (flat(&out_f), flat(&out_t));
            assert_close(&x, &y, 1e-4, &format!("{name}: oracle step {t}"));
            completed += x[3].chunks(4).map(|c| c[0]).sum::<f32>() / 100.0;
            obs = out_f.obs;
        }
        assert!(completed > 50.0, "{name}: the oracle completed {completed} tasks");
    }
}

#[cfg(feature = "flex")]
#[test]
fn flex_backend_matches_ndarray() {
    // Both engines on flex against the fused kernel on ndarray.
    let cfg = Config::paper();
    let (e, n) = (16, cfg.scenario.uavs);
    let flex = burn::tensor::Device::flex();
    let mut reference = batch(&cfg, e, 13, Engine::Fused);
    let mut on_flex: Vec<_> = [Engine::Fused, Engine::Tensor]
        .into_iter()
        .map(|engine| uav_marl::env::BatchedEnv::new(&cfg.env_params().unwrap(), e, 13, &flex, engine).unwrap())
        .collect();
    let mut rng = SplitMix64::new(17);
    for t in 0..80 {
        let a = random_actions(&mut rng, &cpu(), e, n);
        let want = flat(&reference.step(a.clone()));
        for env in &mut on_flex {
            let got = flat(&env.step(burn::tensor::Tensor::from_data(a.to_data(), &flex)));
            assert_close(&got, &want, 1e-4, &format!("flex {:?} step {t}", env.engine()));
        }
    }
}

#[test]
fn host_steps_match_tensor_steps_and_masked_resets_match_auto_resets() {
    // `step_host` (the Python package's path) against `step` on the same fused batch, and,
    // without auto-reset, `reset_where` on the ended environments against the auto-reset.
    let cfg = Config::paper();
    let (e, n) = (16, cfg.scenario.uavs);
    let mut via_tensors = batch(&cfg, e, 5, Engine::Fused);
    let mut auto = batch(&cfg, e, 5, Engine::Fused);
    let mut manual = batch(&cfg, e, 5, Engine::Fused);
    let (mut out_auto, mut out_manual) = (HostStepOut::default(), HostStepOut::default());
    let mut rng = SplitMix64::new(5);
    let mut ended_total = 0;
    for t in 0..100 {
        let acts: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
        let reference = flat(&via_tensors.step(actions(&cpu(), e, n, &acts)));
        auto.step_host(&acts, true, &mut out_auto).unwrap();
        manual.step_host(&acts, false, &mut out_manual).unwrap();
        let host = vec![
            out_auto.obs.clone(),
            out_auto.next_obs.clone(),
            out_auto.reward.clone(),
            out_auto.terms.clone(),
            out_auto.done.clone(),
            out_auto.terminated.clone(),
            out_auto.episode.clone(),
        ];
        assert_eq!(host, reference, "step {t}: step_host gives what step gives");
        assert_eq!(out_manual.next_obs, out_auto.next_obs, "step {t}");
        let ended: Vec<bool> = out_manual.done.iter().map(|&d| d != 0.0).collect();
        ended_total += ended.iter().filter(|&&x| x).count();
        manual.reset_where(&ended).unwrap();
        assert_eq!(manual.snapshot(), auto.snapshot(), "step {t}: a masked reset is the auto-reset");
    }
    assert!(ended_total >= 32, "the rollout crosses episode ends ({ended_total})");
    let mut out = HostStepOut::default();
    let err = auto.step_host(&vec![5; e * n], true, &mut out).unwrap_err().to_string();
    assert!(err.contains("out of range"), "{err}");
    let err = auto.step_host(&[0; 3], true, &mut out).unwrap_err().to_string();
    assert!(err.contains("[16, 3]"), "{err}");
    assert!(auto.reset_where(&[true; 3]).is_err());
}
