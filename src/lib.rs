//! uav-marl: a batched, tensor-native multi-UAV cooperative task assignment environment and
//! multi-agent RL toolkit on burn (paper: "A Method of Multi-UAV Cooperative Task Assignment
//! Based on Reinforcement Learning", MA-SAC with centralized training and decentralized
//! execution).
//!
//! The modules import one way, from the ground up: random streams and devices ([`rng`],
//! [`memory`], [`backend`], [`launches`]); the environment with its own parameter type
//! ([`mod@env`], [`oracle`], [`eval`], [`log`]); [`replay`] and the algorithms ([`algo`]); the
//! run's configuration ([`config`]); learners and checkpoints ([`checkpoint`]), the ONNX [`export`] and the training
//! loop ([`train`]); run folders ([`run`]), a [`curriculum`] over team size, [`compare`] and [`sweep`];
//! [`launch`], the `train` command for the CLI and Python.
//!
//! # Example
//!
//! 64 environments of the paper's scenario stepped with random actions, then a short MA-SAC
//! training on the small scenario of `configs/smoke.toml` scored on test episodes:
//!
//! ```
//! use uav_marl::algo::Learner;
//! use uav_marl::backend::BackendKind;
//! use uav_marl::checkpoint::Resume;
//! use uav_marl::config::Config;
//! use uav_marl::env::{BatchedEnv, Engine, kernels::cpu_step::HostStepOut};
//! use uav_marl::eval::{evaluate, test_seed};
//! use uav_marl::rng::SplitMix64;
//! use uav_marl::train::{Greedy, LogRow, SoloSink, Spec, train};
//!
//! let device = BackendKind::default_cpu().device()?;
//! let paper = Config::paper();
//! let mut env = BatchedEnv::new(&paper.env_params()?, 64, 0, &device, Engine::Fused)?;
//! let (e, n) = (env.n_envs(), env.params().n_uavs);
//! let (mut rng, mut out) = (SplitMix64::new(1), HostStepOut::default());
//! for _ in 0..35 {
//!     let actions: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
//!     env.step_host(&actions, true, &mut out)?; // obs, rewards, dones of all 64 in `out`
//! }
//!
//! let cfg = Config::from_toml_str(include_str!("../configs/smoke.toml"), "smoke.toml")?;
//! let mut sink = SoloSink { dir: None, seed: 0, on_row: |_: &LogRow, _: &dyn Learner| Ok(()) };
//! let fresh = Resume::fresh(&cfg, &[0], &device)?;
//! let spec = Spec { cfg: &cfg, seeds: &[0], device: &device, engine: Engine::Fused, episodes: 200, progress: false };
//! let learner = train(&spec, fresh, &mut sink)?;
//! let mut test = BatchedEnv::new(&cfg.env_params()?, 16, test_seed(0), &device, Engine::Fused)?;
//! let run = evaluate(&mut test, &mut Greedy(learner.as_ref()), 64, false)?;
//! assert!(run.metrics.completion_rate > 0.0);
//! # Ok::<(), anyhow::Error>(())
//! ```

pub mod algo;
pub mod backend;
pub mod checkpoint;
pub mod compare;
pub mod config;
pub mod curriculum;
pub mod env;
pub mod eval;
pub mod export;
pub mod launch;
pub mod launches;
pub mod log;
pub mod memory;
pub mod oracle;
pub mod replay;
pub mod rng;
pub mod run;
pub mod run_folder;
pub mod signals;
pub mod state_file;
pub mod sweep;
pub mod train;
