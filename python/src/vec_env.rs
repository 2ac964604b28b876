//! `VecEnv`: the batched environment as Python sees it.

use super::*;

/// E multi-UAV task-assignment environments stepping in lockstep (the library's `BatchedEnv`
/// on its fused CPU kernel). See the package docs (`help(uav_marl.VecEnv)`).
#[pyclass(module = "uav_marl._core", name = "VecEnv")]
pub(crate) struct VecEnv {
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

    /// The actions `[E, N]` that the host planner `plan` gives the current states, outside the GIL.
    fn planned<'py>(
        &self,
        py: Python<'py>,
        plan: fn(&EnvParams, &uav_marl::env::HostState) -> Vec<i64>,
    ) -> Bound<'py, PyArray2<i64>> {
        let (e, n) = (self.env.n_envs(), self.params().n_uavs);
        let (p, state) = (self.params(), self.state_ref());
        let actions = py.detach(|| plan(p, state));
        Array2::from_shape_vec((e, n), actions).expect("sized").into_pyarray(py)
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
        self.planned(py, oracle_actions)
    }

    /// The local oracle's actions `[E, N]` int64 for the current states (the oracle's planner on
    /// each UAV's own view: `eval --policy local-oracle`).
    fn local_oracle_actions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        self.planned(py, local_oracle_actions)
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
