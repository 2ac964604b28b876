//! Network pieces shared by the algorithms: per-agent layers stacked along a leading group axis
//! so that one batched matmul serves every agent (and every twin critic), and the soft update.

use std::path::Path;

use anyhow::{Context, Result};
use burn::module::{Module, Param};
use burn::nn::Initializer;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::store::RecordError;
use burn::tensor::activation::{log_softmax, relu, softmax};
use burn::tensor::{Device, Int, Tensor, TensorData};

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
        let mix = |t: Tensor<3>, o: Tensor<3>| t * (1.0 - tau) + o.detach() * tau;
        let (w, b) = (online.weight.val(), online.bias.val());
        Self { weight: self.weight.map(|t| mix(t, w)), bias: self.bias.map(|t| mix(t, b)) }
    }
}

/// G independent MLPs `in -> hidden -> hidden -> out` with ReLU, stacked.
///
/// # Shapes
/// - input `[G, B, in]`, output `[G, B, out]`.
#[derive(Module, Debug)]
pub struct StackedMlp {
    /// The three layers.
    pub layers: Vec<StackedLinear>,
}

impl StackedMlp {
    /// G MLPs with two hidden layers of `hidden` units.
    pub fn new(groups: usize, d_in: usize, hidden: usize, d_out: usize, device: &Device) -> Self {
        let dims = [d_in, hidden, hidden, d_out];
        Self { layers: dims.windows(2).map(|w| StackedLinear::new(groups, w[0], w[1], device)).collect() }
    }

    /// Forward pass.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let last = self.layers.len() - 1;
        self.layers.iter().enumerate().fold(x, |h, (i, l)| if i < last { relu(l.forward(h)) } else { l.forward(h) })
    }

    /// Soft update toward `online` (paper eqs. 16-17).
    pub fn soft_update(self, online: &Self, tau: f32) -> Self {
        Self { layers: self.layers.into_iter().zip(&online.layers).map(|(t, o)| t.soft_update(o, tau)).collect() }
    }

    /// The stacks of `parts` one after the other along the group axis (seed-major when each
    /// part is one seed's networks), on the parts' device.
    pub fn cat(parts: &[StackedMlp]) -> Self {
        let layers = (0..parts[0].layers.len())
            .map(|k| {
                let join = |f: fn(&StackedLinear) -> Tensor<3>| {
                    let t = Tensor::cat(parts.iter().map(|p| f(&p.layers[k])).collect(), 0);
                    Param::from_tensor(t.detach())
                };
                StackedLinear { weight: join(|l| l.weight.val()), bias: join(|l| l.bias.val()) }
            })
            .collect();
        Self { layers }
    }

    /// Groups `start .. start + len` as a stack of their own.
    pub fn narrow(&self, start: usize, len: usize) -> Self {
        let cut = |p: &Param<Tensor<3>>| Param::from_tensor(p.val().narrow(0, start, len).detach());
        Self {
            layers: self.layers.iter().map(|l| StackedLinear { weight: cut(&l.weight), bias: cut(&l.bias) }).collect(),
        }
    }
}

/// `[S B, N, K]` (seed-major rows, per-UAV values) as `[S N, B, K]` (one group per seed and UAV,
/// seed-major), the input layout of stacked networks.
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

/// Loads `dir/name.bpk` with `load`; a missing or unreadable file is an error naming it.
pub fn load_part<T>(dir: &Path, name: &str, load: impl FnOnce(&Path) -> Result<T, RecordError>) -> Result<T> {
    let path = dir.join(format!("{name}.bpk"));
    anyhow::ensure!(path.is_file(), "checkpoint file {} is missing", path.display());
    load(&path).map_err(|e| anyhow::anyhow!("cannot load checkpoint file {}: {e:?}", path.display()))
}

/// One optimizer step of `module` down the gradient of `loss` (in place).
pub fn descend<M: Module + Clone>(opt: &mut ModuleOptimizer, lr: f64, module: &mut M, loss: Tensor<1>) {
    let grads = GradientsParams::from_grads(loss.backward(), module);
    apply(opt, lr, module, grads);
}

/// One optimizer step of the stacked networks `net` down the gradient of `loss` (in place),
/// each network's gradient norm clipped to `clip` first when given (see
/// [`super::stabilize::clip_grad_norm`]).
pub fn descend_clipped(opt: &mut ModuleOptimizer, lr: f64, net: &mut StackedMlp, loss: Tensor<1>, clip: Option<f32>) {
    let mut grads = GradientsParams::from_grads(loss.backward(), net);
    if let Some(max_norm) = clip {
        super::stabilize::clip_grad_norm(&mut grads, net, max_norm);
    }
    apply(opt, lr, net, grads);
}

/// Applies `grads` to `module` with `opt` (in place).
fn apply<M: Module + Clone>(opt: &mut ModuleOptimizer, lr: f64, module: &mut M, grads: GradientsParams) {
    let placeholder = module.clone();
    let current = std::mem::replace(module, placeholder);
    *module = opt.step(lr, current, grads);
}

/// Moves `target` toward `online` by `tau` (paper eqs. 16-17), in place.
pub fn soft_update_toward(target: &mut StackedMlp, online: &StackedMlp, tau: f32) {
    let current = std::mem::replace(target, online.valid());
    *target = current.soft_update(&online.valid(), tau);
}
