//! The fused CPU passes over the parameters give burn's results to the bit: the Adam step
//! against burn's `Adam` (fresh, after several steps, and resumed from burn's own optimizer
//! file), and the soft target update against the tensor-op mix; on flex and ndarray.

mod common;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Distribution, Tensor};
use uav_marl::algo::nets::StackedMlp;
use uav_marl::kernels::cpu_optim::{adam, soft_update};

fn devices() -> Vec<(&'static str, Device)> {
    vec![("flex", Device::flex()), ("ndarray", common::cpu())]
}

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
    for (name, device) in devices() {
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
    for (name, device) in devices() {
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
        // The online values are only read.
        let before = online.clone().try_into_vec_as::<f32>().unwrap();
        let _ = soft_update(target.clone(), online.clone().inner(), 0.5);
        assert_eq!(online.try_into_vec_as::<f32>().unwrap(), before, "{name}");
    }
}
