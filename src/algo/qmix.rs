//! QMIX (Rashid et al. 2018): VDN's learner ([`super::vdn`]: per-UAV Q networks, double-Q
//! targets, epsilon-greedy, VDN's replay pace and `[vdn]` settings) with the sum replaced by a
//! monotonic mixing network, `Q_tot = mix(Q_1(o_1, a_1), .., Q_N(o_N, a_N); s)`, whose weights
//! come from hypernetworks of the global state `s` (`train.critic_state`) and are made
//! non-negative by their absolute values, so that `dQ_tot / dQ_i >= 0`.
//!
//! The mixer follows pymarl's and EPyMARL's `QMixer` with `hypernet_layers = 2`:
//! - `W1 = |hyper_w1(s)|` `[N, E]`, `b1 = hyper_b1(s)` `[E]`, `h = elu(q W1 + b1)`;
//! - `W2 = |hyper_w2(s)|` `[E, 1]`, `V(s)` a two-layer network, `Q_tot = h W2 + V(s)`;
//! - each hypernetwork of the weights: `Linear(S, H) -> ReLU -> Linear(H, ..)`.
//!
//! The target `y = sum_i r_i + gamma (1 - term) mix'(Q'_i(o'_i, argmax_a Q_i(o'_i, a)); s')` uses
//! the target Q networks and the target mixer (both soft-updated with `vdn.tau`); the loss is
//! `(Q_tot - y)^2` averaged over the batch. The update runs as tensor ops differentiated by
//! burn's autodiff on every backend; the mixer takes its Adam steps at its own rate
//! (`qmix.lr`), the Q networks at `vdn.lr`.

use std::path::Path;

use anyhow::Result;
use burn::module::{Module, Param, ParamId};
use burn::nn::{Linear, LinearConfig};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::critic_state::StateView;
use super::nets::{descend_along, load_module, load_optimizer, save_part};
use crate::algo::kernels::cpu_optim::adam;

/// QMIX's mixer settings (`[qmix]`; the rest of QMIX's settings are VDN's `[vdn]`). Defaults:
/// EPyMARL's `qmix.yaml` (mixing embedding 32, hypernetwork width 64) and a mixer rate a tenth
/// of VDN's (docs/baselines.md, "QMIX").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QmixConfig {
    /// Units of the mixing layer (E).
    pub mixing_embed: usize,
    /// Hidden units of the hypernetworks that give the mixing weights (H).
    pub hypernet_embed: usize,
    /// The mixer's Adam learning rate, 0 = `vdn.lr` (the Q networks' rate).
    pub lr: f64,
}

impl Default for QmixConfig {
    fn default() -> Self {
        Self { mixing_embed: 32, hypernet_embed: 64, lr: 5e-5 }
    }
}

/// Two linear layers with a ReLU between them.
#[derive(Module, Debug)]
struct TwoLayer {
    first: Linear,
    second: Linear,
}

impl TwoLayer {
    fn new(d_in: usize, hidden: usize, d_out: usize, device: &Device) -> Self {
        Self {
            first: LinearConfig::new(d_in, hidden).init(device),
            second: LinearConfig::new(hidden, d_out).init(device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.second.forward(relu(self.first.forward(x)))
    }
}

/// The monotonic mixing network of `n` UAVs on a global state of `state_dim` values.
///
/// # Shapes
/// - Q values `[B, N]`, state `[B, S]`, output `[B]`.
#[derive(Module, Debug)]
pub struct Mixer {
    hyper_w1: TwoLayer,
    hyper_b1: Linear,
    hyper_w2: TwoLayer,
    value: TwoLayer,
    n: usize,
    embed: usize,
}

impl Mixer {
    /// A fresh mixer (burn's default initialization of every linear layer).
    pub fn new(cfg: &QmixConfig, n: usize, state_dim: usize, device: &Device) -> Self {
        let (e, h) = (cfg.mixing_embed, cfg.hypernet_embed);
        Self {
            hyper_w1: TwoLayer::new(state_dim, h, n * e, device),
            hyper_b1: LinearConfig::new(state_dim, e).init(device),
            hyper_w2: TwoLayer::new(state_dim, h, e, device),
            value: TwoLayer::new(state_dim, e, 1, device),
            n,
            embed: e,
        }
    }

    /// `Q_tot` `[B]` of per-UAV values `q` `[B, N]` in global states `state` `[B, S]`.
    pub fn forward(&self, q: Tensor<2>, state: Tensor<2>) -> Tensor<1> {
        let [b, _] = q.dims();
        let (n, e) = (self.n, self.embed);
        let w1 = self.hyper_w1.forward(state.clone()).abs().reshape([b, n, e]);
        let b1 = self.hyper_b1.forward(state.clone()).reshape([b, 1, e]);
        let z = q.reshape([b, 1, n]).matmul(w1) + b1; // [B, 1, E]
        let hidden = elu(z);
        let w2 = self.hyper_w2.forward(state.clone()).abs().reshape([b, e, 1]);
        let v = self.value.forward(state).reshape([b, 1, 1]);
        (hidden.matmul(w2) + v).reshape([b])
    }

    /// Every parameter's id with its gradient read out of `grads` (weights `[in, out]`, biases
    /// `[out]`), for the mixer's norm clipping.
    fn take_grads(&self, grads: &mut GradientsParams) -> (Vec<(ParamId, Tensor<2>)>, Vec<(ParamId, Tensor<1>)>) {
        let linears = [
            &self.hyper_w1.first,
            &self.hyper_w1.second,
            &self.hyper_b1,
            &self.hyper_w2.first,
            &self.hyper_w2.second,
            &self.value.first,
            &self.value.second,
        ];
        let weights = linears.iter().filter_map(|l| grads.remove::<2>(l.weight.id).map(|g| (l.weight.id, g))).collect();
        let biases = linears
            .iter()
            .filter_map(|l| l.bias.as_ref())
            .filter_map(|b: &Param<Tensor<1>>| grads.remove::<1>(b.id).map(|g| (b.id, g)))
            .collect();
        (weights, biases)
    }
}

/// `elu(x) = x` for `x > 0`, `e^x - 1` otherwise (alpha 1, as torch's default).
fn elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.clone().clamp_min(0.0) + (x.clamp_max(0.0).exp() - 1.0)
}

/// QMIX's mixing part of a VDN learner: the mixer, its soft target, its optimizer and the
/// global state it reads.
pub struct Mixing {
    /// The global state of the hypernetworks.
    pub view: StateView,
    /// The mixer (on the autodiff device).
    pub mixer: Mixer,
    /// Its soft target (no autodiff).
    pub target: Mixer,
    opt: ModuleOptimizer,
    lr: f64,
}

impl Mixing {
    /// A fresh mixer for the scenario of `view`, learning at `cfg.lr` (which must be positive).
    pub fn new(cfg: &QmixConfig, view: StateView, device: &Device) -> Self {
        let mixer = Mixer::new(cfg, view.n, view.shared_dim(), &device.clone().autodiff());
        Self { view, target: mixer.valid(), mixer, opt: adam(), lr: cfg.lr }
    }

    /// One optimizer step of the mixer at its learning rate along the gradients `grads` (the
    /// loss's backward), its joint gradient norm clipped to `clip` when given, then its soft
    /// target update by `tau`.
    pub fn step(&mut self, grads: &mut burn::tensor::Gradients, clip: Option<f32>, tau: f32) {
        let mut params = GradientsParams::from_module(grads, &self.mixer);
        if let Some(max_norm) = clip {
            let (weights, biases) = self.mixer.take_grads(&mut params);
            let squares = weights
                .iter()
                .map(|(_, g)| g.clone().powi_scalar(2).sum())
                .chain(biases.iter().map(|(_, g)| g.clone().powi_scalar(2).sum()))
                .reduce(|a, b| a + b);
            if let Some(squares) = squares {
                let scale = (squares.sqrt() + 1e-6).recip().mul_scalar(max_norm).clamp_max(1.0);
                for (id, g) in weights {
                    params.register(id, g * scale.clone().reshape([1, 1]));
                }
                for (id, g) in biases {
                    params.register(id, g * scale.clone());
                }
            }
        }
        descend_along(&mut self.opt, self.lr, &mut self.mixer, params);
        let online = self.mixer.valid();
        self.target = soft_mixer(std::mem::replace(&mut self.target, online.clone()), &online, tau);
    }

    /// Writes the mixer, its target and its optimizer into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        save_part(dir, "mixer", |p| self.mixer.valid().save_file(p))?;
        save_part(dir, "target_mixer", |p| self.target.clone().save_file(p))?;
        save_part(dir, "mixer_opt", |p| self.opt.save(p))
    }

    /// The mixer of `dir` (with its target and optimizer unless `policy_only`: acting needs none
    /// of them, and the mixer only with them).
    pub fn load(self, dir: &Path, policy_only: bool) -> Result<Self> {
        if policy_only {
            return Ok(self);
        }
        let mut m = self;
        m.mixer = load_module(dir, "mixer", m.mixer)?;
        m.target = load_module(dir, "target_mixer", m.target)?;
        m.opt = load_optimizer(dir, "mixer_opt", m.opt)?;
        Ok(m)
    }
}

/// `target` moved toward `online` by `tau` (every weight and bias), keeping the target's ids.
fn soft_mixer(target: Mixer, online: &Mixer, tau: f32) -> Mixer {
    fn mix<const D: usize>(t: Tensor<D>, o: Tensor<D>, tau: f32) -> Tensor<D> {
        t * (1.0 - tau) + o * tau
    }
    let soft = |t: Linear, o: &Linear| Linear {
        weight: t.weight.map(|w| mix(w, o.weight.val(), tau)),
        bias: t.bias.zip(o.bias.as_ref()).map(|(b, ob)| b.map(|b| mix(b, ob.val(), tau))),
    };
    let two =
        |t: TwoLayer, o: &TwoLayer| TwoLayer { first: soft(t.first, &o.first), second: soft(t.second, &o.second) };
    Mixer {
        hyper_w1: two(target.hyper_w1, &online.hyper_w1),
        hyper_b1: soft(target.hyper_b1, &online.hyper_b1),
        hyper_w2: two(target.hyper_w2, &online.hyper_w2),
        value: two(target.value, &online.value),
        n: target.n,
        embed: target.embed,
    }
}
