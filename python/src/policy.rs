//! `Policy`: a trained run's policy, through the Rust networks.

use super::*;

use burn::tensor::{Int, Tensor, TensorData};
use uav_marl::algo::Learner;

/// The policy of a `uav-marl train` run (its last checkpoint), acting through the crate's own
/// networks on the CPU backend. See the package docs (`help(uav_marl.Policy)`).
#[pyclass(module = "uav_marl._core", name = "Policy", unsendable)]
pub(crate) struct Policy {
    learner: Box<dyn Learner>,
    device: burn::tensor::Device,
    cfg: Config,
    sample: bool,
    n: usize,
    d: usize,
}

#[pymethods]
impl Policy {
    /// The policy of the run folder (or checkpoint folder) `run_dir`, with the run's config:
    /// greedy actions, or drawn from the policy with `sample`, from the random streams of
    /// `seed` (default: the run's seed), so that the same seed draws the same actions.
    #[staticmethod]
    #[pyo3(signature = (run_dir, *, sample = false, seed = None))]
    fn load(run_dir: PathBuf, sample: bool, seed: Option<u64>) -> PyResult<Self> {
        let (run, _, _) = uav_marl::checkpoint::policy_folders(&run_dir);
        let stored = run.join("config.toml");
        if !stored.is_file() {
            return Err(PyValueError::new_err(format!("{} is not a run folder (no config.toml)", run.display())));
        }
        let cfg = Config::from_run_file(&stored).map_err(value_error)?;
        let p = cfg.env_params().map_err(value_error)?;
        let device = BackendKind::default_cpu().device().map_err(value_error)?;
        let learner = uav_marl::checkpoint::load_policy(&cfg, &run_dir, &device, seed).map_err(value_error)?;
        Ok(Self { learner, device, sample, n: p.n_uavs, d: p.obs_dim(), cfg })
    }

    /// Actions `[E, N]` (int64) for observations `[E, N, D]` (float32); `env` is accepted and
    /// ignored, so that the policy is a `uav_marl.evaluate` policy.
    #[pyo3(signature = (obs, env = None))]
    fn __call__<'py>(
        &self,
        py: Python<'py>,
        obs: numpy::PyReadonlyArray3<'py, f32>,
        env: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let _ = env;
        let (x, e) = self.observations(&obs)?;
        // The learner is not shared across threads, so the GIL stays held (one forward pass).
        let a: Tensor<2, Int> = self.learner.act(x, self.sample);
        let actions = a.into_data().convert::<i64>().try_into_vec::<i64>().expect("integer actions");
        Ok(Array2::from_shape_vec((e, self.n), actions).expect("sized above").into_pyarray(py))
    }

    /// The policy network's scores `[E, N, 5]` (float32) of observations `[E, N, D]`: the
    /// actors' logits (VDN's and QMIX's Q values), whose argmax is the greedy action; what an
    /// exported ONNX policy (`uav-marl export`) gives as `logits`.
    fn logits<'py>(
        &self,
        py: Python<'py>,
        obs: numpy::PyReadonlyArray3<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let (x, e) = self.observations(&obs)?;
        let scores = self.learner.policy_net().scores(x);
        let values = scores.try_into_vec_as::<f32>().map_err(|err| PyValueError::new_err(format!("{err:?}")))?;
        Ok(Array3::from_shape_vec((e, self.n, NUM_ACTIONS), values).expect("sized above").into_pyarray(py))
    }

    /// The run's config as TOML (`uav_marl.evaluate` scores the policy on it by default).
    #[getter]
    fn config(&self) -> String {
        self.cfg.to_toml()
    }

    /// The algorithm's name (`masac`, `mappo`, ...).
    #[getter]
    fn algorithm(&self) -> &'static str {
        self.cfg.algorithm.name()
    }

    /// UAVs N of the run's scenario.
    #[getter]
    fn num_uavs(&self) -> usize {
        self.n
    }

    /// Observation values D per UAV.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.d
    }

    fn __repr__(&self) -> String {
        let how = if self.sample { "sampled" } else { "greedy" };
        format!("Policy({}, {} UAVs, {how})", self.cfg.algorithm.name(), self.n)
    }
}

impl Policy {
    /// Observations `[E, N, D]` of this run's scenario as a tensor, and E.
    fn observations(&self, obs: &numpy::PyReadonlyArray3<'_, f32>) -> PyResult<(Tensor<3>, usize)> {
        let shape = obs.shape().to_vec();
        if shape[1] != self.n || shape[2] != self.d {
            return Err(PyValueError::new_err(format!(
                "observations must be [E, {}, {}] (this run's UAVs and observation width), got {shape:?}",
                self.n, self.d
            )));
        }
        let values: Vec<f32> = obs.as_array().iter().copied().collect();
        Ok((Tensor::<3>::from_data(TensorData::new(values, [shape[0], self.n, self.d]), &self.device), shape[0]))
    }
}
