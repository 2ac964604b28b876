//! Kernel launches on wgpu are counted from wgpu's API log (`uav-marl train --profile`): an
//! environment step of the tensor engine launches hundreds of kernels, one of the cube engine a
//! few, a step on flex none.
#![cfg(feature = "wgpu")]

mod common;

use burn::tensor::{Device, DeviceKind, Tensor, TensorData};
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::launches;

#[test]
fn launches_are_counted_on_wgpu_and_not_on_flex() {
    assert!(!launches::active() && launches::count() == 0);
    assert!(launches::install(), "no other logger in this test binary");
    let cfg = Config::paper();
    let step_on = |device: &Device, engine| {
        let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), 8, 3, device, engine).unwrap();
        let actions = Tensor::<2, burn::tensor::Int>::from_data(TensorData::new(vec![1i64; 24], [8, 3]), device);
        let _ = env.step(actions.clone()); // the first step compiles the kernels
        device.sync().unwrap();
        let before = launches::count();
        let out = env.step(actions);
        let _ = out.reward.try_into_vec_as::<f32>().unwrap();
        launches::count() - before
    };
    let gpu = step_on(&Device::wgpu(DeviceKind::DefaultDevice), Engine::Tensor);
    assert!(gpu > 100, "a tensor-op step is one launch per op: {gpu}");
    // The kernel, the actions' conversion to floats, and the reset counters' update (a
    // conversion and an add); the outputs are views of one buffer.
    let cube = step_on(&Device::wgpu(DeviceKind::DefaultDevice), Engine::Cube);
    assert!((1..=4).contains(&cube), "a cube step is one kernel and three small ops: {cube}");
    assert_eq!(step_on(&Device::flex(), Engine::Fused), 0, "the CPU backends launch nothing");
    assert_eq!(step_on(&Device::flex(), Engine::Tensor), 0);
}
