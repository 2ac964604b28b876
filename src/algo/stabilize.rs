//! Training stabilizers of the reference implementations, written once for every algorithm:
//! per-network gradient-norm clipping over stacked groups, and running reward standardisation
//! per seed.
//!
//! - [`crate::algo::nets::clip_grad_norm`] (beside the stacks it clips): one norm over all
//!   tensors of one network (one group of a stack: one UAV of one seed, or one twin critic), as
//!   `torch.nn.utils.clip_grad_norm_` computes it for one network; burn's
//!   `GradientClippingConfig::Norm` clips each parameter tensor on its own, which on a stack
//!   would mix the UAVs and seeds.
//! - [`RewardStats`]: EPyMARL's `RunningMeanStd` (`standardise_rewards = true`): running mean
//!   and variance updated with every training batch (Chan's parallel formula, a starting count
//!   of 1e-4 with mean 0 and variance 1), rewards standardised as `(r - mean) / sqrt(var)`, or
//!   only scaled, `r / sqrt(var)` (`standardise_rewards = "scale"`, see [`RewardScaling`]); one
//!   set of statistics per seed, kept on the device. The batch variance is the population one,
//!   so the statistics are exactly those of the whole stream (EPyMARL's unbiased batch variance
//!   differs by a factor b / (b - 1), 1.008 at batch 128).

use std::path::Path;

use anyhow::{Context, Result};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// How a learner rescales its rewards before it learns from them (`<algo>.standardise_rewards`).
///
/// Every learner bootstraps through the step limit, so a constant added to every reward pays
/// each step an episode goes on: with this task's mostly negative rewards, subtracting their
/// mean makes a state that has not ended worth more than finishing (docs/design.md section 3). Dividing
/// by a positive factor keeps every comparison of returns, so it cannot change the optimal
/// policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RewardScaling {
    /// The rewards as the environment gives them (`false`).
    Raw,
    /// `(r - mean) / std` with running statistics, as EPyMARL's `standardise_rewards` (`true`).
    Standardise,
    /// `r / std` with the same running statistics, no mean subtracted (`"scale"`).
    Scale,
}

impl Serialize for RewardScaling {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            RewardScaling::Raw => s.serialize_bool(false),
            RewardScaling::Standardise => s.serialize_bool(true),
            RewardScaling::Scale => s.serialize_str("scale"),
        }
    }
}

impl<'de> Deserialize<'de> for RewardScaling {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Written {
            Flag(bool),
            Word(String),
        }
        match Written::deserialize(d)? {
            Written::Flag(false) => Ok(RewardScaling::Raw),
            Written::Flag(true) => Ok(RewardScaling::Standardise),
            Written::Word(w) if w == "scale" => Ok(RewardScaling::Scale),
            Written::Word(w) => Err(serde::de::Error::custom(format!(
                "standardise_rewards is false (raw rewards), true ((r - mean) / std) or \"scale\" (r / std), not \"{w}\""
            ))),
        }
    }
}

/// The starting count of the running statistics (EPyMARL's `RunningMeanStd(epsilon=1e-4)`).
const START_COUNT: f64 = 1e-4;

/// Running reward mean and variance per seed and reward column, on the device.
///
/// # Shapes
/// - `mean`, `var`: `[S, K]` (K reward columns: 1 for a team reward, N for per-UAV rewards).
#[derive(Debug, Clone)]
pub struct RewardStats {
    mean: Tensor<2>,
    var: Tensor<2>,
    /// Samples seen per seed and column (the same for every seed of a batch), plus the start.
    count: f64,
    /// Whether the mean is subtracted (`Standardise`) or the rewards only scaled (`Scale`).
    shift: bool,
}

impl RewardStats {
    /// Fresh statistics (mean 0, variance 1) for `seeds` seeds and `columns` reward columns,
    /// standardising rewards when `shift`, else only scaling them.
    pub fn new(seeds: usize, columns: usize, shift: bool, device: &Device) -> Self {
        Self {
            mean: Tensor::zeros([seeds, columns], device),
            var: Tensor::ones([seeds, columns], device),
            count: START_COUNT,
            shift,
        }
    }

    /// Updates the statistics with `reward` `[S B, K]` (seed-major rows) and returns it
    /// rescaled with the updated statistics per seed: `(r - mean) / sqrt(var)`, or
    /// `r / sqrt(var)` without the shift.
    pub fn standardise(&mut self, reward: Tensor<2>) -> Tensor<2> {
        let [sb, k] = reward.dims();
        let s = self.mean.dims()[0];
        let b = sb / s;
        let rows = reward.reshape([s, b, k]);
        let batch_mean = rows.clone().mean_dim(1).reshape([s, k]);
        let centred = rows.clone() - batch_mean.clone().reshape([s, 1, k]);
        let batch_var = centred.powi_scalar(2).mean_dim(1).reshape([s, k]);
        let (c, n) = (self.count, b as f64);
        let total = c + n;
        let delta = batch_mean - self.mean.clone();
        self.mean = self.mean.clone() + delta.clone() * (n / total) as f32;
        let m2 = self.var.clone() * c as f32 + batch_var * n as f32 + delta.powi_scalar(2) * (c * n / total) as f32;
        self.var = m2 / total as f32;
        self.count = total;
        let std = self.var.clone().sqrt().reshape([s, 1, k]);
        match self.shift {
            true => ((rows - self.mean.clone().reshape([s, 1, k])) / std).reshape([sb, k]),
            false => (rows / std).reshape([sb, k]),
        }
    }

    /// Mean and variance `[S, K]` as host vectors (tests, checkpoints).
    pub fn read(&self) -> Result<(Vec<f32>, Vec<f32>)> {
        Ok((self.mean.clone().try_into_vec_as::<f32>()?, self.var.clone().try_into_vec_as::<f32>()?))
    }

    /// Samples seen per seed and column.
    pub fn count(&self) -> f64 {
        self.count - START_COUNT
    }

    /// The statistics of seeds `start .. start + len`.
    pub fn narrow(&self, start: usize, len: usize) -> Self {
        Self {
            mean: self.mean.clone().narrow(0, start, len),
            var: self.var.clone().narrow(0, start, len),
            count: self.count,
            shift: self.shift,
        }
    }

    /// The statistics of `parts` (each one seed or more, all with the same count) one after
    /// the other along the seed axis.
    pub fn cat(parts: &[RewardStats]) -> Self {
        Self {
            mean: Tensor::cat(parts.iter().map(|p| p.mean.clone()).collect(), 0),
            var: Tensor::cat(parts.iter().map(|p| p.var.clone()).collect(), 0),
            count: parts[0].count,
            shift: parts[0].shift,
        }
    }

    /// Writes the statistics to `dir/reward_stats.json`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let (mean, var) = self.read()?;
        let [s, k] = self.mean.dims();
        let doc = serde_json::json!({ "seeds": s, "columns": k, "count": self.count, "mean": mean, "var": var });
        let path = dir.join("reward_stats.json");
        std::fs::write(&path, doc.to_string()).with_context(|| format!("writing {}", path.display()))
    }

    /// These statistics replaced by those in `dir/reward_stats.json` (same shape); a missing or
    /// malformed file is an error naming it.
    pub fn load(self, dir: &Path) -> Result<Self> {
        let path = dir.join("reward_stats.json");
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!("checkpoint file {} is missing (the config standardises rewards)", path.display())
        })?;
        let bad = || format!("cannot load checkpoint file {}", path.display());
        let doc: serde_json::Value = serde_json::from_str(&text).with_context(bad)?;
        let [s, k] = self.mean.dims();
        let floats = |key: &str| -> Result<Vec<f32>> {
            let v: Vec<f32> = doc[key]
                .as_array()
                .with_context(bad)?
                .iter()
                .map(|x| x.as_f64().map(|x| x as f32))
                .collect::<Option<_>>()
                .with_context(bad)?;
            anyhow::ensure!(v.len() == s * k, "{}: `{key}` holds {} values, expected {}", bad(), v.len(), s * k);
            Ok(v)
        };
        let (mean, var) = (floats("mean")?, floats("var")?);
        let count = doc["count"].as_f64().with_context(bad)?;
        let device = self.mean.device();
        Ok(Self {
            mean: Tensor::from_data(TensorData::new(mean, [s, k]), &device),
            var: Tensor::from_data(TensorData::new(var, [s, k]), &device),
            count,
            shift: self.shift,
        })
    }
}

/// Gradient clipping and reward standardisation as a learner's config asks for them.
#[derive(Debug, Clone)]
pub struct Stabilizers {
    /// Per-network gradient-norm limit (`None`: no clipping).
    pub clip: Option<f32>,
    /// Running reward statistics (`None`: raw rewards).
    pub rewards: Option<RewardStats>,
}

impl Stabilizers {
    /// From config values: `grad_clip_norm` (0 turns clipping off) and `standardise_rewards`
    /// with `columns` reward columns, for `seeds` seeds.
    pub fn new(grad_clip_norm: f32, scaling: RewardScaling, seeds: usize, columns: usize, device: &Device) -> Self {
        let shift = match scaling {
            RewardScaling::Raw => None,
            RewardScaling::Standardise => Some(true),
            RewardScaling::Scale => Some(false),
        };
        Self {
            clip: (grad_clip_norm > 0.0).then_some(grad_clip_norm),
            rewards: shift.map(|shift| RewardStats::new(seeds, columns, shift, device)),
        }
    }

    /// `reward` `[S B, K]` standardised (statistics updated) when asked for, else unchanged.
    pub fn reward(&mut self, reward: Tensor<2>) -> Tensor<2> {
        match &mut self.rewards {
            Some(stats) => stats.standardise(reward),
            None => reward,
        }
    }

    /// The stabilizers of seeds `start .. start + len` (the same clipping).
    pub fn narrow(&self, start: usize, len: usize) -> Self {
        Self { clip: self.clip, rewards: self.rewards.as_ref().map(|r| r.narrow(start, len)) }
    }

    /// The stabilizers of `parts` (learners of one config) one after the other along the seed
    /// axis.
    pub fn cat(parts: &[&Stabilizers]) -> Self {
        let rewards: Option<Vec<RewardStats>> = parts.iter().map(|p| p.rewards.clone()).collect();
        Self { clip: parts[0].clip, rewards: rewards.map(|r| RewardStats::cat(&r)) }
    }

    /// Saves the reward statistics into `dir`, if there are any.
    pub fn save(&self, dir: &Path) -> Result<()> {
        self.rewards.as_ref().map_or(Ok(()), |r| r.save(dir))
    }

    /// Restores the reward statistics from `dir`, if the config keeps any.
    pub fn load(self, dir: &Path) -> Result<Self> {
        Ok(Self { rewards: self.rewards.map(|r| r.load(dir)).transpose()?, ..self })
    }
}
