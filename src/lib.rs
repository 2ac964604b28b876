//! uav-marl: a batched, tensor-native multi-UAV cooperative task assignment environment and
//! multi-agent RL toolkit on burn (paper: "A Method of Multi-UAV Cooperative Task Assignment
//! Based on Reinforcement Learning", MA-SAC with centralized training and decentralized
//! execution).

pub mod algo;
pub mod backend;
pub mod checkpoint;
pub mod compare;
pub mod config;
pub mod env;
pub mod eval;
pub mod launches;
pub mod log;
pub mod memory;
pub mod oracle;
pub mod replay;
pub mod rng;
pub mod run;
pub mod sweep;
pub mod train;

/// Fused device kernels, each tested against the tensor-op reference in [`env`].
#[path = "../kernels/mod.rs"]
pub mod kernels;
