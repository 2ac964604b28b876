//! MAPPO and IPPO (`src/algo/ppo/`): GAE against a hand-computed rollout, the host passes'
//! minibatch gradients (`kernels/cpu_ppo.rs`) against burn's autodiff of the same losses,
//! death masking, value normalisation, and checkpoints.

mod common;

use burn::tensor::{Device, Distribution, Tensor, TensorData};
use common::updates::*;
use common::*;
use uav_marl::algo::critic_state::{CriticState, StateView};
use uav_marl::algo::mlp_or_attention::NetKind;
use uav_marl::algo::ppo::{GradEngine, MinibatchGrads, NetGrads, Ppo, PpoConfig, Rollout, ValueNorm, gae};
use uav_marl::algo::{Algorithm, Learner};
use uav_marl::env::NUM_ACTIONS;

/// `[N, T, E]` from `v[i][t][e]`.
fn per_uav(v: &[[[f32; 2]; 3]], device: &Device) -> Tensor<3> {
    let flat: Vec<f32> = v.iter().flat_map(|t| t.iter().flat_map(|e| e.iter().copied())).collect();
    Tensor::from_data(TensorData::new(flat, [v.len(), 3, 2]), device)
}

/// `[T, E]` from `v[t][e]`.
fn per_step(v: [[f32; 2]; 3], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.concat(), [3, 2]), device)
}

/// Two UAVs, three steps of two environments (gamma 0.9, lambda 0.5). Environment 0's episode
/// terminates at step 1 and resets (step 2 is a new episode); environment 1's is truncated at
/// step 1 (its final observation's value bootstraps) and resets; the rollout cuts both at step 2
/// (bootstrapped). UAV 1 crashes in environment 0's step 0: its trajectory ends there.
#[test]
fn gae_follows_a_hand_computed_rollout() {
    let dev = cpu();
    let r = [[1.0, 0.0], [2.0, -1.0], [3.0, 0.5]];
    let v = [[0.5, 1.0], [0.25, 2.0], [1.0, 0.0]];
    let nv = [[0.25, 2.0], [9.0, 4.0], [2.0, 1.0]];
    let working = [[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]];
    let crashed = [[0.0, 1.0], [0.0, 1.0], [1.0, 1.0]];
    let terminated = per_step([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]], &dev);
    let done = per_step([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]], &dev);
    let adv = gae(
        per_uav(&[r, r], &dev),
        per_uav(&[v, v], &dev),
        per_uav(&[nv, nv], &dev),
        per_uav(&[working, crashed], &dev),
        (terminated, done),
        0.9,
        0.5,
    );
    // Environment 0: delta = 1 + 0.9 0.25 - 0.5, 2 - 0.25 (terminal), 3 + 0.9 2 - 1;
    // A_0 = 0.725 + 0.45 1.75. Environment 1: delta = 0 + 0.9 2 - 1, -1 + 0.9 4 - 2 (the
    // truncation bootstraps), 0.5 + 0.9 1; A_0 = 0.8 + 0.45 0.6. UAV 1 in environment 0:
    // delta_0 = 1 - 0.5, and nothing follows it.
    let want = [
        [[1.5125, 1.07], [1.75, 0.6], [3.8, 1.4]], // UAV 0: [t][e]
        [[0.5, 1.07], [1.75, 0.6], [3.8, 1.4]],    // UAV 1
    ];
    let want: Vec<f32> = want.iter().flat_map(|t| t.iter().flat_map(|e| e.iter().copied())).collect();
    assert_near(&values(adv), &want, 1e-6, "advantages");
}

/// A learner of `algo` for 3 UAVs with 7 observation values (the critics of MAPPO on the
/// concatenated observations), with the losses' branches all within reach of random rows.
fn learner(algo: Algorithm, share: bool, device: &Device) -> Ppo {
    let cfg = PpoConfig { huber_delta: 1.0, value_clip: 0.2, clip: 0.2, entropy_coef: 0.05, ..PpoConfig::default() };
    Ppo::new(cfg, algo, StateView::observations(3, 7), share, 0, device)
}

/// Random rows of a rollout for 3 UAVs with 7 observation values: log-probabilities spread
/// around the initial policy's (ratios inside and outside the clip range), targets far from
/// the values (Huber's linear part), old values around them (clipped and not), a third of the
/// rows masked.
fn rows(algo: Algorithm, b: usize, device: &Device) -> Rollout {
    rows_of(StateView::observations(3, 7), algo, b, device)
}

/// [`rows`] for the UAVs and observations of `view` (MAPPO's critics on its state).
fn rows_of(view: StateView, algo: Algorithm, b: usize, device: &Device) -> Rollout {
    let (n, d) = (view.n, view.d);
    let dc = if algo == Algorithm::Mappo { view.dim() } else { d };
    let normal = |shape: [usize; 3], sd: f64| Tensor::<3>::random(shape, Distribution::Normal(0.0, sd), device);
    let obs = normal([n, b, d], 1.0);
    let critic_in = normal([n, b, dc], 1.0);
    let actions = Tensor::<3>::random([n, b, 1], Distribution::Uniform(0.0, NUM_ACTIONS as f64), device).floor().int();
    let old_logp = normal([n, b, 1], 0.3) + (1.0f32 / NUM_ACTIONS as f32).ln();
    let mask = Tensor::<3>::random([n, b, 1], Distribution::Uniform(0.0, 1.0), device).greater_elem(0.33).float();
    Rollout {
        obs,
        critic_in,
        actions,
        old_logp,
        adv: normal([n, b, 1], 2.0) + 0.5,
        targets: normal([n, b, 1], 2.0),
        old_v: normal([n, b, 1], 0.3),
        mask,
    }
}

/// Every gradient and loss of `a` and `b` within `tol` (relative).
fn assert_grads_near(a: &MinibatchGrads, b: &MinibatchGrads, tol: f32, what: &str) {
    let flat = |t: &Tensor<3>| values(t.clone());
    let mlp = |g: &NetGrads| match g {
        NetGrads::Mlp(layers) => layers.clone(),
        NetGrads::Attention(_) => panic!("{what}: MLP networks expected"),
    };
    let (actor_a, actor_b) = (mlp(&a.actor), mlp(&b.actor));
    let (critic_a, critic_b) = (mlp(&a.critic), mlp(&b.critic));
    for (net, (x, y)) in [("actor", (&actor_a, &actor_b)), ("critic", (&critic_a, &critic_b))] {
        for (l, (gx, gy)) in x.iter().zip(y.iter()).enumerate() {
            for (k, part) in ["weight", "bias"].iter().enumerate() {
                let (u, v) = (flat(&gx[k]), flat(&gy[k]));
                assert!(v.iter().any(|g| g.abs() > 1e-4), "{what}: {net} layer {l} {part}: a gradient to compare");
                assert_near(&u, &v, tol, &format!("{what}: {net} layer {l} {part} gradient"));
            }
        }
    }
    let losses = |g: &MinibatchGrads| g.losses.clone().into_data().try_to_vec::<f32>().unwrap();
    assert_near(&losses(a), &losses(b), tol, &format!("{what}: losses"));
}

/// The host passes' gradients of a minibatch equal burn's autodiff of the losses (MAPPO and
/// IPPO, per-UAV and shared networks, ndarray and flex).
#[test]
fn host_minibatch_gradients_match_autodiff() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    for (name, dev) in cpu_devices() {
        for algo in [Algorithm::Mappo, Algorithm::Ippo] {
            for share in [false, true] {
                dev.seed(3);
                let mut ppo = learner(algo, share, &dev);
                assert_eq!(ppo.engine(), GradEngine::Host, "the CPU backends take the host passes");
                let mb = rows(algo, 96, &dev);
                let host = ppo.minibatch_grads(&mb, GradEngine::Host);
                let reference = ppo.minibatch_grads(&mb, GradEngine::Autodiff);
                assert_grads_near(&host, &reference, 1e-5, &format!("{name} {algo:?} shared {share}"));
            }
        }
    }
}

/// The clipped objective's gradient vanishes on the rows whose ratio left the clip range on
/// the side their advantage favours, in both engines: with the first half of the rows far above
/// 1 + eps (their old log-probabilities -10) at positive advantages, their observations do not
/// matter to the actor's gradient; the other half's do.
#[test]
fn the_clipped_objective_stops_where_the_ratio_left_its_range() {
    let dev = cpu();
    dev.seed(4);
    let cfg = PpoConfig { entropy_coef: 0.0, ..PpoConfig::default() };
    let mut ppo = Ppo::new(cfg, Algorithm::Ippo, StateView::observations(3, 7), false, 0, &dev);
    let (b, half) = (64, 32);
    let mut mb = rows(Algorithm::Ippo, b, &dev);
    let halves = |first: Tensor<3>, second: Tensor<3>| Tensor::cat(vec![first, second], 1);
    mb.old_logp = halves(mb.old_logp.clone().narrow(1, 0, half).zeros_like() - 10.0, mb.old_logp.narrow(1, half, half));
    let ones = mb.adv.clone().narrow(1, 0, half).ones_like();
    mb.adv = halves(ones.clone() * 3.0, ones.clone().neg());
    mb.mask = mb.mask.ones_like();
    let other = rows(Algorithm::Ippo, b, &dev).obs;
    let with_obs = |obs: Tensor<3>| Rollout { obs, ..mb.clone() };
    let clipped_changed = with_obs(halves(other.clone().narrow(1, 0, half), mb.obs.clone().narrow(1, half, half)));
    let kept_changed = with_obs(halves(mb.obs.clone().narrow(1, 0, half), other.narrow(1, half, half)));
    let actor = |g: &MinibatchGrads| match &g.actor {
        NetGrads::Mlp(layers) => layers.iter().flat_map(|l| values(l[0].clone())).collect::<Vec<f32>>(),
        NetGrads::Attention(_) => panic!("MLP actors expected"),
    };
    for engine in [GradEngine::Host, GradEngine::Autodiff] {
        let base = actor(&ppo.minibatch_grads(&mb, engine));
        assert!(base.iter().any(|g| g.abs() > 1e-4), "{engine:?}: the unclipped rows pull");
        assert_near(&actor(&ppo.minibatch_grads(&clipped_changed, engine)), &base, 1e-6, &format!("{engine:?}"));
        let moved = actor(&ppo.minibatch_grads(&kept_changed, engine));
        let diff = moved.iter().zip(&base).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        assert!(diff > 1e-4, "{engine:?}: the unclipped rows' observations change the gradient");
    }
}

/// A row where a UAV no longer works changes no gradient: its observation, action, advantage,
/// target and old values replaced by others give the same gradients (both engines).
#[test]
fn a_masked_uav_row_changes_no_gradient() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let dev = cpu();
    for algo in [Algorithm::Mappo, Algorithm::Ippo] {
        dev.seed(5);
        let mut ppo = learner(algo, false, &dev);
        let mb = rows(algo, 80, &dev);
        let other = rows(algo, 80, &dev);
        let keep = mb.mask.clone().bool();
        let swap = |a: &Tensor<3>, b: &Tensor<3>| {
            let [_, _, k] = a.dims();
            b.clone().mask_where(keep.clone().expand([3, 80, k]), a.clone())
        };
        let changed = Rollout {
            obs: swap(&mb.obs, &other.obs),
            critic_in: swap(&mb.critic_in, &other.critic_in),
            actions: other.actions.clone().mask_where(keep.clone(), mb.actions.clone()),
            old_logp: swap(&mb.old_logp, &other.old_logp),
            adv: swap(&mb.adv, &other.adv),
            targets: swap(&mb.targets, &other.targets),
            old_v: swap(&mb.old_v, &other.old_v),
            mask: mb.mask.clone(),
        };
        for engine in [GradEngine::Host, GradEngine::Autodiff] {
            let (a, b) = (ppo.minibatch_grads(&mb, engine), ppo.minibatch_grads(&changed, engine));
            assert_grads_near(&a, &b, 1e-6, &format!("{algo:?} {engine:?}"));
        }
    }
}

/// The value statistics: the identity's inverse pair at every stage, the debiased running
/// mean and deviation of a stream of returns; and no greedy action changes with them at
/// initialisation (the actors do not read them).
#[test]
fn value_normalisation_tracks_the_returns_and_leaves_the_policy() {
    let dev = cpu();
    let mut norm = ValueNorm::new(true, &dev);
    let x = Tensor::<3>::random([3, 500, 1], Distribution::Normal(50.0, 5.0), &dev);
    let mask = x.ones_like();
    let back = values(norm.denormalize(norm.normalize(x.clone())));
    assert_near(&back, &values(x.clone()), 1e-5, "normalize then denormalize, fresh");
    for _ in 0..20 {
        norm.update(x.clone(), mask.clone());
    }
    let z = values(norm.normalize(x.clone()));
    let mean = z.iter().sum::<f32>() / z.len() as f32;
    let sd = (z.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / z.len() as f32).sqrt();
    assert!(mean.abs() < 0.05 && (sd - 1.0).abs() < 0.05, "standardised returns: mean {mean} sd {sd}");
    assert_near(&values(norm.denormalize(norm.normalize(x.clone()))), &values(x), 1e-4, "round trip");
    let obs = Tensor::<3>::random([16, 3, 7], Distribution::Normal(0.0, 1.0), &dev);
    // The same actor weights in both (loaded from one checkpoint: the device generator is shared
    // with the other tests of this binary, which run in parallel).
    let build = |value_norm: bool| {
        let cfg = PpoConfig { value_norm, ..PpoConfig::default() };
        Ppo::new(cfg, Algorithm::Mappo, StateView::observations(3, 7), false, 0, &dev)
    };
    let dir = tempfile::tempdir().unwrap();
    let with_norm = build(true);
    with_norm.save(dir.path()).unwrap();
    let without = Box::new(build(false)).restore(dir.path(), true).unwrap();
    let greedy = |l: &dyn Learner| l.act(obs.clone(), false).into_data().try_to_vec::<i64>().unwrap();
    assert_eq!(greedy(&with_norm), greedy(without.as_ref()));
}

/// `ppo.lr_decay_transitions`: one minibatch step moves the actor's logits half as far at half
/// the decay as at its start (Adam's first step is the learning rate times the gradient's
/// sign), and not at all once the decay is over.
#[test]
fn the_learning_rates_fall_linearly_to_nothing() {
    let dev = cpu();
    let cfg = PpoConfig { lr_decay_transitions: 1000, epochs: 1, minibatches: 1, ..PpoConfig::default() };
    let dir = tempfile::tempdir().unwrap();
    Ppo::new(cfg.clone(), Algorithm::Mappo, StateView::observations(3, 7), false, 0, &dev).save(dir.path()).unwrap();
    let mb = rows(Algorithm::Mappo, 64, &dev);
    let obs = Tensor::<3>::random([32, 3, 7], Distribution::Normal(0.0, 1.0), &dev);
    // The largest change of a logit after one step at `transitions`, from the same weights.
    let moved = |transitions: u64| {
        let fresh = Ppo::new(cfg.clone(), Algorithm::Mappo, StateView::observations(3, 7), false, 0, &dev);
        let mut ppo = fresh.load(dir.path(), false).unwrap();
        let before = values(ppo.policy_net().scores(obs.clone()));
        ppo.set_progress(transitions);
        ppo.train_on(&mb);
        let after = values(ppo.policy_net().scores(obs.clone()));
        before.iter().zip(&after).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max)
    };
    let (start, half, end, past) = (moved(0), moved(500), moved(1000), moved(5000));
    assert!(start > 1e-4, "a step at the full rates moves the logits ({start})");
    let ratio = half / start;
    assert!((0.45..0.55).contains(&ratio), "half the decay, half the step: {half} against {start}");
    assert_eq!((end, past), (0.0, 0.0), "no step once the rates reached 0");
}

/// `ppo.entropy_decay_transitions`: halfway through the decay a minibatch's gradients are those
/// of half the entropy bonus, and at its end those of no bonus (both engines).
#[test]
fn the_entropy_bonus_falls_linearly_to_nothing() {
    let dev = cpu();
    let base = PpoConfig { entropy_coef: 0.05, huber_delta: 1.0, ..PpoConfig::default() };
    let dir = tempfile::tempdir().unwrap();
    let view = StateView::observations(3, 7);
    Ppo::new(base.clone(), Algorithm::Mappo, view, false, 0, &dev).save(dir.path()).unwrap();
    let mb = rows(Algorithm::Mappo, 96, &dev);
    let at = |cfg: PpoConfig, transitions: u64, engine: GradEngine| {
        let mut ppo = Ppo::new(cfg, Algorithm::Mappo, view, false, 0, &dev).load(dir.path(), false).unwrap();
        ppo.set_progress(transitions);
        ppo.minibatch_grads(&mb, engine)
    };
    let decaying = PpoConfig { entropy_decay_transitions: 1000, ..base.clone() };
    for engine in [GradEngine::Host, GradEngine::Autodiff] {
        for (transitions, coef) in [(500, 0.025), (1000, 0.0), (3000, 0.0)] {
            let fixed = PpoConfig { entropy_coef: coef, ..base.clone() };
            let (got, want) = (at(decaying.clone(), transitions, engine), at(fixed, 0, engine));
            assert_grads_near(&got, &want, 1e-6, &format!("{engine:?} at {transitions} transitions"));
        }
        let (start, full) = (at(decaying.clone(), 0, engine), at(base.clone(), 0, engine));
        assert_grads_near(&start, &full, 1e-6, &format!("{engine:?} at the start"));
    }
}

/// MAPPO with the entity-attention actor (`ppo.actor = "attention"`): its gradients come from
/// autodiff (the host passes refuse it); one step moves its logits; rows where a UAV no longer
/// works change nothing in that step; a checkpoint restores its greedy actions.
#[test]
fn the_attention_actor_trains_on_the_working_rows() {
    let dev = cpu();
    let p = hand_config(3, 3).env_params().unwrap();
    let view = StateView::new(CriticState::Observations, &p);
    let cfg = PpoConfig { actor: NetKind::Attention, epochs: 1, minibatches: 1, ..PpoConfig::default() };
    let build = || Ppo::new(cfg.clone(), Algorithm::Mappo, view, false, 0, &dev);
    let ppo = build();
    assert_eq!(ppo.engine(), GradEngine::Autodiff, "the attention actor trains by autodiff");
    assert!(build().with_engine(GradEngine::Host).is_err(), "the host passes serve the MLP actors only");
    let dir = tempfile::tempdir().unwrap();
    ppo.save(dir.path()).unwrap();
    let obs = Tensor::<3>::random([16, 3, p.obs_dim()], Distribution::Normal(0.0, 1.0), &dev);
    let restored = || build().load(dir.path(), false).unwrap();
    let greedy = |l: &Ppo| l.act(obs.clone(), false).into_data().try_to_vec::<i64>().unwrap();
    assert_eq!(greedy(&ppo), greedy(&restored()), "a checkpoint restores the greedy actions");
    let mb = rows_of(view, Algorithm::Mappo, 48, &dev);
    let other = rows_of(view, Algorithm::Mappo, 48, &dev);
    let keep = mb.mask.clone().bool();
    let swap = |a: &Tensor<3>, b: &Tensor<3>| {
        let [n, r, k] = a.dims();
        b.clone().mask_where(keep.clone().expand([n, r, k]), a.clone())
    };
    let changed = Rollout {
        obs: swap(&mb.obs, &other.obs),
        actions: other.actions.clone().mask_where(keep.clone(), mb.actions.clone()),
        old_logp: swap(&mb.old_logp, &other.old_logp),
        adv: swap(&mb.adv, &other.adv),
        ..mb.clone()
    };
    let logits = |l: &Ppo| values(l.policy_net().scores(obs.clone()));
    let before = logits(&ppo);
    let after = |rollout: &Rollout| {
        let mut l = restored();
        l.train_on(rollout);
        logits(&l)
    };
    let (stepped, stepped_changed) = (after(&mb), after(&changed));
    let moved = before.iter().zip(&stepped).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(moved > 1e-4, "one step moves the attention actor's logits ({moved})");
    assert_near(&stepped_changed, &stepped, 1e-5, "the masked rows' data");
}

/// MAPPO and IPPO with the entity-attention critic (`ppo.critic = "attention"`): trained by
/// autodiff (the host passes refuse it); one step moves its values, and rows where a UAV no
/// longer works change nothing in that step; MAPPO's value ignores the order of the other
/// UAVs; a checkpoint of 3 UAVs gives its critic, with the actor, to a learner of 5
/// (`--init-from` across team sizes) and back to one of 3 unchanged.
#[test]
fn the_attention_critic_trains_on_the_working_rows_and_fits_any_team() {
    let dev = cpu();
    dev.seed(8);
    let p = hand_config(3, 3).env_params().unwrap();
    let view = StateView::new(CriticState::Observations, &p);
    let (n, d, k) = (3, p.obs_dim(), p.n_obstacles);
    for algo in [Algorithm::Mappo, Algorithm::Ippo] {
        let critic_only = PpoConfig { critic: NetKind::Attention, ..PpoConfig::default() };
        let mlp_actor = Ppo::new(critic_only.clone(), algo, view, false, 0, &dev);
        assert_eq!(mlp_actor.engine(), GradEngine::Autodiff, "{algo:?}: the attention critic trains by autodiff");
        assert!(mlp_actor.with_engine(GradEngine::Host).is_err(), "the host passes serve MLP critics only");
        // Both networks attention: both fit any team.
        let cfg = PpoConfig { actor: NetKind::Attention, epochs: 1, minibatches: 1, ..critic_only };
        let build = |view: StateView| Ppo::new(cfg.clone(), algo, view, false, 0, &dev);
        let ppo = build(view);
        // MAPPO's critic reads each UAV's observation, the 2 others (6 values) and the obstacle
        // (4); IPPO's the observation.
        let dc = if algo == Algorithm::Mappo { d + 6 * (n - 1) + 4 * k } else { d };
        let (b, half) = (48, 24);
        let mut mb = rows_of(view, algo, b, &dev);
        let other = rows_of(view, algo, b, &dev);
        let normal = |shape: [usize; 3]| Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), &dev);
        mb.critic_in = normal([n, b, dc]);
        let keep = mb.mask.clone().bool();
        let swap = |a: &Tensor<3>, b: &Tensor<3>| {
            let [n, r, k] = a.dims();
            b.clone().mask_where(keep.clone().expand([n, r, k]), a.clone())
        };
        let changed = Rollout {
            critic_in: swap(&mb.critic_in, &normal([n, b, dc])),
            targets: swap(&mb.targets, &other.targets),
            old_v: swap(&mb.old_v, &other.old_v),
            ..mb.clone()
        };
        let probe = normal([n, half, dc]);
        let before = values(ppo.critic_values(probe.clone()));
        let dir = tempfile::tempdir().unwrap();
        ppo.save(dir.path()).unwrap();
        let after = |rollout: &Rollout| {
            let mut l = build(view).load(dir.path(), false).unwrap();
            l.train_on(rollout);
            values(l.critic_values(probe.clone()))
        };
        let (stepped, stepped_changed) = (after(&mb), after(&changed));
        let moved = before.iter().zip(&stepped).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(moved > 1e-4, "{algo:?}: one step moves the attention critic's values ({moved})");
        assert_near(&stepped_changed, &stepped, 1e-5, &format!("{algo:?}: the masked rows' data"));
        if algo == Algorithm::Mappo {
            // The other UAVs' two blocks of 6 swapped in every row: the same values.
            let blocks = |x: &Tensor<3>, from: usize| x.clone().narrow(2, from, 6);
            let swapped = Tensor::cat(
                vec![
                    probe.clone().narrow(2, 0, d),
                    blocks(&probe, d + 6),
                    blocks(&probe, d),
                    probe.clone().narrow(2, d + 12, 4 * k),
                ],
                2,
            );
            assert_near(&values(ppo.critic_values(swapped)), &before, 1e-5, "the other UAVs in another order");
        }
        // The critic comes along to a team of 5 and back, with the actor (policy_only).
        let five = StateView::new(CriticState::Observations, &hand_config(5, 3).env_params().unwrap());
        let larger = build(five).load(dir.path(), true).expect("the attention critic fits 5 UAVs");
        let back = tempfile::tempdir().unwrap();
        larger.save(back.path()).unwrap();
        let again = build(view).load(back.path(), true).unwrap();
        assert_near(
            &values(again.critic_values(probe.clone())),
            &before,
            1e-6,
            &format!("{algo:?}: the critic via 5 UAVs"),
        );
    }
}

/// `ppo.task_relations` (and `ppo.task_claims`): both attention networks relate the tasks to
/// the teammates; one step moves MAPPO's logits and values, a checkpoint restores both, and its
/// networks load into a learner of another team size with their kind (read off the weights).
#[test]
fn the_task_relations_train_and_carry_to_another_team() {
    use uav_marl::algo::attention::TaskRelations;
    for (claims, kind) in [(false, TaskRelations::Nearer), (true, TaskRelations::Claims)] {
        relations_train_and_carry(claims, kind);
    }
}

/// [`the_task_relations_train_and_carry_to_another_team`] with `ppo.task_claims = claims`,
/// networks of `kind`.
fn relations_train_and_carry(claims: bool, kind: uav_marl::algo::attention::TaskRelations) {
    use uav_marl::algo::PolicyNet;
    let dev = cpu();
    dev.seed(21);
    let p = hand_config(3, 3).env_params().unwrap();
    let view = StateView::new(CriticState::Observations, &p);
    let (n, d, k, b) = (3, p.obs_dim(), p.n_obstacles, 48);
    let cfg = PpoConfig {
        actor: NetKind::Attention,
        critic: NetKind::Attention,
        task_relations: true,
        task_claims: claims,
        epochs: 1,
        minibatches: 1,
        ..PpoConfig::default()
    };
    let build = |view: StateView| Ppo::new(cfg.clone(), Algorithm::Mappo, view, false, 0, &dev);
    let ppo = build(view);
    let relates = |l: &Ppo| matches!(l.policy_net(), PolicyNet::Attention(net, _) if net.task_relations() == kind);
    assert!(relates(&ppo));
    let mut mb = rows_of(view, Algorithm::Mappo, b, &dev);
    let normal = |shape: [usize; 3]| Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), &dev);
    mb.critic_in = normal([n, b, d + 6 * (n - 1) + 4 * k]);
    let (obs, probe) = (normal([16, n, d]), mb.critic_in.clone().narrow(1, 0, 16));
    let logits = |l: &Ppo| values(l.policy_net().scores(obs.clone()));
    let vals = |l: &Ppo| values(l.critic_values(probe.clone()));
    let dir = tempfile::tempdir().unwrap();
    ppo.save(dir.path()).unwrap();
    let mut restored = build(view).load(dir.path(), false).unwrap();
    assert_near(&logits(&restored), &logits(&ppo), 1e-6, "the restored logits");
    assert_near(&vals(&restored), &vals(&ppo), 1e-6, "the restored values");
    restored.train_on(&mb);
    let moved = |a: Vec<f32>, b: Vec<f32>| a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(moved(logits(&restored), logits(&ppo)) > 1e-4, "one step moves the logits");
    assert!(moved(vals(&restored), vals(&ppo)) > 1e-4, "one step moves the values");
    let five = StateView::new(CriticState::Observations, &hand_config(5, 3).env_params().unwrap());
    let larger = build(five).load(dir.path(), true).expect("the relational networks fit 5 UAVs");
    assert!(relates(&larger));
}
