//! Learning algorithms, one file each, on shared network pieces, behind one [`Learner`]
//! interface that the training loop, checkpoints and evaluation use.

pub mod attention;
pub mod coma;
/// The updates' fused passes (files in `kernels/`), each computing what its burn reference
/// computes, and tested against it: the optimizer and soft-update passes over the parameters
/// (reference: burn's Adam and the tensor-op mix), and MA-SAC's and VDN's forward and backward
/// passes on the CPU (and PPO's minibatch gradients) and MA-SAC's on wgpu (reference: burn's autodiff of the updates' tensor
/// ops).
#[path = "../../kernels"]
pub mod kernels {
    pub mod cpu_masac;
    pub mod cpu_mlp;
    pub mod cpu_optim;
    pub mod cpu_ppo;
    pub mod cpu_vdn;
    pub mod groups;
    pub mod host;
    #[cfg(fused_kernels)]
    pub mod wgpu_masac;
}
pub mod critic_state;
pub mod maddpg;
pub mod masac;
pub mod mlp_or_attention;
pub mod nets;
pub mod ppo;
pub mod qmix;
pub mod stabilize;
pub mod vdn;

use std::path::Path;

use anyhow::Result;
use burn::module::Module;
use burn::tensor::{Int, Tensor};
use serde::{Deserialize, Serialize};

use crate::replay::Batch;
use crate::rng::SeedStreams;
use attention::{EntityAttention, ObsLayout};
use nets::StackedMlp;

/// Which algorithm trains (`algorithm` in the config, `--algo` on the command line).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// MA-SAC (paper section 4.3): discrete soft actor-critic, centralized twin critics.
    Masac,
    /// MADDPG: deterministic actors through straight-through Gumbel-softmax, centralized critics.
    Maddpg,
    /// COMA: on-policy actor-critic with a counterfactual baseline.
    Coma,
    /// VDN: per-UAV Q networks summed into Q_tot, epsilon-greedy.
    Vdn,
    /// MAPPO: PPO on the lockstep batch, critics on the agent-specific centralized state.
    Mappo,
    /// IPPO: PPO on the lockstep batch, critics on the UAV's own observation.
    Ippo,
    /// QMIX: VDN's learner with a monotonic mixer from hypernetworks of the global state.
    Qmix,
}

impl Algorithm {
    /// Every algorithm: the paper's Table 3 order, then the baselines it does not have.
    pub const ALL: [Algorithm; 7] = [
        Algorithm::Masac,
        Algorithm::Maddpg,
        Algorithm::Coma,
        Algorithm::Vdn,
        Algorithm::Mappo,
        Algorithm::Ippo,
        Algorithm::Qmix,
    ];

    /// Lower-case name (config value, folder names, logs).
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Masac => "masac",
            Algorithm::Maddpg => "maddpg",
            Algorithm::Coma => "coma",
            Algorithm::Vdn => "vdn",
            Algorithm::Mappo => "mappo",
            Algorithm::Ippo => "ippo",
            Algorithm::Qmix => "qmix",
        }
    }

    /// Whether one process can train several seeds of it as one batch (MA-SAC; the baselines
    /// train their seeds one after the other).
    pub fn batches_seeds(self) -> bool {
        matches!(self, Algorithm::Masac)
    }

    /// Whether it learns on-policy from fresh rollouts (COMA, MAPPO, IPPO) instead of a replay
    /// buffer.
    pub fn on_policy(self) -> bool {
        matches!(self, Algorithm::Coma | Algorithm::Mappo | Algorithm::Ippo)
    }

    /// Whether its critics read the global state of `train.critic_state` (all but VDN, whose
    /// per-UAV Q networks see only their own observations, and IPPO, whose critics see the
    /// UAV's own).
    pub fn reads_critic_state(self) -> bool {
        !matches!(self, Algorithm::Vdn | Algorithm::Ippo)
    }

    /// Display name, as in the paper.
    pub fn label(self) -> &'static str {
        match self {
            Algorithm::Masac => "MA-SAC",
            Algorithm::Maddpg => "MADDPG",
            Algorithm::Coma => "COMA",
            Algorithm::Vdn => "VDN",
            Algorithm::Mappo => "MAPPO",
            Algorithm::Ippo => "IPPO",
            Algorithm::Qmix => "QMIX",
        }
    }
}

/// Scalars of one update, left on the device (read back once per logging interval); `None`
/// where an algorithm has no such quantity.
#[derive(Debug, Clone)]
pub struct UpdateStats {
    /// Critic (or Q) loss, summed over the networks that have one.
    pub critic_loss: Tensor<1>,
    /// Actor loss, summed over UAVs.
    pub actor_loss: Option<Tensor<1>>,
    /// Mean entropy temperature (MA-SAC).
    pub alpha: Option<Tensor<1>>,
    /// Mean policy entropy, nats (policy-gradient algorithms).
    pub entropy: Option<Tensor<1>>,
    /// Exploration rate epsilon (VDN; COMA's policy floor).
    pub epsilon: Option<Tensor<1>>,
    /// Mean greedy team value `sum_i max_a Q_i` on the batch (VDN).
    pub q_mean: Option<Tensor<1>>,
}

/// The network behind a learner's greedy policy: each UAV's greedy action is the largest of
/// its scores `[N, B, 5]` for the UAVs' observations `[N, B, D]` (UAV-major): the actors'
/// logits, VDN's and QMIX's Q values. `uav-marl export` writes it as an ONNX graph.
pub enum PolicyNet<'a> {
    /// Stacked MLPs, one per UAV, or one shared by the UAVs (with the one-hot UAV id).
    Mlp(&'a StackedMlp),
    /// MA-SAC's entity-attention actor on the scenario's observation layout.
    Attention(&'a EntityAttention, ObsLayout),
}

impl PolicyNet<'_> {
    /// The scores `[E, N, 5]` of observations `[E, N, D]` (no autodiff graph).
    pub fn scores(&self, obs: Tensor<3>) -> Tensor<3> {
        let groups = obs.swap_dims(0, 1);
        let scores = match self {
            Self::Mlp(m) => m.valid().forward(groups),
            Self::Attention(a, layout) => a.valid().forward(groups, *layout),
        };
        scores.swap_dims(0, 1)
    }

    /// The actor's kind, as the config names it (`masac.actor`, `ppo.actor`).
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Mlp(_) => mlp_or_attention::NetKind::Mlp.name(),
            Self::Attention(..) => mlp_or_attention::NetKind::Attention.name(),
        }
    }
}

/// What the training loop, checkpoints and evaluation need from an algorithm.
pub trait Learner {
    /// Which algorithm this is.
    fn algorithm(&self) -> Algorithm;

    /// Actions `[E, N]` for observations `[E, N, D]`: exploring when `explore`, else greedy
    /// (evaluation).
    fn act(&self, obs: Tensor<3>, explore: bool) -> Tensor<2, Int>;

    /// The network whose scores pick [`Learner::act`]'s greedy actions (one seed's).
    fn policy_net(&self) -> PolicyNet<'_>;

    /// Whether its batches must carry the episodes' layout rows ([`crate::replay::Batch::layout`]:
    /// critics that see the entity state, [`critic_state::CriticState::Entities`]).
    fn needs_layouts(&self) -> bool {
        false
    }

    /// Whether the learner trains on its own fresh rollouts ([`Learner::update_on_policy`])
    /// instead of replay samples ([`Learner::update`]).
    fn on_policy(&self) -> bool {
        false
    }

    /// On-policy learners: takes the freshest lockstep step of every environment (`done` `[E]`
    /// marks the environments whose episode ended in it and that reset) and updates once its
    /// rollout is complete; `None` while it collects.
    fn update_on_policy(&mut self, _step: &Batch, _done: &Tensor<1>) -> Option<UpdateStats> {
        None
    }

    /// Whether it holds the steps of a rollout it has not yet updated on (on-policy learners);
    /// a training stops only where it does not, so that a checkpoint holds all it knows.
    fn mid_rollout(&self) -> bool {
        false
    }

    /// Tells the learner how many transitions have been collected (exploration schedules).
    fn set_progress(&mut self, _transitions: u64) {}

    /// One gradient update on `batch` (replay samples); nothing is read back to the host.
    fn update(&mut self, batch: &Batch) -> UpdateStats;

    /// One update on replay samples whose actors learn from the batch's expert actions
    /// ([`Batch::expert`], the oracle's labels) while the critics learn as in
    /// [`Learner::update`]: by their cross-entropy alone (`anchor` `None`,
    /// `train.imitation_episodes`), or by the learner's own objective plus `anchor` times it
    /// (`train.imitation_anchor_episodes`); an error for algorithms that cannot.
    fn imitate(&mut self, _batch: &Batch, _anchor: Option<f32>) -> Result<UpdateStats> {
        anyhow::bail!("{} cannot imitate the oracle (train.imitation_episodes is for MA-SAC)", self.algorithm().label())
    }

    /// Writes every network, target and optimizer state into `dir` (which must exist).
    fn save(&self, dir: &Path) -> Result<()>;

    /// The per-seed random streams of acting and updating (one per seed of the batch).
    fn streams(&self) -> &SeedStreams;

    /// This fresh learner with what [`Learner::save`] wrote into `dir` restored: everything,
    /// optimizer states included (to resume training), or only what acting needs when
    /// `policy_only` (evaluation); a missing or unreadable part is an error naming the file.
    fn restore(self: Box<Self>, dir: &Path, policy_only: bool) -> Result<Box<dyn Learner>>;

    /// Seed number `s` of a learner that trains several seeds as one batch, as a single-seed
    /// learner (networks and targets; fresh optimizer states).
    fn seed_slice(&self, _s: usize) -> Result<Box<dyn Learner>> {
        anyhow::bail!("{} does not train seeds as one batch", self.algorithm().label())
    }
}
