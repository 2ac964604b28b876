//! The batched multi-UAV task environment (paper section 3 and 4.1; docs/design.md section 2).
//!
//! E environments x N UAVs step in lockstep. Per step, each UAV takes one of 5 actions
//! `<front, back, left, right, hover>` (+y, -y, -x, +x thrust, or brake); working UAVs move as
//! point masses with drag and a speed limit; crashes (obstacle body, or two UAVs closer than the
//! crash distance at any time in the step) and task reaches are checked along the swept path;
//! each working UAV claims the nearest open task its path reached and each claimed task goes to
//! its nearest claimant (eqs. 10-11), after which the UAV holds position. Rewards follow eq. 8:
//! `R_i = R_F + R_L + R_c - w_E E_com-i` with `R_L = -w_L min_j L_ij / L` over open tasks (eq. 1),
//! `R_c` from obstacle-buffer and UAV-safety intrusions (eq. 2) and crashes, and the Friis
//! transmit power `P_T = (4 pi)^2 d^2 beta P_R / (G_T G_R lambda^2)` over the 3D distance `d` to the
//! base station (eqs. 3-5), `E_com-i = sum_n P_T[n] delta` (eq. 6). `reward.kind` ([`RewardKind`]) replaces `R_L`
//! with a team coverage term or a potential-based shaping term. An episode ends when every
//! task is done or no UAV is working (terminated) or at the step limit (truncated); finished
//! environments reset themselves inside the batch.
//!
//! Observation of UAV i (`D = 8 + 3M + 3(N-1) + 4K` values, lengths over the arena size L):
//! own position / L (2), velocity / v_max (2), working flag, crashed flag; per task: offset / L (2)
//! and open flag; per other UAV (ascending index): offset / L (2) and sensed flag, zeros when out
//! of sensing range or crashed (with `sensing.neighbour_state`, 6 values: offset / L (2),
//! velocity / v_max (2), working flag and sensed flag, so `D = 8 + 3M + 6(N-1) + 4K`); per
//! obstacle: offset / L (2), (radius + buffer) / L and sensed flag, zeros when its buffer edge
//! is out of sensing range; 3D distance to the base station / L; step / T. The global state for centralized critics is all N observations, `[E, N * D]`.

#[cfg(feature = "wgpu")]
mod cube;
/// The environment step's fused kernels (files in `kernels/`), each computing what the
/// tensor-op step (`tensor_step`) computes, and tested against it.
#[path = "../../kernels"]
pub mod kernels {
    pub mod cpu_step;
    #[cfg(feature = "wgpu")]
    pub mod wgpu_step;
}
mod bank;
pub mod layout;
pub mod params;
pub mod state;
pub mod tensor_step;

use anyhow::Result;
use burn::tensor::{Device, Int, Tensor, TensorData};

pub use crate::backend::Engine;
use crate::env::kernels::cpu_step::{self, HostStepOut, Scratch};
use crate::memory::available_bytes;
use bank::{LayoutBank, LayoutKeys, layout_row};
pub use params::{
    EnvParams, Layout, LayoutMode, NUM_ACTIONS, NUM_INFO, NUM_TERMS, OBS_NEIGHBOUR_DIM, OBS_ROUNDING, OBS_UAV_DIM,
    OBS_WORKING, RewardKind,
};
pub use state::HostState;
use tensor_step::{StepConsts, TensorState};

/// Index of each value in [`StepOutput::episode`].
pub mod info {
    /// Tasks completed in the episode.
    pub const COMPLETED: usize = 0;
    /// UAVs crashed in the episode.
    pub const CRASHES: usize = 1;
    /// Team communication energy, J.
    pub const ENERGY: usize = 2;
    /// Steps the episode lasted.
    pub const STEPS: usize = 3;
    /// Team return (sum over UAVs and steps).
    pub const RETURN: usize = 4;
}

/// The version of the observation layout of the module docs (the order and meaning of one
/// UAV's observation values, `sensing.neighbour_state`'s variant included): raised whenever
/// either changes, so that a policy exported with its version (`uav-marl export`) is never fed
/// observations it was not trained on.
pub const OBS_LAYOUT_VERSION: u32 = 1;

/// Layouts kept on the device per environment by the tensor and cube engines; the host tops the bank up
/// every `LAYOUT_BANK_DEPTH` steps (one read-back of the reset counters).
pub const LAYOUT_BANK_DEPTH: usize = 32;

/// What one step returns.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// Observations to act on `[E, N, D]`: of the new episode where one just ended.
    pub obs: Tensor<3>,
    /// Observations reached by this step `[E, N, D]`, before any auto-reset (for replay).
    pub next_obs: Tensor<3>,
    /// Reward of each UAV `[E, N]` (eq. 8).
    pub reward: Tensor<2>,
    /// Reward terms `[E, N, 4]`: R_F, R_L, R_c, and E_com-i in joules (weighted by
    /// `reward.energy_weight_per_j` in `reward`).
    pub terms: Tensor<3>,
    /// 1 where the episode ended this step `[E]`.
    pub done: Tensor<1>,
    /// 1 where it ended by termination rather than the step limit `[E]`.
    pub terminated: Tensor<1>,
    /// Info of the episode that ended `[E, 5]` (see [`info`]; meaningful where `done`).
    pub episode: Tensor<2>,
}

impl StepOutput {
    /// The global state after this step `[E, N * D]` (all observations, for centralized critics).
    pub fn state(&self) -> Tensor<2> {
        let [e, n, d] = self.obs.dims();
        self.obs.clone().reshape([e, n * d])
    }
}

/// One fused step of `state`, each ended episode reset to the next layout of its stream when
/// `auto_reset` (the one place the fused engine's resets draw their layouts).
#[allow(clippy::too_many_arguments)]
fn fused_step(
    p: &EnvParams,
    keys: &LayoutKeys,
    failures: &mut u64,
    state: &mut HostState,
    actions: &[i64],
    out: &mut HostStepOut,
    scratch: &mut Scratch,
    auto_reset: bool,
) {
    let len = p.layout_len();
    cpu_step::step(p, state, actions, out, scratch, |e, s| {
        auto_reset.then(|| layout_row(p, keys, failures, e, s.resets[e] + 1, Some(&s.layouts[e * len..(e + 1) * len])))
    });
}

enum Inner {
    Fused {
        state: HostState,
        out: HostStepOut,
        scratch: Scratch,
    },
    Tensor {
        state: TensorState,
        consts: StepConsts,
        bank: LayoutBank,
    },
    #[cfg(feature = "wgpu")]
    Cube(cube::CubeEnv),
}

/// E environments stepping in lockstep on one device.
pub struct BatchedEnv {
    params: EnvParams,
    device: Device,
    keys: LayoutKeys,
    n_envs: usize,
    layout_failures: u64,
    inner: Inner,
}

impl BatchedEnv {
    /// Builds `n_envs` environments of the scenario `p` (see `Config::env_params`), each at
    /// the first layout of its stream under `seed`.
    pub fn new(p: &EnvParams, n_envs: usize, seed: u64, device: &Device, engine: Engine) -> Result<Self> {
        Self::with_seeds(p, n_envs, &[seed], device, engine)
    }

    /// Builds `per_seed` environments for each of `seeds`, seed-major (the environments of
    /// `seeds[s]` are `s * per_seed ..`), each equal to the same environment of a batch built
    /// by [`BatchedEnv::new`] for that seed alone.
    pub fn with_seeds(p: &EnvParams, per_seed: usize, seeds: &[u64], device: &Device, engine: Engine) -> Result<Self> {
        anyhow::ensure!(per_seed >= 1, "the number of environments must be at least 1 (got {per_seed})");
        anyhow::ensure!(!seeds.is_empty(), "at least one seed is needed");
        let params = p.clone();
        let n_envs = per_seed.saturating_mul(seeds.len());
        let bytes = Self::bytes_needed(&params, n_envs, engine);
        crate::memory::ensure_fits(&[("the environments", bytes, "--envs or train.envs")], available_bytes())?;
        for &seed in seeds {
            Layout::check_sampling(&params, seed, 256)?;
        }
        let keys = LayoutKeys { seeds: seeds.to_vec(), per_seed };
        let mut failures = 0;
        let mut state = HostState::new(&params, n_envs);
        for e in 0..n_envs {
            let row = layout_row(&params, &keys, &mut failures, e, 0, None);
            state.load_layout(&params, e, &row);
        }
        let inner = match engine {
            Engine::Fused => {
                Inner::Fused { out: HostStepOut::new(&params, n_envs), state, scratch: Scratch::default() }
            }
            Engine::Tensor => {
                let mut bank = LayoutBank::new(n_envs, params.layout_len(), device);
                bank.refill(&params, &keys, &mut failures, &state.resets, device);
                Inner::Tensor {
                    state: TensorState::from_host(&params, &state, device),
                    consts: StepConsts::new(&params, device),
                    bank,
                }
            }
            #[cfg(feature = "wgpu")]
            Engine::Cube => {
                anyhow::ensure!(
                    crate::backend::is_gpu(device),
                    "the cube engine runs on wgpu devices; on CPU backends use the fused engine (--engine fused)"
                );
                anyhow::ensure!(
                    params.reward_kind == RewardKind::Nearest,
                    "reward.kind = {:?} runs on the fused (CPU) and tensor engines; the cube engine computes eq. 8 \
                     only: on wgpu use --engine tensor",
                    params.reward_kind
                );
                let mut bank = LayoutBank::new(n_envs, params.layout_len(), device);
                bank.refill(&params, &keys, &mut failures, &state.resets, device);
                Inner::Cube(cube::CubeEnv::new(&params, &state, bank, device))
            }
            #[cfg(not(feature = "wgpu"))]
            Engine::Cube => anyhow::bail!(
                "the cube engine needs the `wgpu` feature: rebuild with `cargo build --release --features wgpu`"
            ),
        };
        Ok(Self { params, device: device.clone(), keys, n_envs, layout_failures: failures, inner })
    }

    /// Bytes that `n_envs` environments of `p` take on `engine`: the state with its layout
    /// rows, the step outputs and the observations acted on (host and device copies), so that
    /// [`crate::memory::ensure_fits`] can refuse a batch before it is built.
    pub fn bytes_needed(p: &EnvParams, n_envs: usize, engine: Engine) -> u64 {
        let (n, m, k, d, l) = (p.n_uavs, p.n_tasks, p.n_obstacles, p.obs_dim(), p.layout_len());
        let state = 4 * (7 * n + 3 * m + 3 * k + 5 + l) + 8;
        let out = 4 * (2 * n * d + 5 * n + 2 + NUM_INFO);
        let per_env = 4 * n * d
            + match engine {
                // The host step output and its tensor copies.
                Engine::Fused => state + 2 * out,
                // The host and device state, and both copies of the layout bank.
                Engine::Tensor => 2 * state + out + 2 * 4 * LAYOUT_BANK_DEPTH * l,
                // The same, the bank slot in both state buffers of a step, and the action floats.
                Engine::Cube => 2 * (state + 4) + out + 2 * 4 * LAYOUT_BANK_DEPTH * l + 4 * n,
            };
        (per_env as u64).saturating_mul(n_envs as u64)
    }

    /// The flattened scenario constants.
    pub fn params(&self) -> &EnvParams {
        &self.params
    }

    /// Number of environments E.
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }

    /// The device the outputs live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Which engine steps this batch.
    pub fn engine(&self) -> Engine {
        match self.inner {
            Inner::Fused { .. } => Engine::Fused,
            Inner::Tensor { .. } => Engine::Tensor,
            #[cfg(feature = "wgpu")]
            Inner::Cube(_) => Engine::Cube,
        }
    }

    /// How often a layout could not be sampled and the previous one was reused (0 for every
    /// config that passes start-up checks; reported so that it never goes unnoticed).
    pub fn layout_failures(&self) -> u64 {
        self.layout_failures
    }

    /// The layout rows of the current episodes `[E, L]` (metres, see [`Layout::to_row`]).
    pub fn layouts(&self) -> Tensor<2> {
        match &self.inner {
            Inner::Fused { state, .. } => Tensor::from_data(
                TensorData::new(state.layouts.clone(), [self.n_envs, self.params.layout_len()]),
                &self.device,
            ),
            Inner::Tensor { state, .. } => state.layouts.clone(),
            #[cfg(feature = "wgpu")]
            Inner::Cube(env) => env.layouts(),
        }
    }

    /// Observations of the current state `[E, N, D]`.
    pub fn observe(&self) -> Tensor<3> {
        let p = &self.params;
        match &self.inner {
            Inner::Fused { state, .. } => {
                let (n, d) = (p.n_uavs, p.obs_dim());
                let mut obs = vec![0.0; self.n_envs * n * d];
                for e in 0..self.n_envs {
                    cpu_step::observe(p, state, e, &mut obs[e * n * d..(e + 1) * n * d]);
                }
                Tensor::from_data(TensorData::new(obs, [self.n_envs, n, d]), &self.device)
            }
            Inner::Tensor { state, consts, .. } => tensor_step::observe(p, consts, state),
            #[cfg(feature = "wgpu")]
            Inner::Cube(env) => {
                let state = env.snapshot();
                let (n, d) = (p.n_uavs, p.obs_dim());
                let mut obs = vec![0.0; self.n_envs * n * d];
                for e in 0..self.n_envs {
                    cpu_step::observe(p, &state, e, &mut obs[e * n * d..(e + 1) * n * d]);
                }
                Tensor::from_data(TensorData::new(obs, [self.n_envs, n, d]), &self.device)
            }
        }
    }

    /// Starts new episodes in every environment (each at the next layout of its stream) and
    /// returns their observations `[E, N, D]`.
    pub fn reset(&mut self) -> Tensor<3> {
        self.reset_where(&vec![true; self.n_envs]).expect("one mask value per environment");
        self.observe()
    }

    /// Starts new episodes in the environments where `mask` is true (each at the next layout of
    /// its stream); the others go on untouched.
    ///
    /// # Errors
    /// If `mask` does not hold one value per environment.
    pub fn reset_where(&mut self, mask: &[bool]) -> Result<()> {
        anyhow::ensure!(
            mask.len() == self.n_envs,
            "the reset mask must hold one value per environment ({}), got {}",
            self.n_envs,
            mask.len()
        );
        let (p, keys, failures) = (&self.params, &self.keys, &mut self.layout_failures);
        let reset_in = |host: &mut HostState, failures: &mut u64| {
            for e in (0..host.n_envs).filter(|&e| mask[e]) {
                host.resets[e] += 1;
                let row = layout_row(p, keys, failures, e, host.resets[e], None);
                host.load_layout(p, e, &row);
            }
        };
        if let Inner::Fused { state, .. } = &mut self.inner {
            reset_in(state, failures);
        } else {
            let mut host = self.snapshot();
            reset_in(&mut host, &mut self.layout_failures);
            self.load(host);
        }
        Ok(())
    }

    /// The live host state of the fused engine (no copy); `None` on the device engines (use
    /// [`BatchedEnv::snapshot`]).
    pub fn fused_state(&self) -> Option<&HostState> {
        match &self.inner {
            Inner::Fused { state, .. } => Some(state),
            _ => None,
        }
    }

    /// Advances every environment one step on the fused engine, straight from host memory:
    /// `actions` `[E, N]` (each in `0..5`), outputs into `out` (resized to fit; the caller may
    /// take its buffers between steps). With `auto_reset` false, an ended episode stays as it
    /// ended (`out.obs` is its final observation) until [`BatchedEnv::reset_where`] restarts it.
    ///
    /// # Errors
    /// On another engine, or for actions of the wrong length or out of range.
    pub fn step_host(&mut self, actions: &[i64], auto_reset: bool, out: &mut HostStepOut) -> Result<()> {
        let p = &self.params;
        let n = p.n_uavs;
        anyhow::ensure!(
            actions.len() == self.n_envs * n,
            "actions must be [E, N] = [{}, {n}] ({} values), got {} values",
            self.n_envs,
            self.n_envs * n,
            actions.len()
        );
        if let Some(at) = actions.iter().position(|&a| !(0..NUM_ACTIONS as i64).contains(&a)) {
            anyhow::bail!(
                "action {} of environment {} UAV {} is out of range: actions are 0..{} (front, back, left, right, hover)",
                actions[at],
                at / n,
                at % n,
                NUM_ACTIONS - 1
            );
        }
        let Inner::Fused { state, scratch, .. } = &mut self.inner else {
            anyhow::bail!("step_host runs on the fused engine only (this batch runs the {:?} engine)", self.engine());
        };
        out.fit(p, self.n_envs);
        fused_step(p, &self.keys, &mut self.layout_failures, state, actions, out, scratch, auto_reset);
        Ok(())
    }

    /// Replaces the whole state (tests, hand-made scenes); the reset counters are kept as given.
    pub fn load(&mut self, host: HostState) {
        assert_eq!(host.n_envs, self.n_envs, "a loaded state must hold the batch's number of environments");
        match &mut self.inner {
            Inner::Fused { state, .. } => *state = host,
            Inner::Tensor { state, bank, .. } => {
                bank.filled.iter_mut().for_each(|f| *f = 0);
                bank.refill(&self.params, &self.keys, &mut self.layout_failures, &host.resets, &self.device);
                *state = TensorState::from_host(&self.params, &host, &self.device);
            }
            #[cfg(feature = "wgpu")]
            Inner::Cube(env) => {
                env.bank.filled.iter_mut().for_each(|f| *f = 0);
                env.bank.refill(&self.params, &self.keys, &mut self.layout_failures, &host.resets, &self.device);
                env.load(&host, &self.device);
            }
        }
    }

    /// A host copy of the state (a read-back on the tensor engine).
    pub fn snapshot(&self) -> HostState {
        match &self.inner {
            Inner::Fused { state, .. } => state.clone(),
            Inner::Tensor { state, .. } => state.to_host(),
            #[cfg(feature = "wgpu")]
            Inner::Cube(env) => env.snapshot(),
        }
    }

    /// Advances every environment one step with `actions` `[E, N]` (0..5: front, back, left,
    /// right, hover; any other value coasts).
    pub fn step(&mut self, actions: Tensor<2, Int>) -> StepOutput {
        let p = &self.params;
        let (keys, failures, dev) = (&self.keys, &mut self.layout_failures, &self.device);
        match &mut self.inner {
            Inner::Fused { state, out, scratch } => {
                let acts = actions.try_into_vec_as::<i64>().expect("actions read back");
                fused_step(p, keys, failures, state, &acts, out, scratch, true);
                let (ne, n, d) = (self.n_envs, p.n_uavs, p.obs_dim());
                StepOutput {
                    obs: Tensor::from_data(TensorData::new(out.obs.clone(), [ne, n, d]), dev),
                    next_obs: Tensor::from_data(TensorData::new(out.next_obs.clone(), [ne, n, d]), dev),
                    reward: Tensor::from_data(TensorData::new(out.reward.clone(), [ne, n]), dev),
                    terms: Tensor::from_data(TensorData::new(out.terms.clone(), [ne, n, NUM_TERMS]), dev),
                    done: Tensor::from_data(TensorData::new(out.done.clone(), [ne]), dev),
                    terminated: Tensor::from_data(TensorData::new(out.terminated.clone(), [ne]), dev),
                    episode: Tensor::from_data(TensorData::new(out.episode.clone(), [ne, NUM_INFO]), dev),
                }
            }
            Inner::Tensor { state, consts, bank } => {
                let (next, out) = tensor_step::step(p, consts, state.clone(), actions, &bank.rows);
                *state = next;
                bank.since_refill += 1;
                if bank.since_refill >= LAYOUT_BANK_DEPTH {
                    let resets: Vec<u64> = state
                        .resets
                        .clone()
                        .try_into_vec_as::<i64>()
                        .expect("reset counters read back")
                        .into_iter()
                        .map(|r| r as u64)
                        .collect();
                    bank.refill(p, keys, failures, &resets, dev);
                }
                out
            }
            #[cfg(feature = "wgpu")]
            Inner::Cube(env) => {
                let out = env.step(actions);
                env.bank.since_refill += 1;
                if env.bank.since_refill >= LAYOUT_BANK_DEPTH {
                    let resets = env.resets();
                    env.bank.refill(p, keys, failures, &resets, dev);
                }
                out
            }
        }
    }
}
