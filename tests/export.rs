//! The ONNX export (`uav_marl::export`): every algorithm's greedy policy network, per-UAV and
//! shared, written as a graph whose evaluation (a reference interpreter of its five operators,
//! here) gives the network's scores within 1e-5 and whose argmax is `act`'s greedy action; the
//! inputs, outputs and metadata a user reads; the attention actor's graph of standard operators.

mod common;

use burn::tensor::{Distribution, Tensor};
use onnx_ir::{Message, ModelProto, TensorProto};
use uav_marl::algo::{Algorithm, PolicyNet};
use uav_marl::checkpoint::new_learner;
use uav_marl::config::Config;
use uav_marl::export::{OPSET, onnx_policy};

use common::cpu;

/// A dense f32 array with its shape.
#[derive(Clone, Debug)]
struct Array {
    dims: Vec<usize>,
    values: Vec<f32>,
}

impl Array {
    fn of(t: &TensorProto) -> Self {
        Self { dims: t.dims.iter().map(|&d| d as usize).collect(), values: t.float_data.clone() }
    }

    /// `[a, b, c]` with axes 0 and 1 swapped.
    fn swap01(&self) -> Self {
        let [a, b, c] = [self.dims[0], self.dims[1], self.dims[2]];
        let mut values = vec![0.0; self.values.len()];
        for i in 0..a {
            for j in 0..b {
                for k in 0..c {
                    values[(j * a + i) * c + k] = self.values[(i * b + j) * c + k];
                }
            }
        }
        Self { dims: vec![b, a, c], values }
    }

    /// Batched matmul `[G, B, K] x [G or 1, K, M]`.
    fn matmul(&self, w: &Self) -> Self {
        let [g, b, k] = [self.dims[0], self.dims[1], self.dims[2]];
        assert!(w.dims[0] == g || w.dims[0] == 1, "MatMul broadcast {:?} x {:?}", self.dims, w.dims);
        assert_eq!(w.dims[1], k);
        let m = w.dims[2];
        let mut values = vec![0.0; g * b * m];
        for gi in 0..g {
            let wg = if w.dims[0] == 1 { 0 } else { gi };
            for bi in 0..b {
                for mi in 0..m {
                    values[(gi * b + bi) * m + mi] =
                        (0..k).map(|ki| self.values[(gi * b + bi) * k + ki] * w.values[(wg * k + ki) * m + mi]).sum();
                }
            }
        }
        Self { dims: vec![g, b, m], values }
    }

    /// `self + bias` with bias `[G or 1, 1, M]`.
    fn add(&self, bias: &Self) -> Self {
        let [g, b, m] = [self.dims[0], self.dims[1], self.dims[2]];
        assert!(bias.dims[0] == g || bias.dims[0] == 1, "Add broadcast {:?} + {:?}", self.dims, bias.dims);
        assert_eq!(bias.dims[1..], [1, m]);
        let mut out = self.clone();
        for gi in 0..g {
            let bg = if bias.dims[0] == 1 { 0 } else { gi };
            for bi in 0..b {
                for mi in 0..m {
                    out.values[(gi * b + bi) * m + mi] += bias.values[bg * m + mi];
                }
            }
        }
        out
    }
}

/// Runs the graph of `model` on `obs` `[B, N, D]`: its `logits` and `actions`.
fn interpret(model: &ModelProto, obs: Array) -> (Array, Vec<i64>) {
    let graph = model.graph.as_ref().expect("a graph");
    let mut values: std::collections::HashMap<String, Array> =
        graph.initializer.iter().map(|t| (t.name.clone(), Array::of(t))).collect();
    values.insert("observations".into(), obs);
    let mut actions = Vec::new();
    for node in &graph.node {
        let input = |i: usize| values[&node.input[i]].clone();
        let out = match node.op_type.as_str() {
            "Transpose" => {
                assert_eq!(node.attribute[0].ints, [1, 0, 2]);
                input(0).swap01()
            }
            "MatMul" => input(0).matmul(&input(1)),
            "Add" => input(0).add(&input(1)),
            "Relu" => {
                let mut x = input(0);
                x.values.iter_mut().for_each(|v| *v = v.max(0.0));
                x
            }
            "ArgMax" => {
                let x = input(0);
                let c = x.dims[2];
                actions = x
                    .values
                    .chunks(c)
                    .map(|row| (0..c).fold(0, |best, i| if row[i] > row[best] { i } else { best }) as i64)
                    .collect();
                continue;
            }
            other => panic!("operator {other} is not one the export writes"),
        };
        values.insert(node.output[0].clone(), out);
    }
    (values["logits"].clone(), actions)
}

fn smoke() -> Config {
    Config::from_toml_str(include_str!("../configs/smoke.toml"), "smoke.toml").unwrap()
}

#[test]
fn every_policy_network_exports_with_its_scores_and_greedy_actions() {
    let device = cpu();
    for algo in Algorithm::ALL {
        for share in [false, true] {
            let mut cfg = smoke();
            (cfg.algorithm, cfg.train.share_params) = (algo, share);
            let p = cfg.env_params().unwrap();
            let (n, d) = (p.n_uavs, p.obs_dim());
            let learner = new_learner(&cfg, &[0], &device).unwrap();
            let net = learner.policy_net();
            let bytes = onnx_policy(&cfg, &net, Some(300)).unwrap();
            let model = ModelProto::parse_from_bytes(&bytes).unwrap();
            let what = format!("{} share={share}", algo.name());
            assert_eq!(model.opset_import[0].version, OPSET, "{what}");
            let graph = model.graph.as_ref().unwrap();
            assert_eq!(graph.input.iter().map(|i| i.name.as_str()).collect::<Vec<_>>(), ["observations"]);
            assert_eq!(graph.output.iter().map(|o| o.name.as_str()).collect::<Vec<_>>(), ["logits", "actions"]);
            let meta: std::collections::HashMap<_, _> =
                model.metadata_props.iter().map(|e| (e.key.as_str(), e.value.as_str())).collect();
            assert_eq!(meta["uav_marl.num_uavs"], n.to_string(), "{what}");
            assert_eq!(meta["uav_marl.obs_dim"], d.to_string(), "{what}");
            assert_eq!(meta["uav_marl.algorithm"], algo.name());
            assert_eq!(meta["uav_marl.episodes"], "300");
            assert_eq!(meta["uav_marl.config"], cfg.to_toml());
            // The graph's scores are the network's; their argmax is the greedy action.
            let b = 37;
            let obs = Tensor::<3>::random([b, n, d], Distribution::Uniform(-1.0, 1.0), &device);
            let want = net.scores(obs.clone()).try_into_vec_as::<f32>().unwrap();
            let greedy = learner.act(obs.clone(), false).into_data().convert::<i64>().try_to_vec::<i64>().unwrap();
            let input = Array { dims: vec![b, n, d], values: obs.try_into_vec_as::<f32>().unwrap() };
            let (logits, actions) = interpret(&model, input);
            assert_eq!(logits.dims, [b, n, 5], "{what}");
            let diff = logits.values.iter().zip(&want).map(|(a, w)| (a - w).abs()).fold(0.0, f32::max);
            assert!(diff <= 1e-5, "{what}: logits differ by {diff}");
            assert_eq!(actions, greedy, "{what}");
        }
    }
}

/// The attention actor's graph is checked by ONNX Runtime against the network in
/// `python/tests/test_onnx.py`; here its form: the operators, inputs, outputs and metadata.
#[test]
fn the_attention_actor_exports_as_a_graph_of_standard_operators() {
    let mut cfg = smoke();
    cfg.masac.actor = uav_marl::algo::mlp_or_attention::NetKind::Attention;
    let learner = new_learner(&cfg, &[0], &cpu()).unwrap();
    assert!(matches!(learner.policy_net(), PolicyNet::Attention(..)));
    let model = ModelProto::parse_from_bytes(&onnx_policy(&cfg, &learner.policy_net(), None).unwrap()).unwrap();
    let graph = model.graph.as_ref().unwrap();
    let mut ops: Vec<&str> = graph.node.iter().map(|n| n.op_type.as_str()).collect();
    ops.sort_unstable();
    ops.dedup();
    let standard = ["Add", "ArgMax", "Concat", "Div", "Equal", "MatMul", "Mul", "ReduceSum", "Relu", "Reshape"];
    let standard = [&standard[..], &["Slice", "Softmax", "Unsqueeze", "Where"]].concat();
    assert_eq!(ops, standard);
    assert_eq!(graph.node.last().unwrap().output, ["actions"]);
    let meta: std::collections::HashMap<_, _> =
        model.metadata_props.iter().map(|e| (e.key.as_str(), e.value.as_str())).collect();
    assert_eq!((meta["uav_marl.actor"], meta["uav_marl.episodes"]), ("attention", "unknown"));
    assert!(meta["uav_marl.obs_layout"].contains("per other UAV x1: offset/L (2), sensed;"), "{meta:?}");
    // With the neighbours' state each other UAV has 6 values, in the graph and the metadata.
    cfg.sensing.neighbour_state = true;
    let learner = new_learner(&cfg, &[0], &cpu()).unwrap();
    let model = ModelProto::parse_from_bytes(&onnx_policy(&cfg, &learner.policy_net(), None).unwrap()).unwrap();
    let meta: std::collections::HashMap<_, _> =
        model.metadata_props.iter().map(|e| (e.key.as_str(), e.value.as_str())).collect();
    let layout = "per other UAV x1: offset/L (2), velocity/v_max (2), working, sensed;";
    assert!(meta["uav_marl.obs_layout"].contains(layout), "{meta:?}");
    assert_eq!(meta["uav_marl.obs_dim"], cfg.env_params().unwrap().obs_dim().to_string());
    let initializers = &model.graph.as_ref().unwrap().initializer;
    let uavs = initializers.iter().find(|t| t.name == "uavs.shape").expect("the other UAVs' set's shape");
    assert_eq!(uavs.int64_data, [-1, 1, 6], "the other UAVs' set of the graph");
    // MAPPO's actor with the task relations: computed in the graph, from the same observation.
    cfg.algorithm = Algorithm::Mappo;
    (cfg.ppo.actor, cfg.ppo.task_relations) = (uav_marl::algo::mlp_or_attention::NetKind::Attention, true);
    let learner = new_learner(&cfg, &[0], &cpu()).unwrap();
    let model = ModelProto::parse_from_bytes(&onnx_policy(&cfg, &learner.policy_net(), None).unwrap()).unwrap();
    let graph = model.graph.as_ref().unwrap();
    let ops: std::collections::BTreeSet<&str> = graph.node.iter().map(|n| n.op_type.as_str()).collect();
    let relations = ["Cast", "Clip", "Less", "ReduceMin", "Sqrt", "Sub", "Transpose"];
    assert!(relations.iter().all(|op| ops.contains(op)), "{ops:?}");
    let embed = graph.initializer.iter().find(|t| t.name == "tasks.embed.weight").expect("the task embedding");
    assert_eq!(embed.dims[0], 6, "the related task entity: offset, share, none, gap, open");
    // With the claims too: each UAV's nearest open task, in the graph.
    cfg.ppo.task_claims = true;
    let learner = new_learner(&cfg, &[0], &cpu()).unwrap();
    let model = ModelProto::parse_from_bytes(&onnx_policy(&cfg, &learner.policy_net(), None).unwrap()).unwrap();
    let graph = model.graph.as_ref().unwrap();
    let ops: std::collections::BTreeSet<&str> = graph.node.iter().map(|n| n.op_type.as_str()).collect();
    assert!(["LessOrEqual", "Greater"].iter().all(|op| ops.contains(op)), "{ops:?}");
    let embed = graph.initializer.iter().find(|t| t.name == "tasks.embed.weight").expect("the task embedding");
    assert_eq!(embed.dims[0], 8, "the claimed task entity: offset, share, none, gap, own claim, claimed, open");
    // MA-SAC's attention actor with the claims (masac.task_relations, masac.task_claims): the same graph.
    cfg.algorithm = Algorithm::Masac;
    (cfg.ppo.task_relations, cfg.ppo.task_claims) = (false, false);
    (cfg.masac.task_relations, cfg.masac.task_claims) = (true, true);
    let learner = new_learner(&cfg, &[0], &cpu()).unwrap();
    let claimed = onnx_policy(&cfg, &learner.policy_net(), None).unwrap();
    let claimed = ModelProto::parse_from_bytes(&claimed).unwrap();
    let embed = claimed.graph.as_ref().unwrap().initializer.iter().find(|t| t.name == "tasks.embed.weight").unwrap();
    assert_eq!(embed.dims[0], 8, "MA-SAC's claimed task entity");
}
