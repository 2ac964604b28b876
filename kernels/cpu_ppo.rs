//! One PPO minibatch's gradients (MAPPO and IPPO, [`crate::algo::ppo`]) on host memory for the
//! CPU backends: the actor and critic stacks through [`super::cpu_mlp`], the clipped ratio
//! objective, the entropy bonus and the clipped Huber value loss differentiated by hand, every
//! network a job on the cores. [`crate::algo::ppo::Ppo`] has the same losses as tensor ops, the
//! reference this is tested against in `tests/ppo.rs`.
//!
//! # Layout
//! UAVs N, B rows, A = 5 actions: per-UAV values `[N, B, ..]` (a shared network's rows are
//! its agents' blocks one after the other, as [`super::cpu_mlp`] reads them).

use super::cpu_mlp::{
    Activations, MlpParams, StackGrads, action_index, backward_jobs, block, forward_jobs, resize, run_parallel,
};
use crate::env::NUM_ACTIONS;

const A: usize = NUM_ACTIONS;

/// One minibatch on the host, every slice per UAV `[N, B, ..]`.
#[derive(Debug, Clone, Copy)]
pub struct PpoBatch<'a> {
    /// UAVs N.
    pub n: usize,
    /// Rows B.
    pub rows: usize,
    /// `[N, B, D]` observations (the actor's input).
    pub obs: &'a [f32],
    /// `[N, B, Dc]` the critic's input.
    pub critic_in: &'a [f32],
    /// `[N, B]` taken actions (indices as floats).
    pub actions: &'a [f32],
    /// `[N, B]` log-probabilities of the taken actions under the policy that collected them.
    pub old_logp: &'a [f32],
    /// `[N, B]` GAE advantages (normalised here, over the rows that count).
    pub adv: &'a [f32],
    /// `[N, B]` value targets (in the critic's normalised units).
    pub targets: &'a [f32],
    /// `[N, B]` the critic's values when the rollout was collected (normalised units).
    pub old_v: &'a [f32],
    /// `[N, B]` 1 where the UAV still works (the rows that count), else 0.
    pub mask: &'a [f32],
}

/// The loss coefficients of [`crate::algo::ppo::PpoConfig`].
#[derive(Debug, Clone, Copy)]
pub struct PpoCoefs {
    /// Ratio clip epsilon.
    pub clip: f32,
    /// Value clip range (0: no clipping).
    pub value_clip: f32,
    /// Huber delta of the value loss (0: the squared loss `e^2 / 2`).
    pub huber_delta: f32,
    /// Entropy bonus weight.
    pub entropy_coef: f32,
}

impl PpoCoefs {
    /// The value loss of error `e` and its derivative in `e`.
    fn value_loss(&self, e: f32) -> (f32, f32) {
        let d = self.huber_delta;
        if d > 0.0 && e.abs() > d { (d * (e.abs() - 0.5 * d), d * e.signum()) } else { (0.5 * e * e, e) }
    }
}

/// What one minibatch's pass computes.
#[derive(Debug)]
pub struct PpoGrads {
    /// Of the actor loss (clipped surrogate minus the entropy bonus).
    pub actor: StackGrads,
    /// Of the value loss.
    pub critic: StackGrads,
    /// The actor loss.
    pub actor_loss: f32,
    /// The value loss.
    pub value_loss: f32,
    /// The mean policy entropy over the rows that count, nats.
    pub entropy: f32,
}

/// Working memory reused from one minibatch to the next.
#[derive(Debug, Default)]
pub struct PpoWorkspace {
    actor_acts: Vec<Activations>,
    critic_acts: Vec<Activations>,
    actor_scratch: Vec<Activations>,
    critic_scratch: Vec<Activations>,
    logits: Vec<f32>,
    values: Vec<f32>,
    d_logits: Vec<f32>,
    d_values: Vec<f32>,
}

/// One minibatch's gradients and losses, with `M` the rows that count (`sum mask`, at least 1)
/// and `A'` the advantages standardised over them:
/// - actor: `-sum mask min(r A', clip(r, 1 - eps, 1 + eps) A') / M - c sum mask H / M`,
///   `r = exp(log pi(a) - old_logp)`;
/// - critic: `sum mask max(l(y - v), l(y - v_clip)) / M`, `v_clip = old_v + clip(v - old_v,
///   -value_clip, value_clip)` (only `l(y - v)` without value clipping), `l` the Huber loss.
///
/// # Panics
/// If the slices do not fit the shapes.
pub fn ppo_grads(
    actor: &MlpParams,
    critic: &MlpParams,
    batch: &PpoBatch,
    c: &PpoCoefs,
    ws: &mut PpoWorkspace,
) -> PpoGrads {
    let PpoBatch { n, rows: b, .. } = *batch;
    let (nb, na, nc) = (n * b, actor.nets(), critic.nets());
    for (acts, nets) in [(&mut ws.actor_acts, na), (&mut ws.actor_scratch, na)] {
        acts.resize_with(nets, Activations::default);
    }
    for (acts, nets) in [(&mut ws.critic_acts, nc), (&mut ws.critic_scratch, nc)] {
        acts.resize_with(nets, Activations::default);
    }
    resize(&mut ws.logits, nb * A);
    resize(&mut ws.values, nb);
    let (len_a, len_c) = (actor.agents * b * actor.d_in(), critic.agents * b * critic.d_in());
    {
        let mut jobs = forward_jobs(actor, |k| block(batch.obs, k, len_a), &mut ws.logits, &mut ws.actor_acts);
        jobs.extend(forward_jobs(critic, |k| block(batch.critic_in, k, len_c), &mut ws.values, &mut ws.critic_acts));
        run_parallel(jobs);
    }
    // The advantages' mean and population deviation over the rows that count.
    let count: f32 = batch.mask.iter().sum::<f32>().max(1.0);
    let mean = batch.adv.iter().zip(batch.mask).map(|(a, m)| a * m).sum::<f32>() / count;
    let var = batch.adv.iter().zip(batch.mask).map(|(a, m)| (a - mean) * (a - mean) * m).sum::<f32>() / count;
    let scale = 1.0 / (var.sqrt() + 1e-8);
    resize(&mut ws.d_logits, nb * A);
    resize(&mut ws.d_values, nb);
    let (mut pg, mut entropy, mut value_loss) = (0.0, 0.0, 0.0);
    for r in 0..nb {
        let m = batch.mask[r];
        let logits: &[f32; A] = ws.logits[r * A..][..A].try_into().expect("A logits");
        let top = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let z: f32 = logits.iter().map(|l| (l - top).exp()).sum();
        let log_z = z.ln() + top;
        let logp: [f32; A] = std::array::from_fn(|k| logits[k] - log_z);
        let p: [f32; A] = std::array::from_fn(|k| logp[k].exp());
        let h = -(0..A).map(|k| p[k] * logp[k]).sum::<f32>();
        let a = action_index(batch.actions[r]);
        let adv = (batch.adv[r] - mean) * scale;
        let ratio = (logp[a] - batch.old_logp[r]).exp();
        let clipped = ratio.clamp(1.0 - c.clip, 1.0 + c.clip);
        let (s1, s2) = (ratio * adv, clipped * adv);
        pg += m * s1.min(s2);
        entropy += m * h;
        // d(-min(s1, s2)) / d log pi(a): the unclipped branch's where it is the smaller one;
        // the clipped branch is constant where it is smaller (outside the clip range).
        let g_logp = if s1 <= s2 { -adv * ratio } else { 0.0 };
        let w = m / count;
        let d = &mut ws.d_logits[r * A..][..A];
        for k in 0..A {
            let onehot = if k == a { 1.0 } else { 0.0 };
            d[k] = w * (g_logp * (onehot - p[k]) + c.entropy_coef * p[k] * (logp[k] + h));
        }
        // The value loss: the larger of the plain and the clipped one.
        let (v, y, old) = (ws.values[r], batch.targets[r], batch.old_v[r]);
        let (loss, grad) = {
            let (l_plain, g_plain) = c.value_loss(y - v);
            if c.value_clip > 0.0 {
                let delta = v - old;
                let v_clip = old + delta.clamp(-c.value_clip, c.value_clip);
                let (l_clip, g_clip) = c.value_loss(y - v_clip);
                let inside = delta.abs() < c.value_clip;
                if l_plain >= l_clip { (l_plain, -g_plain) } else { (l_clip, if inside { -g_clip } else { 0.0 }) }
            } else {
                (l_plain, -g_plain)
            }
        };
        value_loss += m * loss;
        ws.d_values[r] = w * grad;
    }
    let (mut actor_grads, mut critic_grads) = (StackGrads::zeros(actor), StackGrads::zeros(critic));
    {
        let mut jobs = backward_jobs(
            actor,
            |k| block(batch.obs, k, len_a),
            &ws.d_logits,
            &ws.actor_acts,
            &mut ws.actor_scratch,
            &mut actor_grads,
        );
        jobs.extend(backward_jobs(
            critic,
            |k| block(batch.critic_in, k, len_c),
            &ws.d_values,
            &ws.critic_acts,
            &mut ws.critic_scratch,
            &mut critic_grads,
        ));
        run_parallel(jobs);
    }
    let entropy = entropy / count;
    PpoGrads {
        actor: actor_grads,
        critic: critic_grads,
        actor_loss: -pg / count - c.entropy_coef * entropy,
        value_loss: value_loss / count,
        entropy,
    }
}
