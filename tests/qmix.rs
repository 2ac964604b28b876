//! QMIX (`src/algo/qmix.rs`): the mixer is monotonic in every UAV's value, QMIX's update fits
//! its target on a fixed batch, and the mixer learns at its own rate.

mod common;

use burn::module::Module;
use burn::tensor::{Distribution, Tensor};
use common::updates::*;
use common::*;
use uav_marl::algo::critic_state::StateView;
use uav_marl::algo::qmix::{Mixer, Mixing, QmixConfig};
use uav_marl::algo::vdn::{Vdn, VdnConfig};
use uav_marl::algo::{Learner, PolicyNet};

/// `dQ_tot / dQ_i >= 0` for every UAV on random states and values, and not all zero.
#[test]
fn the_mixer_is_monotonic_in_every_uav_value() {
    let dev = cpu();
    dev.seed(9);
    let ad = dev.clone().autodiff();
    let (b, n, s) = (256, 3, 17);
    let mixer = Mixer::new(&QmixConfig::default(), n, s, &ad);
    let q = Tensor::<2>::random([b, n], Distribution::Normal(0.0, 5.0), &ad).require_grad();
    let state = Tensor::<2>::random([b, s], Distribution::Normal(0.0, 2.0), &ad);
    let grads = mixer.forward(q.clone(), state).sum().backward();
    let dq = q.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
    assert!(dq.iter().all(|&g| g >= 0.0), "a negative dQ_tot/dQ_i: {:?}", dq.iter().copied().fold(0.0, f32::min));
    assert!(dq.iter().filter(|&&g| g > 1e-4).count() > dq.len() / 2, "the UAVs' values move Q_tot");
}

/// Repeated updates on one batch of random play drive QMIX's TD loss down (the mixer and the Q
/// networks both learn), and its checkpoint holds the mixer.
#[test]
fn qmix_updates_fit_a_fixed_batch() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let dev = cpu();
    dev.seed(2);
    let batch = batches(&dev, 1, 256, 1).remove(0);
    let [_, n, d] = batch.obs.dims();
    let cfg = VdnConfig { lr: 1e-3, ..VdnConfig::default() };
    let mixer = QmixConfig { lr: 1e-3, ..QmixConfig::default() };
    let mut qmix = Vdn::qmix(cfg, &mixer, StateView::observations(n, d), false, 0, &dev);
    assert_eq!(qmix.algorithm(), uav_marl::algo::Algorithm::Qmix);
    let loss = |s: &uav_marl::algo::UpdateStats| s.critic_loss.clone().into_scalar::<f32>();
    let first = loss(&qmix.update(&batch));
    let mut last = first;
    for _ in 0..150 {
        last = loss(&qmix.update(&batch));
    }
    assert!(last < 0.5 * first, "TD loss {first} -> {last}");
    let dir = tempfile::tempdir().unwrap();
    qmix.save(dir.path()).unwrap();
    for part in ["mixer.bpk", "target_mixer.bpk", "mixer_opt.bpk", "q.bpk"] {
        assert!(dir.path().join(part).is_file(), "{part} in the checkpoint");
    }
}

/// `qmix.lr` moves the mixer and only the mixer: from the same start, one update with a mixer
/// rate 100 times lower moves the mixer's output about 100 times less (Adam's first step is
/// proportional to its rate) and leaves the Q networks exactly where the faster mixer's update
/// puts them (their rate is `vdn.lr` in both); `qmix.lr = 0` steps the mixer at `vdn.lr`.
#[test]
fn the_mixer_learns_at_its_own_rate() {
    let _seeding = SEEDING.lock().unwrap_or_else(|e| e.into_inner());
    let dev = cpu();
    dev.seed(4);
    let batch = batches(&dev, 1, 256, 1).remove(0);
    let [_, n, d] = batch.obs.dims();
    let view = StateView::observations(n, d);
    let dirs = [(); 4].map(|_| tempfile::tempdir().unwrap());
    let cfg = VdnConfig { lr: 1e-3, ..VdnConfig::default() };
    for (lr, (before, after)) in [(1e-3, (Some(&dirs[0]), &dirs[1])), (1e-5, (None, &dirs[2])), (0.0, (None, &dirs[3]))]
    {
        dev.seed(5);
        let mixer = QmixConfig { lr, ..QmixConfig::default() };
        let mut qmix = Vdn::qmix(cfg.clone(), &mixer, view, false, 0, &dev);
        if let Some(dir) = before {
            qmix.save(dir.path()).unwrap();
        }
        qmix.update(&batch);
        qmix.save(after.path()).unwrap();
    }
    let state = view.of(&batch.obs, None);
    let probe = Tensor::<2>::random([state.dims()[0], n], Distribution::Normal(0.0, 3.0), &dev);
    let mixed = |dir: &tempfile::TempDir| {
        let mixing = Mixing::new(&QmixConfig::default(), view, &dev).load(dir.path(), false).unwrap();
        mixing.mixer.valid().forward(probe.clone(), state.clone())
    };
    let q_values = |dir: &tempfile::TempDir| {
        let learner = Vdn::qmix(VdnConfig::default(), &QmixConfig::default(), view, false, 0, &dev)
            .load(dir.path(), false)
            .unwrap();
        let PolicyNet::Mlp(q) = learner.policy_net() else { panic!("QMIX's Q networks are MLPs") };
        q.valid().forward(batch.obs.clone().swap_dims(0, 1))
    };
    let start = mixed(&dirs[0]);
    let moved = |dir| (mixed(dir) - start.clone()).abs().mean().into_scalar::<f32>();
    let (fast, slow) = (moved(&dirs[1]), moved(&dirs[2]));
    assert!(slow > 0.0 && fast > 30.0 * slow && fast < 300.0 * slow, "mixer moved {fast} at 1e-3, {slow} at 1e-5");
    let at_vdn_rate = (mixed(&dirs[3]) - mixed(&dirs[1])).abs().max().into_scalar::<f32>();
    assert_eq!(at_vdn_rate, 0.0, "qmix.lr = 0 is vdn.lr's 1e-3");
    let q_gap = (q_values(&dirs[1]) - q_values(&dirs[2])).abs().max().into_scalar::<f32>();
    assert_eq!(q_gap, 0.0, "the Q networks' step does not depend on the mixer's rate");
    let q_moved = (q_values(&dirs[1]) - q_values(&dirs[0])).abs().max().into_scalar::<f32>();
    assert!(q_moved > 0.0, "the Q networks moved");
}
