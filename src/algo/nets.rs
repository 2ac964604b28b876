//! Network pieces shared by the algorithms: per-agent layers stacked along a leading group axis
//! so that one batched matmul serves every agent (and every twin critic), and the soft update.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::Initializer;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::store::{ModuleRecord, RecordError};
use burn::tensor::activation::{log_softmax, relu, softmax};
use burn::tensor::{Bytes, Device, Int, Tensor, TensorData};

use crate::algo::kernels::cpu_mlp::{MlpParams, StackGrads};
use crate::algo::kernels::host::HostF32;
use crate::env::NUM_ACTIONS;

/// G independent linear layers applied as one batched matmul.
///
/// # Shapes
/// - input `[G, B, in]`, output `[G, B, out]`; `weight` `[G, in, out]`, `bias` `[G, 1, out]`.
#[derive(Module, Debug)]
pub struct StackedLinear {
    /// `[G, in, out]`.
    pub weight: Param<Tensor<3>>,
    /// `[G, 1, out]`.
    pub bias: Param<Tensor<3>>,
}

impl StackedLinear {
    /// G layers `in -> out`, initialized like burn's `LinearConfig` default (Kaiming uniform with
    /// gain 1/sqrt(3), fan-in `in`), each group independently.
    pub fn new(groups: usize, d_in: usize, d_out: usize, device: &Device) -> Self {
        let init = Initializer::KaimingUniform { gain: 1.0 / 3.0f64.sqrt(), fan_out_only: false };
        Self {
            weight: init.init_with([groups, d_in, d_out], Some(d_in), Some(d_out), device),
            bias: init.init_with([groups, 1, d_out], Some(d_in), Some(d_out), device),
        }
    }

    /// `x W + b` per group.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        x.matmul(self.weight.val()) + self.bias.val()
    }

    /// `tau * online + (1 - tau) * self` (paper eqs. 16-17), as a new module with self's ids.
    pub fn soft_update(self, online: &Self, tau: f32) -> Self {
        #[cfg(fused_kernels)]
        if crate::backend::is_gpu(&self.weight.device()) {
            let target = [self.weight.val(), self.bias.val()];
            let [w, b] = crate::algo::kernels::cpu_optim::soft_update_layer(
                target,
                [online.weight.val(), online.bias.val()],
                tau,
            );
            return Self { weight: self.weight.map(|_| w), bias: self.bias.map(|_| b) };
        }
        let mix = |t: Tensor<3>, o: Tensor<3>| crate::algo::kernels::cpu_optim::soft_update(t, o, tau);
        let (w, b) = (online.weight.val(), online.bias.val());
        Self { weight: self.weight.map(|t| mix(t, w)), bias: self.bias.map(|t| mix(t, b)) }
    }
}

/// MLPs `in -> hidden -> hidden -> out` with ReLU for G groups (agents, or agents of several
/// seeds and twins), stacked: one network per group, or one network shared by each run of
/// `agents` consecutive groups (parameter sharing, `train.share_params`) that also sees the
/// group's one-hot agent id (`g mod agents`) as `agents` extra inputs.
///
/// # Shapes
/// - input `[G, B, in]`, output `[G, B, out]`; the networks' first weight is `[G / agents, in +
///   agents, hidden]` when shared (the id inputs last), `[G, in, hidden]` otherwise.
#[derive(Module, Debug)]
pub struct StackedMlp {
    /// The three layers, one stack entry per network.
    pub layers: Vec<StackedLinear>,
    /// Consecutive groups that share one network (1: a network per group).
    pub agents: usize,
}

impl StackedMlp {
    /// G MLPs with two hidden layers of `hidden` units, one per group.
    pub fn new(groups: usize, d_in: usize, hidden: usize, d_out: usize, device: &Device) -> Self {
        Self::sharing(groups, 1, d_in, hidden, d_out, device)
    }

    /// MLPs for G groups, one network per run of `agents` consecutive groups (which divides G),
    /// each seeing the one-hot agent id beside its `d_in` inputs when `agents > 1`.
    pub fn sharing(groups: usize, agents: usize, d_in: usize, hidden: usize, d_out: usize, device: &Device) -> Self {
        assert!(
            agents >= 1 && groups.is_multiple_of(agents),
            "{agents} agents per network do not divide {groups} groups"
        );
        let ids = if agents > 1 { agents } else { 0 };
        let dims = [d_in + ids, hidden, hidden, d_out];
        let layers = dims.windows(2).map(|w| StackedLinear::new(groups / agents, w[0], w[1], device)).collect();
        Self { layers, agents }
    }

    /// For `agents` agents per seed (groups `[S, agents]`, seed-major): one network per group,
    /// or one per seed shared by its agents when `share`.
    pub fn per_agent(
        groups: usize,
        agents: usize,
        share: bool,
        d_in: usize,
        hidden: usize,
        d_out: usize,
        device: &Device,
    ) -> Self {
        Self::sharing(groups, if share { agents } else { 1 }, d_in, hidden, d_out, device)
    }

    /// Forward pass.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let last = self.layers.len() - 1;
        let layer = |i: usize, h: Tensor<3>| {
            let y = if i == 0 { self.first_layer(h) } else { self.layers[i].forward(h) };
            if i < last { relu(y) } else { y }
        };
        let [g, b, _] = x.dims();
        let y = (0..=last).fold(x, |h, i| layer(i, h));
        let out = y.dims()[2];
        y.reshape([g, b, out])
    }

    /// The first layer on the groups' inputs `[G, B, in]`: `[G, B, hidden]` per network, or,
    /// when shared, `[G / agents, agents B, hidden]` (each network's rows agent-major), where the
    /// id inputs' weight rows enter as a per-agent bias (the product with the one-hot id).
    fn first_layer(&self, x: Tensor<3>) -> Tensor<3> {
        let first = &self.layers[0];
        let a = self.agents;
        if a == 1 {
            return first.forward(x);
        }
        let [g, b, d] = x.dims();
        let w = first.weight.val();
        let hidden = w.dims()[2];
        let nets = g / a;
        let ids = w.clone().narrow(1, d, a).reshape([nets, a, 1, hidden]);
        let bias = first.bias.val().reshape([nets, 1, 1, hidden]) + ids; // [nets, a, 1, hidden]
        let h = x.reshape([nets, a * b, d]).matmul(w.narrow(1, 0, d)).reshape([nets, a, b, hidden]) + bias;
        h.reshape([nets, a * b, hidden])
    }

    /// Soft update toward `online` (paper eqs. 16-17).
    pub fn soft_update(self, online: &Self, tau: f32) -> Self {
        let layers = self.layers.into_iter().zip(&online.layers).map(|(t, o)| t.soft_update(o, tau)).collect();
        Self { layers, agents: self.agents }
    }

    /// The stacks of `parts` (of one kind of sharing) one after the other along the group axis
    /// (seed-major when each part is one seed's networks), on the parts' device.
    pub fn cat(parts: &[StackedMlp]) -> Self {
        assert!(parts.iter().all(|p| p.agents == parts[0].agents), "stacks of one kind of sharing");
        let layers = (0..parts[0].layers.len())
            .map(|k| {
                let join = |f: fn(&StackedLinear) -> Tensor<3>| {
                    let t = Tensor::cat(parts.iter().map(|p| f(&p.layers[k])).collect(), 0);
                    Param::from_tensor(t.detach())
                };
                StackedLinear { weight: join(|l| l.weight.val()), bias: join(|l| l.bias.val()) }
            })
            .collect();
        Self { layers, agents: parts[0].agents }
    }

    /// Whether the host passes serve an update of this stack on `batch`: f32 parameters and
    /// values on a CPU backend.
    pub fn host_serves(&self, batch: &crate::replay::Batch) -> bool {
        let device = batch.obs.device();
        let dtypes = [batch.obs.dtype(), self.layers[0].weight.val().dtype()];
        dtypes.iter().all(|&dtype| crate::algo::kernels::host::serves(&device, dtype))
    }

    /// The parameters, read on the host (CPU backends; no copy on flex): hold the result only
    /// while reading, an optimizer step would otherwise copy the buffers it shares.
    pub fn host(&self) -> HostMlp {
        assert_eq!(self.layers.len(), 3, "host passes serve 3-layer stacks");
        let read = |p: &Param<Tensor<3>>| HostF32::of(p.val());
        let dims = self.layers[0].weight.val().dims();
        let widths = [dims[1], dims[2], dims[2], self.layers[2].weight.val().dims()[2]];
        HostMlp {
            weights: self.layers.iter().map(|l| read(&l.weight)).collect(),
            biases: self.layers.iter().map(|l| read(&l.bias)).collect(),
            dims: widths,
            agents: self.agents,
        }
    }

    /// Host-computed gradients `grads` of this stack's parameters, as tensors on `device` (the
    /// backend's, without autodiff) for an optimizer step.
    pub fn gradients(&self, grads: StackGrads, device: &Device) -> GradientsParams {
        let parts = self.layers.iter().zip(grads.weights).zip(grads.biases);
        let tensors = parts.map(|((layer, w), b)| {
            let [nets, d_in, d_out] = layer.weight.val().dims();
            let tensor = crate::algo::kernels::host::tensor;
            [tensor(w, [nets, d_in, d_out], device), tensor(b, [nets, 1, d_out], device)]
        });
        self.gradients_of(tensors.collect())
    }

    /// Each layer's `[weight, bias]` gradients (tensors without autodiff, shaped as the
    /// parameters) as the optimizer's gradients of this stack.
    pub fn gradients_of(&self, grads: Vec<[Tensor<3>; 2]>) -> GradientsParams {
        let mut out = GradientsParams::new();
        for (layer, [w, b]) in self.layers.iter().zip(grads) {
            out.register(layer.weight.id, w);
            out.register(layer.bias.id, b);
        }
        out
    }

    /// The networks of `groups` (whole runs of shared groups; a seed's ranges come from
    /// [`crate::algo::kernels::groups::Stacking`]) as a stack of their own.
    pub fn narrow(&self, groups: std::ops::Range<usize>) -> Self {
        let (start, len) = (groups.start, groups.len());
        let a = self.agents;
        assert!(start.is_multiple_of(a) && len.is_multiple_of(a), "groups {start}+{len} split a shared network");
        let cut = |p: &Param<Tensor<3>>| Param::from_tensor(p.val().narrow(0, start / a, len / a).detach());
        let layers = self.layers.iter().map(|l| StackedLinear { weight: cut(&l.weight), bias: cut(&l.bias) }).collect();
        Self { layers, agents: a }
    }
}

/// A [`StackedMlp`]'s parameters read on the host (see [`StackedMlp::host`]).
pub struct HostMlp {
    weights: Vec<HostF32>,
    biases: Vec<HostF32>,
    dims: [usize; 4],
    agents: usize,
}

impl HostMlp {
    /// The parameters as slices for the host passes.
    pub fn params(&self) -> MlpParams<'_> {
        fn slices(v: &[HostF32]) -> [&[f32]; 3] {
            [v[0].as_slice(), v[1].as_slice(), v[2].as_slice()]
        }
        MlpParams { weights: slices(&self.weights), biases: slices(&self.biases), dims: self.dims, agents: self.agents }
    }
}

/// `[S B, N, K]` (seed-major rows, per-UAV values) as `[S N, B, K]` (one group per seed and UAV,
/// seed-major), the input layout of stacked networks (the stacking of
/// [`crate::algo::kernels::groups`]).
pub fn to_groups(x: Tensor<3>, seeds: usize) -> Tensor<3> {
    let [sb, n, k] = x.dims();
    let b = sb / seeds;
    x.reshape([seeds, b, n, k]).swap_dims(1, 2).reshape([seeds * n, b, k])
}

/// The inverse of [`to_groups`]: `[S N, B, K]` as `[S B, N, K]`.
pub fn from_groups(x: Tensor<3>, seeds: usize) -> Tensor<3> {
    let [sn, b, k] = x.dims();
    let n = sn / seeds;
    x.reshape([seeds, n, b, k]).swap_dims(1, 2).reshape([seeds * b, n, k])
}

/// `[S B]` per-row values (one per transition) as `[S N, B, 1]`, the same for every UAV of
/// a seed.
pub fn rows_to_groups(x: Tensor<1>, seeds: usize, n: usize) -> Tensor<3> {
    let b = x.dims()[0] / seeds;
    x.reshape([seeds, 1, b]).expand([seeds, n, b]).reshape([seeds * n, b, 1])
}

/// Per-group values `[S G, ...]` summed per seed: `[S]` (per-seed statistics).
pub fn per_seed_sum<const D: usize>(x: Tensor<D>, seeds: usize) -> Tensor<1> {
    let total: usize = x.dims().iter().product();
    x.reshape([seeds, total / seeds]).sum_dim(1).reshape([seeds])
}

/// One-hot rows `[.., classes]` of integer-valued float indices `[.., 1]`, built with an
/// `equal` against an index range (no read-back, unlike `one_hot` in burn 0.22).
pub fn one_hot<const D: usize>(index: Tensor<D>, classes: usize) -> Tensor<D> {
    let dims = index.dims();
    let mut shape = [1usize; D];
    shape[D - 1] = classes;
    let ids = Tensor::<1, burn::tensor::Int>::arange(0..classes as i64, &index.device()).float().reshape(shape);
    let mut full = dims;
    full[D - 1] = classes;
    index.expand(full).equal(ids.expand(full)).float()
}

/// `[N (N - 1)]` indices of the other UAVs of each UAV: `j` for each `i`, `j != i`.
pub fn others_index(n: usize, device: &Device) -> Tensor<1, Int> {
    let others: Vec<i64> = (0..n * n).filter(|x| x / n != x % n).map(|x| (x % n) as i64).collect();
    Tensor::from_data(TensorData::new(others.clone(), [others.len()]), device)
}

/// The global state `state` `[S B, S_dim]` of each seed's rows (see
/// [`super::critic_state::StateView::of`]) for each of its `n` UAVs: `[S N, B, S_dim]`.
pub fn global_state(state: &Tensor<2>, seeds: usize, n: usize) -> Tensor<3> {
    let [sb, dim] = state.dims();
    let b = sb / seeds;
    state.clone().reshape([seeds, 1, b, dim]).expand([seeds, n, b, dim]).reshape([seeds * n, b, dim])
}

/// Per-UAV input of a centralized critic `[S N, B, S_dim + (N - 1) 5]`: each UAV's global
/// state `global` `[S N, B, S_dim]` (see [`super::critic_state::StateView::per_uav`]) and the
/// other UAVs' one-hot actions (`actions` `[S B, N]`, `others` from [`others_index`]), per
/// seed.
pub fn state_and_others(global: Tensor<3>, actions: Tensor<2>, others: &Tensor<1, Int>, seeds: usize) -> Tensor<3> {
    let [sb, n] = actions.dims();
    if n == 1 {
        return global; // no other UAVs
    }
    let onehot = one_hot(actions.unsqueeze_dim::<3>(2), NUM_ACTIONS); // [S B, N, 5]
    let others = onehot.select(1, others.clone()).reshape([sb, n, (n - 1) * NUM_ACTIONS]);
    Tensor::cat(vec![global, to_groups(others, seeds)], 2)
}

/// Draws one action per row from probabilities `[G, B, 5]` on the device: `[G, B, 1]` indices
/// (as floats), by comparing uniform values `[G, B, 1]` with the cumulative distribution.
pub fn sample(p: Tensor<3>, u: Tensor<3>) -> Tensor<3> {
    p.cumsum(2).lower(u).float().sum_dim(2).clamp_max((NUM_ACTIONS - 1) as f32)
}

/// Actions `[E, N]` from per-UAV policies `p` `[N, E, 5]`: drawn with `rng` when `explore`,
/// else the most probable.
pub fn policy_actions(p: Tensor<3>, explore: bool, rng: &crate::rng::SeedStreams) -> Tensor<2, Int> {
    let a = if explore {
        let [g, e, _] = p.dims();
        let u = rng.uniform([g, e, 1], &p.device());
        sample(p, u)
    } else {
        p.argmax(2).float()
    };
    a.squeeze_dim::<2>(2).swap_dims(0, 1).int()
}

/// Straight-through Gumbel-softmax of `logits` `[G, B, K]` at temperature `t` with uniform
/// values `u` of the same shape: the forward value is the one-hot of `argmax(logits + g)` (g
/// standard Gumbel noise), the gradient that of `softmax((logits + g) / t)`.
pub fn gumbel_softmax_st(logits: Tensor<3>, u: Tensor<3>, t: f32) -> Tensor<3> {
    let g = u.clamp(1e-6, 1.0 - 1e-6).log().neg().log().neg();
    let soft = softmax((logits + g) / t, 2);
    let classes = soft.dims()[2];
    let hard = one_hot(soft.clone().detach().argmax(2).float(), classes);
    hard - soft.clone().detach() + soft
}

/// Mean entropy (nats) of the softmax policies of `logits` `[G, B, 5]` over groups and rows:
/// `[1]`.
pub fn policy_entropy(logits: Tensor<3>) -> Tensor<1> {
    let logp = log_softmax(logits, 2);
    (logp.clone().exp() * logp).sum_dim(2).neg().mean().reshape([1])
}

/// Saves one part of a checkpoint as `dir/name.bpk` with `save`; an error names the file.
pub fn save_part(dir: &Path, name: &str, save: impl FnOnce(&Path) -> Result<(), RecordError>) -> Result<()> {
    let path = dir.join(format!("{name}.bpk"));
    save(&path).map_err(|e| anyhow::anyhow!("{e:?}")).with_context(|| format!("writing {}", path.display()))
}

/// The bytes of `dir/name.bpk`, read whole (burn's file loaders read tensor data lazily, from
/// a file that a later checkpoint may replace); a missing or unreadable file is an error
/// naming it.
fn read_part(dir: &Path, name: &str) -> Result<(PathBuf, Bytes)> {
    let path = dir.join(format!("{name}.bpk"));
    anyhow::ensure!(path.is_file(), "checkpoint file {} is missing", path.display());
    let bytes = std::fs::read(&path).with_context(|| format!("reading checkpoint file {}", path.display()))?;
    Ok((path, Bytes::from_bytes_vec(bytes)))
}

/// `module` with the parameters of `dir/name.bpk` (on `module`'s device); a missing,
/// unreadable or mismatched file is an error naming it.
pub fn load_module<M: Module>(dir: &Path, name: &str, module: M) -> Result<M> {
    let (path, bytes) = read_part(dir, name)?;
    ModuleRecord::from_bytes(bytes)
        .and_then(|record| module.try_load_record(record))
        .map_err(|e| anyhow::anyhow!("cannot load checkpoint file {}: {e:?}", path.display()))
}

/// `opt` with the optimizer state of `dir/name.bpk`; a missing or unreadable file is an error
/// naming it.
pub fn load_optimizer(dir: &Path, name: &str, opt: ModuleOptimizer) -> Result<ModuleOptimizer> {
    let (path, bytes) = read_part(dir, name)?;
    opt.from_bytes(bytes).map_err(|e| anyhow::anyhow!("cannot load checkpoint file {}: {e:?}", path.display()))
}

/// One optimizer step of the small `module` down the gradient of `loss` (in place).
pub fn descend<M: Module + Clone>(opt: &mut ModuleOptimizer, lr: f64, module: &mut M, loss: Tensor<1>) {
    let grads = GradientsParams::from_grads(loss.backward(), module);
    descend_along(opt, lr, module, grads);
}

/// One optimizer step of the small `module` along the gradients `grads` (in place).
pub fn descend_along<M: Module + Clone>(opt: &mut ModuleOptimizer, lr: f64, module: &mut M, grads: GradientsParams) {
    let placeholder = module.clone();
    apply(opt, lr, module, placeholder, grads);
}

/// One optimizer step of the stacked networks `net` down the gradient of `loss` (in place),
/// each network's gradient norm clipped to `clip` first when given (see
/// [`clip_grad_norm`]).
pub fn descend_clipped(opt: &mut ModuleOptimizer, lr: f64, net: &mut StackedMlp, loss: Tensor<1>, clip: Option<f32>) {
    let grads = GradientsParams::from_grads(loss.backward(), net);
    descend_clipped_along(opt, lr, net, grads, clip);
}

/// [`descend_clipped`] along the gradients `grads` of `net`'s parameters.
pub fn descend_clipped_along(
    opt: &mut ModuleOptimizer,
    lr: f64,
    net: &mut StackedMlp,
    mut grads: GradientsParams,
    clip: Option<f32>,
) {
    if let Some(max_norm) = clip {
        clip_grad_norm(&mut grads, net, max_norm);
    }
    // An empty stand-in while the optimizer holds the networks: a clone would share their
    // buffers, and the fused step could not update them in place.
    let placeholder = StackedMlp { layers: Vec::new(), agents: net.agents };
    apply(opt, lr, net, placeholder, grads);
}

/// Scales the gradients of each network of `net` (each group, or each shared network) in
/// `grads` so that their joint L2 norm (over all of that network's weights and biases) is at
/// most `max_norm`; networks below the limit keep their gradients. Returns the norms, one per
/// network (`[G]`, or `[G / agents]` when shared), before clipping.
pub fn clip_grad_norm(grads: &mut GradientsParams, net: &StackedMlp, max_norm: f32) -> Tensor<1> {
    let ids: Vec<_> = net.layers.iter().flat_map(|l| [l.weight.id, l.bias.id]).collect();
    let taken: Vec<_> = ids.iter().filter_map(|&id| grads.remove::<3>(id).map(|g| (id, g))).collect();
    let groups = net.layers[0].weight.val().dims()[0];
    let Some(squares) = taken.iter().map(|(_, g)| g.clone().powi_scalar(2).sum_dim(2).sum_dim(1)).reduce(|a, b| a + b)
    else {
        return Tensor::zeros([groups], &net.layers[0].weight.val().device());
    };
    let norm = squares.sqrt(); // [G, 1, 1]
    let scale = (norm.clone() + 1e-6).recip().mul_scalar(max_norm).clamp_max(1.0);
    for (id, g) in taken {
        grads.register(id, g * scale.clone());
    }
    norm.reshape([groups])
}

/// Scales the gradients in `grads` of every float parameter of `module`, one network (such as
/// the entity-attention actor that serves every UAV), so that their joint L2 norm is at most
/// `max_norm`, as `torch.nn.utils.clip_grad_norm_` does; below the limit they are kept. Returns
/// that norm before clipping (`[1]`), or `None` when `grads` holds none of `module`'s parameters.
pub fn clip_module_grad_norm<M: Module>(grads: &mut GradientsParams, module: &M, max_norm: f32) -> Option<Tensor<1>> {
    struct SumOfSquares<'a> {
        grads: &'a GradientsParams,
        sum: Option<Tensor<1>>,
    }
    impl ModuleVisitor for SumOfSquares<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                let squares = g.powi_scalar(2).sum();
                self.sum = Some(match self.sum.take() {
                    Some(sum) => sum + squares,
                    None => squares,
                });
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        scale: Tensor<1>,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                let scale: Tensor<D> = self.scale.clone().reshape([1; D]);
                self.grads.register(param.id, g * scale);
            }
        }
    }
    let mut squares = SumOfSquares { grads, sum: None };
    module.visit(&mut squares);
    let norm = squares.sum?.sqrt();
    let scale = (norm.clone() + 1e-6).recip().mul_scalar(max_norm).clamp_max(1.0);
    module.visit(&mut Scale { grads, scale });
    Some(norm)
}

/// Applies `grads` to `module` with `opt` (in place), `placeholder` standing in meanwhile.
fn apply<M: Module>(opt: &mut ModuleOptimizer, lr: f64, module: &mut M, placeholder: M, grads: GradientsParams) {
    let current = std::mem::replace(module, placeholder);
    *module = opt.step(lr, current, grads);
}

/// Moves `target` toward `online` by `tau` (paper eqs. 16-17), in place.
pub fn soft_update_toward(target: &mut StackedMlp, online: &StackedMlp, tau: f32) {
    let current = std::mem::replace(target, online.valid());
    *target = current.soft_update(&online.valid(), tau);
}
