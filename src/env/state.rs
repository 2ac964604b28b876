//! The environment state of E environments, flat and host-side (struct of arrays).
//!
//! CPU backends keep this as the live state (their device memory is host memory) and step it
//! with the fused kernel; the tensor path keeps the same fields as device tensors and copies
//! them here only for [`crate::env::BatchedEnv::snapshot`].

use super::params::EnvParams;

/// State of E environments with N UAVs, M tasks and K obstacles.
#[derive(Debug, Clone, PartialEq)]
pub struct HostState {
    /// Number of environments E.
    pub n_envs: usize,
    /// UAV positions `[E, N, 2]`, m.
    pub pos: Vec<f32>,
    /// UAV velocities `[E, N, 2]`, m/s.
    pub vel: Vec<f32>,
    /// 1 while a UAV is working (alive and not yet bound to a task) `[E, N]`.
    pub free: Vec<f32>,
    /// 1 once a UAV has crashed `[E, N]`.
    pub crashed: Vec<f32>,
    /// Index of the task a UAV completed, -1 while it has none `[E, N]`.
    pub bound_task: Vec<f32>,
    /// Task points `[E, M, 2]`, m.
    pub task_pos: Vec<f32>,
    /// 1 while a task is open (not completed) `[E, M]`.
    pub task_open: Vec<f32>,
    /// Obstacles `[E, K, 3]`: x, y, radius (m).
    pub obstacles: Vec<f32>,
    /// Base station `[E, 2]`, m.
    pub base: Vec<f32>,
    /// Steps taken in the current episode `[E]`.
    pub steps: Vec<f32>,
    /// Team return so far in the current episode `[E]`.
    pub ep_return: Vec<f32>,
    /// Team communication energy so far in the current episode `[E]`, J.
    pub ep_energy: Vec<f32>,
    /// How many times each environment has been reset (the layout counter) `[E]`.
    pub resets: Vec<u64>,
    /// The current episode's layout rows `[E, layout_len]` (see [`super::Layout::to_row`]).
    pub layouts: Vec<f32>,
}

impl HostState {
    /// Zeroed state for `n_envs` environments (call [`HostState::load_layout`] for each).
    pub fn new(p: &EnvParams, n_envs: usize) -> Self {
        let (n, m, k) = (p.n_uavs, p.n_tasks, p.n_obstacles);
        Self {
            n_envs,
            pos: vec![0.0; n_envs * n * 2],
            vel: vec![0.0; n_envs * n * 2],
            free: vec![0.0; n_envs * n],
            crashed: vec![0.0; n_envs * n],
            bound_task: vec![-1.0; n_envs * n],
            task_pos: vec![0.0; n_envs * m * 2],
            task_open: vec![0.0; n_envs * m],
            obstacles: vec![0.0; n_envs * k * 3],
            base: vec![0.0; n_envs * 2],
            steps: vec![0.0; n_envs],
            ep_return: vec![0.0; n_envs],
            ep_energy: vec![0.0; n_envs],
            resets: vec![0; n_envs],
            layouts: vec![0.0; n_envs * p.layout_len()],
        }
    }

    /// Starts a new episode in environment `e` from a flat layout row.
    pub fn load_layout(&mut self, p: &EnvParams, e: usize, row: &[f32]) {
        let (n, m, k) = (p.n_uavs, p.n_tasks, p.n_obstacles);
        let (uavs, rest) = row.split_at(2 * n);
        let (tasks, rest) = rest.split_at(2 * m);
        let (obst, base) = rest.split_at(3 * k);
        self.pos[e * n * 2..(e + 1) * n * 2].copy_from_slice(uavs);
        self.vel[e * n * 2..(e + 1) * n * 2].fill(0.0);
        self.free[e * n..(e + 1) * n].fill(1.0);
        self.crashed[e * n..(e + 1) * n].fill(0.0);
        self.bound_task[e * n..(e + 1) * n].fill(-1.0);
        self.task_pos[e * m * 2..(e + 1) * m * 2].copy_from_slice(tasks);
        self.task_open[e * m..(e + 1) * m].fill(1.0);
        self.obstacles[e * k * 3..(e + 1) * k * 3].copy_from_slice(obst);
        self.base[e * 2..e * 2 + 2].copy_from_slice(base);
        self.steps[e] = 0.0;
        self.ep_return[e] = 0.0;
        self.ep_energy[e] = 0.0;
        let len = p.layout_len();
        self.layouts[e * len..(e + 1) * len].copy_from_slice(row);
    }
}
