//! Environment steps per second at E = 1, 64, 1024, 4096 with random actions, per backend and
//! engine, and of the fused kernel per `reward.kind` at N = 3 and 10 (`reward_kinds`).
//! `cargo bench --bench env_step`; `UAV_MARL_BENCH_BACKENDS=wgpu` (a comma list) picks the
//! backends.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uav_marl::backend::BackendKind;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine, RewardKind};
use uav_marl::rng::SplitMix64;

/// Pre-drawn random action tensors, cycled so the bench times the environment only.
const ACTION_POOL: usize = 64;

fn bench_env(c: &mut Criterion) {
    let cfg = Config::paper();
    let n = cfg.scenario.uavs;
    let mut group = c.benchmark_group("env_step");
    group.sample_size(20);
    for kind in BackendKind::for_benches(BackendKind::compiled()) {
        let device = kind.device().expect("backend compiled in");
        let engines: &[Engine] =
            if kind.is_cpu() { &[Engine::Fused, Engine::Tensor] } else { &[Engine::Tensor, Engine::Cube] };
        for &engine in engines {
            for e in [1usize, 64, 1024, 4096] {
                let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), e, 0, &device, engine).unwrap();
                let pool = action_pool(e, n, &device);
                let mut t = 0;
                group.throughput(Throughput::Elements(e as u64));
                let id = BenchmarkId::new(format!("{}-{:?}", kind.name(), engine).to_lowercase(), e);
                group.bench_function(id, |b| {
                    b.iter(|| {
                        let out = env.step(pool[t % ACTION_POOL].clone());
                        t += 1;
                        // Wait for the device: read one value of the last output.
                        if !kind.is_cpu() {
                            let _ = out.done.clone().slice([0..1]).into_data();
                        }
                        out
                    })
                });
            }
        }
    }
    group.finish();
}

/// `ACTION_POOL` random action tensors `[e, n]` on `device`.
fn action_pool(e: usize, n: usize, device: &burn::tensor::Device) -> Vec<burn::tensor::Tensor<2, burn::tensor::Int>> {
    let mut rng = SplitMix64::new(1);
    (0..ACTION_POOL)
        .map(|_| {
            let a: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
            burn::tensor::Tensor::from_data(burn::tensor::TensorData::new(a, [e, n]), device)
        })
        .collect()
}

/// The fused kernel at E = 1024 under each `reward.kind`, on the paper scenario and on
/// `configs/large.toml` (10 UAVs, 10 tasks, 4 obstacles), on the first CPU backend.
fn bench_reward_kinds(c: &mut Criterion) {
    let Some(kind) = BackendKind::for_benches(BackendKind::compiled()).into_iter().find(|k| k.is_cpu()) else {
        return;
    };
    let device = kind.device().expect("backend compiled in");
    let large = Config::from_file(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/large.toml")))
        .expect("configs/large.toml parses");
    let mut group = c.benchmark_group("reward_kinds");
    group.sample_size(20);
    let e = 1024;
    for (scene, base) in [("paper", Config::paper()), ("large", large)] {
        for reward in [RewardKind::Nearest, RewardKind::Coverage, RewardKind::Assignment] {
            let mut cfg = base.clone();
            cfg.reward.kind = reward;
            let n = cfg.scenario.uavs;
            let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), e, 0, &device, Engine::Fused).unwrap();
            let pool = action_pool(e, n, &device);
            let mut t = 0;
            group.throughput(Throughput::Elements(e as u64));
            group.bench_function(BenchmarkId::new(scene, format!("{reward:?}").to_lowercase()), |b| {
                b.iter(|| {
                    t += 1;
                    env.step(pool[t % ACTION_POOL].clone())
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_env, bench_reward_kinds);
criterion_main!(benches);
