//! The environment's constants, flattened from the config into what the step needs, and the
//! scene type they may fix ([`Layout`], sampled in `layout.rs`).

use serde::{Deserialize, Serialize};

/// Unit thrust direction of each action `<front, back, left, right, hover>` (paper 4.1.2).
pub const ACTION_DIRS: [[f32; 2]; NUM_ACTIONS] = [[0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0], [0.0, 0.0]];
/// Number of discrete actions.
pub const NUM_ACTIONS: usize = 5;
/// Index of the "hover" (brake) action.
pub const HOVER: usize = 4;
/// Number of separately reported reward terms: R_F, R_L, R_c and E_com (joules).
pub const NUM_TERMS: usize = 4;
/// Index of the working flag in a UAV's observation (1 while it is alive and holds no task).
pub const OBS_WORKING: usize = 4;
/// Values per other UAV in an observation: offset (2) and sensed flag.
pub const OBS_UAV_DIM: usize = 3;
/// Values per other UAV with `sensing.neighbour_state`: offset (2), velocity (2), working flag
/// and sensed flag.
pub const OBS_NEIGHBOUR_DIM: usize = 6;
/// Number of per-episode info values: tasks completed, crashed UAVs, energy (J), steps, return.
pub const NUM_INFO: usize = 5;

/// How each episode's layout is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LayoutMode {
    /// A new layout per episode, sampled from the seed.
    Random,
    /// The `[fixed_layout]` scene every episode.
    Fixed,
}

/// Which distance term `R_L` (and how `R_F`) each UAV is paid (`reward.kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardKind {
    /// Eq. 8, the paper's: each working UAV pays its distance to the nearest open task, and
    /// the UAV that completes a task gets `R_F`.
    #[default]
    Nearest,
    /// A team reward: every UAV is paid `-w_L / (L N)` times the sum, over the open tasks, of
    /// each task's distance to its nearest working UAV, and `R_F / N` for every task completed
    /// in the step by anyone (so the team's sum is of eq. 8's scale).
    Coverage,
    /// Potential-based shaping (Ng et al. 1999): `R_L = gamma Phi_i(s') - Phi_i(s)` with
    /// `Phi_i = -w_L / L` times the distance from UAV i to the task a greedy matching of
    /// working UAVs to open tasks gives it (0 when it has none, crashed or holds a task);
    /// `R_F` as eq. 8. Any potential leaves the optimal policy unchanged.
    Assignment,
}

/// Constants of one scenario, in SI units, ready for the step (built from a run's config by
/// `Config::env_params`).
#[derive(Debug, Clone)]
pub struct EnvParams {
    /// UAVs N.
    pub n_uavs: usize,
    /// Tasks M.
    pub n_tasks: usize,
    /// Obstacles K.
    pub n_obstacles: usize,
    /// Steps per episode T.
    pub max_steps: usize,
    /// Arena side L, m.
    pub arena: f32,
    /// Altitude h, m.
    pub altitude: f32,
    /// Time slot delta, s.
    pub dt: f32,
    /// Acceleration, m/s^2.
    pub accel: f32,
    /// Speed limit, m/s.
    pub max_speed: f32,
    /// Velocity kept per step by a moving action: `1 - drag`.
    pub keep: f32,
    /// Velocity kept per step by hover: `(1 - drag) (1 - hover_brake)`.
    pub keep_hover: f32,
    /// Sensing range, m.
    pub sensing: f32,
    /// Whether each sensed UAV shows its velocity and working flag (`sensing.neighbour_state`).
    pub neighbour_state: bool,
    /// Task completion radius, m.
    pub task_radius: f32,
    /// Minimum task separation in sampled layouts, m.
    pub task_separation: f32,
    /// Obstacle radius range, m.
    pub obstacle_radius_min: f32,
    /// Obstacle radius range, m.
    pub obstacle_radius_max: f32,
    /// Obstacle safety buffer, m.
    pub buffer: f32,
    /// UAV-UAV safety distance, m.
    pub uav_safety: f32,
    /// UAV-UAV crash distance, m.
    pub uav_crash: f32,
    /// Friis factor `(4 pi)^2 beta P_R / (G_T G_R lambda^2)`, W/m^2: `P_T = friis * d^2` (eq. 5).
    pub friis: f32,
    /// R_F.
    pub task_reward: f32,
    /// Distance weight over arena size: `R_L = -distance_scale * min_j L_ij`.
    pub distance_scale: f32,
    /// R_c per step at full obstacle-buffer intrusion.
    pub buffer_penalty: f32,
    /// R_c per step at full UAV safety intrusion.
    pub safety_penalty: f32,
    /// R_c at a crash.
    pub crash_penalty: f32,
    /// Reward per joule.
    pub energy_weight: f32,
    /// The distance term's form.
    pub reward_kind: RewardKind,
    /// Discount `gamma` of the assignment kind's shaping (the learner's discount).
    pub shaping_discount: f32,
    /// Layout mode.
    pub layout: LayoutMode,
    /// The fixed scene (used when `layout` is `Fixed`).
    pub fixed: Layout,
}

/// Relative slack on the computed observation bounds of [`EnvParams::obs_bounds`]: a speed
/// capped at the limit along one axis, normalised, can read a few float steps past 1.
pub const OBS_ROUNDING: f32 = 8.0 * f32::EPSILON;

impl EnvParams {
    /// Length of one UAV's observation:
    /// `8 + 3 M + U (N - 1) + 4 K` with `U` = [`EnvParams::uav_obs_dim`] (see [`crate::env`]
    /// for the order).
    pub fn obs_dim(&self) -> usize {
        8 + 3 * self.n_tasks + self.uav_obs_dim() * (self.n_uavs - 1) + 4 * self.n_obstacles
    }

    /// Values per other UAV in an observation: [`OBS_UAV_DIM`], or [`OBS_NEIGHBOUR_DIM`] with
    /// `neighbour_state`.
    pub fn uav_obs_dim(&self) -> usize {
        if self.neighbour_state { OBS_NEIGHBOUR_DIM } else { OBS_UAV_DIM }
    }

    /// Bounds of each observation value `(low, high)`, `[D]` each (the order of [`crate::env`]'s
    /// module docs): every object lies in the arena, so positions are in `[0, 1]`, offsets in
    /// `[-1, 1]`, velocities in `[-1, 1]`, flags in `[0, 1]`, keep-out radii up to the largest
    /// obstacle's plus the buffer, and the distance to the base station up to the arena's 3D
    /// diagonal (the Python package's observation spaces). The bounds of the computed values
    /// are widened by [`OBS_ROUNDING`] (relative), the float rounding of their normalisation;
    /// the flags' and the lower bounds that a clamp or a square root gives exactly are not.
    pub fn obs_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let inv_l = 1.0 / self.arena;
        let radius = self
            .fixed
            .obstacles
            .iter()
            .map(|o| o[2])
            .fold(self.obstacle_radius_max.max(self.obstacle_radius_min), f32::max);
        let up = 1.0 + OBS_ROUNDING;
        let mut bounds = vec![(0.0, up), (0.0, up), (-up, up), (-up, up), (0.0, 1.0), (0.0, 1.0)];
        let offset = [(-up, up), (-up, up), (0.0, 1.0)];
        for _ in 0..self.n_tasks {
            bounds.extend(offset);
        }
        for _ in 1..self.n_uavs {
            if self.neighbour_state {
                bounds.extend([(-up, up), (-up, up), (-up, up), (-up, up), (0.0, 1.0), (0.0, 1.0)]);
            } else {
                bounds.extend(offset);
            }
        }
        for _ in 0..self.n_obstacles {
            bounds.extend(offset[..2].iter().copied().chain([(0.0, (radius + self.buffer) * inv_l * up), (0.0, 1.0)]));
        }
        let h = self.altitude * inv_l;
        bounds.extend([(h * (1.0 - OBS_ROUNDING), (2.0 + h * h).sqrt() * up), (0.0, 1.0)]);
        bounds.into_iter().unzip()
    }

    /// Length of a flat layout row: `2 N + 2 M + 3 K + 2`.
    pub fn layout_len(&self) -> usize {
        2 * self.n_uavs + 2 * self.n_tasks + 3 * self.n_obstacles + 2
    }

    /// Minimum transmit power at a horizontal offset `(dx, dy)` from the base station, W
    /// (eqs. 3 and 5 with equality).
    pub fn transmit_power(&self, dx: f32, dy: f32) -> f32 {
        self.friis * (dx * dx + dy * dy + self.altitude * self.altitude)
    }

    /// Velocity kept after `action` (drag, plus the hover brake).
    pub fn keep_of(&self, action: usize) -> f32 {
        if action == HOVER { self.keep_hover } else { self.keep }
    }

    /// Buffer intrusion `clamp((r + b - d) / b, 0, 1)`; a zero buffer never penalizes.
    pub fn buffer_intrusion(&self, dist: f32, radius: f32) -> f32 {
        if self.buffer > 0.0 { ((radius + self.buffer - dist) / self.buffer).clamp(0.0, 1.0) } else { 0.0 }
    }

    /// UAV safety intrusion `clamp((s - d) / (s - c), 0, 1)`.
    pub fn safety_intrusion(&self, dist: f32) -> f32 {
        ((self.uav_safety - dist) / (self.uav_safety - self.uav_crash)).clamp(0.0, 1.0)
    }
}

/// One episode's scene, in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// UAV start positions `[N][x, y]`.
    pub uavs: Vec<[f32; 2]>,
    /// Task points `[M][x, y]`.
    pub tasks: Vec<[f32; 2]>,
    /// Obstacles `[K][x, y, radius]`.
    pub obstacles: Vec<[f32; 3]>,
    /// Base station `[x, y]` (on the ground; UAVs fly at the altitude above it).
    pub base: [f32; 2],
}
