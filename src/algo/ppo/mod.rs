//! MAPPO and IPPO (Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative
//! Multi-Agent Games"): on-policy PPO over the whole lockstep batch, a rollout of E environments
//! x T steps collected by the current policies, then epochs of minibatches.
//!
//! - actors: softmax policies over the 5 actions, one MLP per UAV or one shared
//!   (`train.share_params`), or one entity-attention network for every UAV (`ppo.actor =
//!   "attention"`, [`super::attention`]); acting for all E environments is one batched forward
//!   pass;
//! - critics: a value per UAV, on the agent-specific centralized state (MAPPO:
//!   `train.critic_state`, see [`super::critic_state`]) or the UAV's own observation (IPPO);
//!   MLPs, or one entity-attention network for every UAV (`ppo.critic = "attention"`: MAPPO's
//!   on every other UAV and obstacle of the scene, sensed or not, IPPO's on the observation);
//! - advantages: GAE(gamma, lambda) per UAV ([`gae`]): a truncation (the step limit, or the
//!   rollout's cut) bootstraps from the value of the observation it reached (`next_obs`, the
//!   final observation before an auto-reset), a termination does not, and a UAV's trajectory
//!   ends where it stops working (crashed, or holding a task: its own rewards end there);
//! - value normalisation (MAPPO's `ValueNorm`, [`ValueNorm`]): the critics predict returns in
//!   units of running statistics of the value targets;
//! - losses: the clipped ratio objective with the advantages standardised per minibatch, an
//!   entropy bonus, the clipped Huber value loss (MAPPO's `use_clipped_value_loss` and
//!   `use_huber_loss`); death masking: only the rows where a UAV still works count in any term;
//! - every network's gradient norm clipped, Adam for actors and critics apart.
//!
//! The gradients come from one of two engines, chosen when the learner is built: the host
//! passes on the CPU backends for the MLP networks ([`crate::algo::kernels::cpu_ppo`]) or burn's
//! autodiff of the same losses as tensor ops (every backend and the attention networks; the
//! reference the host passes are tested against).

use std::path::Path;

use anyhow::Result;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::attention::{EntityAttention, ObsLayout, TaskRelations};
use super::critic_state::StateView;
use super::mlp_or_attention::{Actors, NetKind, Nets};
use super::nets::{StackedMlp, load_optimizer, others_index, policy_actions, save_part};
use super::{Algorithm, Learner, PolicyNet, UpdateStats};
use crate::algo::kernels::cpu_optim::adam;
use crate::algo::kernels::cpu_ppo::{PpoCoefs, PpoWorkspace};
use crate::algo::kernels::host;
use crate::env::{NUM_ACTIONS, OBS_WORKING};
use crate::replay::Batch;
use crate::rng::{Purpose, SeedStreams};

mod losses;
mod returns;

pub use returns::{ValueNorm, gae};

/// MAPPO and IPPO hyper-parameters (`[ppo]`, both algorithms). The defaults follow the MAPPO
/// paper's MPE settings (clip 0.2, GAE lambda 0.95, Huber delta 10, value clipping, gradient
/// norm 10, entropy 0.01, value normalisation, separate actor and critic optimizers) with Table
/// 2's width and discount; the rollout length, minibatches and learning rates were measured on
/// the paper scenario (docs/baselines.md, "MAPPO and IPPO").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Adam learning rate of the actors.
    pub lr_actor: f64,
    /// Adam learning rate of the critics.
    pub lr_critic: f64,
    /// Transitions (per seed, over every environment) over which both learning rates fall
    /// linearly to 0, as CleanRL's `anneal_lr` and MAPPO's `use_linear_lr_decay`; training past
    /// them changes nothing more. 0 = constant rates.
    pub lr_decay_transitions: u64,
    /// Transitions over which the entropy bonus falls linearly to 0; 0 = a constant bonus.
    pub entropy_decay_transitions: u64,
    /// Discount factor.
    pub gamma: f32,
    /// Lambda of GAE.
    pub gae_lambda: f32,
    /// Ratio clip epsilon of the surrogate objective.
    pub clip: f32,
    /// Range of the value clipping around the rollout's values (normalised units); 0 = off.
    pub value_clip: f32,
    /// Huber delta of the value loss (normalised units); 0 = the squared loss `e^2 / 2`.
    pub huber_delta: f32,
    /// Weight of the entropy bonus.
    pub entropy_coef: f32,
    /// Sweeps over each rollout.
    pub epochs: usize,
    /// Minibatches per sweep (the rollout's rows split evenly; a remainder sits out that sweep).
    pub minibatches: usize,
    /// Lockstep steps per rollout T (one update per rollout of E x T transitions).
    pub rollout_steps: usize,
    /// Environments stepping in lockstep E for MAPPO and IPPO; 0 = `train.envs`.
    pub envs: usize,
    /// Hidden units per layer (two hidden layers).
    pub hidden: usize,
    /// Per-network gradient-norm limit of actors and critics (each MLP of a stack on its own, an
    /// attention network as one); 0 = off.
    pub grad_clip_norm: f32,
    /// Normalise the value targets with running statistics (MAPPO's `ValueNorm`).
    pub value_norm: bool,
    /// Train every UAV on the team reward (the sum of the UAVs' rewards); else each UAV on its
    /// own reward.
    pub common_reward: bool,
    /// The actors' network: `mlp` (one per UAV, or one shared with `train.share_params`) or
    /// `attention` (one entity-attention network for every UAV and every team size; its
    /// gradients by autodiff).
    pub actor: NetKind,
    /// The critics' network: `mlp` (on `train.critic_state` for MAPPO) or `attention` (one
    /// entity-attention value network for every UAV and team size; MAPPO's reads every other
    /// UAV and obstacle of the scene, whatever `train.critic_state`; by autodiff).
    pub critic: NetKind,
    /// The attention networks' task entities also carry their relations to the teammates:
    /// whether one is nearer to the task and by how much (see
    /// [`crate::algo::attention::relate_tasks`]; not the paper's). Off: the tasks as observed.
    pub task_relations: bool,
    /// With `task_relations`, the task entities also carry a greedy matching's claims: whether
    /// the task is the UAV's own nearest open task, and whether it is a nearer teammate's
    /// ([`crate::algo::attention::TaskRelations::Claims`]; not the paper's). Off: the relations alone.
    pub task_claims: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            lr_actor: 1e-3,
            lr_critic: 1e-3,
            lr_decay_transitions: 0,
            entropy_decay_transitions: 0,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            value_clip: 0.2,
            huber_delta: 10.0,
            entropy_coef: 0.01,
            epochs: 5,
            minibatches: 8,
            rollout_steps: 4,
            envs: 1024,
            hidden: 128,
            grad_clip_norm: 10.0,
            value_norm: true,
            common_reward: false,
            actor: NetKind::Mlp,
            critic: NetKind::Mlp,
            task_relations: false,
            task_claims: false,
        }
    }
}

impl PpoConfig {
    /// The loss coefficients after `transitions` transitions (the entropy bonus on its schedule).
    fn coefs_at(&self, transitions: u64) -> PpoCoefs {
        PpoCoefs {
            clip: self.clip,
            value_clip: self.value_clip,
            huber_delta: self.huber_delta,
            entropy_coef: self.entropy_coef * linear_decay(self.entropy_decay_transitions, transitions) as f32,
        }
    }
}

/// The factor of a linear decay over `span` transitions after `transitions` of them: `1 -
/// transitions / span`, at least 0; 1 when `span` is 0 (no decay).
pub fn linear_decay(span: u64, transitions: u64) -> f64 {
    match span {
        0 => 1.0,
        span => (1.0 - transitions as f64 / span as f64).max(0.0),
    }
}

/// Where a PPO learner's gradients come from (fixed when it is built).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GradEngine {
    /// burn's autodiff of the losses as tensor ops (every backend).
    Autodiff,
    /// The host passes ([`crate::algo::kernels::cpu_ppo`]; CPU backends, f32).
    Host,
}

/// A rollout's rows ready for the minibatches, every tensor per UAV `[N, R, ..]` over its R =
/// T E rows (no autodiff).
#[derive(Debug, Clone)]
pub struct Rollout {
    /// `[N, R, D]` observations.
    pub obs: Tensor<3>,
    /// `[N, R, Dc]` the critics' inputs.
    pub critic_in: Tensor<3>,
    /// `[N, R, 1]` taken actions.
    pub actions: Tensor<3, Int>,
    /// `[N, R, 1]` their log-probabilities when taken.
    pub old_logp: Tensor<3>,
    /// `[N, R, 1]` GAE advantages.
    pub adv: Tensor<3>,
    /// `[N, R, 1]` value targets (normalised units).
    pub targets: Tensor<3>,
    /// `[N, R, 1]` the critics' values when collected (normalised units).
    pub old_v: Tensor<3>,
    /// `[N, R, 1]` 1 where the UAV still works.
    pub mask: Tensor<3>,
}

impl Rollout {
    /// Rows `idx` of every tensor (a minibatch).
    pub fn rows(&self, idx: Tensor<1, Int>) -> Self {
        let pick = |t: &Tensor<3>| t.clone().select(1, idx.clone());
        Self {
            obs: pick(&self.obs),
            critic_in: pick(&self.critic_in),
            actions: self.actions.clone().select(1, idx.clone()),
            old_logp: pick(&self.old_logp),
            adv: pick(&self.adv),
            targets: pick(&self.targets),
            old_v: pick(&self.old_v),
            mask: pick(&self.mask),
        }
    }

    /// Rows per UAV.
    pub fn len(&self) -> usize {
        self.obs.dims()[1]
    }

    /// Whether it has no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One network's gradients of one minibatch.
#[derive(Debug)]
pub enum NetGrads {
    /// Of stacked MLPs: per layer `[weight, bias]` shaped as the parameters (no autodiff).
    Mlp(Vec<[Tensor<3>; 2]>),
    /// Of an attention network, by parameter.
    Attention(GradientsParams),
}

/// One minibatch's gradients and losses.
#[derive(Debug)]
pub struct MinibatchGrads {
    /// Of the actor loss.
    pub actor: NetGrads,
    /// Of the value loss.
    pub critic: NetGrads,
    /// `[3]`: actor loss, value loss, mean entropy.
    pub losses: Tensor<1>,
}

/// The MAPPO or IPPO learner.
pub struct Ppo {
    cfg: PpoConfig,
    algorithm: Algorithm,
    n: usize,
    /// The critics' centralized state (MAPPO); `None`: the own observation (IPPO).
    view: Option<StateView>,
    /// Where the entity sets lie in an observation (the attention actor's reading of it).
    layout: ObsLayout,
    actor: Actors,
    critic: Nets<EntityAttention>,
    /// [`others_index`] of the N UAVs (MAPPO's attention critic's scene).
    others: Tensor<1, Int>,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    value_norm: ValueNorm,
    engine: GradEngine,
    /// Transitions collected so far (the schedules of the learning rates and the entropy bonus).
    transitions: u64,
    /// The rollout so far: each lockstep step and its `done` flags `[E]`.
    steps: Vec<(Batch, Tensor<1>)>,
    rng: SeedStreams,
    workspace: PpoWorkspace,
}

impl Ppo {
    /// Fresh networks for `algorithm` (MAPPO or IPPO) on the scenario of `view` (`view.n` UAVs
    /// with `view.d` observation values; MAPPO's critics see `view`'s state), one actor and one
    /// critic per UAV or one of each shared when `share`; the host engine on the CPU backends.
    pub fn new(cfg: PpoConfig, algorithm: Algorithm, view: StateView, share: bool, seed: u64, device: &Device) -> Self {
        assert!(matches!(algorithm, Algorithm::Mappo | Algorithm::Ippo), "PPO trains MAPPO or IPPO");
        let ad = device.clone().autodiff();
        let (n, d, layout) = (view.n, view.d, view.obs_layout());
        let view = (algorithm == Algorithm::Mappo).then_some(view);
        let critic_dim = view.map_or(d, |v| v.dim());
        let relations = TaskRelations::of(cfg.task_relations, cfg.task_claims);
        let actor = match cfg.actor {
            NetKind::Mlp => Actors::Mlp(StackedMlp::per_agent(n, n, share, d, cfg.hidden, NUM_ACTIONS, &ad)),
            NetKind::Attention => {
                assert_eq!(layout.dim(), d, "the attention actor needs the scenario's entity counts");
                Actors::Attention(EntityAttention::actor(layout, cfg.hidden, relations, &ad))
            }
        };
        let critic = match cfg.critic {
            NetKind::Mlp => Nets::Mlp(StackedMlp::per_agent(n, n, share, critic_dim, cfg.hidden, 1, &ad)),
            NetKind::Attention => {
                assert_eq!(layout.dim(), d, "the attention critic needs the scenario's entity counts");
                Nets::Attention(EntityAttention::state_value(view.is_some(), layout, cfg.hidden, relations, &ad))
            }
        };
        let host = actor.is_mlp() && critic.is_mlp() && host::serves(device, dtype_of(device));
        let engine = if host { GradEngine::Host } else { GradEngine::Autodiff };
        Self {
            algorithm,
            n,
            view,
            layout,
            actor,
            critic,
            others: others_index(n, device),
            actor_opt: adam(),
            critic_opt: adam(),
            value_norm: ValueNorm::new(cfg.value_norm, device),
            engine,
            transitions: 0,
            steps: Vec::new(),
            rng: SeedStreams::new(&[seed], Purpose::Learner),
            workspace: PpoWorkspace::default(),
            cfg,
        }
    }

    /// This learner with its gradients from `engine`; the host engine only for MLP actors and
    /// critics on the CPU backends.
    pub fn with_engine(self, engine: GradEngine) -> Result<Self> {
        let device = self.others.device();
        anyhow::ensure!(
            engine == GradEngine::Autodiff
                || (self.actor.is_mlp() && self.critic.is_mlp() && host::serves(&device, dtype_of(&device))),
            "the host passes run MLP actors and critics on the CPU backends with f32 values"
        );
        Ok(Self { engine, ..self })
    }

    /// The engine its gradients come from.
    pub fn engine(&self) -> GradEngine {
        self.engine
    }

    /// Restores into this (fresh) learner what [`Learner::save`] wrote (when `policy_only`: the
    /// actors, and an attention critic with its value statistics).
    pub fn load(self, dir: &Path, policy_only: bool) -> Result<Self> {
        let mut m = self;
        m.actor = m.actor.load(dir, "actor")?;
        if policy_only && !m.critic.is_mlp() {
            // The attention critic fits any team too (`--init-from`): it comes along with the
            // statistics of the values it predicts.
            m.critic = m.critic.load(dir, "critic")?;
            m.value_norm = m.value_norm.clone().load(dir)?;
        }
        if !policy_only {
            m.critic = m.critic.load(dir, "critic")?;
            m.actor_opt = load_optimizer(dir, "actor_opt", m.actor_opt)?;
            m.critic_opt = load_optimizer(dir, "critic_opt", m.critic_opt)?;
            m.value_norm = m.value_norm.clone().load(dir)?;
        }
        Ok(m)
    }

    /// The critics' inputs `[N, B, Dc]` for observations `obs` `[B, N, D]` in episodes of layout
    /// rows `layout`.
    fn critic_input(&self, obs: &Tensor<3>, layout: Option<&Tensor<2>>) -> Tensor<3> {
        match (&self.view, &self.critic) {
            (Some(view), Nets::Attention(_)) => {
                view.value_inputs(obs, layout.expect("the attention critic reads the layout rows"), &self.others)
            }
            (Some(view), Nets::Mlp(_)) => view.per_uav(obs, layout, 1),
            (None, _) => obs.clone().swap_dims(0, 1),
        }
    }

    /// The critics' values `[N, R, 1]` (normalised units) for critic inputs `x` `[N, R, Dc]`,
    /// as a [`Rollout`]'s `critic_in` holds them.
    pub fn critic_values(&self, x: Tensor<3>) -> Tensor<3> {
        self.values(&self.critic.valid(), x)
    }

    /// The values `[N, R, 1]` of `critic` (this learner's critics, or their copy off the
    /// autodiff graph) for critic inputs `x` `[N, R, Dc]`.
    fn values(&self, critic: &Nets<EntityAttention>, x: Tensor<3>) -> Tensor<3> {
        match (critic, &self.view) {
            (Nets::Mlp(m), _) => m.forward(x),
            (Nets::Attention(a), Some(_)) => a.central_values(x, self.layout),
            (Nets::Attention(a), None) => a.forward(x, self.layout),
        }
    }

    /// The rows of the lockstep steps `steps` (each with its `done` flags) ready for the
    /// minibatches: the old log-probabilities and values, GAE, the value statistics updated with
    /// the returns, the targets.
    pub fn prepare(&mut self, steps: &[(Batch, Tensor<1>)]) -> Rollout {
        let (n, t) = (self.n, steps.len());
        let [e, _, _] = steps[0].0.obs.dims();
        let cat3 = |f: fn(&Batch) -> Tensor<3>| Tensor::cat(steps.iter().map(|(b, _)| f(b)).collect(), 0);
        let cat2 = |f: fn(&Batch) -> Tensor<2>| Tensor::cat(steps.iter().map(|(b, _)| f(b)).collect(), 0);
        let (obs, next_obs) = (cat3(|b| b.obs.clone()), cat3(|b| b.next_obs.clone())); // [T E, N, D]
        let (actions, reward) = (cat2(|b| b.actions.clone()), cat2(|b| b.reward.clone())); // [T E, N]
        let layout = self.needs_layouts().then(|| cat2(|b| b.layout.clone().expect("the steps carry layout rows")));
        let reward = if self.cfg.common_reward { reward.sum_dim(1).expand([t * e, n]) } else { reward };
        let flags = |f: &dyn Fn(&(Batch, Tensor<1>)) -> Tensor<1>| {
            Tensor::stack::<2>(steps.iter().map(f).collect(), 0) // [T, E]
        };
        let terminated = flags(&|(b, _)| b.terminated.clone());
        let done = flags(&|(_, d)| d.clone());
        let critic_in = self.critic_input(&obs, layout.as_ref());
        let next_in = self.critic_input(&next_obs, layout.as_ref());
        let (actor, critic) = (self.actor.valid(), self.critic.valid());
        let obs = obs.swap_dims(0, 1); // [N, T E, D]
        let actions = actions.swap_dims(0, 1).reshape([n, t * e, 1]).int();
        let old_logp = log_softmax(actor.forward(obs.clone(), self.layout), 2).gather(2, actions.clone());
        let old_v = self.values(&critic, critic_in.clone());
        let next_v = self.value_norm.denormalize(self.values(&critic, next_in));
        let per_step = |x: Tensor<3>| x.reshape([n, t, e]);
        let mask = obs.clone().narrow(2, OBS_WORKING, 1); // [N, T E, 1]
        let next_working = next_obs.swap_dims(0, 1).narrow(2, OBS_WORKING, 1);
        let value = self.value_norm.denormalize(old_v.clone());
        let adv = gae(
            reward.swap_dims(0, 1).reshape([n, t, e]),
            per_step(value.clone()),
            per_step(next_v),
            per_step(next_working),
            (terminated, done),
            self.cfg.gamma,
            self.cfg.gae_lambda,
        )
        .reshape([n, t * e, 1]);
        let returns = adv.clone() + value;
        self.value_norm.update(returns.clone(), mask.clone());
        let targets = self.value_norm.normalize(returns);
        Rollout { obs, critic_in, actions, old_logp, adv, targets, old_v, mask }
    }

    /// The gradients of one minibatch `mb` from `engine` (the learner's own in training; both
    /// are available for comparing them).
    ///
    /// # Panics
    /// For the host engine on a GPU device.
    pub fn minibatch_grads(&mut self, mb: &Rollout, engine: GradEngine) -> MinibatchGrads {
        match engine {
            GradEngine::Autodiff => self.grads_autodiff(mb),
            GradEngine::Host => self.grads_host(mb),
        }
    }

    /// One optimizer step of actors and critics along `grads` (each network's norm clipped).
    fn apply(&mut self, grads: MinibatchGrads) {
        let clip = (self.cfg.grad_clip_norm > 0.0).then_some(self.cfg.grad_clip_norm);
        let scale = linear_decay(self.cfg.lr_decay_transitions, self.transitions);
        let (lr_actor, lr_critic) = (self.cfg.lr_actor * scale, self.cfg.lr_critic * scale);
        let params = |net: &Nets<EntityAttention>, g: NetGrads| match (net, g) {
            (Nets::Mlp(m), NetGrads::Mlp(g)) => m.gradients_of(g),
            (_, NetGrads::Attention(g)) => g,
            (Nets::Attention(_), NetGrads::Mlp(_)) => unreachable!("an attention network's gradients are by parameter"),
        };
        let (actor_grads, critic_grads) = (params(&self.actor, grads.actor), params(&self.critic, grads.critic));
        self.actor.step(&mut self.actor_opt, lr_actor, actor_grads, clip);
        self.critic.step(&mut self.critic_opt, lr_critic, critic_grads, clip);
    }

    /// A random order of `rows` rows, from the learner's stream.
    fn permutation(&self, rows: usize) -> Vec<i64> {
        let keys = self.rng.uniform_vec(rows);
        let mut order: Vec<i64> = (0..rows as i64).collect();
        order.sort_by(|&a, &b| keys[a as usize].total_cmp(&keys[b as usize]));
        order
    }

    /// The epochs of minibatch updates on a prepared rollout; returns the mean losses `[3]`
    /// (actor, value, entropy) over its minibatches.
    pub fn train_on(&mut self, rollout: &Rollout) -> Tensor<1> {
        let rows = rollout.len();
        let device = rollout.obs.device();
        let per = (rows / self.cfg.minibatches.max(1)).max(1);
        let mut total: Option<Tensor<1>> = None;
        let mut count = 0;
        for _ in 0..self.cfg.epochs.max(1) {
            let order = self.permutation(rows);
            for chunk in order.chunks_exact(per) {
                let idx = Tensor::<1, Int>::from_data(TensorData::new(chunk.to_vec(), [per]), &device);
                let grads = self.minibatch_grads(&rollout.rows(idx), self.engine);
                let losses = grads.losses.clone();
                self.apply(grads);
                total = Some(match total {
                    Some(sum) => sum + losses,
                    None => losses,
                });
                count += 1;
            }
        }
        if self.engine == GradEngine::Host {
            host::sweep_autodiff_graph(&device);
        }
        total.expect("one minibatch at least") / count as f32
    }
}

impl Learner for Ppo {
    fn algorithm(&self) -> Algorithm {
        self.algorithm
    }

    fn act(&self, obs: Tensor<3>, explore: bool) -> Tensor<2, Int> {
        policy_actions(softmax(self.actor.valid().forward(obs.swap_dims(0, 1), self.layout), 2), explore, &self.rng)
    }

    fn policy_net(&self) -> PolicyNet<'_> {
        match &self.actor {
            Actors::Mlp(m) => PolicyNet::Mlp(m),
            Actors::Attention(a) => PolicyNet::Attention(a, self.layout),
        }
    }

    fn on_policy(&self) -> bool {
        true
    }

    fn needs_layouts(&self) -> bool {
        self.view.is_some_and(|v| v.needs_layouts() || !self.critic.is_mlp())
    }

    /// One rollout of one step.
    fn update(&mut self, batch: &Batch) -> UpdateStats {
        let done = batch.terminated.clone();
        let rollout = self.prepare(&[(batch.clone(), done)]);
        let losses = self.train_on(&rollout);
        stats(losses)
    }

    fn update_on_policy(&mut self, step: &Batch, done: &Tensor<1>) -> Option<UpdateStats> {
        self.steps.push((step.clone(), done.clone()));
        if self.steps.len() < self.cfg.rollout_steps.max(1) {
            return None;
        }
        let steps = std::mem::take(&mut self.steps);
        let rollout = self.prepare(&steps);
        let losses = self.train_on(&rollout);
        Some(stats(losses))
    }

    fn mid_rollout(&self) -> bool {
        !self.steps.is_empty()
    }

    fn set_progress(&mut self, transitions: u64) {
        self.transitions = transitions;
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
        save_part(dir, "actor_opt", |p| self.actor_opt.save(p))?;
        save_part(dir, "critic_opt", |p| self.critic_opt.save(p))?;
        self.value_norm.save(dir)
    }
}

/// The float type of the networks on `device` (what the host passes must serve).
fn dtype_of(device: &Device) -> burn::tensor::DType {
    Tensor::<1>::zeros([1], device).dtype()
}

/// The update's statistics from the mean losses `[3]` (actor, value, entropy).
fn stats(losses: Tensor<1>) -> UpdateStats {
    UpdateStats {
        critic_loss: losses.clone().narrow(0, 1, 1),
        actor_loss: Some(losses.clone().narrow(0, 0, 1)),
        alpha: None,
        entropy: Some(losses.narrow(0, 2, 1)),
        epsilon: None,
        q_mean: None,
    }
}
