//! QMIX (`src/algo/qmix.rs`): the mixer is monotonic in every UAV's value, and QMIX's update
//! fits its target on a fixed batch.

mod common;

use burn::tensor::{Distribution, Tensor};
use common::updates::*;
use common::*;
use uav_marl::algo::Learner;
use uav_marl::algo::critic_state::StateView;
use uav_marl::algo::qmix::{Mixer, QmixConfig};
use uav_marl::algo::vdn::{Vdn, VdnConfig};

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
    let mut qmix = Vdn::qmix(cfg, &QmixConfig::default(), StateView::observations(n, d), false, 0, &dev);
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
