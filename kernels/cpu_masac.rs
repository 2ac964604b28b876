//! The MA-SAC update's forward and backward passes on host memory for the CPU backends
//! ([`crate::algo::masac`] has the losses as tensor ops, the reference this is tested against in
//! `tests/cpu_mlp.rs`): the networks' products through [`super::cpu_mlp`], the softmax policies,
//! the sampled target actions, the critics' inputs, eq. 15's targets and the gradients of eqs.
//! 13-14 written out by hand, every network of a stack a job of its own on the cores. What
//! remains on the tensors is the optimizer step, the temperature and the soft target updates.
//!
//! # Layout
//! Seeds S, UAVs N, B rows per seed, A = 5 actions, stacked as [`super::groups`] describes:
//! per-UAV values `[S N, B, ..]`, the twin critics `[S 2N, B, ..]`, the batch's per-row values
//! seed-major rows `[S B, N]`.

use super::cpu_mlp::{
    Activations, MlpParams, StackGrads, action_index, backward_jobs, block, forward_jobs, resize, run_parallel,
};
use super::groups::Stacking;
use crate::env::NUM_ACTIONS;

const A: usize = NUM_ACTIONS;

/// The four stacks of an MA-SAC learner.
#[derive(Debug, Clone, Copy)]
pub struct MasacNets<'a> {
    /// Online actors (`[S N]` groups).
    pub actor: MlpParams<'a>,
    /// Target actors.
    pub target_actor: MlpParams<'a>,
    /// Online twin critics (`[S 2N]` groups).
    pub critic: MlpParams<'a>,
    /// Target twin critics.
    pub target_critic: MlpParams<'a>,
}

/// One update's batch on the host.
#[derive(Debug, Clone, Copy)]
pub struct HostBatch<'a> {
    /// Seeds S, UAVs N and rows per seed B.
    pub stacking: Stacking,
    /// `[S N, B, D]` observations.
    pub obs: &'a [f32],
    /// `[S N, B, D]` next observations.
    pub next_obs: &'a [f32],
    /// `[S N, B, C]` each UAV's global state (see [`crate::algo::critic_state::StateView::per_uav`]).
    pub state: &'a [f32],
    /// `[S N, B, C]` the same of the next observations.
    pub next_state: &'a [f32],
    /// `[S B, N]` actions (indices as floats).
    pub actions: &'a [f32],
    /// `[S B, N]` rewards (after any standardisation).
    pub reward: &'a [f32],
    /// `[S B]` 1 where the episode terminated.
    pub terminated: &'a [f32],
    /// `[S N B]` uniform values in [0, 1) that draw the target actions, group-major.
    pub uniform: &'a [f32],
    /// `[S B, N]` an expert's actions, which the actors imitate (cross-entropy) instead of
    /// minimizing eq. 13, when given ([`crate::algo::masac::Masac::imitate`]).
    pub expert: Option<&'a [f32]>,
}

/// The scalars of an update.
#[derive(Debug, Clone, Copy)]
pub struct Coefficients<'a> {
    /// `[S N]` entropy temperatures alpha.
    pub alpha: &'a [f32],
    /// Discount gamma.
    pub gamma: f32,
}

/// What an update computes: the gradients of the summed losses and the per-group statistics.
#[derive(Debug)]
pub struct HostGrads {
    /// Of the actors' summed loss (eq. 13, or the imitation's cross-entropy).
    pub actor: StackGrads,
    /// Of the critics' summed loss (eq. 14).
    pub critic: StackGrads,
    /// `[S 2N]` each critic's loss, mean over the rows.
    pub critic_losses: Vec<f32>,
    /// `[S N]` each actor's loss, mean over the rows.
    pub actor_losses: Vec<f32>,
    /// `[S N]` each policy's entropy (nats), mean over the rows.
    pub entropy: Vec<f32>,
}

/// Working memory reused from one update to the next (the activations of every network).
#[derive(Debug, Default)]
pub struct Workspace {
    actor: Vec<Activations>,
    critic: Vec<Activations>,
    actor_scratch: Vec<Activations>,
    critic_scratch: Vec<Activations>,
    logits: Vec<f32>,
    next_logits: Vec<f32>,
    q: Vec<f32>,
    next_q: Vec<f32>,
    x: Vec<f32>,
    next_x: Vec<f32>,
}

/// The input block of critic network `c` of `p` within `[S N, B, C]` (the twins see the same
/// inputs): a block of `p.agents` groups.
fn critic_block(p: &MlpParams, n: usize, c: usize) -> usize {
    let per = n / p.agents; // networks per seed and twin
    (c / (2 * per)) * per + c % per
}

/// One MA-SAC update's gradients and statistics (see [`crate::algo::masac`] for the losses).
///
/// # Panics
/// If the slices do not fit the shapes.
pub fn masac_grads(nets: &MasacNets, batch: &HostBatch, k: Coefficients, ws: &mut Workspace) -> HostGrads {
    let st = batch.stacking;
    let (n, b) = (st.n, st.rows);
    let g = st.uav_groups();
    let (actor_nets, critic_nets) = (nets.actor.nets(), nets.critic.nets());
    let kept = [
        (&mut ws.actor, actor_nets),
        (&mut ws.critic, critic_nets),
        (&mut ws.actor_scratch, actor_nets),
        (&mut ws.critic_scratch, critic_nets),
    ];
    for (acts, count) in kept {
        acts.resize_with(count, Activations::default);
    }
    let d = nets.actor.d_in();
    let (a_rows, c_rows) = (nets.actor.agents * b, nets.critic.agents * b);
    let c_in = nets.critic.d_in();
    resize(&mut ws.logits, g * b * A);
    resize(&mut ws.next_logits, g * b * A);
    resize(&mut ws.q, 2 * g * b * A);
    resize(&mut ws.next_q, 2 * g * b * A);
    critic_input(batch.state, batch.actions, st, &mut ws.x);

    // Phase 1: the online critics and actors (kept for the backward pass) and the target actors.
    {
        let x = &ws.x;
        let critic = &nets.critic;
        let mut jobs =
            forward_jobs(critic, |c| block(x, critic_block(critic, n, c), c_rows * c_in), &mut ws.q, &mut ws.critic);
        jobs.extend(forward_jobs(&nets.actor, |c| block(batch.obs, c, a_rows * d), &mut ws.logits, &mut ws.actor));
        jobs.extend(forward_jobs(
            &nets.target_actor,
            |c| block(batch.next_obs, c, a_rows * d),
            &mut ws.next_logits,
            &mut ws.actor_scratch,
        ));
        run_parallel(jobs);
    }
    // Phase 2: the target actions, then the target critics.
    let (next_p, next_logp) = policy(&ws.next_logits);
    let next_a = sample(&next_p, batch.uniform, st);
    critic_input(batch.next_state, &next_a, st, &mut ws.next_x);
    {
        let x = &ws.next_x;
        let target = &nets.target_critic;
        let input = |c| block(x, critic_block(target, n, c), c_rows * c_in);
        run_parallel(forward_jobs(target, input, &mut ws.next_q, &mut ws.critic_scratch));
    }
    // Eq. 15's targets and the critics' loss gradient (eq. 14).
    let y = targets(&next_p, &next_logp, &ws.next_q, batch, k);
    let (d_q, critic_losses) = critic_loss_grad(&ws.q, &y, batch.actions, st);
    // The actors' loss gradient (eq. 13) against the critics' values before their update.
    let (p, logp) = policy(&ws.logits);
    let q_min = min_twin(&ws.q, st);
    let (d_logits, actor_losses, entropy) = match batch.expert {
        None => actor_loss_grad(&p, &logp, &q_min, k.alpha, b),
        Some(expert) => imitation_loss_grad(&p, &logp, expert, st),
    };

    // Phase 3: every network's backward pass.
    let mut critic_grads = StackGrads::zeros(&nets.critic);
    let mut actor_grads = StackGrads::zeros(&nets.actor);
    {
        let (x, critic) = (&ws.x, &nets.critic);
        let input = |c| block(x, critic_block(critic, n, c), c_rows * c_in);
        let mut jobs = backward_jobs(critic, input, &d_q, &ws.critic, &mut ws.critic_scratch, &mut critic_grads);
        let input = |c| block(batch.obs, c, a_rows * d);
        jobs.extend(backward_jobs(&nets.actor, input, &d_logits, &ws.actor, &mut ws.actor_scratch, &mut actor_grads));
        run_parallel(jobs);
    }
    HostGrads { actor: actor_grads, critic: critic_grads, critic_losses, actor_losses, entropy }
}

/// Softmax probabilities and log-probabilities of logits rows of A values, as burn computes
/// them (`exp(x - max) / sum`, `x - max - ln sum`).
fn policy(logits: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (mut p, mut logp) = (vec![0.0; logits.len()], vec![0.0; logits.len()]);
    for ((row, p), logp) in logits.chunks_exact(A).zip(p.chunks_exact_mut(A)).zip(logp.chunks_exact_mut(A)) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0;
        for (p, &z) in p.iter_mut().zip(row) {
            *p = (z - max).exp();
            sum += *p;
        }
        let log_sum = sum.ln();
        for ((p, logp), &z) in p.iter_mut().zip(logp.iter_mut()).zip(row) {
            *p /= sum;
            *logp = z - max - log_sum;
        }
    }
    (p, logp)
}

/// Actions `[S B, N]` (as floats) drawn from the policies `p` `[S N, B, A]` with the uniform
/// values `u` `[S N B]`: the number of cumulative probabilities below `u` (at most A - 1), as
/// [`crate::algo::nets::sample`] draws.
fn sample(p: &[f32], u: &[f32], st: Stacking) -> Vec<f32> {
    let mut actions = vec![0.0; st.uav_groups() * st.rows];
    for (row, (p, &u)) in p.chunks_exact(A).zip(u).enumerate() {
        let (group, r) = st.group_row_of(row);
        let (s, i) = st.uav_of(group);
        let mut cum = 0.0;
        let below = p
            .iter()
            .filter(|&&p| {
                cum += p;
                cum < u
            })
            .count();
        actions[st.row_uav(s, r, i)] = below.min(A - 1) as f32;
    }
    actions
}

/// The critics' inputs `[S N, B, C + (N - 1) A]`: each UAV's global state `state` `[S N, B,
/// C]` and the one-hot actions of the other UAVs (`actions` `[S B, N]`) in UAV order, as
/// [`crate::algo::nets::state_and_others`] builds them.
fn critic_input(state: &[f32], actions: &[f32], st: Stacking, x: &mut Vec<f32>) {
    let rows = st.uav_groups() * st.rows;
    let c = state.len() / rows;
    let width = c + (st.n - 1) * A;
    x.clear();
    x.resize(rows * width, 0.0);
    for (row, (x, state)) in x.chunks_exact_mut(width).zip(state.chunks_exact(c)).enumerate() {
        let (group, r) = st.group_row_of(row);
        let (s, i) = st.uav_of(group);
        x[..c].copy_from_slice(state);
        let acts = &actions[st.row_uav(s, r, 0)..][..st.n];
        for (slot, (_, &a)) in acts.iter().enumerate().filter(|&(j, _)| j != i).enumerate() {
            x[c + slot * A + action_index(a)] = 1.0;
        }
    }
}

/// The smaller twin `[S N, B, A]` of critic values `[S 2N, B, A]`.
fn min_twin(q: &[f32], st: Stacking) -> Vec<f32> {
    let per = st.n * st.rows * A;
    let mut out = Vec::with_capacity(st.seeds * per);
    for seed in q.chunks_exact(2 * per) {
        let (q1, q2) = seed.split_at(per);
        out.extend(q1.iter().zip(q2).map(|(&a, &b)| a.min(b)));
    }
    out
}

/// Eq. 15's targets `[S N, B]`: `r + gamma (1 - term) sum_a p'(a) [min_k Q'_k(a) - alpha log p'(a)]`.
fn targets(next_p: &[f32], next_logp: &[f32], next_q: &[f32], batch: &HostBatch, k: Coefficients) -> Vec<f32> {
    let st = batch.stacking;
    let next_min = min_twin(next_q, st);
    let rows = next_p.chunks_exact(A).zip(next_logp.chunks_exact(A)).zip(next_min.chunks_exact(A));
    rows.enumerate()
        .map(|(row, ((p, logp), q))| {
            let (group, r) = st.group_row_of(row);
            let (s, i) = st.uav_of(group);
            let alpha = k.alpha[group];
            let v: f32 = p.iter().zip(logp).zip(q).map(|((&p, &logp), &q)| p * (q - logp * alpha)).sum();
            let not_term = 1.0 - batch.terminated[st.row(s, r)];
            batch.reward[st.row_uav(s, r, i)] + v * not_term * k.gamma
        })
        .collect()
}

/// The gradient `[S 2N, B, A]` of the critics' summed loss `sum_g mean_b (Q_g(a_own) - y)^2`
/// with respect to their outputs `q`, and each critic's loss `[S 2N]`.
fn critic_loss_grad(q: &[f32], y: &[f32], actions: &[f32], st: Stacking) -> (Vec<f32>, Vec<f32>) {
    let mut d_q = vec![0.0; q.len()];
    let mut losses = vec![0.0; 2 * st.uav_groups()];
    let inv_b = 1.0 / st.rows as f32;
    for (row, (q, d_q)) in q.chunks_exact(A).zip(d_q.chunks_exact_mut(A)).enumerate() {
        let (group, r) = st.group_row_of(row);
        let (s, i) = st.critic_of(group);
        let own = action_index(actions[st.row_uav(s, r, i)]);
        let diff = q[own] - y[st.group_row(st.uav_group(s, i), r)];
        losses[group] += diff * diff;
        d_q[own] = 2.0 * diff * inv_b;
    }
    losses.iter_mut().for_each(|l| *l *= inv_b);
    (d_q, losses)
}

/// The gradient `[S N, B, A]` of the actors' summed cross-entropy `sum_g mean_b -log p(a_expert)`
/// with respect to their logits (`p - onehot(a_expert)` per row), each actor's loss `[S N]` and
/// each policy's entropy `[S N]`.
fn imitation_loss_grad(p: &[f32], logp: &[f32], expert: &[f32], st: Stacking) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut d_logits = vec![0.0; p.len()];
    let (mut losses, mut entropy) = (vec![0.0; st.uav_groups()], vec![0.0; st.uav_groups()]);
    let inv_b = 1.0 / st.rows as f32;
    let rows = p.chunks_exact(A).zip(logp.chunks_exact(A)).zip(d_logits.chunks_exact_mut(A));
    for (row, ((p, logp), d)) in rows.enumerate() {
        let (group, r) = st.group_row_of(row);
        let (s, i) = st.uav_of(group);
        let label = action_index(expert[st.row_uav(s, r, i)]);
        for (a, (d, &p)) in d.iter_mut().zip(p).enumerate() {
            *d = (p - f32::from(a == label)) * inv_b;
        }
        losses[group] -= logp[label];
        entropy[group] -= p.iter().zip(logp).map(|(&p, &l)| p * l).sum::<f32>();
    }
    losses.iter_mut().chain(entropy.iter_mut()).for_each(|v| *v *= inv_b);
    (d_logits, losses, entropy)
}

/// The gradient `[S N, B, A]` of the actors' summed loss `sum_g mean_b sum_a p(a) [alpha log
/// p(a) - min_k Q_k(a)]` with respect to their logits (`p_c (f_c - L)` per row, with `f = alpha
/// log p - Q` and `L = sum_a p f`), each actor's loss `[S N]` and each policy's entropy `[S N]`.
fn actor_loss_grad(p: &[f32], logp: &[f32], q_min: &[f32], alpha: &[f32], b: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let groups = alpha.len();
    let mut d_logits = vec![0.0; p.len()];
    let (mut losses, mut entropy) = (vec![0.0; groups], vec![0.0; groups]);
    let inv_b = 1.0 / b as f32;
    let rows = p.chunks_exact(A).zip(logp.chunks_exact(A)).zip(q_min.chunks_exact(A)).zip(d_logits.chunks_exact_mut(A));
    for (row, (((p, logp), q), d)) in rows.enumerate() {
        let group = row / b;
        let alpha = alpha[group];
        let mut f = [0.0; A];
        for (f, (&logp, &q)) in f.iter_mut().zip(logp.iter().zip(q)) {
            *f = logp * alpha - q;
        }
        let loss: f32 = p.iter().zip(&f).map(|(&p, &f)| p * f).sum();
        for ((d, &p), &f) in d.iter_mut().zip(p).zip(&f) {
            *d = p * (f - loss) * inv_b;
        }
        losses[group] += loss;
        entropy[group] -= p.iter().zip(logp).map(|(&p, &l)| p * l).sum::<f32>();
    }
    losses.iter_mut().chain(entropy.iter_mut()).for_each(|v| *v *= inv_b);
    (d_logits, losses, entropy)
}
