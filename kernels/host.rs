//! Tensors of the CPU backends read as host `f32` slices where they lie (no copy, unless the
//! tensor is a strided view). burn-ndarray's `into_data` copies a tensor that something else
//! holds element by element (an iterator over its dynamic-rank array): reading MA-SAC's
//! parameters that way took 78% of an update.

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
    /// An ndarray f32 tensor in standard layout (burn marks ndarray deprecated; it is still the
    /// design card's CPU backend).
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)]
    NdArray(burn::backend::ndarray::NdArrayTensor),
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
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        if matches!(t.device().as_dispatch(), burn::backend::DispatchDevice::NdArray(_)) {
            let nd =
                Self::NdArray(t.clone().try_into_primitive::<burn::backend::NdArray>().expect("an ndarray tensor"));
            if nd.ndarray_slice().is_some() {
                return nd;
            }
        }
        Self::Data(t.into_data())
    }

    /// The values.
    pub fn as_slice(&self) -> &[f32] {
        match self {
            #[cfg(feature = "flex")]
            Self::Flex(t) => t.as_slice::<f32>().expect("made contiguous in `of`"),
            #[cfg(feature = "ndarray")]
            Self::NdArray(_) => self.ndarray_slice().expect("checked f32 in standard layout in `of`"),
            Self::Data(d) => d.as_slice::<f32>().expect("checked f32 in `of`"),
        }
    }
}

impl HostF32 {
    /// The values of an ndarray f32 tensor in standard layout; `None` for anything else.
    #[allow(deprecated)]
    fn ndarray_slice(&self) -> Option<&[f32]> {
        #[cfg(feature = "ndarray")]
        if let Self::NdArray(burn::backend::ndarray::NdArrayTensor::F32(storage)) = self {
            return storage.view().to_slice();
        }
        None
    }
}

/// `values` as a tensor of `shape` on `device` (no copy on flex).
pub fn tensor<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// Frees what burn's autodiff keeps of parameters that an optimizer step replaced. The autodiff
/// graph sweeps its orphaned entries only after a backward pass, and the host updates run none:
/// without this sweep each update left about 32 KB behind (3.9 GB over a paper run's 121,752
/// updates). One backward pass of a one-value graph runs the sweep.
pub fn sweep_autodiff_graph(device: &Device) {
    let leaf = Tensor::<1>::zeros([1], &device.clone().autodiff()).require_grad();
    let _ = leaf.sum().backward();
}
