//! The host passes of the CPU backends against burn's autodiff: the stacked MLPs' forward and
//! backward (`kernels/cpu_mlp.rs`), and MA-SAC's and VDN's updates on the host
//! (`kernels/cpu_masac.rs`, `kernels/cpu_vdn.rs`) against the same updates as tensor ops, on
//! ndarray and flex (both read in place).

mod common;

use burn::optim::GradientsParams;
use burn::tensor::{Distribution, Tensor};
use common::updates::*;
use common::*;
use uav_marl::algo::Learner;
use uav_marl::algo::critic_state::{CriticState, StateView};
use uav_marl::algo::kernels::cpu_mlp::{Activations, StackGrads, backward, forward};
use uav_marl::algo::masac::{GradientEngine, MasacConfig, Objective};
use uav_marl::algo::nets::StackedMlp;
use uav_marl::algo::vdn::{Vdn, VdnConfig};
use uav_marl::config::Config;
use uav_marl::replay::Batch;

/// Forward values and every parameter's gradient of `sum(forward(x) * up)` for stacks with a
/// network per group and with networks shared by 3 agents (id inputs), host against autodiff.
#[test]
fn host_mlp_passes_match_autodiff() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    for (name, dev) in cpu_devices() {
        for agents in [1, 3] {
            dev.seed(11);
            let ad = dev.clone().autodiff();
            let (groups, b, d_in, hidden, d_out) = (6, 17, 9, 32, 5);
            let mlp = StackedMlp::sharing(groups, agents, d_in, hidden, d_out, &ad);
            let x = Tensor::<3>::random([groups, b, d_in], Distribution::Normal(0.0, 1.0), &dev);
            let up = Tensor::<3>::random([groups, b, d_out], Distribution::Normal(0.0, 1.0), &dev);
            let y = mlp.forward(x.clone().autodiff());
            let want_y = values(y.clone());
            let grads = GradientsParams::from_grads((y * up.clone().autodiff()).sum().backward(), &mlp);

            let host = mlp.host();
            let p = host.params();
            let (x, up) = (values(x), values(up));
            let rows = agents * b;
            let mut out = vec![0.0; groups * b * d_out];
            let mut got = StackGrads::zeros(&p);
            let mut scratch = Activations::default();
            for (c, (g, out)) in got.per_net(&p).into_iter().zip(out.chunks_mut(rows * d_out)).enumerate() {
                let input = &x[c * rows * d_in..(c + 1) * rows * d_in];
                let mut acts = Activations::default();
                forward(&p, c, input, out, Some(&mut acts));
                backward(&p, c, input, &acts, &up[c * rows * d_out..(c + 1) * rows * d_out], g, &mut scratch);
            }
            let what = |s: &str| format!("{name}, {agents} agents per network: {s}");
            assert_near(&out, &want_y, 1e-5, &what("outputs"));
            for (l, layer) in mlp.layers.iter().enumerate() {
                let want_w = values(grads.get::<3>(layer.weight.id).expect("a weight gradient"));
                let want_b = values(grads.get::<3>(layer.bias.id).expect("a bias gradient"));
                assert_near(&got.weights[l], &want_w, 1e-5, &what(&format!("layer {l} weight gradient")));
                assert_near(&got.biases[l], &want_b, 1e-5, &what(&format!("layer {l} bias gradient")));
                assert!(want_w.iter().any(|&v| v.abs() > 1e-3), "layer {l}: a gradient to compare");
            }
        }
    }
}

/// Replay batches of a paper-shaped scenario (3 UAVs, random actions), `seeds` seeds of
/// `rows` rows each, with layout rows.
/// Six updates on the host and as tensor ops from the same weights and batches: the same
/// gradients (every layer of actors and critics, and the temperatures') and the same losses,
/// temperatures and entropies at every update, and the same policies after, with and
/// without parameter sharing, on both critic states, one seed and two batched, with gradient
/// clipping and reward standardisation on.
#[test]
fn host_masac_update_matches_the_tensor_ops() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let p = Config::paper().env_params().unwrap();
    let cases = [
        (CriticState::Observations, false, 1, false),
        (CriticState::Entities, true, 2, false),
        (CriticState::Observations, false, 2, true),
    ];
    for (name, dev) in cpu_devices() {
        for &(kind, share, seeds, stabilized) in &cases {
            let view = StateView::new(kind, &p);
            let mut cfg = MasacConfig { lr: 3e-3, ..MasacConfig::default() };
            if stabilized {
                cfg.grad_clip_norm = 0.5;
                cfg.standardise_rewards = uav_marl::algo::stabilize::RewardScaling::Standardise;
            }
            let what = format!("{name}, {kind:?} state, share {share}, {seeds} seeds, stabilized {stabilized}");
            let batches = batches(&dev, seeds, 48, 6);
            let probe = batches[0].obs.clone();
            let (mut on_host, mut tensor_ops) =
                (learner(&cfg, view, share, seeds, &probe), on_autodiff(learner(&cfg, view, share, seeds, &probe)));
            assert_eq!(on_host.engine(), GradientEngine::Host, "{what}: the host engine serves the CPU backends");
            assert_eq!(
                values(on_host.probs(probe.clone())),
                values(tensor_ops.probs(probe.clone())),
                "{what}: same start"
            );
            for (t, batch) in batches.iter().enumerate() {
                let step = format!("{what}: update {t}");
                let [a, b] = paired_update(&mut on_host, &mut tensor_ops, batch, Objective::Soft, 1e-5, &step);
                assert_near(&a, &b, 1e-5, &format!("{step} statistics"));
            }
            let (a, b) = (values(on_host.probs(probe.clone())), values(tensor_ops.probs(probe)));
            assert_near(&a, &b, 1e-5, &format!("{what}: policies after the updates"));
            let start = learner(&cfg, view, share, seeds, &batches[0].obs).probs(batches[0].obs.clone());
            let moved = a.iter().zip(values(start)).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            assert!(moved > 1e-3, "{what}: the updates moved the policies ({moved})");
        }
    }
}

/// Six imitation updates ([`Masac::imitate`]) on the host and as tensor ops from the same
/// weights and batches: the same gradients, critic losses, cross-entropies, held temperatures and
/// entropies, and the same policies after, one seed and two batched with sharing.
#[test]
fn host_imitation_matches_the_tensor_ops() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let p = Config::paper().env_params().unwrap();
    for (name, dev) in cpu_devices() {
        for (kind, share, seeds) in [(CriticState::Observations, false, 1), (CriticState::Entities, true, 2)] {
            let view = StateView::new(kind, &p);
            let cfg = MasacConfig { lr: 3e-3, ..MasacConfig::default() };
            let what = format!("{name}, {kind:?} state, share {share}, {seeds} seeds, imitating");
            // The expert's actions: the actions taken, each moved on by one.
            let batches: Vec<Batch> = batches(&dev, seeds, 48, 6)
                .into_iter()
                .map(|b| Batch { expert: Some(b.actions.clone().add_scalar(1.0).remainder_scalar(5.0)), ..b })
                .collect();
            let probe = batches[0].obs.clone();
            let (mut on_host, mut tensor_ops) =
                (learner(&cfg, view, share, seeds, &probe), on_autodiff(learner(&cfg, view, share, seeds, &probe)));
            for (t, batch) in batches.iter().enumerate() {
                let step = format!("{what}: update {t}");
                let [a, b] = paired_update(&mut on_host, &mut tensor_ops, batch, Objective::Imitate, 1e-5, &step);
                assert_near(&a, &b, 1e-5, &format!("{step} statistics"));
            }
            let (a, b) = (values(on_host.probs(probe.clone())), values(tensor_ops.probs(probe)));
            assert_near(&a, &b, 1e-5, &format!("{what}: policies after the updates"));
        }
    }
}

/// The anchored objective of `train.imitation_anchor_episodes`: from the same weights and
/// batch, its actors' loss is eq. 13's plus the weight times the imitation's cross-entropy, and
/// a learner of the host engine computes it as the autodiff engine does (the host passes serve
/// only the pure objectives), the temperature tuning as under eq. 13.
#[test]
fn anchored_update_adds_the_weighted_cross_entropy_to_eq_13() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let p = Config::paper().env_params().unwrap();
    let dev = cpu();
    let view = StateView::new(CriticState::Observations, &p);
    let cfg = MasacConfig { lr: 3e-3, ..MasacConfig::default() };
    let batch = batches(&dev, 1, 48, 1).remove(0);
    let batch = Batch { expert: Some(batch.actions.clone().add_scalar(2.0).remainder_scalar(5.0)), ..batch };
    let probe = batch.obs.clone();
    let actor_loss = |objective| {
        let mut m = learner(&cfg, view, false, 1, &probe);
        let grads = m.gradients(&batch, objective);
        grads.stats.actor_loss.unwrap().into_scalar::<f32>()
    };
    let (soft, cross_entropy) = (actor_loss(Objective::Soft), actor_loss(Objective::Imitate));
    let anchored = actor_loss(Objective::Anchored(10.0));
    assert!(cross_entropy > 3.0, "3 UAVs' cross-entropy of labels the fresh actors do not prefer: {cross_entropy}");
    let sum = soft + 10.0 * cross_entropy;
    assert!(
        (anchored - sum).abs() <= 1e-5 * (1.0 + sum.abs()),
        "anchored {anchored}, eq. 13 {soft} + 10 x {cross_entropy}"
    );
    let (mut on_host, mut tensor_ops) =
        (learner(&cfg, view, false, 1, &probe), on_autodiff(learner(&cfg, view, false, 1, &probe)));
    assert_eq!(on_host.engine(), GradientEngine::Host);
    let [a, b] = paired_update(&mut on_host, &mut tensor_ops, &batch, Objective::Anchored(10.0), 1e-5, "anchored");
    assert_near(&a, &b, 1e-5, "anchored statistics");
    // The statistics: critic loss, actor loss, mean temperature, entropy.
    let next = stats(&on_host.gradients(&batch, Objective::Soft).stats)[2];
    assert!((next - a[2]).abs() > 1e-7, "the temperatures tune: {} -> {next}", a[2]);
}

/// Six VDN updates on the host and as tensor ops from the same weights and batches: the same
/// losses and greedy team values at every update and the same greedy actions after, with and
/// without parameter sharing, with VDN's defaults (gradient clipping at 10, reward
/// standardisation) and without them.
#[test]
fn host_vdn_update_matches_the_tensor_ops() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let p = Config::paper().env_params().unwrap();
    for (name, dev) in cpu_devices() {
        for (share, defaults) in [(false, true), (true, false)] {
            let mut cfg = VdnConfig { lr: 3e-3, ..VdnConfig::default() };
            if !defaults {
                cfg.grad_clip_norm = 0.0;
                cfg.standardise_rewards = uav_marl::algo::stabilize::RewardScaling::Standardise;
            }
            let what = format!("{name}, VDN, share {share}, defaults {defaults}");
            let batches = batches(&dev, 1, 48, 6);
            let probe = batches[0].obs.clone();
            let vdn = || {
                dev.seed(7);
                let v = Vdn::new(cfg.clone(), p.n_uavs, p.obs_dim(), share, 7, &dev);
                v.act(probe.clone(), false); // parameters initialized now, after the seed
                v
            };
            let (mut on_host, mut tensor_ops) = (vdn(), vdn());
            let greedy = |v: &Vdn| v.act(probe.clone(), false).into_data().iter::<i64>().collect::<Vec<_>>();
            let start = greedy(&on_host);
            assert_eq!(start, greedy(&tensor_ops), "{what}: same start");
            for (t, batch) in batches.iter().enumerate() {
                let (a, b) = (stats(&on_host.update_on_host(batch)), stats(&tensor_ops.update_tensor_ops(batch)));
                assert_near(&a, &b, 1e-5, &format!("{what}: update {t} loss and greedy value"));
            }
            assert_eq!(greedy(&on_host), greedy(&tensor_ops), "{what}: greedy actions after the updates");
        }
    }
}
