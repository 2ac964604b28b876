//! What Python passes in: configs (a path, a dict or nothing, with `set` keys), the layout
//! split, and the action and mask arrays, checked with the errors Python users see.

use super::*;

/// The config a Python caller names: `None` (the embedded paper config), a path to a TOML file,
/// or a dict of the TOML file's tables; then the dotted `set` keys, as `--set` takes them.
pub(crate) fn resolve_config(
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
pub(crate) enum Split {
    Train,
    Test,
}

impl Split {
    pub(crate) fn parse(text: &str) -> PyResult<Self> {
        match text {
            "train" => Ok(Self::Train),
            "test" => Ok(Self::Test),
            _ => Err(PyValueError::new_err(format!("split must be 'train' or 'test', got '{text}'"))),
        }
    }

    pub(crate) fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Test => "test",
        }
    }

    /// The layout-stream seed of user seed `seed`: `train` and `eval --seed` use these.
    pub(crate) fn stream(self, seed: u64) -> u64 {
        match self {
            Self::Train => seed,
            Self::Test => test_seed(seed),
        }
    }
}

/// Builds E environments on the fused engine of the default CPU backend.
pub(crate) fn build_env(cfg: &Config, num_envs: usize, stream: u64, engine: Engine) -> anyhow::Result<BatchedEnv> {
    let device = BackendKind::default_cpu().device()?;
    BatchedEnv::new(&cfg.env_params()?, num_envs, stream, &device, engine)
}

/// Actions from Python as `[E, N]` int64 values: a numpy integer array (or anything
/// `numpy.asarray` makes one of) of exactly that shape.
pub(crate) fn read_actions(py: Python<'_>, actions: &Bound<'_, PyAny>, e: usize, n: usize) -> PyResult<Vec<i64>> {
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
pub(crate) fn read_mask(py: Python<'_>, mask: &Bound<'_, PyAny>, e: usize) -> PyResult<Vec<bool>> {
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
