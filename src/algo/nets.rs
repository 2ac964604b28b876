//! Network pieces shared by the algorithms: per-agent layers stacked along a leading group axis
//! so that one batched matmul serves every agent (and every twin critic), and the soft update.

use burn::module::{Module, Param};
use burn::nn::Initializer;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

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
