//! Random streams of training, one per seed, drawn on the host and uploaded as one tensor per
//! draw for all seeds.
//!
//! burn's device generator is one per process, so S seeds trained as one batch could not each
//! see the numbers they would see alone. Here every draw is a pure function of `(seed, purpose,
//! epoch, draw number, position)`: seed s's block of a batched draw holds exactly the values a
//! solo run of seed s draws at the same point, on every backend. The device generator only
//! initializes networks (seeded per seed, see [`crate::checkpoint::new_learner`]).

use std::cell::Cell;

use burn::tensor::{Device, Int, Tensor, TensorData};

/// What a stream is for; mixed into its key so that streams never overlap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Purpose {
    /// Action sampling and update noise of a learner.
    Learner = 1,
    /// Replay-buffer sample indices.
    Replay = 2,
    /// Uniformly random warm-up actions.
    Warmup = 3,
}

/// Per-seed counter-based random streams.
#[derive(Debug, Clone)]
pub struct SeedStreams {
    seeds: Vec<u64>,
    purpose: Purpose,
    epochs: Vec<Cell<u64>>,
    draws: Cell<u64>,
}

impl SeedStreams {
    /// Streams for `purpose`, one per seed, at epoch 0.
    pub fn new(seeds: &[u64], purpose: Purpose) -> Self {
        Self {
            seeds: seeds.to_vec(),
            purpose,
            epochs: seeds.iter().map(|_| Cell::new(0)).collect(),
            draws: Cell::new(0),
        }
    }

    /// The seeds, in batch order.
    pub fn seeds(&self) -> &[u64] {
        &self.seeds
    }

    /// Number of seeds S.
    pub fn len(&self) -> usize {
        self.seeds.len()
    }

    /// Whether there are no seeds (never, for a training).
    pub fn is_empty(&self) -> bool {
        self.seeds.is_empty()
    }

    /// Restarts every stream at a new epoch, one per seed (a resumed training passes the
    /// episodes each seed starts at, so that it does not replay the numbers of its first part).
    ///
    /// # Panics
    /// If `epochs` does not hold one value per seed.
    pub fn restart(&self, epochs: &[u64]) {
        assert_eq!(epochs.len(), self.len(), "one epoch per seed");
        self.epochs.iter().zip(epochs).for_each(|(c, &e)| c.set(e));
        self.draws.set(0);
    }

    /// Where the streams stand: each seed's epoch and the draws since the last restart (what
    /// an exact checkpoint keeps, see [`SeedStreams::seek`]).
    pub fn position(&self) -> (Vec<u64>, u64) {
        (self.epochs.iter().map(Cell::get).collect(), self.draws.get())
    }

    /// Puts the streams where [`SeedStreams::position`] found them, so that they go on with the
    /// numbers they would have drawn next.
    ///
    /// # Panics
    /// If `epochs` does not hold one value per seed.
    pub fn seek(&self, epochs: &[u64], draws: u64) {
        self.restart(epochs);
        self.draws.set(draws);
    }

    /// One host generator per seed for the next draw.
    fn next_draw(&self) -> impl Iterator<Item = SplitMix64> + '_ {
        let k = self.draws.get();
        self.draws.set(k + 1);
        let purpose = self.purpose as u64;
        self.seeds.iter().zip(&self.epochs).map(move |(&s, e)| SplitMix64::keyed(&[s, purpose, e.get(), k]))
    }

    /// `S * per_seed` uniform values in [0, 1), seed-major (seed s holds `s * per_seed ..`).
    pub fn uniform_vec(&self, per_seed: usize) -> Vec<f32> {
        self.next_draw().flat_map(|mut r| (0..per_seed).map(move |_| r.uniform())).collect()
    }

    /// Uniform values in [0, 1) of `shape`, whose leading axis (or axes) holds S blocks of equal
    /// size, seed-major.
    ///
    /// # Panics
    /// If the element count is not a multiple of S.
    pub fn uniform<const D: usize>(&self, shape: [usize; D], device: &Device) -> Tensor<D> {
        let total: usize = shape.iter().product();
        assert_eq!(total % self.len(), 0, "a draw of {total} values does not split over {} seeds", self.len());
        Tensor::from_data(TensorData::new(self.uniform_vec(total / self.len()), shape), device)
    }

    /// Integers in `[0, n)` of `shape`, seed-major blocks as in [`SeedStreams::uniform`].
    pub fn below<const D: usize>(&self, shape: [usize; D], n: u32, device: &Device) -> Tensor<D, Int> {
        let total: usize = shape.iter().product();
        assert_eq!(total % self.len(), 0, "a draw of {total} values does not split over {} seeds", self.len());
        let per_seed = total / self.len();
        let values: Vec<i64> =
            self.next_draw().flat_map(|mut r| (0..per_seed).map(move |_| i64::from(r.below(n)))).collect();
        Tensor::from_data(TensorData::new(values, shape), device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_draws_the_same_values_alone_and_in_a_batch() {
        let alone = SeedStreams::new(&[7], Purpose::Learner);
        let batch = SeedStreams::new(&[3, 7, 9], Purpose::Learner);
        for _ in 0..3 {
            let a = alone.uniform_vec(5);
            let b = batch.uniform_vec(5);
            assert_eq!(a, b[5..10]);
            assert_ne!(b[0..5], b[5..10]);
        }
        alone.restart(&[100]);
        batch.restart(&[5, 100, 6]);
        assert_eq!(alone.uniform_vec(4), batch.uniform_vec(4)[4..8]);
        let (epochs, draws) = batch.position();
        let next = batch.uniform_vec(3);
        let again = SeedStreams::new(&[3, 7, 9], Purpose::Learner);
        again.seek(&epochs, draws);
        assert_eq!(again.uniform_vec(3), next);
        let other = SeedStreams::new(&[7], Purpose::Replay);
        other.restart(&[100]);
        assert_ne!(other.uniform_vec(4), SeedStreams::new(&[7], Purpose::Learner).uniform_vec(4));
    }
}

/// A SplitMix64 stream: small, fast and good enough for placing a few points.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A stream from a 64-bit state.
    pub fn new(state: u64) -> Self {
        Self(state)
    }

    /// A stream keyed by several words (seed, env, episode ...), each mixed in turn.
    pub fn keyed(words: &[u64]) -> Self {
        let mut s = Self(0x243F_6A88_85A3_08D3);
        for &w in words {
            s.0 ^= w;
            s.0 = s.next_u64();
        }
        s
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform float in [0, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// A uniform float in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.uniform()
    }

    /// A uniform integer in [0, n).
    pub fn below(&mut self, n: u32) -> u32 {
        ((self.next_u64() >> 32) * n as u64 >> 32) as u32
    }
}
