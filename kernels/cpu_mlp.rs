//! Stacked 3-layer ReLU MLPs ([`crate::algo::nets::StackedMlp`]) forward and backward on host
//! memory, for updates that run on the CPU backends without autodiff: each layer one `gemm`
//! call per network, straight into reused buffers (no per-op outputs, no copies between the
//! products), and the networks of a stack spread over the cores ([`run_parallel`]). It computes
//! what burn's autodiff of `StackedMlp::forward` computes, in another float order; tested
//! against it in `tests/cpu_mlp.rs`.
//!
//! # Layout
//! Row-major `f32` slices: a network's input `[R, d_in]` (R rows: `agents` blocks of B rows when
//! the network is shared, agent-major), weights `[in, out]` and biases `[out]` per network, one
//! after the other along the stack, as burn stores `[G, in, out]` and `[G, 1, out]`.

use crate::env::NUM_ACTIONS;

/// Layers of every stack: in -> hidden -> hidden -> out.
const LAYERS: usize = 3;

/// The parameters of a stack of MLPs, borrowed as host slices.
#[derive(Debug, Clone, Copy)]
pub struct MlpParams<'a> {
    /// `[nets, in, out]` per layer.
    pub weights: [&'a [f32]; LAYERS],
    /// `[nets, out]` per layer.
    pub biases: [&'a [f32]; LAYERS],
    /// Layer widths `[in, hidden, hidden, out]`; `in` counts the agent-id inputs of a shared
    /// network.
    pub dims: [usize; LAYERS + 1],
    /// Agents per network (1: a network per group); a shared network's id inputs are the last
    /// `agents` rows of its first weight.
    pub agents: usize,
}

impl<'a> MlpParams<'a> {
    /// Networks in the stack.
    pub fn nets(&self) -> usize {
        self.biases[0].len() / self.dims[1]
    }

    /// Input values per row (without the agent-id inputs).
    pub fn d_in(&self) -> usize {
        self.dims[0] - self.ids()
    }

    /// Agent-id inputs per row (0 without sharing).
    fn ids(&self) -> usize {
        if self.agents > 1 { self.agents } else { 0 }
    }

    /// Values of layer `l`'s weight per network.
    fn weight_len(&self, l: usize) -> usize {
        self.dims[l] * self.dims[l + 1]
    }

    /// Network `net`'s weight and bias of layer `l`.
    fn layer(&self, net: usize, l: usize) -> (&'a [f32], &'a [f32]) {
        let (w, b) = (self.weight_len(l), self.dims[l + 1]);
        (&self.weights[l][net * w..(net + 1) * w], &self.biases[l][net * b..(net + 1) * b])
    }
}

/// What a backward pass needs of one network's forward pass: the hidden activations after
/// ReLU, `[R, hidden]` each.
#[derive(Debug, Default)]
pub struct Activations {
    h1: Vec<f32>,
    h2: Vec<f32>,
}

/// One network's gradients, each slice its part of the stack's gradient (`[in, out]` weights,
/// `[out]` biases per layer), written (not accumulated) by [`backward`].
#[derive(Debug)]
pub struct NetGrads<'a> {
    /// Weight gradients per layer.
    pub weights: [&'a mut [f32]; LAYERS],
    /// Bias gradients per layer.
    pub biases: [&'a mut [f32]; LAYERS],
}

/// The gradients of a whole stack, shaped like [`MlpParams`]' slices.
#[derive(Debug, Clone)]
pub struct StackGrads {
    /// `[nets, in, out]` per layer.
    pub weights: [Vec<f32>; LAYERS],
    /// `[nets, out]` per layer.
    pub biases: [Vec<f32>; LAYERS],
}

impl StackGrads {
    /// Zeroed gradients for the stack of `p`.
    pub fn zeros(p: &MlpParams) -> Self {
        let nets = p.nets();
        Self {
            weights: std::array::from_fn(|l| vec![0.0; nets * p.weight_len(l)]),
            biases: std::array::from_fn(|l| vec![0.0; nets * p.dims[l + 1]]),
        }
    }

    /// Each network's part, in stack order.
    pub fn per_net(&mut self, p: &MlpParams) -> Vec<NetGrads<'_>> {
        let nets = p.nets();
        fn split(v: &mut [f32], len: usize) -> std::vec::IntoIter<&mut [f32]> {
            v.chunks_exact_mut(len).collect::<Vec<_>>().into_iter()
        }
        let [w0, w1, w2] = &mut self.weights;
        let [b0, b1, b2] = &mut self.biases;
        let mut ws = [split(w0, p.weight_len(0)), split(w1, p.weight_len(1)), split(w2, p.weight_len(2))];
        let mut bs = [split(b0, p.dims[1]), split(b1, p.dims[2]), split(b2, p.dims[3])];
        (0..nets)
            .map(|_| NetGrads {
                weights: ws.each_mut().map(|it| it.next().expect("one part per network")),
                biases: bs.each_mut().map(|it| it.next().expect("one part per network")),
            })
            .collect()
    }
}

/// Network `net` of `p` on its input `x` `[R, d_in]` (R = `agents` B rows), writing `out`
/// `[R, out]`; keeps the hidden activations in `keep` when given (for [`backward`]).
///
/// # Panics
/// If a slice's length does not fit the shapes.
pub fn forward(p: &MlpParams, net: usize, x: &[f32], out: &mut [f32], keep: Option<&mut Activations>) {
    let [_, h, h2, o] = p.dims;
    let d = p.d_in();
    let rows = x.len() / d;
    assert_eq!(rows * d, x.len(), "input rows of {d} values");
    assert_eq!(out.len(), rows * o, "output rows of {o} values");
    let mut local = Activations::default();
    let acts = keep.unwrap_or(&mut local);
    acts.h1.resize(rows * h, 0.0);
    acts.h2.resize(rows * h2, 0.0);
    let (w1, b1) = p.layer(net, 0);
    matmul(&mut acts.h1, Mat::rows(x, d), Mat::rows(&w1[..d * h], h));
    if p.ids() > 0 {
        // The one-hot id inputs add their weight row to each agent's block of rows.
        let block = rows / p.agents;
        let mut bias = vec![0.0; h];
        for (a, rows_a) in acts.h1.chunks_mut(block * h).enumerate() {
            let id_row = &w1[(d + a) * h..(d + a + 1) * h];
            bias.iter_mut().zip(b1.iter().zip(id_row)).for_each(|(v, (&b, &w))| *v = b + w);
            bias_relu(rows_a, &bias);
        }
    } else {
        bias_relu(&mut acts.h1, b1);
    }
    let (w2, b2) = p.layer(net, 1);
    matmul(&mut acts.h2, Mat::rows(&acts.h1, h), Mat::rows(w2, h2));
    bias_relu(&mut acts.h2, b2);
    let (w3, b3) = p.layer(net, 2);
    matmul(out, Mat::rows(&acts.h2, h2), Mat::rows(w3, o));
    out.chunks_exact_mut(o).for_each(|row| row.iter_mut().zip(b3).for_each(|(v, &b)| *v += b));
}

/// The gradients of network `net` of `p` for the output gradient `d_out` `[R, out]` at input
/// `x` with the activations `acts` of its [`forward`], written into `grads`; `scratch` is
/// reused working memory.
///
/// # Panics
/// If a slice's length does not fit the shapes.
pub fn backward(
    p: &MlpParams,
    net: usize,
    x: &[f32],
    acts: &Activations,
    d_out: &[f32],
    grads: NetGrads,
    scratch: &mut Activations,
) {
    let [_, h, h2, o] = p.dims;
    let d = p.d_in();
    let rows = x.len() / d;
    assert_eq!(d_out.len(), rows * o, "output gradient rows of {o} values");
    let NetGrads { weights: [gw1, gw2, gw3], biases: [gb1, gb2, gb3] } = grads;
    // Layer 3: dW3 = H2^T dY, db3 = colsum dY, dH2 = dY W3^T masked by ReLU.
    let (w3, _) = p.layer(net, 2);
    matmul(gw3, Mat::rows(&acts.h2, h2).t(), Mat::rows(d_out, o));
    col_sums(gb3, d_out);
    let dz2 = &mut scratch.h2;
    dz2.resize(rows * h2, 0.0);
    matmul(dz2, Mat::rows(d_out, o), Mat::rows(w3, o).t());
    relu_mask(dz2, &acts.h2);
    // Layer 2.
    let (w2, _) = p.layer(net, 1);
    matmul(gw2, Mat::rows(&acts.h1, h).t(), Mat::rows(dz2, h2));
    col_sums(gb2, dz2);
    let dz1 = &mut scratch.h1;
    dz1.resize(rows * h, 0.0);
    matmul(dz1, Mat::rows(dz2, h2), Mat::rows(w2, h2).t());
    relu_mask(dz1, &acts.h1);
    // Layer 1 (no input gradient): the id rows of a shared network get their agent's column sums.
    matmul(&mut gw1[..d * h], Mat::rows(x, d).t(), Mat::rows(dz1, h));
    col_sums(gb1, dz1);
    if p.ids() > 0 {
        let block = rows / p.agents;
        for (a, rows_a) in dz1.chunks(block * h).enumerate() {
            col_sums(&mut gw1[(d + a) * h..(d + a + 1) * h], rows_a);
        }
    }
}

/// A read-only matrix view for [`gemm`]: `data` holds `rows x cols` values at the given row and
/// column strides.
#[derive(Debug, Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: isize,
    col_stride: isize,
}

impl<'a> Mat<'a> {
    /// A row-major matrix of `cols` columns (all of `data`).
    fn rows(data: &'a [f32], cols: usize) -> Self {
        Self { data, rows: data.len() / cols, cols, row_stride: cols as isize, col_stride: 1 }
    }

    /// The transpose (no copy).
    fn t(self) -> Self {
        Self { rows: self.cols, cols: self.rows, row_stride: self.col_stride, col_stride: self.row_stride, ..self }
    }
}

/// `dst = lhs rhs` (`dst` row-major `[lhs.rows, rhs.cols]`): one `gemm` call, single-threaded
/// (the networks of a stack are what runs in parallel).
fn matmul(dst: &mut [f32], lhs: Mat, rhs: Mat) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    assert_eq!(rhs.rows, k, "inner dimensions of a product");
    assert_eq!(dst.len(), m * n, "a product's output of {m} x {n}");
    assert_eq!(lhs.data.len(), m * k, "a product's left side of {m} x {k}");
    assert_eq!(rhs.data.len(), k * n, "a product's right side of {k} x {n}");
    // SAFETY: the asserts bound every element gemm reads or writes (each view covers exactly
    // its slice, at strides that are its dimensions); `dst` does not alias the inputs.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.data.as_ptr(),
            lhs.col_stride,
            lhs.row_stride,
            rhs.data.as_ptr(),
            rhs.col_stride,
            rhs.row_stride,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// `max(x + bias, 0)` in place, `bias` added to every row of `x`.
fn bias_relu(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, &b)| *v = (*v + b).max(0.0));
    }
}

/// Zeroes the gradient `g` where the ReLU output `h` is not positive (as burn's ReLU backward).
fn relu_mask(g: &mut [f32], h: &[f32]) {
    // A select, not a conditional store, so that the loop vectorizes.
    g.iter_mut().zip(h).for_each(|(g, &h)| *g = if h > 0.0 { *g } else { 0.0 });
}

/// `dst[j] = sum_r m[r, j]` for the rows of `m` (`dst.len()` columns), in row order.
fn col_sums(dst: &mut [f32], m: &[f32]) {
    dst.fill(0.0);
    for row in m.chunks_exact(dst.len()) {
        dst.iter_mut().zip(row).for_each(|(s, &v)| *s += v);
    }
}

/// Block `i` of `len` values of `x` (a network's rows in a stack's input or output).
pub fn block(x: &[f32], i: usize, len: usize) -> &[f32] {
    &x[i * len..(i + 1) * len]
}

/// `v` resized to `len` values (working memory whose contents the caller overwrites).
pub fn resize(v: &mut Vec<f32>, len: usize) {
    v.resize(len, 0.0);
}

/// An action index stored as a float (as the replay buffer keeps them).
pub fn action_index(a: f32) -> usize {
    debug_assert!((0.0..NUM_ACTIONS as f32).contains(&a), "action {a} out of range");
    (a as usize).min(NUM_ACTIONS - 1)
}

/// A job of [`run_parallel`].
pub type Job<'a> = Box<dyn FnOnce() + Send + 'a>;

/// The [`forward`] jobs of every network of `p`: network `c` on `input(c)` into its part of
/// `out`, keeping its activations in `acts[c]`.
pub fn forward_jobs<'a>(
    p: &'a MlpParams<'a>,
    input: impl Fn(usize) -> &'a [f32],
    out: &'a mut [f32],
    acts: &'a mut [Activations],
) -> Vec<Job<'a>> {
    let per_net = out.len() / p.nets();
    out.chunks_mut(per_net)
        .zip(acts.iter_mut())
        .enumerate()
        .map(|(c, (out, acts))| {
            let x = input(c);
            Box::new(move || forward(p, c, x, out, Some(acts))) as Job<'a>
        })
        .collect()
}

/// The [`backward`] jobs of every network of `p`: network `c` at input `input(c)` with the
/// activations `acts[c]` of its forward pass, for its part of the output gradient `d_out`,
/// into its part of `grads`, with `scratch[c]` as working memory.
pub fn backward_jobs<'a>(
    p: &'a MlpParams<'a>,
    input: impl Fn(usize) -> &'a [f32],
    d_out: &'a [f32],
    acts: &'a [Activations],
    scratch: &'a mut [Activations],
    grads: &'a mut StackGrads,
) -> Vec<Job<'a>> {
    let per_net = d_out.len() / p.nets();
    let parts = grads.per_net(p).into_iter().zip(d_out.chunks(per_net)).zip(acts.iter().zip(scratch.iter_mut()));
    parts
        .enumerate()
        .map(|(c, ((grads, d_out), (acts, scratch)))| {
            let x = input(c);
            Box::new(move || backward(p, c, x, acts, d_out, grads, scratch)) as Job<'a>
        })
        .collect()
}

/// Runs `jobs` on rayon's pool (a thread per core), each job whole on one thread. Each job
/// computes the same numbers on whichever thread runs it, so results do not depend on the
/// thread count or the order.
pub fn run_parallel(jobs: Vec<Job>) {
    if jobs.len() <= 1 || rayon::current_num_threads() <= 1 {
        jobs.into_iter().for_each(|job| job());
        return;
    }
    rayon::scope(|s| {
        for job in jobs {
            s.spawn(move |_| job());
        }
    });
}
