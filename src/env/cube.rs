//! The cube engine's side of a batch: the state as one flat device buffer, stepped by the
//! fused CubeCL kernel (`kernels/wgpu_step.rs`), and the step outputs cut from its output
//! buffer as views (no copies).

use burn::backend::Dispatch;
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::params::{EnvParams, NUM_INFO, NUM_TERMS};
use super::state::HostState;
use super::{LAYOUT_BANK_DEPTH, LayoutBank, StepOutput};
use crate::env::kernels::wgpu_step::{CubeLayout, EnvStepBackend, step_params};

/// A batch's state on the cube engine.
pub(super) struct CubeEnv {
    /// The state buffer `[E W]` (field-major, see [`CubeLayout`]).
    state: Tensor<1>,
    /// Reset counters `[E]` (kept beside the buffer: floats count exactly only to 2^24).
    resets: Tensor<1, Int>,
    /// The scenario constants the kernel reads.
    params: Tensor<1>,
    /// Upcoming layouts, as on the tensor engine.
    pub(super) bank: LayoutBank,
    layout: CubeLayout,
}

impl CubeEnv {
    /// Uploads `host` (and the scenario's constants) to `device`.
    pub(super) fn new(p: &EnvParams, host: &HostState, bank: LayoutBank, device: &Device) -> Self {
        let layout = CubeLayout::new(p, host.n_envs, LAYOUT_BANK_DEPTH);
        let params = step_params(p);
        let len = params.len();
        let (state, resets) = upload(&layout, host, device);
        Self { state, resets, params: Tensor::from_data(TensorData::new(params, [len]), device), bank, layout }
    }

    /// Replaces the state with `host` (the bank is the caller's to refill).
    pub(super) fn load(&mut self, host: &HostState, device: &Device) {
        (self.state, self.resets) = upload(&self.layout, host, device);
    }

    /// The reset counters (a read-back).
    pub(super) fn resets(&self) -> Vec<u64> {
        let counts = self.resets.clone().try_into_vec_as::<i64>().expect("reset counters read back");
        counts.into_iter().map(|r| r as u64).collect()
    }

    /// A host copy of the state (a read-back).
    pub(super) fn snapshot(&self) -> HostState {
        let v = self.state.clone().try_into_vec_as::<f32>().expect("env state reads back");
        self.layout.unpack(&v, self.resets())
    }

    /// The current episodes' layout rows `[E, F]` (a view of the state buffer).
    pub(super) fn layouts(&self) -> Tensor<2> {
        let l = self.layout;
        let at = (l.state_width() - l.f) * l.n_envs;
        self.state.clone().narrow(0, at, l.f * l.n_envs).reshape([l.n_envs, l.f])
    }

    /// Advances every environment one step: one kernel launch, plus the actions' conversion to
    /// floats and the reset counters' update.
    pub(super) fn step(&mut self, actions: Tensor<2, Int>) -> StepOutput {
        let l = self.layout;
        let (e, n, d) = (l.n_envs, l.n, l.d);
        let actions = actions.float().reshape([e * n]);
        let bank = self.bank.rows.clone().reshape([e * l.depth * l.f]);
        let (next, out) = <Dispatch as EnvStepBackend>::env_step(
            self.state.clone().into_dispatch(),
            actions.into_dispatch(),
            bank.into_dispatch(),
            self.params.clone().into_dispatch(),
            l,
        );
        self.state = Tensor::from_dispatch(next);
        let out = Tensor::<1>::from_dispatch(out);
        let mut at = 0;
        let mut cut = |len: usize| {
            let view = out.clone().narrow(0, at, len);
            at += len;
            view
        };
        let obs = cut(e * n * d).reshape([e, n, d]);
        let next_obs = cut(e * n * d).reshape([e, n, d]);
        let reward = cut(e * n).reshape([e, n]);
        let terms = cut(e * n * NUM_TERMS).reshape([e, n, NUM_TERMS]);
        let done = cut(e);
        let terminated = cut(e);
        let episode = cut(e * NUM_INFO).reshape([e, NUM_INFO]);
        self.resets = self.resets.clone() + done.clone().int();
        StepOutput { obs, next_obs, reward, terms, done, terminated, episode }
    }
}

/// `host` as the state buffer and the reset counters on `device`.
fn upload(layout: &CubeLayout, host: &HostState, device: &Device) -> (Tensor<1>, Tensor<1, Int>) {
    let packed = layout.pack(host);
    let len = packed.len();
    let resets: Vec<i64> = host.resets.iter().map(|&r| r as i64).collect();
    (
        Tensor::from_data(TensorData::new(packed, [len]), device),
        Tensor::from_data(TensorData::new(resets, [host.n_envs]), device),
    )
}
