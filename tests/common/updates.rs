//! Helpers of the update parity tests (`tests/cpu_mlp.rs`, `tests/wgpu_masac.rs`): batches of
//! random play, learners built alike, and their values compared.

use burn::tensor::{Device, Int, Tensor, TensorData};
use uav_marl::algo::UpdateStats;
use uav_marl::algo::critic_state::StateView;
use uav_marl::algo::masac::{GradientEngine, Masac, MasacConfig, Objective};
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine};
use uav_marl::replay::{Batch, ReplayBuffer};
use uav_marl::rng::SplitMix64;
use uav_marl::rng::{Purpose, SeedStreams};

/// Held by every test that seeds a device: the device generators are global, and tests run on
/// parallel threads, so two learners of one test built from one seed would otherwise draw
/// between another test's draws.
pub static SEEDING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// One update of `a` and of `b` on `batch` with the actors' `objective`: their gradients
/// compared layer by layer first (within `tol`, see [`assert_near`]), then each applied; the
/// two updates' statistics.
pub fn paired_update(
    a: &mut Masac,
    b: &mut Masac,
    batch: &Batch,
    objective: Objective,
    tol: f32,
    what: &str,
) -> [Vec<f32>; 2] {
    let (ga, gb) = (a.gradients(batch, objective), b.gradients(batch, objective));
    let (va, vb) = (a.gradient_values(&ga), b.gradient_values(&gb));
    assert_eq!(va.len(), vb.len(), "{what}: the same networks");
    for ((name, x), (_, y)) in va.iter().zip(&vb) {
        assert!(!x.is_empty(), "{what}: {name} has a gradient");
        assert_near(x, y, tol, &format!("{what}: {name} gradient"));
    }
    [stats(&a.apply(ga, objective)), stats(&b.apply(gb, objective))]
}

/// `learner` computing its gradients with burn's autodiff (the engines' reference).
pub fn on_autodiff(learner: Masac) -> Masac {
    learner.with_engine(GradientEngine::Autodiff).expect("autodiff serves every learner")
}

/// The values of a tensor of rank 3, read back.
pub fn values(t: Tensor<3>) -> Vec<f32> {
    t.without_autodiff().into_data().try_into_vec::<f32>().unwrap()
}

/// `|a - b| <= tol (1 + |b|)` everywhere.
pub fn assert_near(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f32::max);
    assert!(worst <= tol, "{what}: differs by {worst} (relative), more than {tol}");
}

/// A replay buffer on `device` holding 40 steps of random play of the paper scenario in 64
/// environments per seed (`seeds` seeds), with the episodes' layout rows.
pub fn replay(device: &Device, seeds: usize) -> ReplayBuffer {
    let cfg = Config::paper();
    let p = cfg.env_params().unwrap();
    let (n, e) = (p.n_uavs, 64 * seeds);
    let engine = if uav_marl::backend::is_gpu(device) { Engine::Cube } else { Engine::Fused };
    let mut env = BatchedEnv::new(&p, e, 0, device, engine).unwrap();
    let streams = SeedStreams::new(&(0..seeds as u64).collect::<Vec<_>>(), Purpose::Replay);
    let mut buffer = ReplayBuffer::new(40 * 64, n, p.obs_dim(), streams, device).keeping_layouts(p.layout_len());
    let mut rng = SplitMix64::new(4);
    let mut obs = env.observe();
    for _ in 0..40 {
        let a: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
        let a = Tensor::<2, Int>::from_data(TensorData::new(a, [e, n]), device);
        let layouts = env.layouts();
        let out = env.step(a.clone());
        buffer.push(&Batch::transition(obs, a, &out).with_layout(Some(layouts)));
        obs = out.obs;
    }
    buffer
}

/// `count` batches of `rows` rows per seed from [`replay`] on `device`, every third row marked
/// terminated (random play seldom ends an episode early).
pub fn batches(device: &Device, seeds: usize, rows: usize, count: usize) -> Vec<Batch> {
    let buffer = replay(device, seeds);
    let terminated: Vec<f32> = (0..seeds * rows).map(|r| (r % 3 == 0) as u8 as f32).collect();
    let terminated = Tensor::<1>::from_data(TensorData::new(terminated, [seeds * rows]), device);
    (0..count).map(|_| Batch { terminated: terminated.clone(), ..buffer.sample(rows) }).collect()
}

/// An update's statistics in one list.
pub fn stats(s: &UpdateStats) -> Vec<f32> {
    let read = |t: &Tensor<1>| t.clone().into_data().try_into_vec::<f32>().unwrap();
    let mut v = read(&s.critic_loss);
    for t in [&s.actor_loss, &s.alpha, &s.entropy, &s.q_mean].into_iter().flatten() {
        v.extend(read(t));
    }
    v
}

/// MA-SAC learners of `seeds` seeds (batched), identical for the same call: each seed's
/// parameters initialized (burn does it at first use) right after seeding the device, by a
/// forward pass on `probe`.
pub fn learner(cfg: &MasacConfig, view: StateView, share: bool, seeds: usize, probe: &Tensor<3>) -> Masac {
    let device = probe.device();
    let rows = probe.dims()[0] / seeds;
    let mut parts: Vec<Masac> = (0..seeds as u64)
        .map(|s| {
            device.seed(100 + s);
            let m = Masac::new(cfg.clone(), view, share, 100 + s, &device);
            m.probs(probe.clone().narrow(0, 0, rows));
            m
        })
        .collect();
    if seeds == 1 { parts.remove(0) } else { Masac::stack(parts) }
}

/// `batch` copied to `device`.
pub fn batch_on(batch: &Batch, device: &Device) -> Batch {
    fn on<const D: usize>(t: &Tensor<D>, device: &Device) -> Tensor<D> {
        Tensor::from_data(t.clone().into_data(), device)
    }
    Batch {
        obs: on(&batch.obs, device),
        actions: on(&batch.actions, device),
        reward: on(&batch.reward, device),
        next_obs: on(&batch.next_obs, device),
        terminated: on(&batch.terminated, device),
        layout: batch.layout.as_ref().map(|t| on(t, device)),
        expert: batch.expert.as_ref().map(|t| on(t, device)),
    }
}
