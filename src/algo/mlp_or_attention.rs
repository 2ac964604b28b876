//! Actors and critics as one module type of either kind (`masac.actor`, `masac.critic`,
//! `ppo.actor`): the stacked MLPs of the paper, or one entity-attention network that serves
//! every UAV.

use std::path::Path;

use anyhow::Result;
use burn::module::{Module, ModuleDisplay};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use super::attention::{AttentionCritics, ClipGradNorm, EntityAttention, ObsLayout, SoftUpdate};
use super::nets::{StackedMlp, descend_along, descend_clipped_along, load_module, soft_update_toward};

/// Which network the actors (`masac.actor`, `ppo.actor`) or MA-SAC's critics (`masac.critic`)
/// are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NetKind {
    /// Fixed-slot MLPs over the whole input (the paper's).
    #[default]
    Mlp,
    /// One entity-attention network shared by all UAVs, independent of N, M and K.
    Attention,
}

impl NetKind {
    /// The config value (`mlp` or `attention`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Mlp => "mlp",
            Self::Attention => "attention",
        }
    }
}

/// Actors or twin critics as one module: the stacked MLPs, or the attention network
/// `A` that serves every group (UAV) alike.
#[derive(Module, Debug)]
pub enum Nets<A: Module + SoftUpdate + ClipGradNorm> {
    /// Stacked MLPs, one per group (twin k of group i at `k N + i` per seed for the critics) or
    /// shared ([`StackedMlp`]).
    Mlp(StackedMlp),
    /// One attention network (or twin pair) for every group.
    Attention(A),
}

/// Actors: stacked MLPs or one [`EntityAttention`] actor.
pub type Actors = Nets<EntityAttention>;

/// MA-SAC's twin critics: stacked MLPs or the [`AttentionCritics`].
pub type Critics = Nets<AttentionCritics>;

impl<A: Module + ModuleDisplay + SoftUpdate + ClipGradNorm> Nets<A> {
    /// The stacked MLPs (what the host and kernel engines and seed stacking serve).
    ///
    /// # Panics
    /// For the attention networks (the engines serving them are picked at construction).
    pub(crate) fn mlp(&self) -> &StackedMlp {
        match self {
            Self::Mlp(m) => m,
            Self::Attention(_) => unreachable!("the attention networks train with tensor ops, one seed at a time"),
        }
    }

    /// Whether these are stacked MLPs.
    pub(crate) fn is_mlp(&self) -> bool {
        matches!(self, Self::Mlp(_))
    }

    /// The `groups` of stacked MLPs; the attention network, which serves every group, as it is.
    pub(crate) fn narrow(&self, groups: std::ops::Range<usize>) -> Self {
        match self {
            Self::Mlp(m) => Self::Mlp(m.narrow(groups)),
            Self::Attention(a) => Self::Attention(a.clone()),
        }
    }

    /// The parameters' gradients of `loss` (a scalar of the autodiff graph through these
    /// networks).
    pub(crate) fn gradients_of_loss(&self, loss: Tensor<1>) -> GradientsParams {
        GradientsParams::from_grads(loss.backward(), self)
    }

    /// One optimizer step along `grads` (in place), each network's gradient norm clipped to
    /// `clip` first when given: each MLP of the stack on its own, the attention network (or
    /// twin pair) as one.
    pub(crate) fn step(&mut self, opt: &mut ModuleOptimizer, lr: f64, mut grads: GradientsParams, clip: Option<f32>) {
        match self {
            Self::Mlp(m) => descend_clipped_along(opt, lr, m, grads, clip),
            Self::Attention(a) => {
                if let Some(max_norm) = clip {
                    a.clip_grad_norm(&mut grads, max_norm);
                }
                descend_along(opt, lr, a, grads)
            }
        }
    }

    /// These networks with the parameters of the checkpoint file `dir/name.bpk`. Stacked MLPs
    /// also load from a file written before they were wrapped in [`Nets`] (uav-marl before
    /// 2026-12-18, whose keys lack the `Mlp.` prefix: the one reader of that layout, tested by
    /// `tests/masac.rs`), so that older runs resume and evaluate.
    ///
    /// # Errors
    /// If the file is missing, unreadable or holds other networks (the error names it).
    pub fn load(self, dir: &Path, name: &str) -> Result<Self> {
        match self {
            Self::Mlp(m) => load_module(dir, name, Self::Mlp(m.clone()))
                .or_else(|e| load_module(dir, name, m).map(Self::Mlp).map_err(|_| e)),
            attention => load_module(dir, name, attention),
        }
    }

    /// Moves this target toward `online` by `tau` (paper eqs. 16-17), in place.
    pub(crate) fn soft_update_toward(&mut self, online: &Self, tau: f32) {
        match (self, online) {
            (Self::Mlp(t), Self::Mlp(o)) => soft_update_toward(t, o, tau),
            (Self::Attention(t), Self::Attention(o)) => {
                let current = std::mem::replace(t, o.valid());
                *t = current.soft_update(&o.valid(), tau);
            }
            _ => unreachable!("a target has its online network's kind"),
        }
    }
}

impl Actors {
    /// Logits `[G, B, 5]` for the groups' observations `[G, B, D]` of the scenario `layout`.
    pub(crate) fn forward(&self, x: Tensor<3>, layout: ObsLayout) -> Tensor<3> {
        match self {
            Self::Mlp(m) => m.forward(x),
            Self::Attention(a) => a.forward(x, layout),
        }
    }
}
