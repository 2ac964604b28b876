//! The fused CPU passes over the parameters give burn's results to the bit: the Adam step
//! against burn's `Adam` (fresh, after several steps, and resumed from burn's own optimizer
//! file), and the soft target update against the tensor-op mix; on flex and ndarray.

mod common;

use burn::optim::{AdamConfig, AdamState, AdaptiveMomentumState, GradientsParams, ModuleOptimizer, Optimizer};
use burn::tensor::TensorData;
use burn::tensor::{Distribution, Tensor};
use uav_marl::algo::kernels::cpu_optim::{FusedAdam, adam, soft_update};
use uav_marl::algo::nets::StackedMlp;

/// The parameters of `net`, flattened.
fn values(net: &StackedMlp) -> Vec<f32> {
    net.layers
        .iter()
        .flat_map(|l| [l.weight.val().flatten::<1>(0, 2), l.bias.val().flatten::<1>(0, 2)])
        .flat_map(|t| t.try_into_vec_as::<f32>().unwrap())
        .collect()
}

/// `steps` Adam steps of `net` with `opt` on a loss that changes with the step.
fn train(mut net: StackedMlp, opt: &mut ModuleOptimizer, x: &Tensor<3>, steps: usize) -> StackedMlp {
    for k in 0..steps {
        let loss = (net.forward(x.clone()) - k as f32).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = opt.step(1e-3, net, grads);
    }
    net
}

#[test]
fn fused_adam_equals_burns_adam_to_the_bit() {
    for (name, device) in common::cpu_devices() {
        let ad = device.clone().autodiff();
        device.seed(11);
        let start = StackedMlp::new(3, 7, 16, 5, &ad);
        let x = Tensor::<3>::random([3, 9, 7], Distribution::Uniform(-1.0, 1.0), &ad);
        let (mut reference, mut fused) = (AdamConfig::new().init(), adam());
        let a = train(start.clone(), &mut reference, &x, 6);
        let b = train(start.clone(), &mut fused, &x, 6);
        assert_ne!(values(&a), values(&start), "{name}: the steps moved the weights");
        assert_eq!(values(&a), values(&b), "{name}: six steps");
        // burn's optimizer file resumes in the fused optimizer (and the other way round).
        let dir = tempfile::tempdir().unwrap();
        reference.save(dir.path().join("burn.bpk")).unwrap();
        fused.save(dir.path().join("fused.bpk")).unwrap();
        let mut from_burn = adam().load(dir.path().join("burn.bpk")).unwrap();
        let mut from_fused = AdamConfig::new().init().load(dir.path().join("fused.bpk")).unwrap();
        let c = train(a.clone(), &mut reference, &x, 3);
        let d = train(a.clone(), &mut from_burn, &x, 3);
        let e = train(a.clone(), &mut from_fused, &x, 3);
        assert_eq!(values(&c), values(&d), "{name}: resumed from burn's file");
        assert_eq!(values(&c), values(&e), "{name}: burn resumed from the fused file");
    }
}

#[test]
fn fused_soft_update_equals_the_tensor_mix_to_the_bit() {
    for (name, device) in common::cpu_devices() {
        let target = Tensor::<3>::random([4, 6, 5], Distribution::Uniform(-1.0, 1.0), &device);
        let online = Tensor::<3>::random([4, 6, 5], Distribution::Uniform(-1.0, 1.0), &device.clone().autodiff());
        for tau in [0.001f32, 0.25, 1.0] {
            let want = target.clone() * (1.0 - tau) + online.clone().detach().inner() * tau;
            let got = soft_update(target.clone(), online.clone().inner(), tau);
            assert_eq!(
                got.try_into_vec_as::<f32>().unwrap(),
                want.try_into_vec_as::<f32>().unwrap(),
                "{name}: tau {tau}"
            );
        }
        // The online values are only read, and a target that something else holds is not
        // written in place.
        let vec = |t: &Tensor<3>| t.clone().try_into_vec_as::<f32>().unwrap();
        let (online_before, target_before) = (vec(&online), vec(&target));
        let _ = soft_update(target.clone(), online.clone().inner(), 0.5);
        assert_eq!(vec(&online), online_before, "{name}: the online values");
        assert_eq!(vec(&target), target_before, "{name}: a shared target");
        // A target that is a view of a larger buffer (a seed's slice of a stack), and online
        // values that are not contiguous.
        let view = target.clone().narrow(0, 1, 2);
        let want = view.clone() * 0.75 + online.clone().inner().narrow(0, 1, 2) * 0.25;
        let got = soft_update(view, online.clone().inner().narrow(0, 1, 2), 0.25);
        assert_eq!(vec(&got), vec(&want), "{name}: a view");
        assert_eq!(vec(&target), target_before, "{name}: the viewed buffer");
        let swapped = online.clone().inner().swap_dims(1, 2); // [4, 5, 6], strided
        let target_t = Tensor::<3>::random([4, 5, 6], Distribution::Uniform(-1.0, 1.0), &device);
        let want = target_t.clone() * 0.5 + swapped.clone() * 0.5;
        assert_eq!(vec(&soft_update(target_t, swapped, 0.5)), vec(&want), "{name}: strided online values");
    }
}

/// Moments decaying through the subnormal range (a weight whose gradient stays zero) are
/// flushed to zero by the fused pass (on x86_64, where the flush is), and the weights come out
/// as burn's.
#[test]
#[cfg(target_arch = "x86_64")]
fn subnormal_moments_flush_to_zero_and_leave_the_weights_as_burns() {
    for (name, device) in common::cpu_devices() {
        let t = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [4]), &device);
        let tiny = 1e-39f32; // subnormal
        assert!(tiny > 0.0 && tiny < f32::MIN_POSITIVE);
        let state = || {
            let momentum =
                AdaptiveMomentumState::new(2000, t(vec![tiny, 0.01, tiny, 1e-3]), t(vec![tiny, 1e-4, tiny, 1e-6]));
            Some(AdamState::new(momentum))
        };
        let (p, g) = (t(vec![0.3, -0.2, 1e-3, 0.05]), t(vec![0.0, 0.5, 0.0, -0.01]));
        let (want, burn_state) = AdamConfig::new().build().step(1e-3, p.clone(), g.clone(), state());
        let (got, fused_state) = FusedAdam::default().step(1e-3, p, g, state());
        let vec = |x: Tensor<1>| x.try_into_vec_as::<f32>().unwrap();
        assert_eq!(vec(got), vec(want), "{name}: the weights");
        let (b, f) = (burn_state.unwrap().momentum, fused_state.unwrap().momentum);
        assert_eq!(f.time, 2001);
        let (bm, fm) = (vec(b.moment_1), vec(f.moment_1));
        assert!(bm[0] > 0.0 && fm[0] == 0.0 && fm[2] == 0.0, "{name}: flushed: burn {bm:?} fused {fm:?}");
        assert_eq!((fm[1], fm[3]), (bm[1], bm[3]), "{name}: normal moments as burn's");
        let (bv, fv) = (vec(b.moment_2), vec(f.moment_2));
        assert!(bv[0] > 0.0 && fv[0] == 0.0, "{name}: {bv:?} {fv:?}");
        assert_eq!((fv[1], fv[3]), (bv[1], bv[3]), "{name}");
    }
    // The thread's float mode is restored: subnormals compute again afterwards.
    let x = std::hint::black_box(1e-39f32);
    assert!(x * 2.0 > 0.0, "subnormal arithmetic restored");
}
