//! VDN's update's forward and backward passes on host memory for the CPU backends
//! ([`crate::algo::vdn`] has the loss as tensor ops, the reference this is tested against in
//! `tests/cpu_mlp.rs`): the Q networks through [`super::cpu_mlp`], the double-Q target and the
//! TD loss's gradient written out, every network a job on the cores.
//!
//! # Layout
//! UAVs N, B rows, A = 5 actions: per-UAV values `[N, B, ..]`, per-row values `[B, N]`.

use super::cpu_mlp::{
    Activations, MlpParams, StackGrads, action_index, backward_jobs, block, forward_jobs, resize, run_parallel,
};
use crate::env::NUM_ACTIONS;

const A: usize = NUM_ACTIONS;

/// One VDN update's batch on the host.
#[derive(Debug, Clone, Copy)]
pub struct VdnBatch<'a> {
    /// UAVs N.
    pub n: usize,
    /// Rows B.
    pub rows: usize,
    /// `[N, B, D]` observations.
    pub obs: &'a [f32],
    /// `[N, B, D]` next observations.
    pub next_obs: &'a [f32],
    /// `[B, N]` actions (indices as floats).
    pub actions: &'a [f32],
    /// `[B]` team rewards (after any standardisation).
    pub team_reward: &'a [f32],
    /// `[B]` 1 where the episode terminated.
    pub terminated: &'a [f32],
}

/// What a VDN update computes.
#[derive(Debug)]
pub struct VdnGrads {
    /// Of the loss `mean_b (Q_tot - y)^2`.
    pub q: StackGrads,
    /// The loss.
    pub loss: f32,
    /// The mean greedy team value `mean_b sum_i max_a Q_i`.
    pub greedy_total: f32,
}

/// Working memory reused from one update to the next.
#[derive(Debug, Default)]
pub struct VdnWorkspace {
    acts: Vec<Activations>,
    next_acts: Vec<Activations>,
    target_acts: Vec<Activations>,
    q: Vec<f32>,
    next_q: Vec<f32>,
    target_next_q: Vec<f32>,
}

/// One VDN update's gradient and statistics: `y = r + gamma (1 - term) sum_i Q'_i(o'_i,
/// argmax_a Q_i(o'_i, a))`, loss `mean_b (sum_i Q_i(o_i, a_i) - y)^2`.
///
/// # Panics
/// If the slices do not fit the shapes.
pub fn vdn_grads(q: &MlpParams, target_q: &MlpParams, batch: &VdnBatch, gamma: f32, ws: &mut VdnWorkspace) -> VdnGrads {
    let VdnBatch { n, rows: b, .. } = *batch;
    let nets = q.nets();
    for acts in [&mut ws.acts, &mut ws.next_acts, &mut ws.target_acts] {
        acts.resize_with(nets, Activations::default);
    }
    for v in [&mut ws.q, &mut ws.next_q, &mut ws.target_next_q] {
        resize(v, n * b * A);
    }
    let len = q.agents * b * q.d_in();
    {
        let mut jobs = forward_jobs(q, |c| block(batch.obs, c, len), &mut ws.q, &mut ws.acts);
        jobs.extend(forward_jobs(q, |c| block(batch.next_obs, c, len), &mut ws.next_q, &mut ws.next_acts));
        jobs.extend(forward_jobs(
            target_q,
            |c| block(batch.next_obs, c, len),
            &mut ws.target_next_q,
            &mut ws.target_acts,
        ));
        run_parallel(jobs);
    }
    // Per row: the target, the team value of the taken actions and the greedy team value.
    let (mut d_q, mut loss, mut greedy) = (vec![0.0; n * b * A], 0.0, 0.0);
    let inv_b = 1.0 / b as f32;
    let row_of = |values: &[f32], i: usize, r: usize| -> [f32; A] {
        values[(i * b + r) * A..][..A].try_into().expect("A values")
    };
    for r in 0..b {
        let (mut next_total, mut total) = (0.0, 0.0);
        for i in 0..n {
            let best = argmax(&row_of(&ws.next_q, i, r));
            next_total += row_of(&ws.target_next_q, i, r)[best];
            let q_row = row_of(&ws.q, i, r);
            total += q_row[action_index(batch.actions[r * n + i])];
            greedy += q_row[argmax(&q_row)];
        }
        let y = batch.team_reward[r] + next_total * (1.0 - batch.terminated[r]) * gamma;
        let diff = total - y;
        loss += diff * diff;
        for i in 0..n {
            d_q[(i * b + r) * A + action_index(batch.actions[r * n + i])] = 2.0 * diff * inv_b;
        }
    }
    let mut grads = StackGrads::zeros(q);
    let input = |c| block(batch.obs, c, len);
    // The next observations' activations are spent: their buffers are the backward pass's scratch.
    run_parallel(backward_jobs(q, input, &d_q, &ws.acts, &mut ws.next_acts, &mut grads));
    VdnGrads { q: grads, loss: loss * inv_b, greedy_total: greedy * inv_b }
}

/// The index of the first largest value.
fn argmax(row: &[f32; A]) -> usize {
    (1..A).fold(0, |best, a| if row[a] > row[best] { a } else { best })
}
