//! MA-SAC gradient updates per second (3 UAVs, 128 units, batches of 256 and 1024 drawn from a
//! device replay buffer), per CPU backend. `cargo bench --bench masac_update`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uav_marl::algo::masac::{Masac, MasacConfig};
use uav_marl::backend::BackendKind;
use uav_marl::config::Config;
use uav_marl::env::layout::SplitMix64;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::replay::{Batch, ReplayBuffer};

fn bench_update(c: &mut Criterion) {
    let cfg = Config::paper();
    let (n, e) = (cfg.scenario.uavs, 1024);
    let mut group = c.benchmark_group("masac_update");
    group.sample_size(10);
    for kind in BackendKind::compiled().into_iter().filter(|k| k.is_cpu()) {
        let device = kind.device().expect("backend compiled in");
        device.seed(0);
        let mut env = BatchedEnv::new(&cfg, e, 0, &device, Engine::Fused).unwrap();
        let d = env.params().obs_dim();
        let mut buffer = ReplayBuffer::new(16 * e, n, d, &device);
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
        for batch in [256usize, 1024] {
            let mut learner = Masac::new(MasacConfig::default(), n, d, &device);
            group.throughput(Throughput::Elements(1));
            group.bench_function(BenchmarkId::new(kind.name(), batch), |b| {
                b.iter(|| learner.update(&buffer.sample(batch)).critic_loss.into_scalar::<f32>())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_update);
criterion_main!(benches);
