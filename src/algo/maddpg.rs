//! MADDPG (Lowe et al. 2017) for discrete actions, the paper's main baseline: per-UAV actors
//! whose one-hot actions come from a straight-through Gumbel-softmax, per-UAV centralized critics
//! `Q_i(X, a_1..a_N)` on the global state and the joint action, target networks with soft
//! updates, the shared replay buffer.
//!
//! - target: `y_i = r_i + gamma (1 - term) Q'_i(X', a'_1..a'_N)`, `a'_j` a Gumbel-softmax sample
//!   of target actor j;
//! - critic loss: `(Q_i(X, a) - y_i)^2`;
//! - actor loss: `-Q_i(X, a_1..g_i..a_N) + c mean(logits_i^2)`, with `g_i` UAV i's
//!   straight-through Gumbel-softmax action and the others' actions from the batch (as in the
//!   original MADDPG), c the logit regularizer of the reference implementation.

use std::path::Path;

use anyhow::Result;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::critic_state::StateView;
use super::nets::{
    StackedMlp, descend_clipped, gumbel_softmax_st, load_module, load_optimizer, one_hot, policy_entropy, sample,
    save_part, soft_update_toward,
};
use super::stabilize::{RewardScaling, Stabilizers};
use super::{Algorithm, Learner, PolicyNet, UpdateStats};
use crate::algo::kernels::cpu_optim::adam;
use crate::env::NUM_ACTIONS;
use crate::replay::Batch;
use crate::rng::{Purpose, SeedStreams};

/// MADDPG hyper-parameters. The paper gives none for its baselines; the defaults keep Table 2's
/// discount and width and take the rest from the references (docs/baselines.md "Algorithms"): EPyMARL's
/// learning rate 5e-4, the openai/maddpg target pace (tau 0.01 once per 100 transitions, here
/// tau 0.001 with 6 updates per 64 transitions), Gumbel temperature 1 and logit regularizer
/// 1e-3, and the clipping and reward standardisation measured best of the references' choices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaddpgConfig {
    /// Adam learning rate of actors and critics.
    pub lr: f64,
    /// Discount factor.
    pub gamma: f32,
    /// Soft target update ratio.
    pub tau: f32,
    /// Hidden units per layer (two hidden layers).
    pub hidden: usize,
    /// Temperature of the Gumbel-softmax relaxation.
    pub gumbel_temperature: f32,
    /// Weight of the squared-logit regularizer of the actor loss.
    pub logit_reg: f32,
    /// Per-network gradient-norm limit of actors and critics; 0 = off.
    pub grad_clip_norm: f32,
    /// Standardise each UAV's reward with running statistics.
    pub standardise_rewards: RewardScaling,
}

impl Default for MaddpgConfig {
    fn default() -> Self {
        Self {
            lr: 5e-4,
            gamma: 0.99,
            tau: 0.001,
            hidden: 128,
            gumbel_temperature: 1.0,
            logit_reg: 1e-3,
            grad_clip_norm: 0.5,
            standardise_rewards: RewardScaling::Raw,
        }
    }
}

/// The MADDPG learner.
pub struct Maddpg {
    cfg: MaddpgConfig,
    n: usize,
    /// The critics' global state.
    view: StateView,
    /// `[N, 1, N, 1]` 1 where the joint-action slot is the critic's own UAV.
    own_slot: Tensor<4>,
    actor: StackedMlp,
    critic: StackedMlp,
    target_actor: StackedMlp,
    target_critic: StackedMlp,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    stabilizers: Stabilizers,
    rng: SeedStreams,
}

impl Maddpg {
    /// Fresh networks for the `view.n` UAVs with `view.d` observation values each, the
    /// critics seeing `view`'s global state, one per UAV or shared by all UAVs when `share`.
    pub fn new(cfg: MaddpgConfig, view: StateView, share: bool, seed: u64, device: &Device) -> Self {
        let ad = device.clone().autodiff();
        let (n, obs_dim) = (view.n, view.d);
        let actor = StackedMlp::per_agent(n, n, share, obs_dim, cfg.hidden, NUM_ACTIONS, &ad);
        let critic = StackedMlp::per_agent(n, n, share, view.dim() + n * NUM_ACTIONS, cfg.hidden, 1, &ad);
        let eye: Vec<f32> = (0..n * n).map(|k| f32::from(k / n == k % n)).collect();
        Self {
            n,
            view,
            own_slot: Tensor::from_data(TensorData::new(eye, [n, 1, n, 1]), device),
            target_actor: actor.valid(),
            target_critic: critic.valid(),
            actor,
            critic,
            actor_opt: adam(),
            critic_opt: adam(),
            stabilizers: Stabilizers::new(cfg.grad_clip_norm, cfg.standardise_rewards, 1, n, device),
            rng: SeedStreams::new(&[seed], Purpose::Learner),
            cfg,
        }
    }

    /// Restores into this (fresh) learner what [`Learner::save`] wrote (actors only when
    /// `policy_only`).
    pub fn load(self, dir: &Path, policy_only: bool) -> Result<Self> {
        let mut m = self;
        m.actor = load_module(dir, "actor", m.actor)?;
        if !policy_only {
            m.critic = load_module(dir, "critic", m.critic)?;
            m.target_actor = load_module(dir, "target_actor", m.target_actor)?;
            m.target_critic = load_module(dir, "target_critic", m.target_critic)?;
            m.actor_opt = load_optimizer(dir, "actor_opt", m.actor_opt)?;
            m.critic_opt = load_optimizer(dir, "critic_opt", m.critic_opt)?;
            m.stabilizers = m.stabilizers.clone().load(dir)?;
        }
        Ok(m)
    }

    /// Critic input `[N, B, S_dim + N 5]`: each UAV's global state `[N, B, S_dim]` and each
    /// critic's joint one-hot action `[N, B, N 5]`.
    fn critic_input(state: Tensor<3>, joint: Tensor<3>) -> Tensor<3> {
        Tensor::cat(vec![state, joint], 2)
    }

    /// The same joint action `[B, N, 5]` for every critic: `[N, B, N 5]`.
    fn shared(joint: Tensor<3>) -> Tensor<3> {
        let [b, n, _] = joint.dims();
        joint.reshape([1, b, n * NUM_ACTIONS]).expand([n, b, n * NUM_ACTIONS])
    }
}

impl Learner for Maddpg {
    fn algorithm(&self) -> Algorithm {
        Algorithm::Maddpg
    }

    /// Exploration samples the actor's softmax (the Gumbel-max trick's forward value); greedy
    /// takes its argmax.
    fn needs_layouts(&self) -> bool {
        self.view.needs_layouts()
    }

    fn act(&self, obs: Tensor<3>, explore: bool) -> Tensor<2, Int> {
        let logits = self.actor.valid().forward(obs.swap_dims(0, 1)); // [N, E, 5]
        let a = if explore {
            let u = self.rng.uniform([logits.dims()[0], logits.dims()[1], 1], &logits.device());
            sample(softmax(logits, 2), u)
        } else {
            logits.argmax(2).float()
        };
        a.squeeze_dim::<2>(2).swap_dims(0, 1).int()
    }

    fn policy_net(&self) -> PolicyNet<'_> {
        PolicyNet::Mlp(&self.actor)
    }

    fn update(&mut self, batch: &Batch) -> UpdateStats {
        let (n, t) = (self.n, self.cfg.gumbel_temperature);
        let [b, _, _] = batch.obs.dims();
        // Target: joint action of the target actors.
        let next_logits = self.target_actor.forward(batch.next_obs.clone().swap_dims(0, 1)); // [N, B, 5]
        let u = self.rng.uniform(next_logits.dims(), &next_logits.device());
        let next_joint = gumbel_softmax_st(next_logits, u, t).swap_dims(0, 1); // [B, N, 5]
        let next_x =
            Self::critic_input(self.view.per_uav(&batch.next_obs, batch.layout.as_ref(), 1), Self::shared(next_joint));
        let next_q = self.target_critic.forward(next_x); // [N, B, 1]
        let reward = self.stabilizers.reward(batch.reward.clone()).swap_dims(0, 1).unsqueeze_dim::<3>(2);
        let not_term = (batch.terminated.clone().neg() + 1.0).reshape([1, b, 1]);
        let y = reward + next_q * not_term * self.cfg.gamma;
        // Critics on the stored joint action.
        let joint = one_hot(batch.actions.clone().unsqueeze_dim::<3>(2), NUM_ACTIONS); // [B, N, 5]
        let state = self.view.per_uav(&batch.obs, batch.layout.as_ref(), 1);
        let q = self.critic.forward(Self::critic_input(state.clone(), Self::shared(joint.clone())).autodiff());
        let critic_loss = (q - y.autodiff()).powi_scalar(2).mean_dim(1).sum();
        let clip = self.stabilizers.clip;
        descend_clipped(&mut self.critic_opt, self.cfg.lr, &mut self.critic, critic_loss.clone(), clip);
        // Actors: UAV i's slot of the joint action replaced by its differentiable action.
        let logits = self.actor.forward(batch.obs.clone().swap_dims(0, 1).autodiff()); // [N, B, 5]
        let u = self.rng.uniform(logits.dims(), &logits.device()).autodiff();
        let own = gumbel_softmax_st(logits.clone(), u, t).reshape([n, b, 1, NUM_ACTIONS]);
        let mask = self.own_slot.clone().autodiff();
        let stored = joint.autodiff().reshape([1, b, n, NUM_ACTIONS]);
        let mixed = stored * (mask.clone().neg() + 1.0) + own * mask; // [N(critic), B, N(slot), 5]
        let x = Self::critic_input(state.autodiff(), mixed.reshape([n, b, n * NUM_ACTIONS]));
        let q_pi = self.critic.forward(x); // [N, B, 1]
        let entropy = policy_entropy(logits.clone().without_autodiff());
        let reg = logits.powi_scalar(2).mean_dim(2).mean_dim(1).sum() * self.cfg.logit_reg;
        let actor_loss = q_pi.mean_dim(1).sum().neg() + reg;
        // Only the actors step: the critic's gradients from this loss are dropped.
        descend_clipped(&mut self.actor_opt, self.cfg.lr, &mut self.actor, actor_loss.clone(), clip);
        soft_update_toward(&mut self.target_actor, &self.actor, self.cfg.tau);
        soft_update_toward(&mut self.target_critic, &self.critic, self.cfg.tau);
        UpdateStats {
            critic_loss: critic_loss.without_autodiff(),
            actor_loss: Some(actor_loss.without_autodiff()),
            alpha: None,
            entropy: Some(entropy),
            epsilon: None,
            q_mean: None,
        }
    }

    fn streams(&self) -> &SeedStreams {
        &self.rng
    }

    fn restore(self: Box<Self>, dir: &Path, policy_only: bool) -> Result<Box<dyn Learner>> {
        Ok(Box::new(self.load(dir, policy_only)?))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        save_part(dir, "actor", |p| self.actor.valid().save_file(p))?;
        save_part(dir, "critic", |p| self.critic.valid().save_file(p))?;
        save_part(dir, "target_actor", |p| self.target_actor.clone().save_file(p))?;
        save_part(dir, "target_critic", |p| self.target_critic.clone().save_file(p))?;
        save_part(dir, "actor_opt", |p| self.actor_opt.save(p))?;
        save_part(dir, "critic_opt", |p| self.critic_opt.save(p))?;
        self.stabilizers.save(dir)
    }
}
