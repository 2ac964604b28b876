//! Where a value lives in the stacked layouts of a batched update: S seeds trained as one
//! batch, N UAVs per seed, twin critics, and B replay rows per seed.
//!
//! # Layout
//! - **Per-UAV groups** `[S N, B, ..]` (actors, policies, targets): group `s N + i`, seed-major.
//! - **Critic groups** `[S 2N, B, ..]` (twin critics): group `s 2N + k N + i` for twin `k` of
//!   UAV `i`; the twins of a seed are two consecutive runs of N groups.
//! - **Rows** `[S B, ..]` (a replay batch as sampled): row `s B + r`; per-UAV values of a row
//!   `[S B, N]` at `(s B + r) N + i`.
//! - **Group rows** `[G, B, ..]`: row `r` of group `g` at `g B + r` (G groups of either kind).
//!
//! [`crate::algo::nets::to_groups`] and [`crate::algo::nets::from_groups`] move tensors between
//! rows and per-UAV groups; the host passes (`cpu_masac.rs`) index slices with this type, and
//! the fused wgpu update (`wgpu_masac.rs`) takes it as its kernels' compile-time shape.

use std::ops::Range;

/// The shape of a stacked update: seeds, UAVs and rows per seed (see the module's layout).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Stacking {
    /// Seeds S.
    pub seeds: usize,
    /// UAVs N.
    pub n: usize,
    /// Rows per seed B.
    pub rows: usize,
}

impl Stacking {
    /// The stacking of `seeds` seeds of `n` UAVs, for group arithmetic alone (no rows).
    pub fn groups(seeds: usize, n: usize) -> Self {
        Self { seeds, n, rows: 0 }
    }

    /// Per-UAV groups S N.
    pub fn uav_groups(&self) -> usize {
        self.seeds * self.n
    }

    /// The per-UAV groups of seed `s`: `s N .. (s + 1) N`.
    pub fn seed_uavs(&self, s: usize) -> Range<usize> {
        s * self.n..(s + 1) * self.n
    }

    /// The critic groups of seed `s` (both twins): `s 2N .. (s + 1) 2N`.
    pub fn seed_critics(&self, s: usize) -> Range<usize> {
        2 * s * self.n..2 * (s + 1) * self.n
    }

    /// Seed and UAV `(s, i)` of per-UAV group `g`.
    pub fn uav_of(&self, g: usize) -> (usize, usize) {
        (g / self.n, g % self.n)
    }

    /// Seed and UAV `(s, i)` of critic group `c` (either twin).
    pub fn critic_of(&self, c: usize) -> (usize, usize) {
        (c / (2 * self.n), c % self.n)
    }

    /// Per-UAV group `s N + i`.
    pub fn uav_group(&self, s: usize, i: usize) -> usize {
        s * self.n + i
    }

    /// Critic group `s 2N + k N + i` of twin `k` of UAV `i`.
    pub fn critic_group(&self, s: usize, k: usize, i: usize) -> usize {
        (2 * s + k) * self.n + i
    }

    /// Row `s B + r` of the seed-major rows.
    pub fn row(&self, s: usize, r: usize) -> usize {
        s * self.rows + r
    }

    /// UAV `i`'s value in row `r` of seed `s` of `[S B, N]`: `(s B + r) N + i`.
    pub fn row_uav(&self, s: usize, r: usize, i: usize) -> usize {
        self.row(s, r) * self.n + i
    }

    /// Group and row `(g, r)` of position `x = g B + r` among group rows.
    pub fn group_row_of(&self, x: usize) -> (usize, usize) {
        (x / self.rows, x % self.rows)
    }

    /// Position `g B + r` of row `r` of group `g` among group rows.
    pub fn group_row(&self, g: usize, r: usize) -> usize {
        g * self.rows + r
    }
}

#[cfg(test)]
mod tests {
    use super::Stacking;

    /// Every index of a 2-seed, 3-UAV, 4-row stacking against the layout's formulas, and the
    /// inverses against the forward maps.
    #[test]
    fn the_maps_follow_the_layout_and_invert() {
        let st = Stacking { seeds: 2, n: 3, rows: 4 };
        assert_eq!(st.uav_groups(), 6);
        assert_eq!(st.seed_uavs(1), 3..6);
        assert_eq!(st.seed_critics(1), 6..12);
        assert_eq!(st.critic_group(1, 1, 2), 11);
        assert_eq!(st.critic_group(1, 0, 2), 8);
        assert_eq!(st.row_uav(1, 2, 1), 19); // (1 * 4 + 2) * 3 + 1
        for s in 0..2 {
            for i in 0..3 {
                assert_eq!(st.uav_of(st.uav_group(s, i)), (s, i));
                for k in 0..2 {
                    assert_eq!(st.critic_of(st.critic_group(s, k, i)), (s, i));
                    assert!(st.seed_critics(s).contains(&st.critic_group(s, k, i)));
                }
            }
        }
        for g in 0..12 {
            for r in 0..4 {
                assert_eq!(st.group_row_of(st.group_row(g, r)), (g, r));
            }
        }
    }
}
