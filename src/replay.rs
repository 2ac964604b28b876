//! Replay buffer as preallocated device tensors: one ring write per lockstep step for all E
//! environments, uniform sampling of indices on the device.
//!
//! Memory: `4 (2 N D + 2 N + 1)` bytes per transition (f32 observations, next observations,
//! actions, rewards and the terminated flag); 676 bytes for the paper scenario (N = 3, D = 27),
//! so the paper's capacity of 1,000,000 takes 676 MB.

use burn::tensor::{Device, Distribution, Int, Tensor};

use crate::env::StepOutput;

/// A batch of transitions, per UAV along the second axis.
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[B, N, D]` observations.
    pub obs: Tensor<3>,
    /// `[B, N]` actions (indices 0..5 as floats).
    pub actions: Tensor<2>,
    /// `[B, N]` rewards.
    pub reward: Tensor<2>,
    /// `[B, N, D]` next observations (before any auto-reset).
    pub next_obs: Tensor<3>,
    /// `[B]` 1 where the episode terminated (no bootstrap), 0 where it went on or was truncated.
    pub terminated: Tensor<1>,
}

impl Batch {
    /// The E transitions of one lockstep step: `obs` acted on with `actions`, giving `out`.
    pub fn transition(obs: Tensor<3>, actions: Tensor<2, Int>, out: &StepOutput) -> Self {
        Self {
            obs,
            actions: actions.float(),
            reward: out.reward.clone(),
            next_obs: out.next_obs.clone(),
            terminated: out.terminated.clone(),
        }
    }
}

/// Ring buffer of transitions on one device.
#[derive(Debug)]
pub struct ReplayBuffer {
    obs: Tensor<3>,
    actions: Tensor<2>,
    reward: Tensor<2>,
    next_obs: Tensor<3>,
    terminated: Tensor<1>,
    capacity: usize,
    head: usize,
    len: usize,
}

/// Bytes one transition takes for `n` UAVs with `d` observation values each.
pub fn bytes_per_transition(n: usize, d: usize) -> usize {
    4 * (2 * n * d + 2 * n + 1)
}

/// Moves a tensor out of a field so the write below can reuse its memory.
fn take<const D: usize>(t: &mut Tensor<D>) -> Tensor<D> {
    let placeholder = Tensor::zeros([1; D], &t.device());
    std::mem::replace(t, placeholder)
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions for `n` UAVs with `d` observation values each.
    pub fn new(capacity: usize, n: usize, d: usize, device: &Device) -> Self {
        Self {
            obs: Tensor::zeros([capacity, n, d], device),
            actions: Tensor::zeros([capacity, n], device),
            reward: Tensor::zeros([capacity, n], device),
            next_obs: Tensor::zeros([capacity, n, d], device),
            terminated: Tensor::zeros([capacity], device),
            capacity,
            head: 0,
            len: 0,
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Stores one lockstep step of E transitions (overwriting the oldest when full).
    pub fn push(&mut self, step: &Batch) {
        let [e, n, d] = step.obs.dims();
        let e_kept = e.min(self.capacity);
        // Only the newest `capacity` rows survive a step larger than the buffer.
        let skip = e - e_kept;
        let first = e_kept.min(self.capacity - self.head);
        for (rows, at) in [(skip..skip + first, self.head), (skip + first..e, 0)] {
            if rows.is_empty() {
                continue;
            }
            let dst = at..at + rows.len();
            self.obs = take(&mut self.obs)
                .slice_assign([dst.clone(), 0..n, 0..d], step.obs.clone().slice([rows.clone(), 0..n, 0..d]));
            self.next_obs = take(&mut self.next_obs)
                .slice_assign([dst.clone(), 0..n, 0..d], step.next_obs.clone().slice([rows.clone(), 0..n, 0..d]));
            self.actions = take(&mut self.actions)
                .slice_assign([dst.clone(), 0..n], step.actions.clone().slice([rows.clone(), 0..n]));
            self.reward = take(&mut self.reward)
                .slice_assign([dst.clone(), 0..n], step.reward.clone().slice([rows.clone(), 0..n]));
            self.terminated = take(&mut self.terminated).slice_assign([dst], step.terminated.clone().slice([rows]));
        }
        self.head = (self.head + e_kept) % self.capacity;
        self.len = (self.len + e_kept).min(self.capacity);
    }

    /// `batch` transitions drawn uniformly (with replacement) on the device.
    ///
    /// # Panics
    /// If the buffer is empty.
    pub fn sample(&self, batch: usize) -> Batch {
        assert!(self.len > 0, "sampling an empty replay buffer");
        let device = self.obs.device();
        let u = Tensor::<1>::random([batch], Distribution::Uniform(0.0, self.len as f64), &device);
        let idx: Tensor<1, Int> = u.floor().clamp(0.0, (self.len - 1) as f32).int();
        Batch {
            obs: self.obs.clone().select(0, idx.clone()),
            actions: self.actions.clone().select(0, idx.clone()),
            reward: self.reward.clone().select(0, idx.clone()),
            next_obs: self.next_obs.clone().select(0, idx.clone()),
            terminated: self.terminated.clone().select(0, idx),
        }
    }
}
