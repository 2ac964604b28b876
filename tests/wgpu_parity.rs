//! ndarray and wgpu give the same trajectories within float tolerance (runs where a wgpu
//! adapter exists: a GPU, or Mesa's lavapipe on the CPU, which `.ci/run` installs).
#![cfg(feature = "wgpu")]

mod common;

use burn::tensor::{Device, DeviceKind};
use common::*;
use uav_marl::config::Config;
use uav_marl::env::layout::SplitMix64;
use uav_marl::env::{BatchedEnv, Engine};

#[test]
fn wgpu_tensor_engine_matches_ndarray() {
    let cfg = Config::paper();
    let (e, n, steps) = (8, cfg.scenario.uavs, 60);
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    let mut on_gpu = BatchedEnv::new(&cfg, e, 21, &gpu, Engine::Tensor).unwrap();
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
        assert_close(&g, &r, 1e-4, &format!("wgpu vs ndarray tensor ops, step {t}"));
        assert_close(&g, &f, 1e-4, &format!("wgpu vs ndarray fused kernel, step {t}"));
        dones += f[4].iter().sum::<f32>();
    }
    assert!(dones >= 8.0, "the rollout must cover auto-resets ({dones} episode ends)");
}
