//! ndarray and wgpu give the same trajectories within float tolerance (runs where a wgpu
//! adapter exists: a GPU, or Mesa's lavapipe on the CPU, which `.ci/run` installs).
#![cfg(feature = "wgpu")]

mod common;

use burn::tensor::{Device, DeviceKind};
use common::*;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine, RewardKind};
use uav_marl::rng::SplitMix64;

#[test]
fn wgpu_tensor_engine_matches_ndarray() {
    let _turn = wgpu_turn();
    for kind in [RewardKind::Nearest, RewardKind::Coverage, RewardKind::Assignment] {
        let mut cfg = Config::paper();
        cfg.reward.kind = kind;
        tensor_engine_matches_ndarray(&cfg, &format!("{kind:?}"));
    }
}

/// Steps `cfg` with the tensor engine on wgpu and both engines on ndarray, with random actions.
fn tensor_engine_matches_ndarray(cfg: &Config, what: &str) {
    let (e, n, steps) = (8, cfg.scenario.uavs, 60);
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    let mut on_gpu = BatchedEnv::new(&cfg.env_params().unwrap(), e, 21, &gpu, Engine::Tensor).unwrap();
    let mut fused = batch(&cfg, e, 21, Engine::Fused);
    let mut reference = batch(&cfg, e, 21, Engine::Tensor);
    let mut rng = SplitMix64::new(99);
    let mut dones = 0.0;
    for t in 0..steps {
        let a = random_actions(&mut rng, &cpu(), e, n);
        let a_gpu = burn::tensor::Tensor::from_data(a.to_data(), &gpu);
        let g = flat(&on_gpu.step(a_gpu));
        let f = flat(&fused.step(a.clone()));
        let r = flat(&reference.step(a));
        assert_close(&g, &r, 1e-4, &format!("{what}: wgpu vs ndarray tensor ops, step {t}"));
        assert_close(&g, &f, 1e-4, &format!("{what}: wgpu vs ndarray fused kernel, step {t}"));
        dones += f[4].iter().sum::<f32>();
    }
    assert!(dones >= 8.0, "{what}: the rollout must cover auto-resets ({dones} episode ends)");
}

#[test]
fn cube_kernel_matches_tensor_reference() {
    let _turn = wgpu_turn();
    // Random actions (and out-of-range values, which coast) over several auto-resets on every
    // shape of `parity_configs`: 120 steps, past the layout bank's refill every 32 steps.
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    for (name, cfg) in parity_configs() {
        let (e, n) = (48, cfg.scenario.uavs);
        let mut cube = BatchedEnv::new(&cfg.env_params().unwrap(), e, 9, &gpu, Engine::Cube).unwrap();
        let mut reference = batch(&cfg, e, 9, Engine::Tensor);
        let mut rng = SplitMix64::new(31);
        let mut dones = 0.0;
        for t in 0..120 {
            let a = random_actions(&mut rng, &cpu(), e, n);
            let a = if t % 10 == 7 { a.clone().mask_fill(a.equal_elem(4), 9) } else { a };
            let g = flat(&cube.step(burn::tensor::Tensor::from_data(a.to_data(), &gpu)));
            let r = flat(&reference.step(a));
            assert_close(&g, &r, 1e-4, &format!("{name}: cube kernel vs tensor ops, step {t}"));
            dones += r[4].iter().sum::<f32>();
        }
        assert!(dones >= e as f32, "{name}: the rollout must cover auto-resets ({dones} episode ends)");
        let (s_cube, s_ref) = (cube.snapshot(), reference.snapshot());
        assert_eq!(s_cube.resets, s_ref.resets, "{name}: reset counters");
        assert_eq!(s_cube.layouts, s_ref.layouts, "{name}: layouts after 120 steps");
        for (i, (u, v)) in s_cube.pos.iter().zip(&s_ref.pos).enumerate() {
            assert!((u - v).abs() <= 1e-3 * u.abs().max(1.0), "{name}: position {i} after 120 steps: {u} vs {v}");
        }
    }
}

#[test]
fn cube_kernel_follows_the_oracle_like_the_reference() {
    let _turn = wgpu_turn();
    // The oracle drives UAVs into tasks, buffers and near each other: binding and penalties are
    // exercised far more than by random actions.
    use uav_marl::oracle::{OraclePolicy, Policy};
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    for (name, cfg) in [("paper", Config::paper()), ("large", large())] {
        let mut cube = BatchedEnv::new(&cfg.env_params().unwrap(), 32, 5, &gpu, Engine::Cube).unwrap();
        let mut reference = batch(&cfg, 32, 5, Engine::Tensor);
        let mut oracle = OraclePolicy;
        let mut obs = reference.observe();
        let mut completed = 0.0;
        for t in 0..100 {
            let a = oracle.act(&reference, &obs);
            let out_g = cube.step(burn::tensor::Tensor::from_data(a.to_data(), &gpu));
            let out_r = reference.step(a);
            let (g, r) = (flat(&out_g), flat(&out_r));
            assert_close(&g, &r, 1e-4, &format!("{name}: oracle step {t}"));
            completed += r[3].chunks(4).map(|c| c[0]).sum::<f32>() / 100.0;
            obs = out_r.obs;
        }
        assert!(completed > 50.0, "{name}: the oracle completed {completed} tasks");
    }
}

#[test]
fn cube_engine_refuses_a_cpu_device() {
    let _turn = wgpu_turn();
    let err = BatchedEnv::new(&Config::paper().env_params().unwrap(), 4, 0, &cpu(), Engine::Cube)
        .err()
        .expect("a CPU device is refused");
    assert!(format!("{err:#}").contains("wgpu devices"), "{err:#}");
}

#[test]
fn cube_engine_refuses_the_other_reward_kinds() {
    let _turn = wgpu_turn();
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    for kind in [RewardKind::Coverage, RewardKind::Assignment] {
        let mut cfg = Config::paper();
        cfg.reward.kind = kind;
        let err =
            BatchedEnv::new(&cfg.env_params().unwrap(), 4, 0, &gpu, Engine::Cube).err().expect("refused").to_string();
        assert!(err.contains("reward.kind") && err.contains("--engine tensor"), "{kind:?}: {err}");
    }
}
