//! The MA-SAC update's passes as CubeCL kernels for wgpu (any CubeCL runtime): the GPU
//! counterpart of the host update (`kernels/cpu_masac.rs`), tested against it and against burn's
//! autodiff update (`tests/wgpu_masac.rs`).
//!
//! A stacked MLP layer is one launch forward (the product, the bias and the ReLU in one pass)
//! and two backward (the weights' and bias's gradients in one, the input's gradient with the
//! ReLU mask in the other). The first layer reads its inputs where they lie: an actor's from
//! the batch's observations `[S B, N, D]`, a critic's from the same observations seen whole
//! (`N D` values) plus the other UAVs' one-hot actions, which enter as selected weight rows (no
//! one-hot is built), and a shared network's one-hot agent id the same way. The policies'
//! softmax, the sampled target actions, eq. 15's targets, and the gradients of eqs. 13-14 and of
//! the temperature's loss are one kernel each, and the per-seed statistics one more.
//!
//! # Layout
//! Seeds S, UAVs N, B rows per seed, A = 5 actions. A stack of `nets` networks, each shared by
//! `agents` consecutive groups, holds `R = agents B` rows per network, agent-major: row `r` of
//! network `q` is batch row `r mod B` of group `q agents + r / B`. The actors' groups are `s N +
//! i`, the twin critics' `s 2N + t N + i` (twin t), per-row values of the batch seed-major `[S B,
//! N]`: the stacking of [`super::groups`] (the kernels' compile-time [`Stacking`]), as in the
//! host update; the kernels spell its formulas out in device code.

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, backend_extension};
use burn::tensor::{DType, Shape, Tensor};
use burn_cubecl::cubecl::{self, prelude::*};
use burn_cubecl::kernel::into_contiguous;
use burn_cubecl::ops::numeric::empty_device_dtype;
use burn_cubecl::{CubeBackend, tensor::CubeTensor};

use super::groups::Stacking;
use crate::algo::nets::StackedMlp;
use crate::env::NUM_ACTIONS;

/// Threads per workgroup.
const CUBE_DIM: u32 = 128;
/// Actions A.
const A: usize = NUM_ACTIONS;
/// Rows and columns of the output tile one thread of a layer's kernels computes (`TILE^2`
/// values, each input read once for `TILE` products).
const TILE: usize = 4;

/// Where a layer's inputs come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LayerInput {
    /// The previous layer's activations `[nets, R, in]`.
    Hidden,
    /// An actor's first layer: each group's observation in the batch `[S B, N, D]`.
    ActorObs,
    /// A critic's first layer: every UAV's observation of the row (`N D` values) and the other
    /// UAVs' one-hot actions `[S B, N]`.
    CriticObs,
}

/// The shape of one stacked layer and its inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LayerSpec {
    /// Where the inputs come from.
    pub input: LayerInput,
    /// Networks in the stack.
    pub nets: usize,
    /// Groups per network (1, or N when shared).
    pub agents: usize,
    /// Rows per group B.
    pub rows: usize,
    /// UAVs N.
    pub n: usize,
    /// Observation values per UAV D.
    pub d: usize,
    /// Weight rows (inputs, one-hot rows and id rows).
    pub d_in: usize,
    /// Outputs.
    pub d_out: usize,
    /// Whether a ReLU follows (forward) or masks (backward).
    pub relu: bool,
}

/// The scalars of one Adam step (see `kernels/cpu_optim.rs`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamScalars {
    /// Learning rate.
    pub lr: f32,
    /// `sqrt(1 - beta_2^t) / (1 - beta_1^t)`.
    pub combined: f32,
    /// `epsilon sqrt(1 - beta_2^t)`.
    pub eps: f32,
    /// The first step (the moments start from the gradient).
    pub first: bool,
    /// beta_1.
    pub beta_1: f32,
    /// beta_2.
    pub beta_2: f32,
}

/// The MA-SAC update's kernels on a CubeCL backend (no backward passes: they are the backward
/// passes).
#[backend_extension(Cube: cfg(feature = "wgpu"))]
pub trait MasacKernels: Backend {
    /// One stacked layer forward: `[nets, R, d_out]`, and with `keep` a first layer's inputs
    /// written out `[nets, R, d_in]` (for the weights' gradients; else one value). `x` is the
    /// previous activations or the batch's observations, `actions` `[S B, N]` the actions the
    /// critics see (any tensor when unused).
    fn layer_forward(
        x: FloatTensor<Self>,
        actions: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        keep: bool,
        spec: LayerSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);

    /// A stacked layer's weight and bias gradients `[nets, d_in, d_out]`, `[nets, 1, d_out]`
    /// from its inputs `x` `[nets, R, d_in]` and its outputs' gradient `dy`.
    fn layer_weight_grads(
        x: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        spec: LayerSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);

    /// The gradient of a hidden layer's input `[nets, R, d_in]`, masked by the ReLU of that
    /// input's pre-activation (`x`, the previous layer's output).
    fn layer_input_grads(
        dy: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        x: FloatTensor<Self>,
        spec: LayerSpec,
    ) -> FloatTensor<Self>;

    /// Target actions `[S B, N]` (indices as floats) drawn from the softmax of the target
    /// actors' logits with uniform values `u` `[S N B]`, by the cumulative distribution.
    fn draw_actions(logits: FloatTensor<Self>, u: FloatTensor<Self>, spec: Stacking) -> FloatTensor<Self>;

    /// Eq. 15's targets `[S N B]`: `r + gamma (1 - terminated) sum_a p (min_t Q_t - alpha log p)`
    /// from the target actors' logits and the target critics' values.
    #[allow(clippy::too_many_arguments)]
    fn soft_targets(
        logits: FloatTensor<Self>,
        next_q: FloatTensor<Self>,
        log_alpha: FloatTensor<Self>,
        reward: FloatTensor<Self>,
        terminated: FloatTensor<Self>,
        gamma: f32,
        spec: Stacking,
    ) -> FloatTensor<Self>;

    /// Eq. 14's gradient with respect to the critics' values (`2 (Q - y) / B` at the action
    /// taken) and each critic's loss `[S 2N]`.
    fn critic_grads(
        q: FloatTensor<Self>,
        y: FloatTensor<Self>,
        actions: FloatTensor<Self>,
        spec: Stacking,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);

    /// The actors' loss gradient with respect to their logits, `[2, S N]` per-actor values
    /// (loss and entropy) and the temperatures' gradient `H - target` `[S N]`. Eq. 13 against the smaller
    /// twin of `q`, or with `imitate` the cross-entropy with the expert's actions `[S B, N]`.
    #[allow(clippy::too_many_arguments)]
    fn actor_grads(
        logits: FloatTensor<Self>,
        q: FloatTensor<Self>,
        log_alpha: FloatTensor<Self>,
        expert: FloatTensor<Self>,
        target_entropy: f32,
        imitate: bool,
        spec: Stacking,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// Per-seed statistics `[S]` each: summed critic losses, summed actor losses, mean alpha
    /// (`exp` of `log_alpha`), mean entropy.
    fn seed_stats(
        critic_losses: FloatTensor<Self>,
        actor_values: FloatTensor<Self>,
        log_alpha: FloatTensor<Self>,
        spec: Stacking,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// One Adam step: the new parameters, first and second moments (`m`, `v` are read only
    /// after the first step).
    fn adam(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        m: FloatTensor<Self>,
        v: FloatTensor<Self>,
        step: AdamScalars,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// `target (1 - tau) + online tau` (paper eqs. 16-17).
    fn polyak(target: FloatTensor<Self>, online: FloatTensor<Self>, tau: f32) -> FloatTensor<Self>;

    /// [`MasacKernels::polyak`] of a layer's weight and bias in one launch.
    fn polyak_layer(
        target_weight: FloatTensor<Self>,
        online_weight: FloatTensor<Self>,
        target_bias: FloatTensor<Self>,
        online_bias: FloatTensor<Self>,
        tau: f32,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);
}

/// A fresh f32 buffer of `len` values beside `like`.
fn empty(like: &CubeTensor, shape: Vec<usize>) -> CubeTensor {
    empty_device_dtype(like.client.clone(), like.device.clone(), Shape::from(shape), DType::F32)
}

/// Workgroups for `units` threads of [`CUBE_DIM`], spread over two axes past the first axis's
/// limit.
fn cubes(units: usize) -> CubeCount {
    let groups = units.div_ceil(CUBE_DIM as usize).max(1) as u32;
    let x = groups.min(65_535);
    CubeCount::Static(x, groups.div_ceil(x), 1)
}

impl MasacKernels for CubeBackend {
    fn layer_forward(
        x: CubeTensor,
        actions: CubeTensor,
        w: CubeTensor,
        b: CubeTensor,
        keep: bool,
        s: LayerSpec,
    ) -> (CubeTensor, CubeTensor) {
        let [x, actions, w, b] = [x, actions, w, b].map(into_contiguous);
        let out = empty(&x, vec![s.nets, s.agents * s.rows, s.d_out]);
        let keep = keep && s.input != LayerInput::Hidden;
        let inputs = empty(&x, if keep { vec![s.nets, s.agents * s.rows, s.d_in] } else { vec![1] });
        let units = s.nets * (s.agents * s.rows).div_ceil(TILE) * s.d_out.div_ceil(TILE);
        layer_forward_kernel::launch(
            &x.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            x.into_buffer_arg(),
            actions.into_buffer_arg(),
            w.into_buffer_arg(),
            b.into_buffer_arg(),
            out.clone().into_buffer_arg(),
            inputs.clone().into_buffer_arg(),
            units as u32,
            s.input as u32,
            s.agents,
            s.rows,
            s.n,
            s.d,
            s.d_in,
            s.d_out,
            s.relu,
            keep,
        );
        (out, inputs)
    }

    fn layer_weight_grads(x: CubeTensor, dy: CubeTensor, s: LayerSpec) -> (CubeTensor, CubeTensor) {
        let [x, dy] = [x, dy].map(into_contiguous);
        let dw = empty(&dy, vec![s.nets, s.d_in, s.d_out]);
        let db = empty(&dy, vec![s.nets, 1, s.d_out]);
        let units = s.nets * (s.d_in + 1).div_ceil(TILE) * s.d_out.div_ceil(TILE);
        layer_weight_grads_kernel::launch(
            &dy.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            x.into_buffer_arg(),
            dy.into_buffer_arg(),
            dw.clone().into_buffer_arg(),
            db.clone().into_buffer_arg(),
            units as u32,
            s.agents * s.rows,
            s.d_in,
            s.d_out,
        );
        (dw, db)
    }

    fn layer_input_grads(dy: CubeTensor, w: CubeTensor, x: CubeTensor, s: LayerSpec) -> CubeTensor {
        let [dy, w, x] = [dy, w, x].map(into_contiguous);
        let dx = empty(&dy, vec![s.nets, s.agents * s.rows, s.d_in]);
        let units = s.nets * (s.agents * s.rows).div_ceil(TILE) * s.d_in.div_ceil(TILE);
        layer_input_grads_kernel::launch(
            &dy.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            dy.into_buffer_arg(),
            w.into_buffer_arg(),
            x.into_buffer_arg(),
            dx.clone().into_buffer_arg(),
            units as u32,
            s.agents * s.rows,
            s.d_in,
            s.d_out,
            s.relu,
        );
        dx
    }

    fn draw_actions(logits: CubeTensor, u: CubeTensor, s: Stacking) -> CubeTensor {
        let [logits, u] = [logits, u].map(into_contiguous);
        let out = empty(&logits, vec![s.seeds * s.rows, s.n]);
        let units = s.seeds * s.n * s.rows;
        draw_actions_kernel::launch(
            &logits.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            logits.into_buffer_arg(),
            u.into_buffer_arg(),
            out.clone().into_buffer_arg(),
            units as u32,
            s.n,
            s.rows,
        );
        out
    }

    fn soft_targets(
        logits: CubeTensor,
        next_q: CubeTensor,
        log_alpha: CubeTensor,
        reward: CubeTensor,
        terminated: CubeTensor,
        gamma: f32,
        s: Stacking,
    ) -> CubeTensor {
        let [logits, next_q, log_alpha, reward, terminated] =
            [logits, next_q, log_alpha, reward, terminated].map(into_contiguous);
        let out = empty(&logits, vec![s.seeds * s.n * s.rows]);
        let units = s.seeds * s.n * s.rows;
        soft_targets_kernel::launch(
            &logits.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            logits.into_buffer_arg(),
            next_q.into_buffer_arg(),
            log_alpha.into_buffer_arg(),
            reward.into_buffer_arg(),
            terminated.into_buffer_arg(),
            out.clone().into_buffer_arg(),
            units as u32,
            gamma,
            s.n,
            s.rows,
        );
        out
    }

    fn critic_grads(q: CubeTensor, y: CubeTensor, actions: CubeTensor, s: Stacking) -> (CubeTensor, CubeTensor) {
        let [q, y, actions] = [q, y, actions].map(into_contiguous);
        let dq = empty(&q, q.meta.shape().to_vec());
        let losses = empty(&q, vec![s.seeds * 2 * s.n]);
        let units = s.seeds * 2 * s.n;
        critic_grads_kernel::launch(
            &q.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            q.into_buffer_arg(),
            y.into_buffer_arg(),
            actions.into_buffer_arg(),
            dq.clone().into_buffer_arg(),
            losses.clone().into_buffer_arg(),
            units as u32,
            s.n,
            s.rows,
        );
        (dq, losses)
    }

    fn actor_grads(
        logits: CubeTensor,
        q: CubeTensor,
        log_alpha: CubeTensor,
        expert: CubeTensor,
        target_entropy: f32,
        imitate: bool,
        s: Stacking,
    ) -> (CubeTensor, CubeTensor, CubeTensor) {
        let [logits, q, log_alpha, expert] = [logits, q, log_alpha, expert].map(into_contiguous);
        let dlogits = empty(&logits, logits.meta.shape().to_vec());
        let values = empty(&logits, vec![2, s.seeds * s.n]);
        let alpha_grad = empty(&logits, vec![s.seeds * s.n]);
        let units = s.seeds * s.n;
        actor_grads_kernel::launch(
            &logits.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            logits.into_buffer_arg(),
            q.into_buffer_arg(),
            log_alpha.into_buffer_arg(),
            expert.into_buffer_arg(),
            dlogits.clone().into_buffer_arg(),
            values.clone().into_buffer_arg(),
            alpha_grad.clone().into_buffer_arg(),
            units as u32,
            target_entropy,
            s.n,
            s.rows,
            imitate,
        );
        (dlogits, values, alpha_grad)
    }

    fn seed_stats(
        critic_losses: CubeTensor,
        actor_values: CubeTensor,
        log_alpha: CubeTensor,
        s: Stacking,
    ) -> (CubeTensor, CubeTensor, CubeTensor, CubeTensor) {
        let [critic_losses, actor_values, log_alpha] = [critic_losses, actor_values, log_alpha].map(into_contiguous);
        let out = [(); 4].map(|_| empty(&critic_losses, vec![s.seeds]));
        seed_stats_kernel::launch(
            &critic_losses.client.clone(),
            cubes(s.seeds),
            CubeDim::new_1d(CUBE_DIM),
            critic_losses.into_buffer_arg(),
            actor_values.into_buffer_arg(),
            log_alpha.into_buffer_arg(),
            out[0].clone().into_buffer_arg(),
            out[1].clone().into_buffer_arg(),
            out[2].clone().into_buffer_arg(),
            out[3].clone().into_buffer_arg(),
            s.seeds as u32,
            s.n,
        );
        let [critic, actor, alpha, entropy] = out;
        (critic, actor, alpha, entropy)
    }

    fn adam(
        p: CubeTensor,
        g: CubeTensor,
        m: CubeTensor,
        v: CubeTensor,
        k: AdamScalars,
    ) -> (CubeTensor, CubeTensor, CubeTensor) {
        let [p, g, m, v] = [p, g, m, v].map(into_contiguous);
        let shape = p.meta.shape().to_vec();
        let units: usize = shape.iter().product();
        let (p_out, m_out, v_out) = (empty(&p, shape.clone()), empty(&p, shape.clone()), empty(&p, shape));
        adam_kernel::launch(
            &p.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            p.into_buffer_arg(),
            g.into_buffer_arg(),
            m.into_buffer_arg(),
            v.into_buffer_arg(),
            p_out.clone().into_buffer_arg(),
            m_out.clone().into_buffer_arg(),
            v_out.clone().into_buffer_arg(),
            units as u32,
            k.lr,
            k.combined,
            k.eps,
            k.beta_1,
            k.beta_2,
            u32::from(k.first),
        );
        (p_out, m_out, v_out)
    }

    fn polyak(target: CubeTensor, online: CubeTensor, tau: f32) -> CubeTensor {
        let [target, online] = [target, online].map(into_contiguous);
        let shape = target.meta.shape().to_vec();
        let units: usize = shape.iter().product();
        let out = empty(&target, shape);
        polyak_kernel::launch(
            &target.client.clone(),
            cubes(units),
            CubeDim::new_1d(CUBE_DIM),
            target.into_buffer_arg(),
            online.into_buffer_arg(),
            out.clone().into_buffer_arg(),
            units as u32,
            tau,
        );
        out
    }

    fn polyak_layer(
        tw: CubeTensor,
        ow: CubeTensor,
        tb: CubeTensor,
        ob: CubeTensor,
        tau: f32,
    ) -> (CubeTensor, CubeTensor) {
        let [tw, ow, tb, ob] = [tw, ow, tb, ob].map(into_contiguous);
        let (w_shape, b_shape) = (tw.meta.shape().to_vec(), tb.meta.shape().to_vec());
        let (weights, biases) = (w_shape.iter().product::<usize>(), b_shape.iter().product::<usize>());
        let (w, b) = (empty(&tw, w_shape), empty(&tb, b_shape));
        polyak_layer_kernel::launch(
            &tw.client.clone(),
            cubes(weights + biases),
            CubeDim::new_1d(CUBE_DIM),
            tw.into_buffer_arg(),
            ow.into_buffer_arg(),
            tb.into_buffer_arg(),
            ob.into_buffer_arg(),
            w.clone().into_buffer_arg(),
            b.clone().into_buffer_arg(),
            weights as u32,
            biases as u32,
            tau,
        );
        (w, b)
    }
}

/// Input `k` of row `r` of network `q` of a first layer (`mode`: 1 an actor's, 2 a critic's;
/// see [`LayerInput`]).
#[cube]
#[allow(clippy::too_many_arguments)]
fn layer_input(
    x: &[f32],
    actions: &[f32],
    q: usize,
    r: usize,
    k: usize,
    #[comptime] mode: u32,
    #[comptime] agents: usize,
    #[comptime] rows: usize,
    #[comptime] n: usize,
    #[comptime] d: usize,
) -> f32 {
    let mut value = 0.0f32.runtime();
    let a = r / rows;
    let b = r % rows;
    let g = q * agents + a;
    if comptime!(mode == 1) {
        // Actor: group g = s N + i.
        let s = g / n;
        let i = g % n;
        if k < d {
            value = x[((s * rows + b) * n + i) * d + k];
        } else if k - d == a {
            value = 1.0f32;
        }
    } else {
        // Critic: group g = s 2N + t N + i.
        let s = g / comptime!(2 * n);
        let i = g % n;
        let row = s * rows + b;
        let seen = comptime!(n * d);
        let onehots = comptime!(n * d + (n - 1) * A);
        if k < seen {
            value = x[row * seen + k];
        } else if k < onehots {
            let slot = (k - seen) / A;
            let action = (k - seen) % A;
            let j = if slot < i { slot } else { slot + 1 };
            if actions[row * n + j] == action as f32 {
                value = 1.0f32;
            }
        } else if k - onehots == a {
            value = 1.0f32;
        }
    }
    value
}

/// Offset of row `r`'s own inputs in a first layer's `x` (`mode` 1: the group's observation in
/// `[S B, N, D]`; 2: the row's `N D` observations) and the row's group.
#[cube]
fn row_offset(
    q: usize,
    r: usize,
    #[comptime] mode: u32,
    #[comptime] agents: usize,
    #[comptime] rows: usize,
    #[comptime] n: usize,
    #[comptime] d: usize,
) -> usize {
    let g = q * agents + r / rows;
    let b = r % rows;
    let mut at = ((g / n * rows + b) * n + g % n) * d;
    if comptime!(mode == 2) {
        at = (g / comptime!(2 * n) * rows + b) * comptime!(n * d);
    }
    at
}

#[cube(launch)]
#[allow(clippy::too_many_arguments)]
fn layer_forward_kernel(
    x: &[f32],
    actions: &[f32],
    w: &[f32],
    bias: &[f32],
    out: &mut [f32],
    inputs: &mut [f32],
    units: u32,
    #[comptime] mode: u32,
    #[comptime] agents: usize,
    #[comptime] rows: usize,
    #[comptime] n: usize,
    #[comptime] d: usize,
    #[comptime] d_in: usize,
    #[comptime] d_out: usize,
    #[comptime] relu: bool,
    #[comptime] keep: bool,
) {
    let pos = ABSOLUTE_POS;
    if pos >= units as usize {
        terminate!();
    }
    let per_net = comptime!(agents * rows);
    let tiles_h = comptime!(d_out.div_ceil(TILE));
    let tiles_r = comptime!(per_net.div_ceil(TILE));
    let h0 = pos % tiles_h * TILE;
    let r0 = pos / tiles_h % tiles_r * TILE;
    let q = pos / comptime!(tiles_h * tiles_r);
    // Rows and outputs past the end are computed on the last one and not written.
    let mut rs = Array::<usize>::new(TILE);
    let mut hs = Array::<usize>::new(TILE);
    let mut xr = Array::<usize>::new(TILE);
    #[unroll]
    for t in 0..TILE {
        rs[t] = usize::min(r0 + t, comptime!(per_net - 1));
        hs[t] = usize::min(h0 + t, comptime!(d_out - 1));
        if comptime!(mode == 0) {
            xr[t] = (q * per_net + rs[t]) * d_in;
        } else {
            xr[t] = row_offset(q, rs[t], mode, agents, rows, n, d);
        }
    }
    if keep {
        // The first output tile's thread writes its rows' inputs for the weights' gradients.
        if h0 == 0 {
            #[unroll]
            for t in 0..TILE {
                if r0 + t < per_net {
                    let at = (q * per_net + r0 + t) * d_in;
                    for k in 0..d_in {
                        inputs[at + k] = layer_input(x, actions, q, r0 + t, k, mode, agents, rows, n, d);
                    }
                }
            }
        }
    }
    let wq = q * comptime!(d_in * d_out);
    let mut acc = Array::<f32>::new(comptime!(TILE * TILE));
    #[unroll]
    for c in 0..TILE {
        let bv = bias[q * d_out + hs[c]];
        #[unroll]
        for t in 0..TILE {
            acc[t * TILE + c] = bv;
        }
    }
    let dense = comptime!(if mode == 0 {
        d_in
    } else if mode == 1 {
        d
    } else {
        n * d
    });
    let mut xv = Array::<f32>::new(TILE);
    for k in 0..dense {
        #[unroll]
        for t in 0..TILE {
            xv[t] = x[xr[t] + k];
        }
        #[unroll]
        for c in 0..TILE {
            let wv = w[wq + k * d_out + hs[c]];
            #[unroll]
            for t in 0..TILE {
                acc[t * TILE + c] += xv[t] * wv;
            }
        }
    }
    if comptime!(mode != 0) {
        // The one-hot inputs (other UAVs' actions, agent ids) select weight rows.
        #[unroll]
        for t in 0..TILE {
            let a = rs[t] / rows;
            let g = q * agents + a;
            if comptime!(mode == 2) {
                let i = g % n;
                let row = g / comptime!(2 * n) * rows + rs[t] % rows;
                for slot in 0..comptime!(n - 1) {
                    let j = if slot < i { slot } else { slot + 1 };
                    let wr = wq + (dense + slot * A + actions[row * n + j] as usize) * d_out;
                    #[unroll]
                    for c in 0..TILE {
                        acc[t * TILE + c] += w[wr + hs[c]];
                    }
                }
            }
            if comptime!(agents > 1) {
                let ids = comptime!(if mode == 2 { n * d + (n - 1) * A } else { d });
                let wr = wq + (ids + a) * d_out;
                #[unroll]
                for c in 0..TILE {
                    acc[t * TILE + c] += w[wr + hs[c]];
                }
            }
        }
    }
    #[unroll]
    for t in 0..TILE {
        #[unroll]
        for c in 0..TILE {
            if r0 + t < per_net && h0 + c < d_out {
                let mut v = acc[t * TILE + c];
                if relu {
                    v = f32::max(v, 0.0f32);
                }
                out[(q * per_net + r0 + t) * d_out + h0 + c] = v;
            }
        }
    }
}

#[cube(launch)]
fn layer_weight_grads_kernel(
    x: &[f32],
    dy: &[f32],
    dw: &mut [f32],
    db: &mut [f32],
    units: u32,
    #[comptime] rows_per_net: usize,
    #[comptime] d_in: usize,
    #[comptime] d_out: usize,
) {
    let pos = ABSOLUTE_POS;
    if pos >= units as usize {
        terminate!();
    }
    // Weight rows k0.. (row d_in is the bias, an input of 1) and outputs h0.., a tile each.
    let tiles_h = comptime!(d_out.div_ceil(TILE));
    let tiles_k = comptime!((d_in + 1).div_ceil(TILE));
    let h0 = pos % tiles_h * TILE;
    let k0 = pos / tiles_h % tiles_k * TILE;
    let q = pos / comptime!(tiles_h * tiles_k);
    let mut ks = Array::<usize>::new(TILE);
    let mut ones = Array::<f32>::new(TILE);
    let mut hs = Array::<usize>::new(TILE);
    #[unroll]
    for t in 0..TILE {
        ks[t] = usize::min(k0 + t, comptime!(d_in - 1));
        ones[t] = if k0 + t >= d_in { 1.0f32 } else { 0.0f32 };
        hs[t] = usize::min(h0 + t, comptime!(d_out - 1));
    }
    let mut acc = Array::<f32>::new(comptime!(TILE * TILE));
    #[unroll]
    for e in 0..comptime!(TILE * TILE) {
        acc[e] = 0.0f32;
    }
    let first = q * rows_per_net;
    let mut xv = Array::<f32>::new(TILE);
    for r in 0..rows_per_net {
        let xr = (first + r) * d_in;
        let yr = (first + r) * d_out;
        #[unroll]
        for t in 0..TILE {
            xv[t] = x[xr + ks[t]] * (1.0f32 - ones[t]) + ones[t];
        }
        #[unroll]
        for c in 0..TILE {
            let g = dy[yr + hs[c]];
            #[unroll]
            for t in 0..TILE {
                acc[t * TILE + c] += xv[t] * g;
            }
        }
    }
    #[unroll]
    for t in 0..TILE {
        #[unroll]
        for c in 0..TILE {
            let k = k0 + t;
            let h = h0 + c;
            if h < d_out {
                if k < d_in {
                    dw[(q * d_in + k) * d_out + h] = acc[t * TILE + c];
                } else if k == d_in {
                    db[q * d_out + h] = acc[t * TILE + c];
                }
            }
        }
    }
}

#[cube(launch)]
#[allow(clippy::too_many_arguments)]
fn layer_input_grads_kernel(
    dy: &[f32],
    w: &[f32],
    x: &[f32],
    dx: &mut [f32],
    units: u32,
    #[comptime] rows_per_net: usize,
    #[comptime] d_in: usize,
    #[comptime] d_out: usize,
    #[comptime] relu: bool,
) {
    let pos = ABSOLUTE_POS;
    if pos >= units as usize {
        terminate!();
    }
    // Rows r0.. and inputs k0.., a tile each.
    let tiles_k = comptime!(d_in.div_ceil(TILE));
    let tiles_r = comptime!(rows_per_net.div_ceil(TILE));
    let k0 = pos % tiles_k * TILE;
    let r0 = pos / tiles_k % tiles_r * TILE;
    let q = pos / comptime!(tiles_k * tiles_r);
    let mut yr = Array::<usize>::new(TILE);
    let mut wk = Array::<usize>::new(TILE);
    #[unroll]
    for t in 0..TILE {
        yr[t] = (q * rows_per_net + usize::min(r0 + t, comptime!(rows_per_net - 1))) * d_out;
        wk[t] = (q * d_in + usize::min(k0 + t, comptime!(d_in - 1))) * d_out;
    }
    let mut acc = Array::<f32>::new(comptime!(TILE * TILE));
    #[unroll]
    for e in 0..comptime!(TILE * TILE) {
        acc[e] = 0.0f32;
    }
    let mut gv = Array::<f32>::new(TILE);
    for h in 0..d_out {
        #[unroll]
        for t in 0..TILE {
            gv[t] = dy[yr[t] + h];
        }
        #[unroll]
        for c in 0..TILE {
            let wv = w[wk[c] + h];
            #[unroll]
            for t in 0..TILE {
                acc[t * TILE + c] += gv[t] * wv;
            }
        }
    }
    #[unroll]
    for t in 0..TILE {
        #[unroll]
        for c in 0..TILE {
            if r0 + t < rows_per_net && k0 + c < d_in {
                let at = (q * rows_per_net + r0 + t) * d_in + k0 + c;
                let mut v = acc[t * TILE + c];
                if relu && x[at] <= 0.0f32 {
                    v = 0.0f32;
                }
                dx[at] = v;
            }
        }
    }
}

/// The softmax probabilities and log-probabilities of the 5 logits at `at`.
#[cube]
fn policy(logits: &[f32], at: usize) -> (Array<f32>, Array<f32>) {
    let mut p = Array::<f32>::new(A);
    let mut logp = Array::<f32>::new(A);
    let mut top = logits[at];
    for a in 1..A {
        top = f32::max(top, logits[at + a]);
    }
    let mut total = 0.0f32.runtime();
    for a in 0..A {
        let e = f32::exp(logits[at + a] - top);
        p[a] = e;
        total += e;
    }
    let log_total = f32::ln(total);
    for a in 0..A {
        p[a] = p[a] / total;
        logp[a] = logits[at + a] - top - log_total;
    }
    (p, logp)
}

/// The offset of group `g`'s row `b` in a stack's outputs of `A` values: `[G, B, A]` whether
/// the networks are shared or not (a shared network's rows are its groups' rows in turn).
#[cube]
fn head_row(g: usize, b: usize, #[comptime] rows: usize) -> usize {
    (g * rows + b) * A
}

#[cube(launch)]
fn draw_actions_kernel(
    logits: &[f32],
    u: &[f32],
    out: &mut [f32],
    units: u32,
    #[comptime] n: usize,
    #[comptime] rows: usize,
) {
    let pos = ABSOLUTE_POS;
    if pos >= units as usize {
        terminate!();
    }
    let g = pos / rows;
    let b = pos % rows;
    let (p, _logp) = policy(logits, head_row(g, b, rows));
    let mut cum = 0.0f32.runtime();
    let mut below = 0.0f32.runtime();
    for a in 0..A {
        cum += p[a];
        if cum < u[pos] {
            below += 1.0f32;
        }
    }
    out[(g / n * rows + b) * n + g % n] = f32::min(below, comptime!((A - 1) as f32));
}

#[cube(launch)]
#[allow(clippy::too_many_arguments)]
fn soft_targets_kernel(
    logits: &[f32],
    next_q: &[f32],
    log_alpha: &[f32],
    reward: &[f32],
    terminated: &[f32],
    y: &mut [f32],
    units: u32,
    gamma: f32,
    #[comptime] n: usize,
    #[comptime] rows: usize,
) {
    let pos = ABSOLUTE_POS;
    if pos >= units as usize {
        terminate!();
    }
    let g = pos / rows;
    let b = pos % rows;
    let s = g / n;
    let i = g % n;
    let alpha = f32::exp(log_alpha[g]);
    let (p, logp) = policy(logits, head_row(g, b, rows));
    let c0 = head_row(s * comptime!(2 * n) + i, b, rows);
    let c1 = head_row(s * comptime!(2 * n) + n + i, b, rows);
    let mut v = 0.0f32.runtime();
    for a in 0..A {
        v += p[a] * (f32::min(next_q[c0 + a], next_q[c1 + a]) - logp[a] * alpha);
    }
    let row = s * rows + b;
    y[pos] = reward[row * n + i] + v * (1.0f32 - terminated[row]) * gamma;
}

#[cube(launch)]
fn critic_grads_kernel(
    q: &[f32],
    y: &[f32],
    actions: &[f32],
    dq: &mut [f32],
    losses: &mut [f32],
    units: u32,
    #[comptime] n: usize,
    #[comptime] rows: usize,
) {
    let c = ABSOLUTE_POS;
    if c >= units as usize {
        terminate!();
    }
    let s = c / comptime!(2 * n);
    let i = c % n;
    let scale = comptime!(2.0 / rows as f32);
    let mut loss = 0.0f32.runtime();
    for b in 0..rows {
        let at = head_row(c, b, rows);
        let row = s * rows + b;
        let own = actions[row * n + i] as usize;
        let diff = q[at + own] - y[(s * n + i) * rows + b];
        loss += diff * diff;
        for a in 0..A {
            dq[at + a] = if a == own { diff * scale } else { 0.0f32 };
        }
    }
    losses[c] = loss / comptime!(rows as f32);
}

#[cube(launch)]
#[allow(clippy::too_many_arguments)]
fn actor_grads_kernel(
    logits: &[f32],
    q: &[f32],
    log_alpha: &[f32],
    expert: &[f32],
    dlogits: &mut [f32],
    values: &mut [f32],
    alpha_grad: &mut [f32],
    units: u32,
    target_entropy: f32,
    #[comptime] n: usize,
    #[comptime] rows: usize,
    #[comptime] imitate: bool,
) {
    let g = ABSOLUTE_POS;
    if g >= units as usize {
        terminate!();
    }
    let s = g / n;
    let i = g % n;
    let alpha = f32::exp(log_alpha[g]);
    let inv_b = comptime!(1.0 / rows as f32);
    let mut loss = 0.0f32.runtime();
    let mut entropy = 0.0f32.runtime();
    for b in 0..rows {
        let at = head_row(g, b, rows);
        let (p, logp) = policy(logits, at);
        for a in 0..A {
            entropy -= p[a] * logp[a];
        }
        if imitate {
            let label = expert[(s * rows + b) * n + i] as usize;
            loss -= logp[label];
            for a in 0..A {
                dlogits[at + a] = (p[a] - if a == label { 1.0f32 } else { 0.0f32 }) * inv_b;
            }
        } else {
            let c0 = head_row(s * comptime!(2 * n) + i, b, rows);
            let c1 = head_row(s * comptime!(2 * n) + n + i, b, rows);
            let mut cost = Array::<f32>::new(A);
            let mut f = 0.0f32.runtime();
            for a in 0..A {
                cost[a] = logp[a] * alpha - f32::min(q[c0 + a], q[c1 + a]);
                f += p[a] * cost[a];
            }
            loss += f;
            for a in 0..A {
                dlogits[at + a] = p[a] * (cost[a] - f) * inv_b;
            }
        }
    }
    let groups = units as usize;
    values[g] = loss * inv_b;
    values[groups + g] = entropy * inv_b;
    alpha_grad[g] = entropy * inv_b - target_entropy;
}

#[cube(launch)]
fn seed_stats_kernel(
    critic_losses: &[f32],
    actor_values: &[f32],
    log_alpha: &[f32],
    critic_out: &mut [f32],
    actor_out: &mut [f32],
    alpha_out: &mut [f32],
    entropy_out: &mut [f32],
    seeds: u32,
    #[comptime] n: usize,
) {
    let s = ABSOLUTE_POS;
    let total = seeds as usize;
    if s >= total {
        terminate!();
    }
    let mut critic = 0.0f32.runtime();
    for c in 0..comptime!(2 * n) {
        critic += critic_losses[s * comptime!(2 * n) + c];
    }
    let groups = total * n;
    let mut actor = 0.0f32.runtime();
    let mut alpha = 0.0f32.runtime();
    let mut entropy = 0.0f32.runtime();
    for i in 0..n {
        let g = s * n + i;
        actor += actor_values[g];
        entropy += actor_values[groups + g];
        alpha += f32::exp(log_alpha[g]);
    }
    critic_out[s] = critic;
    actor_out[s] = actor;
    alpha_out[s] = alpha / comptime!(n as f32);
    entropy_out[s] = entropy / comptime!(n as f32);
}

#[cube(launch)]
#[allow(clippy::too_many_arguments)]
fn adam_kernel(
    p: &[f32],
    g: &[f32],
    m: &[f32],
    v: &[f32],
    p_out: &mut [f32],
    m_out: &mut [f32],
    v_out: &mut [f32],
    units: u32,
    lr: f32,
    combined: f32,
    eps: f32,
    beta_1: f32,
    beta_2: f32,
    first: u32,
) {
    let pos = ABSOLUTE_POS;
    if pos >= units as usize {
        terminate!();
    }
    let grad = g[pos];
    let f1 = 1.0f32 - beta_1;
    let f2 = 1.0f32 - beta_2;
    let mut mm = grad * f1;
    let mut vv = grad * grad * f2;
    if first == 0 {
        mm = m[pos] * beta_1 + grad * f1;
        vv = v[pos] * beta_2 + grad * grad * f2;
    }
    m_out[pos] = mm;
    v_out[pos] = vv;
    p_out[pos] = p[pos] - mm * combined / (f32::sqrt(vv) + eps) * lr;
}

#[cube(launch)]
fn polyak_kernel(target: &[f32], online: &[f32], out: &mut [f32], units: u32, tau: f32) {
    let pos = ABSOLUTE_POS;
    if pos >= units as usize {
        terminate!();
    }
    out[pos] = target[pos] * (1.0f32 - tau) + online[pos] * tau;
}

/// The four stacks of an MA-SAC learner (online and target actors and twin critics).
#[derive(Debug, Clone, Copy)]
pub struct DeviceNets<'a> {
    /// Online actors (`[S N]` groups).
    pub actor: &'a StackedMlp,
    /// Target actors.
    pub target_actor: &'a StackedMlp,
    /// Online twin critics (`[S 2N]` groups).
    pub critic: &'a StackedMlp,
    /// Target twin critics.
    pub target_critic: &'a StackedMlp,
}

/// One update's batch on the device (the replay buffer's, see [`crate::replay::Batch`]).
#[derive(Debug, Clone)]
pub struct DeviceBatch {
    /// Seeds S.
    pub seeds: usize,
    /// `[S B, N, D]` observations.
    pub obs: Tensor<3>,
    /// `[S B, N, D]` next observations.
    pub next_obs: Tensor<3>,
    /// `[S B, N]` actions (indices as floats).
    pub actions: Tensor<2>,
    /// `[S B, N]` rewards (after any standardisation).
    pub reward: Tensor<2>,
    /// `[S B]` 1 where the episode terminated.
    pub terminated: Tensor<1>,
    /// `[S N B]` uniform values in [0, 1) that draw the target actions, group-major.
    pub uniform: Tensor<1>,
    /// `[S B, N]` an expert's actions, which the actors imitate (cross-entropy) instead of
    /// minimizing eq. 13, when given.
    pub expert: Option<Tensor<2>>,
}

/// What a device update computes: each layer's `[weight, bias]` gradients of the summed
/// losses, the temperatures' gradient `[S N]` and the per-seed statistics (see
/// [`MasacKernels::seed_stats`]).
#[derive(Debug)]
pub struct DeviceGrads {
    /// Of the actors' summed loss (eq. 13, or the imitation's cross-entropy).
    pub actor: Vec<[Tensor<3>; 2]>,
    /// Of the critics' summed loss (eq. 14).
    pub critic: Vec<[Tensor<3>; 2]>,
    /// Of `sum_i log alpha_i (H_i - H_target)` with respect to `log alpha` `[S N]`.
    pub temperature: Tensor<1>,
    /// Summed critic losses, summed actor losses, mean alpha and mean entropy per seed, `[S]`
    /// each.
    pub stats: [Tensor<1>; 4],
}

/// The specs of `net`'s layers on `rows` rows per group whose first layer reads `first`.
fn layer_specs(net: &StackedMlp, first: LayerInput, rows: usize, n: usize, d: usize) -> Vec<LayerSpec> {
    let last = net.layers.len() - 1;
    net.layers
        .iter()
        .enumerate()
        .map(|(l, layer)| {
            let [nets, d_in, d_out] = layer.weight.val().dims();
            let input = if l == 0 { first } else { LayerInput::Hidden };
            LayerSpec { input, nets, agents: net.agents, rows, n, d, d_in, d_out, relu: l < last }
        })
        .collect()
}

/// A device tensor as the extension's primitive.
fn prim<const D: usize>(t: &Tensor<D>) -> FloatTensor<Dispatch> {
    t.clone().without_autodiff().into_dispatch()
}

/// A stack's forward pass: every layer's input (the first layer's written out when kept) and
/// output, the last output the network's.
struct Pass {
    inputs: Vec<Tensor<3>>,
    outs: Vec<Tensor<3>>,
}

/// `net`'s forward pass on inputs `x` (and `actions` for a critic), the first layer's inputs
/// written out when `keep` (for the backward pass).
fn forward(net: &StackedMlp, specs: &[LayerSpec], x: &Tensor<3>, actions: &Tensor<2>, keep: bool) -> Pass {
    let mut pass = Pass { inputs: Vec::with_capacity(specs.len()), outs: Vec::with_capacity(specs.len()) };
    for (layer, spec) in net.layers.iter().zip(specs) {
        let input = pass.outs.last().map_or_else(|| prim(x), prim);
        let (y, kept) = <Dispatch as MasacKernels>::layer_forward(
            input,
            prim(actions),
            prim(&layer.weight.val()),
            prim(&layer.bias.val()),
            keep,
            *spec,
        );
        let kept =
            if pass.outs.is_empty() { Tensor::from_dispatch(kept) } else { pass.outs[pass.outs.len() - 1].clone() };
        pass.inputs.push(kept);
        pass.outs.push(Tensor::from_dispatch(y));
    }
    pass
}

impl Pass {
    /// The network's output.
    fn output(&self) -> Tensor<3> {
        self.outs.last().expect("a network has layers").clone()
    }
}

/// The `[weight, bias]` gradients of `net`'s layers, from its forward pass `pass` (kept) and
/// the gradient of its output `dout`.
fn backward(net: &StackedMlp, specs: &[LayerSpec], pass: &Pass, dout: Tensor<3>) -> Vec<[Tensor<3>; 2]> {
    let mut grads = Vec::with_capacity(specs.len());
    let mut dy = dout;
    for l in (0..specs.len()).rev() {
        let (dw, db) = <Dispatch as MasacKernels>::layer_weight_grads(prim(&pass.inputs[l]), prim(&dy), specs[l]);
        if l > 0 {
            let mask = LayerSpec { relu: true, ..specs[l] };
            let w = prim(&net.layers[l].weight.val());
            let dx = <Dispatch as MasacKernels>::layer_input_grads(prim(&dy), w, prim(&pass.outs[l - 1]), mask);
            dy = Tensor::from_dispatch(dx);
        }
        grads.push([Tensor::from_dispatch(dw), Tensor::from_dispatch(db)]);
    }
    grads.reverse();
    grads
}

/// One MA-SAC update's gradients and statistics on the device (the losses of
/// [`crate::algo::masac`]), the temperatures `exp(log_alpha)` `[S N]` held for this update.
///
/// # Panics
/// If the stacks and the batch do not fit each other, or on a device that is not a CubeCL
/// backend.
pub fn masac_device_grads(
    nets: DeviceNets,
    batch: &DeviceBatch,
    log_alpha: &Tensor<1>,
    gamma: f32,
    target_entropy: f32,
) -> DeviceGrads {
    let [sb, n, d] = batch.obs.dims();
    let head = Stacking { seeds: batch.seeds, n, rows: sb / batch.seeds };
    let actor_specs = layer_specs(nets.actor, LayerInput::ActorObs, head.rows, n, d);
    let critic_specs = layer_specs(nets.critic, LayerInput::CriticObs, head.rows, n, d);
    // Eq. 15's targets.
    let next_logits = forward(nets.target_actor, &actor_specs, &batch.next_obs, &batch.actions, false).output();
    let next_a: Tensor<2> =
        Tensor::from_dispatch(<Dispatch as MasacKernels>::draw_actions(prim(&next_logits), prim(&batch.uniform), head));
    let next_q = forward(nets.target_critic, &critic_specs, &batch.next_obs, &next_a, false).output();
    let y: Tensor<1> = Tensor::from_dispatch(<Dispatch as MasacKernels>::soft_targets(
        prim(&next_logits),
        prim(&next_q),
        prim(log_alpha),
        prim(&batch.reward),
        prim(&batch.terminated),
        gamma,
        head,
    ));
    // Critics (eq. 14).
    let critic_pass = forward(nets.critic, &critic_specs, &batch.obs, &batch.actions, true);
    let q = critic_pass.output();
    let (dq, critic_losses) = <Dispatch as MasacKernels>::critic_grads(prim(&q), prim(&y), prim(&batch.actions), head);
    let critic = backward(nets.critic, &critic_specs, &critic_pass, Tensor::from_dispatch(dq));
    // Actors (eq. 13, or imitation), against the critics' values before their step.
    let actor_pass = forward(nets.actor, &actor_specs, &batch.obs, &batch.actions, true);
    let logits = &actor_pass.output();
    let expert = batch.expert.as_ref().unwrap_or(&batch.actions);
    let (dlogits, values, alpha_grad) = <Dispatch as MasacKernels>::actor_grads(
        prim(logits),
        prim(&q),
        prim(log_alpha),
        prim(expert),
        target_entropy,
        batch.expert.is_some(),
        head,
    );
    let actor = backward(nets.actor, &actor_specs, &actor_pass, Tensor::from_dispatch(dlogits));
    let (c, a, alpha, h) = <Dispatch as MasacKernels>::seed_stats(critic_losses, values, prim(log_alpha), head);
    DeviceGrads {
        actor,
        critic,
        temperature: Tensor::from_dispatch(alpha_grad),
        stats: [c, a, alpha, h].map(Tensor::from_dispatch),
    }
}

#[cube(launch)]
#[allow(clippy::too_many_arguments)]
fn polyak_layer_kernel(
    tw: &[f32],
    ow: &[f32],
    tb: &[f32],
    ob: &[f32],
    w: &mut [f32],
    b: &mut [f32],
    weights: u32,
    biases: u32,
    tau: f32,
) {
    let pos = ABSOLUTE_POS;
    let nw = weights as usize;
    if pos < nw {
        w[pos] = tw[pos] * (1.0f32 - tau) + ow[pos] * tau;
    } else if pos < nw + biases as usize {
        let at = pos - nw;
        b[at] = tb[at] * (1.0f32 - tau) + ob[at] * tau;
    }
}
