//! Training on wgpu (a GPU, or Mesa's lavapipe on the CPU, which `.ci/run` installs) at the
//! paper's replay capacity: the ring is split into segments the device can hold, the first log
//! row equals flex's for the same seed within float tolerance, and the checkpoint moves to
//! flex.
#![cfg(feature = "wgpu")]

mod common;

use common::wgpu_turn;

use common::run_options;

use std::path::Path;

use burn::tensor::{Device, DeviceKind};
use uav_marl::checkpoint::load_learner;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::eval::{evaluate, test_seed};
use uav_marl::log::metrics::read_csv;
use uav_marl::replay::ReplayBuffer;
use uav_marl::rng::{Purpose, SeedStreams};
use uav_marl::run::run;
use uav_marl::train::Greedy;

/// The small scenario with a schedule of seconds and Table 2's replay capacity (1,000,000).
fn config(dir: &Path) -> Config {
    let smoke = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml")).unwrap();
    let train = "[train]\nenvs = 16\nbatch_size = 64\nwarmup_transitions = 300\n\
                 log_every_episodes = 100\ncheckpoint_every_episodes = 100\n";
    let path = dir.join("wgpu.toml");
    std::fs::write(&path, format!("{smoke}\n{train}")).unwrap();
    let cfg = Config::from_file(&path).unwrap();
    assert_eq!(cfg.train.buffer_capacity, 1_000_000);
    cfg
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn wgpu_trains_at_the_paper_capacity_like_flex_and_its_checkpoint_moves_to_flex() {
    let _turn = wgpu_turn();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let (gpu, flex) = (Device::wgpu(DeviceKind::DefaultDevice), Device::flex());
    // One tensor per field would be 168 MB for the observations (N D = 42 values): more than
    // wgpu allows.
    let (n, d) = (cfg.scenario.uavs, cfg.env_params().unwrap().obs_dim());
    let ring = ReplayBuffer::new(1_000_000, n, d, SeedStreams::new(&[0], Purpose::Replay), &gpu);
    assert_eq!(4 * n * d, 168);
    assert_eq!(ring.segments(), 3, "168 MB in segments of at most 64 MiB");
    drop(ring);
    let on_gpu = run(&run_options(&cfg, &dir.path().join("wgpu"), 0, 100, 20, Engine::Cube), &gpu).unwrap();
    let on_cpu = run(&run_options(&cfg, &dir.path().join("flex"), 0, 100, 20, Engine::Fused), &flex).unwrap();
    let (g, f) = (
        read_csv(&dir.path().join("wgpu/metrics.csv")).unwrap(),
        read_csv(&dir.path().join("flex/metrics.csv")).unwrap(),
    );
    let (g, f) = (&g[0], &f[0]);
    assert!(g.updates > 50, "the first row covers updates: {g:?}");
    assert_eq!((g.episodes, g.updates), (f.episodes, f.updates));
    let fields = |r: &uav_marl::log::metrics::LogRow| {
        [r.mean_return, r.r_f, r.r_l, r.r_c, r.energy_j, r.completion_rate, r.crash_rate, r.alpha, r.critic_loss]
    };
    for (k, (a, b)) in fields(g).into_iter().zip(fields(f)).enumerate() {
        assert!(close(a, b, 1e-3), "field {k}: wgpu {a} flex {b}\n{g:?}\n{f:?}");
    }
    assert!(on_gpu.metrics.mean_return.is_finite() && on_cpu.metrics.mean_return.is_finite());
    // The wgpu checkpoint, evaluated on flex, gives what wgpu's own evaluation gave.
    let policy = load_learner(&cfg, &[0], &flex, &dir.path().join("wgpu/checkpoint"), true).unwrap();
    let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), 20, test_seed(0), &flex, Engine::Fused).unwrap();
    let moved = evaluate(&mut env, &mut Greedy(policy.as_ref()), 20, false).unwrap().metrics;
    assert!(
        close(moved.mean_return, on_gpu.metrics.mean_return, 1e-4)
            && close(moved.completion_rate, on_gpu.metrics.completion_rate, 1e-9),
        "flex {moved:?}\nwgpu {:?}",
        on_gpu.metrics
    );
}
