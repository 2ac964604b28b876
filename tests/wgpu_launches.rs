//! Kernel launches on wgpu are counted from wgpu's API log (`uav-marl train --profile`): an
//! environment step of the tensor engine launches hundreds of kernels, one of the cube engine a
//! few, a step on flex none; a fused MA-SAC update with its replay sampling at most 60.
#![cfg(feature = "wgpu")]

mod common;

use common::wgpu_turn;

/// Held by each test while it counts: the count is global to the process.
static COUNTING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Counts launches from here on (the logger is installed once per process).
fn counting() -> std::sync::MutexGuard<'static, ()> {
    let guard = COUNTING.lock().unwrap_or_else(|e| e.into_inner());
    assert!(launches::install() || launches::active(), "no other logger in this test binary");
    guard
}

use burn::tensor::{Device, DeviceKind, Tensor, TensorData};
#[cfg(fused_kernels)]
use common::updates::{learner, replay};
#[cfg(fused_kernels)]
use uav_marl::algo::critic_state::{CriticState, StateView};
#[cfg(fused_kernels)]
use uav_marl::algo::masac::MasacConfig;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::launches;

#[test]
fn launches_are_counted_on_wgpu_and_not_on_flex() {
    let _turn = wgpu_turn();
    let _counting = counting();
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

/// The launches of one fused update, replay sampling included, counted from wgpu's log: at
/// most 60, one seed and eight batched, per-UAV and shared networks.
#[test]
#[cfg(fused_kernels)]
fn a_fused_update_takes_at_most_60_launches() {
    let _turn = wgpu_turn();
    let _counting = counting();
    let p = Config::paper().env_params().unwrap();
    let view = StateView::new(CriticState::Observations, &p);
    let dev = Device::wgpu(DeviceKind::DefaultDevice);
    for (share, seeds) in [(false, 1), (true, 1), (false, 8)] {
        let buffer = replay(&dev, seeds);
        let probe = buffer.sample(128).obs;
        let mut m = learner(&MasacConfig::default(), view, share, seeds, &probe);
        let mut count = || {
            dev.sync().unwrap();
            let before = launches::count();
            let stats = m.update(&buffer.sample(128));
            let _ = stats.critic_loss.into_data();
            launches::count() - before
        };
        let _ = count(); // the first update compiles the kernels and makes the optimizer states
        let launched = count();
        assert!(
            (20..=60).contains(&launched),
            "share {share}, {seeds} seeds: one fused update with its sampling took {launched} launches"
        );
    }
}
