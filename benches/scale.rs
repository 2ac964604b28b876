//! How the cost grows with the team: N = 3, 5, 10, 20 UAVs (tasks = N; 1, 2, 4, 8 obstacles in
//! arenas of 1, 1.3, 2 and 2.8 km, about the paper scene's density). Per N: fused environment
//! steps at E = 1024, and MA-SAC updates at the default batch (128) with the critics on the
//! concatenated observations and on the entity state, on the entity state with shared networks
//! (`train.share_params`), with the entity-attention actor (`masac.actor = "attention"`) on
//! top, and with the attention actor and critics (`masac.critic = "attention"`); the parameter
//! count and replay bytes per transition are printed beside. `cargo bench --bench scale` (flex).

use burn::module::Module;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uav_marl::algo::attention::{EntityAttention, TaskRelations};
use uav_marl::algo::critic_state::{CriticState, StateView};
use uav_marl::algo::mlp_or_attention::NetKind;
use uav_marl::backend::BackendKind;
use uav_marl::checkpoint::new_learner;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine, NUM_ACTIONS};
use uav_marl::replay::{Batch, ReplayBuffer, bytes_needed};
use uav_marl::rng::SplitMix64;
use uav_marl::rng::{Purpose, SeedStreams};

/// The scenario of `n` UAVs.
fn scenario(n: usize) -> Config {
    let mut cfg = Config::paper();
    let (k, size) = match n {
        3 => (1, 1000.0),
        5 => (2, 1300.0),
        10 => (4, 2000.0),
        _ => (8, 2800.0),
    };
    cfg.scenario.uavs = n;
    cfg.scenario.tasks = n;
    cfg.scenario.obstacles = k;
    cfg.arena.size_m = size;
    cfg
}

/// MA-SAC's parameters (actors and twin critics) with the critics on `view`, one network per
/// UAV or shared by all UAVs (with `n` id inputs) when `share`; the one attention actor instead
/// of the MLP actors when `actor` is attention, and the attention twins instead of the MLP
/// critics when `critic` is.
fn masac_params(
    view: &StateView,
    hidden: usize,
    share: bool,
    [actor, critic]: [NetKind; 2],
    device: &burn::tensor::Device,
) -> usize {
    let mlp = |d_in: usize, d_out: usize| d_in * hidden + hidden + hidden * hidden + hidden + hidden * d_out + d_out;
    let (nets, ids) = if share && view.n > 1 { (1, view.n) } else { (view.n, 0) };
    let actors = match actor {
        NetKind::Attention => {
            EntityAttention::actor(view.obs_layout(), hidden, TaskRelations::Off, device).num_params()
        }
        NetKind::Mlp => nets * mlp(view.d + ids, NUM_ACTIONS),
    };
    let critics = match critic {
        NetKind::Attention => 2 * EntityAttention::critic(hidden, device).num_params(),
        NetKind::Mlp => 2 * nets * mlp(view.dim() + (view.n - 1) * NUM_ACTIONS + ids, NUM_ACTIONS),
    };
    actors + critics
}

fn random_actions(
    rng: &mut SplitMix64,
    e: usize,
    n: usize,
    device: &burn::tensor::Device,
) -> burn::tensor::Tensor<2, burn::tensor::Int> {
    let a: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
    burn::tensor::Tensor::from_data(burn::tensor::TensorData::new(a, [e, n]), device)
}

fn bench_scale(c: &mut Criterion) {
    let device = BackendKind::Flex.device().expect("flex is built in");
    let mut group = c.benchmark_group("scale");
    group.sample_size(10);
    for n in [3usize, 5, 10, 20] {
        let cfg = scenario(n);
        let p = cfg.env_params().unwrap();
        let e = 1024;
        let mut env = BatchedEnv::new(&cfg.env_params().unwrap(), e, 0, &device, Engine::Fused).unwrap();
        let mut rng = SplitMix64::new(1);
        let pool: Vec<_> = (0..16).map(|_| random_actions(&mut rng, e, n, &device)).collect();
        let mut t = 0;
        group.throughput(Throughput::Elements(e as u64));
        group.bench_function(BenchmarkId::new("env_step_fused_e1024", n), |b| {
            b.iter(|| {
                t += 1;
                env.step(pool[t % pool.len()].clone())
            })
        });
        // A buffer of random transitions with their layout rows, for both critic states.
        let d = p.obs_dim();
        let mut buffer = ReplayBuffer::new(8 * e, n, d, SeedStreams::new(&[0], Purpose::Replay), &device)
            .keeping_layouts(p.layout_len());
        let mut obs = env.observe();
        for _ in 0..8 {
            let a = random_actions(&mut rng, e, n, &device);
            let layout = env.layouts();
            let out = env.step(a.clone());
            buffer.push(&Batch::transition(obs, a, &out).with_layout(Some(layout)));
            obs = out.obs;
        }
        let (mlp, attention) = (NetKind::Mlp, NetKind::Attention);
        let variants = [
            ("observations", CriticState::Observations, false, [mlp, mlp]),
            ("entities", CriticState::Entities, false, [mlp, mlp]),
            ("entities_shared", CriticState::Entities, true, [mlp, mlp]),
            ("entities_shared_attention", CriticState::Entities, true, [attention, mlp]),
            ("attention_actor_and_critics", CriticState::Entities, true, [attention, attention]),
        ];
        for (name, kind, share, nets) in variants {
            let mut cfg = cfg.clone();
            cfg.train.critic_state = kind;
            cfg.train.share_params = share;
            [cfg.masac.actor, cfg.masac.critic] = nets;
            let view = StateView::new(kind, &p);
            eprintln!(
                "N = {n}, critics on {name}: state {} values, MA-SAC parameters {}, replay {} bytes per transition",
                view.dim(),
                masac_params(&view, cfg.masac.hidden, share, nets, &device),
                bytes_needed(1, 1, n, d, view.needs_layouts().then(|| p.layout_len()))
            );
            let mut learner = new_learner(&cfg, &[0], &device).expect("one seed");
            let batch = cfg.train.batch_size;
            group.throughput(Throughput::Elements(1));
            group.bench_function(BenchmarkId::new(format!("masac_update_b{batch}_{name}"), n), |b| {
                b.iter(|| learner.update(&buffer.sample(batch)).critic_loss.into_scalar::<f32>())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_scale);
criterion_main!(benches);
