//! The layouts each environment follows: the key of its stream, the row of each of its resets,
//! and the device-side bank of upcoming rows that the tensor and cube engines read.

use burn::tensor::{Device, Tensor, TensorData};

use super::LAYOUT_BANK_DEPTH;
use super::params::EnvParams;
use super::params::Layout;

/// Device-side ring of upcoming layouts for the tensor and cube engines: env `e` finds the layout of its
/// reset `k` at slot `k mod LAYOUT_BANK_DEPTH`.
pub(super) struct LayoutBank {
    /// `[E, depth, F]` on the device.
    pub(super) rows: Tensor<3>,
    /// Host mirror of `rows`.
    pub(super) host: Vec<f32>,
    /// Highest reset counter stored per env.
    pub(super) filled: Vec<u64>,
    /// Steps since the last top-up.
    pub(super) since_refill: usize,
}

/// The layout row of reset `k` of env `e`. If sampling cannot place every object it counts a
/// failure and reuses `current` (the episode's own layout) or, without one, draws on from
/// further streams of the same key until a layout fits: never a scene of another size.
pub(super) fn layout_row(
    p: &EnvParams,
    keys: &LayoutKeys,
    failures: &mut u64,
    e: usize,
    k: u64,
    current: Option<&[f32]>,
) -> Vec<f32> {
    match Layout::sample(p, keys.seeds[e / keys.per_seed], (e % keys.per_seed) as u64, k) {
        Some(l) => l.to_row(),
        None => {
            *failures += 1;
            current.map(<[f32]>::to_vec).unwrap_or_else(|| {
                let (seed, env) = (keys.seeds[e / keys.per_seed], (e % keys.per_seed) as u64);
                // Start-up checks placed 256 layouts of this config, so a few draws suffice.
                (1..=1024u64)
                    .find_map(|attempt| Layout::sample(p, seed, env, k ^ (attempt << 40)))
                    .expect("a config that passes Layout::check_sampling places a layout within 1024 draws")
                    .to_row()
            })
        }
    }
}

/// Which layout stream each environment follows: environment `e` is number `e % per_seed` of
/// seed `seeds[e / per_seed]`, so that a batch of S seeds holds, per seed, exactly the
/// environments a run of that seed alone has.
#[derive(Debug, Clone)]
pub(super) struct LayoutKeys {
    pub(super) seeds: Vec<u64>,
    pub(super) per_seed: usize,
}

impl LayoutBank {
    pub(super) fn new(n_envs: usize, len: usize, device: &Device) -> Self {
        Self {
            rows: Tensor::zeros([n_envs, LAYOUT_BANK_DEPTH, len], device),
            host: vec![0.0; n_envs * LAYOUT_BANK_DEPTH * len],
            filled: vec![0; n_envs],
            since_refill: 0,
        }
    }

    /// Stores the layouts of resets `resets[e] + 1 ..= resets[e] + depth` not stored yet.
    pub(super) fn refill(
        &mut self,
        p: &EnvParams,
        keys: &LayoutKeys,
        failures: &mut u64,
        resets: &[u64],
        device: &Device,
    ) {
        let len = p.layout_len();
        let depth = LAYOUT_BANK_DEPTH as u64;
        for (e, &k) in resets.iter().enumerate() {
            for kk in self.filled[e].max(k) + 1..=k + depth {
                let row = layout_row(p, keys, failures, e, kk, None);
                let at = (e * LAYOUT_BANK_DEPTH + (kk % depth) as usize) * len;
                self.host[at..at + len].copy_from_slice(&row);
            }
            self.filled[e] = k + depth;
        }
        self.rows =
            Tensor::from_data(TensorData::new(self.host.clone(), [resets.len(), LAYOUT_BANK_DEPTH, len]), device);
        self.since_refill = 0;
    }
}
