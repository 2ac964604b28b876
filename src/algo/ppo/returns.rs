//! The returns side of PPO ([`super::Ppo`]): GAE advantages of a rollout and MAPPO's value
//! normalisation.

use std::path::Path;

use anyhow::{Context, Result};
use burn::tensor::{Device, Tensor, TensorData};

/// MAPPO's `ValueNorm`: running, debiased means of the value targets and of their squares
/// (`beta` = 0.99999, one update per rollout over the rows that count), giving the mean and the
/// deviation (variance at least 1e-2) the critics' outputs are read in; the identity when off.
#[derive(Debug, Clone)]
pub struct ValueNorm {
    /// `[3]`: the running mean, the running mean of squares, the debiasing weight.
    state: Option<Tensor<1>>,
}

/// Decay of [`ValueNorm`]'s running means (MAPPO's).
const VALUE_NORM_BETA: f32 = 0.99999;

/// File of a PPO checkpoint that holds its [`ValueNorm`].
const VALUE_NORM_FILE: &str = "value_norm.json";

impl ValueNorm {
    /// Fresh statistics on `device` (none when `on` is false).
    pub fn new(on: bool, device: &Device) -> Self {
        Self { state: on.then(|| Tensor::zeros([3], device)) }
    }

    /// The mean and deviation, `[1]` each (0 and 1 when off).
    fn stats(&self) -> Option<(Tensor<1>, Tensor<1>)> {
        let s = self.state.as_ref()?;
        let debias = s.clone().narrow(0, 2, 1).clamp_min(1e-5);
        let mean = s.clone().narrow(0, 0, 1) / debias.clone();
        let mean_sq = s.clone().narrow(0, 1, 1) / debias;
        let var = (mean_sq - mean.clone().powi_scalar(2)).clamp_min(1e-2);
        Some((mean, var.sqrt()))
    }

    /// Values in the critics' units read as returns.
    pub fn denormalize<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        match self.stats() {
            Some((mean, std)) => x * std.reshape([1; D]) + mean.reshape([1; D]),
            None => x,
        }
    }

    /// Returns in the critics' units.
    pub fn normalize<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        match self.stats() {
            Some((mean, std)) => (x - mean.reshape([1; D])) / std.reshape([1; D]),
            None => x,
        }
    }

    /// Updates the statistics with the targets `x` where `mask` is 1.
    pub fn update<const D: usize>(&mut self, x: Tensor<D>, mask: Tensor<D>) {
        let Some(s) = &self.state else { return };
        let count = mask.clone().sum().clamp_min(1.0);
        let mean = (x.clone() * mask.clone()).sum() / count.clone();
        let mean_sq = (x.powi_scalar(2) * mask).sum() / count.clone();
        let batch = Tensor::cat(vec![mean, mean_sq, count.ones_like()], 0);
        self.state = Some(s.clone() * VALUE_NORM_BETA + batch * (1.0 - VALUE_NORM_BETA));
    }

    /// Writes the statistics into `dir` (nothing when off).
    pub(super) fn save(&self, dir: &Path) -> Result<()> {
        let Some(s) = &self.state else { return Ok(()) };
        let values: Vec<f32> = s
            .clone()
            .into_data()
            .try_to_vec()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
            .context("reading the value statistics")?;
        let path = dir.join(VALUE_NORM_FILE);
        std::fs::write(&path, serde_json::to_string(&values)?).with_context(|| format!("writing {}", path.display()))
    }

    /// The statistics of `dir` (when on); a missing or malformed file is an error naming it.
    pub(super) fn load(self, dir: &Path) -> Result<Self> {
        let Some(s) = &self.state else { return Ok(self) };
        let path = dir.join(VALUE_NORM_FILE);
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let values: Vec<f32> =
            serde_json::from_str(&text).with_context(|| format!("cannot load checkpoint file {}", path.display()))?;
        anyhow::ensure!(values.len() == 3, "cannot load checkpoint file {}: 3 values expected", path.display());
        Ok(Self { state: Some(Tensor::from_data(TensorData::new(values, [3]), &s.device())) })
    }
}

/// GAE advantages `[N, T, E]` of a rollout of T lockstep steps: per UAV,
/// `delta_t = r_t + gamma b_t V(o'_t) - V(o_t)` and `A_t = delta_t + gamma lambda c_t A_{t+1}`,
/// with `b_t = (1 - terminated_t) w'_t` (a termination does not bootstrap, a truncation does)
/// and `c_t = (1 - done_t) w'_t` (an episode's end, or the UAV stopping, cuts the chain; so does
/// the rollout's end), `w'_t` 1 where the UAV still works in `next_obs`. `reward`, `value` (of
/// each step's observation), `next_value` (of its `next_obs`, before any auto-reset) and
/// `next_working` are `[N, T, E]`; `terminated` and `done` (terminated or truncated: the
/// environment reset after the step) are `[T, E]`.
pub fn gae(
    reward: Tensor<3>,
    value: Tensor<3>,
    next_value: Tensor<3>,
    next_working: Tensor<3>,
    (terminated, done): (Tensor<2>, Tensor<2>),
    gamma: f32,
    lambda: f32,
) -> Tensor<3> {
    let [n, steps, e] = reward.dims();
    let not = |flags: Tensor<2>| (flags.neg() + 1.0).reshape([1, steps, e]);
    let boot = not(terminated) * next_working.clone();
    let chain = not(done) * next_working;
    let delta = reward + boot * next_value * gamma - value;
    let at = |x: &Tensor<3>, t: usize| x.clone().narrow(1, t, 1);
    let mut adv: Vec<Tensor<3>> = Vec::with_capacity(steps);
    let mut next: Option<Tensor<3>> = None;
    for t in (0..steps).rev() {
        let a = match next {
            Some(after) => at(&delta, t) + at(&chain, t) * after * (gamma * lambda),
            None => at(&delta, t),
        };
        adv.push(a.clone());
        next = Some(a);
    }
    adv.reverse();
    Tensor::cat(adv, 1).reshape([n, steps, e])
}
