//! Replay buffer as preallocated device tensors: one ring write per lockstep step for all
//! environments of all seeds, uniform sample indices drawn per seed (see [`crate::rng`]).
//!
//! Memory: `4 (2 N D + 2 N + 1)` bytes per transition (f32 observations, next observations,
//! actions, rewards and the terminated flag); 676 bytes for the paper scenario (N = 3, D = 27),
//! so the paper's capacity of 1,000,000 takes 676 MB per seed.

use burn::tensor::{Device, Int, Tensor};

use crate::env::StepOutput;
use crate::rng::SeedStreams;

/// A batch of transitions, per UAV along the second axis; in a training of S seeds the rows are
/// seed-major (seed s holds rows `s B .. (s + 1) B`).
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
    /// `[B, L]` layout rows of the episodes the rows belong to (metres), where the critics build
    /// their state from them (see [`crate::algo::critic_state`]); `None` otherwise.
    pub layout: Option<Tensor<2>>,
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
            layout: None,
        }
    }

    /// This batch with the episodes' layout rows `layout` `[B, L]` (when given).
    pub fn with_layout(self, layout: Option<Tensor<2>>) -> Self {
        Self { layout, ..self }
    }
}

/// Ring buffers of transitions on one device, one slice per seed of a batched training: seed s
/// stores only its own environments' transitions and samples only from them, with its own
/// index stream, so that its batches equal those of a run of s alone.
#[derive(Debug)]
pub struct ReplayBuffer {
    /// `[S, capacity, N D]`.
    obs: Tensor<3>,
    /// `[S, capacity, N]`.
    actions: Tensor<3>,
    /// `[S, capacity, N]`.
    reward: Tensor<3>,
    /// `[S, capacity, N D]`.
    next_obs: Tensor<3>,
    /// `[S, capacity, 1]`.
    terminated: Tensor<3>,
    /// `[S, capacity, L]`, kept where the learner's critics need the layout rows.
    layout: Option<Tensor<3>>,
    streams: SeedStreams,
    n: usize,
    d: usize,
    capacity: usize,
    head: usize,
    len: usize,
}

/// Bytes one transition takes for `n` UAVs with `d` observation values each.
pub fn bytes_per_transition(n: usize, d: usize) -> usize {
    4 * (2 * n * d + 2 * n + 1)
}

/// Bytes a buffer of `capacity` transitions for each of `seeds` seeds takes (see
/// [`bytes_per_transition`]), with `layout_len` more values per transition where it keeps the
/// layout rows.
pub fn bytes_needed(capacity: usize, seeds: usize, n: usize, d: usize, layout_len: Option<usize>) -> u64 {
    let per = bytes_per_transition(n, d) + 4 * layout_len.unwrap_or(0);
    (per as u64).saturating_mul(capacity as u64).saturating_mul(seeds as u64)
}

/// Moves a tensor out of a field so the write below can reuse its memory.
fn take(t: &mut Tensor<3>) -> Tensor<3> {
    let placeholder = Tensor::zeros([1; 3], &t.device());
    std::mem::replace(t, placeholder)
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions per seed of `streams` (which also draws the
    /// sample indices) for `n` UAVs with `d` observation values each.
    pub fn new(capacity: usize, n: usize, d: usize, streams: SeedStreams, device: &Device) -> Self {
        let s = streams.len();
        Self {
            obs: Tensor::zeros([s, capacity, n * d], device),
            actions: Tensor::zeros([s, capacity, n], device),
            reward: Tensor::zeros([s, capacity, n], device),
            next_obs: Tensor::zeros([s, capacity, n * d], device),
            terminated: Tensor::zeros([s, capacity, 1], device),
            layout: None,
            streams,
            n,
            d,
            capacity,
            head: 0,
            len: 0,
        }
    }

    /// This (empty) buffer also keeping each transition's layout row of `len` values (for
    /// critics that build their state from it).
    pub fn keeping_layouts(self, len: usize) -> Self {
        let (s, device) = (self.streams.len(), self.obs.device());
        Self { layout: Some(Tensor::zeros([s, self.capacity, len], &device)), ..self }
    }

    /// Transitions stored per seed.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Stores one lockstep step of S E transitions, seed-major (overwriting the oldest when
    /// full).
    ///
    /// # Panics
    /// If the buffer keeps layout rows and `step` has none.
    pub fn push(&mut self, step: &Batch) {
        let (s, n, d) = (self.streams.len(), self.n, self.d);
        let e = step.obs.dims()[0] / s;
        let per_seed = |t: Tensor<3>, k: usize| t.reshape([s, e, k]);
        let obs = per_seed(step.obs.clone(), n * d);
        let next_obs = per_seed(step.next_obs.clone(), n * d);
        let actions = per_seed(step.actions.clone().unsqueeze_dim(2), n);
        let reward = per_seed(step.reward.clone().unsqueeze_dim(2), n);
        let terminated = per_seed(step.terminated.clone().unsqueeze_dim::<2>(1).unsqueeze_dim(2), 1);
        let layout = self.layout.as_ref().map(|l| {
            let rows = step.layout.clone().expect("a buffer that keeps layout rows is given them");
            per_seed(rows.unsqueeze_dim(2), l.dims()[2])
        });
        let e_kept = e.min(self.capacity);
        // Only the newest `capacity` rows survive a step larger than the buffer.
        let skip = e - e_kept;
        let first = e_kept.min(self.capacity - self.head);
        for (rows, at) in [(skip..skip + first, self.head), (skip + first..e, 0)] {
            if rows.is_empty() {
                continue;
            }
            let dst = at..at + rows.len();
            let fields = [
                (&mut self.obs, &obs),
                (&mut self.next_obs, &next_obs),
                (&mut self.actions, &actions),
                (&mut self.reward, &reward),
                (&mut self.terminated, &terminated),
            ];
            let kept_layout = self.layout.as_mut().zip(layout.as_ref());
            for (field, src) in fields.into_iter().chain(kept_layout) {
                let k = src.dims()[2];
                *field =
                    take(field).slice_assign([0..s, dst.clone(), 0..k], src.clone().slice([0..s, rows.clone(), 0..k]));
            }
        }
        self.head = (self.head + e_kept) % self.capacity;
        self.len = (self.len + e_kept).min(self.capacity);
    }

    /// `batch` transitions per seed drawn uniformly (with replacement) from that seed's slice:
    /// `S batch` rows, seed-major.
    ///
    /// # Panics
    /// If the buffer is empty.
    pub fn sample(&self, batch: usize) -> Batch {
        assert!(self.len > 0, "sampling an empty replay buffer");
        let (s, n, d, cap) = (self.streams.len(), self.n, self.d, self.capacity);
        let device = self.obs.device();
        let idx = self.streams.below([s, batch], self.len as u32, &device);
        let base = Tensor::<1, Int>::arange(0..s as i64, &device).reshape([s, 1]) * cap as i64;
        let flat = (idx + base).reshape([s * batch]);
        let pick = |t: &Tensor<3>| {
            let k = t.dims()[2];
            t.clone().reshape([s * cap, k]).select(0, flat.clone())
        };
        Batch {
            obs: pick(&self.obs).reshape([s * batch, n, d]),
            actions: pick(&self.actions),
            reward: pick(&self.reward),
            next_obs: pick(&self.next_obs).reshape([s * batch, n, d]),
            terminated: pick(&self.terminated).reshape([s * batch]),
            layout: self.layout.as_ref().map(|l| pick(l)),
        }
    }
}
