//! Environment steps per second at E = 1, 64, 1024, 4096 with random actions, per backend and
//! engine. `cargo bench --bench env_step`; `UAV_MARL_BENCH_BACKENDS=wgpu` (a comma list) picks the
//! backends.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uav_marl::backend::BackendKind;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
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
                let mut rng = SplitMix64::new(1);
                let pool: Vec<_> = (0..ACTION_POOL)
                    .map(|_| {
                        let a: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
                        burn::tensor::Tensor::<2, burn::tensor::Int>::from_data(
                            burn::tensor::TensorData::new(a, [e, n]),
                            &device,
                        )
                    })
                    .collect();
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

criterion_group!(benches, bench_env);
criterion_main!(benches);
