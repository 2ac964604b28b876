//! Policies without learning: the oracle (Hungarian assignment plus an obstacle-aware planner,
//! the non-learning reference of the paper's section 2.2), the same planner on each UAV's own
//! view (the local oracle) and the uniform random policy.

use burn::tensor::{Distribution, Int, Tensor, TensorData};
use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;

use crate::env::kernels::cpu_step::{EPS, closest_approach, segment_point_dist};
use crate::env::params::{ACTION_DIRS, EnvParams, HOVER, NUM_ACTIONS};
use crate::env::{BatchedEnv, HostState};

/// Something that picks actions `[E, N]` for a batch of environments.
pub trait Policy {
    /// Actions for the current state; `obs` is `[E, N, D]`.
    fn act(&mut self, env: &BatchedEnv, obs: &Tensor<3>) -> Tensor<2, Int>;
}

/// Uniformly random actions, drawn on the device.
#[derive(Debug, Default, Clone)]
pub struct RandomPolicy;

impl Policy for RandomPolicy {
    fn act(&mut self, env: &BatchedEnv, obs: &Tensor<3>) -> Tensor<2, Int> {
        let [e, n, _] = obs.dims();
        let u = Tensor::<2>::random([e, n], Distribution::Uniform(0.0, NUM_ACTIONS as f64), env.device());
        u.floor().clamp(0.0, (NUM_ACTIONS - 1) as f32).int()
    }
}

/// Extra clearance the planner keeps beyond an obstacle's safety buffer, m.
const CLEARANCE: f32 = 15.0;

/// The oracle: each step, assigns working UAVs to open tasks by the Hungarian algorithm on
/// path lengths that detour around the obstacles each UAV senses (one task per UAV, eqs.
/// 10-11), then steers each UAV toward its task, around the inflated obstacle buffer, choosing
/// the action whose next velocity best matches the desired one without entering an obstacle,
/// going deeper into a buffer, or meeting another UAV.
///
/// It reads the state on the host (a read-back on GPU backends): it is a reference, not a
/// learner, and runs once per step per batch.
#[derive(Debug, Default, Clone)]
pub struct OraclePolicy;

impl Policy for OraclePolicy {
    fn act(&mut self, env: &BatchedEnv, _obs: &Tensor<3>) -> Tensor<2, Int> {
        planned_on_host(env, oracle_actions)
    }
}

/// The oracle's planner on each UAV's own view: UAV i assigns by the Hungarian algorithm only
/// itself and the working UAVs it senses (within the sensing radius) to the open tasks, with
/// path lengths around the obstacles that i senses, and steers toward its own task as the
/// oracle does. Every task's position and open flag is in a UAV's observation, and the
/// collision check in steering only weighs UAVs a few metres off, well inside the sensing
/// radius. It reads two things the observation lacks: whether a sensed UAV still works, and
/// (in that collision check) the velocities of UAVs about to meet it. So it is a reference for
/// decentralized execution: what the oracle's plan achieves on about the information a UAV's
/// actor gets, without the team-wide view.
#[derive(Debug, Default, Clone)]
pub struct LocalOraclePolicy;

impl Policy for LocalOraclePolicy {
    fn act(&mut self, env: &BatchedEnv, _obs: &Tensor<3>) -> Tensor<2, Int> {
        planned_on_host(env, local_oracle_actions)
    }
}

/// The actions `[E, N]` that the host planner `plan` gives `env`'s state, on `env`'s device.
fn planned_on_host(env: &BatchedEnv, plan: fn(&EnvParams, &HostState) -> Vec<i64>) -> Tensor<2, Int> {
    let actions = match env.fused_state() {
        Some(s) => plan(env.params(), s),
        None => plan(env.params(), &env.snapshot()),
    };
    Tensor::from_data(TensorData::new(actions, [env.n_envs(), env.params().n_uavs]), env.device())
}

/// The oracle's actions `[E, N]` for the host state `s` (see [`OraclePolicy`]).
pub fn oracle_actions(p: &EnvParams, s: &HostState) -> Vec<i64> {
    planned_actions(p, s, |e| {
        let working: Vec<usize> = (0..p.n_uavs).filter(|&i| s.free[e * p.n_uavs + i] != 0.0).collect();
        assign(p, s, e, &working, |i| keep_outs(p, s, e, i))
    })
}

/// The local oracle's actions `[E, N]` for the host state `s` (see [`LocalOraclePolicy`]).
pub fn local_oracle_actions(p: &EnvParams, s: &HostState) -> Vec<i64> {
    let n = p.n_uavs;
    planned_actions(p, s, |e| {
        let mut targets = vec![None; n];
        for i in (0..n).filter(|&i| s.free[e * n + i] != 0.0) {
            let me = point(&s.pos, e * n + i);
            let view: Vec<usize> = (0..n)
                .filter(|&o| s.free[e * n + o] != 0.0 && len(sub(point(&s.pos, e * n + o), me)) <= p.sensing)
                .collect();
            let mine = keep_outs(p, s, e, i);
            targets[i] = assign(p, s, e, &view, |_| mine.clone())[i];
        }
        targets
    })
}

/// Actions `[E, N]` steering each UAV toward the task `targets(e)` gives it in env e (hover
/// without one).
fn planned_actions(p: &EnvParams, s: &HostState, targets: impl Fn(usize) -> Vec<Option<usize>>) -> Vec<i64> {
    let n = p.n_uavs;
    let mut actions = vec![HOVER as i64; s.n_envs * n];
    for e in 0..s.n_envs {
        for (i, target) in targets(e).into_iter().enumerate() {
            if let Some(j) = target {
                actions[e * n + i] = steer(p, s, e, i, j) as i64;
            }
        }
    }
    actions
}

fn point(v: &[f32], i: usize) -> [f32; 2] {
    [v[2 * i], v[2 * i + 1]]
}

fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn len(a: [f32; 2]) -> f32 {
    (a[0] * a[0] + a[1] * a[1]).sqrt()
}

/// The inflated obstacles that UAV `i` of env `e` senses (buffer edge within the sensing
/// radius): centre and keep-out radius. Obstacles are unknown until sensed (paper 3.2).
fn keep_outs(p: &EnvParams, s: &HostState, e: usize, i: usize) -> Vec<([f32; 2], f32)> {
    let k = p.n_obstacles;
    let me = point(&s.pos, e * p.n_uavs + i);
    (0..k)
        .map(|q| &s.obstacles[(e * k + q) * 3..(e * k + q) * 3 + 3])
        .filter(|o| len(sub(me, [o[0], o[1]])) - (o[2] + p.buffer) <= p.sensing)
        .map(|o| ([o[0], o[1]], o[2] + p.buffer + CLEARANCE))
        .collect()
}

/// The next waypoint from `from` toward `to` and the length of the path through it: `to`
/// itself when the straight line clears every keep-out disc; else, outside the first blocking
/// disc, its tangent point on the shorter side; inside it, a point ahead along the circle
/// around it (toward the goal's side), bent slightly outward.
fn waypoint(from: [f32; 2], to: [f32; 2], discs: &[([f32; 2], f32)]) -> ([f32; 2], f32) {
    let blocking = discs
        .iter()
        .filter(|(c, r)| segment_point_dist(from, to, *c) < *r)
        .min_by(|a, b| len(sub(a.0, from)).total_cmp(&len(sub(b.0, from))));
    let Some(&(c, r)) = blocking else { return (to, len(sub(to, from))) };
    let rel = sub(from, c);
    let d = len(rel).max(EPS);
    let out = [rel[0] / d, rel[1] / d];
    if d <= r {
        // Tangent directions (counter-clockwise and clockwise); take the one facing the goal.
        let goal = sub(to, from);
        let ccw = [-out[1], out[0]];
        let side = if ccw[0] * goal[0] + ccw[1] * goal[1] >= 0.0 { 1.0 } else { -1.0 };
        let dir = [side * ccw[0] + 0.5 * out[0], side * ccw[1] + 0.5 * out[1]];
        let wp = [from[0] + dir[0] * r, from[1] + dir[1] * r];
        return (wp, len(sub(wp, from)) + len(sub(to, wp)));
    }
    let base = rel[1].atan2(rel[0]);
    let half = (r / d).acos();
    let r_out = r * 1.05;
    [base + half, base - half]
        .iter()
        .map(|ang| {
            let tp = [c[0] + r_out * ang.cos(), c[1] + r_out * ang.sin()];
            (tp, len(sub(tp, from)) + len(sub(to, tp)))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("two candidates")
}

/// Hungarian assignment of the UAVs `uavs` to the open tasks of env `e`, on path lengths around
/// the keep-out discs `discs(i)` for UAV i: `targets[i]` is UAV i's task (`None` outside `uavs`).
fn assign(
    p: &EnvParams,
    s: &HostState,
    e: usize,
    uavs: &[usize],
    discs: impl Fn(usize) -> Vec<([f32; 2], f32)>,
) -> Vec<Option<usize>> {
    let (n, m) = (p.n_uavs, p.n_tasks);
    let tasks: Vec<usize> = (0..m).filter(|&j| s.task_open[e * m + j] != 0.0).collect();
    let mut targets = vec![None; n];
    if uavs.is_empty() || tasks.is_empty() {
        return targets;
    }
    // Centimetre integers for the Hungarian algorithm.
    let cost = |i: usize, j: usize| {
        let from = point(&s.pos, e * n + i);
        let to = point(&s.task_pos, e * m + j);
        (waypoint(from, to, &discs(i)).1 * 100.0) as i64
    };
    if uavs.len() <= tasks.len() {
        let w = Matrix::from_fn(uavs.len(), tasks.len(), |(a, b)| cost(uavs[a], tasks[b]));
        let (_, cols) = kuhn_munkres_min(&w);
        for (a, b) in cols.into_iter().enumerate() {
            targets[uavs[a]] = Some(tasks[b]);
        }
    } else {
        let w = Matrix::from_fn(tasks.len(), uavs.len(), |(b, a)| cost(uavs[a], tasks[b]));
        let (_, cols) = kuhn_munkres_min(&w);
        for (b, a) in cols.into_iter().enumerate() {
            targets[uavs[a]] = Some(tasks[b]);
        }
    }
    targets
}

/// The action that steers UAV `i` of env `e` toward task `j`.
fn steer(p: &EnvParams, s: &HostState, e: usize, i: usize, j: usize) -> usize {
    let (n, m) = (p.n_uavs, p.n_tasks);
    let discs = keep_outs(p, s, e, i);
    let pos = point(&s.pos, e * n + i);
    let vel = point(&s.vel, e * n + i);
    let goal = point(&s.task_pos, e * m + j);
    let (wp, _) = waypoint(pos, goal, &discs);
    let to_wp = sub(wp, pos);
    let dist = len(to_wp).max(EPS);
    // Full speed, slowing so that the last step lands on the task.
    let speed = p.max_speed.min((len(sub(goal, pos)) / p.dt).max(0.3 * p.max_speed));
    let want = [to_wp[0] / dist * speed, to_wp[1] / dist * speed];
    let dv = p.accel * p.dt;
    let k = p.n_obstacles;
    let mut best = (f32::INFINITY, HOVER);
    for (a, dir) in ACTION_DIRS.iter().enumerate() {
        let keep = p.keep_of(a);
        let mut v = [vel[0] * keep + dir[0] * dv, vel[1] * keep + dir[1] * dv];
        let sp = len(v);
        if sp > p.max_speed {
            v = [v[0] * p.max_speed / sp, v[1] * p.max_speed / sp];
        }
        let next = [(pos[0] + v[0] * p.dt).clamp(0.0, p.arena), (pos[1] + v[1] * p.dt).clamp(0.0, p.arena)];
        let mut score = len(sub(v, want));
        for q in 0..k {
            let o = &s.obstacles[(e * k + q) * 3..(e * k + q) * 3 + 3];
            let d = segment_point_dist(pos, next, [o[0], o[1]]);
            if d < o[2] + 5.0 {
                score += 1.0e6;
            }
            // Penalize going deeper into the buffer, never leaving it.
            let deeper = p.buffer_intrusion(len(sub(next, [o[0], o[1]])), o[2])
                - p.buffer_intrusion(len(sub(pos, [o[0], o[1]])), o[2]);
            score += 2.0 * deeper.max(0.0) * p.max_speed;
        }
        for other in (0..n).filter(|&o| o != i && s.crashed[e * n + o] == 0.0) {
            let po = point(&s.pos, e * n + other);
            let vo = point(&s.vel, e * n + other);
            let r0 = sub(pos, po);
            let dr = [(next[0] - pos[0]) - vo[0] * p.dt, (next[1] - pos[1]) - vo[1] * p.dt];
            if closest_approach(r0, dr) < 4.0 * p.uav_crash {
                score += 1.0e5;
            }
        }
        if score < best.0 {
            best = (score, a);
        }
    }
    best.1
}
