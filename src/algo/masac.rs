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
use burn::module::{Module, Param};
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Int, Tensor};
use serde::{Deserialize, Serialize};

use super::nets::{
    StackedMlp, descend, load_part, others_index, sample, save_part, soft_update_toward, state_and_others,
};
use super::{Algorithm, Learner, UpdateStats};
use crate::env::NUM_ACTIONS;
use crate::replay::Batch;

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
        }
    }
}

/// Per-UAV log temperatures `[N]`.
#[derive(Module, Debug)]
pub struct Temperature {
    /// `[N]` log alpha.
    pub log_alpha: Param<Tensor<1>>,
}

/// The MA-SAC learner: networks, targets, optimizers.
pub struct Masac {
    cfg: MasacConfig,
    n: usize,
    /// `[N (N - 1)]` the other UAVs of each UAV: `j` for each `i`, `j != i`.
    others: Tensor<1, Int>,
    actor: StackedMlp,
    critic: StackedMlp,
    temperature: Temperature,
    target_actor: StackedMlp,
    target_critic: StackedMlp,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    alpha_opt: ModuleOptimizer,
}

impl Masac {
    /// Fresh networks for `n` UAVs with `obs_dim` observation values each, on `device`
    /// (autodiff is enabled on it for the online networks).
    pub fn new(cfg: MasacConfig, n: usize, obs_dim: usize, device: &Device) -> Self {
        let ad = device.clone().autodiff();
        let critic_in = n * obs_dim + (n - 1) * NUM_ACTIONS;
        let actor = StackedMlp::new(n, obs_dim, cfg.hidden, NUM_ACTIONS, &ad);
        let critic = StackedMlp::new(2 * n, critic_in, cfg.hidden, NUM_ACTIONS, &ad);
        let log_alpha = Tensor::<1>::full([n], cfg.init_alpha.ln(), &ad);
        Self {
            n,
            others: others_index(n, device),
            target_actor: actor.valid(),
            target_critic: critic.valid(),
            actor,
            critic,
            temperature: Temperature { log_alpha: Param::from_tensor(log_alpha) },
            actor_opt: AdamConfig::new().init(),
            critic_opt: AdamConfig::new().init(),
            alpha_opt: AdamConfig::new().init(),
            cfg,
        }
    }

    /// Action probabilities `[N, B, 5]` of the online actors for observations `[B, N, D]`.
    pub fn probs(&self, obs: Tensor<3>) -> Tensor<3> {
        softmax(self.actor.valid().forward(obs.swap_dims(0, 1)), 2)
    }

    /// Actions `[E, N]` for observations `[E, N, D]`: sampled from the policies when
    /// `explore`, else the most probable (greedy, for evaluation).
    pub fn act(&self, obs: Tensor<3>, explore: bool) -> Tensor<2, Int> {
        let p = self.probs(obs); // [N, E, 5]
        let a = if explore { sample(p) } else { p.argmax(2).float() };
        a.squeeze_dim::<2>(2).swap_dims(0, 1).int()
    }

    /// Critic input per UAV `[N, B, N D + (N - 1) 5]`: the global state and the others' one-hot
    /// actions (`actions` `[B, N]`).
    fn critic_input(&self, obs: &Tensor<3>, actions: Tensor<2>) -> Tensor<3> {
        state_and_others(obs, actions, &self.others)
    }

    /// One gradient update of critics, actors and temperature on `batch`, then soft target
    /// updates. Nothing is read back to the host.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let n = self.n;
        let [b, _, _] = batch.obs.dims();
        let alpha = self.temperature.log_alpha.val().exp().without_autodiff().reshape([n, 1, 1]);
        // Target (eq. 15), without autodiff.
        let next_logits = self.target_actor.forward(batch.next_obs.clone().swap_dims(0, 1)); // [N, B, 5]
        let next_p = softmax(next_logits.clone(), 2);
        let next_logp = log_softmax(next_logits, 2);
        let next_a = sample(next_p.clone()).squeeze_dim::<2>(2).swap_dims(0, 1); // [B, N]
        let next_x = self.critic_input(&batch.next_obs, next_a);
        let next_q = self.target_critic.forward(Tensor::cat(vec![next_x.clone(), next_x], 0));
        let next_min = next_q.clone().narrow(0, 0, n).min_pair(next_q.narrow(0, n, n));
        let next_v = (next_p * (next_min - next_logp * alpha.clone())).sum_dim(2); // [N, B, 1]
        let reward = batch.reward.clone().swap_dims(0, 1).unsqueeze_dim::<3>(2);
        let not_term = (batch.terminated.clone().neg() + 1.0).reshape([1, b, 1]);
        let y = reward + next_v * not_term * self.cfg.gamma;
        // Critics (eq. 14): twins stacked as 2N groups, one backward.
        let x = self.critic_input(&batch.obs, batch.actions.clone());
        let x2 = Tensor::cat(vec![x.clone(), x], 0);
        let own = batch.actions.clone().swap_dims(0, 1).unsqueeze_dim::<3>(2); // [N, B, 1]
        let own2 = Tensor::cat(vec![own.clone(), own], 0).int();
        let q_all = self.critic.forward(x2.autodiff()); // [2N, B, 5]
        // The actors use these values (before this step's critic update) as constants: no
        // second critic pass.
        let q_now = q_all.clone().without_autodiff();
        let q = q_all.gather(2, own2.autodiff());
        let critic_loss = (q - Tensor::cat(vec![y.clone(), y], 0)).powi_scalar(2).mean_dim(1).sum();
        descend(&mut self.critic_opt, self.cfg.lr, &mut self.critic, critic_loss.clone());
        // Actors (eq. 13), exact expectation over own actions.
        let q_min = q_now.clone().narrow(0, 0, n).min_pair(q_now.narrow(0, n, n));
        let logits = self.actor.forward(batch.obs.clone().swap_dims(0, 1).autodiff());
        let p = softmax(logits.clone(), 2);
        let logp = log_softmax(logits, 2);
        let actor_loss = (p.clone() * (logp.clone() * alpha.clone() - q_min)).sum_dim(2).mean_dim(1).sum();
        descend(&mut self.actor_opt, self.cfg.lr, &mut self.actor, actor_loss.clone());
        // Temperature toward the target entropy.
        let entropy = (p * logp).sum_dim(2).neg().mean_dim(1).reshape([n]).without_autodiff(); // [N]
        if self.cfg.auto_alpha {
            let target = self.cfg.target_entropy_ratio * (NUM_ACTIONS as f32).ln();
            let alpha_loss = (self.temperature.log_alpha.val() * (entropy.clone() - target)).sum();
            descend(&mut self.alpha_opt, self.cfg.lr, &mut self.temperature, alpha_loss);
        }
        // Soft target updates (eqs. 16-17).
        soft_update_toward(&mut self.target_actor, &self.actor, self.cfg.tau);
        soft_update_toward(&mut self.target_critic, &self.critic, self.cfg.tau);
        UpdateStats {
            critic_loss: critic_loss.without_autodiff(),
            actor_loss: Some(actor_loss.without_autodiff()),
            alpha: Some(alpha.reshape([n]).mean()),
            entropy: Some(entropy.mean()),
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
        Ok(())
    }

    /// Restores the policy (actors) saved by [`Masac::save`], for evaluation; the rest stays
    /// freshly initialized.
    pub fn load_policy(cfg: MasacConfig, n: usize, obs_dim: usize, device: &Device, dir: &Path) -> Result<Self> {
        let mut m = Self::new(cfg, n, obs_dim, device);
        m.actor = load_part(dir, "actor", |p| m.actor.try_load_file(p))?;
        Ok(m)
    }

    /// Restores a learner saved by [`Masac::save`], optimizer states included (to resume
    /// training); a missing or unreadable part is an error that names the file.
    pub fn load(cfg: MasacConfig, n: usize, obs_dim: usize, device: &Device, dir: &Path) -> Result<Self> {
        let m = Self::new(cfg, n, obs_dim, device);
        Ok(Self {
            actor: load_part(dir, "actor", |p| m.actor.try_load_file(p))?,
            critic: load_part(dir, "critic", |p| m.critic.try_load_file(p))?,
            target_actor: load_part(dir, "target_actor", |p| m.target_actor.try_load_file(p))?,
            target_critic: load_part(dir, "target_critic", |p| m.target_critic.try_load_file(p))?,
            temperature: load_part(dir, "temperature", |p| m.temperature.try_load_file(p))?,
            actor_opt: load_part(dir, "actor_opt", |p| m.actor_opt.load(p))?,
            critic_opt: load_part(dir, "critic_opt", |p| m.critic_opt.load(p))?,
            alpha_opt: load_part(dir, "alpha_opt", |p| m.alpha_opt.load(p))?,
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

    fn update(&mut self, batch: &Batch) -> UpdateStats {
        Masac::update(self, batch)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        Masac::save(self, dir)
    }
}
