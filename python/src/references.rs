//! The Rust references that the Python tests compare against: `eval`'s metrics, rollouts
//! through burn tensors, the oracle's evaluation and the kernel's speed.

use super::*;

/// Test episodes' metrics as `eval` computes them, from per-episode rows `[episodes, 5]`
/// (completed, crashes, energy_j, steps, return) of a scenario with `n_tasks` tasks.
#[pyfunction]
pub(crate) fn eval_metrics<'py>(
    py: Python<'py>,
    rows: Vec<[f32; NUM_INFO]>,
    n_tasks: usize,
) -> PyResult<Bound<'py, PyDict>> {
    metrics_dict(py, &EvalMetrics::from_episodes(&rows, n_tasks))
}

pub(crate) fn metrics_dict<'py>(py: Python<'py>, m: &EvalMetrics) -> PyResult<Bound<'py, PyDict>> {
    let text = serde_json::to_string(m).expect("metrics serialize");
    py.import("json")?.call_method1("loads", (text,))?.cast_into::<PyDict>().map_err(Into::into)
}

/// The Rust reference of a rollout, for the parity tests: `BatchedEnv` stepped through burn
/// tensors on `engine` (`"fused"` or `"tensor"`) with `actions` `[T, E, N]`; returns stacked
/// `obs`, `next_obs` `[T, E, N, D]`, `reward` `[T, E, N]`, `terms` `[T, E, N, 4]`, `done`,
/// `terminated` `[T, E]` and `episode` `[T, E, 5]`, plus the start `obs0` `[E, N, D]`.
#[pyfunction]
#[pyo3(signature = (actions, config=None, set=None, seed=0, split="train", engine="fused"))]
pub(crate) fn reference_rollout<'py>(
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
/// SEED --episodes EPISODES --envs NUM_ENVS` as the CLI computes it (`--policy local-oracle`
/// with `local`); returns its metrics.
#[pyfunction]
#[pyo3(signature = (seed=0, episodes=500, num_envs=None, config=None, set=None, local=false))]
pub(crate) fn reference_eval_oracle<'py>(
    py: Python<'py>,
    seed: u64,
    episodes: usize,
    num_envs: Option<usize>,
    config: Option<&Bound<'py, PyAny>>,
    set: Option<&Bound<'py, PyDict>>,
    local: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = resolve_config(py, config, set)?;
    let n = num_envs.unwrap_or(episodes.min(256)).min(episodes.max(1));
    let mut env = build_env(&cfg, n, test_seed(seed), Engine::Fused).map_err(value_error)?;
    let run = py
        .detach(|| match local {
            true => evaluate(&mut env, &mut LocalOraclePolicy, episodes, false),
            false => evaluate(&mut env, &mut OraclePolicy, episodes, false),
        })
        .map_err(value_error)?;
    metrics_dict(py, &run.metrics)
}

/// The fused kernel's own rate, for `benches/python_env.py`: env-steps per second of
/// `BatchedEnv::step_host` on `num_envs` environments of the config for `steps` steps with
/// pre-drawn uniform random actions, outputs into reused buffers, no Python in the loop.
#[pyfunction]
#[pyo3(signature = (num_envs, steps, config=None, set=None, seed=0))]
pub(crate) fn kernel_steps_per_second(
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
