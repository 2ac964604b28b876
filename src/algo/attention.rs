//! An entity-attention actor (`masac.actor = "attention"`): one network for every UAV and
//! every team size. Each UAV's observation is read as entity sets (itself; the tasks; the other
//! UAVs; the obstacles), each entity embedded by its set's layer, and the UAV's own embedding
//! attends over each set with one dot-product attention head; masked out are closed tasks and
//! the UAVs and obstacles it does not sense. The weights do not depend on N, M or K, and a
//! permutation of the other UAVs or of the tasks permutes nothing in the output.
//!
//! The observation's order is [`crate::env`]'s: own position (2), velocity (2), working and
//! crashed flags, per task offset (2) and open flag, per other UAV offset (2) and sensed flag,
//! per obstacle offset (2), keep-out radius and sensed flag, the distance to the base station
//! and the step. The own part (8 values) is the first 6 and the last 2.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor};

use crate::env::NUM_ACTIONS;

/// Values of a UAV's own part of the observation.
const SELF_DIM: usize = 8;
/// Values per task, per other UAV and per obstacle in the observation.
const TASK_DIM: usize = 3;
const UAV_DIM: usize = 3;
const OBSTACLE_DIM: usize = 4;
/// Scores of masked entities (their weight underflows to zero).
const MASKED: f32 = -1.0e9;

/// Where the entity sets lie in one UAV's observation of a scenario (N UAVs, M tasks, K
/// obstacles): the network itself has no such sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObsLayout {
    /// UAVs N.
    pub n: usize,
    /// Tasks M.
    pub m: usize,
    /// Obstacles K.
    pub k: usize,
}

impl ObsLayout {
    /// Observation values per UAV: `8 + 3 M + 3 (N - 1) + 4 K`.
    pub fn dim(&self) -> usize {
        SELF_DIM + TASK_DIM * self.m + UAV_DIM * (self.n - 1) + OBSTACLE_DIM * self.k
    }
}

/// One entity set's embedding layer.
#[derive(Module, Debug)]
struct SetEmbedding {
    embed: Linear,
}

/// The entity-attention actor: embeddings per entity kind, one attention head (query from the
/// UAV itself, keys and values shared by the sets), and a two-layer head over the UAV's own
/// embedding and the three attended summaries, giving the 5 action logits.
#[derive(Module, Debug)]
pub struct AttentionActor {
    own: Linear,
    tasks: SetEmbedding,
    uavs: SetEmbedding,
    obstacles: SetEmbedding,
    query: Linear,
    key: Linear,
    value: Linear,
    hidden: Linear,
    out: Linear,
}

/// `layer` applied to every entity of `x` `[R, count, in]` as one `[R count, in]` matmul: a
/// `Linear` on a 3-D input broadcasts its weight over R, and its weight gradient then is R
/// separate outer products `[R, in, out]` summed afterwards (84 MB at R = 1,280 and width 128).
fn per_entity(layer: &Linear, x: Tensor<3>) -> Tensor<3> {
    let [r, count, d] = x.dims();
    let y = layer.forward(x.reshape([r * count, d]));
    let out = y.dims()[1];
    y.reshape([r, count, out])
}

impl AttentionActor {
    /// A fresh network of width `width` on `device` (burn's default initialization).
    pub fn new(width: usize, device: &Device) -> Self {
        let linear = |i: usize, o: usize| LinearConfig::new(i, o).init(device);
        let set = |i: usize| SetEmbedding { embed: linear(i, width) };
        Self {
            own: linear(SELF_DIM, width),
            tasks: set(TASK_DIM),
            uavs: set(UAV_DIM),
            obstacles: set(OBSTACLE_DIM),
            query: linear(width, width),
            key: linear(width, width),
            value: linear(width, width),
            hidden: linear(4 * width, width),
            out: linear(width, NUM_ACTIONS),
        }
    }

    /// Action logits `[R, 5]` for observations `[R, D]` of the scenario `layout`.
    pub fn logits(&self, obs: Tensor<2>, layout: ObsLayout) -> Tensor<2> {
        let [r, d] = obs.dims();
        assert_eq!(d, layout.dim(), "observations of {d} values for a layout of {}", layout.dim());
        let own_part = Tensor::cat(vec![obs.clone().narrow(1, 0, 6), obs.clone().narrow(1, d - 2, 2)], 1);
        let me = relu(self.own.forward(own_part)); // [R, W]
        let width = me.dims()[1];
        let q = self.query.forward(me.clone()).reshape([r, 1, width]);
        let mut at = 6;
        // The dot products and the weighted sums are element-wise products and sums: as
        // batched matmuls they would be R tiny [1, W] x [W, count] products, forward and back.
        let mut set = |embedding: &SetEmbedding, count: usize, dim: usize| {
            let start = at;
            at += count * dim;
            if count == 0 {
                return me.zeros_like();
            }
            let feats = obs.clone().narrow(1, start, count * dim).reshape([r, count, dim]);
            // The last value of each entity is its flag: open (tasks) or sensed.
            let mask = feats.clone().narrow(2, dim - 1, 1); // [R, count, 1]
            let e = relu(per_entity(&embedding.embed, feats)); // [R, count, W]
            let keys = per_entity(&self.key, e.clone());
            let scores = (q.clone() * keys).sum_dim(2) / (width as f32).sqrt(); // [R, count, 1]
            let scores = scores.mask_fill(mask.clone().equal_elem(0.0), MASKED);
            // No entity in the set: the summary is zero.
            let weights = softmax(scores, 1) * mask;
            (weights * per_entity(&self.value, e)).sum_dim(1).reshape([r, width])
        };
        let tasks = set(&self.tasks, layout.m, TASK_DIM);
        let uavs = set(&self.uavs, layout.n - 1, UAV_DIM);
        let obstacles = set(&self.obstacles, layout.k, OBSTACLE_DIM);
        let h = relu(self.hidden.forward(Tensor::cat(vec![me, tasks, uavs, obstacles], 1)));
        self.out.forward(h)
    }

    /// Logits `[N, B, 5]` for the groups' observations `[N, B, D]` (the layout of the stacked
    /// networks: one group per UAV, all through the one network).
    pub fn forward(&self, x: Tensor<3>, layout: ObsLayout) -> Tensor<3> {
        let [g, b, d] = x.dims();
        self.logits(x.reshape([g * b, d]), layout).reshape([g, b, NUM_ACTIONS])
    }

    /// `tau * online + (1 - tau) * self` for every parameter (paper eqs. 16-17).
    pub fn soft_update(self, online: &Self, tau: f32) -> Self {
        let mix = |t: Linear, o: &Linear| {
            let lerp2 = |a: Tensor<2>, b: Tensor<2>| a * (1.0 - tau) + b * tau;
            let lerp1 = |a: Tensor<1>, b: Tensor<1>| a * (1.0 - tau) + b * tau;
            let (w, b) = (o.weight.val(), o.bias.as_ref().map(|b| b.val()));
            Linear { weight: t.weight.map(|x| lerp2(x, w)), bias: t.bias.zip(b).map(|(x, b)| x.map(|x| lerp1(x, b))) }
        };
        let set = |t: SetEmbedding, o: &SetEmbedding| SetEmbedding { embed: mix(t.embed, &o.embed) };
        Self {
            own: mix(self.own, &online.own),
            tasks: set(self.tasks, &online.tasks),
            uavs: set(self.uavs, &online.uavs),
            obstacles: set(self.obstacles, &online.obstacles),
            query: mix(self.query, &online.query),
            key: mix(self.key, &online.key),
            value: mix(self.value, &online.value),
            hidden: mix(self.hidden, &online.hidden),
            out: mix(self.out, &online.out),
        }
    }
}
