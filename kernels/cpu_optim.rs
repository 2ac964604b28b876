//! Fused parameter passes: the Adam step and the soft target update (paper eqs. 16-17), each
//! one pass over host memory on the CPU backends, or one kernel on wgpu
//! (`kernels/wgpu_masac.rs`), instead of a dozen tensor ops with a fresh output each. They compute what burn's `Adam` and the tensor-op mix compute, in the same
//! float order, so the weights are the same to the bit (tested against them in
//! `tests/cpu_optim.rs`); only Adam moments below the normal floats differ, flushed to zero
//! (see `FlushSubnormals`). On other backends, or for tensors that are not f32, burn's path
//! runs.
//!
//! On burn-flex a tensor that nothing else holds hands its buffer over without a copy
//! (`into_data`), and `from_data` takes it back the same way, so a step reads and writes each
//! of the parameter, gradient and both moments once.

use burn::optim::{Adam, AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer};
use burn::tensor::{DType, Device, Tensor, TensorData};

use super::host::{HostF32, serves};

/// burn's Adam defaults (`AdamConfig::new()`): beta_1 0.9, beta_2 0.999, epsilon 1e-5.
const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;
const EPSILON: f32 = 1e-5;

/// Adam with burn's defaults and state layout (`AdamState`, so optimizer checkpoints load either
/// way), one fused pass per parameter tensor on the CPU backends.
#[derive(Clone)]
pub struct FusedAdam {
    /// burn's Adam, for the tensors the fused pass does not take.
    reference: Adam,
}

impl Default for FusedAdam {
    fn default() -> Self {
        Self { reference: AdamConfig::new().build() }
    }
}

/// A module optimizer running [`FusedAdam`] on every parameter.
pub fn adam() -> ModuleOptimizer {
    ModuleOptimizer::from(FusedAdam::default())
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        #[cfg(fused_kernels)]
        if crate::backend::is_gpu(&device)
            && tensor.dtype() == DType::F32
            && grad.dtype() == DType::F32
            && state.as_ref().is_none_or(f32_moments)
        {
            return adam_on_device(lr, tensor, grad, state);
        }
        if !serves(&device, tensor.dtype()) || grad.dtype() != DType::F32 {
            return self.reference.step(lr, tensor, grad, state);
        }
        let (time, m, v) = match state {
            Some(s) if f32_moments(&s) => {
                (s.momentum.time + 1, s.momentum.moment_1.into_data(), s.momentum.moment_2.into_data())
            }
            Some(s) => return self.reference.step(lr, tensor, grad, Some(s)),
            // The first step writes the moments without reading these.
            None => {
                let zeros = || TensorData::zeros::<f32, _>(tensor.shape());
                (1, zeros(), zeros())
            }
        };
        let (mut p, g, mut m, mut v) = (tensor.into_data(), grad.into_data(), m, v);
        adam_pass(
            p.as_mut_slice::<f32>().expect("f32 parameter"),
            g.as_slice::<f32>().expect("f32 gradient"),
            m.as_mut_slice::<f32>().expect("f32 moment"),
            v.as_mut_slice::<f32>().expect("f32 moment"),
            AdamStep::at(lr, time),
        );
        let back = |data: TensorData| Tensor::<D>::from_data(data, &device);
        let momentum = AdaptiveMomentumState::new(time, back(m), back(v));
        (back(p), Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        Adam::to_device(state, device)
    }
}

/// Whether Adam moments `s` are f32 tensors without a maximum (what the fused passes take).
fn f32_moments<const D: usize>(s: &AdamState<D>) -> bool {
    s.momentum.max_moment_2.is_none()
        && s.momentum.moment_1.dtype() == DType::F32
        && s.momentum.moment_2.dtype() == DType::F32
}

/// One Adam step as one kernel on a wgpu device ([`MasacKernels::adam`]), the same formulas
/// and float order as [`adam_pass`] (subnormals as the device computes them).
#[cfg(fused_kernels)]
fn adam_on_device<const D: usize>(
    lr: LearningRate,
    tensor: Tensor<D>,
    grad: Tensor<D>,
    state: Option<AdamState<D>>,
) -> (Tensor<D>, Option<AdamState<D>>) {
    use super::wgpu_masac::{AdamScalars, MasacKernels};
    use burn::backend::Dispatch;
    let (time, m, v) = match state {
        Some(s) => (s.momentum.time + 1, s.momentum.moment_1, s.momentum.moment_2),
        // The first step writes the moments without reading these.
        None => (1, grad.clone(), grad.clone()),
    };
    let k = AdamStep::at(lr, time);
    let scalars =
        AdamScalars { lr: k.lr, combined: k.combined, eps: k.eps, first: k.first, beta_1: BETA_1, beta_2: BETA_2 };
    let (p, m, v) = <Dispatch as MasacKernels>::adam(
        tensor.into_dispatch(),
        grad.into_dispatch(),
        m.into_dispatch(),
        v.into_dispatch(),
        scalars,
    );
    let momentum = AdaptiveMomentumState::new(time, Tensor::from_dispatch(m), Tensor::from_dispatch(v));
    (Tensor::from_dispatch(p), Some(AdamState::new(momentum)))
}

/// The scalars of one Adam step: learning rate, `sqrt(1 - beta_2^t) / (1 - beta_1^t)`,
/// `epsilon sqrt(1 - beta_2^t)`, and whether it is the first (the moments start from the
/// gradient).
#[derive(Debug, Clone, Copy)]
struct AdamStep {
    lr: f32,
    combined: f32,
    eps: f32,
    first: bool,
}

impl AdamStep {
    /// The scalars of step `time` (1 for the first) at learning rate `lr`.
    fn at(lr: LearningRate, time: usize) -> Self {
        let t = time as i32;
        let bias_correction2_sqrt = (1.0 - BETA_2.powi(t)).sqrt();
        let combined = bias_correction2_sqrt / (1.0 - BETA_1.powi(t));
        Self { lr: lr as f32, combined, eps: EPSILON * bias_correction2_sqrt, first: time == 1 }
    }
}

/// One Adam step over parameters `p` with gradients `g` and moments `m`, `v`, in place, in
/// burn's float order: `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2` (on the first step
/// `m = (1 - b1) g`, `v = (1 - b2) g^2`), `p = p - lr (m c / (sqrt(v) + eps'))`, with subnormal
/// values read and written as zero (see [`FlushSubnormals`]).
///
/// # Panics
/// If the four slices differ in length.
fn adam_pass(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamStep) {
    assert!(g.len() == p.len() && m.len() == p.len() && v.len() == p.len(), "one value each per parameter");
    let _flush = FlushSubnormals::new();
    let (f1, f2) = (1.0 - BETA_1, 1.0 - BETA_2);
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        // burn's first step has no `b m` term: `g f` alone keeps the sign of a zero.
        *m = if s.first { g * f1 } else { *m * BETA_1 + g * f1 };
        *v = if s.first { g * g * f2 } else { *v * BETA_2 + g * g * f2 };
        let update = *m * s.combined / (v.sqrt() + s.eps);
        *p -= update * s.lr;
    }
}

/// Subnormal floats read and computed as zero (x86 MXCSR flush-to-zero and denormals-are-zero)
/// on this thread while it lives, the previous mode restored when dropped.
///
/// The moments of a weight whose gradient stays zero (a dead ReLU unit) decay geometrically
/// through the subnormal range (`v` for about 16,000 steps at beta_2 = 0.999), and every
/// operation on a subnormal takes a microcode assist: a pass over all-subnormal moments took 13.2
/// ms against 0.14 ms here (240,000 values, the paper's MA-SAC). A flushed moment is below 1.2e-38,
/// so its update `lr m c / (sqrt(v) + eps')` is far below the ulp of any weight it could move:
/// the weights come out as without the flush.
struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    previous: u32,
}

#[cfg(target_arch = "x86_64")]
#[allow(deprecated)] // `_mm_getcsr` / `_mm_setcsr`: deprecated for general use, exactly what this needs
impl FlushSubnormals {
    /// MXCSR bits: flush-to-zero (15) and denormals-are-zero (6).
    const FTZ_DAZ: u32 = 0x8040;

    fn new() -> Self {
        // SAFETY: SSE is part of x86_64; only the two subnormal-handling bits change.
        let previous = unsafe { std::arch::x86_64::_mm_getcsr() };
        unsafe { std::arch::x86_64::_mm_setcsr(previous | Self::FTZ_DAZ) };
        Self { previous }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(deprecated)]
impl Drop for FlushSubnormals {
    fn drop(&mut self) {
        // SAFETY: restores the mode read in `new`.
        unsafe { std::arch::x86_64::_mm_setcsr(self.previous) };
    }
}

#[cfg(not(target_arch = "x86_64"))]
impl FlushSubnormals {
    fn new() -> Self {
        Self {}
    }
}

/// `target (1 - tau) + online tau` (paper eqs. 16-17), in one pass into the target's buffer on
/// the CPU backends, as tensor ops elsewhere; `online` is read as a constant. On flex the online
/// parameters are read where they lie and a target that nothing else holds is written in place:
/// no copy of either (on ndarray both pass through host copies).
pub fn soft_update<const D: usize>(target: Tensor<D>, online: Tensor<D>, tau: f32) -> Tensor<D> {
    let device = target.device();
    #[cfg(fused_kernels)]
    if crate::backend::is_gpu(&device) && target.dtype() == DType::F32 && online.dtype() == DType::F32 {
        use super::wgpu_masac::MasacKernels;
        let (t, o) = (target.without_autodiff().into_dispatch(), online.without_autodiff().into_dispatch());
        return Tensor::from_dispatch(<burn::backend::Dispatch as MasacKernels>::polyak(t, o, tau));
    }
    if !serves(&device, target.dtype()) || online.dtype() != DType::F32 {
        return target * (1.0 - tau) + online.detach() * tau;
    }
    #[cfg(feature = "flex")]
    if matches!(device.as_dispatch(), burn::backend::DispatchDevice::Flex(_)) && !target.is_autodiff() {
        return soft_update_flex(target, online, tau);
    }
    let (mut t, online) = (target.into_data(), HostF32::of(online));
    polyak(t.as_mut_slice::<f32>().expect("f32 target"), online.as_slice(), tau);
    Tensor::<D>::from_data(t, &device)
}

/// [`soft_update`] of a layer's weight and bias (`[weight, bias]` of the target and of the
/// online layer) as one kernel on a wgpu device.
#[cfg(fused_kernels)]
pub fn soft_update_layer<const D: usize>(target: [Tensor<D>; 2], online: [Tensor<D>; 2], tau: f32) -> [Tensor<D>; 2] {
    use super::wgpu_masac::MasacKernels;
    let [tw, tb] = target.map(|t| t.without_autodiff().into_dispatch());
    let [ow, ob] = online.map(|t| t.without_autodiff().into_dispatch());
    let (w, b) = <burn::backend::Dispatch as MasacKernels>::polyak_layer(tw, ow, tb, ob, tau);
    [Tensor::from_dispatch(w), Tensor::from_dispatch(b)]
}

/// [`soft_update`] on flex tensors, on their buffers.
#[cfg(feature = "flex")]
fn soft_update_flex<const D: usize>(target: Tensor<D>, online: Tensor<D>, tau: f32) -> Tensor<D> {
    use burn::backend::Flex;
    let flex = "a tensor on a flex device is a flex tensor";
    let mut t = target.try_into_primitive::<Flex>().expect(flex);
    // A target that is a view (not the whole of its buffer) is made whole first.
    let whole =
        |t: &burn::backend::flex::FlexTensor| t.layout().contiguous_offsets() == Some((0, t.storage::<f32>().len()));
    if !whole(&t) {
        t = t.to_contiguous();
    }
    let online = HostF32::of(online);
    // Copies the buffer first only if something else holds it.
    polyak(t.storage_mut::<f32>(), online.as_slice(), tau);
    Tensor::from_primitive::<Flex>(t)
}

/// `target = target (1 - tau) + online tau`, element by element.
fn polyak(target: &mut [f32], online: &[f32], tau: f32) {
    assert_eq!(target.len(), online.len(), "a target and its online network have one shape");
    let keep = 1.0 - tau;
    for (t, &o) in target.iter_mut().zip(online) {
        *t = *t * keep + o * tau;
    }
}
