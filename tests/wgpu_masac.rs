//! The fused MA-SAC update on wgpu (`kernels/wgpu_masac.rs`, lavapipe in CI) against burn's
//! autodiff update on the same device and against the host update on flex (its launches are
//! counted in `tests/wgpu_launches.rs`).
#![cfg(fused_kernels)]

mod common;

use common::wgpu_turn;

use burn::tensor::{Device, DeviceKind};
use common::updates::*;
use uav_marl::algo::critic_state::{CriticState, StateView};
use uav_marl::algo::masac::{GradientEngine, Masac, MasacConfig, Objective};
use uav_marl::algo::stabilize::RewardScaling;
use uav_marl::config::Config;
use uav_marl::replay::Batch;

fn gpu() -> Device {
    Device::wgpu(DeviceKind::DefaultDevice)
}

/// The cases: critic state, parameter sharing, seeds, stabilizers (gradient clipping and reward
/// standardisation) on.
const CASES: [(bool, usize, bool); 3] = [(false, 1, false), (true, 2, false), (false, 2, true)];

fn config(stabilized: bool) -> MasacConfig {
    let mut cfg = MasacConfig { lr: 3e-3, ..MasacConfig::default() };
    if stabilized {
        cfg.grad_clip_norm = 0.5;
        cfg.standardise_rewards = RewardScaling::Standardise;
    }
    cfg
}

/// `batch` with expert actions: the actions taken, each moved on by one.
fn with_expert(batch: Batch) -> Batch {
    Batch { expert: Some(batch.actions.clone().add_scalar(1.0).remainder_scalar(5.0)), ..batch }
}

/// Five updates (or imitation updates) fused on wgpu and as autodiff tensor ops on wgpu from
/// the same weights and batches: the same gradients (every layer, and the temperatures') and
/// the same losses, temperatures and entropies at every update
/// and the same policies after, per-UAV and shared networks, one seed and two batched, with the
/// stabilizers on.
#[test]
fn fused_update_matches_autodiff_on_wgpu() {
    let _turn = wgpu_turn();
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let p = Config::paper().env_params().unwrap();
    let view = StateView::new(CriticState::Observations, &p);
    let dev = gpu();
    for imitate in [false, true] {
        for &(share, seeds, stabilized) in &CASES {
            let cfg = config(stabilized);
            let what = format!("share {share}, {seeds} seeds, stabilized {stabilized}, imitating {imitate}");
            let mut batches = batches(&Device::flex(), seeds, 48, 5);
            if imitate {
                batches = batches.into_iter().map(with_expert).collect();
            }
            let batches: Vec<Batch> = batches.iter().map(|b| batch_on(b, &dev)).collect();
            let probe = batches[0].obs.clone();
            let (mut fused, mut autodiff) =
                (learner(&cfg, view, share, seeds, &probe), on_autodiff(learner(&cfg, view, share, seeds, &probe)));
            assert_eq!(fused.engine(), GradientEngine::Kernels, "{what}: the kernels serve wgpu");
            let start = values(fused.probs(probe.clone()));
            assert_eq!(start, values(autodiff.probs(probe.clone())), "{what}: same start");
            let objective = if imitate { Objective::Imitate } else { Objective::Soft };
            for (t, batch) in batches.iter().enumerate() {
                let step = format!("{what}: update {t}");
                let [a, b] = paired_update(&mut fused, &mut autodiff, batch, objective, 1e-4, &step);
                assert_near(&a, &b, 1e-4, &format!("{step} statistics"));
            }
            let (a, b) = (values(fused.probs(probe.clone())), values(autodiff.probs(probe)));
            assert_near(&a, &b, 1e-4, &format!("{what}: policies after the updates"));
            let moved = a.iter().zip(&start).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            assert!(moved > 1e-3, "{what}: the updates moved the policies ({moved})");
            // The targets too: one more update from the same state gives the same values.
            let next = &batches[0];
            let (a, b) = (stats(&fused.update(next)), stats(&autodiff.update(next)));
            assert_near(&a, &b, 1e-4, &format!("{what}: an update after the soft updates"));
        }
    }
}

/// A learner started on flex and restored on wgpu from its checkpoint: five fused updates on
/// wgpu give the host update's statistics on flex, and the same policies after.
#[test]
fn fused_update_matches_the_host_update() {
    let _turn = wgpu_turn();
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let p = Config::paper().env_params().unwrap();
    let view = StateView::new(CriticState::Observations, &p);
    let (flex, dev) = (Device::flex(), gpu());
    for &(share, seeds, stabilized) in &CASES {
        let cfg = config(stabilized);
        let what = format!("share {share}, {seeds} seeds, stabilized {stabilized}");
        let on_flex = batches(&flex, seeds, 48, 5);
        let mut host = learner(&cfg, view, share, seeds, &on_flex[0].obs);
        let dir = tempfile::tempdir().unwrap();
        host.save(dir.path()).unwrap();
        let fresh = |device: &Device| {
            let parts = (0..seeds as u64).map(|s| Masac::new(cfg.clone(), view, share, 100 + s, device)).collect();
            if seeds == 1 { Masac::new(cfg.clone(), view, share, 100, device) } else { Masac::stack(parts) }
        };
        let mut fused = fresh(&dev).load(dir.path(), false).unwrap();
        let probe = on_flex[0].obs.clone();
        assert_near(
            &values(fused.probs(batch_on(&on_flex[0], &dev).obs)),
            &values(host.probs(probe.clone())),
            1e-6,
            &format!("{what}: same start"),
        );
        for (t, batch) in on_flex.iter().enumerate() {
            let (a, b) = (stats(&fused.update(&batch_on(batch, &dev))), stats(&host.update(batch)));
            assert_near(&a, &b, 1e-4, &format!("{what}: update {t} statistics"));
        }
        let a = values(fused.probs(batch_on(&on_flex[0], &dev).obs));
        assert_near(&a, &values(host.probs(probe)), 1e-4, &format!("{what}: policies after the updates"));
    }
}
