//! The three engines that compute an MA-SAC update's gradients, behind one
//! [`Masac::gradients`]: burn's autodiff of the losses as tensor ops (every backend and network,
//! the reference), the host passes of `kernels/cpu_masac.rs` (stacked MLPs on the CPU
//! backends) and the CubeCL kernels of `kernels/wgpu_masac.rs` (stacked MLPs on wgpu, critics
//! on the observations). Each gives the same [`Gradients`]; [`Masac::apply`] steps along them.

use anyhow::{Result, bail};
use burn::optim::GradientsParams;
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Tensor};

use super::{Masac, Objective};
use crate::algo::UpdateStats;
use crate::algo::critic_state::{CriticState, StateView};
use crate::algo::kernels::cpu_masac::{Coefficients, HostBatch, MasacNets, masac_grads};
use crate::algo::kernels::host::{self, HostF32};
use crate::algo::mlp_or_attention::{Actors, Critics};
use crate::algo::nets::{StackedMlp, from_groups, per_seed_sum, rows_to_groups, sample, state_and_others, to_groups};
use crate::replay::Batch;

/// What computes an MA-SAC update's gradients; picked once when the learner is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GradientEngine {
    /// burn's autodiff of the losses as tensor ops: every backend and network (the reference
    /// the other engines are tested against).
    Autodiff,
    /// The forward and backward passes written out on host memory, every network a job on the
    /// cores: stacked MLP actors and critics on a CPU backend.
    Host,
    /// The passes as CubeCL kernels on the device, nothing read back: stacked MLP actors and
    /// critics on the concatenated observations, on wgpu (without burn's fusion).
    Kernels,
}

impl GradientEngine {
    /// The fastest engine that serves `actor` and `critic` (of critic state `view`) on
    /// `device`: the host passes on a CPU backend, the kernels on wgpu, else autodiff.
    pub(super) fn best(actor: &Actors, critic: &Critics, view: &StateView, device: &Device) -> Self {
        [Self::Host, Self::Kernels]
            .into_iter()
            .find(|e| e.check(actor, critic, view, device).is_ok())
            .unwrap_or(Self::Autodiff)
    }

    /// Whether this engine serves `actor` and `critic` (of critic state `view`) on `device`.
    ///
    /// # Errors
    /// Why it does not.
    pub(super) fn check(self, actor: &Actors, critic: &Critics, view: &StateView, device: &Device) -> Result<()> {
        let gpu = crate::backend::is_gpu(device);
        let mlps = actor.is_mlp() && critic.is_mlp();
        match self {
            Self::Autodiff => Ok(()),
            Self::Host if gpu => bail!("the host engine runs on the CPU backends, not on a GPU device"),
            Self::Kernels if !gpu => bail!("the kernel engine runs on wgpu, not on a CPU backend"),
            Self::Kernels if !cfg!(fused_kernels) => {
                bail!("the kernel engine is not built (it needs the wgpu feature without fusion)")
            }
            Self::Kernels if view.kind != CriticState::Observations => {
                bail!("the kernel engine's critics see the observations (train.critic_state = \"observations\")")
            }
            Self::Host | Self::Kernels if !mlps => bail!("the {self:?} engine serves stacked MLP actors and critics"),
            Self::Host | Self::Kernels => Ok(()),
        }
    }

    /// Whether the autodiff graph is swept after update number `updates` (see
    /// [`host::sweep_autodiff_graph`]): the engines that register gradients themselves leave
    /// the optimizers' nodes behind, the host every update (cheap there), the kernels every
    /// [`SWEEP_EVERY`] (a sweep is about ten launches; 32 KB per update until one).
    pub(super) fn sweeps_after(self, updates: u64) -> bool {
        match self {
            Self::Autodiff => false,
            Self::Host => true,
            Self::Kernels => updates.is_multiple_of(SWEEP_EVERY),
        }
    }
}

/// Kernel-engine updates between two sweeps of the autodiff graph.
const SWEEP_EVERY: u64 = 64;

/// An update's gradients, whichever engine computed them, and the statistics of the values
/// they were computed at.
pub struct Gradients {
    /// Of the critics' summed loss (eq. 14).
    pub critic: GradientsParams,
    /// Of the actors' summed loss (eq. 13, or the imitation's cross-entropy).
    pub actor: GradientsParams,
    /// `[S N]` of the temperatures' loss `sum_i log alpha_i (H_i - H_target)` with respect to
    /// `log alpha` (applied only by the soft objective with `auto_alpha`).
    pub temperature: Tensor<1>,
    /// Per-seed losses, mean temperature and mean entropy before the step.
    pub stats: UpdateStats,
}

impl Masac {
    /// The gradients of one update on `batch` (`B` rows per seed, seed-major) with the actors'
    /// `objective`, from this learner's engine; nothing is stepped.
    ///
    /// # Panics
    /// If the objective imitates and `batch` carries no expert actions, or (host and kernel
    /// engines) the batch's values are not f32.
    pub fn gradients(&mut self, batch: &Batch, objective: Objective) -> Gradients {
        let expert = objective
            .reads_expert()
            .then(|| batch.expert.clone().expect("an imitation batch carries the expert's actions"));
        // The host passes and kernels compute the pure objectives; the anchored sum is autodiff's.
        let engine = if matches!(objective, Objective::Anchored(_)) { GradientEngine::Autodiff } else { self.engine };
        if engine != GradientEngine::Autodiff {
            assert_eq!(batch.obs.dtype(), burn::tensor::DType::F32, "the {engine:?} engine runs on f32 values");
        }
        match engine {
            GradientEngine::Autodiff => self.autodiff_gradients(batch, expert, objective),
            GradientEngine::Host => self.host_gradients(batch, expert),
            GradientEngine::Kernels => self.kernel_gradients(batch, expert),
        }
    }

    /// The values of `grads` by network and layer (`critic layer L weight`, ...; the
    /// temperatures last), read back for the engines' parity tests. Stacked MLPs only.
    ///
    /// # Panics
    /// For the attention networks.
    pub fn gradient_values(&self, grads: &Gradients) -> Vec<(String, Vec<f32>)> {
        let read = |t: Tensor<3>| t.into_data().iter::<f32>().collect::<Vec<f32>>();
        let mut out = Vec::new();
        for (name, net, g) in [("critic", self.critic.mlp(), &grads.critic), ("actor", self.actor.mlp(), &grads.actor)]
        {
            for (l, layer) in net.layers.iter().enumerate() {
                for (part, id) in [("weight", layer.weight.id), ("bias", layer.bias.id)] {
                    let values = g.get::<3>(id).map(read).unwrap_or_default();
                    out.push((format!("{name} layer {l} {part}"), values));
                }
            }
        }
        out.push(("temperature".into(), grads.temperature.clone().into_data().iter::<f32>().collect()));
        out
    }

    /// The autodiff engine: the losses of [`crate::algo::masac`] as tensor ops, differentiated
    /// by burn (every backend and network). Nothing is read back to the host.
    fn autodiff_gradients(&mut self, batch: &Batch, expert: Option<Tensor<2>>, objective: Objective) -> Gradients {
        let (n, s) = (self.n, self.seeds());
        let (critic, critic_losses, q_now, alpha) = self.critic_gradients(batch);
        let logits = self.actor.forward(to_groups(batch.obs.clone(), s).autodiff(), self.layout);
        let logp = log_softmax(logits.clone(), 2); // [S N, B, 5]
        let p = softmax(logits, 2);
        let entropy = (p.clone() * logp.clone()).sum_dim(2).neg().mean_dim(1);
        // Eq. 13, the exact expectation over own actions against the critics' values before
        // their step, and the cross-entropy of the expert's actions: [S N, 1, 1] each.
        let soft = || {
            let q_min = self.min_twin(q_now);
            (p * (logp.clone() * alpha.clone() - q_min)).sum_dim(2).mean_dim(1)
        };
        let cross_entropy = || {
            let expert = expert.expect("the objective reads the expert's actions");
            let labels = to_groups(expert.unsqueeze_dim::<3>(2), s).int().autodiff();
            logp.clone().gather(2, labels).neg().mean_dim(1)
        };
        let actor_losses = match objective {
            Objective::Soft => soft(),
            Objective::Imitate => cross_entropy(),
            Objective::Anchored(weight) => cross_entropy().mul_scalar(weight) + soft(),
        };
        let actor = self.actor.gradients_of_loss(actor_losses.clone().sum());
        let entropy = entropy.reshape([s * n]).without_autodiff(); // [S N]
        let temperature = entropy.clone() - self.target_entropy();
        let stats = UpdateStats {
            critic_loss: per_seed_sum(critic_losses.without_autodiff(), s),
            actor_loss: Some(per_seed_sum(actor_losses.without_autodiff(), s)),
            alpha: Some(per_seed_sum(alpha, s) / n as f32),
            entropy: Some(per_seed_sum(entropy, s) / n as f32),
            epsilon: None,
            q_mean: None,
        };
        Gradients { critic, actor, temperature, stats }
    }

    /// The critics' gradients of the autodiff engine (eqs. 14-15), with the per-critic losses
    /// `[S 2N, 1, 1]`, the critics' values `[S 2N, B, 5]` (constants for the actors) and alpha
    /// `[S N, 1, 1]`.
    fn critic_gradients(&mut self, batch: &Batch) -> (GradientsParams, Tensor<3>, Tensor<3>, Tensor<3>) {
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
        let q_now = q_all.clone().without_autodiff();
        let q = q_all.gather(2, self.twins(own).int().autodiff());
        let critic_losses = (q - self.twins(y).autodiff()).powi_scalar(2).mean_dim(1); // [S 2N, 1, 1]
        let grads = self.critic.gradients_of_loss(critic_losses.clone().sum());
        (grads, critic_losses, q_now, alpha)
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

    /// The host engine: [`crate::algo::kernels::cpu_masac`] computes the gradients of the
    /// losses that the autodiff engine differentiates, every network a job on the cores.
    fn host_gradients(&mut self, batch: &Batch, expert: Option<Tensor<2>>) -> Gradients {
        let (n, s) = (self.n, self.seeds());
        let device = self.others.device();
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
            let expert = expert.map(HostF32::of);
            let host_batch = HostBatch {
                stacking: self.stacking(b),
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
        let target = self.target_entropy();
        let slope = grads.entropy.iter().map(|h| h - target).collect();
        let per_seed = |v: Vec<f32>, scale: f32| {
            let groups = v.len() / s;
            let sums = v.chunks_exact(groups).map(|g| g.iter().sum::<f32>() * scale).collect();
            host::tensor(sums, [s], &device)
        };
        Gradients {
            critic: self.critic.mlp().gradients(grads.critic, &device),
            actor: self.actor.mlp().gradients(grads.actor, &device),
            temperature: host::tensor(slope, [s * n], &device),
            stats: UpdateStats {
                critic_loss: per_seed(grads.critic_losses, 1.0),
                actor_loss: Some(per_seed(grads.actor_losses, 1.0)),
                alpha: Some(per_seed(alpha, 1.0 / n as f32)),
                entropy: Some(per_seed(grads.entropy, 1.0 / n as f32)),
                epsilon: None,
                q_mean: None,
            },
        }
    }

    /// The kernel engine: the passes as CubeCL kernels on the device
    /// ([`crate::algo::kernels::wgpu_masac`]), a few dozen launches with the optimizer steps,
    /// nothing read back.
    #[cfg(fused_kernels)]
    fn kernel_gradients(&mut self, batch: &Batch, expert: Option<Tensor<2>>) -> Gradients {
        use crate::algo::kernels::wgpu_masac::{DeviceBatch, DeviceNets, masac_device_grads};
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
            expert,
        };
        let nets = DeviceNets {
            actor: self.actor.mlp(),
            target_actor: self.target_actor.mlp(),
            critic: self.critic.mlp(),
            target_critic: self.target_critic.mlp(),
        };
        let log_alpha = self.temperature.log_alpha.val().without_autodiff();
        let grads = masac_device_grads(nets, &device_batch, &log_alpha, self.cfg.gamma, self.target_entropy());
        let [critic_loss, actor_loss, alpha, entropy] = grads.stats;
        Gradients {
            critic: self.critic.mlp().gradients_of(grads.critic),
            actor: self.actor.mlp().gradients_of(grads.actor),
            temperature: grads.temperature,
            stats: UpdateStats {
                critic_loss,
                actor_loss: Some(actor_loss),
                alpha: Some(alpha),
                entropy: Some(entropy),
                epsilon: None,
                q_mean: None,
            },
        }
    }

    /// Where the kernels are not built no learner picks their engine ([`GradientEngine::check`]).
    #[cfg(not(fused_kernels))]
    fn kernel_gradients(&mut self, _batch: &Batch, _expert: Option<Tensor<2>>) -> Gradients {
        unreachable!("the kernel engine needs the wgpu kernels")
    }
}
