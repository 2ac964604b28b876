//! Gradient updates per second of every algorithm (3 UAVs, 128 units, batches drawn from a
//! device replay buffer: MA-SAC at 128 (the default), 256 and 1024, the baselines at 1024; COMA's
//! update on 1024 transitions), per CPU backend. `cargo bench --bench updates`;
//! `UAV_MARL_BENCH_BACKENDS=wgpu` (a comma list) picks the backends.
//!
//! On a GPU backend, also MA-SAC with S seeds batched in one learner (`updates_seeds`, ids
//! `S/B`: S seeds, batch B per seed; one iteration is one update of every seed) for S in
//! `UAV_MARL_BENCH_SEEDS` (a comma list, default `1,8,32,64`) and B = 128, 256, 1024, and one
//! seed's update as burn's autodiff graph (`masac_autodiff/<backend>/1`, the reference the fused
//! update replaces) at the same batches.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uav_marl::algo::Algorithm;
use uav_marl::algo::critic_state::StateView;
use uav_marl::algo::masac::{GradientEngine, Masac};
use uav_marl::backend::BackendKind;
use uav_marl::checkpoint::new_learner;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::replay::{Batch, ReplayBuffer};
use uav_marl::rng::SplitMix64;
use uav_marl::rng::{Purpose, SeedStreams};

/// A replay buffer on `device` with 16 steps of random play of the paper scenario in 1024
/// environments per seed, for `seeds` seeds.
fn filled_buffer(cfg: &Config, seeds: usize, device: &burn::tensor::Device) -> ReplayBuffer {
    let (n, e) = (cfg.scenario.uavs, 1024 * seeds);
    let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), e, 0, device, Engine::Fused).unwrap();
    let d = env.params().obs_dim();
    let streams = SeedStreams::new(&(0..seeds as u64).collect::<Vec<_>>(), Purpose::Replay);
    let mut buffer = ReplayBuffer::new(16 * 1024, n, d, streams, device);
    let mut rng = SplitMix64::new(1);
    let mut obs = env.observe();
    for _ in 0..16 {
        let a: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
        let a =
            burn::tensor::Tensor::<2, burn::tensor::Int>::from_data(burn::tensor::TensorData::new(a, [e, n]), device);
        let out = env.step(a.clone());
        buffer.push(&Batch::transition(obs, a, &out));
        obs = out.obs;
    }
    buffer
}

fn bench_update(c: &mut Criterion) {
    let cfg = Config::paper();
    let mut group = c.benchmark_group("updates");
    group.sample_size(10);
    let cpu = BackendKind::compiled().into_iter().filter(|k| k.is_cpu()).collect();
    for kind in BackendKind::for_benches(cpu) {
        let device = kind.device().expect("backend compiled in");
        device.seed(0);
        let buffer = filled_buffer(&cfg, 1, &device);
        for algo in Algorithm::ALL {
            let batches: &[usize] = if algo == Algorithm::Masac { &[128, 256, 1024] } else { &[1024] };
            for &batch in batches {
                let mut cfg = cfg.clone();
                cfg.algorithm = algo;
                let mut learner = new_learner(&cfg, &[0], &device).expect("one seed");
                group.throughput(Throughput::Elements(1));
                group.bench_function(BenchmarkId::new(format!("{}/{}", algo.name(), kind.name()), batch), |b| {
                    b.iter(|| learner.update(&buffer.sample(batch)).critic_loss.into_scalar::<f32>())
                });
            }
        }
    }
    group.finish();
}

/// MA-SAC updates of S seeds batched in one learner on the GPU backends picked.
fn bench_seeds_update(c: &mut Criterion) {
    let cfg = Config::paper();
    let seeds: Vec<usize> = std::env::var("UAV_MARL_BENCH_SEEDS")
        .unwrap_or_else(|_| "1,8,32,64".into())
        .split(',')
        .map(|s| s.trim().parse().expect("UAV_MARL_BENCH_SEEDS: a comma list of seed counts"))
        .collect();
    let mut group = c.benchmark_group("updates_seeds");
    group.sample_size(10);
    for kind in BackendKind::for_benches(Vec::new()).into_iter().filter(|k| !k.is_cpu()) {
        let device = kind.device().expect("backend compiled in");
        for &s in &seeds {
            let buffer = filled_buffer(&cfg, s, &device);
            let ids: Vec<u64> = (0..s as u64).collect();
            for batch in [128, 256, 1024] {
                let mut learner = new_learner(&cfg, &ids, &device).expect("MA-SAC batches seeds");
                group.throughput(Throughput::Elements(s as u64));
                group.bench_function(BenchmarkId::new(format!("masac/{}/{s}", kind.name()), batch), |b| {
                    b.iter(|| learner.update(&buffer.sample(batch)).critic_loss.into_data())
                });
            }
        }
        let buffer = filled_buffer(&cfg, 1, &device);
        let view = StateView::new(cfg.train.critic_state, &cfg.env_params().unwrap());
        for batch in [128, 256, 1024] {
            let mut learner = Masac::new(cfg.masac.clone(), view, cfg.train.share_params, 0, &device)
                .with_engine(GradientEngine::Autodiff)
                .expect("autodiff serves every learner");
            group.throughput(Throughput::Elements(1));
            group.bench_function(BenchmarkId::new(format!("masac_autodiff/{}/1", kind.name()), batch), |b| {
                b.iter(|| learner.update(&buffer.sample(batch)).critic_loss.into_data())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_update, bench_seeds_update);
criterion_main!(benches);
