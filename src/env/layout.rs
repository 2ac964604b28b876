//! Episode layouts: UAV starts, task points, obstacles and the base station.
//!
//! A layout is a pure function of `(seed, env index, reset count)` through a counter-based
//! random stream, so every backend and every code path (fused kernel or tensor ops) sees the
//! same layouts for the same seed, and evaluation seeds never overlap training seeds.

use super::params::{EnvParams, Layout, LayoutMode};
use crate::rng::SplitMix64;

/// How many whole-layout restarts the sampler tries before giving up.
const RESTARTS: usize = 64;
/// How many candidate positions per object within one restart.
const TRIES: usize = 200;

impl Layout {
    /// The layout of reset number `reset` of environment `env` under `seed`.
    ///
    /// Returns `None` only when rejection sampling cannot place every object
    /// (configs are checked for that at start-up, see [`Layout::check_sampling`]).
    pub fn sample(p: &EnvParams, seed: u64, env: u64, reset: u64) -> Option<Self> {
        if p.layout == LayoutMode::Fixed {
            return Some(p.fixed.clone());
        }
        let mut rng = SplitMix64::keyed(&[seed, env, reset]);
        (0..RESTARTS).find_map(|_| Self::try_sample(p, &mut rng))
    }

    /// Samples `count` layouts and fails with a clear message if any cannot be placed.
    pub fn check_sampling(p: &EnvParams, seed: u64, count: u64) -> anyhow::Result<()> {
        for k in 0..count {
            if Self::sample(p, seed, u64::MAX, k).is_none() {
                anyhow::bail!(
                    "cannot place {} UAVs, {} tasks and {} obstacles in a {} m arena with the \
                     configured separations (task.min_separation_m, obstacle radius and buffer): \
                     lower them or enlarge arena.size_m",
                    p.n_uavs,
                    p.n_tasks,
                    p.n_obstacles,
                    p.arena
                );
            }
        }
        Ok(())
    }

    fn try_sample(p: &EnvParams, rng: &mut SplitMix64) -> Option<Self> {
        let size = p.arena;
        let base = [rng.range(0.0, size), rng.range(0.0, size)];
        let mut obstacles: Vec<[f32; 3]> = Vec::with_capacity(p.n_obstacles);
        for _ in 0..p.n_obstacles {
            let o = (0..TRIES).find_map(|_| {
                let c = [rng.range(0.2 * size, 0.8 * size), rng.range(0.2 * size, 0.8 * size)];
                let r = rng.range(p.obstacle_radius_min, p.obstacle_radius_max.max(p.obstacle_radius_min));
                let apart = obstacles.iter().all(|q| dist(c, [q[0], q[1]]) >= r + q[2] + p.buffer);
                apart.then_some([c[0], c[1], r])
            })?;
            obstacles.push(o);
        }
        let clear_of_obstacles =
            |c: [f32; 2], margin: f32| obstacles.iter().all(|o| dist(c, [o[0], o[1]]) >= o[2] + p.buffer + margin);
        let mut uavs: Vec<[f32; 2]> = Vec::with_capacity(p.n_uavs);
        for _ in 0..p.n_uavs {
            let u = (0..TRIES).find_map(|_| {
                let c = [rng.range(0.0, size), rng.range(0.0, size)];
                let ok = clear_of_obstacles(c, p.task_radius) && uavs.iter().all(|q| dist(c, *q) >= p.uav_safety);
                ok.then_some(c)
            })?;
            uavs.push(u);
        }
        let mut tasks: Vec<[f32; 2]> = Vec::with_capacity(p.n_tasks);
        let edge = p.task_radius;
        for _ in 0..p.n_tasks {
            let t = (0..TRIES).find_map(|_| {
                let c = [rng.range(edge, size - edge), rng.range(edge, size - edge)];
                let ok = clear_of_obstacles(c, p.task_radius)
                    && tasks.iter().all(|q| dist(c, *q) >= p.task_separation)
                    && uavs.iter().all(|q| dist(c, *q) >= p.task_separation);
                ok.then_some(c)
            })?;
            tasks.push(t);
        }
        Some(Self { uavs, tasks, obstacles, base })
    }

    /// The layout as one flat row `[uavs (2N), tasks (2M), obstacles (3K), base (2)]`.
    pub fn to_row(&self) -> Vec<f32> {
        let mut row = Vec::with_capacity(2 * self.uavs.len() + 2 * self.tasks.len() + 3 * self.obstacles.len() + 2);
        self.uavs.iter().for_each(|u| row.extend_from_slice(u));
        self.tasks.iter().for_each(|t| row.extend_from_slice(t));
        self.obstacles.iter().for_each(|o| row.extend_from_slice(o));
        row.extend_from_slice(&self.base);
        row
    }
}

/// Euclidean distance in the plane.
pub fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}
