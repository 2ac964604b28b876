//! VDN (Sunehag et al. 2018), the paper's Table 3 baseline: per-UAV Q networks `Q_i(o_i, .)`,
//! the team value `Q_tot = sum_i Q_i(o_i, a_i)`, trained on the team reward (the sum of the UAVs'
//! rewards) with double-Q targets from target networks, epsilon-greedy exploration on a linear
//! schedule, the shared replay buffer.
//!
//! - target: `y = sum_i r_i + gamma (1 - term) sum_i Q'_i(o'_i, argmax_a Q_i(o'_i, a))`;
//! - loss: `(Q_tot - y)^2`, averaged over the batch;
//! - soft target updates with tau.

use std::path::Path;

use anyhow::Result;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Int, Tensor};
use serde::{Deserialize, Serialize};

use super::critic_state::StateView;
use super::nets::{
    StackedMlp, descend_clipped, descend_clipped_along, load_module, load_optimizer, save_part, soft_update_toward,
    to_groups,
};
use super::qmix::{Mixing, QmixConfig};
use super::stabilize::{RewardScaling, Stabilizers};
use super::{Algorithm, Learner, PolicyNet, UpdateStats};
use crate::algo::kernels::cpu_optim::adam;
use crate::algo::kernels::cpu_vdn::{VdnBatch, VdnWorkspace, vdn_grads};
use crate::algo::kernels::host::{self, HostF32};
use crate::env::NUM_ACTIONS;
use crate::replay::Batch;
use crate::rng::{Purpose, SeedStreams};

/// VDN hyper-parameters. The paper gives none for its baselines; the defaults follow
/// EPyMARL's VDN (lr 5e-4, epsilon 1.0 -> 0.05 over 50,000 transitions, gradient clipping at
/// 10, and its replay pace: about 1,000 transitions per update, one update per 32 new
/// transitions, a buffer of 5,000 episodes), with Table 2's width and discount, a soft target
/// update of about the pace of EPyMARL's hard copy every 200 updates, and raw rewards:
/// EPyMARL's standardisation subtracts the reward mean, which makes finishing cost value
/// where the step limit is bootstrapped through (measured in docs/baselines.md, "Reward
/// standardisation: raw, shifted or scaled").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VdnConfig {
    /// Adam learning rate.
    pub lr: f64,
    /// Discount factor.
    pub gamma: f32,
    /// Soft target update ratio.
    pub tau: f32,
    /// Hidden units per layer (two hidden layers).
    pub hidden: usize,
    /// Exploration rate at the start.
    pub epsilon_start: f32,
    /// Exploration rate after the schedule.
    pub epsilon_end: f32,
    /// Transitions over which epsilon falls linearly from start to end.
    pub epsilon_decay_transitions: u64,
    /// Gradient-norm limit of each UAV's Q network; 0 = off.
    pub grad_clip_norm: f32,
    /// How the team reward is rescaled (raw, standardised, or scaled by a running std).
    pub standardise_rewards: RewardScaling,
    /// Transitions per update for VDN; 0 = `train.batch_size`.
    pub batch_size: usize,
    /// Updates per lockstep step for VDN; 0 = `train.updates_per_step`.
    pub updates_per_step: usize,
    /// Replay capacity in transitions for VDN; 0 = `train.buffer_capacity`.
    pub buffer_capacity: usize,
}

impl Default for VdnConfig {
    fn default() -> Self {
        Self {
            lr: 5e-4,
            gamma: 0.99,
            tau: 0.005,
            hidden: 128,
            epsilon_start: 1.0,
            epsilon_end: 0.05,
            epsilon_decay_transitions: 50_000,
            grad_clip_norm: 10.0,
            standardise_rewards: RewardScaling::Raw,
            batch_size: 1024,
            updates_per_step: 2,
            buffer_capacity: 175_000,
        }
    }
}

/// The VDN learner.
pub struct Vdn {
    cfg: VdnConfig,
    q: StackedMlp,
    target_q: StackedMlp,
    opt: ModuleOptimizer,
    epsilon: f32,
    stabilizers: Stabilizers,
    rng: SeedStreams,
    /// Working memory of the host update (CPU backends).
    workspace: VdnWorkspace,
    /// QMIX's mixer in place of the sum ([`super::qmix`]); `None`: VDN.
    mixing: Option<Mixing>,
}

impl Vdn {
    /// Fresh Q networks for `n` UAVs with `obs_dim` observation values each, one per UAV or one
    /// shared by all UAVs when `share`.
    pub fn new(cfg: VdnConfig, n: usize, obs_dim: usize, share: bool, seed: u64, device: &Device) -> Self {
        let ad = device.clone().autodiff();
        let q = StackedMlp::per_agent(n, n, share, obs_dim, cfg.hidden, NUM_ACTIONS, &ad);
        let rng = SeedStreams::new(&[seed], Purpose::Learner);
        let stabilizers = Stabilizers::new(cfg.grad_clip_norm, cfg.standardise_rewards, 1, 1, device);
        let workspace = VdnWorkspace::default();
        let epsilon = cfg.epsilon_start;
        Self { epsilon, target_q: q.valid(), q, opt: adam(), stabilizers, rng, workspace, mixing: None, cfg }
    }

    /// QMIX: fresh Q networks as [`Vdn::new`] for the scenario of `view`, mixed by a fresh
    /// monotonic mixer of `view`'s global state (at `cfg.lr` where `mixer.lr` is 0).
    pub fn qmix(cfg: VdnConfig, mixer: &QmixConfig, view: StateView, share: bool, seed: u64, device: &Device) -> Self {
        let mixer = QmixConfig { lr: if mixer.lr > 0.0 { mixer.lr } else { cfg.lr }, ..mixer.clone() };
        let vdn = Self::new(cfg, view.n, view.d, share, seed, device);
        Self { mixing: Some(Mixing::new(&mixer, view, device)), ..vdn }
    }

    /// Restores into this (fresh) learner what [`Learner::save`] wrote (Q networks only when
    /// `policy_only`).
    pub fn load(self, dir: &Path, policy_only: bool) -> Result<Self> {
        let mut m = self;
        m.q = load_module(dir, "q", m.q)?;
        m.mixing = m.mixing.map(|mixing| mixing.load(dir, policy_only)).transpose()?;
        if !policy_only {
            m.target_q = load_module(dir, "target_q", m.target_q)?;
            m.opt = load_optimizer(dir, "q_opt", m.opt)?;
            m.stabilizers = m.stabilizers.clone().load(dir)?;
        }
        Ok(m)
    }

    /// The exploration rate after `transitions` collected transitions.
    pub fn epsilon_at(cfg: &VdnConfig, transitions: u64) -> f32 {
        let f = (transitions as f64 / cfg.epsilon_decay_transitions.max(1) as f64).min(1.0) as f32;
        cfg.epsilon_start + (cfg.epsilon_end - cfg.epsilon_start) * f
    }
}

/// The TD target `[B]` of the tensor-op updates: the team reward of `batch` (rescaled by
/// `stabilizers` as configured) plus `gamma` times the next states' team value `next_tot` `[B]`
/// where the episode went on.
fn team_target(stabilizers: &mut Stabilizers, batch: &Batch, next_tot: Tensor<1>, gamma: f32) -> Tensor<1> {
    let b = batch.obs.dims()[0];
    let team_reward = stabilizers.reward(batch.reward.clone().sum_dim(1)).reshape([b]);
    let not_term = batch.terminated.clone().neg() + 1.0;
    team_reward + next_tot * not_term * gamma
}

/// `Q_tot = sum_i Q_i(o_i, a_i)` from per-UAV values `q` `[N, B, 5]` and actions `[N, B, 1]`:
/// `[B]`.
pub fn q_total(q: Tensor<3>, actions: Tensor<3, Int>) -> Tensor<1> {
    let [_, b, _] = q.dims();
    q.gather(2, actions).sum_dim(0).reshape([b])
}

impl Learner for Vdn {
    fn algorithm(&self) -> Algorithm {
        if self.mixing.is_some() { Algorithm::Qmix } else { Algorithm::Vdn }
    }

    fn needs_layouts(&self) -> bool {
        self.mixing.as_ref().is_some_and(|m| m.view.needs_layouts())
    }

    fn act(&self, obs: Tensor<3>, explore: bool) -> Tensor<2, Int> {
        let [e, n, _] = obs.dims();
        let greedy = self.q.valid().forward(obs.swap_dims(0, 1)).argmax(2).reshape([n, e]).swap_dims(0, 1).float();
        if !explore {
            return greedy.int();
        }
        let device = greedy.device();
        let random = self.rng.below([e, n], NUM_ACTIONS as u32, &device).float();
        let explore_mask = self.rng.uniform([e, n], &device).lower_elem(self.epsilon);
        greedy.mask_where(explore_mask, random).int()
    }

    fn policy_net(&self) -> PolicyNet<'_> {
        PolicyNet::Mlp(&self.q)
    }

    fn set_progress(&mut self, transitions: u64) {
        self.epsilon = Self::epsilon_at(&self.cfg, transitions);
    }

    fn update(&mut self, batch: &Batch) -> UpdateStats {
        if self.mixing.is_some() {
            self.update_mixed(batch)
        } else if self.q.host_serves(batch) {
            self.update_on_host(batch)
        } else {
            self.update_tensor_ops(batch)
        }
    }

    fn streams(&self) -> &SeedStreams {
        &self.rng
    }

    fn restore(self: Box<Self>, dir: &Path, policy_only: bool) -> Result<Box<dyn Learner>> {
        Ok(Box::new(self.load(dir, policy_only)?))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        save_part(dir, "q", |p| self.q.valid().save_file(p))?;
        save_part(dir, "target_q", |p| self.target_q.clone().save_file(p))?;
        save_part(dir, "q_opt", |p| self.opt.save(p))?;
        if let Some(mixing) = &self.mixing {
            mixing.save(dir)?;
        }
        self.stabilizers.save(dir)
    }
}

impl Vdn {
    /// [`Learner::update`] with the forward and backward passes on the host (CPU backends, f32):
    /// [`crate::algo::kernels::cpu_vdn`] computes the gradient of the loss that
    /// [`Vdn::update_tensor_ops`] differentiates; the optimizer step and soft update are the same.
    ///
    /// # Panics
    /// On a GPU device, or for values that are not f32.
    pub fn update_on_host(&mut self, batch: &Batch) -> UpdateStats {
        assert!(self.q.host_serves(batch), "the host update runs on f32 tensors of the CPU backends");
        let [b, n, _] = batch.obs.dims();
        let device = batch.obs.device();
        let grads = {
            let read = |t: Tensor<3>| HostF32::of(to_groups(t, 1));
            let (obs, next_obs) = (read(batch.obs.clone()), read(batch.next_obs.clone()));
            let actions = HostF32::of(batch.actions.clone());
            let team_reward = HostF32::of(self.stabilizers.reward(batch.reward.clone().sum_dim(1)).reshape([b]));
            let terminated = HostF32::of(batch.terminated.clone());
            let host_batch = VdnBatch {
                n,
                rows: b,
                obs: obs.as_slice(),
                next_obs: next_obs.as_slice(),
                actions: actions.as_slice(),
                team_reward: team_reward.as_slice(),
                terminated: terminated.as_slice(),
            };
            // The parameters' host views end with this block, before the optimizer takes them.
            let (q, target_q) = (self.q.host(), self.target_q.host());
            vdn_grads(&q.params(), &target_q.params(), &host_batch, self.cfg.gamma, &mut self.workspace)
        };
        let q_grads = self.q.gradients(grads.q, &device);
        descend_clipped_along(&mut self.opt, self.cfg.lr, &mut self.q, q_grads, self.stabilizers.clip);
        soft_update_toward(&mut self.target_q, &self.q, self.cfg.tau);
        host::sweep_autodiff_graph(&device);
        UpdateStats {
            critic_loss: host::tensor(vec![grads.loss], [1], &device),
            actor_loss: None,
            alpha: None,
            entropy: None,
            epsilon: Some(Tensor::<1>::full([1], self.epsilon, &device)),
            q_mean: Some(host::tensor(vec![grads.greedy_total], [1], &device)),
        }
    }

    /// [`Learner::update`] as tensor ops differentiated by burn's autodiff (every backend; the
    /// reference of [`Vdn::update_on_host`]).
    pub fn update_tensor_ops(&mut self, batch: &Batch) -> UpdateStats {
        let [b, n, _] = batch.obs.dims();
        let next = batch.next_obs.clone().swap_dims(0, 1); // [N, B, D]
        let best = self.q.valid().forward(next.clone()).argmax(2); // [N, B, 1], double Q
        let next_tot = q_total(self.target_q.forward(next), best);
        let y = team_target(&mut self.stabilizers, batch, next_tot, self.cfg.gamma);
        let own = batch.actions.clone().swap_dims(0, 1).reshape([n, b, 1]).int();
        let q = self.q.forward(batch.obs.clone().swap_dims(0, 1).autodiff());
        let greedy_tot = q.clone().without_autodiff().max_dim(2).sum_dim(0).mean().reshape([1]);
        let loss = (q_total(q, own.autodiff()) - y.autodiff()).powi_scalar(2).mean();
        descend_clipped(&mut self.opt, self.cfg.lr, &mut self.q, loss.clone(), self.stabilizers.clip);
        soft_update_toward(&mut self.target_q, &self.q, self.cfg.tau);
        self.tensor_stats(loss, greedy_tot)
    }
}

impl Vdn {
    /// The statistics of an update by tensor ops: its loss (with autodiff), the mean greedy team
    /// value `[1]` and the exploration rate.
    fn tensor_stats(&self, loss: Tensor<1>, greedy_tot: Tensor<1>) -> UpdateStats {
        let device = loss.device();
        UpdateStats {
            critic_loss: loss.without_autodiff(),
            actor_loss: None,
            alpha: None,
            entropy: None,
            epsilon: Some(Tensor::<1>::full([1], self.epsilon, &device).without_autodiff()),
            q_mean: Some(greedy_tot),
        }
    }

    /// QMIX's update ([`super::qmix`]) as tensor ops differentiated by burn's autodiff: the Q
    /// networks and the mixer fitted to the double-Q target of the target networks and the
    /// target mixer, then both soft-updated.
    ///
    /// # Panics
    /// Without a mixer (VDN).
    pub fn update_mixed(&mut self, batch: &Batch) -> UpdateStats {
        let mixing = self.mixing.as_mut().expect("QMIX has a mixer");
        let [b, n, _] = batch.obs.dims();
        let layout = batch.layout.as_ref();
        let (state, next_state) = (mixing.view.of(&batch.obs, layout), mixing.view.of(&batch.next_obs, layout));
        let next = batch.next_obs.clone().swap_dims(0, 1); // [N, B, D]
        let best = self.q.valid().forward(next.clone()).argmax(2); // [N, B, 1], double Q
        let next_q = self.target_q.forward(next).gather(2, best).reshape([n, b]).swap_dims(0, 1); // [B, N]
        let next_tot = mixing.target.forward(next_q, next_state);
        let y = team_target(&mut self.stabilizers, batch, next_tot, self.cfg.gamma);
        let own = batch.actions.clone().swap_dims(0, 1).reshape([n, b, 1]).int();
        let q = self.q.forward(batch.obs.clone().swap_dims(0, 1).autodiff());
        // The mixed team value of the greedy actions, which the TD target bootstraps on.
        let greedy = q.clone().without_autodiff().max_dim(2).reshape([n, b]).swap_dims(0, 1); // [B, N]
        let greedy_tot = mixing.mixer.valid().forward(greedy, state.clone()).mean().reshape([1]);
        let taken = q.gather(2, own.autodiff()).reshape([n, b]).swap_dims(0, 1); // [B, N]
        let loss = (mixing.mixer.forward(taken, state.autodiff()) - y.autodiff()).powi_scalar(2).mean();
        let mut grads = loss.backward();
        let q_grads = GradientsParams::from_module(&mut grads, &self.q);
        let clip = self.stabilizers.clip;
        mixing.step(&mut grads, clip, self.cfg.tau);
        descend_clipped_along(&mut self.opt, self.cfg.lr, &mut self.q, q_grads, clip);
        soft_update_toward(&mut self.target_q, &self.q, self.cfg.tau);
        self.tensor_stats(loss, greedy_tot)
    }
}
