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
//!
//! An update is [`Masac::gradients`] (one of three [`GradientEngine`]s, picked when the learner
//! is built: `engines.rs`) then [`Masac::apply`] (every optimizer step and soft update, here);
//! its networks of either kind are [`crate::algo::mlp_or_attention`]'s (docs/design.md section
//! 3, "Gradient engines and stacked groups").

mod engines;

use std::path::Path;

use anyhow::Result;
use burn::module::{Module, ModuleDisplay, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Int, Tensor};
use serde::{Deserialize, Serialize};

pub use self::engines::{GradientEngine, Gradients};
use super::attention::{AttentionCritics, ClipGradNorm, EntityAttention, ObsLayout, SoftUpdate, TaskRelations};
use super::critic_state::StateView;
use super::mlp_or_attention::{Actors, Critics, NetKind, Nets};
use super::nets::{
    StackedMlp, descend_along, from_groups, load_module, load_optimizer, others_index, sample, save_part, to_groups,
};
use super::stabilize::{RewardScaling, Stabilizers};
use super::{Algorithm, Learner, PolicyNet, UpdateStats};
use crate::algo::kernels::cpu_masac::Workspace;
use crate::algo::kernels::cpu_optim::adam;
use crate::algo::kernels::groups::Stacking;
use crate::algo::kernels::host;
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
    /// The attention actor's task entities also carry their relations to the sensed
    /// teammates: whether one is nearer to the task and by how much (as `ppo.task_relations`,
    /// see [`crate::algo::attention::relate_tasks`]; not the paper's). Off: the tasks as observed.
    pub task_relations: bool,
    /// With `task_relations`, the attention actor's task entities also carry a greedy
    /// matching's claims ([`crate::algo::attention::TaskRelations::Claims`], as `ppo.task_claims`;
    /// not the paper's). Off: the relations alone.
    pub task_claims: bool,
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
            task_relations: false,
            task_claims: false,
        }
    }
}

/// Per-UAV log temperatures `[N]`.
#[derive(Module, Debug)]
pub struct Temperature {
    /// `[N]` log alpha.
    pub log_alpha: Param<Tensor<1>>,
}

/// What the actors' step minimizes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Objective {
    /// Eq. 13, the soft policy objective against the critics; the temperatures tune toward the
    /// target entropy (with `auto_alpha`).
    Soft,
    /// The cross-entropy of the batch's expert actions ([`Batch::expert`]); the temperatures
    /// are held.
    Imitate,
    /// Eq. 13 plus this weight times the cross-entropy of the batch's expert actions
    /// (`train.imitation_anchor_episodes`); the temperatures tune as with [`Objective::Soft`].
    /// Computed by the autodiff engine whatever the learner's engine.
    Anchored(f32),
}

impl Objective {
    /// Whether the actors' loss reads the batch's expert actions.
    pub fn reads_expert(self) -> bool {
        self != Self::Soft
    }
}

/// The MA-SAC learner: networks, targets, optimizers; for S seeds trained as one batch, every
/// network of every seed in one stack (the stacking of [`crate::algo::kernels::groups`]: seed s,
/// UAV i at `s N + i`; twin critics at `s 2N + k N + i`).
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
    /// What computes the updates' gradients, picked at construction.
    engine: GradientEngine,
    /// Working memory of the host engine.
    workspace: Workspace,
    /// Updates since the learner was built (the autodiff graph is swept on the engine's pace).
    updates: u64,
}

/// The networks of a learner being built (online and target actors and critics, the log
/// temperatures `[S N]`), for [`Masac::assemble`].
struct Parts {
    actor: Actors,
    critic: Critics,
    target_actor: Actors,
    target_critic: Critics,
    log_alpha: Tensor<1>,
}

impl Masac {
    /// Fresh networks for the `view.n` UAVs with `view.d` observation values each, their
    /// critics seeing `view`'s global state, one per UAV or shared by all UAVs when `share`, on
    /// `device` (autodiff is enabled on it for the online networks), sampling from `seed`'s
    /// stream; the gradient engine is the fastest that serves the networks on `device`
    /// (see [`GradientEngine`]: the host passes on a CPU backend, the kernels on wgpu, else autodiff).
    pub fn new(cfg: MasacConfig, view: StateView, share: bool, seed: u64, device: &Device) -> Self {
        let ad = device.clone().autodiff();
        let (n, obs_dim) = (view.n, view.d);
        let critic_in = view.dim() + (n - 1) * NUM_ACTIONS;
        let layout = view.obs_layout();
        let actor = match cfg.actor {
            NetKind::Mlp => Actors::Mlp(StackedMlp::per_agent(n, n, share, obs_dim, cfg.hidden, NUM_ACTIONS, &ad)),
            NetKind::Attention => {
                assert_eq!(layout.dim(), obs_dim, "the attention actor needs the scenario's entity counts");
                let relations = TaskRelations::of(cfg.task_relations, cfg.task_claims);
                Actors::Attention(EntityAttention::actor(layout, cfg.hidden, relations, &ad))
            }
        };
        let critic = match cfg.critic {
            NetKind::Mlp => {
                Critics::Mlp(StackedMlp::per_agent(2 * n, n, share, critic_in, cfg.hidden, NUM_ACTIONS, &ad))
            }
            NetKind::Attention => Critics::Attention(AttentionCritics::new(cfg.hidden, &ad)),
        };
        let parts = Parts {
            target_actor: actor.valid(),
            target_critic: critic.valid(),
            actor,
            critic,
            log_alpha: Tensor::<1>::full([n], cfg.init_alpha.ln(), &ad),
        };
        let stabilizers = Stabilizers::new(cfg.grad_clip_norm, cfg.standardise_rewards, 1, n, device);
        Self::assemble(cfg, view, parts, stabilizers, &[seed], device)
    }

    /// The one constructor: `parts` with fresh optimizers, the streams of `seeds`, and the best
    /// gradient engine for them on `device`.
    fn assemble(
        cfg: MasacConfig,
        view: StateView,
        parts: Parts,
        stabilizers: Stabilizers,
        seeds: &[u64],
        device: &Device,
    ) -> Self {
        let engine = GradientEngine::best(&parts.actor, &parts.critic, &view, device);
        Self {
            n: view.n,
            layout: view.obs_layout(),
            others: others_index(view.n, device),
            actor: parts.actor,
            critic: parts.critic,
            temperature: Temperature { log_alpha: Param::from_tensor(parts.log_alpha) },
            target_actor: parts.target_actor,
            target_critic: parts.target_critic,
            actor_opt: adam(),
            critic_opt: adam(),
            alpha_opt: adam(),
            stabilizers,
            rng: SeedStreams::new(seeds, Purpose::Learner),
            engine,
            workspace: Workspace::default(),
            updates: 0,
            view,
            cfg,
        }
    }

    /// One learner for the seeds of `parts` (fresh single-seed learners of one config), which
    /// trains each seed exactly as its part would alone.
    pub fn stack(parts: Vec<Masac>) -> Self {
        let seeds: Vec<u64> = parts.iter().flat_map(|p| p.rng.seeds().to_vec()).collect();
        fn cat<A: Module + ModuleDisplay + SoftUpdate + ClipGradNorm>(nets: Vec<&Nets<A>>) -> Nets<A> {
            Nets::Mlp(StackedMlp::cat(&nets.into_iter().map(|net| net.mlp().clone()).collect::<Vec<_>>()))
        }
        let log_alpha = Tensor::cat(parts.iter().map(|p| p.temperature.log_alpha.val()).collect(), 0).detach();
        let stacked = Parts {
            actor: cat(parts.iter().map(|p| &p.actor).collect()),
            critic: cat(parts.iter().map(|p| &p.critic).collect()),
            target_actor: cat(parts.iter().map(|p| &p.target_actor).collect()),
            target_critic: cat(parts.iter().map(|p| &p.target_critic).collect()),
            log_alpha,
        };
        let stabilizers = Stabilizers::cat(&parts.iter().map(|p| &p.stabilizers).collect::<Vec<_>>());
        let first = &parts[0];
        Self::assemble(first.cfg.clone(), first.view, stacked, stabilizers, &seeds, &first.others.device())
    }

    /// Seed number `s` of the batch as a single-seed learner (networks, targets and
    /// temperature; fresh optimizer states).
    pub fn seed_slice(&self, s: usize) -> Self {
        let st = self.stacking(0);
        let (uavs, critics) = (st.seed_uavs(s), st.seed_critics(s));
        let parts = Parts {
            log_alpha: self.temperature.log_alpha.val().narrow(0, uavs.start, uavs.len()).detach(),
            actor: self.actor.narrow(uavs.clone()),
            critic: self.critic.narrow(critics.clone()),
            target_actor: self.target_actor.narrow(uavs),
            target_critic: self.target_critic.narrow(critics),
        };
        let stabilizers = self.stabilizers.narrow(s, 1);
        Self::assemble(self.cfg.clone(), self.view, parts, stabilizers, &self.rng.seeds()[s..=s], &self.others.device())
    }

    /// This learner with its gradients computed by `engine` instead of the one picked at
    /// construction (the engines' parity tests and benchmarks run the autodiff reference so).
    ///
    /// # Errors
    /// If `engine` does not serve these networks on this device (the error says why).
    pub fn with_engine(self, engine: GradientEngine) -> Result<Self> {
        engine.check(&self.actor, &self.critic, &self.view, &self.others.device())?;
        Ok(Self { engine, ..self })
    }

    /// The engine that computes this learner's gradients.
    pub fn engine(&self) -> GradientEngine {
        self.engine
    }

    /// Number of seeds S in the batch.
    fn seeds(&self) -> usize {
        self.rng.len()
    }

    /// The stacking of this learner's groups with `rows` rows per seed.
    fn stacking(&self, rows: usize) -> Stacking {
        Stacking { seeds: self.seeds(), n: self.n, rows }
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

    /// One gradient update of critics, actors and temperature on `batch` (`B` rows per seed,
    /// seed-major), then the soft target updates: [`Masac::gradients`] with the soft
    /// objective (eq. 13), then [`Masac::apply`].
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let grads = self.gradients(batch, Objective::Soft);
        self.apply(grads, Objective::Soft)
    }

    /// One update whose actors imitate the expert actions of `batch` ([`Batch::expert`]) by
    /// cross-entropy `-log pi_i(a_expert | o_i)` instead of eq. 13, the critics fitted as in
    /// [`Masac::update`] (their targets follow the imitating actors), the temperature held;
    /// then the soft target updates.
    ///
    /// # Panics
    /// If `batch` carries no expert actions.
    pub fn imitate(&mut self, batch: &Batch) -> UpdateStats {
        let grads = self.gradients(batch, Objective::Imitate);
        self.apply(grads, Objective::Imitate)
    }

    /// One update as [`Masac::update`] whose actors minimize eq. 13 plus `weight` times the
    /// cross-entropy of the expert actions of `batch` ([`Objective::Anchored`]).
    ///
    /// # Panics
    /// If `batch` carries no expert actions.
    pub fn anchored(&mut self, batch: &Batch, weight: f32) -> UpdateStats {
        let grads = self.gradients(batch, Objective::Anchored(weight));
        self.apply(grads, Objective::Anchored(weight))
    }

    /// The target entropy `target_entropy_ratio ln 5` that the temperatures tune toward.
    fn target_entropy(&self) -> f32 {
        self.cfg.target_entropy_ratio * (NUM_ACTIONS as f32).ln()
    }

    /// One step of every network along `grads` (of `objective`): the critics' and actors'
    /// optimizer steps (gradient norms clipped when configured), the temperatures' unless they
    /// are fixed or the actors imitate, then the soft target updates (eqs. 16-17). Returns the
    /// update's statistics (those of the values before the step).
    pub fn apply(&mut self, grads: Gradients, objective: Objective) -> UpdateStats {
        let (lr, clip, tau) = (self.cfg.lr, self.stabilizers.clip, self.cfg.tau);
        let Gradients { critic: critic_grads, actor: actor_grads, temperature: temperature_grads, stats } = grads;
        let (critic, critic_opt, target_critic) = (&mut self.critic, &mut self.critic_opt, &mut self.target_critic);
        let critic_side = move || {
            critic.step(critic_opt, lr, critic_grads, clip);
            target_critic.soft_update_toward(critic, tau);
        };
        let (actor, actor_opt, target_actor) = (&mut self.actor, &mut self.actor_opt, &mut self.target_actor);
        let (temperature, alpha_opt) = (&mut self.temperature, &mut self.alpha_opt);
        let tune = self.cfg.auto_alpha && objective != Objective::Imitate;
        let actor_side = move || {
            actor.step(actor_opt, lr, actor_grads, clip);
            if tune {
                let mut alpha_grads = GradientsParams::new();
                alpha_grads.register(temperature.log_alpha.id, temperature_grads);
                descend_along(alpha_opt, lr, temperature, alpha_grads);
            }
            target_actor.soft_update_toward(actor, tau);
        };
        // The critics' side and the actors' share nothing: on the host engine they run side by
        // side on the cores, with the numbers of one after the other.
        if self.engine == GradientEngine::Host {
            rayon::join(critic_side, actor_side);
        } else {
            critic_side();
            actor_side();
        }
        self.updates += 1;
        if self.engine.sweeps_after(self.updates) {
            host::sweep_autodiff_graph(&self.others.device());
        }
        stats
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

    fn policy_net(&self) -> PolicyNet<'_> {
        match &self.actor {
            Actors::Mlp(m) => PolicyNet::Mlp(m),
            Actors::Attention(a) => PolicyNet::Attention(a, self.layout),
        }
    }

    fn needs_layouts(&self) -> bool {
        self.view.needs_layouts() || matches!(self.critic, Critics::Attention(_))
    }

    fn update(&mut self, batch: &Batch) -> UpdateStats {
        Masac::update(self, batch)
    }

    fn imitate(&mut self, batch: &Batch, anchor: Option<f32>) -> Result<UpdateStats> {
        Ok(match anchor {
            None => Masac::imitate(self, batch),
            Some(weight) => Masac::anchored(self, batch, weight),
        })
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
