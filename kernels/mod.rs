//! Fused device kernels for the hot environment step, each computing exactly what the tensor-op
//! reference (`src/env/tensor_step.rs`) computes, and tested against it.

pub mod cpu_step;
