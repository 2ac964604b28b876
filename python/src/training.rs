//! `train`: the Rust trainer from Python, as `uav-marl train` runs it (the same run folder and
//! numbers), with the GIL released and Ctrl-C as a stop at a step boundary.

use super::*;

use pyo3::exceptions::PyKeyboardInterrupt;
use uav_marl::algo::Algorithm;
use uav_marl::launch::TrainRequest;
use uav_marl::signals::{Interrupted, Watch};

/// The algorithm named `name` (`masac`, `mappo`, ...); the error names the choices.
fn algorithm(name: &str) -> PyResult<Algorithm> {
    serde_json::from_value(serde_json::Value::String(name.to_string()))
        .map_err(|e| PyValueError::new_err(format!("algo '{name}': {e}")))
}

/// The backend named `name` (`flex`, `ndarray`, `wgpu`); the error names the choices.
fn backend_kind(name: &str) -> PyResult<BackendKind> {
    serde_json::from_value(serde_json::Value::String(name.to_string()))
        .map_err(|e| PyValueError::new_err(format!("backend '{name}': {e}")))
}

/// Trains as ``uav-marl train`` does, through the Rust trainer with the GIL released, and
/// returns the greedy policy's evaluation on the test episodes (``completion_rate``,
/// ``crash_rate``, ...; for ``seeds``, a list of ``{"seed", "metrics"}``).
///
/// The run folder ``out`` gets what the command line writes with the same arguments
/// (``config.toml``, ``metrics.csv``, the TensorBoard event file, checkpoints, renderings,
/// ``eval.json``), with the same numbers. ``config`` is a TOML file's path, a dict of its
/// tables, or None (the paper's config); ``set`` holds dotted keys as ``--set`` takes them
/// (``{"train.envs": 128}``); ``algo`` overrides the config's algorithm. ``resume`` goes on
/// with a run folder (its own config, seed and episode count); a folder that holds a run is
/// refused unless ``overwrite``. Progress bars go to stderr when it is a terminal.
///
/// Ctrl-C (SIGINT, with ``watch_sigint``) stops the training at its next step boundary with an
/// exact checkpoint and raises ``KeyboardInterrupt`` naming it; ``train(resume=out)`` then goes
/// on exactly as if it had never stopped.
#[pyfunction]
#[pyo3(signature = (
    config = None, *, algo = None, set = None, out = PathBuf::from("runs/masac"), seed = 0,
    seeds = None, episodes = None, resume = None, init_from = None, overwrite = false,
    eval_episodes = 500, render_at = None, backend = None, progress = true, watch_sigint = true,
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train(
    py: Python<'_>,
    config: Option<&Bound<'_, PyAny>>,
    algo: Option<String>,
    set: Option<&Bound<'_, PyDict>>,
    out: PathBuf,
    seed: u64,
    seeds: Option<Vec<u64>>,
    episodes: Option<usize>,
    resume: Option<PathBuf>,
    init_from: Option<PathBuf>,
    overwrite: bool,
    eval_episodes: usize,
    render_at: Option<Vec<u64>>,
    backend: Option<String>,
    progress: bool,
    watch_sigint: bool,
) -> PyResult<Py<PyAny>> {
    let given = config.is_some_and(|c| !c.is_none()) || set.is_some_and(|s| !s.is_empty());
    if resume.is_some() && given {
        return Err(PyValueError::new_err(
            "a resumed run keeps its own config (its config.toml): pass no config or set with resume",
        ));
    }
    let config = if resume.is_some() { None } else { Some(resolve_config(py, config, set)?) };
    let mut request = TrainRequest::new(config, out);
    request.algo = algo.as_deref().map(algorithm).transpose()?;
    request.episodes = episodes;
    request.resume = resume;
    request.init_from = init_from;
    request.seed = seed;
    request.seeds = seeds;
    request.overwrite = overwrite;
    request.eval_episodes = eval_episodes;
    request.progress = progress;
    if let Some(at) = render_at {
        request.render_at = at;
    }
    if let Some(name) = backend {
        request.backend = backend_kind(&name)?;
    }
    let watch = if watch_sigint { Some(Watch::sigint().map_err(value_error)?) } else { None };
    let outcome = py.detach(|| uav_marl::launch::train(&request));
    drop(watch);
    match outcome {
        Ok(done) => Ok(py.import("json")?.call_method1("loads", (done.to_json().to_string(),))?.unbind()),
        Err(e) => match e.chain().find_map(|c| c.downcast_ref::<Interrupted>()) {
            Some(stop) => {
                // Python's own handler saw the signal too: its KeyboardInterrupt gives way to
                // ours, which names the checkpoint; any other error it raised stands.
                match py.check_signals() {
                    Err(err) if !err.is_instance_of::<PyKeyboardInterrupt>(py) => Err(err),
                    _ => Err(PyKeyboardInterrupt::new_err(stop.to_string())),
                }
            }
            None => Err(value_error(e)),
        },
    }
}
