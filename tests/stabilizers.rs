//! The stabilizers of the reference implementations: per-network gradient clipping over a stack
//! of networks, over one attention network and over each of a twin pair, and running reward
//! standardisation per seed, checked against direct computations.

mod common;

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};
use common::*;
use uav_marl::algo::attention::{AttentionCritics, ClipGradNorm, EntityAttention, ObsLayout, TaskRelations};
use uav_marl::algo::nets::StackedMlp;
use uav_marl::algo::nets::{clip_grad_norm, clip_module_grad_norm};
use uav_marl::algo::stabilize::RewardStats;

/// Per-group gradients of `net` in `grads`, flattened per group: `[G][values]`.
fn group_grads(grads: &GradientsParams, net: &StackedMlp) -> Vec<Vec<f32>> {
    let mut out: Vec<Vec<f32>> = Vec::new();
    for layer in &net.layers {
        for id in [layer.weight.id, layer.bias.id] {
            let g = grads.get::<3>(id).expect("every parameter has a gradient");
            let groups = g.dims()[0];
            let values = g.try_into_vec_as::<f32>().unwrap();
            let per = values.len() / groups;
            out.resize(groups, Vec::new());
            for (k, chunk) in values.chunks(per).enumerate() {
                out[k].extend_from_slice(chunk);
            }
        }
    }
    out
}

fn norm(v: &[f32]) -> f64 {
    v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn clipping_scales_one_network_down_to_the_limit_and_leaves_the_others_alone() {
    let dev = cpu().autodiff();
    dev.seed(3);
    // Three UAVs' networks in one stack; UAV 0's loss is weighted so that its gradient is large.
    let net = StackedMlp::new(3, 4, 8, 5, &dev);
    let x = Tensor::<3>::from_data(
        TensorData::new((0..24).map(|k| (k % 5) as f32 * 0.3 - 0.4).collect::<Vec<_>>(), [3, 2, 4]),
        &dev,
    );
    let weights = Tensor::<3>::from_data(TensorData::new(vec![100.0f32, 0.01, 0.02], [3, 1, 1]), &dev);
    let loss = (net.forward(x) * weights).sum();
    let mut grads = GradientsParams::from_grads(loss.backward(), &net);
    let before = group_grads(&grads, &net);
    let norms_before: Vec<f64> = before.iter().map(|g| norm(g)).collect();
    assert!(norms_before[0] > 5.0 && norms_before[1] < 1.0 && norms_before[2] < 1.0, "{norms_before:?}");
    let reported = clip_grad_norm(&mut grads, &net, 1.0).try_into_vec_as::<f32>().unwrap();
    for (r, b) in reported.iter().zip(&norms_before) {
        assert!((f64::from(*r) - b).abs() <= 1e-4 * b.max(1.0), "reported norms {reported:?} vs {norms_before:?}");
    }
    let after = group_grads(&grads, &net);
    // UAV 0: the same direction, its norm over all six tensors of its network now the limit.
    assert!((norm(&after[0]) - 1.0).abs() < 1e-4, "clipped norm {}", norm(&after[0]));
    let scale = 1.0 / norms_before[0];
    for (a, b) in after[0].iter().zip(&before[0]) {
        assert!((f64::from(*a) - f64::from(*b) * scale).abs() < 1e-6, "{a} vs {b} * {scale}");
    }
    // UAVs 1 and 2, below the limit: untouched.
    assert_eq!(after[1], before[1]);
    assert_eq!(after[2], before[2]);
}

/// Every gradient of `module`'s parameters in `grads`, flattened in the order burn visits them
/// (parameters the loss does not reach have none).
fn module_grads<M: burn::module::Module>(grads: &GradientsParams, module: &M) -> Vec<f32> {
    struct Flatten<'a>(&'a GradientsParams, Vec<f32>);
    impl burn::module::ModuleVisitor for Flatten<'_> {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            if let Some(g) = self.0.get::<D>(param.id) {
                self.1.extend(g.try_into_vec_as::<f32>().unwrap());
            }
        }
    }
    let mut flat = Flatten(grads, Vec::new());
    module.visit(&mut flat);
    flat.1
}

#[test]
fn clipping_scales_the_attention_network_as_one_network() {
    let dev = cpu().autodiff();
    dev.seed(5);
    let layout = ObsLayout { n: 3, m: 2, k: 1, neighbour_state: false };
    let (rows, d) = (8, layout.dim());
    let net = EntityAttention::actor(layout, 16, TaskRelations::Off, &dev);
    let obs = (0..rows * d).map(|x| ((x * 7) % 11) as f32 * 0.2 - 1.0).collect::<Vec<_>>();
    let gradients = |weight: f32| {
        let x = Tensor::<2>::from_data(TensorData::new(obs.clone(), [rows, d]), &dev);
        let loss = net.logits(x, layout).powi_scalar(2).sum().mul_scalar(weight);
        GradientsParams::from_grads(loss.backward(), &net)
    };
    // A large loss: clipped to the limit over all of the network's parameters, the direction kept.
    let mut grads = gradients(1000.0);
    let before = module_grads(&grads, &net);
    let norm_before = norm(&before);
    assert!(norm_before > 10.0, "{norm_before}");
    let reported: f32 = clip_module_grad_norm(&mut grads, &net, 2.0).unwrap().into_scalar();
    assert!((f64::from(reported) - norm_before).abs() <= 1e-4 * norm_before, "{reported} vs {norm_before}");
    let after = module_grads(&grads, &net);
    assert!((norm(&after) - 2.0).abs() < 1e-4, "clipped norm {}", norm(&after));
    let scale = 2.0 / norm_before;
    for (a, b) in after.iter().zip(&before) {
        assert!(
            (f64::from(*a) - f64::from(*b) * scale).abs() < 1e-5 * (1.0 + f64::from(b.abs())),
            "{a} vs {b} * {scale}"
        );
    }
    // Under the limit: untouched.
    let mut grads = gradients(1.0);
    let before = module_grads(&grads, &net);
    clip_module_grad_norm(&mut grads, &net, 2.0 * norm(&before) as f32).unwrap();
    assert_eq!(module_grads(&grads, &net), before);
}

#[test]
fn clipping_scales_each_attention_twin_on_its_own() {
    let dev = cpu().autodiff();
    dev.seed(7);
    let critics = AttentionCritics::new(16, &dev);
    // A loss over every parameter, the first twin's weighted 1,000 and the second's 0.001: each
    // parameter's square (burn visits the first twin's parameters, then the second's).
    struct Squares(Vec<Tensor<1>>);
    impl burn::module::ModuleVisitor for Squares {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            self.0.push(param.val().powi_scalar(2).sum());
        }
    }
    let mut squares = Squares(Vec::new());
    critics.visit(&mut squares);
    let half = squares.0.len() / 2;
    let weighted = squares.0.into_iter().enumerate().map(|(i, s)| s.mul_scalar(if i < half { 1000.0 } else { 0.001 }));
    let loss = weighted.reduce(|a, b| a + b).unwrap();
    let mut grads = GradientsParams::from_grads(loss.backward(), &critics);
    let before = module_grads(&grads, &critics);
    let (first, second) = before.split_at(before.len() / 2);
    let (norm_first, norm_second) = (norm(first), norm(second));
    assert!(norm_first > 10.0 && norm_second < 2.0, "{norm_first} {norm_second}");
    critics.clip_grad_norm(&mut grads, 2.0);
    let after = module_grads(&grads, &critics);
    let (first_after, second_after) = after.split_at(after.len() / 2);
    // The first twin clipped to the limit on its own norm, its direction kept; the second,
    // under the limit, untouched (a joint clip of the pair would have scaled it too).
    assert!((norm(first_after) - 2.0).abs() < 1e-4, "clipped norm {}", norm(first_after));
    let scale = 2.0 / norm_first;
    for (a, b) in first_after.iter().zip(first) {
        assert!(
            (f64::from(*a) - f64::from(*b) * scale).abs() < 1e-5 * (1.0 + f64::from(b.abs())),
            "{a} vs {b} * {scale}"
        );
    }
    assert_eq!(second_after, second);
}

/// The statistics of a stream with a start of weight 1e-4 at mean 0, variance 1 (EPyMARL's
/// `RunningMeanStd`), computed directly: mean and population variance of all values.
fn direct(values: &[f64]) -> (f64, f64) {
    let eps = 1e-4;
    let n = values.len() as f64 + eps;
    let mean = values.iter().sum::<f64>() / n;
    let ss: f64 = values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() + eps * (1.0 + mean * mean);
    (mean, ss / n)
}

#[test]
fn reward_statistics_match_a_direct_computation_per_seed_and_survive_a_checkpoint() {
    let dev = cpu();
    // Two seeds, two reward columns, four batches of 32 rows per seed.
    let (seeds, cols, rows) = (2usize, 2usize, 32usize);
    let value = |batch: usize, s: usize, r: usize, c: usize| -> f32 {
        let k = (batch * 131 + s * 17 + r * 7 + c * 3) % 23;
        (k as f32 - 9.0) * (1.0 + 4.0 * s as f32) + 50.0 * c as f32 + 3.0 * batch as f32
    };
    let mut stats = RewardStats::new(seeds, cols, true, &dev);
    let mut solo = RewardStats::new(1, cols, true, &dev);
    let mut last = Vec::new();
    for batch in 0..4 {
        let data: Vec<f32> = (0..seeds)
            .flat_map(|s| (0..rows).flat_map(move |r| (0..cols).map(move |c| value(batch, s, r, c))))
            .collect();
        let t = Tensor::<2>::from_data(TensorData::new(data.clone(), [seeds * rows, cols]), &dev);
        last = stats.standardise(t).try_into_vec_as::<f32>().unwrap();
        // Seed 1 alone sees the same statistics as in the batch.
        let t1 = Tensor::<2>::from_data(TensorData::new(data[rows * cols..].to_vec(), [rows, cols]), &dev);
        solo.standardise(t1);
    }
    assert_eq!(stats.count(), (4 * rows) as f64);
    let (mean, var) = stats.read().unwrap();
    for s in 0..seeds {
        for c in 0..cols {
            let stream: Vec<f64> = (0..4).flat_map(|b| (0..rows).map(move |r| f64::from(value(b, s, r, c)))).collect();
            let (m, v) = direct(&stream);
            let (got_m, got_v) = (f64::from(mean[s * cols + c]), f64::from(var[s * cols + c]));
            assert!((got_m - m).abs() < 1e-3 * m.abs().max(1.0), "seed {s} column {c}: mean {got_m} vs {m}");
            assert!((got_v - v).abs() < 1e-3 * v, "seed {s} column {c}: var {got_v} vs {v}");
            // The last batch standardised with the updated statistics.
            let r = 5;
            let want = (f64::from(value(3, s, r, c)) - m) / v.sqrt();
            let got = f64::from(last[(s * rows + r) * cols + c]);
            assert!((got - want).abs() < 1e-3, "seed {s} column {c}: standardised {got} vs {want}");
        }
    }
    let (solo_mean, solo_var) = solo.read().unwrap();
    assert_eq!(solo_mean, mean[cols..].to_vec());
    assert_eq!(solo_var, var[cols..].to_vec());
    // A checkpoint round trip restores every value and the count.
    let dir = tempfile::tempdir().unwrap();
    stats.save(dir.path()).unwrap();
    let back = RewardStats::new(seeds, cols, true, &dev).load(dir.path()).unwrap();
    assert_eq!(back.read().unwrap(), (mean, var));
    assert_eq!(back.count(), stats.count());
    // A missing or mis-shaped file is an error that names it.
    let err = RewardStats::new(3, cols, true, &dev).load(dir.path()).unwrap_err();
    assert!(format!("{err:#}").contains("reward_stats.json"), "{err:#}");
    let empty = tempfile::tempdir().unwrap();
    let err = RewardStats::new(seeds, cols, true, &dev).load(empty.path()).unwrap_err();
    assert!(format!("{err:#}").contains("missing"), "{err:#}");
}

#[test]
fn subtracting_the_reward_mean_makes_hovering_worth_more_than_finishing_scaling_does_not() {
    // Two actions in one state: "finish" ends the episode with one reward of -2 (the last
    // costly step to a task); "hover" pays -1 and stays, bootstrapped through the time limit
    // as every learner here does: Q(hover) = r_hover / (1 - gamma). With the raw rewards
    // finishing is right (-2 > -100). The running statistics come from a stream of both
    // rewards, as a poor policy's mostly negative rewards are (mean -1.5, std 0.5).
    let dev = cpu();
    let gamma = 0.99_f64;
    let (finish, hover) = (-2.0_f32, -1.0_f32);
    let stream: Vec<f32> = (0..256).map(|i| if i % 2 == 0 { finish } else { hover }).collect();
    let rescaled = |shift: bool| -> (f64, f64) {
        let mut stats = RewardStats::new(1, 1, shift, &dev);
        stats.standardise(Tensor::<2>::from_data(TensorData::new(stream.clone(), [stream.len(), 1]), &dev));
        // The two rewards through the updated statistics (a batch of their own would move
        // them; read them off a batch of the same stream instead).
        let out = stats
            .standardise(Tensor::<2>::from_data(TensorData::new(stream.clone(), [stream.len(), 1]), &dev))
            .try_into_vec_as::<f32>()
            .unwrap();
        (f64::from(out[0]), f64::from(out[1]))
    };
    let q = |(r_finish, r_hover): (f64, f64)| (r_finish, r_hover / (1.0 - gamma));
    let (raw_finish, raw_hover) = q((f64::from(finish), f64::from(hover)));
    assert!(raw_finish > raw_hover, "raw rewards: finishing ({raw_finish}) beats hovering ({raw_hover})");
    // Today's form: (r - mean) / std turns hovering into +1 per step, worth +100.
    let (r_f, r_h) = rescaled(true);
    assert!((r_f + 1.0).abs() < 1e-3 && (r_h - 1.0).abs() < 1e-3, "standardised rewards {r_f}, {r_h}");
    let (s_finish, s_hover) = q((r_f, r_h));
    assert!(s_hover > s_finish, "the shift makes hovering ({s_hover}) beat finishing ({s_finish})");
    // The scale-only form: r / std keeps the order of every return.
    let (r_f, r_h) = rescaled(false);
    assert!(
        (r_f - f64::from(finish) / 0.5).abs() < 1e-2 && (r_h - f64::from(hover) / 0.5).abs() < 1e-2,
        "{r_f}, {r_h}"
    );
    let (c_finish, c_hover) = q((r_f, r_h));
    assert!(c_finish > c_hover, "scaled: finishing ({c_finish}) still beats hovering ({c_hover})");
}

#[test]
fn standardise_rewards_reads_false_true_and_scale() {
    use uav_marl::algo::stabilize::RewardScaling;
    use uav_marl::config::{Config, Setting};
    for (text, want) in
        [("false", RewardScaling::Raw), ("true", RewardScaling::Standardise), ("scale", RewardScaling::Scale)]
    {
        let cfg = Config::paper().with_settings(&[Setting::new("vdn.standardise_rewards", text)]).unwrap();
        assert_eq!(cfg.vdn.standardise_rewards, want);
        // And back through the TOML a run folder saves.
        let again = Config::from_toml_str(&cfg.to_toml(), "saved").unwrap();
        assert_eq!(again.vdn.standardise_rewards, want);
    }
    let err = format!(
        "{:#}",
        Config::paper().with_settings(&[Setting::new("coma.standardise_rewards", "shift")]).unwrap_err()
    );
    assert!(err.contains("coma.standardise_rewards") && err.contains("\"scale\""), "{err}");
}
