//! Replay buffer as preallocated device tensors: one ring write per lockstep step for all
//! environments of all seeds, uniform sample indices drawn per seed (see [`crate::rng`]).
//!
//! Memory: `4 (2 N D + 2 N + 1)` bytes per transition (f32 observations, next observations,
//! actions, rewards and the terminated flag); 676 bytes for the paper scenario (N = 3, D = 27),
//! so the paper's capacity of 1,000,000 takes 676 MB per seed.

use anyhow::Result;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};

use crate::env::StepOutput;
use crate::rng::SeedStreams;

/// What the learners see where an episode reaches the step limit (`train.step_limit`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StepLimit {
    /// A truncation: the value past the limit is bootstrapped from the last observation (the
    /// observation holds step / T, so the value can tell how many steps are left).
    #[default]
    Bootstrap,
    /// A terminal, as EPyMARL stores it on Gymnasium environments (its `gymma` wrapper):
    /// nothing is bootstrapped past the limit.
    Terminal,
}

impl StepLimit {
    /// The terminal flags `[E]` that a transition of `out` stores: 1 where the episode
    /// terminated, and with [`StepLimit::Terminal`] also where it reached the limit.
    pub fn terminal_flags(self, out: &StepOutput) -> Tensor<1> {
        match self {
            StepLimit::Bootstrap => out.terminated.clone(),
            StepLimit::Terminal => out.done.clone(),
        }
    }
}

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
    /// `[B, N]` an expert's actions for the same observations (the oracle's, as floats, while
    /// the actors imitate it: `train.imitation_episodes`); `None` otherwise.
    pub expert: Option<Tensor<2>>,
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
            expert: None,
        }
    }

    /// This batch with the terminal flags that `limit` gives for `out`'s episode ends.
    pub fn with_step_limit(self, limit: StepLimit, out: &StepOutput) -> Self {
        Self { terminated: limit.terminal_flags(out), ..self }
    }

    /// This batch with the episodes' layout rows `layout` `[B, L]` (when given).
    pub fn with_layout(self, layout: Option<Tensor<2>>) -> Self {
        Self { layout, ..self }
    }

    /// This batch with an expert's actions `expert` `[B, N]` for its observations (when given).
    pub fn with_expert(self, expert: Option<Tensor<2, Int>>) -> Self {
        Self { expert: expert.map(|a| a.float()), ..self }
    }
}

/// One field of the ring, `[S, capacity, K]` as one logical tensor, held as segments along the
/// capacity axis of `rows` transitions each (the last may hold fewer), so that no device tensor
/// exceeds what the device allows in one buffer (see [`crate::memory::max_tensor_bytes`]).
#[derive(Debug)]
struct Field {
    /// `[S, rows, K]` each, in ring order.
    segments: Vec<Tensor<3>>,
}

impl Field {
    /// Zeros for `capacity` transitions of `k` values per seed of `s`, in segments of `rows`.
    fn zeros(s: usize, capacity: usize, k: usize, rows: usize, device: &Device) -> Self {
        let segments =
            (0..capacity).step_by(rows).map(|at| Tensor::zeros([s, rows.min(capacity - at), k], device)).collect();
        Self { segments }
    }

    /// Writes `src` `[S, len, K]` at ring rows `at .. at + len` (within the capacity), across
    /// segment boundaries where it spans them.
    fn write(&mut self, at: usize, src: &Tensor<3>, rows: usize) {
        let [s, len, k] = src.dims();
        let mut done = 0;
        while done < len {
            let (seg, offset) = ((at + done) / rows, (at + done) % rows);
            let piece = (len - done).min(self.segments[seg].dims()[1] - offset);
            let part = src.clone().slice([0..s, done..done + piece, 0..k]);
            let t = take(&mut self.segments[seg]);
            self.segments[seg] = t.slice_assign([0..s, offset..offset + piece, 0..k], part);
            done += piece;
        }
    }

    /// The sampled rows of every seed, `[S B, K]` seed-major, as located by `picks` (one entry
    /// per segment, see [`ReplayBuffer::picks`]).
    fn gather(&self, picks: &[Pick]) -> Tensor<2> {
        let mut out: Option<Tensor<2>> = None;
        for (t, pick) in self.segments.iter().zip(picks) {
            let [s, r, k] = t.dims();
            let picked = t.clone().reshape([s * r, k]).select(0, pick.rows.clone());
            out = Some(match (out, &pick.holds) {
                (Some(o), Some(holds)) => o.mask_where(holds.clone().expand([pick.rows.dims()[0], k]), picked),
                _ => picked,
            });
        }
        out.expect("a ring has at least one segment")
    }
}

/// Where a batch's samples sit in one segment of every field (the fields share their
/// segmentation): each sample's row in the segment's `[S r, K]` view, and which samples the
/// segment holds (`None` for the first, whose picks the others overwrite).
struct Pick {
    /// `[S B]` rows (clamped into the segment for the samples it does not hold).
    rows: Tensor<1, Int>,
    /// `[S B, 1]` whether the segment holds each sample.
    holds: Option<Tensor<2, Bool>>,
}

/// Ring buffers of transitions on one device, one slice per seed of a batched training: seed s
/// stores only its own environments' transitions and samples only from them, with its own
/// index stream, so that its batches equal those of a run of s alone. Each field is split into
/// segments that the device can hold (one segment on the CPU backends), with the same samples
/// either way.
#[derive(Debug)]
pub struct ReplayBuffer {
    /// `[S, capacity, N D]`.
    obs: Field,
    /// `[S, capacity, N]`.
    actions: Field,
    /// `[S, capacity, N]`.
    reward: Field,
    /// `[S, capacity, N D]`.
    next_obs: Field,
    /// `[S, capacity, 1]`.
    terminated: Field,
    /// `[S, capacity, L]`, kept where the learner's critics need the layout rows.
    layout: Option<Field>,
    /// `[S, capacity, N]`, kept while the actors imitate an expert.
    expert: Option<Field>,
    streams: SeedStreams,
    device: Device,
    n: usize,
    d: usize,
    capacity: usize,
    /// Transitions per segment.
    rows: usize,
    /// The most bytes one segment may take.
    max_bytes: u64,
    head: usize,
    len: usize,
}

/// A replay buffer's stored transitions on the host ([`ReplayBuffer::to_host`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Contents {
    /// Where the next transition goes.
    pub head: usize,
    /// Transitions stored per seed.
    pub len: usize,
    /// Each kept field's `[S, len, K]` values, by name.
    pub fields: Vec<(String, Vec<f32>)>,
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

/// Moves a tensor out of a slot so the write below can reuse its memory.
fn take(t: &mut Tensor<3>) -> Tensor<3> {
    let placeholder = Tensor::zeros([1; 3], &t.device());
    std::mem::replace(t, placeholder)
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions per seed of `streams` (which also draws the
    /// sample indices) for `n` UAVs with `d` observation values each, in segments that
    /// `device` can hold.
    pub fn new(capacity: usize, n: usize, d: usize, streams: SeedStreams, device: &Device) -> Self {
        Self::alloc(capacity, n, d, None, false, streams, device, crate::memory::max_tensor_bytes(device))
    }

    /// The fields for `layout` layout values per transition (none when `None`) and, when
    /// `expert`, an expert's actions, in segments of at most `max_bytes` (at least one
    /// transition each).
    #[allow(clippy::too_many_arguments)]
    fn alloc(
        capacity: usize,
        n: usize,
        d: usize,
        layout: Option<usize>,
        expert: bool,
        streams: SeedStreams,
        device: &Device,
        max_bytes: u64,
    ) -> Self {
        let s = streams.len();
        let widest = (n * d).max(layout.unwrap_or(0)).max(n);
        let per_row = 4 * (s * widest) as u64;
        let rows = usize::try_from(max_bytes / per_row).unwrap_or(usize::MAX).clamp(1, capacity.max(1));
        let field = |k: usize| Field::zeros(s, capacity, k, rows, device);
        Self {
            obs: field(n * d),
            actions: field(n),
            reward: field(n),
            next_obs: field(n * d),
            terminated: field(1),
            layout: layout.map(field),
            expert: expert.then(|| field(n)),
            streams,
            device: device.clone(),
            n,
            d,
            capacity,
            rows,
            max_bytes,
            head: 0,
            len: 0,
        }
    }

    /// This (empty) buffer also keeping each transition's layout row of `len` values (for
    /// critics that build their state from it).
    pub fn keeping_layouts(self, len: usize) -> Self {
        let (max_bytes, expert) = (self.max_bytes, self.expert.is_some());
        self.reallocated(Some(len), expert, max_bytes)
    }

    /// This (empty) buffer also keeping an expert's actions for each transition (while the
    /// actors imitate it).
    pub fn keeping_expert(self) -> Self {
        let (max_bytes, layout) = (self.max_bytes, self.layout_len());
        self.reallocated(layout, true, max_bytes)
    }

    /// Whether the buffer keeps an expert's actions ([`ReplayBuffer::keeping_expert`]).
    pub fn keeps_expert(&self) -> bool {
        self.expert.is_some()
    }

    /// Layout values kept per transition, if any.
    fn layout_len(&self) -> Option<usize> {
        self.layout.as_ref().map(|l| l.segments[0].dims()[2])
    }

    /// This (empty) buffer with no segment larger than `max_bytes` (the device's limit is the
    /// default; a smaller one splits the ring further).
    pub fn with_segment_limit(self, max_bytes: u64) -> Self {
        let (layout, expert) = (self.layout_len(), self.expert.is_some());
        self.reallocated(layout, expert, max_bytes)
    }

    /// This (empty) buffer allocated anew for `layout` layout values per transition in
    /// segments of at most `max_bytes`, its present fields freed first (so that the ring is
    /// never held twice).
    fn reallocated(self, layout: Option<usize>, expert: bool, max_bytes: u64) -> Self {
        let (capacity, n, d, streams, device) =
            (self.capacity, self.n, self.d, self.streams.clone(), self.device.clone());
        drop(self);
        Self::alloc(capacity, n, d, layout, expert, streams, &device, max_bytes)
    }

    /// The per-seed streams that draw the sample indices.
    pub fn streams(&self) -> &SeedStreams {
        &self.streams
    }

    /// Segments each field is split into.
    pub fn segments(&self) -> usize {
        self.obs.segments.len()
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
    /// If the buffer keeps layout rows or expert actions and `step` has none.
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
            per_seed(rows.unsqueeze_dim(2), l.segments[0].dims()[2])
        });
        let expert = self.expert.as_ref().map(|_| {
            let labels = step.expert.clone().expect("a buffer that keeps expert actions is given them");
            per_seed(labels.unsqueeze_dim(2), n)
        });
        let e_kept = e.min(self.capacity);
        // Only the newest `capacity` rows survive a step larger than the buffer.
        let skip = e - e_kept;
        let first = e_kept.min(self.capacity - self.head);
        for (rows, at) in [(skip..skip + first, self.head), (skip + first..e, 0)] {
            if rows.is_empty() {
                continue;
            }
            let fields = [
                (&mut self.obs, &obs),
                (&mut self.next_obs, &next_obs),
                (&mut self.actions, &actions),
                (&mut self.reward, &reward),
                (&mut self.terminated, &terminated),
            ];
            let kept_layout = self.layout.as_mut().zip(layout.as_ref());
            let kept_expert = self.expert.as_mut().zip(expert.as_ref());
            for (field, src) in fields.into_iter().chain(kept_layout).chain(kept_expert) {
                let k = src.dims()[2];
                field.write(at, &src.clone().slice([0..s, rows.clone(), 0..k]), self.rows);
            }
        }
        self.head = (self.head + e_kept) % self.capacity;
        self.len = (self.len + e_kept).min(self.capacity);
    }

    /// The fields by name, those this buffer keeps, in a fixed order.
    fn named_fields(&mut self) -> Vec<(&'static str, &mut Field)> {
        let mut fields = vec![
            ("obs", &mut self.obs),
            ("actions", &mut self.actions),
            ("reward", &mut self.reward),
            ("next_obs", &mut self.next_obs),
            ("terminated", &mut self.terminated),
        ];
        fields.extend(self.layout.as_mut().map(|f| ("layout", f)));
        fields.extend(self.expert.as_mut().map(|f| ("expert", f)));
        fields
    }

    /// The stored transitions as host values, for an exact checkpoint: the ring's head and
    /// length, and each kept field's first `len` rows per seed (`[S, len, K]`, seed-major; the
    /// ring fills from row 0, so these are all it holds).
    pub fn to_host(&mut self) -> Result<Contents> {
        let (s, len, rows) = (self.streams.len(), self.len, self.rows);
        let mut fields = Vec::new();
        for (name, field) in self.named_fields() {
            let k = field.segments[0].dims()[2];
            let mut host = vec![0f32; s * len * k];
            for (j, seg) in field.segments.iter().enumerate() {
                let (a, r) = (j * rows, seg.dims()[1]);
                let kept = len.saturating_sub(a).min(r);
                if kept == 0 {
                    break;
                }
                let values = seg.clone().slice([0..s, 0..kept, 0..k]).try_into_vec_as::<f32>()?;
                for (seed, block) in values.chunks(kept * k).enumerate() {
                    let at = (seed * len + a) * k;
                    host[at..at + kept * k].copy_from_slice(block);
                }
            }
            fields.push((name.to_string(), host));
        }
        Ok(Contents { head: self.head, len, fields })
    }

    /// Puts a ring of `len` transitions with its next write at `head` (from
    /// [`ReplayBuffer::to_host`] of a buffer of the same shape) into this empty buffer: `take`
    /// gives each field this buffer keeps, by name, as its `[S, len, K]` values of the length
    /// asked for (an error where it has none of that length).
    pub fn load_host(
        &mut self,
        head: usize,
        len: usize,
        mut take: impl FnMut(&str, usize) -> Result<Vec<f32>>,
    ) -> Result<()> {
        let (s, rows, capacity) = (self.streams.len(), self.rows, self.capacity);
        anyhow::ensure!(
            len <= capacity && head < capacity.max(1),
            "exact checkpoint: a ring of {len} transitions at {head} does not fit {capacity}"
        );
        let device = self.device.clone();
        for (name, field) in self.named_fields() {
            let k = field.segments[0].dims()[2];
            let values = take(name, s * len * k)?;
            if len > 0 {
                field.write(0, &Tensor::from_data(TensorData::new(values, [s, len, k]), &device), rows);
            }
        }
        (self.head, self.len) = (head, len);
        Ok(())
    }

    /// Where the ring positions `idx` `[S, B]` (per seed) sit in each segment, computed once
    /// for all fields.
    fn picks(&self, idx: Tensor<2, Int>) -> Vec<Pick> {
        let [s, b] = idx.dims();
        let base = Tensor::<1, Int>::arange(0..s as i64, &self.device).reshape([s, 1]);
        let lengths: Vec<usize> = self.obs.segments.iter().map(|t| t.dims()[1]).collect();
        if lengths.len() == 1 {
            return vec![Pick { rows: (idx + base * self.capacity as i64).reshape([s * b]), holds: None }];
        }
        let segment = idx.clone().div_scalar(self.rows as i64).reshape([s * b, 1]);
        let local = idx.remainder_scalar(self.rows as i64);
        lengths
            .iter()
            .enumerate()
            .map(|(j, &r)| Pick {
                rows: (local.clone().clamp_max(r as i64 - 1) + base.clone() * r as i64).reshape([s * b]),
                holds: (j > 0).then(|| segment.clone().equal_elem(j as i64)),
            })
            .collect()
    }

    /// `batch` transitions per seed drawn uniformly (with replacement) from that seed's slice:
    /// `S batch` rows, seed-major.
    ///
    /// # Panics
    /// If the buffer is empty.
    pub fn sample(&self, batch: usize) -> Batch {
        assert!(self.len > 0, "sampling an empty replay buffer");
        let (s, n, d) = (self.streams.len(), self.n, self.d);
        let picks = self.picks(self.streams.below([s, batch], self.len as u32, &self.device));
        let pick = |f: &Field| f.gather(&picks);
        Batch {
            obs: pick(&self.obs).reshape([s * batch, n, d]),
            actions: pick(&self.actions),
            reward: pick(&self.reward),
            next_obs: pick(&self.next_obs).reshape([s * batch, n, d]),
            terminated: pick(&self.terminated).reshape([s * batch]),
            layout: self.layout.as_ref().map(pick),
            expert: self.expert.as_ref().map(|f| pick(f)),
        }
    }
}
