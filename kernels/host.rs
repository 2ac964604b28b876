//! Tensors of the CPU backends read as host `f32` slices: on burn-flex where they lie (no copy,
//! unless the tensor is a strided view), elsewhere through one copy (`into_data`).

use burn::tensor::{DType, Device, Tensor, TensorData};

use crate::backend::is_gpu;

/// Whether the host passes serve tensors of `dtype` on `device` (f32 on a CPU backend).
pub fn serves(device: &Device, dtype: DType) -> bool {
    dtype == DType::F32 && !is_gpu(device)
}

/// The values of a CPU tensor, row-major, readable as one slice.
pub enum HostF32 {
    /// A flex tensor's own contiguous buffer.
    #[cfg(feature = "flex")]
    Flex(burn::backend::flex::FlexTensor),
    /// A copy.
    Data(TensorData),
}

impl HostF32 {
    /// The values of `t` (an f32 tensor on a CPU backend; autodiff tensors are read as their
    /// values).
    ///
    /// # Panics
    /// If `t` is not f32.
    pub fn of<const D: usize>(t: Tensor<D>) -> Self {
        assert_eq!(t.dtype(), DType::F32, "host passes read f32 tensors");
        let t = t.without_autodiff();
        #[cfg(feature = "flex")]
        if matches!(t.device().as_dispatch(), burn::backend::DispatchDevice::Flex(_)) {
            let flex =
                t.try_into_primitive::<burn::backend::Flex>().expect("a tensor on a flex device is a flex tensor");
            return Self::Flex(if flex.as_slice::<f32>().is_some() { flex } else { flex.to_contiguous() });
        }
        Self::Data(t.into_data())
    }

    /// The values.
    pub fn as_slice(&self) -> &[f32] {
        match self {
            #[cfg(feature = "flex")]
            Self::Flex(t) => t.as_slice::<f32>().expect("made contiguous in `of`"),
            Self::Data(d) => d.as_slice::<f32>().expect("checked f32 in `of`"),
        }
    }
}

/// `values` as a tensor of `shape` on `device` (no copy on flex).
pub fn tensor<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), device)
}
