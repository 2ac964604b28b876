//! Fused environment step for wgpu (any CubeCL runtime): one kernel launch per step, one
//! thread per environment.
//!
//! Computes what the tensor-op reference (`src/env/tensor_step.rs`) computes, with the formulas
//! of the fused CPU kernel (`kernels/cpu_step.rs`) in its order, and is tested against the
//! reference step for step (`tests/wgpu_parity.rs`). The state of E environments is one flat
//! device buffer, field-major: each field of [`HostState`] over all environments in turn (see
//! [`CubeLayout`]), plus each environment's slot in the layout bank. The step reads it and
//! writes the next state into a fresh buffer; its outputs go to one more flat buffer, field
//! by field ([`crate::env::StepOutput`]'s fields in order), which the caller cuts into views without copies.
//! Six storage buffers in all, under WebGPU's minimum of eight per shader stage.

#[cfg(feature = "fusion")]
use burn::backend::fusion::custom::TensorSpec;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, backend_extension};
use burn::tensor::{DType, Shape};
use burn_cubecl::cubecl::{self, prelude::*};
use burn_cubecl::kernel::into_contiguous;
use burn_cubecl::ops::numeric::empty_device_dtype;
use burn_cubecl::{CubeBackend, tensor::CubeTensor};

use crate::env::info;
use crate::env::params::{EnvParams, NUM_INFO, NUM_TERMS};
use crate::env::state::HostState;

/// Threads per workgroup.
const CUBE_DIM: u32 = 64;

/// Index of each constant in the parameter buffer (see [`step_params`]).
mod pidx {
    pub const DT: usize = 0;
    pub const DV: usize = 1;
    pub const MAX_SPEED: usize = 2;
    pub const KEEP: usize = 3;
    pub const KEEP_HOVER: usize = 4;
    pub const ARENA: usize = 5;
    pub const SENSING: usize = 6;
    pub const TASK_RADIUS: usize = 7;
    pub const BUFFER: usize = 8;
    pub const UAV_SAFETY: usize = 9;
    pub const UAV_CRASH: usize = 10;
    pub const FRIIS: usize = 11;
    pub const TASK_REWARD: usize = 12;
    pub const DISTANCE_SCALE: usize = 13;
    pub const BUFFER_PENALTY: usize = 14;
    pub const SAFETY_PENALTY: usize = 15;
    pub const CRASH_PENALTY: usize = 16;
    pub const ENERGY_WEIGHT: usize = 17;
    pub const ALTITUDE: usize = 18;
    pub const MAX_STEPS: usize = 19;
    pub const INV_ARENA: usize = 20;
    pub const INV_SPEED: usize = 21;
    pub const LEN: usize = 22;
}

/// The scenario constants as the kernel reads them, computed on the host as the CPU kernel
/// computes them (so `1 / L` and `a dt` round alike).
pub fn step_params(p: &EnvParams) -> Vec<f32> {
    let mut v = vec![0.0; pidx::LEN];
    v[pidx::DT] = p.dt;
    v[pidx::DV] = p.accel * p.dt;
    v[pidx::MAX_SPEED] = p.max_speed;
    v[pidx::KEEP] = p.keep;
    v[pidx::KEEP_HOVER] = p.keep_hover;
    v[pidx::ARENA] = p.arena;
    v[pidx::SENSING] = p.sensing;
    v[pidx::TASK_RADIUS] = p.task_radius;
    v[pidx::BUFFER] = p.buffer;
    v[pidx::UAV_SAFETY] = p.uav_safety;
    v[pidx::UAV_CRASH] = p.uav_crash;
    v[pidx::FRIIS] = p.friis;
    v[pidx::TASK_REWARD] = p.task_reward;
    v[pidx::DISTANCE_SCALE] = p.distance_scale;
    v[pidx::BUFFER_PENALTY] = p.buffer_penalty;
    v[pidx::SAFETY_PENALTY] = p.safety_penalty;
    v[pidx::CRASH_PENALTY] = p.crash_penalty;
    v[pidx::ENERGY_WEIGHT] = p.energy_weight;
    v[pidx::ALTITUDE] = p.altitude;
    v[pidx::MAX_STEPS] = p.max_steps as f32;
    v[pidx::INV_ARENA] = 1.0 / p.arena;
    v[pidx::INV_SPEED] = 1.0 / p.max_speed;
    v
}

/// Sizes of one batch: what the kernel is specialized on (sizes per environment) and its
/// number of environments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CubeLayout {
    /// Environments E.
    pub n_envs: usize,
    /// UAVs N.
    pub n: usize,
    /// Tasks M.
    pub m: usize,
    /// Obstacles K.
    pub k: usize,
    /// Layout row length F.
    pub f: usize,
    /// Layouts per environment in the bank.
    pub depth: usize,
    /// Observation length D ([`EnvParams::obs_dim`]).
    pub d: usize,
}

impl CubeLayout {
    /// The layout of `n_envs` environments of `p` with a bank `depth` deep.
    pub fn new(p: &EnvParams, n_envs: usize, depth: usize) -> Self {
        Self { n_envs, n: p.n_uavs, m: p.n_tasks, k: p.n_obstacles, f: p.layout_len(), depth, d: p.obs_dim() }
    }

    /// Values per environment in the state buffer: `7 N + 3 M + 3 K + 6 + F`.
    pub fn state_width(&self) -> usize {
        7 * self.n + 3 * self.m + 3 * self.k + 6 + self.f
    }

    /// Values per environment in the output buffer: `2 N D + (1 + NUM_TERMS) N + 2 + NUM_INFO`.
    pub fn out_width(&self) -> usize {
        2 * self.n * self.d + (1 + NUM_TERMS) * self.n + 2 + NUM_INFO
    }

    /// Packs a host state (and each environment's bank slot, `resets mod depth`) into the
    /// state buffer's order.
    pub fn pack(&self, s: &HostState) -> Vec<f32> {
        let mut v = Vec::with_capacity(self.state_width() * self.n_envs);
        for field in [&s.pos, &s.vel, &s.free, &s.crashed, &s.bound_task, &s.task_pos, &s.task_open, &s.obstacles] {
            v.extend_from_slice(field);
        }
        for field in [&s.base, &s.steps, &s.ep_return, &s.ep_energy] {
            v.extend_from_slice(field);
        }
        v.extend(s.resets.iter().map(|&r| (r % self.depth as u64) as f32));
        v.extend_from_slice(&s.layouts);
        v
    }

    /// Unpacks a state buffer; the reset counters are the caller's (they are not in it).
    pub fn unpack(&self, v: &[f32], resets: Vec<u64>) -> HostState {
        let e = self.n_envs;
        let mut rest = v;
        let mut take = |width: usize| {
            let (a, b) = rest.split_at(width * e);
            rest = b;
            a.to_vec()
        };
        let (n, m, k) = (self.n, self.m, self.k);
        let (pos, vel, free, crashed, bound_task) = (take(2 * n), take(2 * n), take(n), take(n), take(n));
        let (task_pos, task_open, obstacles, base) = (take(2 * m), take(m), take(3 * k), take(2));
        let (steps, ep_return, ep_energy, _slot) = (take(1), take(1), take(1), take(1));
        let layouts = take(self.f);
        HostState {
            n_envs: e,
            pos,
            vel,
            free,
            crashed,
            bound_task,
            task_pos,
            task_open,
            obstacles,
            base,
            steps,
            ep_return,
            ep_energy,
            resets,
            layouts,
        }
    }
}

/// Backends with the fused environment step: the CubeCL backend (wgpu and every other CubeCL
/// runtime), also under burn's operation fusion (feature `fusion`), where the step is one
/// opaque operation of the fused stream. CPU backends step with `kernels/cpu_step.rs` instead.
#[backend_extension(Cube: cfg(feature = "wgpu"), Fusion: cfg(feature = "fusion"))]
pub trait EnvStepBackend: Backend {
    /// One step of every environment: the state buffer `[E W]`, actions `[E N]` (as floats),
    /// the layout bank `[E depth F]` and the parameters ([`step_params`]) give the next state
    /// buffer and the output buffer `[E O]` (both field-major, see [`CubeLayout`]).
    #[fusion(meta = step_specs)]
    fn env_step(
        state: FloatTensor<Self>,
        actions: FloatTensor<Self>,
        bank: FloatTensor<Self>,
        params: FloatTensor<Self>,
        layout: CubeLayout,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);
}

/// The shapes of [`EnvStepBackend::env_step`]'s outputs, for burn's fusion.
#[cfg(feature = "fusion")]
fn step_specs(
    _state: &TensorSpec,
    _actions: &TensorSpec,
    _bank: &TensorSpec,
    _params: &TensorSpec,
    l: &CubeLayout,
) -> (TensorSpec, TensorSpec) {
    let spec = |width: usize| TensorSpec::new(Shape::new([l.n_envs * width]), DType::F32);
    (spec(l.state_width()), spec(l.out_width()))
}

impl EnvStepBackend for CubeBackend {
    fn env_step(
        state: CubeTensor,
        actions: CubeTensor,
        bank: CubeTensor,
        params: CubeTensor,
        l: CubeLayout,
    ) -> (CubeTensor, CubeTensor) {
        let (state, actions, bank, params) =
            (into_contiguous(state), into_contiguous(actions), into_contiguous(bank), into_contiguous(params));
        let (e, w, o) = (l.n_envs, l.state_width(), l.out_width());
        let (client, device) = (state.client.clone(), state.device.clone());
        let next = empty_device_dtype(client.clone(), device.clone(), Shape::new([e * w]), DType::F32);
        let out = empty_device_dtype(client.clone(), device, Shape::new([e * o]), DType::F32);
        let cubes = (e as u32).div_ceil(CUBE_DIM);
        env_step_kernel::launch(
            &client,
            CubeCount::Static(cubes, 1, 1),
            CubeDim::new_1d(CUBE_DIM),
            state.into_buffer_arg(),
            next.clone().into_buffer_arg(),
            actions.into_buffer_arg(),
            bank.into_buffer_arg(),
            params.into_buffer_arg(),
            out.clone().into_buffer_arg(),
            e as u32,
            l.n,
            l.m,
            l.k,
            l.f,
            l.depth,
            l.d,
        );
        (next, out)
    }
}

/// Guards divisions by a squared length that may be zero (as `cpu_step::EPS`).
const EPS: f32 = 1e-9;
/// Stands for "no candidate" in minimum searches.
const BIG: f32 = 1.0e30;

/// Distance from `q` to the segment `a -> b` (as `cpu_step::segment_point_dist`).
#[cube]
fn segment_point_dist(ax: f32, ay: f32, bx: f32, by: f32, qx: f32, qy: f32) -> f32 {
    let dx = bx - ax;
    let dy = by - ay;
    let wx = qx - ax;
    let wy = qy - ay;
    let t = f32::clamp((wx * dx + wy * dy) / (dx * dx + dy * dy + EPS), 0.0f32, 1.0f32);
    let cx = ax + t * dx - qx;
    let cy = ay + t * dy - qy;
    f32::sqrt(cx * cx + cy * cy)
}

/// Where each field of the state buffer starts (field-major, see [`CubeLayout`]): UAV positions
/// at 0, then the fields below in this order.
#[derive(CubeType)]
struct Fields {
    vel: usize,
    free: usize,
    crashed: usize,
    bound: usize,
    task: usize,
    open: usize,
    obst: usize,
    base: usize,
    steps: usize,
    ret: usize,
    energy: usize,
    slot: usize,
    layout: usize,
}

/// The field offsets of a state buffer of `ne` environments.
#[cube]
fn fields(ne: usize, #[comptime] n: usize, #[comptime] m: usize, #[comptime] k: usize) -> Fields {
    let base = ne * comptime!(7 * n + 3 * m + 3 * k);
    Fields {
        vel: ne * comptime!(2 * n),
        free: ne * comptime!(4 * n),
        crashed: ne * comptime!(5 * n),
        bound: ne * comptime!(6 * n),
        task: ne * comptime!(7 * n),
        open: ne * comptime!(7 * n + 2 * m),
        obst: ne * comptime!(7 * n + 3 * m),
        base,
        steps: base + ne * 2,
        ret: base + ne * 3,
        energy: base + ne * 4,
        slot: base + ne * 5,
        layout: base + ne * 6,
    }
}

/// Writes the observations of environment `e` (state buffer `s` with fields at `o`) into
/// `out` from `at` on (`[N, D]`, as `cpu_step::observe`).
#[cube]
#[allow(clippy::too_many_arguments)]
fn observe(
    s: &mut [f32],
    out: &mut [f32],
    params: &[f32],
    e: usize,
    o: &Fields,
    at: usize,
    #[comptime] n: usize,
    #[comptime] m: usize,
    #[comptime] k: usize,
    #[comptime] d: usize,
) {
    let inv_l = params[pidx::INV_ARENA];
    let inv_v = params[pidx::INV_SPEED];
    let sensing = params[pidx::SENSING];
    let buffer = params[pidx::BUFFER];
    let altitude = params[pidx::ALTITUDE];
    let bx0 = s[o.base + e * 2];
    let by0 = s[o.base + e * 2 + 1];
    for i in 0..n {
        let u = e * n + i;
        let x = s[u * 2];
        let y = s[u * 2 + 1];
        let mut c = at + i * d;
        out[c] = x * inv_l;
        out[c + 1] = y * inv_l;
        out[c + 2] = s[o.vel + u * 2] * inv_v;
        out[c + 3] = s[o.vel + u * 2 + 1] * inv_v;
        out[c + 4] = s[o.free + u];
        out[c + 5] = s[o.crashed + u];
        c += 6;
        for j in 0..m {
            out[c] = (s[o.task + (e * m + j) * 2] - x) * inv_l;
            out[c + 1] = (s[o.task + (e * m + j) * 2 + 1] - y) * inv_l;
            out[c + 2] = s[o.open + e * m + j];
            c += 3;
        }
        for j in 0..n {
            if j != i {
                let dx = s[(e * n + j) * 2] - x;
                let dy = s[(e * n + j) * 2 + 1] - y;
                let near = if f32::sqrt(dx * dx + dy * dy) <= sensing { 1.0f32 } else { 0.0f32 };
                let sensed = (1.0f32 - s[o.crashed + e * n + j]) * near;
                out[c] = dx * inv_l * sensed;
                out[c + 1] = dy * inv_l * sensed;
                // `sensing.neighbour_state`: 6 values per other UAV, which `d` tells.
                if comptime!(d > 8 + 3 * m + 3 * (n - 1) + 4 * k) {
                    out[c + 2] = s[o.vel + (e * n + j) * 2] * inv_v * sensed;
                    out[c + 3] = s[o.vel + (e * n + j) * 2 + 1] * inv_v * sensed;
                    out[c + 4] = s[o.free + e * n + j] * sensed;
                    c += 3;
                }
                out[c + 2] = sensed;
                c += 3;
            }
        }
        for q in 0..k {
            let ob = o.obst + (e * k + q) * 3;
            let dx = s[ob] - x;
            let dy = s[ob + 1] - y;
            let r = s[ob + 2];
            let sensed = if f32::sqrt(dx * dx + dy * dy) - (r + buffer) <= sensing { 1.0f32 } else { 0.0f32 };
            out[c] = dx * inv_l * sensed;
            out[c + 1] = dy * inv_l * sensed;
            out[c + 2] = (r + buffer) * inv_l * sensed;
            out[c + 3] = sensed;
            c += 4;
        }
        let bx = x - bx0;
        let by = y - by0;
        out[c] = f32::sqrt(bx * bx + by * by + altitude * altitude) * inv_l;
        out[c + 1] = s[o.steps + e] / params[pidx::MAX_STEPS];
    }
}

/// One step of environment `ABSOLUTE_POS` (as `cpu_step::step`, section by section).
#[cube(launch)]
#[allow(clippy::too_many_arguments)]
fn env_step_kernel(
    state: &[f32],
    s: &mut [f32],
    actions: &[f32],
    bank: &[f32],
    params: &[f32],
    out: &mut [f32],
    n_envs: u32,
    #[comptime] n: usize,
    #[comptime] m: usize,
    #[comptime] k: usize,
    #[comptime] f: usize,
    #[comptime] depth: usize,
    #[comptime] d: usize,
) {
    let ne = n_envs as usize;
    let e = ABSOLUTE_POS;
    if e >= ne {
        terminate!();
    }
    let o = fields(ne, n, m, k);
    // Offsets in the output buffer (`StepOutput`'s fields in order).
    let o_next_obs = ne * comptime!(n * d);
    let o_reward = o_next_obs * 2;
    let o_terms = o_reward + ne * n;
    let o_done = o_terms + ne * comptime!(NUM_TERMS * n);
    let o_terminated = o_done + ne;
    let o_episode = o_terminated + ne;

    // 0. This environment's state into the new buffer.
    for c in 0..comptime!(2 * n) {
        s[e * comptime!(2 * n) + c] = state[e * comptime!(2 * n) + c];
        s[o.vel + e * comptime!(2 * n) + c] = state[o.vel + e * comptime!(2 * n) + c];
    }
    for c in 0..n {
        s[o.free + e * n + c] = state[o.free + e * n + c];
        s[o.crashed + e * n + c] = state[o.crashed + e * n + c];
        s[o.bound + e * n + c] = state[o.bound + e * n + c];
    }
    for c in 0..m {
        s[o.task + e * comptime!(2 * m) + c * 2] = state[o.task + e * comptime!(2 * m) + c * 2];
        s[o.task + e * comptime!(2 * m) + c * 2 + 1] = state[o.task + e * comptime!(2 * m) + c * 2 + 1];
        s[o.open + e * m + c] = state[o.open + e * m + c];
    }
    for c in 0..comptime!(3 * k) {
        s[o.obst + e * comptime!(3 * k) + c] = state[o.obst + e * comptime!(3 * k) + c];
    }
    s[o.base + e * 2] = state[o.base + e * 2];
    s[o.base + e * 2 + 1] = state[o.base + e * 2 + 1];
    s[o.steps + e] = state[o.steps + e];
    s[o.ret + e] = state[o.ret + e];
    s[o.energy + e] = state[o.energy + e];
    s[o.slot + e] = state[o.slot + e];
    for c in 0..f {
        s[o.layout + e * f + c] = state[o.layout + e * f + c];
    }

    let dt = params[pidx::DT];
    let arena = params[pidx::ARENA];
    let mut new_pos = Array::<f32>::new(comptime!(2 * n));
    let mut crash_now = Array::<f32>::new(n);
    let mut claim = Array::<u32>::new(n);
    let mut has_claim = Array::<u32>::new(n);
    let mut claim_dist = Array::<f32>::new(n);
    let mut bound_now = Array::<f32>::new(n);
    let mut free0 = Array::<f32>::new(n);

    // 1. Dynamics of working UAVs.
    for i in 0..n {
        let u = e * n + i;
        let a = actions[u];
        let mut dir_x = 0.0f32.runtime();
        let mut dir_y = 0.0f32.runtime();
        let mut keep = params[pidx::KEEP];
        if a == 0.0f32 {
            dir_y = 1.0f32;
        } else if a == 1.0f32 {
            dir_y = -1.0f32;
        } else if a == 2.0f32 {
            dir_x = -1.0f32;
        } else if a == 3.0f32 {
            dir_x = 1.0f32;
        } else if a == 4.0f32 {
            keep = params[pidx::KEEP_HOVER];
        }
        let fr = s[o.free + u];
        let vx = s[o.vel + u * 2] * keep + dir_x * params[pidx::DV];
        let vy = s[o.vel + u * 2 + 1] * keep + dir_y * params[pidx::DV];
        let speed = f32::sqrt(vx * vx + vy * vy);
        let scale = f32::min(params[pidx::MAX_SPEED] / f32::max(speed, EPS), 1.0f32) * fr;
        let vx = vx * scale;
        let vy = vy * scale;
        s[o.vel + u * 2] = vx;
        s[o.vel + u * 2 + 1] = vy;
        new_pos[i * 2] = f32::clamp(s[u * 2] + vx * dt, 0.0f32, arena);
        new_pos[i * 2 + 1] = f32::clamp(s[u * 2 + 1] + vy * dt, 0.0f32, arena);
    }
    // 2. Crashes along each UAV's path: obstacles, then other alive UAVs.
    for i in 0..n {
        let u = e * n + i;
        let alive = 1.0f32 - s[o.crashed + u];
        let ax = s[u * 2];
        let ay = s[u * 2 + 1];
        let bx = new_pos[i * 2];
        let by = new_pos[i * 2 + 1];
        let mut hit = 0.0f32.runtime();
        for q in 0..k {
            let ob = o.obst + (e * k + q) * 3;
            if segment_point_dist(ax, ay, bx, by, s[ob], s[ob + 1]) < s[ob + 2] {
                hit = 1.0f32;
            }
        }
        for j in 0..n {
            if j != i {
                let pjx = s[(e * n + j) * 2];
                let pjy = s[(e * n + j) * 2 + 1];
                let r0x = ax - pjx;
                let r0y = ay - pjy;
                let drx = (bx - ax) - (new_pos[j * 2] - pjx);
                let dry = (by - ay) - (new_pos[j * 2 + 1] - pjy);
                let t = f32::clamp(-(r0x * drx + r0y * dry) / (drx * drx + dry * dry + EPS), 0.0f32, 1.0f32);
                let cx = r0x + t * drx;
                let cy = r0y + t * dry;
                if s[o.crashed + e * n + j] == 0.0f32 && f32::sqrt(cx * cx + cy * cy) < params[pidx::UAV_CRASH] {
                    hit = 1.0f32;
                }
            }
        }
        crash_now[i] = alive * hit;
    }
    // 3. Task binding: each working UAV claims the nearest open task its path reached; each
    //    claimed task goes to its nearest claimant (lowest index on ties).
    for i in 0..n {
        let u = e * n + i;
        has_claim[i] = 0;
        claim[i] = 0;
        claim_dist[i] = BIG;
        bound_now[i] = 0.0f32;
        if s[o.free + u] != 0.0f32 && crash_now[i] == 0.0f32 {
            for j in 0..m {
                let t = o.task + (e * m + j) * 2;
                let dist =
                    segment_point_dist(s[u * 2], s[u * 2 + 1], new_pos[i * 2], new_pos[i * 2 + 1], s[t], s[t + 1]);
                if s[o.open + e * m + j] != 0.0f32 && dist <= params[pidx::TASK_RADIUS] && dist < claim_dist[i] {
                    has_claim[i] = 1;
                    claim[i] = j as u32;
                    claim_dist[i] = dist;
                }
            }
        }
    }
    for j in 0..m {
        let mut found = false.runtime();
        let mut winner = 0usize.runtime();
        let mut best = BIG.runtime();
        for i in 0..n {
            if has_claim[i] == 1 && claim[i] == j as u32 && (!found || claim_dist[i] < best) {
                found = true;
                winner = i;
                best = claim_dist[i];
            }
        }
        if found {
            bound_now[winner] = 1.0f32;
            s[o.bound + e * n + winner] = j as f32;
            s[o.open + e * m + j] = 0.0f32;
        }
    }
    // 4. Commit positions and statuses.
    for i in 0..n {
        let u = e * n + i;
        free0[i] = s[o.free + u];
        s[u * 2] = new_pos[i * 2];
        s[u * 2 + 1] = new_pos[i * 2 + 1];
        s[o.crashed + u] = f32::max(s[o.crashed + u], crash_now[i]);
        s[o.free + u] = s[o.free + u] * ((1.0f32 - crash_now[i]) * (1.0f32 - bound_now[i]));
        if s[o.free + u] == 0.0f32 {
            s[o.vel + u * 2] = 0.0f32;
            s[o.vel + u * 2 + 1] = 0.0f32;
        }
    }
    // 5. Rewards (eq. 8) at the new positions.
    let buffer = params[pidx::BUFFER];
    let bsx = s[o.base + e * 2];
    let bsy = s[o.base + e * 2 + 1];
    let mut any_open = false.runtime();
    for j in 0..m {
        if s[o.open + e * m + j] != 0.0f32 {
            any_open = true;
        }
    }
    let mut team = 0.0f32.runtime();
    let mut energy = 0.0f32.runtime();
    for i in 0..n {
        let u = e * n + i;
        let x = s[u * 2];
        let y = s[u * 2 + 1];
        let r_f = params[pidx::TASK_REWARD] * bound_now[i];
        let mut nearest = BIG.runtime();
        for j in 0..m {
            if s[o.open + e * m + j] != 0.0f32 {
                let t = o.task + (e * m + j) * 2;
                let dx = s[t] - x;
                let dy = s[t + 1] - y;
                nearest = f32::min(nearest, f32::sqrt(dx * dx + dy * dy));
            }
        }
        let r_l = if any_open { -params[pidx::DISTANCE_SCALE] * nearest * s[o.free + u] } else { 0.0f32 };
        let mut intrusion = 0.0f32.runtime();
        if buffer > 0.0f32 {
            for q in 0..k {
                let ob = o.obst + (e * k + q) * 3;
                let dx = s[ob] - x;
                let dy = s[ob + 1] - y;
                let dist = f32::sqrt(dx * dx + dy * dy);
                intrusion += f32::clamp((s[ob + 2] + buffer - dist) / buffer, 0.0f32, 1.0f32);
            }
        }
        let mut safety = 0.0f32.runtime();
        for j in 0..n {
            if j != i && s[o.crashed + e * n + j] == 0.0f32 {
                let dx = s[(e * n + j) * 2] - x;
                let dy = s[(e * n + j) * 2 + 1] - y;
                let dist = f32::sqrt(dx * dx + dy * dy);
                safety += f32::clamp(
                    (params[pidx::UAV_SAFETY] - dist) / (params[pidx::UAV_SAFETY] - params[pidx::UAV_CRASH]),
                    0.0f32,
                    1.0f32,
                );
            }
        }
        let r_c = -free0[i] * (params[pidx::BUFFER_PENALTY] * intrusion + params[pidx::SAFETY_PENALTY] * safety)
            - params[pidx::CRASH_PENALTY] * crash_now[i];
        let dx = x - bsx;
        let dy = y - bsy;
        let h = params[pidx::ALTITUDE];
        let e_com = free0[i] * (params[pidx::FRIIS] * (dx * dx + dy * dy + h * h)) * dt;
        let total = r_f + r_l + r_c - params[pidx::ENERGY_WEIGHT] * e_com;
        out[o_reward + u] = total;
        out[o_terms + u * NUM_TERMS] = r_f;
        out[o_terms + u * NUM_TERMS + 1] = r_l;
        out[o_terms + u * NUM_TERMS + 2] = r_c;
        out[o_terms + u * NUM_TERMS + 3] = e_com;
        team += total;
        energy += e_com;
    }
    // 6. Episode bookkeeping, final observation, auto-reset from the bank.
    let steps = s[o.steps + e] + 1.0f32;
    s[o.steps + e] = steps;
    s[o.ret + e] = s[o.ret + e] + team;
    s[o.energy + e] = s[o.energy + e] + energy;
    let mut any_free = false.runtime();
    let mut crashes = 0.0f32.runtime();
    for i in 0..n {
        if s[o.free + e * n + i] != 0.0f32 {
            any_free = true;
        }
        crashes += s[o.crashed + e * n + i];
    }
    let mut completed = 0.0f32.runtime();
    for j in 0..m {
        completed += 1.0f32 - s[o.open + e * m + j];
    }
    let terminated = !any_open || !any_free;
    let done = terminated || steps >= params[pidx::MAX_STEPS];
    out[o_done + e] = if done { 1.0f32 } else { 0.0f32 };
    out[o_terminated + e] = if terminated { 1.0f32 } else { 0.0f32 };
    out[o_episode + e * NUM_INFO + info::COMPLETED] = completed;
    out[o_episode + e * NUM_INFO + info::CRASHES] = crashes;
    out[o_episode + e * NUM_INFO + info::ENERGY] = s[o.energy + e];
    out[o_episode + e * NUM_INFO + info::STEPS] = steps;
    out[o_episode + e * NUM_INFO + info::RETURN] = s[o.ret + e];
    observe(s, out, params, e, &o, o_next_obs + e * comptime!(n * d), n, m, k, d);
    if done {
        let mut slot = s[o.slot + e] + 1.0f32;
        if slot as usize >= depth {
            slot = 0.0f32;
        }
        s[o.slot + e] = slot;
        let row = (e * depth + slot as usize) * f;
        for c in 0..comptime!(2 * n) {
            s[e * comptime!(2 * n) + c] = bank[row + c];
            s[o.vel + e * comptime!(2 * n) + c] = 0.0f32;
        }
        for i in 0..n {
            s[o.free + e * n + i] = 1.0f32;
            s[o.crashed + e * n + i] = 0.0f32;
            s[o.bound + e * n + i] = -1.0f32;
        }
        for c in 0..comptime!(2 * m) {
            s[o.task + e * comptime!(2 * m) + c] = bank[row + comptime!(2 * n) + c];
        }
        for j in 0..m {
            s[o.open + e * m + j] = 1.0f32;
        }
        for c in 0..comptime!(3 * k) {
            s[o.obst + e * comptime!(3 * k) + c] = bank[row + comptime!(2 * n + 2 * m) + c];
        }
        s[o.base + e * 2] = bank[row + comptime!(2 * n + 2 * m + 3 * k)];
        s[o.base + e * 2 + 1] = bank[row + comptime!(2 * n + 2 * m + 3 * k + 1)];
        s[o.steps + e] = 0.0f32;
        s[o.ret + e] = 0.0f32;
        s[o.energy + e] = 0.0f32;
        for c in 0..f {
            s[o.layout + e * f + c] = bank[row + c];
        }
        observe(s, out, params, e, &o, e * comptime!(n * d), n, m, k, d);
    } else {
        for c in 0..comptime!(n * d) {
            out[e * comptime!(n * d) + c] = out[o_next_obs + e * comptime!(n * d) + c];
        }
    }
}
