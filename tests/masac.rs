//! MA-SAC building blocks: the replay ring, stacked layers, soft updates, on-device sampling,
//! and an update that fits its critics.

mod common;

use burn::tensor::{Tensor, TensorData};
use common::*;
use uav_marl::algo::Learner;
use uav_marl::algo::critic_state::StateView;
use uav_marl::algo::masac::{Masac, MasacConfig};
use uav_marl::algo::nets::sample;
use uav_marl::algo::nets::{StackedLinear, one_hot};
use uav_marl::replay::{Batch, ReplayBuffer, bytes_per_transition};
use uav_marl::rng::{Purpose, SeedStreams};

fn step_batch(values: &[f32], n: usize, d: usize) -> Batch {
    let dev = cpu();
    let e = values.len();
    let obs: Vec<f32> = values.iter().flat_map(|&v| std::iter::repeat_n(v, n * d)).collect();
    let per_uav: Vec<f32> = values.iter().flat_map(|&v| std::iter::repeat_n(v, n)).collect();
    Batch {
        obs: Tensor::from_data(TensorData::new(obs.clone(), [e, n, d]), &dev),
        actions: Tensor::from_data(TensorData::new(per_uav.iter().map(|v| v % 5.0).collect::<Vec<_>>(), [e, n]), &dev),
        reward: Tensor::from_data(TensorData::new(per_uav, [e, n]), &dev),
        next_obs: Tensor::from_data(TensorData::new(obs, [e, n, d]), &dev),
        terminated: Tensor::from_data(TensorData::new(values.to_vec(), [e]), &dev),
        layout: None,
        expert: None,
    }
}

#[test]
fn replay_ring_overwrites_the_oldest_and_samples_what_it_holds() {
    let mut buf = ReplayBuffer::new(5, 2, 3, SeedStreams::new(&[0], Purpose::Replay), &cpu());
    assert_eq!(bytes_per_transition(3, 27), 676);
    buf.push(&step_batch(&[10.0, 11.0, 12.0], 2, 3));
    assert_eq!(buf.len(), 3);
    buf.push(&step_batch(&[13.0, 14.0, 15.0], 2, 3));
    assert_eq!(buf.len(), 5, "full");
    // Slot 0 held 10 and was overwritten by 15: the ring holds 11..=15.
    let b = buf.sample(400);
    let rewards = b.reward.try_into_vec_as::<f32>().unwrap();
    let obs = b.obs.try_into_vec_as::<f32>().unwrap();
    for v in [11.0, 12.0, 13.0, 14.0, 15.0] {
        assert!(rewards.contains(&v), "{v} never sampled");
    }
    assert!(rewards.iter().all(|v| (11.0..=15.0).contains(v)), "10 was overwritten");
    // Rows stay whole: each sample's observation equals its reward.
    for (k, r) in rewards.chunks(2).enumerate() {
        assert!(obs[k * 6..(k + 1) * 6].iter().all(|o| o == &r[0]));
    }
}

/// A ring split into segments (as on a GPU, whose buffers are capped) holds and samples
/// exactly what one tensor per field does: the same rows for the same seed, across segment
/// boundaries, a short last segment, the wrap-around, two seeds, the layout rows and the
/// expert's actions.
#[test]
fn a_segmented_ring_samples_exactly_what_one_tensor_does() {
    let (n, d, cap, e) = (2, 3, 10, 4);
    let streams = || SeedStreams::new(&[3, 8], Purpose::Replay);
    let whole = ReplayBuffer::new(cap, n, d, streams(), &cpu()).keeping_layouts(5).keeping_expert();
    assert_eq!(whole.segments(), 1, "no limit on the CPU");
    // 3 transitions of the widest field (N D = 6 values, 2 seeds) per 144-byte segment: 3, 3, 3, 1.
    let split = ReplayBuffer::new(cap, n, d, streams(), &cpu())
        .keeping_expert()
        .keeping_layouts(5)
        .with_segment_limit(4 * 2 * 6 * 3);
    assert_eq!(split.segments(), 4);
    let (mut whole, mut split) = (whole, split);
    for t in 0..7 {
        let values: Vec<f32> = (0..2 * e).map(|k| (100 * t + k) as f32).collect();
        let mut step = step_batch(&values, n, d);
        let rows: Vec<f32> = values.iter().flat_map(|&v| (0..5).map(move |c| v + c as f32 / 10.0)).collect();
        step.layout = Some(Tensor::from_data(TensorData::new(rows, [2 * e, 5]), &cpu()));
        let labels: Vec<f32> = values.iter().flat_map(|&v| (0..n).map(move |i| v + 0.5 + i as f32)).collect();
        step.expert = Some(Tensor::from_data(TensorData::new(labels, [2 * e, n]), &cpu()));
        whole.push(&step);
        split.push(&step);
        let (a, b) = (whole.sample(64), split.sample(64));
        let pairs = [
            (a.obs.flatten::<1>(0, 2), b.obs.flatten::<1>(0, 2)),
            (a.next_obs.flatten::<1>(0, 2), b.next_obs.flatten::<1>(0, 2)),
            (a.actions.flatten::<1>(0, 1), b.actions.flatten::<1>(0, 1)),
            (a.reward.clone().flatten::<1>(0, 1), b.reward.flatten::<1>(0, 1)),
            (a.terminated, b.terminated),
            (a.layout.unwrap().flatten::<1>(0, 1), b.layout.unwrap().flatten::<1>(0, 1)),
            (a.expert.clone().unwrap().flatten::<1>(0, 1), b.expert.unwrap().flatten::<1>(0, 1)),
            // The expert's actions stay with their row.
            (a.expert.unwrap().narrow(1, 0, 1).flatten::<1>(0, 1), a.reward.narrow(1, 0, 1).flatten::<1>(0, 1) + 0.5),
        ];
        for (k, (x, y)) in pairs.into_iter().enumerate() {
            let (x, y) = (x.try_into_vec_as::<f32>().unwrap(), y.try_into_vec_as::<f32>().unwrap());
            assert_eq!(x, y, "step {t}, field {k}");
        }
        // Every stored row of seed 1 can come back (the batch is large): the wrap-around kept
        // the newest 10 of that seed's transitions.
        if t == 6 {
            let rewards = split.sample(2000).reward.try_into_vec_as::<f32>().unwrap();
            let seed1: Vec<f32> = rewards[2000 * n..].to_vec();
            for v in [504.0, 507.0, 604.0, 607.0] {
                assert!(seed1.contains(&v), "{v} never sampled");
            }
            assert!(seed1.iter().all(|&v| v >= 406.0 && (v as i64 % 100) >= 4), "only seed 1's newest 10 rows");
        }
    }
}

#[test]
fn stacked_linear_is_one_linear_layer_per_group() {
    let dev = cpu();
    let layer = StackedLinear::new(3, 4, 2, &dev);
    let x = Tensor::<3>::random([3, 5, 4], burn::tensor::Distribution::Default, &dev);
    let y = layer.forward(x.clone()).try_into_vec_as::<f32>().unwrap();
    let w = layer.weight.val().try_into_vec_as::<f32>().unwrap();
    let b = layer.bias.val().try_into_vec_as::<f32>().unwrap();
    let x = x.try_into_vec_as::<f32>().unwrap();
    for g in 0..3 {
        for r in 0..5 {
            for o in 0..2 {
                let want: f32 =
                    (0..4).map(|i| x[(g * 5 + r) * 4 + i] * w[(g * 4 + i) * 2 + o]).sum::<f32>() + b[g * 2 + o];
                assert!((y[(g * 5 + r) * 2 + o] - want).abs() < 1e-5);
            }
        }
    }
    // Kaiming uniform bound sqrt(3) * gain / sqrt(fan_in) = 1 / sqrt(4).
    assert!(w.iter().all(|v| v.abs() <= 0.5 + 1e-6));
}

#[test]
fn soft_update_moves_tau_of_the_way() {
    let dev = cpu();
    let online = StackedLinear::new(2, 3, 3, &dev);
    let target = StackedLinear::new(2, 3, 3, &dev);
    let (w_o, w_t) =
        (online.weight.val().try_into_vec_as::<f32>().unwrap(), target.weight.val().try_into_vec_as::<f32>().unwrap());
    let mixed = target.soft_update(&online, 0.25).weight.val().try_into_vec_as::<f32>().unwrap();
    for k in 0..w_o.len() {
        assert!((mixed[k] - (0.25 * w_o[k] + 0.75 * w_t[k])).abs() < 1e-6);
    }
}

#[test]
fn sampling_follows_the_probabilities() {
    let dev = cpu();
    dev.seed(3);
    let p: Vec<f32> = (0..2000).flat_map(|_| [0.0, 0.25, 0.0, 0.75, 0.0]).collect();
    let u = SeedStreams::new(&[3], Purpose::Learner).uniform([1, 2000, 1], &dev);
    let a = sample(Tensor::from_data(TensorData::new(p, [1, 2000, 5]), &dev), u).try_into_vec_as::<f32>().unwrap();
    assert!(a.iter().all(|&v| v == 1.0 || v == 3.0), "only actions with mass");
    let share = a.iter().filter(|&&v| v == 3.0).count() as f32 / 2000.0;
    assert!((share - 0.75).abs() < 0.04, "share of action 3: {share}");
    let oh = one_hot(Tensor::<2>::from_data(TensorData::new(vec![2.0, 0.0], [2, 1]), &dev), 3)
        .try_into_vec_as::<f32>()
        .unwrap();
    assert_eq!(oh, vec![0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
}

#[test]
fn updates_fit_the_critics_on_a_fixed_batch() {
    let dev = cpu();
    dev.seed(5);
    let (n, d) = (3, 27);
    let mut buf = ReplayBuffer::new(512, n, d, SeedStreams::new(&[5], Purpose::Replay), &dev);
    let mut env = batch(&uav_marl::config::Config::paper(), 256, 1, uav_marl::env::Engine::Fused);
    let mut rng = uav_marl::rng::SplitMix64::new(2);
    let mut obs = env.observe();
    for _ in 0..2 {
        let a = random_actions(&mut rng, &dev, 256, n);
        let out = env.step(a.clone());
        buf.push(&Batch::transition(obs, a, &out));
        obs = out.obs;
    }
    let fixed = buf.sample(256);
    let mut learner = Masac::new(MasacConfig::default(), StateView::observations(n, d), false, 0, &dev);
    let first = learner.update(&fixed).critic_loss.into_scalar::<f32>();
    let mut last = first;
    for _ in 0..60 {
        let s = learner.update(&fixed);
        last = s.critic_loss.into_scalar::<f32>();
        assert!(last.is_finite() && s.actor_loss.unwrap().into_scalar::<f32>().is_finite());
    }
    assert!(last < 0.5 * first, "critic loss went from {first} to {last}");
    let greedy = learner.act(fixed.obs, false).try_into_vec_as::<i64>().unwrap();
    assert!(greedy.iter().all(|a| (0..5).contains(a)));
}

#[test]
fn imitation_fits_the_oracles_actions_on_a_fixed_batch() {
    use uav_marl::oracle::{OraclePolicy, Policy};
    let dev = cpu();
    dev.seed(6);
    let (n, d) = (3, 27);
    let mut buf = ReplayBuffer::new(512, n, d, SeedStreams::new(&[6], Purpose::Replay), &dev).keeping_expert();
    let mut env = batch(&uav_marl::config::Config::paper(), 256, 1, uav_marl::env::Engine::Fused);
    let mut rng = uav_marl::rng::SplitMix64::new(3);
    let mut obs = env.observe();
    for _ in 0..2 {
        let labels = OraclePolicy.act(&env, &obs);
        let a = random_actions(&mut rng, &dev, 256, n);
        let out = env.step(a.clone());
        buf.push(&Batch::transition(obs, a, &out).with_expert(Some(labels)));
        obs = out.obs;
    }
    let fixed = buf.sample(256);
    let labels = fixed.expert.clone().unwrap().try_into_vec_as::<f32>().unwrap();
    let taken = fixed.actions.clone().try_into_vec_as::<f32>().unwrap();
    assert_ne!(labels, taken, "the labels are the oracle's, not the actions taken");
    let agreement = |learner: &Masac| {
        let greedy = learner.act(fixed.obs.clone(), false).try_into_vec_as::<i64>().unwrap();
        greedy.iter().zip(&labels).filter(|(g, l)| **g as f32 == **l).count() as f32 / labels.len() as f32
    };
    let mut learner = Masac::new(MasacConfig::default(), StateView::observations(n, d), false, 0, &dev);
    let before = agreement(&learner);
    let first = learner.imitate(&fixed);
    let (first_ce, alpha) = (first.actor_loss.unwrap().into_scalar::<f32>(), first.alpha.unwrap().into_scalar::<f32>());
    let mut last_ce = first_ce;
    for _ in 0..150 {
        let s = learner.imitate(&fixed);
        last_ce = s.actor_loss.unwrap().into_scalar::<f32>();
        assert!(s.critic_loss.into_scalar::<f32>().is_finite());
        assert_eq!(s.alpha.unwrap().into_scalar::<f32>(), alpha, "imitation holds the temperature");
    }
    let after = agreement(&learner);
    assert!(last_ce < 0.5 * first_ce, "cross-entropy (summed over 3 UAVs) went from {first_ce} to {last_ce}");
    assert!(before < 0.4 && after > 0.8, "greedy agreement with the oracle: {before} before, {after} after");
}

#[test]
fn checkpoint_round_trip_and_clear_errors() {
    let dev = cpu();
    dev.seed(8);
    let (n, d) = (3, 27);
    let mut env = batch(&uav_marl::config::Config::paper(), 64, 1, uav_marl::env::Engine::Fused);
    let obs = env.observe();
    let a = random_actions(&mut uav_marl::rng::SplitMix64::new(4), &dev, 64, n);
    let out = env.step(a.clone());
    let step = Batch::transition(obs.clone(), a, &out);
    let mut learner = Masac::new(MasacConfig::default(), StateView::observations(n, d), false, 0, &dev);
    for _ in 0..3 {
        learner.update(&step);
    }
    let dir = tempfile::tempdir().unwrap();
    learner.save(dir.path()).unwrap();
    let mut restored = Masac::new(MasacConfig::default(), StateView::observations(n, d), false, 0, &dev)
        .load(dir.path(), false)
        .unwrap();
    let p = |m: &Masac| m.probs(obs.clone()).try_into_vec_as::<f32>().unwrap();
    assert_eq!(p(&learner), p(&restored), "save -> load gives the same policy");
    let policy_only = Masac::new(MasacConfig::default(), StateView::observations(n, d), false, 0, &dev)
        .load(dir.path(), true)
        .unwrap();
    assert_eq!(p(&learner), p(&policy_only), "the policy alone loads for evaluation");
    // Both go on identically: the optimizer state came back too, and the restored learner trains.
    Learner::streams(&learner).restart(&[9]);
    let a1 = learner.update(&step).critic_loss.into_scalar::<f32>();
    Learner::streams(&restored).restart(&[9]);
    let a2 = restored.update(&step).critic_loss.into_scalar::<f32>();
    assert_eq!(a1, a2);
    assert_eq!(p(&learner), p(&restored));
    let before = p(&restored);
    restored.update(&step);
    assert_ne!(before, p(&restored), "a restored learner still learns");
    // Missing and corrupt files are clear errors.
    let e = format!(
        "{:#}",
        Masac::new(MasacConfig::default(), StateView::observations(n, d), false, 0, &dev)
            .load(std::path::Path::new("/no/such/ckpt"), false)
            .err()
            .unwrap()
    );
    assert!(e.contains("checkpoint file /no/such/ckpt/actor.bpk is missing"), "{e}");
    std::fs::write(dir.path().join("critic.bpk"), b"not a burnpack").unwrap();
    let e = format!(
        "{:#}",
        Masac::new(MasacConfig::default(), StateView::observations(n, d), false, 0, &dev)
            .load(dir.path(), false)
            .err()
            .unwrap()
    );
    assert!(e.contains("cannot load checkpoint file") && e.contains("critic.bpk"), "{e}");
}

/// Observations `[rows, D]` of `layout` with random values and random 0/1 flags (each entity's
/// last value), from `seed`.
fn entity_obs(layout: uav_marl::algo::attention::ObsLayout, rows: usize, seed: u64) -> Vec<f32> {
    let mut rng = uav_marl::rng::SplitMix64::new(seed);
    let d = layout.dim();
    let mut flags = vec![false; d];
    let mut at = 6;
    for (count, dim) in [(layout.m, 3), (layout.n - 1, layout.uav_dim()), (layout.k, 4)] {
        for _ in 0..count {
            flags[at + dim - 1] = true;
            at += dim;
        }
    }
    (0..rows * d).map(|x| if flags[x % d] { f32::from(rng.below(3) > 0) } else { 2.0 * rng.uniform() - 1.0 }).collect()
}

/// The attention actor's logits of observations `v` of `layout` (`[rows, D]`, flat).
fn actor_logits(
    net: &uav_marl::algo::attention::EntityAttention,
    layout: uav_marl::algo::attention::ObsLayout,
    v: &[f32],
    dev: &burn::tensor::Device,
) -> Vec<f32> {
    let d = layout.dim();
    let x = Tensor::from_data(TensorData::new(v.to_vec(), [v.len() / d, d]), dev);
    net.logits(x, layout).try_into_vec_as::<f32>().unwrap()
}

/// `obs` (rows of `d` values) with the 3 blocks of `dim` values from `start` of every row
/// reordered: block `to` gets block `order[to]`.
fn permute_blocks(obs: &[f32], d: usize, start: usize, dim: usize, order: [usize; 3]) -> Vec<f32> {
    let mut out = obs.to_vec();
    for (row, orig) in out.chunks_exact_mut(d).zip(obs.chunks_exact(d)) {
        for (to, from) in order.into_iter().enumerate() {
            row[start + dim * to..start + dim * (to + 1)]
                .copy_from_slice(&orig[start + dim * from..start + dim * (from + 1)]);
        }
    }
    out
}

#[test]
fn the_attention_actor_ignores_slot_order_and_masked_entities() {
    use uav_marl::algo::attention::{EntityAttention, ObsLayout};
    let dev = cpu();
    dev.seed(9);
    let layout = ObsLayout { n: 4, m: 3, k: 2, neighbour_state: false };
    let (rows, d) = (64, layout.dim());
    assert_eq!(d, 8 + 9 + 9 + 8);
    let net = EntityAttention::actor(layout, 32, uav_marl::algo::attention::TaskRelations::Off, &dev);
    let obs = entity_obs(layout, rows, 1);
    let logits = |v: &[f32]| actor_logits(&net, layout, v, &dev);
    let base = logits(&obs);
    // Reorder the tasks (blocks of 3 from 6) and the other UAVs (blocks of 3 from 15) of every row.
    let permuted = permute_blocks(&permute_blocks(&obs, d, 6, 3, [2, 0, 1]), d, 15, 3, [1, 2, 0]);
    assert_ne!(permuted, obs);
    for (a, b) in base.iter().zip(logits(&permuted)) {
        assert!((a - b).abs() < 1e-5, "permuting slots changed a logit: {a} vs {b}");
    }
    // A masked entity's values (a closed task, an unsensed UAV or obstacle) change nothing; an
    // open one's do.
    let (mut masked, mut open) = (obs.clone(), obs.clone());
    let mut changed_masked = 0;
    for (row_m, row_o) in masked.chunks_exact_mut(d).zip(open.chunks_exact_mut(d)) {
        for task in 0..3 {
            let at = 6 + 3 * task;
            if row_m[at + 2] == 0.0 {
                row_m[at] += 0.7;
                changed_masked += 1;
            } else {
                row_o[at] += 0.7;
            }
        }
    }
    assert!(changed_masked > 0);
    for (a, b) in base.iter().zip(logits(&masked)) {
        assert!((a - b).abs() < 1e-5, "a closed task's offset changed a logit: {a} vs {b}");
    }
    assert!(base.iter().zip(logits(&open)).any(|(a, b)| (a - b).abs() > 1e-4), "open tasks matter");
    // The same weights serve any team: 1 UAV, no obstacle, and 10 UAVs, 10 tasks, 4 obstacles.
    for other in [
        ObsLayout { n: 1, m: 2, k: 0, neighbour_state: false },
        ObsLayout { n: 10, m: 10, k: 4, neighbour_state: false },
    ] {
        let v = entity_obs(other, 8, 2);
        let out = net.logits(Tensor::from_data(TensorData::new(v, [8, other.dim()]), &dev), other);
        assert_eq!(out.dims(), [8, 5]);
        assert!(out.try_into_vec_as::<f32>().unwrap().iter().all(|x| x.is_finite()));
    }
}

/// With `sensing.neighbour_state` the actor's UAV entities have 6 values: a sensed UAV's
/// velocity and working flag move the logits, an unsensed one's do not, and the UAVs' order
/// still does not matter.
#[test]
fn the_neighbour_state_actor_reads_the_sensed_uavs_velocity_and_working_flag() {
    use uav_marl::algo::attention::{EntityAttention, ObsLayout};
    let dev = cpu();
    dev.seed(13);
    let layout = ObsLayout { n: 4, m: 3, k: 2, neighbour_state: true };
    let (rows, d) = (64, layout.dim());
    assert_eq!((layout.uav_dim(), d), (6, 8 + 9 + 18 + 8));
    let net = EntityAttention::actor(layout, 32, uav_marl::algo::attention::TaskRelations::Off, &dev);
    let obs = entity_obs(layout, rows, 4);
    let logits = |v: &[f32]| actor_logits(&net, layout, v, &dev);
    let base = logits(&obs);
    let permuted = permute_blocks(&obs, d, 15, 6, [2, 0, 1]);
    assert_ne!(permuted, obs);
    assert!(base.iter().zip(logits(&permuted)).all(|(a, b)| (a - b).abs() < 1e-5), "the UAVs' order changed a logit");
    // The velocity (values 2, 3) and the working flag (4) of each other UAV.
    let (mut unsensed, mut sensed) = (obs.clone(), obs.clone());
    for (row_u, row_s) in unsensed.chunks_exact_mut(d).zip(sensed.chunks_exact_mut(d)) {
        for uav in 0..3 {
            let at = 15 + 6 * uav;
            let row = if row_u[at + 5] == 0.0 { &mut *row_u } else { &mut *row_s };
            row[at + 2] += 0.5;
            row[at + 3] -= 0.5;
            row[at + 4] = 1.0 - row[at + 4];
        }
    }
    assert_ne!(unsensed, obs);
    assert!(base.iter().zip(logits(&unsensed)).all(|(a, b)| (a - b).abs() < 1e-5), "an unsensed UAV's state mattered");
    assert!(base.iter().zip(logits(&sensed)).any(|(a, b)| (a - b).abs() > 1e-4), "a sensed UAV's state did not matter");
}

/// `relate_tasks` by hand: UAV i sees task 0 at (0.3, 0.4) L (0.5 away) and task 1 at (0, -0.1)
/// (0.1 away); teammate A at (0.3, 0) is 0.4 from task 0 and 0.316 from task 1, B at (0, 0.5)
/// 0.316 and 0.6, and C on task 0 is not sensed. With the neighbours' state A holds its task
/// (working flag 0), so only B counts.
#[test]
fn the_task_relations_are_what_a_greedy_matching_reads_by_hand() {
    use uav_marl::algo::attention::relate_tasks;
    let dev = cpu();
    let tasks = Tensor::<3>::from_data(TensorData::new(vec![0.3f32, 0.4, 1.0, 0.0, -0.1, 1.0], [1, 2, 3]), &dev);
    let near = |got: Tensor<3>, want: &[f32], what: &str| common::updates::assert_near(&values(got), want, 1e-5, what);
    let (gap0, gap1) = ((0.1f32.sqrt() - 0.5) * 4.0, (0.1f32.sqrt() - 0.1) * 4.0);
    // Offset, share of nearer teammates c / (1 + c), none nearer, gap, open flag.
    let plain = vec![0.3f32, 0.0, 1.0, 0.0, 0.5, 1.0, 0.3, 0.4, 0.0];
    let plain = Tensor::<3>::from_data(TensorData::new(plain, [1, 3, 3]), &dev);
    let want = [0.3, 0.4, 2.0 / 3.0, 0.0, gap0, 1.0, 0.0, -0.1, 0.0, 1.0, gap1, 1.0];
    near(relate_tasks(tasks.clone(), Some(&plain), false), &want, "the paper's observation");
    // Offset, velocity, working flag, sensed flag.
    let state = vec![0.3f32, 0.0, 0.2, 0.0, 0.0, 1.0, 0.0, 0.5, 0.0, 0.0, 1.0, 1.0, 0.3, 0.4, 0.0, 0.0, 1.0, 0.0];
    let state = Tensor::<3>::from_data(TensorData::new(state, [1, 3, 6]), &dev);
    let want = [0.3, 0.4, 0.5, 0.0, gap0, 1.0, 0.0, -0.1, 0.0, 1.0, 1.0, 1.0]; // B 0.5 farther: the cap
    near(relate_tasks(tasks.clone(), Some(&state), false), &want, "the neighbours' state");
    // No teammate: none nearer, the gap at its cap.
    near(relate_tasks(tasks, None, false), &[0.3, 0.4, 0.0, 1.0, 1.0, 1.0, 0.0, -0.1, 0.0, 1.0, 1.0, 1.0], "alone");
}

/// `relate_tasks` with the claims by hand, on the scene above: each UAV's own nearest open
/// task is its claim. UAV i's is task 1 (0.1 away), A's task 1 (0.316), B's task 0 (0.316).
/// Task 0 has both A and B nearer than i, and B claims it; when B holds a task (working flag 0)
/// only A counts, and A claims task 1, so nobody nearer claims task 0. With task 1 closed,
/// every UAV's nearest open task is task 0.
#[test]
fn the_task_claims_are_a_greedy_matchings_first_round_by_hand() {
    use uav_marl::algo::attention::relate_tasks;
    let dev = cpu();
    let tensor = |v: Vec<f32>, shape: [usize; 3]| Tensor::<3>::from_data(TensorData::new(v, shape), &dev);
    let tasks = tensor(vec![0.3, 0.4, 1.0, 0.0, -0.1, 1.0], [1, 2, 3]);
    let near = |got: Tensor<3>, want: &[f32], what: &str| common::updates::assert_near(&values(got), want, 1e-5, what);
    let (gap0, gap1) = ((0.1f32.sqrt() - 0.5) * 4.0, (0.1f32.sqrt() - 0.1) * 4.0);
    let plain = tensor(vec![0.3, 0.0, 1.0, 0.0, 0.5, 1.0, 0.3, 0.4, 0.0], [1, 3, 3]);
    // Offset, share, none nearer, gap, own claim, claimed by a nearer teammate, open flag.
    let want = [0.3, 0.4, 2.0 / 3.0, 0.0, gap0, 0.0, 1.0, 1.0, 0.0, -0.1, 0.0, 1.0, gap1, 1.0, 0.0, 1.0];
    near(relate_tasks(tasks.clone(), Some(&plain), true), &want, "the paper's observation");
    // A free, B holding its task: A is nearer to task 0 by 0.1 but claims task 1.
    let state = vec![0.3f32, 0.0, 0.2, 0.0, 1.0, 1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0, 0.3, 0.4, 0.0, 0.0, 1.0, 0.0];
    let want = [0.3, 0.4, 0.5, 0.0, -0.4, 0.0, 0.0, 1.0, 0.0, -0.1, 0.0, 1.0, gap1, 1.0, 0.0, 1.0];
    near(relate_tasks(tasks.clone(), Some(&tensor(state, [1, 3, 6])), true), &want, "B holding");
    let closed = tensor(vec![0.3, 0.4, 1.0, 0.0, -0.1, 0.0], [1, 2, 3]);
    let want = [0.3, 0.4, 2.0 / 3.0, 0.0, gap0, 1.0, 1.0, 1.0, 0.0, -0.1, 0.0, 1.0, gap1, 0.0, 0.0, 0.0];
    near(relate_tasks(closed, Some(&plain), true), &want, "task 1 closed");
    near(
        relate_tasks(tasks, None, true),
        &[0.3, 0.4, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0, -0.1, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0],
        "alone",
    );
}

/// With task relations (and with the claims) the actor still ignores the order of tasks and
/// other UAVs and an unsensed UAV, and a sensed teammate's position moves the logits; the kind
/// is read off the weights.
#[test]
fn the_relational_actor_ignores_slot_order_and_unsensed_uavs() {
    use uav_marl::algo::attention::TaskRelations;
    for kind in [TaskRelations::Off, TaskRelations::Nearer, TaskRelations::Claims] {
        relational_actor_invariances(kind);
    }
}

/// The invariances of [`the_relational_actor_ignores_slot_order_and_unsensed_uavs`] for `kind`.
fn relational_actor_invariances(kind: uav_marl::algo::attention::TaskRelations) {
    use uav_marl::algo::attention::{EntityAttention, ObsLayout};
    let dev = cpu();
    dev.seed(17);
    let layout = ObsLayout { n: 4, m: 3, k: 2, neighbour_state: false };
    let d = layout.dim();
    let net = EntityAttention::actor(layout, 32, kind, &dev);
    assert_eq!(net.task_relations(), kind);
    let obs = entity_obs(layout, 64, 5);
    let logits = |v: &[f32]| actor_logits(&net, layout, v, &dev);
    let base = logits(&obs);
    let permuted = permute_blocks(&permute_blocks(&obs, d, 6, 3, [1, 2, 0]), d, 15, 3, [2, 0, 1]);
    assert_ne!(permuted, obs);
    assert!(base.iter().zip(logits(&permuted)).all(|(a, b)| (a - b).abs() < 1e-5), "the slots' order changed a logit");
    let (mut unsensed, mut sensed) = (obs.clone(), obs.clone());
    for (row_u, row_s) in unsensed.chunks_exact_mut(d).zip(sensed.chunks_exact_mut(d)) {
        for uav in 0..3 {
            let at = 15 + 3 * uav;
            let row = if row_u[at + 2] == 0.0 { &mut *row_u } else { &mut *row_s };
            row[at] *= -0.5;
            row[at + 1] += 0.3;
        }
    }
    assert_ne!(unsensed, obs);
    assert!(base.iter().zip(logits(&unsensed)).all(|(a, b)| (a - b).abs() < 1e-5), "an unsensed UAV mattered");
    assert!(base.iter().zip(logits(&sensed)).any(|(a, b)| (a - b).abs() > 1e-4), "a sensed UAV did not matter");
}

/// `EntityAttention::attend` moves the key and value layers off the entities; the head it
/// computes is the textbook one: every entity's key `e K + b_K` and value `e V + b_V`, the
/// masked softmax of the scaled query-key scores, the weighted sum of the values (zero for a set
/// whose entities are all masked out).
#[test]
fn the_attention_head_is_the_textbook_one() {
    use burn::tensor::activation::{relu, softmax};
    use uav_marl::algo::attention::{EntityAttention, MASKED, OWN_HEAD, OWN_TAIL, ObsLayout};
    let dev = cpu();
    dev.seed(11);
    let layout = ObsLayout { n: 4, m: 3, k: 2, neighbour_state: false };
    let (rows, d, width) = (48, layout.dim(), 16);
    let net = EntityAttention::actor(layout, width, uav_marl::algo::attention::TaskRelations::Off, &dev);
    let mut obs = entity_obs(layout, rows, 3);
    // Row 0: every task closed, every UAV and obstacle unsensed.
    for (start, count, dim) in [(6, 3, 3), (15, 3, 3), (24, 2, 4)] {
        for j in 0..count {
            obs[start + j * dim + dim - 1] = 0.0;
        }
    }
    let x = Tensor::<2>::from_data(TensorData::new(obs, [rows, d]), &dev);
    let l = net.layers();
    let key_bias = values(l.key.bias.as_ref().unwrap().val());
    assert!(key_bias.iter().any(|b| b.abs() > 1e-3), "the key bias is not zero: the test sees it cancel");
    let own = Tensor::cat(vec![x.clone().narrow(1, 0, OWN_HEAD), x.clone().narrow(1, d - OWN_TAIL, OWN_TAIL)], 1);
    let me = relu(l.own.forward(own));
    let q = l.query.forward(me.clone()).reshape([rows, 1, width]);
    let mut parts = vec![me.clone()];
    for (span, embed) in layout.spans().into_iter().zip(l.sets) {
        let feats = x.clone().narrow(1, span.start, span.count * span.dim).reshape([rows * span.count, span.dim]);
        let mask = feats.clone().narrow(1, span.dim - 1, 1).reshape([rows, span.count, 1]);
        let e = relu(embed.forward(feats));
        let keys = l.key.forward(e.clone()).reshape([rows, span.count, width]);
        let vals = l.value.forward(e).reshape([rows, span.count, width]);
        let scores = (q.clone() * keys).sum_dim(2) / (width as f32).sqrt();
        let scores = scores.mask_fill(mask.clone().equal_elem(0.0), MASKED);
        let w = softmax(scores, 1) * mask;
        parts.push((w * vals).sum_dim(1).reshape([rows, width]));
    }
    let textbook = values(l.out.forward(relu(l.hidden.forward(Tensor::cat(parts, 1)))));
    let got = values(net.logits(x, layout));
    for (i, (a, b)) in got.iter().zip(&textbook).enumerate() {
        assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "logit {i}: {a} against the textbook head's {b}");
    }
    // The fully masked row's summaries are zero: its logits are the head on its own embedding.
    let alone = Tensor::cat(vec![me.narrow(0, 0, 1), Tensor::zeros([1, 3 * width], &dev)], 1);
    let alone = values(l.out.forward(relu(l.hidden.forward(alone))));
    for (a, b) in got[..5].iter().zip(alone) {
        assert!((a - b).abs() < 1e-5, "a row with nothing to attend to: {a} against {b}");
    }
}

/// A scenario of `n` UAVs, `m` tasks and `k` obstacles on the paper's constants.
fn scene(n: usize, m: usize, k: usize) -> uav_marl::env::EnvParams {
    let mut cfg = uav_marl::config::Config::paper();
    (cfg.scenario.uavs, cfg.scenario.tasks, cfg.scenario.obstacles) = (n, m, k);
    cfg.env_params().unwrap()
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().unwrap()
}

#[test]
fn the_attention_critics_see_every_uav_and_obstacle_by_hand() {
    use uav_marl::algo::critic_state::CriticState;
    use uav_marl::algo::nets::others_index;
    let dev = cpu();
    let p = scene(2, 1, 1);
    let view = StateView::new(CriticState::Entities, &p);
    let d = p.obs_dim();
    assert_eq!(d, 18);
    // UAV 0 at (0.1, 0.2) L, working; UAV 1 at (0.6, 0.7) L, flying left, holding a task. The
    // other-UAV and obstacle slots of the observations hold values the critics must not read
    // (they see everything from the absolute positions and the layout row).
    let uav0 = [0.1, 0.2, 0.5, -0.5, 1.0, 0.0, 0.3, 0.1, 1.0, 0.9, 0.9, 1.0, 0.8, 0.8, 0.8, 0.0, 0.4, 0.2];
    let uav1 = [0.6, 0.7, -1.0, 0.0, 0.0, 0.0, -0.2, -0.4, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.9, 0.2];
    let obs = Tensor::from_data(TensorData::new([uav0, uav1].concat(), [1, 2, d]), &dev);
    // Layout row (metres): UAV starts, the task, the obstacle (500, 400) of radius 50, the base.
    let row = vec![0.0, 0.0, 0.0, 0.0, 400.0, 300.0, 500.0, 400.0, 50.0, 0.0, 0.0];
    assert_eq!(row.len(), p.layout_len());
    let layout = Tensor::from_data(TensorData::new(row, [1, p.layout_len()]), &dev);
    let actions = Tensor::from_data(TensorData::new(vec![3.0f32, 1.0], [1, 2]), &dev);
    let sets = view.entity_sets(&obs, &layout, actions, &others_index(2, &dev));
    let near = |got: Vec<f32>, want: &[f32], what: &str| {
        assert_eq!(got.len(), want.len(), "{what}");
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{what}: {got:?} against {want:?}");
        }
    };
    // Rows: UAV 0, then UAV 1.
    near(values(sets.own), &[0.1, 0.2, 0.5, -0.5, 1.0, 0.0, 0.4, 0.2, 0.6, 0.7, -1.0, 0.0, 0.0, 0.0, 0.9, 0.2], "own");
    near(values(sets.tasks.unwrap()), &[0.3, 0.1, 1.0, -0.2, -0.4, 1.0], "tasks");
    // The other UAV: offset, velocity, working flag, one-hot action, alive flag.
    near(
        values(sets.uavs.unwrap()),
        &[
            0.5, 0.5, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, // UAV 1 seen from UAV 0, action 1
            -0.5, -0.5, 0.5, -0.5, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, // UAV 0 seen from UAV 1, action 3
        ],
        "other UAVs",
    );
    let keep_out = (50.0 + p.buffer) / 1000.0;
    near(values(sets.obstacles.unwrap()), &[0.4, 0.2, keep_out, 1.0, -0.1, -0.3, keep_out, 1.0], "obstacles");
}

#[test]
fn the_attention_critics_ignore_the_order_of_uavs_and_obstacles_and_crashed_uavs() {
    use uav_marl::algo::attention::AttentionCritics;
    use uav_marl::algo::critic_state::CriticState;
    use uav_marl::algo::nets::others_index;
    let dev = cpu();
    dev.seed(12);
    let (n, m, k, b) = (4, 3, 2, 16);
    let p = scene(n, m, k);
    let view = StateView::new(CriticState::Entities, &p);
    let d = p.obs_dim();
    let mut rng = uav_marl::rng::SplitMix64::new(4);
    // Observations with 0/1 working and crashed flags (UAV 3 crashed in every row), task flags.
    let mut obs: Vec<f32> = (0..b * n * d).map(|_| rng.uniform()).collect();
    for (r, o) in obs.chunks_exact_mut(d).enumerate() {
        o[4] = f32::from(rng.below(2) == 1);
        o[5] = f32::from(r % n == 3);
        for task in 0..m {
            o[6 + 3 * task + 2] = f32::from(rng.below(3) > 0);
        }
    }
    let row_len = p.layout_len();
    let layout: Vec<f32> = (0..b * row_len).map(|_| 1000.0 * rng.uniform()).collect();
    let actions: Vec<f32> = (0..b * n).map(|_| rng.below(5) as f32).collect();
    let critics = AttentionCritics::new(32, &dev);
    let others = others_index(n, &dev);
    let q = |obs: &[f32], layout: &[f32], actions: &[f32]| {
        let obs = Tensor::from_data(TensorData::new(obs.to_vec(), [b, n, d]), &dev);
        let layout = Tensor::from_data(TensorData::new(layout.to_vec(), [b, row_len]), &dev);
        let actions = Tensor::from_data(TensorData::new(actions.to_vec(), [b, n]), &dev);
        let out = critics.forward(view.entity_sets(&obs, &layout, actions, &others), n);
        assert_eq!(out.dims(), [2 * n, b, 5]);
        values(out)
    };
    let base = q(&obs, &layout, &actions);
    // Twin t of UAV i, row r: value a at ((t n + i) b + r) 5 + a.
    let at = |t: usize, i: usize, r: usize| ((t * n + i) * b + r) * 5;
    // UAVs 1, 2, 3 renumbered as 2, 3, 1 (observations and actions together).
    let order = [0, 3, 1, 2]; // new slot j holds old UAV order[j]
    let (mut obs_p, mut act_p) = (obs.clone(), actions.clone());
    for r in 0..b {
        for (j, &i) in order.iter().enumerate() {
            obs_p[(r * n + j) * d..(r * n + j + 1) * d].copy_from_slice(&obs[(r * n + i) * d..(r * n + i + 1) * d]);
            act_p[r * n + j] = actions[r * n + i];
        }
    }
    let permuted = q(&obs_p, &layout, &act_p);
    for t in 0..2 {
        for (j, &i) in order.iter().enumerate() {
            for r in 0..b {
                for a in 0..5 {
                    let (x, y) = (base[at(t, i, r) + a], permuted[at(t, j, r) + a]);
                    assert!((x - y).abs() < 1e-5, "UAV {i} renumbered {j}: {x} vs {y}");
                }
            }
        }
    }
    // The two obstacles swapped in every layout row.
    let mut layout_p = layout.clone();
    for row in layout_p.chunks_exact_mut(row_len) {
        let first = 2 * n + 2 * m;
        let (a, rest) = row[first..first + 6].split_at_mut(3);
        a.swap_with_slice(rest);
    }
    for (x, y) in base.iter().zip(q(&obs, &layout_p, &actions)) {
        assert!((x - y).abs() < 1e-5, "swapping obstacles changed a value: {x} vs {y}");
    }
    // The crashed UAV 3's position, velocity and action change nothing for the others; a
    // working UAV's do.
    let (mut obs_c, mut act_c, mut act_w) = (obs.clone(), actions.clone(), actions.clone());
    for r in 0..b {
        obs_c[(r * n + 3) * d] += 0.3;
        obs_c[(r * n + 3) * d + 2] -= 0.5;
        act_c[r * n + 3] = (actions[r * n + 3] + 1.0) % 5.0;
        act_w[r * n + 1] = (actions[r * n + 1] + 1.0) % 5.0;
    }
    let crashed = q(&obs_c, &layout, &act_c);
    let moved = q(&obs, &layout, &act_w);
    for t in 0..2 {
        for i in 0..3 {
            for r in 0..b {
                for a in 0..5 {
                    let (x, y) = (base[at(t, i, r) + a], crashed[at(t, i, r) + a]);
                    assert!((x - y).abs() < 1e-5, "the crashed UAV changed UAV {i}'s value: {x} vs {y}");
                }
            }
        }
    }
    let changed = (0..b * 5).any(|x| (base[at(0, 0, 0) + x] - moved[at(0, 0, 0) + x]).abs() > 1e-4);
    assert!(changed, "UAV 1's action matters to UAV 0's critic");
}

#[test]
fn stacked_mlps_load_from_checkpoint_files_of_before_their_wrapper() {
    use burn::module::Module;
    use uav_marl::algo::mlp_or_attention::Critics;
    use uav_marl::algo::nets::StackedMlp;
    let dev = cpu();
    dev.seed(3);
    let dir = tempfile::tempdir().unwrap();
    // Before 2026-12-18 critic.bpk held the bare stacked MLPs (keys without "Mlp.").
    let old = StackedMlp::per_agent(6, 3, false, 20, 16, 5, &dev);
    old.clone().save_file(dir.path().join("critic.bpk")).unwrap();
    Critics::Mlp(old.clone()).save_file(dir.path().join("wrapped.bpk")).unwrap();
    let x = Tensor::<3>::ones([6, 2, 20], &dev);
    let want = values(old.forward(x.clone()));
    for name in ["critic", "wrapped"] {
        let fresh = Critics::Mlp(StackedMlp::per_agent(6, 3, false, 20, 16, 5, &dev));
        let Critics::Mlp(loaded) = fresh.load(dir.path(), name).unwrap() else { unreachable!() };
        assert_eq!(values(loaded.forward(x.clone())), want, "{name}.bpk");
    }
    // Other shapes are still an error that names the file.
    let wider = Critics::Mlp(StackedMlp::per_agent(6, 3, false, 20, 32, 5, &dev));
    let err = format!("{:#}", wider.load(dir.path(), "critic").err().unwrap());
    assert!(err.contains("critic.bpk"), "{err}");
}
