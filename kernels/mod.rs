//! Fused device kernels for the hot loops, each computing exactly what its tensor-op reference
//! computes, and tested against it: the environment step (reference `src/env/tensor_step.rs`)
//! and the optimizer and soft-update passes over the parameters (reference: burn's Adam and the
//! tensor-op mix).

pub mod cpu_optim;
pub mod cpu_step;
#[cfg(feature = "wgpu")]
pub mod wgpu_step;
