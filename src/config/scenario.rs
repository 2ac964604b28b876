//! The scenario's sections of the run configuration (`[scenario]`, `[arena]`, `[dynamics]`,
//! `[sensing]`, `[task]`, `[obstacle]`, `[collision]`, `[comm]`, `[reward]`, `[fixed]`): the
//! task model's parameters, with the paper's values as defaults.

use serde::{Deserialize, Serialize};

use crate::env::LayoutMode;
use crate::env::params::RewardKind;

/// Counts and episode length (paper Table 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Number of UAVs N.
    pub uavs: usize,
    /// Number of task points M (at most N: one task per UAV, eqs. 10-11).
    pub tasks: usize,
    /// Number of circular obstacles K.
    pub obstacles: usize,
    /// Steps per episode.
    pub max_steps: usize,
    /// How each episode's layout is chosen.
    pub layout: LayoutMode,
}

/// The arena.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Arena {
    /// Side of the square arena, m.
    pub size_m: f32,
    /// Flight altitude h above the base station, m (eq. 3).
    pub altitude_m: f32,
}

/// Point-mass dynamics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Dynamics {
    /// Time slot delta, s (eq. 6).
    pub dt_s: f32,
    /// Acceleration of the four moving actions, m/s^2.
    pub accel_mps2: f32,
    /// Speed limit, m/s.
    pub max_speed_mps: f32,
    /// Fraction of velocity lost per step, in [0, 1).
    pub drag: f32,
    /// Extra fraction of velocity removed by "hover", in [0, 1].
    pub hover_brake: f32,
}

/// Sensing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sensing {
    /// Range within which obstacles (their buffer edge) and other UAVs are sensed, m.
    pub radius_m: f32,
    /// Each sensed UAV also shows its velocity and working flag in the observation (6 values
    /// per other UAV instead of 3); off, the paper's observation (offset and sensed flag).
    pub neighbour_state: bool,
}

/// Task points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskCfg {
    /// A free UAV whose path in a step passes within this range completes the task, m.
    pub radius_m: f32,
    /// Minimum distance between task points, and from tasks to UAV starts, in sampled layouts, m.
    pub min_separation_m: f32,
}

/// Obstacles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObstacleCfg {
    /// Smallest sampled obstacle radius, m.
    pub radius_min_m: f32,
    /// Largest sampled obstacle radius, m.
    pub radius_max_m: f32,
    /// Safety buffer around each obstacle, m.
    pub buffer_m: f32,
}

/// UAV-UAV distances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Collision {
    /// Below this distance two UAVs get the collision-risk penalty, m.
    pub uav_safety_m: f32,
    /// Below this distance (at any time within a step) two UAVs crash, m.
    pub uav_crash_m: f32,
}

/// Friis free-space link (eqs. 3-7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Comm {
    /// Carrier frequency, Hz (lambda = c / f).
    pub carrier_hz: f64,
    /// Transmit antenna gain G_T, linear.
    pub tx_gain: f64,
    /// Receive antenna gain G_R, linear.
    pub rx_gain: f64,
    /// System loss factor beta (>= 1), linear.
    pub system_loss: f64,
    /// Receiver sensitivity P_R, W.
    pub rx_power_w: f64,
}

/// Reward weights (eq. 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Reward {
    /// R_F, once per completed task.
    pub task_completion: f32,
    /// Weight of R_L = -w * min_j L_ij / arena size.
    pub distance_weight: f32,
    /// R_c per step at full intrusion into an obstacle buffer.
    pub obstacle_buffer_penalty: f32,
    /// R_c per step at full intrusion into another UAV's safety distance.
    pub uav_safety_penalty: f32,
    /// R_c once at a crash.
    pub crash_penalty: f32,
    /// Reward lost per joule of communication energy.
    pub energy_weight_per_j: f32,
    /// The distance term's form: `nearest` (eq. 8, the paper's), `coverage` (a team reward
    /// for covering the open tasks, completions shared) or `assignment` (potential-based
    /// shaping toward a matched task); see [`crate::env::params::RewardKind`].
    pub kind: RewardKind,
    /// Discount of the `assignment` kind's shaping; set it to the learner's discount (Table 2:
    /// 0.99), so the shaping leaves the optimal policy unchanged.
    pub shaping_discount: f32,
}

/// A hand-placed scene (`scenario.layout = "fixed"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FixedLayout {
    /// UAV start positions `[x, y]`, one per UAV.
    pub uav_starts: Vec<[f32; 2]>,
    /// Task points `[x, y]`, one per task.
    pub tasks: Vec<[f32; 2]>,
    /// Obstacles `[x, y, radius]`, one per obstacle.
    pub obstacles: Vec<[f32; 3]>,
    /// Base station `[x, y]`.
    pub base: [f32; 2],
}

impl Default for Scenario {
    fn default() -> Self {
        Self { uavs: 3, tasks: 3, obstacles: 1, max_steps: 35, layout: LayoutMode::Random }
    }
}

impl Default for Arena {
    fn default() -> Self {
        Self { size_m: 1000.0, altitude_m: 100.0 }
    }
}

impl Default for Dynamics {
    fn default() -> Self {
        Self { dt_s: 1.0, accel_mps2: 30.0, max_speed_mps: 60.0, drag: 0.1, hover_brake: 0.5 }
    }
}

impl Default for Sensing {
    fn default() -> Self {
        Self { radius_m: 200.0, neighbour_state: false }
    }
}

impl Default for TaskCfg {
    fn default() -> Self {
        Self { radius_m: 30.0, min_separation_m: 100.0 }
    }
}

impl Default for ObstacleCfg {
    fn default() -> Self {
        Self { radius_min_m: 60.0, radius_max_m: 120.0, buffer_m: 50.0 }
    }
}

impl Default for Collision {
    fn default() -> Self {
        Self { uav_safety_m: 40.0, uav_crash_m: 5.0 }
    }
}

impl Default for Comm {
    fn default() -> Self {
        Self { carrier_hz: 2.4e9, tx_gain: 1.0, rx_gain: 1.0, system_loss: 1.0, rx_power_w: 1.0e-12 }
    }
}

impl Default for Reward {
    fn default() -> Self {
        Self {
            task_completion: 100.0,
            distance_weight: 1.0,
            obstacle_buffer_penalty: 5.0,
            uav_safety_penalty: 5.0,
            crash_penalty: 100.0,
            energy_weight_per_j: 100.0,
            kind: RewardKind::Nearest,
            shaping_discount: 0.99,
        }
    }
}

impl Default for FixedLayout {
    fn default() -> Self {
        Self {
            uav_starts: vec![[250.0, 100.0], [500.0, 100.0], [750.0, 100.0]],
            tasks: vec![[200.0, 850.0], [500.0, 900.0], [800.0, 800.0]],
            obstacles: vec![[500.0, 500.0, 100.0]],
            base: [500.0, 0.0],
        }
    }
}
