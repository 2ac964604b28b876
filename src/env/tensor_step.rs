//! The environment step as batched burn tensor ops: device-generic (wgpu, ndarray, flex), no
//! per-environment or per-UAV Rust loop and no host read-back.
//!
//! This is the reference implementation of the task model; the fused CPU kernel
//! (`kernels/cpu_step.rs`) computes the same numbers and is tested against it. Formulas are
//! written in the kernel's order so both round alike.

use burn::tensor::{Device, Int, Tensor, TensorData};

use super::StepOutput;
use super::params::{ACTION_DIRS, EnvParams, HOVER, NUM_ACTIONS, RewardKind};
use super::state::HostState;
use crate::env::kernels::cpu_step::EPS;

/// Stands for "no candidate" in masked minimum searches.
const BIG: f32 = 1.0e30;

/// Device-resident state of E environments (shapes as in [`HostState`]).
#[derive(Debug, Clone)]
pub struct TensorState {
    /// `[E, N, 2]` positions.
    pub pos: Tensor<3>,
    /// `[E, N, 2]` velocities.
    pub vel: Tensor<3>,
    /// `[E, N]` 1 while working.
    pub free: Tensor<2>,
    /// `[E, N]` 1 once crashed.
    pub crashed: Tensor<2>,
    /// `[E, N]` completed task index or -1.
    pub bound_task: Tensor<2>,
    /// `[E, M, 2]` task points.
    pub task_pos: Tensor<3>,
    /// `[E, M]` 1 while open.
    pub task_open: Tensor<2>,
    /// `[E, K, 3]` obstacles (x, y, r).
    pub obstacles: Tensor<3>,
    /// `[E, 2]` base station.
    pub base: Tensor<2>,
    /// `[E]` steps in the episode.
    pub steps: Tensor<1>,
    /// `[E]` team return so far.
    pub ep_return: Tensor<1>,
    /// `[E]` team energy so far, J.
    pub ep_energy: Tensor<1>,
    /// `[E]` reset counters.
    pub resets: Tensor<1, Int>,
    /// `[E, F]` current layout rows.
    pub layouts: Tensor<2>,
}

/// Constant tensors built once per environment batch.
#[derive(Debug, Clone)]
pub struct StepConsts {
    /// `[5, 3]` per action: thrust x, thrust y, keep - keep_moving.
    action_table: Tensor<2>,
    /// `[1, 1, 5]` action indices.
    action_ids: Tensor<3, Int>,
    /// `[1, 1, M]` task indices (float, for the bound-task index).
    task_ids: Tensor<3>,
    /// `[1, 1, M]` task indices.
    task_ids_int: Tensor<3, Int>,
    /// `[1, N, 1]` UAV indices.
    uav_ids_int: Tensor<3, Int>,
    /// `[1, N, N]` 1 off the diagonal.
    off_diag: Tensor<3>,
    /// `[N (N - 1)]` flat indices `i * N + j`, `j != i`, of the other UAVs.
    others: Tensor<1, Int>,
}

impl StepConsts {
    /// Builds the constants on `device`.
    pub fn new(p: &EnvParams, device: &Device) -> Self {
        let (n, m) = (p.n_uavs, p.n_tasks);
        let mut table = Vec::with_capacity(NUM_ACTIONS * 3);
        for (a, dir) in ACTION_DIRS.iter().enumerate() {
            let dk = if a == HOVER { p.keep_hover - p.keep } else { 0.0 };
            table.extend_from_slice(&[dir[0], dir[1], dk]);
        }
        let off: Vec<f32> = (0..n * n).map(|x| f32::from(x / n != x % n)).collect();
        let others: Vec<i64> = (0..n * n).filter(|x| x / n != x % n).map(|x| x as i64).collect();
        Self {
            action_table: Tensor::from_data(TensorData::new(table, [NUM_ACTIONS, 3]), device),
            action_ids: Tensor::<1, Int>::arange(0..NUM_ACTIONS as i64, device).reshape([1, 1, NUM_ACTIONS]),
            task_ids: Tensor::<1, Int>::arange(0..m as i64, device).float().reshape([1, 1, m]),
            task_ids_int: Tensor::<1, Int>::arange(0..m as i64, device).reshape([1, 1, m]),
            uav_ids_int: Tensor::<1, Int>::arange(0..n as i64, device).reshape([1, n, 1]),
            off_diag: Tensor::from_data(TensorData::new(off, [1, n, n]), device),
            others: Tensor::from_data(TensorData::new(others, [n * (n - 1)]), device),
        }
    }
}

impl TensorState {
    /// Uploads a host state.
    pub fn from_host(p: &EnvParams, s: &HostState, device: &Device) -> Self {
        let (e, n, m, k) = (s.n_envs, p.n_uavs, p.n_tasks, p.n_obstacles);
        let t3 = |v: &[f32], a: usize, b: usize| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [e, a, b]), device);
        let t2 = |v: &[f32], a: usize| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [e, a]), device);
        let t1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [e]), device);
        let resets: Vec<i64> = s.resets.iter().map(|&r| r as i64).collect();
        Self {
            pos: t3(&s.pos, n, 2),
            vel: t3(&s.vel, n, 2),
            free: t2(&s.free, n),
            crashed: t2(&s.crashed, n),
            bound_task: t2(&s.bound_task, n),
            task_pos: t3(&s.task_pos, m, 2),
            task_open: t2(&s.task_open, m),
            obstacles: t3(&s.obstacles, k, 3),
            base: t2(&s.base, 2),
            steps: t1(&s.steps),
            ep_return: t1(&s.ep_return),
            ep_energy: t1(&s.ep_energy),
            resets: Tensor::from_data(TensorData::new(resets, [e]), device),
            layouts: t2(&s.layouts, p.layout_len()),
        }
    }

    /// Reads the state back to the host.
    pub fn to_host(&self) -> HostState {
        let v = |t: Tensor<3>| t.try_into_vec_as::<f32>().expect("env state reads back");
        let v2 = |t: Tensor<2>| t.try_into_vec_as::<f32>().expect("env state reads back");
        let v1 = |t: Tensor<1>| t.try_into_vec_as::<f32>().expect("env state reads back");
        HostState {
            n_envs: self.pos.dims()[0],
            pos: v(self.pos.clone()),
            vel: v(self.vel.clone()),
            free: v2(self.free.clone()),
            crashed: v2(self.crashed.clone()),
            bound_task: v2(self.bound_task.clone()),
            task_pos: v(self.task_pos.clone()),
            task_open: v2(self.task_open.clone()),
            obstacles: v(self.obstacles.clone()),
            base: v2(self.base.clone()),
            steps: v1(self.steps.clone()),
            ep_return: v1(self.ep_return.clone()),
            ep_energy: v1(self.ep_energy.clone()),
            resets: self
                .resets
                .clone()
                .try_into_vec_as::<i64>()
                .expect("env state reads back")
                .into_iter()
                .map(|r| r as u64)
                .collect(),
            layouts: v2(self.layouts.clone()),
        }
    }
}

/// Euclidean norm over the last axis (of size 2), keeping it as size 1.
fn norm<const D: usize>(t: Tensor<D>) -> Tensor<D> {
    (t.clone() * t).sum_dim(D - 1).sqrt()
}

/// Distance from points `q` `[E, 1, Q, 2]` to segments `a -> b` `[E, N, 1, 2]`: `[E, N, Q]`.
fn segment_point_dist(a: Tensor<4>, b: Tensor<4>, q: Tensor<4>) -> Tensor<3> {
    let d = b - a.clone();
    let w = q.clone() - a.clone();
    let t = ((w * d.clone()).sum_dim(3) / ((d.clone() * d.clone()).sum_dim(3) + EPS)).clamp(0.0, 1.0);
    let c = a + t * d - q;
    norm(c).squeeze_dim(3)
}

/// Distances `[E, N, M]` from each UAV at `pos` `[E, N, 2]` to each task.
fn task_distances(pos: Tensor<3>, task_pos: Tensor<3>) -> Tensor<3> {
    norm(task_pos.unsqueeze_dim::<4>(1) - pos.unsqueeze_dim::<4>(2)).squeeze_dim::<3>(3)
}

/// The greedy matching of `cpu_step::greedy_match_dist` as tensor ops: each UAV's distance to
/// its matched task `[E, N]` (0 without one), from positions, working flags and open flags.
fn greedy_match_dist(
    c: &StepConsts,
    pos: Tensor<3>,
    free: Tensor<2>,
    task_pos: Tensor<3>,
    open: Tensor<2>,
) -> Tensor<2> {
    let [e, n, _] = pos.dims();
    let m = task_pos.dims()[1];
    let d = task_distances(pos, task_pos);
    let pair = free.clone().unsqueeze_dim::<3>(2) * open.unsqueeze_dim::<3>(1);
    let mut cost = d.clone().mask_where(pair.equal_elem(0.0), d.full_like(BIG));
    let mut dist = free.zeros_like();
    for _ in 0..n.min(m) {
        let (best, at) = cost.clone().reshape([e, n * m]).min_dim_with_indices(1); // [E, 1]
        let valid = best.clone().lower_elem(BIG * 0.5).float();
        let row = at.clone().div_scalar(m as i64).reshape([e, 1, 1]);
        let col = at.remainder_scalar(m as i64).reshape([e, 1, 1]);
        let row_hit = c.uav_ids_int.clone().expand([e, n, 1]).equal(row.expand([e, n, 1])); // [E, N, 1]
        let col_hit = c.task_ids_int.clone().expand([e, 1, m]).equal(col.expand([e, 1, m])); // [E, 1, M]
        let matched = row_hit.clone().float().squeeze_dim::<2>(2) * valid.clone();
        dist = dist + matched * (best * valid);
        let taken = row_hit.expand([e, n, m]).bool_or(col_hit.expand([e, n, m]));
        cost = cost.clone().mask_where(taken, cost.full_like(BIG));
    }
    dist
}

/// Observations `[E, N, D]` of a state (order documented on [`crate::env`]).
pub fn observe(p: &EnvParams, c: &StepConsts, s: &TensorState) -> Tensor<3> {
    let [e, n, _] = s.pos.dims();
    let (m, k) = (p.n_tasks, p.n_obstacles);
    let inv_l = 1.0 / p.arena;
    let me = s.pos.clone().unsqueeze_dim::<4>(2); // [E, N, 1, 2]
    let mut parts = vec![
        s.pos.clone() * inv_l,
        s.vel.clone() * (1.0 / p.max_speed),
        s.free.clone().unsqueeze_dim(2),
        s.crashed.clone().unsqueeze_dim(2),
    ];
    let rel_t = (s.task_pos.clone().unsqueeze_dim::<4>(1) - me.clone()) * inv_l; // [E, N, M, 2]
    let open = s.task_open.clone().reshape([e, 1, m, 1]).expand([e, n, m, 1]);
    parts.push(Tensor::cat(vec![rel_t, open], 3).reshape([e, n, 3 * m]));
    if n > 1 {
        let rel_u = s.pos.clone().unsqueeze_dim::<4>(1) - me.clone(); // [E, N(i), N(j), 2]: p_j - p_i
        let alive = (s.crashed.clone().neg() + 1.0).reshape([e, 1, n]);
        let sensed =
            (norm(rel_u.clone()).squeeze_dim::<3>(3).lower_equal_elem(p.sensing).float() * alive).unsqueeze_dim::<4>(3);
        let mut values = vec![rel_u * inv_l * sensed.clone()];
        if p.neighbour_state {
            let of_j = |x: Tensor<3>, dim: usize| x.unsqueeze_dim::<4>(1).expand([e, n, n, dim]) * sensed.clone();
            values.push(of_j(s.vel.clone() * (1.0 / p.max_speed), 2));
            values.push(of_j(s.free.clone().unsqueeze_dim(2), 1));
        }
        values.push(sensed);
        let u = p.uav_obs_dim();
        let feats = Tensor::cat(values, 3).reshape([e, n * n, u]);
        parts.push(feats.select(1, c.others.clone()).reshape([e, n, u * (n - 1)]));
    }
    if k > 0 {
        let o = s.obstacles.clone().unsqueeze_dim::<4>(1); // [E, 1, K, 3]
        let keep_out = o.clone().narrow(3, 2, 1) + p.buffer; // [E, 1, K, 1]
        let rel_o = o.narrow(3, 0, 2) - me; // [E, N, K, 2]
        let sensed = (norm(rel_o.clone()) - keep_out.clone()).lower_equal_elem(p.sensing).float(); // [E, N, K, 1]
        let feats = Tensor::cat(vec![rel_o * inv_l * sensed.clone(), keep_out * inv_l * sensed.clone(), sensed], 3);
        parts.push(feats.reshape([e, n, 4 * k]));
    }
    let to_base = s.pos.clone() - s.base.clone().unsqueeze_dim(1);
    let d_base = ((to_base.clone() * to_base).sum_dim(2) + p.altitude * p.altitude).sqrt() * inv_l;
    parts.push(d_base);
    parts.push((s.steps.clone() / p.max_steps as f32).reshape([e, 1, 1]).expand([e, n, 1]));
    Tensor::cat(parts, 2)
}

/// Splits layout rows `[E, F]` into a fresh episode state (counters and layouts left to the caller).
fn episode_start(p: &EnvParams, rows: Tensor<2>, like: &TensorState) -> TensorState {
    let [e, _] = rows.dims();
    let (n, m, k) = (p.n_uavs, p.n_tasks, p.n_obstacles);
    let pos = rows.clone().narrow(1, 0, 2 * n).reshape([e, n, 2]);
    TensorState {
        vel: pos.zeros_like(),
        pos,
        free: like.free.ones_like(),
        crashed: like.crashed.zeros_like(),
        bound_task: like.bound_task.ones_like().neg(),
        task_pos: rows.clone().narrow(1, 2 * n, 2 * m).reshape([e, m, 2]),
        task_open: like.task_open.ones_like(),
        // Zero-length tensors cannot be narrowed: without obstacles keep the empty one.
        obstacles: if k > 0 {
            rows.clone().narrow(1, 2 * n + 2 * m, 3 * k).reshape([e, k, 3])
        } else {
            like.obstacles.clone()
        },
        base: rows.clone().narrow(1, 2 * n + 2 * m + 3 * k, 2),
        steps: like.steps.zeros_like(),
        ep_return: like.ep_return.zeros_like(),
        ep_energy: like.ep_energy.zeros_like(),
        resets: like.resets.clone(),
        layouts: rows,
    }
}

/// Advances every environment one step; finished ones restart from `bank` `[E, depth, F]`
/// at slot `resets mod depth`.
pub fn step(
    p: &EnvParams,
    c: &StepConsts,
    s: TensorState,
    actions: Tensor<2, Int>,
    bank: &Tensor<3>,
) -> (TensorState, StepOutput) {
    let [e, n, _] = s.pos.dims();
    let (m, k) = (p.n_tasks, p.n_obstacles);
    // 0. The shaping potential of the state the step leaves (assignment kind).
    let phi0 = (p.reward_kind == RewardKind::Assignment).then(|| {
        greedy_match_dist(c, s.pos.clone(), s.free.clone(), s.task_pos.clone(), s.task_open.clone())
            * (-p.distance_scale)
    });
    // 1. Dynamics of working UAVs.
    let onehot = actions
        .unsqueeze_dim::<3>(2)
        .expand([e, n, NUM_ACTIONS])
        .equal(c.action_ids.clone().expand([e, n, NUM_ACTIONS]))
        .float();
    let act = onehot.reshape([e * n, NUM_ACTIONS]).matmul(c.action_table.clone()).reshape([e, n, 3]);
    let dir = act.clone().narrow(2, 0, 2);
    let keep = act.narrow(2, 2, 1) + p.keep;
    let v1 = s.vel.clone() * keep + dir * (p.accel * p.dt);
    let speed = norm(v1.clone());
    let free0 = s.free.clone();
    let scale = (speed.clamp_min(EPS).recip() * p.max_speed).clamp_max(1.0) * free0.clone().unsqueeze_dim(2);
    let vel = v1 * scale;
    let pos0 = s.pos.clone();
    let pos = (pos0.clone() + vel.clone() * p.dt).clamp(0.0, p.arena);
    let a4 = pos0.clone().unsqueeze_dim::<4>(2);
    let b4 = pos.clone().unsqueeze_dim::<4>(2);
    // 2. Crashes along each path.
    let alive0 = s.crashed.clone().neg() + 1.0;
    let mut hits = s.free.zeros_like();
    if k > 0 {
        let centres = s.obstacles.clone().narrow(2, 0, 2).unsqueeze_dim::<4>(1);
        let radius = s.obstacles.clone().narrow(2, 2, 1).reshape([e, 1, k]);
        hits =
            hits + segment_point_dist(a4.clone(), b4.clone(), centres).lower(radius).float().sum_dim(2).squeeze_dim(2);
    }
    if n > 1 {
        let r0 = pos0.clone().unsqueeze_dim::<4>(2) - pos0.clone().unsqueeze_dim::<4>(1); // p_i - p_j
        let disp = pos.clone() - pos0.clone();
        let dr = disp.clone().unsqueeze_dim::<4>(2) - disp.unsqueeze_dim::<4>(1);
        let t =
            ((r0.clone() * dr.clone()).sum_dim(3).neg() / ((dr.clone() * dr.clone()).sum_dim(3) + EPS)).clamp(0.0, 1.0);
        let closest = norm(r0 + t * dr).squeeze_dim::<3>(3);
        let pair = closest.lower_elem(p.uav_crash).float() * c.off_diag.clone() * alive0.clone().unsqueeze_dim(1);
        hits = hits + pair.sum_dim(2).squeeze_dim(2);
    }
    let crash_now = hits.clamp_max(1.0) * alive0;
    // 3. Task binding.
    let open0 = s.task_open.clone();
    let task_pts = s.task_pos.clone().unsqueeze_dim::<4>(1);
    let reach_d = segment_point_dist(a4, b4, task_pts); // [E, N, M]
    let eligible =
        (free0.clone() * (crash_now.clone().neg() + 1.0)).unsqueeze_dim::<3>(2) * open0.clone().unsqueeze_dim(1);
    let reached = reach_d.clone().lower_equal_elem(p.task_radius).float() * eligible;
    let masked = reach_d.clone().mask_where(reached.clone().equal_elem(0.0), reach_d.full_like(BIG));
    let (claim_d, claim_j) = masked.min_dim_with_indices(2); // [E, N, 1]
    let has_claim = claim_d.clone().lower_elem(BIG * 0.5).float();
    let claims = claim_j.expand([e, n, m]).equal(c.task_ids_int.clone().expand([e, n, m])).float() * has_claim;
    let claim_cost = claim_d.expand([e, n, m]).mask_where(claims.clone().equal_elem(0.0), claims.full_like(BIG));
    let (win_d, winner) = claim_cost.min_dim_with_indices(1); // [E, 1, M]
    let won = win_d.lower_elem(BIG * 0.5).float();
    let bind = winner.expand([e, n, m]).equal(c.uav_ids_int.clone().expand([e, n, m])).float() * won.clone();
    let bound_now = bind.clone().sum_dim(2).squeeze_dim::<2>(2);
    let bound_idx = (bind * c.task_ids.clone()).sum_dim(2).squeeze_dim::<2>(2);
    let bound_task = s.bound_task.clone().mask_where(bound_now.clone().equal_elem(1.0), bound_idx);
    let task_open = open0 * (won.squeeze_dim::<2>(1).neg() + 1.0);
    // 4. Commit statuses.
    let crashed = s.crashed.clone().max_pair(crash_now.clone());
    let free = free0.clone() * (crash_now.clone().neg() + 1.0) * (bound_now.clone().neg() + 1.0);
    let vel = vel * free.clone().unsqueeze_dim(2);
    // 5. Rewards (eq. 8, or the team and shaping forms of `reward.kind`).
    let has_open = task_open.clone().sum_dim(1).greater_elem(0.0).float(); // [E, 1]
    let (r_f, r_l) = match p.reward_kind {
        RewardKind::Nearest => {
            let task_d = task_distances(pos.clone(), s.task_pos.clone());
            let closed = task_open.clone().unsqueeze_dim::<3>(1).expand([e, n, m]).equal_elem(0.0);
            let nearest = task_d.clone().mask_where(closed, task_d.full_like(BIG)).min_dim(2).squeeze_dim::<2>(2);
            (bound_now * p.task_reward, nearest * (-p.distance_scale) * free.clone() * has_open.clone())
        }
        RewardKind::Coverage => {
            let task_d = task_distances(pos.clone(), s.task_pos.clone());
            let idle = free.clone().unsqueeze_dim::<3>(2).expand([e, n, m]).equal_elem(0.0);
            let nearest_uav = task_d.clone().mask_where(idle, task_d.full_like(BIG)).min_dim(1).squeeze_dim::<2>(1); // [E, M]
            let counted = task_open.clone() * nearest_uav.clone().lower_elem(BIG * 0.5).float();
            let covered = (nearest_uav * counted).sum_dim(1); // [E, 1]
            let completed = bound_now.sum_dim(1); // [E, 1]
            let share = |t: Tensor<2>| t.expand([e, n]);
            (share(completed * p.task_reward / n as f32), share(covered * (-p.distance_scale) / n as f32))
        }
        RewardKind::Assignment => {
            let dist = greedy_match_dist(c, pos.clone(), free.clone(), s.task_pos.clone(), task_open.clone());
            let phi1 = dist * (-p.distance_scale);
            (bound_now * p.task_reward, phi1 * p.shaping_discount - phi0.expect("computed for this kind"))
        }
    };
    let mut risk = free.zeros_like();
    if k > 0 && p.buffer > 0.0 {
        let centres = s.obstacles.clone().narrow(2, 0, 2).unsqueeze_dim::<4>(1);
        let radius = s.obstacles.clone().narrow(2, 2, 1).reshape([e, 1, k]);
        let d_o = norm(centres - pos.clone().unsqueeze_dim::<4>(2)).squeeze_dim::<3>(3);
        let intrusion = ((radius + p.buffer - d_o) / p.buffer).clamp(0.0, 1.0);
        risk = risk + intrusion.sum_dim(2).squeeze_dim::<2>(2) * p.buffer_penalty;
    }
    if n > 1 {
        let d_u = norm(pos.clone().unsqueeze_dim::<4>(1) - pos.clone().unsqueeze_dim::<4>(2)).squeeze_dim::<3>(3);
        let alive = (crashed.clone().neg() + 1.0).unsqueeze_dim::<3>(1);
        let intrusion =
            ((d_u.neg() + p.uav_safety) / (p.uav_safety - p.uav_crash)).clamp(0.0, 1.0) * c.off_diag.clone() * alive;
        risk = risk + intrusion.sum_dim(2).squeeze_dim::<2>(2) * p.safety_penalty;
    }
    let r_c = (free0.clone() * risk).neg() - crash_now * p.crash_penalty;
    let to_base = pos.clone() - s.base.clone().unsqueeze_dim(1);
    let d2 = (to_base.clone() * to_base).sum_dim(2).squeeze_dim::<2>(2) + p.altitude * p.altitude;
    let e_com = free0 * (d2 * p.friis) * p.dt;
    let reward = r_f.clone() + r_l.clone() + r_c.clone() - e_com.clone() * p.energy_weight;
    let terms = Tensor::stack::<3>(vec![r_f, r_l, r_c, e_com.clone()], 2);
    // 6. Bookkeeping.
    let steps = s.steps.clone() + 1.0;
    let ep_return = s.ep_return.clone() + reward.clone().sum_dim(1).squeeze_dim::<1>(1);
    let ep_energy = s.ep_energy.clone() + e_com.sum_dim(1).squeeze_dim::<1>(1);
    let any_open = has_open.squeeze_dim::<1>(1);
    let any_free = free.clone().sum_dim(1).greater_elem(0.0).float().squeeze_dim::<1>(1);
    let terminated = (any_open * any_free).neg() + 1.0;
    let done = terminated.clone().max_pair(steps.clone().greater_equal_elem(p.max_steps as f32).float());
    let episode = Tensor::stack::<2>(
        vec![
            task_open.clone().sum_dim(1).squeeze_dim::<1>(1).neg() + m as f32,
            crashed.clone().sum_dim(1).squeeze_dim::<1>(1),
            ep_energy.clone(),
            steps.clone(),
            ep_return.clone(),
        ],
        1,
    );
    let after = TensorState { pos, vel, free, crashed, bound_task, task_open, steps, ep_return, ep_energy, ..s };
    let next_obs = observe(p, c, &after);
    // Auto-reset of finished environments from the layout bank.
    let resets = after.resets.clone() + done.clone().int();
    let [_, depth, f] = bank.dims();
    let slot = resets.clone().remainder_scalar(depth as i64).reshape([e, 1, 1]).expand([e, 1, f]);
    let rows = bank.clone().gather(1, slot).reshape([e, f]);
    let fresh = episode_start(p, rows, &after);
    let is_done = done.clone().equal_elem(1.0);
    let m2 = is_done.clone().reshape([e, 1]);
    let m3 = is_done.clone().reshape([e, 1, 1]);
    let next = TensorState {
        pos: after.pos.mask_where(m3.clone().expand([e, n, 2]), fresh.pos),
        vel: after.vel.mask_where(m3.clone().expand([e, n, 2]), fresh.vel),
        free: after.free.mask_where(m2.clone().expand([e, n]), fresh.free),
        crashed: after.crashed.mask_where(m2.clone().expand([e, n]), fresh.crashed),
        bound_task: after.bound_task.mask_where(m2.clone().expand([e, n]), fresh.bound_task),
        task_pos: after.task_pos.mask_where(m3.clone().expand([e, m, 2]), fresh.task_pos),
        task_open: after.task_open.mask_where(m2.clone().expand([e, m]), fresh.task_open),
        obstacles: if k > 0 {
            after.obstacles.mask_where(m3.expand([e, k, 3]), fresh.obstacles)
        } else {
            after.obstacles
        },
        base: after.base.mask_where(m2.clone().expand([e, 2]), fresh.base),
        steps: after.steps.mask_where(is_done.clone(), fresh.steps),
        ep_return: after.ep_return.mask_where(is_done.clone(), fresh.ep_return),
        ep_energy: after.ep_energy.mask_where(is_done, fresh.ep_energy),
        resets,
        layouts: after.layouts.mask_where(m2.expand([e, f]), fresh.layouts),
    };
    let obs = observe(p, c, &next);
    let out = StepOutput { obs, next_obs, reward, terms, done, terminated, episode };
    (next, out)
}
