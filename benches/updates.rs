//! Gradient updates per second of every algorithm (3 UAVs, 128 units, batches drawn from a
//! device replay buffer: MA-SAC at 128 (the default), 256 and 1024, the baselines at 1024; COMA's update on 1024
//! transitions), per CPU backend. `cargo bench --bench updates`; `UAV_MARL_BENCH_BACKENDS=wgpu`
//! (a comma list) picks the backends.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uav_marl::algo::Algorithm;
use uav_marl::backend::BackendKind;
use uav_marl::checkpoint::new_learner;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::replay::{Batch, ReplayBuffer};
use uav_marl::rng::SplitMix64;
use uav_marl::rng::{Purpose, SeedStreams};

fn bench_update(c: &mut Criterion) {
    let cfg = Config::paper();
    let (n, e) = (cfg.scenario.uavs, 1024);
    let mut group = c.benchmark_group("updates");
    group.sample_size(10);
    let cpu = BackendKind::compiled().into_iter().filter(|k| k.is_cpu()).collect();
    for kind in BackendKind::for_benches(cpu) {
        let device = kind.device().expect("backend compiled in");
        device.seed(0);
        let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), e, 0, &device, Engine::Fused).unwrap();
        let d = env.params().obs_dim();
        let mut buffer = ReplayBuffer::new(16 * e, n, d, SeedStreams::new(&[0], Purpose::Replay), &device);
        let mut rng = SplitMix64::new(1);
        let mut obs = env.observe();
        for _ in 0..16 {
            let a: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
            let a = burn::tensor::Tensor::<2, burn::tensor::Int>::from_data(
                burn::tensor::TensorData::new(a, [e, n]),
                &device,
            );
            let out = env.step(a.clone());
            buffer.push(&Batch::transition(obs, a, &out));
            obs = out.obs;
        }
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

criterion_group!(benches, bench_update);
criterion_main!(benches);
