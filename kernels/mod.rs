//! Fused device kernels for the hot loops, each computing what its tensor-op reference
//! computes, and tested against it: the environment step (reference `src/env/tensor_step.rs`),
//! the optimizer and soft-update passes over the parameters (reference: burn's Adam and the
//! tensor-op mix), and MA-SAC's and VDN's forward and backward passes on the CPU (reference:
//! burn's autodiff of the updates' tensor ops).

pub mod cpu_masac;
pub mod cpu_mlp;
pub mod cpu_optim;
pub mod cpu_step;
pub mod cpu_vdn;
pub mod host;
#[cfg(feature = "wgpu")]
pub mod wgpu_step;
