//! MA-SAC (paper section 4.3, Algorithm 1): discrete soft actor-critic with centralized critics
//! and decentralized actors, every per-UAV network stacked along a leading group axis.
//!
//! Per UAV i: an actor `pi_i(a | o_i)` (softmax over the 5 actions), a target actor, twin critics
//! `Q_i^k(X, a_-i, .)` that see the global state X and the other UAVs' actions and output one value
//! per own action, and their targets. Expectations over UAV i's own action are exact (a sum over
//! the 5 actions, no Gumbel sampling):
//! - target (eq. 15): `y_i = r_i + gamma (1 - term) sum_a pi'_i(a|o'_i) [min_k Q'_i^k(X', a'_-i, a) - alpha_i log pi'_i(a|o'_i)]`,
//!   with `a'_-i` drawn from the other UAVs' target actors;
//! - critics (eq. 14): `(Q_i^k(X, a_-i, a_i) - y_i)^2`;
//! - actor (eq. 13): `sum_a pi_i(a|o_i) [alpha_i log pi_i(a|o_i) - min_k Q_i^k(X, a_-i, a)]`;
//! - temperature: `log alpha_i (H_i - H_target)`, or fixed;
//! - soft target updates with tau (eqs. 16-17).

use std::path::Path;

use anyhow::Result;
use burn::module::{Module, ModuleDisplay, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Int, Tensor};
use serde::{Deserialize, Serialize};

use super::attention::{AttentionCritics, EntityAttention, ObsLayout, SoftUpdate};
use super::critic_state::StateView;
use super::nets::{
    StackedMlp, descend, descend_along, descend_clipped, descend_clipped_along, from_groups, load_module,
    load_optimizer, others_index, per_seed_sum, rows_to_groups, sample, save_part, soft_update_toward,
    state_and_others, to_groups,
};
use super::stabilize::{RewardScaling, Stabilizers};
use super::{Algorithm, Learner, UpdateStats};
use crate::algo::kernels::cpu_masac::{Coefficients, HostBatch, MasacNets, Workspace, masac_grads};
use crate::algo::kernels::cpu_optim::adam;
use crate::algo::kernels::host::{self, HostF32};
use crate::env::NUM_ACTIONS;
use crate::replay::Batch;
use crate::rng::{Purpose, SeedStreams};

/// MA-SAC hyper-parameters (paper Table 2 where it gives them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MasacConfig {
    /// Adam learning rate of actors, critics and temperature (Table 2: 0.001).
    pub lr: f64,
    /// Discount factor (Table 2: 0.99).
    pub gamma: f32,
    /// Soft target update ratio (Table 2: 0.001).
    pub tau: f32,
    /// Hidden units per layer (Table 2: 128).
    pub hidden: usize,
    /// Initial entropy temperature alpha.
    pub init_alpha: f32,
    /// Tune alpha toward `target_entropy_ratio * ln(5)` (else keep `init_alpha`).
    pub auto_alpha: bool,
    /// Target entropy as a fraction of the maximum, ln(5) (the paper gives none).
    pub target_entropy_ratio: f32,
    /// Per-network gradient-norm limit of actors and critics; 0 = off (the paper clips nothing).
    pub grad_clip_norm: f32,
    /// Standardise each UAV's reward with running statistics (off: the paper's raw rewards).
    pub standardise_rewards: RewardScaling,
    /// The actors' network: `mlp` (the paper's, one MLP per UAV or one shared with
    /// `train.share_params`) or `attention` (one entity-attention network for every UAV and
    /// every team size, see [`crate::algo::attention`]; one seed per training).
    pub actor: NetKind,
    /// The twin critics' networks: `mlp` (the paper's, on `train.critic_state`, per UAV or
    /// shared) or `attention` (one entity-attention network per twin for every UAV and every
    /// team size, on every entity of the scene and the other UAVs' actions; one seed per
    /// training).
    pub critic: NetKind,
}

/// Which network MA-SAC's actors (`masac.actor`) or critics (`masac.critic`) are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NetKind {
    /// Fixed-slot MLPs over the whole input (the paper's).
    #[default]
    Mlp,
    /// One entity-attention network shared by all UAVs, independent of N, M and K.
    Attention,
}

/// MA-SAC's actors or twin critics as one module: the stacked MLPs, or the attention network
/// `A` that serves every group (UAV) alike.
#[derive(Module, Debug)]
pub enum Nets<A: Module + SoftUpdate> {
    /// Stacked MLPs, one per group (twin k of group i at `k N + i` per seed for the critics) or
    /// shared ([`StackedMlp`]).
    Mlp(StackedMlp),
    /// One attention network (or twin pair) for every group.
    Attention(A),
}

/// MA-SAC's actors: stacked MLPs or one [`EntityAttention`] actor.
pub type Actors = Nets<EntityAttention>;

/// MA-SAC's twin critics: stacked MLPs or the [`AttentionCritics`].
pub type Critics = Nets<AttentionCritics>;

impl<A: Module + ModuleDisplay + SoftUpdate> Nets<A> {
    /// The stacked MLPs (what the host update and seed stacking serve).
    ///
    /// # Panics
    /// For the attention networks (callers check [`Masac::host_serves`] or the seed count).
    fn mlp(&self) -> &StackedMlp {
        match self {
            Self::Mlp(m) => m,
            Self::Attention(_) => unreachable!("the attention networks train with tensor ops, one seed at a time"),
        }
    }

    /// [`Nets::mlp`], mutably.
    fn mlp_mut(&mut self) -> &mut StackedMlp {
        match self {
            Self::Mlp(m) => m,
            Self::Attention(_) => unreachable!("the attention networks train with tensor ops, one seed at a time"),
        }
    }

    /// Groups `start .. start + len` of stacked MLPs; the attention network, which serves every
    /// group, as it is.
    fn narrow(&self, start: usize, len: usize) -> Self {
        match self {
            Self::Mlp(m) => Self::Mlp(m.narrow(start, len)),
            Self::Attention(a) => Self::Attention(a.clone()),
        }
    }

    /// One optimizer step down the gradient of `loss` (in place); the MLPs' norms clipped to
    /// `clip` when given (the attention networks are not clipped).
    fn descend(&mut self, opt: &mut ModuleOptimizer, lr: f64, loss: Tensor<1>, clip: Option<f32>) {
        match self {
            Self::Mlp(m) => descend_clipped(opt, lr, m, loss, clip),
            Self::Attention(a) => descend(opt, lr, a, loss),
        }
    }

    /// These networks with the parameters of the checkpoint file `dir/name.bpk`. Stacked MLPs
    /// also load from a file written before they were wrapped in [`Nets`] (uav-marl before
    /// 2026-12-18, whose keys lack the `Mlp.` prefix), so that older runs resume and evaluate.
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
    fn soft_update_toward(&mut self, online: &Self, tau: f32) {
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
    fn forward(&self, x: Tensor<3>, layout: ObsLayout) -> Tensor<3> {
        match self {
            Self::Mlp(m) => m.forward(x),
            Self::Attention(a) => a.forward(x, layout),
        }
    }

    /// Whether the host update serves these actors and `batch` (stacked MLPs on a CPU backend).
    fn host_serves(&self, batch: &Batch) -> bool {
        matches!(self, Self::Mlp(m) if m.host_serves(batch))
    }
}

impl Default for MasacConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            gamma: 0.99,
            tau: 0.001,
            hidden: 128,
            init_alpha: 0.2,
            auto_alpha: true,
            target_entropy_ratio: 0.3,
            grad_clip_norm: 0.0,
            standardise_rewards: RewardScaling::Raw,
            actor: NetKind::Mlp,
            critic: NetKind::Mlp,
        }
    }
}

/// Per-UAV log temperatures `[N]`.
#[derive(Module, Debug)]
pub struct Temperature {
    /// `[N]` log alpha.
    pub log_alpha: Param<Tensor<1>>,
}

/// The MA-SAC learner: networks, targets, optimizers; for S seeds trained as one batch, every
/// network of every seed in one stack (groups seed-major: seed s, UAV i at `s N + i`; twin
/// critics at `s 2N + k N + i`).
pub struct Masac {
    cfg: MasacConfig,
    n: usize,
    /// The critics' global state.
    view: StateView,
    /// Where the entity sets lie in an observation (the attention actor's input).
    layout: ObsLayout,
    /// `[N (N - 1)]` the other UAVs of each UAV: `j` for each `i`, `j != i`.
    others: Tensor<1, Int>,
    actor: Actors,
    critic: Critics,
    temperature: Temperature,
    target_actor: Actors,
    target_critic: Critics,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    alpha_opt: ModuleOptimizer,
    stabilizers: Stabilizers,
    rng: SeedStreams,
    /// Working memory of the host update (CPU backends).
    workspace: Workspace,
    /// Device updates since the learner was built (the autodiff graph is swept every
    /// [`SWEEP_EVERY`]).
    device_updates: u64,
}

/// Device updates between two sweeps of the autodiff graph ([`host::sweep_autodiff_graph`]): a
/// sweep is about ten launches, and each update leaves about 32 KB behind until one (2 MB at
/// most).
const SWEEP_EVERY: u64 = 64;

impl Masac {
    /// Fresh networks for the `view.n` UAVs with `view.d` observation values each, their
    /// critics seeing `view`'s global state, one per UAV or shared by all UAVs when `share`, on
    /// `device` (autodiff is enabled on it for the online networks), sampling from `seed`'s
    /// stream.
    pub fn new(cfg: MasacConfig, view: StateView, share: bool, seed: u64, device: &Device) -> Self {
        let ad = device.clone().autodiff();
        let (n, obs_dim) = (view.n, view.d);
        let critic_in = view.dim() + (n - 1) * NUM_ACTIONS;
        let layout = view.obs_layout();
        let actor = match cfg.actor {
            NetKind::Mlp => Actors::Mlp(StackedMlp::per_agent(n, n, share, obs_dim, cfg.hidden, NUM_ACTIONS, &ad)),
            NetKind::Attention => {
                assert_eq!(layout.dim(), obs_dim, "the attention actor needs the scenario's entity counts");
                Actors::Attention(EntityAttention::actor(cfg.hidden, &ad))
            }
        };
        let critic = match cfg.critic {
            NetKind::Mlp => {
                Critics::Mlp(StackedMlp::per_agent(2 * n, n, share, critic_in, cfg.hidden, NUM_ACTIONS, &ad))
            }
            NetKind::Attention => Critics::Attention(AttentionCritics::new(cfg.hidden, &ad)),
        };
        let log_alpha = Tensor::<1>::full([n], cfg.init_alpha.ln(), &ad);
        Self {
            n,
            view,
            layout,
            others: others_index(n, device),
            target_actor: actor.valid(),
            target_critic: critic.valid(),
            actor,
            critic,
            temperature: Temperature { log_alpha: Param::from_tensor(log_alpha) },
            actor_opt: adam(),
            critic_opt: adam(),
            alpha_opt: adam(),
            stabilizers: Stabilizers::new(cfg.grad_clip_norm, cfg.standardise_rewards, 1, n, device),
            rng: SeedStreams::new(&[seed], Purpose::Learner),
            workspace: Workspace::default(),
            device_updates: 0,
            cfg,
        }
    }

    /// One learner for the seeds of `parts` (fresh single-seed learners of one config), which
    /// trains each seed exactly as its part would alone.
    pub fn stack(parts: Vec<Masac>) -> Self {
        let seeds: Vec<u64> = parts.iter().flat_map(|p| p.rng.seeds().to_vec()).collect();
        let cat = |f: fn(&Masac) -> &Critics| {
            Critics::Mlp(StackedMlp::cat(&parts.iter().map(|p| f(p).mlp().clone()).collect::<Vec<_>>()))
        };
        let cat_actors = |f: fn(&Masac) -> &Actors| {
            Actors::Mlp(StackedMlp::cat(&parts.iter().map(|p| f(p).mlp().clone()).collect::<Vec<_>>()))
        };
        let log_alpha = Tensor::cat(parts.iter().map(|p| p.temperature.log_alpha.val()).collect(), 0);
        let first = &parts[0];
        Self {
            cfg: first.cfg.clone(),
            n: first.n,
            view: first.view,
            layout: first.layout,
            others: first.others.clone(),
            actor: cat_actors(|p| &p.actor),
            critic: cat(|p| &p.critic),
            temperature: Temperature { log_alpha: Param::from_tensor(log_alpha.detach()) },
            target_actor: cat_actors(|p| &p.target_actor),
            target_critic: cat(|p| &p.target_critic),
            actor_opt: adam(),
            critic_opt: adam(),
            alpha_opt: adam(),
            stabilizers: Stabilizers::cat(&parts.iter().map(|p| &p.stabilizers).collect::<Vec<_>>()),
            rng: SeedStreams::new(&seeds, Purpose::Learner),
            workspace: Workspace::default(),
            device_updates: 0,
        }
    }

    /// Seed number `s` of the batch as a single-seed learner (networks, targets and
    /// temperature; fresh optimizer states).
    pub fn seed_slice(&self, s: usize) -> Self {
        let n = self.n;
        let log_alpha = self.temperature.log_alpha.val().narrow(0, s * n, n).detach();
        Self {
            cfg: self.cfg.clone(),
            n,
            view: self.view,
            layout: self.layout,
            others: self.others.clone(),
            actor: self.actor.narrow(s * n, n),
            critic: self.critic.narrow(2 * s * n, 2 * n),
            temperature: Temperature { log_alpha: Param::from_tensor(log_alpha) },
            target_actor: self.target_actor.narrow(s * n, n),
            target_critic: self.target_critic.narrow(2 * s * n, 2 * n),
            actor_opt: adam(),
            critic_opt: adam(),
            alpha_opt: adam(),
            stabilizers: self.stabilizers.narrow(s, 1),
            rng: SeedStreams::new(&self.rng.seeds()[s..=s], Purpose::Learner),
            workspace: Workspace::default(),
            device_updates: 0,
        }
    }

    /// Number of seeds S in the batch.
    fn seeds(&self) -> usize {
        self.rng.len()
    }

    /// Action probabilities `[S N, B, 5]` of the online actors for observations `[S B, N, D]`.
    pub fn probs(&self, obs: Tensor<3>) -> Tensor<3> {
        softmax(self.actor.valid().forward(to_groups(obs, self.seeds()), self.layout), 2)
    }

    /// Actions `[S E, N]` for observations `[S E, N, D]`: sampled from the policies when
    /// `explore`, else the most probable (greedy, for evaluation).
    pub fn act(&self, obs: Tensor<3>, explore: bool) -> Tensor<2, Int> {
        let p = self.probs(obs); // [S N, E, 5]
        let [g, e, _] = p.dims();
        let a = if explore { sample(p.clone(), self.rng.uniform([g, e, 1], &p.device())) } else { p.argmax(2).float() };
        from_groups(a, self.seeds()).squeeze_dim::<2>(2).int()
    }

    /// The two twins of per-(seed, UAV) values `[S N, B, K]`, stacked as the critic's groups
    /// `[S 2N, B, K]`.
    fn twins(&self, x: Tensor<3>) -> Tensor<3> {
        let [g, b, k] = x.dims();
        let x = x.reshape([self.seeds(), 1, g / self.seeds(), b, k]);
        Tensor::cat(vec![x.clone(), x], 1).reshape([2 * g, b, k])
    }

    /// The smaller twin `[S N, B, K]` of critic outputs `[S 2N, B, K]`.
    fn min_twin(&self, q: Tensor<3>) -> Tensor<3> {
        let [g2, b, k] = q.dims();
        let q = q.reshape([self.seeds(), 2, self.n, b, k]);
        q.clone().narrow(1, 0, 1).min_pair(q.narrow(1, 1, 1)).reshape([g2 / 2, b, k])
    }

    /// One gradient update of critics, actors and temperature on `batch` (`B` rows per seed,
    /// seed-major), then soft target updates: on the CPU backends with the host passes
    /// ([`Masac::update_on_host`]), elsewhere as tensor ops ([`Masac::update_tensor_ops`]).
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        if self.host_serves(batch) {
            self.update_on_host(batch)
        } else if self.device_serves(batch) {
            self.device_update(batch, false)
        } else {
            self.update_tensor_ops(batch)
        }
    }

    /// [`Masac::update`] with the forward and backward passes on the host (CPU backends):
    /// [`crate::algo::kernels::cpu_masac`] computes the gradients of the losses that
    /// [`Masac::update_tensor_ops`] differentiates, every network a job on the cores; the
    /// optimizer steps and soft updates are the same.
    ///
    /// # Panics
    /// On a GPU device, or for values that are not f32.
    pub fn update_on_host(&mut self, batch: &Batch) -> UpdateStats {
        self.host_update(batch, false)
    }

    /// [`Masac::update_on_host`], or with `imitate` [`Masac::imitate`]'s losses (the batch's
    /// expert actions as the actors' cross-entropy labels, the temperature held).
    fn host_update(&mut self, batch: &Batch, imitate: bool) -> UpdateStats {
        let (n, s) = (self.n, self.seeds());
        let device = self.others.device();
        assert!(self.host_serves(batch), "the host update runs on f32 tensors of the CPU backends");
        let b = batch.obs.dims()[0] / s;
        let alpha: Vec<f32> =
            HostF32::of(self.temperature.log_alpha.val()).as_slice().iter().map(|v| v.exp()).collect();
        let uniform = self.rng.uniform_vec(n * b);
        let grads = {
            let obs = HostF32::of(to_groups(batch.obs.clone(), s));
            let next_obs = HostF32::of(to_groups(batch.next_obs.clone(), s));
            let state = HostF32::of(self.view.per_uav(&batch.obs, batch.layout.as_ref(), s));
            let next_state = HostF32::of(self.view.per_uav(&batch.next_obs, batch.layout.as_ref(), s));
            let actions = HostF32::of(batch.actions.clone());
            let reward = HostF32::of(self.stabilizers.reward(batch.reward.clone()));
            let terminated = HostF32::of(batch.terminated.clone());
            let expert = imitate
                .then(|| HostF32::of(batch.expert.clone().expect("an imitation batch carries the expert's actions")));
            let host_batch = HostBatch {
                seeds: s,
                n,
                rows: b,
                obs: obs.as_slice(),
                next_obs: next_obs.as_slice(),
                state: state.as_slice(),
                next_state: next_state.as_slice(),
                actions: actions.as_slice(),
                reward: reward.as_slice(),
                terminated: terminated.as_slice(),
                uniform: &uniform,
                expert: expert.as_ref().map(HostF32::as_slice),
            };
            // The parameters' host views end with this block, before the optimizers take them.
            let [actor, target_actor, critic, target_critic] =
                [self.actor.mlp(), self.target_actor.mlp(), self.critic.mlp(), self.target_critic.mlp()]
                    .map(StackedMlp::host);
            let nets = MasacNets {
                actor: actor.params(),
                target_actor: target_actor.params(),
                critic: critic.params(),
                target_critic: target_critic.params(),
            };
            let k = Coefficients { alpha: &alpha, gamma: self.cfg.gamma };
            masac_grads(&nets, &host_batch, k, &mut self.workspace)
        };
        let (lr, clip, tau) = (self.cfg.lr, self.stabilizers.clip, self.cfg.tau);
        let critic_grads = self.critic.mlp().gradients(grads.critic, &device);
        let actor_grads = self.actor.mlp().gradients(grads.actor, &device);
        // The critics' step and soft update beside the actors' and the temperature's: they share
        // nothing, so the numbers are those of one after the other.
        let (critic, critic_opt, target_critic) =
            (self.critic.mlp_mut(), &mut self.critic_opt, self.target_critic.mlp_mut());
        let critic_side = move || {
            descend_clipped_along(critic_opt, lr, critic, critic_grads, clip);
            soft_update_toward(target_critic, critic, tau);
        };
        let (actor, actor_opt, target_actor) = (self.actor.mlp_mut(), &mut self.actor_opt, self.target_actor.mlp_mut());
        let (temperature, alpha_opt, cfg) = (&mut self.temperature, &mut self.alpha_opt, &self.cfg);
        let (entropy, on) = (&grads.entropy, &device);
        let actor_side = move || {
            descend_clipped_along(actor_opt, lr, actor, actor_grads, clip);
            if cfg.auto_alpha && !imitate {
                // d/d log alpha of `sum_i log alpha_i (H_i - H_target)`.
                let target = cfg.target_entropy_ratio * (NUM_ACTIONS as f32).ln();
                let slope = entropy.iter().map(|h| h - target).collect();
                let mut alpha_grads = GradientsParams::new();
                alpha_grads.register(temperature.log_alpha.id, host::tensor(slope, [s * n], on));
                descend_along(alpha_opt, lr, temperature, alpha_grads);
            }
            soft_update_toward(target_actor, actor, tau);
        };
        rayon::join(critic_side, actor_side);
        host::sweep_autodiff_graph(&device);
        let per_seed = |v: Vec<f32>, scale: f32| {
            let groups = v.len() / s;
            let sums = v.chunks_exact(groups).map(|g| g.iter().sum::<f32>() * scale).collect();
            host::tensor(sums, [s], &device)
        };
        UpdateStats {
            critic_loss: per_seed(grads.critic_losses, 1.0),
            actor_loss: Some(per_seed(grads.actor_losses, 1.0)),
            alpha: Some(per_seed(alpha, 1.0 / n as f32)),
            entropy: Some(per_seed(grads.entropy, 1.0 / n as f32)),
            epsilon: None,
            q_mean: None,
        }
    }

    /// Whether the fused device update serves these networks and `batch`: stacked MLP actors
    /// and critics that see the concatenated observations, on a wgpu device (without burn's
    /// fusion, whose streams the kernels do not join), f32 values.
    fn device_serves(&self, batch: &Batch) -> bool {
        #[cfg(all(feature = "wgpu", not(feature = "fusion")))]
        return crate::backend::is_gpu(&batch.obs.device())
            && batch.obs.dtype() == burn::tensor::DType::F32
            && matches!((&self.actor, &self.critic), (Actors::Mlp(_), Critics::Mlp(_)))
            && self.view.kind == super::critic_state::CriticState::Observations;
        #[cfg(not(all(feature = "wgpu", not(feature = "fusion"))))]
        {
            let _ = batch;
            false
        }
    }

    /// [`Masac::update`] (or with `imitate` [`Masac::imitate`]) with the forward and backward
    /// passes as CubeCL kernels on the device ([`crate::algo::kernels::wgpu_masac`]), the
    /// optimizer steps and soft updates fused per parameter tensor: a few dozen launches in
    /// all, nothing read back.
    ///
    /// # Panics
    /// Where the fused update does not serve these networks or `batch` (MLP actors and critics
    /// on the concatenated observations, f32 values on wgpu).
    #[cfg(all(feature = "wgpu", not(feature = "fusion")))]
    pub fn device_update(&mut self, batch: &Batch, imitate: bool) -> UpdateStats {
        use crate::algo::kernels::wgpu_masac::{DeviceBatch, DeviceNets, masac_device_grads};
        assert!(self.device_serves(batch), "the device update runs stacked MLPs on wgpu");
        let (n, s) = (self.n, self.seeds());
        let device = batch.obs.device();
        let b = batch.obs.dims()[0] / s;
        let device_batch = DeviceBatch {
            seeds: s,
            obs: batch.obs.clone(),
            next_obs: batch.next_obs.clone(),
            actions: batch.actions.clone(),
            reward: self.stabilizers.reward(batch.reward.clone()),
            terminated: batch.terminated.clone(),
            uniform: self.rng.uniform([s * n * b], &device),
            expert: imitate.then(|| batch.expert.clone().expect("an imitation batch carries the expert's actions")),
        };
        let nets = DeviceNets {
            actor: self.actor.mlp(),
            target_actor: self.target_actor.mlp(),
            critic: self.critic.mlp(),
            target_critic: self.target_critic.mlp(),
        };
        let log_alpha = self.temperature.log_alpha.val().without_autodiff();
        let target = self.cfg.target_entropy_ratio * (NUM_ACTIONS as f32).ln();
        let grads = masac_device_grads(nets, &device_batch, &log_alpha, self.cfg.gamma, target);
        let (lr, clip, tau) = (self.cfg.lr, self.stabilizers.clip, self.cfg.tau);
        let critic_grads = self.critic.mlp().gradients_of(grads.critic);
        descend_clipped_along(&mut self.critic_opt, lr, self.critic.mlp_mut(), critic_grads, clip);
        let actor_grads = self.actor.mlp().gradients_of(grads.actor);
        descend_clipped_along(&mut self.actor_opt, lr, self.actor.mlp_mut(), actor_grads, clip);
        if self.cfg.auto_alpha && !imitate {
            let mut alpha_grads = GradientsParams::new();
            alpha_grads.register(self.temperature.log_alpha.id, grads.temperature);
            descend_along(&mut self.alpha_opt, lr, &mut self.temperature, alpha_grads);
        }
        soft_update_toward(self.target_critic.mlp_mut(), self.critic.mlp(), tau);
        soft_update_toward(self.target_actor.mlp_mut(), self.actor.mlp(), tau);
        self.device_updates += 1;
        if self.device_updates.is_multiple_of(SWEEP_EVERY) {
            host::sweep_autodiff_graph(&device);
        }
        let [critic_loss, actor_loss, alpha, entropy] = grads.stats;
        UpdateStats {
            critic_loss,
            actor_loss: Some(actor_loss),
            alpha: Some(alpha),
            entropy: Some(entropy),
            epsilon: None,
            q_mean: None,
        }
    }

    /// [`Masac::device_update`] where no wgpu kernels are built: never called, as
    /// [`Masac::device_serves`] is false.
    #[cfg(not(all(feature = "wgpu", not(feature = "fusion"))))]
    fn device_update(&mut self, _batch: &Batch, _imitate: bool) -> UpdateStats {
        unreachable!("the device update needs the wgpu kernels")
    }

    /// [`Masac::update`] as tensor ops differentiated by burn's autodiff (every backend; the
    /// reference of [`Masac::update_on_host`]). Nothing is read back to the host.
    pub fn update_tensor_ops(&mut self, batch: &Batch) -> UpdateStats {
        let (n, s) = (self.n, self.seeds());
        let clip = self.stabilizers.clip;
        let (critic_losses, q_now, alpha) = self.fit_critics(batch);
        // Actors (eq. 13), exact expectation over own actions.
        let q_min = self.min_twin(q_now);
        let logits = self.actor.forward(to_groups(batch.obs.clone(), s).autodiff(), self.layout);
        let p = softmax(logits.clone(), 2);
        let logp = log_softmax(logits, 2);
        let actor_losses = (p.clone() * (logp.clone() * alpha.clone() - q_min)).sum_dim(2).mean_dim(1); // [S N, 1, 1]
        self.actor.descend(&mut self.actor_opt, self.cfg.lr, actor_losses.clone().sum(), clip);
        // Temperature toward the target entropy.
        let entropy = (p * logp).sum_dim(2).neg().mean_dim(1).reshape([s * n]).without_autodiff(); // [S N]
        if self.cfg.auto_alpha {
            let target = self.cfg.target_entropy_ratio * (NUM_ACTIONS as f32).ln();
            let alpha_loss = (self.temperature.log_alpha.val() * (entropy.clone() - target)).sum();
            descend(&mut self.alpha_opt, self.cfg.lr, &mut self.temperature, alpha_loss);
        }
        self.soft_update_targets();
        self.stats(critic_losses, actor_losses, alpha, entropy)
    }

    /// One update whose actors imitate the expert actions of `batch` ([`Batch::expert`]) by
    /// cross-entropy `-log pi_i(a_expert | o_i)` instead of eq. 13, the critics fitted as in
    /// [`Masac::update`] (their targets follow the imitating actors), the temperature held;
    /// then the soft target updates. Tensor ops on every backend.
    ///
    /// # Panics
    /// If `batch` carries no expert actions.
    pub fn imitate(&mut self, batch: &Batch) -> UpdateStats {
        if self.host_serves(batch) {
            self.host_update(batch, true)
        } else if self.device_serves(batch) {
            self.device_update(batch, true)
        } else {
            self.imitate_tensor_ops(batch)
        }
    }

    /// [`Masac::imitate`] as tensor ops differentiated by burn's autodiff (every backend; the
    /// reference of the host passes' imitation).
    pub fn imitate_tensor_ops(&mut self, batch: &Batch) -> UpdateStats {
        let (n, s) = (self.n, self.seeds());
        let expert = batch.expert.clone().expect("an imitation batch carries the expert's actions");
        let (critic_losses, _, alpha) = self.fit_critics(batch);
        let logits = self.actor.forward(to_groups(batch.obs.clone(), s).autodiff(), self.layout);
        let logp = log_softmax(logits, 2); // [S N, B, 5]
        let labels = to_groups(expert.unsqueeze_dim::<3>(2), s).int().autodiff();
        let actor_losses = logp.clone().gather(2, labels).neg().mean_dim(1); // [S N, 1, 1]
        let clip = self.stabilizers.clip;
        self.actor.descend(&mut self.actor_opt, self.cfg.lr, actor_losses.clone().sum(), clip);
        let entropy = (logp.clone().exp() * logp).sum_dim(2).neg().mean_dim(1).reshape([s * n]).without_autodiff();
        self.soft_update_targets();
        self.stats(critic_losses, actor_losses, alpha, entropy)
    }

    /// The critics' step of [`Masac::update_tensor_ops`] (eqs. 14-15): returns the per-critic
    /// losses `[S 2N, 1, 1]`, the critics' values before the step `[S 2N, B, 5]` (constants for
    /// the actors) and alpha `[S N, 1, 1]`.
    fn fit_critics(&mut self, batch: &Batch) -> (Tensor<3>, Tensor<3>, Tensor<3>) {
        let (n, s) = (self.n, self.seeds());
        let alpha = self.temperature.log_alpha.val().exp().without_autodiff().reshape([s * n, 1, 1]);
        // Target (eq. 15), without autodiff.
        let next_logits = self.target_actor.forward(to_groups(batch.next_obs.clone(), s), self.layout); // [S N, B, 5]
        let [g, b, _] = next_logits.dims();
        let next_p = softmax(next_logits.clone(), 2);
        let next_logp = log_softmax(next_logits, 2);
        let u = self.rng.uniform([g, b, 1], &next_p.device());
        let next_a = from_groups(sample(next_p.clone(), u), s).squeeze_dim::<2>(2); // [S B, N]
        let next_q = self.q_values(&self.target_critic, &batch.next_obs, batch.layout.as_ref(), next_a, false);
        let next_min = self.min_twin(next_q);
        let next_v = (next_p * (next_min - next_logp * alpha.clone())).sum_dim(2); // [S N, B, 1]
        let reward = to_groups(self.stabilizers.reward(batch.reward.clone()).unsqueeze_dim::<3>(2), s);
        let not_term = rows_to_groups(batch.terminated.clone().neg() + 1.0, s, n);
        let y = reward + next_v * not_term * self.cfg.gamma;
        // Critics (eq. 14): twins stacked in the groups, one backward.
        let own = to_groups(batch.actions.clone().unsqueeze_dim::<3>(2), s); // [S N, B, 1]
        let q_all = self.q_values(&self.critic, &batch.obs, batch.layout.as_ref(), batch.actions.clone(), true); // [S 2N, B, 5]
        // The actors use these values (before this step's critic update) as constants: no
        // second critic pass.
        let q_now = q_all.clone().without_autodiff();
        let q = q_all.gather(2, self.twins(own).int().autodiff());
        let critic_losses = (q - self.twins(y).autodiff()).powi_scalar(2).mean_dim(1); // [S 2N, 1, 1]
        let critic_loss = critic_losses.clone().sum();
        let clip = self.stabilizers.clip;
        self.critic.descend(&mut self.critic_opt, self.cfg.lr, critic_loss, clip);
        (critic_losses, q_now, alpha)
    }

    /// Both twins' action values `[S 2N, B, 5]` of `critic` for rows `obs` `[S B, N, D]` in
    /// episodes of layout rows `layout`, the UAVs taking `actions` `[S B, N]` (each UAV's
    /// critic sees the others'); `online`: the inputs join the autodiff graph.
    fn q_values(
        &self,
        critic: &Critics,
        obs: &Tensor<3>,
        layout: Option<&Tensor<2>>,
        actions: Tensor<2>,
        online: bool,
    ) -> Tensor<3> {
        let s = self.seeds();
        match critic {
            Critics::Mlp(net) => {
                let x = self.twins(state_and_others(self.view.per_uav(obs, layout, s), actions, &self.others, s));
                net.forward(if online { x.autodiff() } else { x })
            }
            Critics::Attention(net) => {
                let layout = layout.expect("the attention critics need the episodes' layout rows");
                let sets = self.view.entity_sets(obs, layout, actions, &self.others);
                net.forward(if online { sets.autodiff() } else { sets }, self.n)
            }
        }
    }

    /// Whether the host update serves these networks and `batch` (stacked MLP actors and
    /// critics on a CPU backend).
    fn host_serves(&self, batch: &Batch) -> bool {
        self.actor.host_serves(batch) && matches!(self.critic, Critics::Mlp(_))
    }

    /// Soft target updates (eqs. 16-17).
    fn soft_update_targets(&mut self) {
        self.target_actor.soft_update_toward(&self.actor, self.cfg.tau);
        self.target_critic.soft_update_toward(&self.critic, self.cfg.tau);
    }

    /// The per-seed statistics of a tensor-op update.
    fn stats(
        &self,
        critic_losses: Tensor<3>,
        actor_losses: Tensor<3>,
        alpha: Tensor<3>,
        entropy: Tensor<1>,
    ) -> UpdateStats {
        let (n, s) = (self.n, self.seeds());
        UpdateStats {
            critic_loss: per_seed_sum(critic_losses.without_autodiff(), s),
            actor_loss: Some(per_seed_sum(actor_losses.without_autodiff(), s)),
            alpha: Some(per_seed_sum(alpha, s) / n as f32),
            entropy: Some(per_seed_sum(entropy, s) / n as f32),
            epsilon: None,
            q_mean: None,
        }
    }
}

/// Optimizer files of a checkpoint folder (the modules are named in [`Masac::save`]).
const OPTIMIZERS: [&str; 3] = ["actor_opt", "critic_opt", "alpha_opt"];

impl Masac {
    /// Writes every network, target, temperature and optimizer state into `dir` (burnpack
    /// files `*.bpk`), which must exist.
    pub fn save(&self, dir: &Path) -> Result<()> {
        save_part(dir, "actor", |p| self.actor.valid().save_file(p))?;
        save_part(dir, "critic", |p| self.critic.valid().save_file(p))?;
        save_part(dir, "target_actor", |p| self.target_actor.clone().save_file(p))?;
        save_part(dir, "target_critic", |p| self.target_critic.clone().save_file(p))?;
        save_part(dir, "temperature", |p| self.temperature.valid().save_file(p))?;
        for (name, opt) in OPTIMIZERS.iter().zip([&self.actor_opt, &self.critic_opt, &self.alpha_opt]) {
            save_part(dir, name, |p| opt.save(p))?;
        }
        self.stabilizers.save(dir)
    }

    /// Restores into this (fresh) learner what [`Masac::save`] wrote, optimizer states included
    /// (to resume training), or only the networks that fit any scenario when `policy_only`
    /// (evaluation, or a start from another scenario's attention networks): the actors (the
    /// target actors become their copies) and attention critics with their targets; the rest
    /// stays freshly initialized. A missing or unreadable part is an error that names the file.
    pub fn load(self, dir: &Path, policy_only: bool) -> Result<Self> {
        let mut m = self;
        m.actor = m.actor.load(dir, "actor")?;
        if policy_only {
            m.target_actor = m.actor.valid();
            // The attention critics fit any team too: they come along.
            if matches!(m.critic, Critics::Attention(_)) {
                m.critic = m.critic.load(dir, "critic")?;
                m.target_critic = m.target_critic.load(dir, "target_critic")?;
            }
            return Ok(m);
        }
        Ok(Self {
            critic: m.critic.load(dir, "critic")?,
            target_actor: m.target_actor.load(dir, "target_actor")?,
            target_critic: m.target_critic.load(dir, "target_critic")?,
            temperature: load_module(dir, "temperature", m.temperature)?,
            actor_opt: load_optimizer(dir, "actor_opt", m.actor_opt)?,
            critic_opt: load_optimizer(dir, "critic_opt", m.critic_opt)?,
            alpha_opt: load_optimizer(dir, "alpha_opt", m.alpha_opt)?,
            stabilizers: m.stabilizers.clone().load(dir)?,
            ..m
        })
    }
}

impl Learner for Masac {
    fn algorithm(&self) -> Algorithm {
        Algorithm::Masac
    }

    fn act(&self, obs: Tensor<3>, explore: bool) -> Tensor<2, Int> {
        Masac::act(self, obs, explore)
    }

    fn needs_layouts(&self) -> bool {
        self.view.needs_layouts() || matches!(self.critic, Critics::Attention(_))
    }

    fn update(&mut self, batch: &Batch) -> UpdateStats {
        Masac::update(self, batch)
    }

    fn imitate(&mut self, batch: &Batch) -> Result<UpdateStats> {
        Ok(Masac::imitate(self, batch))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        Masac::save(self, dir)
    }

    fn streams(&self) -> &SeedStreams {
        &self.rng
    }

    fn seed_slice(&self, s: usize) -> Result<Box<dyn Learner>> {
        Ok(Box::new(Masac::seed_slice(self, s)))
    }

    fn restore(self: Box<Self>, dir: &Path, policy_only: bool) -> Result<Box<dyn Learner>> {
        Ok(Box::new(self.load(dir, policy_only)?))
    }
}
