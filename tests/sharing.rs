//! Parameter sharing (`train.share_params`): one network for all UAVs with a one-hot UAV id in
//! its input, in every algorithm, trained, checkpointed and loaded.

mod common;

use common::*;
use uav_marl::algo::Algorithm;
use uav_marl::algo::nets::{StackedLinear, StackedMlp};
use uav_marl::checkpoint::new_learner;
use uav_marl::config::Config;
use uav_marl::env::Engine;
use uav_marl::log::metrics::read_csv;
use uav_marl::run::{run, run_seeds};

use burn::module::{Module, Param};
use burn::tensor::{Distribution, Tensor, TensorData};

/// Network initialization draws from the process-wide device generator: the tests of this file
/// take turns, so that parallel test threads do not disturb each other's draws.
static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The networks `net .. net + 1` of a shared stack as a per-group stack (`agents = 1`) whose
/// input carries the id explicitly.
fn one_network(shared: &StackedMlp, net: usize) -> StackedMlp {
    let cut = |p: &Param<Tensor<3>>| Param::from_tensor(p.val().narrow(0, net, 1));
    let layers = shared.layers.iter().map(|l| StackedLinear { weight: cut(&l.weight), bias: cut(&l.bias) }).collect();
    StackedMlp { layers, agents: 1 }
}

#[test]
fn a_shared_network_is_one_mlp_with_the_agent_id_in_its_input() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    let device = cpu();
    device.seed(3);
    // Two networks (two seeds, or twins) each shared by 3 agents: groups 0-2 and 3-5.
    let (groups, agents, d, b) = (6, 3, 4, 7);
    let shared = StackedMlp::sharing(groups, agents, d, 8, 5, &device);
    assert_eq!(shared.layers[0].weight.val().dims(), [2, d + agents, 8], "the id inputs are part of the first layer");
    assert_eq!(shared.num_params(), 2 * ((d + 3 + 1) * 8 + 9 * 8 + 9 * 5));
    let x = Tensor::<3>::random([groups, b, d], Distribution::Uniform(-1.0, 1.0), &device);
    let y = shared.forward(x.clone());
    assert_eq!(y.dims(), [groups, b, 5]);
    let y = y.try_into_vec_as::<f32>().unwrap();
    for g in 0..groups {
        let mut id = vec![0.0f32; agents];
        id[g % agents] = 1.0;
        let id = Tensor::<3>::from_data(TensorData::new(id, [1, 1, agents]), &device).expand([1, b, agents]);
        let input = Tensor::cat(vec![x.clone().narrow(0, g, 1), id], 2);
        let want = one_network(&shared, g / agents).forward(input).try_into_vec_as::<f32>().unwrap();
        let got = &y[g * b * 5..(g + 1) * b * 5];
        let diff = got.iter().zip(&want).map(|(a, w)| (a - w).abs()).fold(0.0, f32::max);
        assert!(diff < 1e-5, "group {g}: {diff}");
    }
    // Seed slices cut whole networks; a cut through one is refused.
    let part = shared.narrow(3..6);
    assert_eq!(part.layers[0].weight.val().dims()[0], 1);
    let again = StackedMlp::cat(&[shared.narrow(0..3), part]);
    assert_eq!(again.forward(x.clone()).try_into_vec_as::<f32>().unwrap(), y);
    assert!(std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| shared.narrow(1..4))).is_err());
}

/// The per-UAV actors hold N networks, the shared one a single network with N more inputs.
#[test]
fn every_algorithm_shares_its_networks_and_trains_with_them() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let device = cpu();
    for algo in Algorithm::ALL {
        let mut cfg = Config::from_file(&tiny_config(dir.path())).unwrap();
        cfg.algorithm = algo;
        let per_uav = new_learner(&cfg, &[0], &device).unwrap();
        cfg.train.share_params = true;
        let shared = new_learner(&cfg, &[0], &device).unwrap();
        let (a, b) = (dir.path().join(format!("{}_per_uav", algo.name())), dir.path().join(algo.name()));
        for (learner, out) in [(&per_uav, &a), (&shared, &b)] {
            std::fs::create_dir_all(out).unwrap();
            learner.save(out).unwrap();
        }
        let policy = if matches!(algo, Algorithm::Vdn | Algorithm::Qmix) { "q.bpk" } else { "actor.bpk" };
        let size = |d: &std::path::Path| std::fs::metadata(d.join(policy)).unwrap().len() as f64;
        let n = cfg.scenario.uavs as f64;
        assert!(size(&b) < size(&a) / n * 1.2, "{}: shared {} per-UAV {}", algo.name(), size(&b), size(&a));
        // A short training with shared networks, its checkpoint evaluated.
        let out = dir.path().join(format!("{}_run", algo.name()));
        let episodes = if algo == Algorithm::Coma { 400 } else { 200 };
        let opts = run_options(&cfg, &out, 0, episodes, 20, Engine::Fused);
        let summary = run(&opts, &device).unwrap();
        assert!(summary.metrics.mean_return.is_finite(), "{}: {:?}", algo.name(), summary.metrics);
        // A shared checkpoint does not load into per-UAV networks: a clear error names the file.
        cfg.train.share_params = false;
        let err = uav_marl::checkpoint::load_learner(&cfg, &[0], &device, &out.join("checkpoint"), true).err().unwrap();
        assert!(format!("{err:#}").contains(policy), "{}: {err:#}", algo.name());
    }
}

/// Shared networks in a batch of seeds: each seed's network is one group of the stack, and a
/// batched seed gives the numbers of its solo run.
#[test]
fn a_batched_seed_with_shared_networks_gives_its_solo_numbers() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::from_file(&tiny_config(dir.path())).unwrap();
    cfg.train.share_params = true;
    let device = cpu();
    let batch = dir.path().join("batch");
    let opts: Vec<_> = [4, 7]
        .iter()
        .map(|&s| run_options(&cfg, &batch.join(format!("seed_{s}")), s, 200, 20, Engine::Fused))
        .collect();
    let together = run_seeds(&opts, Some(&batch.join("batch")), &device).unwrap();
    let alone = run(&run_options(&cfg, &dir.path().join("alone_7"), 7, 200, 20, Engine::Fused), &device).unwrap();
    let (a, b) = (
        read_csv(&batch.join("seed_7/metrics.csv")).unwrap(),
        read_csv(&dir.path().join("alone_7/metrics.csv")).unwrap(),
    );
    assert_eq!(a.len(), b.len());
    assert!(a.last().unwrap().updates > 20, "the rows cover training: {:?}", a.last());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.episodes, x.updates), (y.episodes, y.updates));
        for (u, v) in [(x.mean_return, y.mean_return), (x.critic_loss, y.critic_loss), (x.alpha, y.alpha)] {
            assert!((u - v).abs() <= 1e-3 * (1.0 + u.abs().max(v.abs())), "batched {u} alone {v}\n{x:?}\n{y:?}");
        }
    }
    let (m1, m2) = (&together[1].metrics, &alone.metrics);
    assert!((m1.mean_return - m2.mean_return).abs() < 1e-3 * (1.0 + m2.mean_return.abs()), "{m1:?}\n{m2:?}");
}
