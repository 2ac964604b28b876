//! `uav-marl export`: a trained run's greedy policy as an ONNX graph (ONNX's own message types,
//! from burn's `onnx-ir`), so that ONNX Runtime and other ONNX tools run it outside this crate.
//!
//! The graph (opset [`OPSET`], IR version [`IR_VERSION`]): input `observations` `[batch, N, D]`
//! float32 (the environment's observations, [`crate::env`]'s order); outputs `logits`
//! `[batch, N, 5]` float32 (the policy network's scores: the actors' logits, VDN's and QMIX's
//! Q values) and `actions` `[batch, N]` int64, their argmax: the greedy actions `eval` takes.
//! N and D are fixed by the scenario and part of the graph, so that a mismatched input is
//! refused by the runtime. The stacked MLPs (per-UAV or shared) and MA-SAC's entity-attention
//! actor both export. The model's metadata ([`metadata`]) names the observation layout and
//! its version, the counts, the algorithm, the run's config and its hash.

use std::path::Path;

use anyhow::{Context, Result};
use burn::nn::Linear;
use burn::tensor::Tensor;
use onnx_ir::AttributeType;
use onnx_ir::{AttributeProto, GraphProto, Message, ModelProto, NodeProto, TensorProto, ValueInfoProto};

use crate::algo::PolicyNet;
use crate::algo::attention::{
    EntityAttention, MASKED, OWN_HEAD, OWN_TAIL, ObsLayout, RELATION_FAR, RELATION_GAP_SCALE, TaskRelations,
    UAV_WORKING,
};
use crate::algo::nets::StackedMlp;
use crate::config::Config;
use crate::env::{NUM_ACTIONS, OBS_LAYOUT_VERSION};

/// The ONNX operator set the graph uses (ONNX Runtime 1.13 and later).
pub const OPSET: i64 = 17;
/// The ONNX IR version of the file.
pub const IR_VERSION: i64 = 8;

/// ONNX's element type numbers.
const FLOAT: i32 = 1;
const INT64: i32 = 7;

/// The model's metadata (`metadata_props`), key by key: `uav_marl.obs_layout` (the order of one
/// UAV's observation values, with their counts) and `uav_marl.obs_layout_version`,
/// `uav_marl.num_uavs`, `.num_tasks`, `.num_obstacles`, `.obs_dim`, `.num_actions`, `.actions`
/// (their names by index), `.algorithm`, `.actor`, `.episodes`, `.config` (the run's
/// `config.toml`), `.config_hash` (`xxh3:` and the 64-bit XXH3 hash of that text) and
/// `.version` (this crate's); `episodes` is the checkpoint's count (`None`: unknown).
pub fn metadata(cfg: &Config, net: &PolicyNet<'_>, episodes: Option<u64>) -> Result<Vec<(String, String)>> {
    let p = cfg.env_params()?;
    let toml = cfg.to_toml();
    let (n, m, k) = (p.n_uavs, p.n_tasks, p.n_obstacles);
    let other =
        if p.neighbour_state { "offset/L (2), velocity/v_max (2), working, sensed" } else { "offset/L (2), sensed" };
    let layout = format!(
        "own position/L (2), velocity/v_max (2), working, crashed; per task x{m}: offset/L (2), open; \
         per other UAV x{}: {other}; per obstacle x{k}: offset/L (2), (radius+buffer)/L, sensed; \
         base distance/L; step/T",
        n - 1
    );
    let entries = [
        ("obs_layout", layout),
        ("obs_layout_version", OBS_LAYOUT_VERSION.to_string()),
        ("num_uavs", n.to_string()),
        ("num_tasks", m.to_string()),
        ("num_obstacles", k.to_string()),
        ("obs_dim", p.obs_dim().to_string()),
        ("num_actions", NUM_ACTIONS.to_string()),
        ("actions", "front,back,left,right,hover".into()),
        ("algorithm", cfg.algorithm.name().into()),
        ("actor", net.kind().into()),
        ("episodes", episodes.map_or_else(|| "unknown".into(), |e| e.to_string())),
        ("config_hash", format!("xxh3:{:016x}", xxhash_rust::xxh3::xxh3_64(toml.as_bytes()))),
        ("config", toml),
        ("version", env!("CARGO_PKG_VERSION").into()),
    ];
    Ok(entries.into_iter().map(|(key, value)| (format!("uav_marl.{key}"), value)).collect())
}

/// The ONNX model (serialized) of the greedy policy `net` of a run of `cfg`, trained for
/// `episodes` (see [`metadata`]).
///
/// # Errors
/// For a network that does not fit the scenario of `cfg`.
pub fn onnx_policy(cfg: &Config, net: &PolicyNet<'_>, episodes: Option<u64>) -> Result<Vec<u8>> {
    let p = cfg.env_params()?;
    let (n, d) = (p.n_uavs, p.obs_dim());
    let mut g = Graph::default();
    g.graph.name = format!("uav_marl_{}_policy", cfg.algorithm.name());
    g.graph.input.push(value_info("observations", FLOAT, &[Dim::Batch, Dim::Fixed(n), Dim::Fixed(d)]));
    g.graph.output.push(value_info("logits", FLOAT, &[Dim::Batch, Dim::Fixed(n), Dim::Fixed(NUM_ACTIONS)]));
    g.graph.output.push(value_info("actions", INT64, &[Dim::Batch, Dim::Fixed(n)]));
    match net {
        PolicyNet::Mlp(mlp) => mlp_graph(&mut g, mlp, n, d)?,
        PolicyNet::Attention(actor, layout) => {
            anyhow::ensure!(
                layout.dim() == d,
                "the actor reads {} observation values, the scenario has {d}",
                layout.dim()
            );
            attention_graph(&mut g, actor, *layout)?
        }
    }
    g.node("ArgMax", &["logits"], "actions", vec![int("axis", 2), int("keepdims", 0)]);
    let mut model = ModelProto {
        ir_version: IR_VERSION,
        producer_name: "uav-marl".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: format!(
            "Greedy policy of a uav-marl {} run: observations [batch, {n}, {d}] float32 -> logits [batch, {n}, \
             {NUM_ACTIONS}], actions [batch, {n}] int64 (argmax of the logits)",
            cfg.algorithm.label()
        ),
        graph: Some(g.graph).into(),
        ..Default::default()
    };
    model.opset_import.push(Default::default());
    let opset = model.opset_import.last_mut().expect("pushed");
    (opset.domain, opset.version) = (String::new(), OPSET);
    for (key, value) in metadata(cfg, net, episodes)? {
        model.metadata_props.push(Default::default());
        let entry = model.metadata_props.last_mut().expect("pushed");
        (entry.key, entry.value) = (key, value);
    }
    model.write_to_bytes().context("serializing the ONNX model")
}

/// Writes `bytes` to `file` atomically (a temporary file beside it, then a rename).
pub fn write_file(file: &Path, bytes: &[u8]) -> Result<()> {
    let name = file.file_name().with_context(|| format!("{} names no file", file.display()))?;
    let tmp = file.with_file_name(format!(".{}.tmp", name.to_string_lossy()));
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, file).with_context(|| format!("cannot move {} to {}", tmp.display(), file.display()))
}

/// The stacked MLPs of `mlp` for N UAVs with D observation values, from `observations` to
/// `logits`: UAV-major groups `[N, batch, D]` through `[G, in, out]` weights and `[G, 1, out]`
/// biases with G = N (a network per UAV) or 1 (shared; MatMul broadcasts it), except that a
/// shared network's first layer takes its one-hot UAV-id rows into a per-UAV bias
/// `[N, 1, hidden]`, as [`StackedMlp::forward`] does.
fn mlp_graph(g: &mut Graph, mlp: &StackedMlp, n: usize, d: usize) -> Result<()> {
    let a = mlp.agents;
    let nets = mlp.layers[0].weight.val().dims()[0];
    let per_uav = a == 1 && nets == n;
    anyhow::ensure!(
        per_uav || (a == n && nets == 1),
        "the policy holds {nets} network(s) for {a} UAV(s) each, not one per UAV or one shared by the scenario's {n}"
    );
    let mut x = g.node("Transpose", &["observations"], "groups", vec![ints("perm", &[1, 0, 2])]);
    let last = mlp.layers.len() - 1;
    for (i, l) in mlp.layers.iter().enumerate() {
        let (mut weight, mut weight_dims) = values(l.weight.val())?;
        let (mut bias, mut bias_dims) = values(l.bias.val())?;
        let (d_in, d_out) = (weight_dims[1], weight_dims[2]);
        if i == 0 {
            let ids = if per_uav { 0 } else { n };
            anyhow::ensure!(
                d_in == d + ids,
                "the policy reads {} observation values, the scenario has {d}",
                d_in - ids
            );
            if !per_uav {
                // Rows [0, D) act on the observation; row D + u is UAV u's id.
                let id_rows = weight.split_off(d * d_out);
                bias = (0..n * d_out).map(|at| bias[at % d_out] + id_rows[at]).collect();
                (weight_dims, bias_dims) = (vec![1, d, d_out], vec![n, 1, d_out]);
            }
        }
        if i == last {
            anyhow::ensure!(d_out == NUM_ACTIONS, "the policy scores {d_out} actions, not {NUM_ACTIONS}");
        }
        let w = g.constant(&format!("layer{i}.weight"), &weight_dims, weight);
        let b = g.constant(&format!("layer{i}.bias"), &bias_dims, bias);
        let product = g.node("MatMul", &[&x, &w], &format!("layer{i}.matmul"), vec![]);
        x = g.node("Add", &[&product, &b], &format!("layer{i}.add"), vec![]);
        if i < last {
            x = g.node("Relu", &[&x], &format!("layer{i}.relu"), vec![]);
        }
    }
    g.node("Transpose", &[&x], "logits", vec![ints("perm", &[1, 0, 2])]);
    Ok(())
}

/// The entity-attention actor of [`EntityAttention::attend`] on the observation layout
/// `layout`, from `observations` to `logits`: every UAV's observation a row `[batch N, D]`,
/// its own values ([`OWN_HEAD`] first, [`OWN_TAIL`] last) and its entity sets sliced out, each set's
/// summary the values of its entities weighted by the masked softmax of the query-key scores,
/// with the key and value layers off the entities as [`EntityAttention::attend`] computes them
/// (zero for a set without entities), the head over the own embedding and the summaries; a
/// network with task relations relates the task set to the other UAVs' first
/// ([`task_relations_graph`]).
fn attention_graph(g: &mut Graph, net: &EntityAttention, layout: ObsLayout) -> Result<()> {
    let (n, d) = (layout.n, layout.dim());
    let l = net.layers();
    let rows_shape = g.ints_constant("rows.shape", &[-1, d as i64]);
    let rows = g.node("Reshape", &["observations", &rows_shape], "rows", vec![]);
    let head = g.slice(&rows, "own.head", 1, 0, OWN_HEAD);
    let tail = g.slice(&rows, "own.tail", 1, d - OWN_TAIL, d);
    let own = g.node("Concat", &[&head, &tail], "own", vec![int("axis", 1)]);
    let own = g.linear(&own, "own.embed", l.own)?;
    let me = g.node("Relu", &[&own], "me", vec![]);
    let width = l.query.weight.val().dims()[1];
    let query = g.linear(&me, "query", l.query)?;
    // The query against the keys' weight (the scores' shared key bias cancels in the softmax).
    let (key_t, key_t_dims) = values(l.key.weight.val().transpose())?;
    let key_t = g.constant("key.weight.transposed", &key_t_dims, key_t);
    let q_keys = g.node("MatMul", &[&query, &key_t], "query.keys", vec![]);
    let scale = g.constant("scale", &[], vec![(width as f32).sqrt()]);
    let q_keys = g.node("Div", &[&q_keys, &scale], "query.keys.scaled", vec![]);
    let axis1 = g.ints_constant("axis1", &[1]);
    let axis2 = g.ints_constant("axis2", &[2]);
    let q = g.node("Unsqueeze", &[&q_keys, &axis1], "query.row", vec![]);
    let (value_w, value_w_dims) = values(l.value.weight.val())?;
    let value_w = g.constant("value.weight", &value_w_dims, value_w);
    let value_b = match &l.value.bias {
        Some(b) => {
            let (b, dims) = values(b.val())?;
            Some(g.constant("value.bias", &dims, b))
        }
        None => None,
    };
    let masked = g.constant("masked", &[], vec![MASKED]);
    let zero = g.constant("zero", &[], vec![0.0]);
    let names = ["tasks", "uavs", "obstacles"];
    // Each set's entities [batch N, count, dim] (None for a set without entities).
    let mut sets: Vec<Option<(String, usize)>> = layout
        .spans()
        .into_iter()
        .zip(names)
        .map(|(span, set)| {
            (span.count > 0).then(|| {
                let flat = g.slice(&rows, &format!("{set}.flat"), 1, span.start, span.end());
                let shape = g.ints_constant(&format!("{set}.shape"), &[-1, span.count as i64, span.dim as i64]);
                (g.node("Reshape", &[&flat, &shape], &format!("{set}.feats"), vec![]), span.dim)
            })
        })
        .collect();
    let relations = net.task_relations();
    if relations != TaskRelations::Off {
        if let Some((tasks, _)) = &sets[0] {
            let claims = relations == TaskRelations::Claims;
            sets[0] = Some((task_relations_graph(g, tasks, sets[1].as_ref(), claims)?, relations.task_dim()));
        }
    }
    let mut summaries = vec![me.clone()];
    for ((feats, embed), set) in sets.into_iter().zip(l.sets).zip(names) {
        let Some((feats, dim)) = feats else {
            summaries.push(g.node("Mul", &[&me, &zero], &format!("{set}.summary"), vec![]));
            continue;
        };
        let mask = g.slice(&feats, &format!("{set}.mask"), 2, dim - 1, dim);
        let e = g.linear(&feats, &format!("{set}.embed"), embed)?;
        let e = g.node("Relu", &[&e], &format!("{set}.embedding"), vec![]);
        let qe = g.node("Mul", &[&q, &e], &format!("{set}.qe"), vec![]);
        let scores = g.node("ReduceSum", &[&qe, &axis2], &format!("{set}.scores"), vec![int("keepdims", 1)]);
        let off = g.node("Equal", &[&mask, &zero], &format!("{set}.off"), vec![]);
        let scores = g.node("Where", &[&off, &masked, &scores], &format!("{set}.masked"), vec![]);
        let soft = g.node("Softmax", &[&scores], &format!("{set}.softmax"), vec![int("axis", 1)]);
        let weights = g.node("Mul", &[&soft, &mask], &format!("{set}.weights"), vec![]);
        let weighted = g.node("Mul", &[&weights, &e], &format!("{set}.weighted"), vec![]);
        let pooled = g.node("ReduceSum", &[&weighted, &axis1], &format!("{set}.pooled"), vec![int("keepdims", 0)]);
        let product = g.node("MatMul", &[&pooled, &value_w], &format!("{set}.values"), vec![]);
        summaries.push(match &value_b {
            Some(b) => {
                let total = g.node("ReduceSum", &[&weights, &axis1], &format!("{set}.total"), vec![int("keepdims", 0)]);
                let bias = g.node("Mul", &[&total, b], &format!("{set}.value_bias"), vec![]);
                g.node("Add", &[&product, &bias], &format!("{set}.summary"), vec![])
            }
            None => product,
        });
    }
    let refs: Vec<&str> = summaries.iter().map(String::as_str).collect();
    let joined = g.node("Concat", &refs, "summaries", vec![int("axis", 1)]);
    let hidden = g.linear(&joined, "hidden", l.hidden)?;
    let hidden = g.node("Relu", &[&hidden], "hidden.relu", vec![]);
    let out = g.linear(&hidden, "out", l.out)?;
    let shape = g.ints_constant("logits.shape", &[-1, n as i64, NUM_ACTIONS as i64]);
    g.node("Reshape", &[&out, &shape], "logits", vec![]);
    Ok(())
}

/// [`crate::algo::attention::relate_tasks`] in the graph: the task set `tasks` `[batch N, M, 3]` with each task's
/// relations to the other UAVs' set `uavs` (`[batch N, N - 1, du]` and its `du`, or None), as
/// `[batch N, M, 6]` (`[batch N, M, 8]` with `claims`) named `tasks.related`.
fn task_relations_graph(g: &mut Graph, tasks: &str, uavs: Option<&(String, usize)>, claims: bool) -> Result<String> {
    let (zero, one) = (g.constant("rel.zero", &[], vec![0.0]), g.constant("rel.one", &[], vec![1.0]));
    let far = g.constant("rel.far", &[], vec![RELATION_FAR]);
    let offset = g.slice(tasks, "rel.offset", 2, 0, 2);
    let open = g.slice(tasks, "rel.open", 2, 2, 3);
    let axis2 = g.ints_constant("rel.axis2", &[2]);
    // With the claims: distances to closed tasks pushed beyond the arena, for the nearest open task.
    let closed_far = claims.then(|| {
        let closed = g.node("Sub", &[&one, &open], "rel.closed", vec![]);
        g.node("Mul", &[&closed, &far], "rel.closed.far", vec![]) // [batch N, M, 1]
    });
    let squares = g.node("Mul", &[&offset, &offset], "rel.own.squares", vec![]);
    let own = g.node("ReduceSum", &[&squares, &axis2], "rel.own.sum", vec![int("keepdims", 1)]);
    let own = g.node("Sqrt", &[&own], "rel.own", vec![]); // [batch N, M, 1]
    let (nearer, nearest, claimed) = match uavs {
        Some((uavs, du)) => {
            let du = *du;
            let flag = g.slice(uavs, "rel.flag", 2, du - 1, du);
            let counted = if du > UAV_WORKING + 1 {
                let working = g.slice(uavs, "rel.working", 2, UAV_WORKING, UAV_WORKING + 1);
                g.node("Mul", &[&flag, &working], "rel.counted.column", vec![])
            } else {
                flag
            };
            let perm = vec![ints("perm", &[0, 2, 1])];
            let counted = g.node("Transpose", &[&counted], "rel.counted", perm); // [batch N, 1, N - 1]
            let at = g.slice(uavs, "rel.at", 2, 0, 2);
            let axis1 = g.ints_constant("rel.axis1", &[1]);
            let at = g.node("Unsqueeze", &[&at, &axis1], "rel.at.row", vec![]); // [batch N, 1, N - 1, 2]
            let from = g.node("Unsqueeze", &[&offset, &axis2], "rel.offset.column", vec![]); // [batch N, M, 1, 2]
            let between = g.node("Sub", &[&from, &at], "rel.between", vec![]);
            let squares = g.node("Mul", &[&between, &between], "rel.between.squares", vec![]);
            let axis3 = g.ints_constant("rel.axis3", &[3]);
            let dist = g.node("ReduceSum", &[&squares, &axis3], "rel.dist.sum", vec![int("keepdims", 0)]);
            let dist = g.node("Sqrt", &[&dist], "rel.dist", vec![]); // [batch N, M, N - 1]
            let less = g.node("Less", &[&dist, &own], "rel.less", vec![]);
            let less = g.node("Cast", &[&less], "rel.less.float", vec![int("to", FLOAT as i64)]);
            let nearer = g.node("Mul", &[&less, &counted], "rel.nearer.each", vec![]);
            // Each teammate's claim: the open task nearest to it.
            let claimed = closed_far.as_ref().map(|closed_far| {
                let claim = nearest_open_graph(g, &dist, closed_far, &open, "rel.claim");
                let claim = g.node("Mul", &[&claim, &nearer], "rel.claim.nearer", vec![]);
                let claim = g.node("ReduceSum", &[&claim, &axis2], "rel.claim.count", vec![int("keepdims", 1)]);
                let claimed = g.node("Greater", &[&claim, &zero], "rel.claimed.bool", vec![]);
                g.node("Cast", &[&claimed], "rel.claimed", vec![int("to", FLOAT as i64)])
            });
            let nearer = g.node("ReduceSum", &[&nearer, &axis2], "rel.nearer", vec![int("keepdims", 1)]);
            let uncounted = g.node("Sub", &[&one, &counted], "rel.uncounted", vec![]);
            let pushed = g.node("Mul", &[&uncounted, &far], "rel.pushed", vec![]);
            let dist = g.node("Add", &[&dist, &pushed], "rel.dist.counted", vec![]);
            let nearest = g.node("ReduceMin", &[&dist], "rel.nearest", vec![ints("axes", &[2]), int("keepdims", 1)]);
            (nearer, nearest, claimed)
        }
        None => {
            let nearer = g.node("Mul", &[&own, &zero], "rel.nearer", vec![]);
            let nearest = g.node("Add", &[&nearer, &far], "rel.nearest", vec![]);
            (nearer.clone(), nearest, closed_far.as_ref().map(|_| nearer))
        }
    };
    let plus = g.node("Add", &[&nearer, &one], "rel.nearer.plus", vec![]);
    let share = g.node("Div", &[&nearer, &plus], "rel.share", vec![]);
    let none = g.node("Equal", &[&nearer, &zero], "rel.none.bool", vec![]);
    let none = g.node("Cast", &[&none], "rel.none", vec![int("to", FLOAT as i64)]);
    let scale = g.constant("rel.gap.scale", &[], vec![RELATION_GAP_SCALE]);
    let gap = g.node("Sub", &[&nearest, &own], "rel.gap.raw", vec![]);
    let gap = g.node("Mul", &[&gap, &scale], "rel.gap.scaled", vec![]);
    let (low, high) = (g.constant("rel.gap.low", &[], vec![-1.0]), g.constant("rel.gap.high", &[], vec![1.0]));
    let gap = g.node("Clip", &[&gap, &low, &high], "rel.gap", vec![]);
    let mut values = vec![offset, share, none, gap];
    if let (Some(claimed), Some(closed_far)) = (claimed, &closed_far) {
        values.push(nearest_open_graph(g, &own, closed_far, &open, "rel.own.claim"));
        values.push(claimed);
    }
    values.push(open);
    let refs: Vec<&str> = values.iter().map(String::as_str).collect();
    Ok(g.node("Concat", &refs, "tasks.related", vec![int("axis", 2)]))
}

/// `nearest_open` of [`crate::algo::attention::relate_tasks`] in the graph: whether each task is
/// the nearest open task of each point of `dist` (`[batch N, M, L]`), closed tasks pushed away by
/// `closed_far` and masked by `open` (`[batch N, M, 1]`); its nodes named after `name`.
fn nearest_open_graph(g: &mut Graph, dist: &str, closed_far: &str, open: &str, name: &str) -> String {
    let to_open = g.node("Add", &[dist, closed_far], &format!("{name}.to_open"), vec![]);
    let first =
        g.node("ReduceMin", &[&to_open], &format!("{name}.first"), vec![ints("axes", &[1]), int("keepdims", 1)]);
    let nearest = g.node("LessOrEqual", &[&to_open, &first], &format!("{name}.bool"), vec![]);
    let nearest = g.node("Cast", &[&nearest], &format!("{name}.float"), vec![int("to", FLOAT as i64)]);
    g.node("Mul", &[&nearest, open], name, vec![])
}

/// A parameter's values and shape.
fn values<const R: usize>(t: Tensor<R>) -> Result<(Vec<f32>, Vec<usize>)> {
    let dims = t.dims().to_vec();
    let values = t.try_into_vec_as::<f32>().map_err(|e| anyhow::anyhow!("reading a parameter: {e:?}"))?;
    Ok((values, dims))
}

/// A graph being written: nodes, initializers, inputs and outputs.
#[derive(Default)]
struct Graph {
    graph: GraphProto,
}

impl Graph {
    /// Adds the node `op` of `inputs` with its output `output` (also its name); returns `output`.
    fn node(&mut self, op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) -> String {
        self.graph.node.push(NodeProto {
            name: output.into(),
            op_type: op.into(),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.into()],
            attribute,
            ..Default::default()
        });
        output.into()
    }

    /// Adds the float32 initializer `name` of shape `dims`; returns `name`.
    fn constant(&mut self, name: &str, dims: &[usize], values: Vec<f32>) -> String {
        let dims = dims.iter().map(|&d| d as i64).collect();
        self.graph.initializer.push(TensorProto {
            name: name.into(),
            dims,
            data_type: FLOAT,
            float_data: values,
            ..Default::default()
        });
        name.into()
    }

    /// Adds the int64 initializer `name` `[len]`; returns `name`.
    fn ints_constant(&mut self, name: &str, values: &[i64]) -> String {
        let dims = vec![values.len() as i64];
        self.graph.initializer.push(TensorProto {
            name: name.into(),
            dims,
            data_type: INT64,
            int64_data: values.to_vec(),
            ..Default::default()
        });
        name.into()
    }

    /// `x W + b` of the burn `Linear` `layer` (weight `[in, out]`), named `name`.
    fn linear(&mut self, x: &str, name: &str, layer: &Linear) -> Result<String> {
        let (weight, weight_dims) = values(layer.weight.val())?;
        let w = self.constant(&format!("{name}.weight"), &weight_dims, weight);
        let product = self.node("MatMul", &[x, &w], &format!("{name}.matmul"), vec![]);
        let Some(bias) = &layer.bias else { return Ok(product) };
        let (bias, bias_dims) = values(bias.val())?;
        let b = self.constant(&format!("{name}.bias"), &bias_dims, bias);
        Ok(self.node("Add", &[&product, &b], name, vec![]))
    }

    /// The values `[start, end)` of `x` along `axis`, named `name`.
    fn slice(&mut self, x: &str, name: &str, axis: i64, start: usize, end: usize) -> String {
        let starts = self.ints_constant(&format!("{name}.starts"), &[start as i64]);
        let ends = self.ints_constant(&format!("{name}.ends"), &[end as i64]);
        let axes = self.ints_constant(&format!("{name}.axes"), &[axis]);
        self.node("Slice", &[x, &starts, &ends, &axes], name, vec![])
    }
}

/// One axis of a graph input or output.
enum Dim {
    /// The batch axis, named `batch`: any size.
    Batch,
    /// A fixed size.
    Fixed(usize),
}

fn value_info(name: &str, elem_type: i32, dims: &[Dim]) -> ValueInfoProto {
    let mut info = ValueInfoProto { name: name.into(), ..Default::default() };
    let mut ty = onnx_ir::TypeProto::default();
    let tensor = ty.mut_tensor_type();
    tensor.elem_type = elem_type;
    let shape = tensor.shape.mut_or_insert_default();
    for d in dims {
        shape.dim.push(Default::default());
        let dim = shape.dim.last_mut().expect("pushed");
        match d {
            Dim::Batch => dim.set_dim_param("batch".into()),
            Dim::Fixed(size) => dim.set_dim_value(*size as i64),
        }
    }
    info.type_ = Some(ty).into();
    info
}

fn int(name: &str, value: i64) -> AttributeProto {
    AttributeProto { name: name.into(), type_: AttributeType::INT.into(), i: value, ..Default::default() }
}

fn ints(name: &str, values: &[i64]) -> AttributeProto {
    AttributeProto { name: name.into(), type_: AttributeType::INTS.into(), ints: values.to_vec(), ..Default::default() }
}
