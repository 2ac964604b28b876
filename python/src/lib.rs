//! `uav_marl._core`: the batched multi-UAV environment of the `uav-marl` crate as numpy arrays.
//!
//! A thin edge over the library: the fused CPU kernel steps E environments with the GIL
//! released; every array handed to Python owns fresh memory (the step's output buffers move
//! into numpy without a copy, and new ones are made for the next step); configs, `--set` keys,
//! validation messages, seeds and test layouts are the CLI's. The idiomatic layer (docstrings,
//! `evaluate`, the PettingZoo, Gymnasium, TorchRL and BenchMARL adapters) is plain Python in
//! `python/uav_marl/`.
//!
//! By concern: `inputs.rs` (configs, splits, action and mask arrays), `lending.rs` (the
//! observation buffers lent to numpy), `vec_env.rs` (`VecEnv`), `policy.rs` (`Policy`, a trained
//! run's policy), `training.rs` (`train`, the Rust trainer), `references.rs` (the Rust
//! references the Python tests compare against); here the error conversion and the module.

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
use uav_marl::oracle::{LocalOraclePolicy, OraclePolicy, local_oracle_actions, oracle_actions};

mod inputs;
mod lending;
mod policy;
mod references;
mod training;
mod vec_env;

use inputs::*;
use lending::*;
use policy::*;
use references::*;
use training::*;
use vec_env::*;

/// An error of the library as Python's `ValueError`, with the whole chain of causes (the CLI's
/// message on one line).
fn value_error(err: anyhow::Error) -> PyErr {
    PyValueError::new_err(format!("{err:#}"))
}

/// The extension module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecEnv>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(eval_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(reference_rollout, m)?)?;
    m.add_function(wrap_pyfunction!(reference_eval_oracle, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_steps_per_second, m)?)?;
    m.add("PAPER_CONFIG_TOML", uav_marl::config::PAPER_TOML)?;
    Ok(())
}
