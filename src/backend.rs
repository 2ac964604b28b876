//! Run-time choice of the burn backend (burn 0.22 picks it through `Device`).

use anyhow::{Result, bail};
use burn::tensor::Device;

/// Which implementation advances the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Engine {
    /// The fused plain-Rust kernel over host memory (`kernels/cpu_step.rs`): for CPU backends.
    Fused,
    /// Batched burn tensor ops on the device (`src/env/tensor_step.rs`): for any backend.
    Tensor,
    /// The fused CubeCL kernel on the device (`kernels/wgpu_step.rs`), one launch per step:
    /// for wgpu.
    Cube,
}

/// Whether `device` is a GPU device (wgpu, or any cubecl runtime; also lavapipe's Vulkan on the
/// CPU), not one of the CPU backends.
pub fn is_gpu(device: &Device) -> bool {
    #[cfg(feature = "wgpu")]
    return device.identity().is_some();
    #[cfg(not(feature = "wgpu"))]
    {
        let _ = device;
        false
    }
}

/// The CPU device that initializes networks for a GPU run (flex where built in, else ndarray),
/// so that a seed starts from the same weights on every backend; `None` for a CPU device
/// (which initializes its own) or a build without a CPU backend.
pub fn init_device(device: &Device) -> Option<Device> {
    if !is_gpu(device) {
        return None;
    }
    BackendKind::default_cpu().device().ok()
}

/// Pins burn's default device to this build's CPU backend unless `BURN_DEVICE` names one.
/// burn 0.22 materializes a loaded optimizer state on its default device (wgpu where built
/// in) and moves it to each parameter's device at the next step, so without this a resumed CPU
/// run starts a GPU (or lavapipe) device it never uses. The run's own device is always explicit.
///
/// # Safety
/// Sets an environment variable: call it before any other thread exists.
pub unsafe fn pin_default_device_to_cpu() {
    if std::env::var_os("BURN_DEVICE").is_none() {
        // SAFETY: the caller guarantees that no other thread reads the environment meanwhile.
        unsafe { std::env::set_var("BURN_DEVICE", BackendKind::default_cpu().name()) };
    }
}

/// A burn backend this binary may run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// burn-ndarray on the CPU (feature `ndarray`), the design card's fallback.
    Ndarray,
    /// burn-flex, burn's newer pure-Rust CPU backend (feature `flex`).
    Flex,
    /// burn-wgpu on the best GPU (or Mesa lavapipe on the CPU) (feature `wgpu`).
    Wgpu,
}

impl BackendKind {
    /// The default backend of this build: flex where compiled in (about 1.2x faster than
    /// ndarray for the environment step here, `benches/env_step.rs`), else ndarray.
    pub fn default_cpu() -> Self {
        if cfg!(feature = "flex") { Self::Flex } else { Self::Ndarray }
    }

    /// The backends compiled into this build, CPU ones first.
    pub fn compiled() -> Vec<Self> {
        [
            (Self::Ndarray, cfg!(feature = "ndarray")),
            (Self::Flex, cfg!(feature = "flex")),
            (Self::Wgpu, cfg!(feature = "wgpu")),
        ]
        .into_iter()
        .filter_map(|(kind, built)| built.then_some(kind))
        .collect()
    }

    /// The backends a bench measures: those named in `UAV_MARL_BENCH_BACKENDS` (a comma list,
    /// `wgpu` or `flex,ndarray`; names not compiled in are skipped with a note), else `default`.
    pub fn for_benches(default: Vec<Self>) -> Vec<Self> {
        let Ok(list) = std::env::var("UAV_MARL_BENCH_BACKENDS") else { return default };
        let compiled = Self::compiled();
        list.split(',')
            .map(str::trim)
            .filter(|name| !name.is_empty())
            .filter_map(|name| {
                let kind = compiled.iter().copied().find(|k| k.name() == name);
                if kind.is_none() {
                    eprintln!("UAV_MARL_BENCH_BACKENDS: `{name}` is not a backend of this build, skipped");
                }
                kind
            })
            .collect()
    }

    /// The backend's name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ndarray => "ndarray",
            Self::Flex => "flex",
            Self::Wgpu => "wgpu",
        }
    }

    /// Whether the backend computes on the CPU (host memory is its device memory).
    pub fn is_cpu(self) -> bool {
        !matches!(self, Self::Wgpu)
    }

    /// The environment engine that suits the backend: the fused kernel on CPU backends, the
    /// fused CubeCL kernel on wgpu.
    pub fn default_engine(self) -> Engine {
        if self.is_cpu() { Engine::Fused } else { Engine::Cube }
    }

    /// The device, or a clear error if this binary was built without the backend's feature.
    pub fn device(self) -> Result<Device> {
        match self {
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)] // burn 0.22 deprecates ndarray in favour of flex; we keep both.
            Self::Ndarray => Ok(Device::ndarray()),
            #[cfg(feature = "flex")]
            Self::Flex => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[allow(unreachable_patterns)]
            other => bail!(
                "this binary was built without the `{0}` backend: rebuild with `cargo build --release --features {0}`",
                other.name()
            ),
        }
    }
}
