//! Fused environment step for CPU backends: one plain-Rust pass over flat slices.
//!
//! Computes exactly what the tensor-op reference (`src/env/tensor_step.rs`) computes, with the
//! same formulas in the same order, and is tested against it (`tests/kernel_vs_tensor.rs`).
//! The task model itself is documented on [`crate::env`].

use crate::env::params::{ACTION_DIRS, EnvParams, NUM_INFO, NUM_TERMS, RewardKind};
use crate::env::state::HostState;

/// Guards divisions by a squared length that may be zero (a UAV that does not move).
pub const EPS: f32 = 1e-9;

/// Host-side outputs of one step for E environments (shapes as in [`crate::env::StepOutput`]).
#[derive(Debug, Clone, Default)]
pub struct HostStepOut {
    /// Observations after auto-reset `[E, N, D]`.
    pub obs: Vec<f32>,
    /// Observations before auto-reset `[E, N, D]`.
    pub next_obs: Vec<f32>,
    /// Total reward `[E, N]`.
    pub reward: Vec<f32>,
    /// Reward terms `[E, N, 4]`: R_F, R_L, R_c, E_com (J).
    pub terms: Vec<f32>,
    /// 1 where the episode ended this step `[E]`.
    pub done: Vec<f32>,
    /// 1 where it ended by termination (all tasks done or no UAV left), not the step limit `[E]`.
    pub terminated: Vec<f32>,
    /// Finished-episode info `[E, 5]` (valid where `done`).
    pub episode: Vec<f32>,
}

impl HostStepOut {
    /// Buffers sized for `n_envs` environments.
    pub fn new(p: &EnvParams, n_envs: usize) -> Self {
        let (n, d) = (p.n_uavs, p.obs_dim());
        Self {
            obs: vec![0.0; n_envs * n * d],
            next_obs: vec![0.0; n_envs * n * d],
            reward: vec![0.0; n_envs * n],
            terms: vec![0.0; n_envs * n * NUM_TERMS],
            done: vec![0.0; n_envs],
            terminated: vec![0.0; n_envs],
            episode: vec![0.0; n_envs * NUM_INFO],
        }
    }

    /// Sizes every buffer for `n_envs` environments of `p` (a buffer taken away comes back
    /// zeroed; one of the right size is kept as it is).
    pub fn fit(&mut self, p: &EnvParams, n_envs: usize) {
        let (n, d) = (p.n_uavs, p.obs_dim());
        for (buf, len) in [
            (&mut self.obs, n_envs * n * d),
            (&mut self.next_obs, n_envs * n * d),
            (&mut self.reward, n_envs * n),
            (&mut self.terms, n_envs * n * NUM_TERMS),
            (&mut self.done, n_envs),
            (&mut self.terminated, n_envs),
            (&mut self.episode, n_envs * NUM_INFO),
        ] {
            buf.resize(len, 0.0);
        }
    }
}

/// Distance from point `q` to the segment `a -> b`.
#[inline]
pub fn segment_point_dist(a: [f32; 2], b: [f32; 2], q: [f32; 2]) -> f32 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let w = [q[0] - a[0], q[1] - a[1]];
    let t = ((w[0] * d[0] + w[1] * d[1]) / (d[0] * d[0] + d[1] * d[1] + EPS)).clamp(0.0, 1.0);
    let c = [a[0] + t * d[0] - q[0], a[1] + t * d[1] - q[1]];
    (c[0] * c[0] + c[1] * c[1]).sqrt()
}

/// Closest approach within one step of two points moving linearly, given the start offset
/// `r0 = p_i - p_j` and the change of that offset `dr` over the step.
#[inline]
pub fn closest_approach(r0: [f32; 2], dr: [f32; 2]) -> f32 {
    let t = (-(r0[0] * dr[0] + r0[1] * dr[1]) / (dr[0] * dr[0] + dr[1] * dr[1] + EPS)).clamp(0.0, 1.0);
    let c = [r0[0] + t * dr[0], r0[1] + t * dr[1]];
    (c[0] * c[0] + c[1] * c[1]).sqrt()
}

/// Greedy matching of working UAVs to open tasks: repeatedly the closest remaining (UAV, task)
/// pair, the lowest `i * M + j` on ties, until no UAV or no task is left. Writes each UAV's
/// distance to its matched task into `dist` `[N]` (0 for a UAV without one); `cost` is scratch
/// of `N * M`. Positions are one environment's `[N, 2]` and `[M, 2]`.
pub fn greedy_match_dist(
    pos: &[f32],
    free: &[f32],
    tasks: &[f32],
    open: &[f32],
    cost: &mut Vec<f32>,
    dist: &mut [f32],
) {
    let (n, m) = (free.len(), open.len());
    cost.clear();
    for i in 0..n {
        let (x, y) = (pos[2 * i], pos[2 * i + 1]);
        cost.extend((0..m).map(|j| {
            if free[i] != 0.0 && open[j] != 0.0 {
                ((tasks[2 * j] - x).powi(2) + (tasks[2 * j + 1] - y).powi(2)).sqrt()
            } else {
                f32::INFINITY
            }
        }));
    }
    dist.fill(0.0);
    for _ in 0..n.min(m) {
        let (best, at) =
            cost.iter().enumerate().fold((f32::INFINITY, 0), |b, (at, &c)| if c < b.0 { (c, at) } else { b });
        if !best.is_finite() {
            break;
        }
        let (i, j) = (at / m, at % m);
        dist[i] = best;
        cost[i * m..(i + 1) * m].fill(f32::INFINITY);
        for row in cost.chunks_exact_mut(m) {
            row[j] = f32::INFINITY;
        }
    }
}

/// Writes the observations of environment `e` into `out` (`[N, D]`).
pub fn observe(p: &EnvParams, s: &HostState, e: usize, out: &mut [f32]) {
    let (n, m, k) = (p.n_uavs, p.n_tasks, p.n_obstacles);
    let d = p.obs_dim();
    let inv_l = 1.0 / p.arena;
    let inv_v = 1.0 / p.max_speed;
    let pos = &s.pos[e * n * 2..(e + 1) * n * 2];
    let vel = &s.vel[e * n * 2..(e + 1) * n * 2];
    let tasks = &s.task_pos[e * m * 2..(e + 1) * m * 2];
    let open = &s.task_open[e * m..(e + 1) * m];
    let obst = &s.obstacles[e * k * 3..(e + 1) * k * 3];
    let crashed = &s.crashed[e * n..(e + 1) * n];
    let base = &s.base[e * 2..e * 2 + 2];
    for i in 0..n {
        let o = &mut out[i * d..(i + 1) * d];
        let (x, y) = (pos[2 * i], pos[2 * i + 1]);
        o[0] = x * inv_l;
        o[1] = y * inv_l;
        o[2] = vel[2 * i] * inv_v;
        o[3] = vel[2 * i + 1] * inv_v;
        o[4] = s.free[e * n + i];
        o[5] = crashed[i];
        let mut c = 6;
        for j in 0..m {
            o[c] = (tasks[2 * j] - x) * inv_l;
            o[c + 1] = (tasks[2 * j + 1] - y) * inv_l;
            o[c + 2] = open[j];
            c += 3;
        }
        for j in (0..n).filter(|&j| j != i) {
            let (dx, dy) = (pos[2 * j] - x, pos[2 * j + 1] - y);
            let sensed = (1.0 - crashed[j]) * f32::from((dx * dx + dy * dy).sqrt() <= p.sensing);
            o[c] = dx * inv_l * sensed;
            o[c + 1] = dy * inv_l * sensed;
            if p.neighbour_state {
                o[c + 2] = vel[2 * j] * inv_v * sensed;
                o[c + 3] = vel[2 * j + 1] * inv_v * sensed;
                o[c + 4] = s.free[e * n + j] * sensed;
                c += 3;
            }
            o[c + 2] = sensed;
            c += 3;
        }
        for q in 0..k {
            let (dx, dy, r) = (obst[3 * q] - x, obst[3 * q + 1] - y, obst[3 * q + 2]);
            let sensed = f32::from((dx * dx + dy * dy).sqrt() - (r + p.buffer) <= p.sensing);
            o[c] = dx * inv_l * sensed;
            o[c + 1] = dy * inv_l * sensed;
            o[c + 2] = (r + p.buffer) * inv_l * sensed;
            o[c + 3] = sensed;
            c += 4;
        }
        let (bx, by) = (x - base[0], y - base[1]);
        o[c] = (bx * bx + by * by + p.altitude * p.altitude).sqrt() * inv_l;
        o[c + 1] = s.steps[e] / p.max_steps as f32;
    }
}

/// Scratch space reused across steps (no allocation in the hot loop).
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    new_pos: Vec<f32>,
    crash_now: Vec<f32>,
    claim: Vec<usize>,
    claim_dist: Vec<f32>,
    bound_now: Vec<f32>,
    free0: Vec<f32>,
    match_cost: Vec<f32>,
    match_dist: Vec<f32>,
    phi0: Vec<f32>,
}

/// Advances every environment one step with `actions` `[E, N]` (values 0..5; any other value
/// coasts: no thrust, no brake), filling `out`. Finished environments are reset from
/// `next_layout(e)` after their final observation is written to `out.next_obs`; where it
/// gives `None` the ended episode stays as it is (no auto-reset) and `out.obs` is its final
/// observation.
pub fn step(
    p: &EnvParams,
    s: &mut HostState,
    actions: &[i64],
    out: &mut HostStepOut,
    scratch: &mut Scratch,
    mut next_layout: impl FnMut(usize, &HostState) -> Option<Vec<f32>>,
) {
    let (n, m, k) = (p.n_uavs, p.n_tasks, p.n_obstacles);
    let d = p.obs_dim();
    scratch.new_pos.resize(n * 2, 0.0);
    scratch.crash_now.resize(n, 0.0);
    scratch.claim.resize(n, usize::MAX);
    scratch.claim_dist.resize(n, f32::INFINITY);
    scratch.bound_now.resize(n, 0.0);
    scratch.free0.resize(n, 0.0);
    scratch.match_dist.resize(n, 0.0);
    scratch.phi0.resize(n, 0.0);
    let dv = p.accel * p.dt;
    for e in 0..s.n_envs {
        let un = e * n;
        // 0. The shaping potential of the state the step leaves (assignment kind).
        if p.reward_kind == RewardKind::Assignment {
            greedy_match_dist(
                &s.pos[un * 2..(un + n) * 2],
                &s.free[un..un + n],
                &s.task_pos[e * m * 2..(e + 1) * m * 2],
                &s.task_open[e * m..(e + 1) * m],
                &mut scratch.match_cost,
                &mut scratch.match_dist,
            );
            for i in 0..n {
                scratch.phi0[i] = -p.distance_scale * scratch.match_dist[i];
            }
        }
        // 1. Dynamics of working UAVs.
        for i in 0..n {
            let a = actions[un + i];
            let dir = usize::try_from(a).ok().and_then(|a| ACTION_DIRS.get(a)).copied().unwrap_or([0.0, 0.0]);
            let keep = usize::try_from(a).map(|a| p.keep_of(a)).unwrap_or(p.keep);
            let f = s.free[un + i];
            let vx = s.vel[2 * (un + i)] * keep + dir[0] * dv;
            let vy = s.vel[2 * (un + i) + 1] * keep + dir[1] * dv;
            let speed = (vx * vx + vy * vy).sqrt();
            let scale = (p.max_speed / speed.max(EPS)).min(1.0) * f;
            let (vx, vy) = (vx * scale, vy * scale);
            s.vel[2 * (un + i)] = vx;
            s.vel[2 * (un + i) + 1] = vy;
            scratch.new_pos[2 * i] = (s.pos[2 * (un + i)] + vx * p.dt).clamp(0.0, p.arena);
            scratch.new_pos[2 * i + 1] = (s.pos[2 * (un + i) + 1] + vy * p.dt).clamp(0.0, p.arena);
        }
        let pos0 = &s.pos[un * 2..(un + n) * 2];
        let np = &scratch.new_pos;
        let obst = &s.obstacles[e * k * 3..(e + 1) * k * 3];
        let tasks = &s.task_pos[e * m * 2..(e + 1) * m * 2];
        // 2. Crashes along each UAV's path: obstacles, then other alive UAVs.
        for i in 0..n {
            let alive = 1.0 - s.crashed[un + i];
            let a = [pos0[2 * i], pos0[2 * i + 1]];
            let b = [np[2 * i], np[2 * i + 1]];
            let hit_obstacle =
                (0..k).any(|q| segment_point_dist(a, b, [obst[3 * q], obst[3 * q + 1]]) < obst[3 * q + 2]);
            let hit_uav = (0..n).filter(|&j| j != i).any(|j| {
                let r0 = [a[0] - pos0[2 * j], a[1] - pos0[2 * j + 1]];
                let dr = [(b[0] - a[0]) - (np[2 * j] - pos0[2 * j]), (b[1] - a[1]) - (np[2 * j + 1] - pos0[2 * j + 1])];
                s.crashed[un + j] == 0.0 && closest_approach(r0, dr) < p.uav_crash
            });
            scratch.crash_now[i] = alive * f32::from(hit_obstacle || hit_uav);
        }
        // 3. Task binding: each working UAV claims the nearest open task its path reached; each
        //    claimed task goes to its nearest claimant (lowest index on ties).
        for i in 0..n {
            scratch.claim[i] = usize::MAX;
            scratch.claim_dist[i] = f32::INFINITY;
            scratch.bound_now[i] = 0.0;
            if s.free[un + i] == 0.0 || scratch.crash_now[i] != 0.0 {
                continue;
            }
            let a = [pos0[2 * i], pos0[2 * i + 1]];
            let b = [np[2 * i], np[2 * i + 1]];
            for j in 0..m {
                let dist = segment_point_dist(a, b, [tasks[2 * j], tasks[2 * j + 1]]);
                if s.task_open[e * m + j] != 0.0 && dist <= p.task_radius && dist < scratch.claim_dist[i] {
                    scratch.claim[i] = j;
                    scratch.claim_dist[i] = dist;
                }
            }
        }
        for j in 0..m {
            let winner = (0..n).filter(|&i| scratch.claim[i] == j).fold(None, |best: Option<usize>, i| match best {
                Some(w) if scratch.claim_dist[w] <= scratch.claim_dist[i] => Some(w),
                _ => Some(i),
            });
            if let Some(w) = winner {
                scratch.bound_now[w] = 1.0;
                s.bound_task[un + w] = j as f32;
                s.task_open[e * m + j] = 0.0;
            }
        }
        // 4. Commit positions and statuses.
        scratch.free0.copy_from_slice(&s.free[un..un + n]);
        let free0 = &scratch.free0;
        for i in 0..n {
            s.pos[2 * (un + i)] = np[2 * i];
            s.pos[2 * (un + i) + 1] = np[2 * i + 1];
            s.crashed[un + i] = s.crashed[un + i].max(scratch.crash_now[i]);
            s.free[un + i] *= (1.0 - scratch.crash_now[i]) * (1.0 - scratch.bound_now[i]);
            if s.free[un + i] == 0.0 {
                s.vel[2 * (un + i)] = 0.0;
                s.vel[2 * (un + i) + 1] = 0.0;
            }
        }
        // 5. Rewards (eq. 8, or the team and shaping forms of `reward.kind`) at the new positions.
        let open = &s.task_open[e * m..(e + 1) * m];
        let base = [s.base[2 * e], s.base[2 * e + 1]];
        let free = &s.free[un..un + n];
        let pos = &s.pos[un * 2..(un + n) * 2];
        let dist = |i: usize, j: usize| {
            ((tasks[2 * j] - pos[2 * i]).powi(2) + (tasks[2 * j + 1] - pos[2 * i + 1]).powi(2)).sqrt()
        };
        let (mut team_f, mut team_l) = (0.0, 0.0);
        match p.reward_kind {
            RewardKind::Nearest => {}
            RewardKind::Coverage => {
                let covered: f32 = (0..m)
                    .filter(|&j| open[j] != 0.0)
                    .map(|j| (0..n).filter(|&i| free[i] != 0.0).map(|i| dist(i, j)).fold(f32::INFINITY, f32::min))
                    .filter(|d| d.is_finite())
                    .sum();
                let completed: f32 = scratch.bound_now.iter().sum();
                team_f = p.task_reward * completed / n as f32;
                team_l = -p.distance_scale * covered / n as f32;
            }
            RewardKind::Assignment => {
                greedy_match_dist(pos, free, tasks, open, &mut scratch.match_cost, &mut scratch.match_dist);
            }
        }
        let mut team = 0.0;
        let mut energy = 0.0;
        for i in 0..n {
            let (x, y) = (pos[2 * i], pos[2 * i + 1]);
            let (r_f, r_l) = match p.reward_kind {
                RewardKind::Nearest => {
                    let nearest = (0..m).filter(|&j| open[j] != 0.0).map(|j| dist(i, j)).fold(f32::INFINITY, f32::min);
                    let r_l = if nearest.is_finite() { -p.distance_scale * nearest * free[i] } else { 0.0 };
                    (p.task_reward * scratch.bound_now[i], r_l)
                }
                RewardKind::Coverage => (team_f, team_l),
                RewardKind::Assignment => {
                    let phi1 = -p.distance_scale * scratch.match_dist[i];
                    (p.task_reward * scratch.bound_now[i], p.shaping_discount * phi1 - scratch.phi0[i])
                }
            };
            let buffer: f32 = (0..k)
                .map(|q| {
                    let dist = ((obst[3 * q] - x).powi(2) + (obst[3 * q + 1] - y).powi(2)).sqrt();
                    p.buffer_intrusion(dist, obst[3 * q + 2])
                })
                .sum();
            let safety: f32 = (0..n)
                .filter(|&j| j != i && s.crashed[un + j] == 0.0)
                .map(|j| {
                    let dist = ((s.pos[2 * (un + j)] - x).powi(2) + (s.pos[2 * (un + j) + 1] - y).powi(2)).sqrt();
                    p.safety_intrusion(dist)
                })
                .sum();
            let r_c = -free0[i] * (p.buffer_penalty * buffer + p.safety_penalty * safety)
                - p.crash_penalty * scratch.crash_now[i];
            let e_com = free0[i] * p.transmit_power(x - base[0], y - base[1]) * p.dt;
            let total = r_f + r_l + r_c - p.energy_weight * e_com;
            out.reward[un + i] = total;
            let t = &mut out.terms[(un + i) * NUM_TERMS..(un + i + 1) * NUM_TERMS];
            t.copy_from_slice(&[r_f, r_l, r_c, e_com]);
            team += total;
            energy += e_com;
        }
        // 6. Episode bookkeeping, final observation, auto-reset.
        s.steps[e] += 1.0;
        s.ep_return[e] += team;
        s.ep_energy[e] += energy;
        let any_open = open.iter().any(|&o| o != 0.0);
        let any_free = s.free[un..un + n].iter().any(|&f| f != 0.0);
        let terminated = !any_open || !any_free;
        let done = terminated || s.steps[e] >= p.max_steps as f32;
        out.terminated[e] = f32::from(terminated);
        out.done[e] = f32::from(done);
        let info = &mut out.episode[e * NUM_INFO..(e + 1) * NUM_INFO];
        info[0] = open.iter().map(|&o| 1.0 - o).sum();
        info[1] = s.crashed[un..un + n].iter().sum();
        info[2] = s.ep_energy[e];
        info[3] = s.steps[e];
        info[4] = s.ep_return[e];
        observe(p, s, e, &mut out.next_obs[un * d..(un + n) * d]);
        let reset = if done { next_layout(e, s) } else { None };
        if let Some(row) = reset {
            s.resets[e] += 1;
            s.load_layout(p, e, &row);
            observe(p, s, e, &mut out.obs[un * d..(un + n) * d]);
        } else {
            let (src, dst) = (&out.next_obs[un * d..(un + n) * d], un * d);
            out.obs[dst..dst + n * d].copy_from_slice(src);
        }
    }
}
