//! A MAPPO training's environment steps per second on the paper scenario at E = 1,024 and
//! 4,096 with the MLP actors, and at 1,024 with the entity-attention actor (`ppo_training`: one
//! iteration is a whole rollout of `ppo.rollout_steps` lockstep steps, acting, stepping and
//! collecting, then its update with the default epochs and minibatches), beside the environment alone at the same E with random actions
//! (`ppo_env_alone`), in one sitting so that the ratio is one measurement. First CPU backend
//! (`UAV_MARL_BENCH_BACKENDS` picks); `cargo bench --bench ppo`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uav_marl::algo::Algorithm;
use uav_marl::algo::mlp_or_attention::NetKind;
use uav_marl::backend::BackendKind;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine, NUM_ACTIONS};
use uav_marl::replay::Batch;
use uav_marl::rng::{Purpose, SeedStreams};

fn bench_ppo(c: &mut Criterion) {
    let Some(kind) = BackendKind::for_benches(BackendKind::compiled()).into_iter().find(|k| k.is_cpu()) else {
        return;
    };
    let device = kind.device().expect("backend compiled in");
    let mut cfg = Config::paper();
    cfg.algorithm = Algorithm::Mappo;
    let steps = cfg.ppo.rollout_steps;
    let mut group = c.benchmark_group("ppo_training");
    group.sample_size(10);
    for (actor, e) in [(NetKind::Mlp, 1024usize), (NetKind::Mlp, 4096), (NetKind::Attention, 1024)] {
        cfg.ppo.envs = e;
        cfg.ppo.actor = actor;
        let params = cfg.env_params().unwrap();
        let mut env = BatchedEnv::new(&params, e, 0, &device, Engine::Fused).unwrap();
        device.seed(0);
        let mut learner = uav_marl::checkpoint::new_learner(&cfg, &[0], &device).unwrap();
        let mut obs = env.observe();
        group.throughput(Throughput::Elements((e * steps) as u64));
        group.bench_function(BenchmarkId::new(format!("{}-mappo-{}", kind.name(), actor.name()), e), |b| {
            b.iter(|| {
                for _ in 0..steps {
                    let actions = learner.act(obs.clone(), true);
                    let out = env.step(actions.clone());
                    let step = Batch::transition(obs.clone(), actions, &out);
                    let stats = learner.update_on_policy(&step, &out.done);
                    obs = out.obs;
                    if let Some(s) = stats {
                        return s.critic_loss.into_scalar::<f32>();
                    }
                }
                unreachable!("a rollout ends after ppo.rollout_steps steps")
            })
        });
    }
    group.finish();
    let mut group = c.benchmark_group("ppo_env_alone");
    group.sample_size(10);
    for e in [1024usize, 4096] {
        let n = cfg.scenario.uavs;
        let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), e, 0, &device, Engine::Fused).unwrap();
        let draws = SeedStreams::new(&[1], Purpose::Warmup);
        group.throughput(Throughput::Elements((e * steps) as u64));
        group.bench_function(BenchmarkId::new(format!("{}-fused", kind.name()), e), |b| {
            b.iter(|| {
                for _ in 0..steps {
                    env.step(draws.below([e, n], NUM_ACTIONS as u32, &device));
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_ppo);
criterion_main!(benches);
