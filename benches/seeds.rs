//! Training throughput of S seeds trained as one batch against the same S seeds trained one
//! after the other: episodes per second (all seeds) for S = 1, 4, 16 on the paper scenario
//! (64 environments, batch 128, 6 updates per lockstep step per seed), each seed training
//! `EPISODES` episodes after a short warm-up. `cargo bench --bench seeds`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uav_marl::algo::Learner;
use uav_marl::backend::BackendKind;
use uav_marl::checkpoint::{Counts, Resume};
use uav_marl::config::Config;
use uav_marl::state_file::StateFile;
use uav_marl::train::{LogRow, Sink, Spec, train};

/// Episodes per seed in one measured training.
const EPISODES: usize = 128;

/// Discards every report.
struct Discard;

impl Sink for Discard {
    fn row(&mut self, _: usize, _: &LogRow, _: &dyn Learner) -> anyhow::Result<()> {
        Ok(())
    }
    fn checkpoint(&mut self, _: &dyn Learner, _: &[Counts], _: Option<&StateFile>) -> anyhow::Result<()> {
        Ok(())
    }
    fn finished(&mut self, _: usize, _: &dyn Learner, _: Counts) -> anyhow::Result<()> {
        Ok(())
    }
}

fn bench_seeds(c: &mut Criterion) {
    let mut cfg = Config::paper();
    // Updates start after 16 lockstep steps; the buffer holds every transition of the run.
    cfg.train.warmup_transitions = 1024;
    cfg.train.buffer_capacity = 20_000;
    let kind = BackendKind::default_cpu();
    let device = kind.device().expect("the default CPU backend is compiled in");
    let engine = kind.default_engine();
    let mut group = c.benchmark_group("seeds");
    group.sample_size(10).warm_up_time(std::time::Duration::from_secs(1));
    let train_seeds = |seeds: &[u64]| {
        let resume = Resume::fresh(&cfg, seeds, &device).expect("fresh learner");
        let spec = Spec { cfg: &cfg, seeds, device: &device, engine, episodes: EPISODES, progress: false };
        train(&spec, resume, &mut Discard).expect("training runs");
    };
    for s in [1u64, 4, 16] {
        let seeds: Vec<u64> = (0..s).collect();
        group.throughput(Throughput::Elements(s * EPISODES as u64));
        group.bench_function(BenchmarkId::new(format!("batched/{}", kind.name()), s), |b| {
            b.iter(|| train_seeds(&seeds))
        });
        if s > 1 {
            group.bench_function(BenchmarkId::new(format!("sequential/{}", kind.name()), s), |b| {
                b.iter(|| seeds.iter().for_each(|&seed| train_seeds(&[seed])))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_seeds);
criterion_main!(benches);
