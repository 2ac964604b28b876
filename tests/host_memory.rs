//! The host updates of the CPU backends keep a training's memory flat: burn's autodiff keeps
//! an entry for every parameter an optimizer step replaces until a backward pass sweeps them,
//! and the host updates run none of their own (`kernels/host.rs::sweep_autodiff_graph`). Without
//! the sweep MA-SAC's update grew the process by about 32 KB per update. Alone in its binary:
//! the resident size it reads is the process's.

mod common;

use burn::tensor::{Device, Int, Tensor, TensorData};
use uav_marl::algo::critic_state::StateView;
use uav_marl::algo::masac::{GradientEngine, Masac, MasacConfig};
use uav_marl::algo::vdn::{Vdn, VdnConfig};
use uav_marl::algo::{Learner, UpdateStats};
use uav_marl::backend::BackendKind;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::replay::{Batch, ReplayBuffer};
use uav_marl::rng::SplitMix64;
use uav_marl::rng::{Purpose, SeedStreams};

/// The process's resident memory, MB (Linux).
fn resident_mb() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let pages: f64 = statm.split_whitespace().nth(1).expect("resident pages").parse().expect("a count");
    pages * 4096.0 / 1e6
}

/// A replay buffer of random play on the paper scenario.
fn buffer(device: &Device) -> ReplayBuffer {
    let cfg = Config::paper();
    let p = cfg.env_params().unwrap();
    let (n, e) = (p.n_uavs, 64);
    let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), e, 0, device, Engine::Fused).unwrap();
    let mut buffer = ReplayBuffer::new(20 * e, n, p.obs_dim(), SeedStreams::new(&[0], Purpose::Replay), device);
    let mut rng = SplitMix64::new(4);
    let mut obs = env.observe();
    for _ in 0..20 {
        let a: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
        let a = Tensor::<2, Int>::from_data(TensorData::new(a, [e, n]), device);
        let out = env.step(a.clone());
        buffer.push(&Batch::transition(obs, a, &out));
        obs = out.obs;
    }
    buffer
}

/// The growth of resident memory from update 300 to update 1,800 of `update` on batches of 64.
fn growth_mb(buffer: &ReplayBuffer, mut update: impl FnMut(&Batch) -> UpdateStats) -> f64 {
    let mut start = 0.0;
    for k in 0..1800 {
        if k == 300 {
            start = resident_mb();
        }
        drop(update(&buffer.sample(64)));
    }
    resident_mb() - start
}

#[test]
fn host_updates_keep_memory_flat() {
    for (name, device) in [("ndarray", common::cpu()), ("flex", BackendKind::Flex.device().unwrap())] {
        let p = Config::paper().env_params().unwrap();
        let buffer = buffer(&device);
        let view = StateView::new(Default::default(), &p);
        let mut masac = Masac::new(MasacConfig::default(), view, false, 0, &device);
        assert_eq!(masac.engine(), GradientEngine::Host, "{name}: the host engine serves MA-SAC here");
        let mut vdn = Vdn::new(VdnConfig::default(), p.n_uavs, p.obs_dim(), false, 0, &device);
        // Without the sweep: about 48 MB over these 1,500 MA-SAC updates.
        let grown = growth_mb(&buffer, |b| masac.update(b));
        assert!(grown < 8.0, "{name}: MA-SAC's host update grew memory by {grown:.1} MB over 1,500 updates");
        let grown = growth_mb(&buffer, |b| vdn.update(b));
        assert!(grown < 8.0, "{name}: VDN's host update grew memory by {grown:.1} MB over 1,500 updates");
    }
}
