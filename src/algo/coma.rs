//! COMA (Foerster et al. 2018), the paper's Table 3 baseline: on-policy actor-critic with one
//! centralized critic shared by the UAVs (told apart by a one-hot UAV id) that sees the global
//! state and the other UAVs' actions and outputs a value per own action, and the counterfactual
//! baseline.
//!
//! Each update uses the last `rollout_steps` lockstep steps of all E environments, collected by
//! the current policies (no replay):
//! - policy: `pi_i = (1 - eps) softmax(logits_i) + eps / 5`, with the exploration floor `eps`
//!   annealed over the training (pymarl's COMA; `eps = 0` is the plain softmax of EPyMARL);
//! - reward: the team reward (the sum of the UAVs' rewards, EPyMARL's `common_reward`) or each
//!   UAV's own, standardised with running statistics when asked;
//! - critic target: the TD(lambda) return `G_t = r_t + gamma (1 - term_t) [(1 - lambda c_t) V_{t+1}
//!   + lambda c_t G_{t+1}]` with `V_{t+1} = sum_a pi_i(a|o'_i) Q'(X', a'_-i, a, i)` (`a'_-i` drawn
//!   from the current policies, `Q'` the target critic: soft-updated once per rollout, or a hard
//!   copy of the critic every `target_update_interval` critic steps as the references), `c_t = 0`
//!   where an episode ended (the environment reset) and at the rollout's end
//!   ([`td_lambda_targets`]);
//! - critic fit: one gradient step per lockstep step, the latest first (pymarl), or one on the
//!   whole rollout (EPyMARL), `critic_passes` sweeps;
//! - advantage: `A_i = Q(X, a_-i, a_i, i) - sum_a pi_i(a|o_i) Q(X, a_-i, a, i)` with the values
//!   each step saw before its critic update, optionally scaled per UAV by its root mean square;
//! - actor loss: `-log(pi_i(a_i|o_i) + 1e-10) A_i - c H(pi_i)`, with an entropy bonus c, each
//!   UAV's terms averaged over the rollout's rows, or with `mask_inactive` over the rows where
//!   it still works (alive and without a task: the actions of the others change nothing), and
//!   summed over the UAVs.

use std::path::Path;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::critic_state::StateView;
use super::nets::{
    StackedMlp, descend_clipped, load_module, load_optimizer, others_index, policy_actions, sample, save_part,
    soft_update_toward, state_and_others,
};
use super::stabilize::{RewardScaling, Stabilizers};
use super::{Algorithm, Learner, PolicyNet, UpdateStats};
use crate::algo::kernels::cpu_optim::adam;
use crate::env::{NUM_ACTIONS, OBS_WORKING};
use crate::replay::Batch;
use crate::rng::{Purpose, SeedStreams};

/// How the critic fits each rollout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CriticFit {
    /// One gradient step per lockstep step of the rollout, the latest first (the original
    /// COMA code, pymarl's `coma_learner`).
    PerStep,
    /// One gradient step on the whole rollout (EPyMARL's `coma_learner`).
    Rollout,
}

/// COMA hyper-parameters. The paper gives none for its baselines; the defaults follow the
/// references (the original COMA code in pymarl and EPyMARL's COMA, docs/baselines.md "Algorithms") with
/// Table 2's width and discount, and the choices measured best where they disagree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComaConfig {
    /// Adam learning rate of the actors.
    pub lr_actor: f64,
    /// Adam learning rate of the critic.
    pub lr_critic: f64,
    /// Discount factor.
    pub gamma: f32,
    /// Soft update ratio of the target critic, once per rollout (when
    /// `target_update_interval` is 0).
    pub tau: f32,
    /// Critic gradient steps between hard copies of the critic into the target critic, checked
    /// after each rollout's fit (pymarl and EPyMARL: 200); 0 = the soft update by `tau`.
    pub target_update_interval: u64,
    /// Hidden units per layer (two hidden layers).
    pub hidden: usize,
    /// Weight of the entropy bonus.
    pub entropy_coef: f32,
    /// Lambda of the critic's TD(lambda) targets.
    pub td_lambda: f32,
    /// Lockstep steps per rollout (one actor update per rollout of E x this many transitions).
    pub rollout_steps: usize,
    /// How the critic fits a rollout: `per_step` or `rollout`.
    pub critic_fit: CriticFit,
    /// Sweeps of the critic fit over each rollout.
    pub critic_passes: usize,
    /// Train every UAV on the team reward (the sum of the UAVs' rewards), as EPyMARL's default
    /// `common_reward`; else each UAV on its own reward.
    pub common_reward: bool,
    /// Divide each UAV's advantages by their root mean square over the rollout.
    pub scale_advantage: bool,
    /// Exploration floor at the start: the policy acted on and trained is
    /// `(1 - epsilon) pi + epsilon / 5` (pymarl's COMA; 0 = plain softmax, EPyMARL).
    pub epsilon_start: f32,
    /// Exploration floor after the schedule.
    pub epsilon_end: f32,
    /// Transitions over which the floor falls linearly from start to end.
    pub epsilon_anneal_transitions: u64,
    /// Per-network gradient-norm limit of actors and critic; 0 = off.
    pub grad_clip_norm: f32,
    /// Standardise the rewards with running statistics.
    pub standardise_rewards: RewardScaling,
    /// Average each UAV's policy-gradient and entropy terms over the rows where it still works
    /// (not crashed, no task yet), leaving out the rows whose actions change nothing. The
    /// references have no such flag: on SMAC a dead agent can only take the no-op, which gives
    /// it a zero log-probability and entropy, though its rows still count in their mean.
    pub mask_inactive: bool,
}

impl Default for ComaConfig {
    fn default() -> Self {
        Self {
            lr_actor: 5e-4,
            lr_critic: 5e-4,
            gamma: 0.99,
            tau: 0.01,
            target_update_interval: 200,
            hidden: 128,
            entropy_coef: 0.03,
            td_lambda: 0.8,
            rollout_steps: 8,
            critic_fit: CriticFit::PerStep,
            critic_passes: 4,
            common_reward: false,
            scale_advantage: false,
            epsilon_start: 0.5,
            epsilon_end: 0.01,
            epsilon_anneal_transitions: 100_000,
            grad_clip_norm: 10.0,
            standardise_rewards: RewardScaling::Standardise,
            mask_inactive: true,
        }
    }
}

/// The COMA learner.
pub struct Coma {
    cfg: ComaConfig,
    n: usize,
    /// The critic's global state.
    view: StateView,
    others: Tensor<1, Int>,
    /// `[N, 1, N]` one-hot UAV ids, appended to the critic input.
    ids: Tensor<3>,
    actor: StackedMlp,
    critic: StackedMlp,
    target_critic: StackedMlp,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    /// The rollout so far: each lockstep step and its `done` flags `[E]`.
    rollout: Vec<(Batch, Tensor<1>)>,
    /// The current exploration floor.
    epsilon: f32,
    /// Critic gradient steps so far, and their count at the last hard target copy.
    counters: CriticCounters,
    stabilizers: Stabilizers,
    rng: SeedStreams,
}

/// The critic's step counts that pace the hard target copies (saved with the checkpoint).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
struct CriticCounters {
    /// Critic gradient steps taken.
    steps: u64,
    /// `steps` at the last hard copy into the target critic.
    last_copy: u64,
}

/// File of a COMA checkpoint that holds its [`CriticCounters`].
const COUNTERS_FILE: &str = "critic_counters.json";

/// TD(lambda) critic targets of a rollout, computed backwards from its last step:
/// `G_t = r_t + gamma (1 - term_t) [(1 - lambda c_t) V_{t+1} + lambda c_t G_{t+1}]` with
/// `c_t = 1 - done_t` and `c_{T-1} = 0` (the rollout's cut bootstraps from `V`). `reward` and
/// `next_v` (the value of each step's next state) are `[N, T, E]`; `terminated[t]` and `done[t]`
/// (terminated or truncated: the environment reset after step t) are `[E]`. Returns `[N, T, E]`.
pub fn td_lambda_targets(
    reward: Tensor<3>,
    next_v: Tensor<3>,
    terminated: &[Tensor<1>],
    done: &[Tensor<1>],
    gamma: f32,
    lambda: f32,
) -> Tensor<3> {
    let [n, steps, e] = reward.dims();
    let mut g: Option<Tensor<2>> = None;
    let mut returns = Vec::with_capacity(steps);
    for t in (0..steps).rev() {
        let at = |x: &Tensor<3>| x.clone().narrow(1, t, 1).reshape([n, e]);
        let not_term = (terminated[t].clone().neg() + 1.0).reshape([1, e]);
        let v = at(&next_v);
        let follow = match g {
            Some(next_g) => {
                let cont = (done[t].clone().neg() + 1.0).reshape([1, e]) * lambda;
                v.clone() * (cont.clone().neg() + 1.0) + next_g * cont
            }
            None => v,
        };
        let ret = at(&reward) + follow * not_term * gamma;
        returns.push(ret.clone());
        g = Some(ret);
    }
    returns.reverse();
    Tensor::stack::<3>(returns, 1).reshape([n, steps, e])
}

/// The counterfactual advantage `Q(a_i) - sum_a pi(a) Q(a)` from per-action values `q`
/// `[N, B, 5]`, the policies `probs` `[N, B, 5]` and the taken actions `[N, B, 1]`: `[N, B, 1]`.
pub fn counterfactual_advantage(q: Tensor<3>, probs: Tensor<3>, taken: Tensor<3, Int>) -> Tensor<3> {
    let baseline = (probs * q.clone()).sum_dim(2);
    q.gather(2, taken) - baseline
}

impl Coma {
    /// Fresh networks for the `view.n` UAVs with `view.d` observation values each, the critic
    /// seeing `view`'s global state; the actors are one per UAV or one shared by all UAVs when
    /// `share` (the critic is shared either way, with the UAV id in its input).
    pub fn new(cfg: ComaConfig, view: StateView, share: bool, seed: u64, device: &Device) -> Self {
        let ad = device.clone().autodiff();
        let (n, obs_dim) = (view.n, view.d);
        let critic_in = view.dim() + (n - 1) * NUM_ACTIONS + n;
        let actor = StackedMlp::per_agent(n, n, share, obs_dim, cfg.hidden, NUM_ACTIONS, &ad);
        let critic = StackedMlp::new(1, critic_in, cfg.hidden, NUM_ACTIONS, &ad);
        let eye: Vec<f32> = (0..n * n).map(|k| f32::from(k / n == k % n)).collect();
        Self {
            n,
            view,
            others: others_index(n, device),
            ids: Tensor::from_data(TensorData::new(eye, [n, 1, n]), device),
            target_critic: critic.valid(),
            actor,
            critic,
            actor_opt: adam(),
            critic_opt: adam(),
            rollout: Vec::new(),
            epsilon: cfg.epsilon_start,
            counters: CriticCounters::default(),
            stabilizers: Stabilizers::new(
                cfg.grad_clip_norm,
                cfg.standardise_rewards,
                1,
                if cfg.common_reward { 1 } else { n },
                device,
            ),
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
            m.target_critic = load_module(dir, "target_critic", m.target_critic)?;
            m.actor_opt = load_optimizer(dir, "actor_opt", m.actor_opt)?;
            m.critic_opt = load_optimizer(dir, "critic_opt", m.critic_opt)?;
            m.stabilizers = m.stabilizers.clone().load(dir)?;
            m.counters = load_counters(dir)?;
        }
        Ok(m)
    }

    /// Critic input `[N, B, S_dim + (N - 1) 5 + N]`: the global state of observations `obs`
    /// `[B, N, D]` in episodes of layout rows `layout`, the others' actions, the UAV id.
    fn critic_input(&self, obs: &Tensor<3>, layout: Option<&Tensor<2>>, actions: Tensor<2>) -> Tensor<3> {
        let [b, n, _] = obs.dims();
        let x = state_and_others(self.view.per_uav(obs, layout, 1), actions, &self.others, 1);
        Tensor::cat(vec![x, self.ids.clone().expand([n, b, n])], 2)
    }

    /// The shared critic over the UAV axis: `[N, B, in]` -> `[N, B, 5]`.
    fn values(critic: &StackedMlp, x: Tensor<3>) -> Tensor<3> {
        let [n, b, d] = x.dims();
        critic.forward(x.reshape([1, n * b, d])).reshape([n, b, NUM_ACTIONS])
    }
}

impl Coma {
    /// The exploration floor after `transitions` collected transitions.
    pub fn epsilon_at(cfg: &ComaConfig, transitions: u64) -> f32 {
        let f = (transitions as f64 / cfg.epsilon_anneal_transitions.max(1) as f64).min(1.0) as f32;
        cfg.epsilon_start + (cfg.epsilon_end - cfg.epsilon_start) * f
    }

    /// The policies acted on and trained, `[N, B, 5]` from actor logits: the softmax mixed with
    /// the uniform policy by the exploration floor.
    fn policy(&self, logits: Tensor<3>) -> Tensor<3> {
        let p = softmax(logits, 2);
        if self.epsilon > 0.0 { p * (1.0 - self.epsilon) + self.epsilon / NUM_ACTIONS as f32 } else { p }
    }

    /// Moves the target critic toward the critic after a rollout's fit: a hard copy once
    /// `target_update_interval` critic steps have passed since the last, or the soft update.
    fn update_target(&mut self) {
        let interval = self.cfg.target_update_interval;
        if interval == 0 {
            soft_update_toward(&mut self.target_critic, &self.critic, self.cfg.tau);
        } else if self.counters.steps - self.counters.last_copy >= interval {
            self.target_critic = self.critic.valid();
            self.counters.last_copy = self.counters.steps;
        }
    }

    /// One critic gradient step on rows `x` `[N, B, in]` with taken actions `own` `[N, B, 1]`
    /// and targets `y` `[N, B, 1]`; returns the values `[N, B, 5]` before the step and the loss.
    fn critic_step(&mut self, x: Tensor<3>, own: &Tensor<3, Int>, y: &Tensor<3>) -> (Tensor<3>, Tensor<1>) {
        let q_all = Self::values(&self.critic, x.autodiff());
        let q_before = q_all.clone().without_autodiff();
        let loss = (q_all.gather(2, own.clone().autodiff()) - y.clone().autodiff()).powi_scalar(2).mean();
        let clip = self.stabilizers.clip;
        descend_clipped(&mut self.critic_opt, self.cfg.lr_critic, &mut self.critic, loss.clone(), clip);
        self.counters.steps += 1;
        (q_before, loss.without_autodiff())
    }

    /// Fits the critic to targets `y` on a rollout's inputs `x` `[N, T E, in]` and taken actions
    /// `own` (`critic_passes` sweeps, each one step per lockstep step latest first, or one on the
    /// whole rollout); returns the values `[N, T E, 5]` that each step saw before its update in
    /// the last sweep (the actors' advantages) and that sweep's mean loss.
    fn fit_critic(
        &mut self,
        x: &Tensor<3>,
        own: &Tensor<3, Int>,
        y: &Tensor<3>,
        steps: usize,
    ) -> (Tensor<3>, Tensor<1>) {
        let e = x.dims()[1] / steps;
        let mut last = None;
        for _ in 0..self.cfg.critic_passes.max(1) {
            last = Some(match self.cfg.critic_fit {
                CriticFit::Rollout => self.critic_step(x.clone(), own, y),
                CriticFit::PerStep => {
                    let mut per_step = vec![None; steps];
                    let mut total = None;
                    for t in (0..steps).rev() {
                        let rows = |v: &Tensor<3>| v.clone().narrow(1, t * e, e);
                        let (q, loss) = self.critic_step(rows(x), &own.clone().narrow(1, t * e, e), &rows(y));
                        per_step[t] = Some(q);
                        total = Some(match total {
                            Some(sum) => sum + loss,
                            None => loss,
                        });
                    }
                    let q = Tensor::cat(per_step.into_iter().flatten().collect(), 1);
                    (q, total.expect("a rollout has a step") / steps as f32)
                }
            });
        }
        last.expect("one sweep at least")
    }

    /// One update of critic and actors on a rollout of T lockstep steps (each `[E]` wide).
    fn update_rollout(&mut self, rollout: &[(Batch, Tensor<1>)]) -> UpdateStats {
        let n = self.n;
        let steps = rollout.len();
        let [e, _, _] = rollout[0].0.obs.dims();
        let cat3 = |f: fn(&Batch) -> Tensor<3>| Tensor::cat(rollout.iter().map(|(b, _)| f(b)).collect(), 0);
        let cat2 = |f: fn(&Batch) -> Tensor<2>| Tensor::cat(rollout.iter().map(|(b, _)| f(b)).collect(), 0);
        let (obs, next_obs) = (cat3(|b| b.obs.clone()), cat3(|b| b.next_obs.clone())); // [T E, N, D]
        let (actions, reward) = (cat2(|b| b.actions.clone()), cat2(|b| b.reward.clone())); // [T E, N]
        let layout =
            self.view.needs_layouts().then(|| cat2(|b| b.layout.clone().expect("the steps carry layout rows")));
        // The team reward (EPyMARL's common reward) or each UAV's own, standardised if asked.
        let reward = if self.cfg.common_reward {
            self.stabilizers.reward(reward.sum_dim(1)).expand([steps * e, n])
        } else {
            self.stabilizers.reward(reward)
        };
        // Values of the next states under the current policies, all steps at once.
        let next_p = self.policy(self.actor.valid().forward(next_obs.clone().swap_dims(0, 1)));
        let u = self.rng.uniform([n, steps * e, 1], &next_p.device());
        let next_a = sample(next_p.clone(), u).squeeze_dim::<2>(2).swap_dims(0, 1); // [T E, N]
        let next_q = Self::values(&self.target_critic, self.critic_input(&next_obs, layout.as_ref(), next_a));
        let next_v = (next_p * next_q).sum_dim(2).reshape([n, steps, e]);
        let reward = reward.swap_dims(0, 1).reshape([n, steps, e]);
        let terminated: Vec<Tensor<1>> = rollout.iter().map(|(b, _)| b.terminated.clone()).collect();
        let done: Vec<Tensor<1>> = rollout.iter().map(|(_, d)| d.clone()).collect();
        let (gamma, lambda) = (self.cfg.gamma, self.cfg.td_lambda);
        let y = td_lambda_targets(reward, next_v, &terminated, &done, gamma, lambda).reshape([n, steps * e, 1]);
        let own = actions.clone().swap_dims(0, 1).unsqueeze_dim::<3>(2).int(); // [N, T E, 1]
        let x = self.critic_input(&obs, layout.as_ref(), actions);
        let (q_now, critic_loss) = self.fit_critic(&x, &own, &y, steps);
        // Actors: counterfactual advantages (constants) weight the log-probabilities, each UAV's
        // terms averaged over its rows that count (all, or those where it still works).
        let obs = obs.swap_dims(0, 1); // [N, T E, D]
        let counts = if self.cfg.mask_inactive {
            obs.clone().narrow(2, OBS_WORKING, 1) // [N, T E, 1]
        } else {
            Tensor::ones([n, steps * e, 1], &obs.device())
        };
        let weight = (counts.clone() / counts.clone().sum_dim(1).clamp_min(1.0)).autodiff();
        let p = self.policy(self.actor.forward(obs.autodiff()));
        let logp = (p.clone() + 1e-10).log();
        let adv = counterfactual_advantage(q_now, p.clone().without_autodiff(), own.clone()); // [N, T E, 1]
        let adv =
            if self.cfg.scale_advantage { adv.clone() / (adv.powi_scalar(2).mean_dim(1).sqrt() + 1e-6) } else { adv };
        let entropy = (p * logp.clone()).sum_dim(2).neg(); // [N, T E, 1]
        let per_uav = (entropy.clone() * weight.clone()).sum_dim(1).reshape([n]); // [N]
        let pg = (logp.gather(2, own.autodiff()) * adv.autodiff() * weight).sum().neg();
        let actor_loss = pg - per_uav.sum() * self.cfg.entropy_coef;
        // Reported: the mean entropy over the UAV-steps that count.
        let entropy = (entropy.without_autodiff() * counts.clone()).sum() / counts.sum().clamp_min(1.0);
        let clip = self.stabilizers.clip;
        descend_clipped(&mut self.actor_opt, self.cfg.lr_actor, &mut self.actor, actor_loss.clone(), clip);
        self.update_target();
        let device = critic_loss.device();
        UpdateStats {
            critic_loss,
            actor_loss: Some(actor_loss.without_autodiff()),
            alpha: None,
            entropy: Some(entropy),
            epsilon: Some(Tensor::<1>::full([1], self.epsilon, &device)),
            q_mean: None,
        }
    }
}

impl Learner for Coma {
    fn algorithm(&self) -> Algorithm {
        Algorithm::Coma
    }

    fn act(&self, obs: Tensor<3>, explore: bool) -> Tensor<2, Int> {
        policy_actions(self.policy(self.actor.valid().forward(obs.swap_dims(0, 1))), explore, &self.rng)
    }

    fn policy_net(&self) -> PolicyNet<'_> {
        PolicyNet::Mlp(&self.actor)
    }

    fn on_policy(&self) -> bool {
        true
    }

    fn needs_layouts(&self) -> bool {
        self.view.needs_layouts()
    }

    fn set_progress(&mut self, transitions: u64) {
        self.epsilon = Self::epsilon_at(&self.cfg, transitions);
    }

    /// One step as a rollout of length one.
    fn update(&mut self, batch: &Batch) -> UpdateStats {
        self.update_rollout(&[(batch.clone(), batch.terminated.clone())])
    }

    fn update_on_policy(&mut self, step: &Batch, done: &Tensor<1>) -> Option<UpdateStats> {
        self.rollout.push((step.clone(), done.clone()));
        if self.rollout.len() < self.cfg.rollout_steps.max(1) {
            return None;
        }
        let rollout = std::mem::take(&mut self.rollout);
        Some(self.update_rollout(&rollout))
    }

    fn mid_rollout(&self) -> bool {
        !self.rollout.is_empty()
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
        save_part(dir, "target_critic", |p| self.target_critic.clone().save_file(p))?;
        save_part(dir, "actor_opt", |p| self.actor_opt.save(p))?;
        save_part(dir, "critic_opt", |p| self.critic_opt.save(p))?;
        let path = dir.join(COUNTERS_FILE);
        std::fs::write(&path, serde_json::to_string(&self.counters)?)
            .with_context(|| format!("writing {}", path.display()))?;
        self.stabilizers.save(dir)
    }
}

/// The critic counters of a COMA checkpoint in `dir`; zero for a checkpoint written before they
/// were saved (its target critic was soft-updated); a malformed file is an error naming it.
fn load_counters(dir: &Path) -> Result<CriticCounters> {
    let path = dir.join(COUNTERS_FILE);
    if !path.exists() {
        return Ok(CriticCounters::default());
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("cannot load checkpoint file {}", path.display()))
}
