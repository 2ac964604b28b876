//! `uav_marl._core`: the batched multi-UAV environment of the `uav-marl` crate as numpy arrays.
//!
//! A thin edge over the library: the fused CPU kernel steps E environments with the GIL
//! released; every array handed to Python owns fresh memory (the step's output buffers move
//! into numpy without a copy, and new ones are made for the next step); configs, `--set` keys,
//! validation messages, seeds and test layouts are the CLI's. The idiomatic layer (docstrings,
//! `evaluate`, the PettingZoo, Gymnasium, TorchRL and BenchMARL adapters) is plain Python in
//! `python/uav_marl/`.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use numpy::ndarray::{Array1, Array2, Array3, Array4, ArrayView3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use uav_marl::algo::critic_state::{CriticState, StateView};
use uav_marl::backend::BackendKind;
use uav_marl::config::{Config, Setting};
use uav_marl::env::kernels::cpu_step::{self, HostStepOut};
use uav_marl::env::{BatchedEnv, Engine, EnvParams, NUM_ACTIONS, NUM_INFO, NUM_TERMS, info};
use uav_marl::eval::{EvalMetrics, evaluate, test_seed};
use uav_marl::log::render::{render_rgb, title};
use uav_marl::log::rollout::{EpisodeTrace, StepSlices};
use uav_marl::oracle::{OraclePolicy, oracle_actions};

/// An error of the library as Python's `ValueError`, with the whole chain of causes (the CLI's
/// message on one line).
fn value_error(err: anyhow::Error) -> PyErr {
    PyValueError::new_err(format!("{err:#}"))
}

/// The config a Python caller names: `None` (the embedded paper config), a path to a TOML file,
/// or a dict of the TOML file's tables; then the dotted `set` keys, as `--set` takes them.
fn resolve_config(
    py: Python<'_>,
    config: Option<&Bound<'_, PyAny>>,
    set: Option<&Bound<'_, PyDict>>,
) -> PyResult<Config> {
    let base = match config {
        None => Config::paper(),
        Some(c) if c.is_none() => Config::paper(),
        Some(c) if c.is_instance_of::<PyDict>() => {
            let text: String = py.import("json")?.call_method1("dumps", (c,))?.extract()?;
            let cfg: Config = serde_json::from_str(&text)
                .map_err(|e| PyValueError::new_err(format!("cannot read the config dict: {e}")))?;
            cfg.validate().map_err(|e| value_error(e.context("invalid config dict")))?;
            cfg
        }
        Some(c) => {
            let path: PathBuf = c.extract().map_err(|_| {
                PyTypeError::new_err("config must be None, a path to a TOML file, or a dict of config tables")
            })?;
            Config::from_file(&path).map_err(value_error)?
        }
    };
    let Some(set) = set else { return Ok(base) };
    let mut settings = Vec::new();
    for (key, value) in set.iter() {
        let key: String = key.extract().map_err(|_| PyTypeError::new_err("set keys must be strings"))?;
        let setting = if let Ok(text) = value.cast::<PyString>() {
            // A string is read as the CLI reads `--set KEY=TEXT`.
            Setting::new(&key, text.to_str()?)
        } else {
            let text: String = py.import("json")?.call_method1("dumps", (&value,))?.extract().map_err(|_| {
                PyTypeError::new_err(format!("set value of '{key}' must be a number, bool, string or list"))
            })?;
            let json: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| PyValueError::new_err(format!("set value of '{key}': {e}")))?;
            let value = toml::Value::try_from(json)
                .map_err(|e| PyValueError::new_err(format!("set value of '{key}' is no config value: {e}")))?;
            Setting { key, value }
        };
        settings.push(setting);
    }
    base.with_settings(&settings).map_err(value_error)
}

/// Which layouts a batch follows: the training streams of a seed, or `eval`'s held-out ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Split {
    Train,
    Test,
}

impl Split {
    fn parse(text: &str) -> PyResult<Self> {
        match text {
            "train" => Ok(Self::Train),
            "test" => Ok(Self::Test),
            _ => Err(PyValueError::new_err(format!("split must be 'train' or 'test', got '{text}'"))),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Test => "test",
        }
    }

    /// The layout-stream seed of user seed `seed`: `train` and `eval --seed` use these.
    fn stream(self, seed: u64) -> u64 {
        match self {
            Self::Train => seed,
            Self::Test => test_seed(seed),
        }
    }
}

/// Builds E environments on the fused engine of the default CPU backend.
fn build_env(cfg: &Config, num_envs: usize, stream: u64, engine: Engine) -> anyhow::Result<BatchedEnv> {
    let device = BackendKind::default_cpu().device()?;
    BatchedEnv::new(&cfg.env_params()?, num_envs, stream, &device, engine)
}

/// Actions from Python as `[E, N]` int64 values: a numpy integer array (or anything
/// `numpy.asarray` makes one of) of exactly that shape.
fn read_actions(py: Python<'_>, actions: &Bound<'_, PyAny>, e: usize, n: usize) -> PyResult<Vec<i64>> {
    let np = py.import("numpy")?;
    let array = np.call_method1("asarray", (actions,))?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    if kind != "i" && kind != "u" {
        let dtype = array.getattr("dtype")?.str()?.to_string();
        return Err(PyTypeError::new_err(format!(
            "actions must be integers 0..4 of shape ({e}, {n}), got dtype {dtype}"
        )));
    }
    let array = array.call_method1("astype", ("int64",))?;
    let array = array.cast::<PyArrayDyn<i64>>()?;
    if array.shape() != [e, n] {
        return Err(PyValueError::new_err(format!(
            "actions must have shape ({e}, {n}) (environments, UAVs), got {:?}",
            array.shape()
        )));
    }
    Ok(array.readonly().as_array().iter().copied().collect())
}

/// A bool mask of one value per environment.
fn read_mask(py: Python<'_>, mask: &Bound<'_, PyAny>, e: usize) -> PyResult<Vec<bool>> {
    let array = py.import("numpy")?.call_method1("asarray", (mask,))?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    if kind != "b" {
        return Err(PyTypeError::new_err("mask must be a bool array with one value per environment"));
    }
    let array = array.cast::<PyArrayDyn<bool>>()?;
    if array.shape() != [e] {
        return Err(PyValueError::new_err(format!("mask must have shape ({e},), got {:?}", array.shape())));
    }
    Ok(array.readonly().as_array().iter().copied().collect())
}

/// Buffers of released observation arrays, kept for later steps.
type Pool = Arc<Mutex<Vec<Vec<f32>>>>;

/// Buffers a pool keeps at most (two observation arrays per step).
const POOL_DEPTH: usize = 4;

/// The memory of one observation array lent to numpy (the array's base object). When numpy
/// lets go of the array, the buffer goes back to its pool for a later step instead of back to
/// the OS: fresh pages fault on every write, which made a step at E = 4096 2.5x slower. A
/// buffer is only reused once no Python object refers to it.
#[pyclass(module = "uav_marl._core", frozen)]
struct LentBuffer {
    data: Vec<f32>,
    pool: Pool,
}

impl Drop for LentBuffer {
    fn drop(&mut self) {
        let mut pool = self.pool.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if pool.len() < POOL_DEPTH {
            pool.push(std::mem::take(&mut self.data));
        }
    }
}

/// `data` as a numpy array `[e, n, d]` whose memory returns to `pool` when it is released.
fn lend<'py>(
    py: Python<'py>,
    data: Vec<f32>,
    (e, n, d): (usize, usize, usize),
    pool: &Pool,
) -> PyResult<Bound<'py, PyArray3<f32>>> {
    assert_eq!(data.len(), e * n * d, "a lent buffer holds [E, N, D] values");
    let owner = Bound::new(py, LentBuffer { data, pool: Arc::clone(pool) })?;
    let view = ArrayView3::from_shape((e, n, d), owner.get().data.as_slice()).expect("sized above");
    // SAFETY: the buffer lives in `owner`, which becomes the array's base object and is never
    // changed while it lives (a frozen class: the Vec is neither written nor reallocated until
    // `owner` drops, after the array).
    Ok(unsafe { PyArray3::borrow_from_array(&view, owner.clone().into_any()) })
}

/// A buffer from `pool` (or a new one) of `len` values, for the kernel to overwrite.
fn reuse(pool: &Pool, len: usize) -> Vec<f32> {
    let mut pool = pool.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    match pool.iter().position(|b| b.len() == len) {
        Some(i) => pool.swap_remove(i),
        None => vec![0.0; len],
    }
}

/// E multi-UAV task-assignment environments stepping in lockstep (the library's `BatchedEnv`
/// on its fused CPU kernel). See the package docs (`help(uav_marl.VecEnv)`).
#[pyclass(module = "uav_marl._core", name = "VecEnv")]
struct VecEnv {
    cfg: Config,
    env: BatchedEnv,
    seed: u64,
    split: Split,
    auto_reset: bool,
    /// Without auto-reset: environments whose episode ended and that were not reset since.
    ended: Vec<bool>,
    /// Whether anything advanced the batch since it was built (the first `reset()` then gives
    /// the first layouts, as the CLI's batches start).
    started: bool,
    /// Environment 0's episode so far, kept for `render()` when rendering was asked for.
    trace: Option<EpisodeTrace>,
    render: bool,
    /// Released observation buffers (see [`LentBuffer`]).
    pool: Pool,
}

impl VecEnv {
    fn params(&self) -> &EnvParams {
        self.env.params()
    }

    fn state_ref(&self) -> &uav_marl::env::HostState {
        self.env.fused_state().expect("VecEnv runs the fused engine")
    }

    /// Observations of the current state `[E, N, D]`, fresh memory.
    fn obs_array<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f32>> {
        let p = self.params();
        let (e, n, d) = (self.env.n_envs(), p.n_uavs, p.obs_dim());
        let mut obs = vec![0.0; e * n * d];
        let s = self.state_ref();
        for i in 0..e {
            cpu_step::observe(p, s, i, &mut obs[i * n * d..(i + 1) * n * d]);
        }
        Array3::from_shape_vec((e, n, d), obs).expect("sized above").into_pyarray(py)
    }

    /// Starts environment 0's trace at its current state (rendering only).
    fn start_trace(&mut self) {
        if !self.render {
            return;
        }
        let p = self.params();
        let (n, d) = (p.n_uavs, p.obs_dim());
        let mut obs = vec![0.0; n * d];
        cpu_step::observe(p, self.state_ref(), 0, &mut obs);
        self.trace = Some(EpisodeTrace::start(p, self.state_ref(), &obs, 0));
    }
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (config=None, num_envs=1, seed=0, set=None, split="train", auto_reset=true, render_mode=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        config: Option<&Bound<'_, PyAny>>,
        num_envs: usize,
        seed: u64,
        set: Option<&Bound<'_, PyDict>>,
        split: &str,
        auto_reset: bool,
        render_mode: Option<&str>,
    ) -> PyResult<Self> {
        let cfg = resolve_config(py, config, set)?;
        let split = Split::parse(split)?;
        let render = match render_mode {
            None => false,
            Some("rgb_array") => true,
            Some(other) => {
                return Err(PyValueError::new_err(format!("render_mode must be None or 'rgb_array', got '{other}'")));
            }
        };
        let env = build_env(&cfg, num_envs, split.stream(seed), Engine::Fused).map_err(value_error)?;
        let mut this = Self {
            ended: vec![false; num_envs],
            cfg,
            env,
            seed,
            split,
            auto_reset,
            started: false,
            trace: None,
            render,
            pool: Pool::default(),
        };
        this.start_trace();
        Ok(this)
    }

    /// Starts new episodes and returns their observations `[E, N, D]` float32.
    ///
    /// `seed` rebuilds the batch on that seed's layout streams (environment e at its first
    /// layout); `mask` (bool `[E]`) restarts only those environments, each at the next layout of
    /// its stream; neither restarts all (the first call after building gives the first
    /// layouts, as `train` and `eval` start).
    #[pyo3(signature = (seed=None, mask=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let n_envs = self.env.n_envs();
        match (seed, mask) {
            (Some(_), Some(_)) => {
                return Err(PyValueError::new_err(
                    "reset takes seed (rebuilds every environment) or mask (restarts some), not both",
                ));
            }
            (Some(seed), None) => {
                self.env = build_env(&self.cfg, n_envs, self.split.stream(seed), Engine::Fused).map_err(value_error)?;
                self.seed = seed;
                self.ended.fill(false);
            }
            (None, Some(mask)) => {
                let mask = read_mask(py, mask, n_envs)?;
                self.env.reset_where(&mask).map_err(value_error)?;
                for (ended, &m) in self.ended.iter_mut().zip(&mask) {
                    *ended &= !m;
                }
                if !mask[0] {
                    self.started = true;
                    return Ok(self.obs_array(py));
                }
            }
            (None, None) => {
                if self.started {
                    self.env.reset_where(&vec![true; n_envs]).map_err(value_error)?;
                }
                self.ended.fill(false);
            }
        }
        self.started = true;
        self.start_trace();
        Ok(self.obs_array(py))
    }

    /// Advances every environment one step with `actions` (integers 0..4, shape `[E, N]`:
    /// front, back, left, right, hover); returns `(obs, rewards, terminated, truncated, info)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(
        Bound<'py, PyArray3<f32>>,
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyDict>,
    )> {
        let (e, n, d) = (self.env.n_envs(), self.params().n_uavs, self.params().obs_dim());
        let acts = read_actions(py, actions, e, n)?;
        if !self.auto_reset && self.ended.iter().any(|&x| x) {
            let which: Vec<usize> = (0..e).filter(|&i| self.ended[i]).collect();
            return Err(PyValueError::new_err(format!(
                "the episodes of environments {which:?} have ended: restart them with reset(mask=...) before stepping (auto_reset=False)"
            )));
        }
        if self.render && self.trace.as_ref().is_none_or(|t| t.finished) {
            self.start_trace();
        }
        self.started = true;
        let mut out = HostStepOut {
            obs: reuse(&self.pool, e * n * d),
            next_obs: reuse(&self.pool, e * n * d),
            ..Default::default()
        };
        let (env, auto_reset) = (&mut self.env, self.auto_reset);
        py.detach(|| env.step_host(&acts, auto_reset, &mut out)).map_err(value_error)?;
        if let Some(trace) = self.trace.as_mut().filter(|t| !t.finished) {
            let slices = StepSlices {
                next_obs: &out.next_obs,
                actions: &acts,
                terms: &out.terms,
                reward: &out.reward,
                done: &out.done,
                episode: &out.episode,
            };
            trace.push(self.env.params(), &slices);
        }
        let done: Vec<bool> = out.done.iter().map(|&x| x != 0.0).collect();
        let terminated: Vec<bool> = out.terminated.iter().map(|&x| x != 0.0).collect();
        let truncated: Vec<bool> = done.iter().zip(&terminated).map(|(&dn, &t)| dn && !t).collect();
        if !self.auto_reset {
            self.ended.clone_from(&done);
        }
        let info = PyDict::new(py);
        // Each reward term per UAV `[E, N]`: R_F, R_L, R_c (eq. 8) and E_com-i in joules.
        let terms = std::mem::take(&mut out.terms);
        for (t, name) in ["r_f", "r_l", "r_c", "energy_j"].iter().enumerate() {
            let column: Vec<f32> = terms.iter().skip(t).step_by(NUM_TERMS).copied().collect();
            info.set_item(*name, Array2::from_shape_vec((e, n), column).expect("sized").into_pyarray(py))?;
        }
        // The ended episodes' totals `[E]` (NaN where no episode ended this step).
        let n_tasks = self.params().n_tasks as f32;
        let ended_value = |f: &dyn Fn(&[f32]) -> f32| -> Vec<f32> {
            (0..e).map(|i| if done[i] { f(&out.episode[i * NUM_INFO..(i + 1) * NUM_INFO]) } else { f32::NAN }).collect()
        };
        for (name, values) in [
            ("completion", ended_value(&|r| r[info::COMPLETED] / n_tasks)),
            ("completed", ended_value(&|r| r[info::COMPLETED])),
            ("crashes", ended_value(&|r| r[info::CRASHES])),
            ("energy", ended_value(&|r| r[info::ENERGY])),
            ("steps", ended_value(&|r| r[info::STEPS])),
            ("return", ended_value(&|r| r[info::RETURN])),
        ] {
            info.set_item(name, Array1::from_vec(values).into_pyarray(py))?;
        }
        info.set_item("ended", Array1::from_vec(done).into_pyarray(py))?;
        info.set_item("final_obs", lend(py, std::mem::take(&mut out.next_obs), (e, n, d), &self.pool)?)?;
        let obs = lend(py, std::mem::take(&mut out.obs), (e, n, d), &self.pool)?;
        let rewards = Array2::from_shape_vec((e, n), std::mem::take(&mut out.reward)).expect("sized").into_pyarray(py);
        Ok((
            obs,
            rewards,
            Array1::from_vec(terminated).into_pyarray(py),
            Array1::from_vec(truncated).into_pyarray(py),
            info,
        ))
    }

    /// Observations of the current state `[E, N, D]` (what the last `reset` or `step` returned).
    fn observe<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f32>> {
        self.obs_array(py)
    }

    /// The centralized critics' global state `[E, S]` of the current state: `kind`
    /// `"observations"` (every UAV's observation, `N D` values) or `"entities"` (each entity of
    /// the scene once, `6N + 3M + 3K + 3` values); by default the config's `train.critic_state`.
    #[pyo3(signature = (kind=None))]
    fn state<'py>(&self, py: Python<'py>, kind: Option<&str>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let kind = match kind {
            None => self.cfg.train.critic_state,
            Some("observations") => CriticState::Observations,
            Some("entities") => CriticState::Entities,
            Some(other) => {
                return Err(PyValueError::new_err(format!("kind must be 'observations' or 'entities', got '{other}'")));
            }
        };
        let view = StateView::new(kind, self.params());
        let state = view.of(&self.env.observe(), Some(&self.env.layouts()));
        let [e, s] = state.dims();
        let values = state.try_into_vec_as::<f32>().map_err(|e| PyValueError::new_err(format!("{e:?}")))?;
        Ok(Array2::from_shape_vec((e, s), values).expect("sized").into_pyarray(py))
    }

    /// The oracle's actions `[E, N]` int64 for the current states (Hungarian assignment and an
    /// obstacle-aware planner: `eval --policy oracle`).
    fn oracle_actions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let (e, n) = (self.env.n_envs(), self.params().n_uavs);
        let state = self.state_ref();
        let p = self.params();
        let actions = py.detach(|| oracle_actions(p, state));
        Array2::from_shape_vec((e, n), actions).expect("sized").into_pyarray(py)
    }

    /// Environment 0's current episode drawn as `render` draws it: `[size, size, 3]` uint8 RGB
    /// (needs `render_mode="rgb_array"`).
    #[pyo3(signature = (size=600))]
    fn render<'py>(&self, py: Python<'py>, size: u32) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let trace = self
            .trace
            .as_ref()
            .ok_or_else(|| PyValueError::new_err("render() needs VecEnv(..., render_mode='rgb_array')"))?;
        if !(64..=4096).contains(&size) {
            return Err(PyValueError::new_err(format!("size must be 64..4096 pixels, got {size}")));
        }
        let p = self.params();
        let mut ep = trace.episode.clone();
        if !trace.finished {
            // The title of an episode in progress counts what it has done so far.
            let last = ep.frames.last().expect("frame 0 exists");
            ep.summary[info::COMPLETED] = last.task_open.iter().filter(|o| !**o).count() as f32;
            ep.summary[info::CRASHES] = last.crashed.iter().filter(|c| **c).count() as f32;
            ep.summary[info::STEPS] = last.step as f32;
            ep.summary[info::RETURN] = ep.frames.iter().flat_map(|f| f.reward.iter()).sum();
        }
        let what = format!("seed {} {}", self.seed, self.split.name());
        let pixels = render_rgb(p, &ep, &title(&what, p, &ep), size).map_err(value_error)?;
        Ok(Array3::from_shape_vec((size as usize, size as usize, 3), pixels).expect("sized").into_pyarray(py))
    }

    /// The bounds of each observation value, `(low, high)`, float32 `[D]` each; the computed
    /// values' bounds are widened by a few float steps for rounding (`uav_marl::env::OBS_ROUNDING`).
    fn observation_bounds<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        let (low, high) = self.params().obs_bounds();
        (low.into_pyarray(py), high.into_pyarray(py))
    }

    /// Number of environments E.
    #[getter]
    fn num_envs(&self) -> usize {
        self.env.n_envs()
    }

    /// UAVs per environment N.
    #[getter]
    fn num_uavs(&self) -> usize {
        self.params().n_uavs
    }

    /// Tasks per environment M.
    #[getter]
    fn num_tasks(&self) -> usize {
        self.params().n_tasks
    }

    /// Obstacles per environment K.
    #[getter]
    fn num_obstacles(&self) -> usize {
        self.params().n_obstacles
    }

    /// Observation values per UAV D.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.params().obs_dim()
    }

    /// Values of `state()` for the config's `train.critic_state`.
    #[getter]
    fn state_dim(&self) -> usize {
        let view = StateView::new(self.cfg.train.critic_state, self.params());
        match view.kind {
            CriticState::Observations => view.dim(),
            // `dim` counts the own observation that each UAV's critic adds beside it.
            CriticState::Entities => view.dim() - view.d,
        }
    }

    /// Discrete actions per UAV (5).
    #[getter]
    fn num_actions(&self) -> usize {
        NUM_ACTIONS
    }

    /// Steps per episode T (the truncation limit).
    #[getter]
    fn max_steps(&self) -> usize {
        self.params().max_steps
    }

    /// The seed whose layout streams the batch follows.
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }

    /// `"train"` or `"test"` (the held-out layouts of `eval --seed`).
    #[getter]
    fn split(&self) -> &'static str {
        self.split.name()
    }

    /// Whether ended episodes restart inside `step`.
    #[getter]
    fn auto_reset(&self) -> bool {
        self.auto_reset
    }

    /// The resolved config as TOML text (what `train` saves as config.toml).
    #[getter]
    fn config_toml(&self) -> String {
        self.cfg.to_toml()
    }

    /// How often a layout could not be sampled and the previous one was reused.
    #[getter]
    fn layout_failures(&self) -> u64 {
        self.env.layout_failures()
    }

    fn __repr__(&self) -> String {
        let p = self.params();
        format!(
            "VecEnv(num_envs={}, uavs={}, tasks={}, obstacles={}, obs_dim={}, seed={}, split='{}', auto_reset={})",
            self.env.n_envs(),
            p.n_uavs,
            p.n_tasks,
            p.n_obstacles,
            p.obs_dim(),
            self.seed,
            self.split.name(),
            if self.auto_reset { "True" } else { "False" }
        )
    }
}

/// Test episodes' metrics as `eval` computes them, from per-episode rows `[episodes, 5]`
/// (completed, crashes, energy_j, steps, return) of a scenario with `n_tasks` tasks.
#[pyfunction]
fn eval_metrics<'py>(py: Python<'py>, rows: Vec<[f32; NUM_INFO]>, n_tasks: usize) -> PyResult<Bound<'py, PyDict>> {
    metrics_dict(py, &EvalMetrics::from_episodes(&rows, n_tasks))
}

fn metrics_dict<'py>(py: Python<'py>, m: &EvalMetrics) -> PyResult<Bound<'py, PyDict>> {
    let text = serde_json::to_string(m).expect("metrics serialize");
    py.import("json")?.call_method1("loads", (text,))?.cast_into::<PyDict>().map_err(Into::into)
}

/// The Rust reference of a rollout, for the parity tests: `BatchedEnv` stepped through burn
/// tensors on `engine` (`"fused"` or `"tensor"`) with `actions` `[T, E, N]`; returns stacked
/// `obs`, `next_obs` `[T, E, N, D]`, `reward` `[T, E, N]`, `terms` `[T, E, N, 4]`, `done`,
/// `terminated` `[T, E]` and `episode` `[T, E, 5]`, plus the start `obs0` `[E, N, D]`.
#[pyfunction]
#[pyo3(signature = (actions, config=None, set=None, seed=0, split="train", engine="fused"))]
fn reference_rollout<'py>(
    py: Python<'py>,
    actions: &Bound<'py, PyAny>,
    config: Option<&Bound<'py, PyAny>>,
    set: Option<&Bound<'py, PyDict>>,
    seed: u64,
    split: &str,
    engine: &str,
) -> PyResult<Bound<'py, PyDict>> {
    use burn::tensor::{Int, Tensor, TensorData};
    let cfg = resolve_config(py, config, set)?;
    let engine = match engine {
        "fused" => Engine::Fused,
        "tensor" => Engine::Tensor,
        other => return Err(PyValueError::new_err(format!("engine must be 'fused' or 'tensor', got '{other}'"))),
    };
    let actions = py.import("numpy")?.call_method1("asarray", (actions, "int64"))?;
    let actions = actions.cast::<PyArrayDyn<i64>>()?.readonly();
    let &[t, e, n] = actions.shape() else {
        return Err(PyValueError::new_err("actions must have shape (T, E, N)"));
    };
    let acts: Vec<i64> = actions.as_array().iter().copied().collect();
    let mut env = build_env(&cfg, e, Split::parse(split)?.stream(seed), engine).map_err(value_error)?;
    let d = env.params().obs_dim();
    let read = |x: Tensor<2>| x.try_into_vec_as::<f32>().expect("read back");
    let obs0 = env.observe().try_into_vec_as::<f32>().expect("read back");
    let mut fields: [Vec<f32>; 7] = Default::default();
    for step in 0..t {
        let a = Tensor::<2, Int>::from_data(
            TensorData::new(acts[step * e * n..(step + 1) * e * n].to_vec(), [e, n]),
            env.device(),
        );
        let out = env.step(a);
        let parts = [
            out.obs.reshape([e, n * d]),
            out.next_obs.reshape([e, n * d]),
            out.reward,
            out.terms.reshape([e, n * NUM_TERMS]),
            out.done.reshape([e, 1]),
            out.terminated.reshape([e, 1]),
            out.episode,
        ];
        for (field, part) in fields.iter_mut().zip(parts) {
            field.extend(read(part));
        }
    }
    let [obs, next_obs, reward, terms, done, terminated, episode] = fields;
    let dict = PyDict::new(py);
    let shape4 = |v: Vec<f32>, last: usize| Array4::from_shape_vec((t, e, v.len() / (t * e * last).max(1), last), v);
    dict.set_item("obs0", Array3::from_shape_vec((e, n, d), obs0).expect("sized").into_pyarray(py))?;
    dict.set_item("obs", shape4(obs, d).expect("sized").into_pyarray(py))?;
    dict.set_item("next_obs", shape4(next_obs, d).expect("sized").into_pyarray(py))?;
    dict.set_item("terms", shape4(terms, NUM_TERMS).expect("sized").into_pyarray(py))?;
    dict.set_item("reward", Array3::from_shape_vec((t, e, n), reward).expect("sized").into_pyarray(py))?;
    dict.set_item("done", Array2::from_shape_vec((t, e), done).expect("sized").into_pyarray(py))?;
    dict.set_item("terminated", Array2::from_shape_vec((t, e), terminated).expect("sized").into_pyarray(py))?;
    dict.set_item("episode", Array3::from_shape_vec((t, e, NUM_INFO), episode).expect("sized").into_pyarray(py))?;
    Ok(dict)
}

/// The Rust reference of a test evaluation, for the parity tests: `eval --policy oracle --seed
/// SEED --episodes EPISODES --envs NUM_ENVS` as the CLI computes it; returns its metrics.
#[pyfunction]
#[pyo3(signature = (seed=0, episodes=500, num_envs=None, config=None, set=None))]
fn reference_eval_oracle<'py>(
    py: Python<'py>,
    seed: u64,
    episodes: usize,
    num_envs: Option<usize>,
    config: Option<&Bound<'py, PyAny>>,
    set: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = resolve_config(py, config, set)?;
    let n = num_envs.unwrap_or(episodes.min(256)).min(episodes.max(1));
    let mut env = build_env(&cfg, n, test_seed(seed), Engine::Fused).map_err(value_error)?;
    let run = py.detach(|| evaluate(&mut env, &mut OraclePolicy, episodes, false)).map_err(value_error)?;
    metrics_dict(py, &run.metrics)
}

/// The fused kernel's own rate, for `benches/python_env.py`: env-steps per second of
/// `BatchedEnv::step_host` on `num_envs` environments of the config for `steps` steps with
/// pre-drawn uniform random actions, outputs into reused buffers, no Python in the loop.
#[pyfunction]
#[pyo3(signature = (num_envs, steps, config=None, set=None, seed=0))]
fn kernel_steps_per_second(
    py: Python<'_>,
    num_envs: usize,
    steps: usize,
    config: Option<&Bound<'_, PyAny>>,
    set: Option<&Bound<'_, PyDict>>,
    seed: u64,
) -> PyResult<f64> {
    let cfg = resolve_config(py, config, set)?;
    let mut env = build_env(&cfg, num_envs, seed, Engine::Fused).map_err(value_error)?;
    let len = num_envs * env.params().n_uavs;
    let mut rng = uav_marl::rng::SplitMix64::new(seed ^ 0xBE7C);
    let pool: Vec<Vec<i64>> =
        (0..64).map(|_| (0..len).map(|_| i64::from(rng.below(NUM_ACTIONS as u32))).collect()).collect();
    let mut out = HostStepOut::default();
    let seconds = py.detach(|| -> anyhow::Result<f64> {
        let start = std::time::Instant::now();
        for t in 0..steps {
            env.step_host(&pool[t % pool.len()], true, &mut out)?;
        }
        Ok(start.elapsed().as_secs_f64())
    });
    Ok((num_envs * steps) as f64 / seconds.map_err(value_error)?)
}

/// The extension module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecEnv>()?;
    m.add_function(wrap_pyfunction!(eval_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(reference_rollout, m)?)?;
    m.add_function(wrap_pyfunction!(reference_eval_oracle, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_steps_per_second, m)?)?;
    m.add("PAPER_CONFIG_TOML", uav_marl::config::PAPER_TOML)?;
    Ok(())
}
