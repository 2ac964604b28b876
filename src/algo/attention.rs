//! Entity-attention networks for MA-SAC (`masac.actor = "attention"`, `masac.critic =
//! "attention"`): one network for every UAV and every team size. Its input is entity sets (the
//! UAV itself; the tasks; the other UAVs; the obstacles), each entity embedded by its set's
//! layer, and the UAV's own embedding attends over each set with one dot-product attention
//! head; masked out are the entities whose last value (their flag) is 0. The weights do not
//! depend on N, M or K, and a permutation of the other UAVs or of the tasks permutes nothing in
//! the output.
//!
//! - The actor reads a UAV's observation: closed tasks and the UAVs and obstacles it does not
//!   sense are masked out.
//! - Each twin critic reads the centralized [`crate::algo::critic_state::StateView::entity_sets`]:
//!   every other UAV with its velocity and its action (crashed ones masked out), every task,
//!   every obstacle, sensed or not; it gives the 5 values of the UAV's own actions.
//! - PPO's state-value critic (`ppo.critic = "attention"`) gives one value: MAPPO's reads the
//!   same centralized sets without the actions ([`EntitySets::of_value_inputs`]), IPPO's the
//!   UAV's own observation, as the actor.
//! - With `ppo.task_relations` PPO's actor and value critic relate each task to the other UAVs
//!   of their own sets before embedding it, and with `ppo.task_claims` also to the teammates'
//!   own nearest tasks ([`relate_tasks`], [`TaskRelations`]).
//!
//! The observation's order is [`crate::env`]'s: own position (2), velocity (2), working and
//! crashed flags, per task offset (2) and open flag, per other UAV offset (2) and sensed flag
//! (with `sensing.neighbour_state` also its velocity (2) and working flag before the flag),
//! per obstacle offset (2), keep-out radius and sensed flag, the distance to the base station
//! and the step. The own part (8 values) is the first 6 and the last 2.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::GradientsParams;
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor};

use crate::algo::nets::clip_module_grad_norm;
use crate::env::{NUM_ACTIONS, OBS_NEIGHBOUR_DIM, OBS_UAV_DIM};

/// Values of a UAV's own part before the entity sets (position, velocity, working, crashed).
pub const OWN_HEAD: usize = 6;
/// Values of a UAV's own part after the entity sets (base distance, step).
pub const OWN_TAIL: usize = 2;
/// Values of a UAV's own part of the observation.
const SELF_DIM: usize = OWN_HEAD + OWN_TAIL;
/// Values per task and per obstacle in the observation (per other UAV: the environment's
/// [`OBS_UAV_DIM`] or [`OBS_NEIGHBOUR_DIM`]).
const TASK_DIM: usize = 3;
const OBSTACLE_DIM: usize = 4;
/// What a network's task entities carry besides the observed task ([`relate_tasks`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskRelations {
    /// The task as observed: offset (2) and open flag.
    Off,
    /// Its relation to the counted teammates (`ppo.task_relations`, `masac.task_relations`):
    /// the share nearer to it, whether none is, the gap to the nearest one.
    Nearer,
    /// Those and the claims of a greedy matching (`ppo.task_claims` or `masac.task_claims` too):
    /// whether the task is this UAV's nearest open task, and whether it is a nearer counted
    /// teammate's.
    Claims,
}

impl TaskRelations {
    /// The kind a section's two config keys `task_relations` and `task_claims` select (`ppo.`
    /// or `masac.`; claims only with relations: the config refuses them alone).
    pub fn of(relations: bool, claims: bool) -> Self {
        match (relations, claims) {
            (false, _) => Self::Off,
            (true, false) => Self::Nearer,
            (true, true) => Self::Claims,
        }
    }

    /// Values per task entity: 3 as observed, 6 with the relations, 8 with the claims too
    /// (the open flag last in each).
    pub fn task_dim(self) -> usize {
        match self {
            Self::Off => TASK_DIM,
            Self::Nearer => TASK_DIM + 3,
            Self::Claims => TASK_DIM + 5,
        }
    }

    /// The kind whose task entities have `dim` values (None for no kind's).
    fn of_task_dim(dim: usize) -> Option<Self> {
        [Self::Off, Self::Nearer, Self::Claims].into_iter().find(|k| k.task_dim() == dim)
    }
}

/// The gap feature's scale: a gap of a quarter of the arena or more reads as +-1.
pub const RELATION_GAP_SCALE: f32 = 4.0;
/// A distance beyond any in the arena (lengths over its size), for teammates not counted.
pub const RELATION_FAR: f32 = 10.0;
/// Where an other-UAV entity of 6 or more values holds its working flag (after the offset and
/// the velocity: the observation's neighbour state and both critics' sets).
pub const UAV_WORKING: usize = 4;
/// Values per other UAV in a critic's input: offset (2), velocity (2), working flag, one-hot
/// action (5) and alive flag.
const CRITIC_UAV_DIM: usize = 6 + NUM_ACTIONS;
/// Values per other UAV in a centralized state-value critic's input: offset (2), velocity (2),
/// working flag and alive flag.
const VALUE_UAV_DIM: usize = 6;
/// Scores of masked entities (their weight underflows to zero).
pub const MASKED: f32 = -1.0e9;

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
    /// Whether each other UAV shows its velocity and working flag (`sensing.neighbour_state`).
    pub neighbour_state: bool,
}

impl ObsLayout {
    /// Observation values per UAV: `8 + 3 M + U (N - 1) + 4 K`, `U` = [`ObsLayout::uav_dim`].
    pub fn dim(&self) -> usize {
        SELF_DIM + TASK_DIM * self.m + self.uav_dim() * (self.n - 1) + OBSTACLE_DIM * self.k
    }

    /// Values per other UAV: 3 (offset, sensed flag), or 6 with `neighbour_state` (offset,
    /// velocity, working flag, sensed flag).
    pub fn uav_dim(&self) -> usize {
        if self.neighbour_state { OBS_NEIGHBOUR_DIM } else { OBS_UAV_DIM }
    }

    /// Where the tasks, the other UAVs and the obstacles lie in one observation, in that order.
    pub fn spans(&self) -> [Span; 3] {
        let tasks = Span { start: OWN_HEAD, count: self.m, dim: TASK_DIM };
        let uavs = Span { start: tasks.end(), count: self.n - 1, dim: self.uav_dim() };
        let obstacles = Span { start: uavs.end(), count: self.k, dim: OBSTACLE_DIM };
        [tasks, uavs, obstacles]
    }
}

/// One entity set's values in an observation: `count` entities of `dim` values from `start`,
/// each entity's flag last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    /// The first value's index.
    pub start: usize,
    /// Entities.
    pub count: usize,
    /// Values per entity.
    pub dim: usize,
}

impl Span {
    /// The index after the set's last value.
    pub fn end(&self) -> usize {
        self.start + self.count * self.dim
    }
}

/// One network input as entity sets, `R` rows: the UAV's own values `[R, 8]`, and per set
/// `[R, count, dim]` with each entity's flag (1: attend, 0: masked out) as its last value;
/// `None` for a set without entities.
#[derive(Debug, Clone)]
pub struct EntitySets {
    /// The UAV's own values `[R, 8]`.
    pub own: Tensor<2>,
    /// The tasks `[R, M, 3]`.
    pub tasks: Option<Tensor<3>>,
    /// The other UAVs `[R, N - 1, dim]`.
    pub uavs: Option<Tensor<3>>,
    /// The obstacles `[R, K, 4]`.
    pub obstacles: Option<Tensor<3>>,
}

impl EntitySets {
    /// The sets of observations `obs` `[R, D]` of the scenario `layout`, as the actor reads them.
    pub fn of_observations(obs: Tensor<2>, layout: ObsLayout) -> Self {
        let sets = Self::own_and_tasks(obs.clone(), layout);
        let [_, uavs, obstacles] = layout.spans().map(|s| Self::set(&obs, s));
        Self { uavs, obstacles, ..sets }
    }

    /// The entities of `span` in observations `obs` `[R, D]`: `[R, count, dim]`, or `None`.
    fn set(obs: &Tensor<2>, span: Span) -> Option<Tensor<3>> {
        let r = obs.dims()[0];
        (span.count > 0)
            .then(|| obs.clone().narrow(1, span.start, span.count * span.dim).reshape([r, span.count, span.dim]))
    }

    /// The own values and the task set of observations `obs` `[R, D]` of the scenario
    /// `layout`, the other sets left empty (for a caller that builds them otherwise).
    pub fn own_and_tasks(obs: Tensor<2>, layout: ObsLayout) -> Self {
        let [_, d] = obs.dims();
        assert_eq!(d, layout.dim(), "observations of {d} values for a layout of {}", layout.dim());
        let tasks = Self::set(&obs, layout.spans()[0]);
        let own = Tensor::cat(vec![obs.clone().narrow(1, 0, OWN_HEAD), obs.narrow(1, d - OWN_TAIL, OWN_TAIL)], 1);
        Self { own, tasks, uavs: None, obstacles: None }
    }

    /// The sets of a centralized state-value critic's flat inputs `x` `[R, D + 6 (N - 1) + 4 K]`:
    /// the UAV's observation, then every other UAV and every obstacle, sensed or not (see
    /// [`crate::algo::critic_state::StateView::value_inputs`]).
    pub fn of_value_inputs(x: Tensor<2>, layout: ObsLayout) -> Self {
        let [r, _] = x.dims();
        let (d, others, k) = (layout.dim(), layout.n - 1, layout.k);
        let sets = Self::own_and_tasks(x.clone().narrow(1, 0, d), layout);
        let uavs =
            (others > 0).then(|| x.clone().narrow(1, d, others * VALUE_UAV_DIM).reshape([r, others, VALUE_UAV_DIM]));
        let obstacles = (k > 0)
            .then(|| x.clone().narrow(1, d + others * VALUE_UAV_DIM, k * OBSTACLE_DIM).reshape([r, k, OBSTACLE_DIM]));
        Self { uavs, obstacles, ..sets }
    }

    /// The same sets on the autodiff graph (inputs of an online network).
    pub fn autodiff(self) -> Self {
        let ad = |x: Option<Tensor<3>>| x.map(Tensor::autodiff);
        Self { own: self.own.autodiff(), tasks: ad(self.tasks), uavs: ad(self.uavs), obstacles: ad(self.obstacles) }
    }
}

/// A network whose target follows it by soft updates.
pub trait SoftUpdate {
    /// `tau * online + (1 - tau) * self` for every parameter (paper eqs. 16-17).
    fn soft_update(self, online: &Self, tau: f32) -> Self;
}

/// A network whose gradients are norm-clipped before its optimizer step (`grad_clip_norm`).
pub trait ClipGradNorm {
    /// Scales this network's gradients in `grads` to a joint L2 norm of at most `max_norm`
    /// (a twin pair: each twin on its own, as the MLP critics).
    fn clip_grad_norm(&self, grads: &mut GradientsParams, max_norm: f32);
}

/// One entity set's embedding layer.
#[derive(Module, Debug)]
struct SetEmbedding {
    embed: Linear,
}

/// An entity-attention network: embeddings per entity kind, one attention head (query from the
/// UAV itself, keys and values shared by the sets), and a two-layer head over the UAV's own
/// embedding and the three attended summaries, giving 5 values (the actor's logits or a
/// critic's action values) or one (a state value).
#[derive(Module, Debug)]
pub struct EntityAttention {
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

/// The layers of an [`EntityAttention`] network, by role.
pub struct AttentionLayers<'a> {
    /// The UAV's own values (8) to its embedding.
    pub own: &'a Linear,
    /// The embeddings of a task, another UAV and an obstacle (the sets of [`ObsLayout::spans`]).
    pub sets: [&'a Linear; 3],
    /// The query of the own embedding.
    pub query: &'a Linear,
    /// The keys of the entity embeddings (shared by the sets).
    pub key: &'a Linear,
    /// The values of the entity embeddings (shared by the sets).
    pub value: &'a Linear,
    /// The hidden layer over the own embedding and the three summaries.
    pub hidden: &'a Linear,
    /// The 5 outputs.
    pub out: &'a Linear,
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

/// The task set `tasks` `[R, M, 3]` with each task's relation to the teammates of `uavs`
/// `[R, N - 1, du]` (offset first, flag last), as `[R, M, 6]` (`[R, M, 8]` with `claims`): the
/// task's offset; of the counted teammates (flagged, and working where the set shows it: 6 or
/// more values), the share `c / (1 + c)` of the `c` nearer to the task than this UAV, whether
/// none is, and the gap from this UAV's distance to the nearest one's (`(d_nearest - d_own) *
/// 4`, clamped to +-1; 1 with none counted); with `claims`, whether the task is this UAV's
/// nearest open task and whether it is the nearest open task of a counted teammate nearer to
/// it than this UAV (the first round of a greedy matching: that teammate will take it); the
/// open flag. What a greedy matching reads: whether a teammate is nearer to the task, by how
/// much, and whether it has a nearer task of its own. Derived from the set's own values, so an
/// actor's relations stay within what its UAV observes.
pub fn relate_tasks(tasks: Tensor<3>, uavs: Option<&Tensor<3>>, claims: bool) -> Tensor<3> {
    let [r, m, _] = tasks.dims();
    let offset = tasks.clone().narrow(2, 0, 2);
    let open = tasks.narrow(2, TASK_DIM - 1, 1);
    // With the claims: distances to closed tasks pushed beyond the arena, for the nearest open task.
    let closed_far = claims.then(|| (open.clone().neg() + 1.0) * RELATION_FAR); // [R, M, 1]
    let own = offset.clone().powi_scalar(2).sum_dim(2).sqrt(); // [R, M, 1]
    let (nearer, nearest, claimed) = match uavs {
        Some(uavs) => {
            let [_, l, du] = uavs.dims();
            let flag = uavs.clone().narrow(2, du - 1, 1);
            let counted = if du > UAV_WORKING + 1 { flag * uavs.clone().narrow(2, UAV_WORKING, 1) } else { flag };
            let counted = counted.reshape([r, 1, l]).expand([r, m, l]);
            let at = uavs.clone().narrow(2, 0, 2).reshape([r, 1, l, 2]).expand([r, m, l, 2]);
            let between = offset.clone().reshape([r, m, 1, 2]).expand([r, m, l, 2]) - at;
            let dist = between.powi_scalar(2).sum_dim(3).sqrt().reshape([r, m, l]);
            let nearer = dist.clone().lower(own.clone().expand([r, m, l])).float() * counted.clone();
            // Each teammate's claim: the open task nearest to it.
            let claimed = closed_far.as_ref().map(|closed_far| {
                let claim = nearest_open(dist.clone(), closed_far, &open);
                (nearer.clone() * claim).sum_dim(2).greater_elem(0.0).float()
            });
            let nearest = (dist + (counted.neg() + 1.0) * RELATION_FAR).min_dim(2);
            (nearer.sum_dim(2), nearest, claimed)
        }
        None => (own.zeros_like(), own.ones_like() * RELATION_FAR, closed_far.as_ref().map(|_| own.zeros_like())),
    };
    let share = nearer.clone() / (nearer.clone() + 1.0);
    let none = nearer.equal_elem(0.0).float();
    let gap = ((nearest - own.clone()) * RELATION_GAP_SCALE).clamp(-1.0, 1.0);
    let mut values = vec![offset, share, none, gap];
    if let (Some(claimed), Some(closed_far)) = (claimed, closed_far) {
        values.push(nearest_open(own, &closed_far, &open));
        values.push(claimed);
    }
    values.push(open);
    Tensor::cat(values, 2)
}

/// Whether each task is the nearest open task of each of L points, `[R, M, L]` of 0 and 1, from
/// the points' distances `dist` `[R, M, L]` to the M tasks, with closed tasks pushed beyond the
/// arena by `closed_far` `[R, M, 1]` and masked by `open` `[R, M, 1]` (a claim of
/// [`relate_tasks`]).
fn nearest_open(dist: Tensor<3>, closed_far: &Tensor<3>, open: &Tensor<3>) -> Tensor<3> {
    let dims = dist.dims();
    let to_open = dist + closed_far.clone().expand(dims);
    let first = to_open.clone().min_dim(1).expand(dims);
    to_open.lower_equal(first).float() * open.clone().expand(dims)
}

impl EntityAttention {
    /// A fresh actor of width `width` on `device` (burn's default initialization), for
    /// observations of `layout`'s kind (its sizes N, M and K do not matter).
    /// Its task entities carry `task_relations` to the sensed teammates ([`relate_tasks`]).
    pub fn actor(layout: ObsLayout, width: usize, task_relations: TaskRelations, device: &Device) -> Self {
        Self::new(layout.uav_dim(), task_relations, width, NUM_ACTIONS, device)
    }

    /// A fresh critic (one twin) of width `width` on `device`.
    pub fn critic(width: usize, device: &Device) -> Self {
        Self::new(CRITIC_UAV_DIM, TaskRelations::Off, width, NUM_ACTIONS, device)
    }

    /// A fresh state-value critic of width `width` on `device`: on the centralized sets of
    /// [`EntitySets::of_value_inputs`] when `central`, else on the UAV's own observation (of
    /// `layout`'s kind); with `task_relations` as [`EntityAttention::actor`]'s, on its own
    /// sets' UAVs.
    pub fn state_value(
        central: bool,
        layout: ObsLayout,
        width: usize,
        task_relations: TaskRelations,
        device: &Device,
    ) -> Self {
        Self::new(if central { VALUE_UAV_DIM } else { layout.uav_dim() }, task_relations, width, 1, device)
    }

    /// A fresh network whose other-UAV entities have `uav_dim` values, its task entities
    /// `task_relations`, with `outputs` outputs.
    fn new(uav_dim: usize, task_relations: TaskRelations, width: usize, outputs: usize, device: &Device) -> Self {
        let linear = |i: usize, o: usize| LinearConfig::new(i, o).init(device);
        let set = |i: usize| SetEmbedding { embed: linear(i, width) };
        Self {
            own: linear(SELF_DIM, width),
            tasks: set(task_relations.task_dim()),
            uavs: set(uav_dim),
            obstacles: set(OBSTACLE_DIM),
            query: linear(width, width),
            key: linear(width, width),
            value: linear(width, width),
            hidden: linear(4 * width, width),
            out: linear(width, outputs),
        }
    }

    /// What the task entities carry ([`relate_tasks`]): read off the task embedding's input
    /// size, so a loaded network keeps its kind.
    pub fn task_relations(&self) -> TaskRelations {
        TaskRelations::of_task_dim(self.tasks.embed.weight.dims()[0]).expect("built with a kind's task size")
    }

    /// The layers, as [`EntityAttention::attend`] applies them: the own embedding; the task,
    /// other-UAV and obstacle embeddings; query, key and value; the hidden and output layers
    /// (burn `Linear`s: weight `[in, out]`, bias `[out]`).
    pub fn layers(&self) -> AttentionLayers<'_> {
        AttentionLayers {
            own: &self.own,
            sets: [&self.tasks.embed, &self.uavs.embed, &self.obstacles.embed],
            query: &self.query,
            key: &self.key,
            value: &self.value,
            hidden: &self.hidden,
            out: &self.out,
        }
    }

    /// The outputs `[R, 5]` (or `[R, 1]` of a state value) for the entity sets `sets` of R rows.
    ///
    /// Each set's summary is `sum_j w_j (e_j V + b_V)`, its weights `w` the masked softmax of
    /// the scores `q . (e_j K + b_K) / sqrt(W)` over the set's entities `e_j`, computed with the
    /// key and value layers moved off the entities: the score is `(q K^T) . e_j / sqrt(W)` plus
    /// `q . b_K / sqrt(W)`, the same for every entity of a row, which the softmax cancels, and
    /// the summary is `(sum_j w_j e_j) V + (sum_j w_j) b_V`. So one `[R, W] x [W, W]` product
    /// per row replaces the keys and the values of every entity (`[R count, W] x [W, W]`
    /// each): the same function with about 6x fewer multiplications at N = 10 (23 entities per
    /// row). `b_K` gets no gradient. A network with task relations first replaces the task set
    /// by [`relate_tasks`] of it and the UAV set.
    pub fn attend(&self, sets: EntitySets) -> Tensor<2> {
        let tasks = match (sets.tasks, self.task_relations()) {
            (Some(tasks), TaskRelations::Nearer) => Some(relate_tasks(tasks, sets.uavs.as_ref(), false)),
            (Some(tasks), TaskRelations::Claims) => Some(relate_tasks(tasks, sets.uavs.as_ref(), true)),
            (tasks, _) => tasks,
        };
        let me = relu(self.own.forward(sets.own)); // [R, W]
        let [r, width] = me.dims();
        let q = self.query.forward(me.clone());
        // The query against the keys' weight: the score of entity j is this row's dot e_j.
        let q_keys = q.matmul(self.key.weight.val().transpose()).reshape([r, 1, width]) / (width as f32).sqrt();
        // The dot products and the weighted sums are element-wise products and sums: as
        // batched matmuls they would be R tiny [1, W] x [W, count] products, forward and back.
        // Per set: the softmax-weighted sum of the entity embeddings [R, W] and its weights' sum
        // [R, 1] (1, or 0 when every entity is masked out); zeros for a set without entities.
        let pool = |embedding: &SetEmbedding, feats: Option<Tensor<3>>| {
            let Some(feats) = feats else { return (me.zeros_like(), me.zeros_like().narrow(1, 0, 1)) };
            let dim = feats.dims()[2];
            let mask = feats.clone().narrow(2, dim - 1, 1); // [R, count, 1]
            let e = relu(per_entity(&embedding.embed, feats)); // [R, count, W]
            let scores = (q_keys.clone() * e.clone()).sum_dim(2); // [R, count, 1]
            let scores = scores.mask_fill(mask.clone().equal_elem(0.0), MASKED);
            let weights = softmax(scores, 1) * mask;
            let total = weights.clone().sum_dim(1).reshape([r, 1]);
            ((weights * e).sum_dim(1).reshape([r, width]), total)
        };
        let pooled = [pool(&self.tasks, tasks), pool(&self.uavs, sets.uavs), pool(&self.obstacles, sets.obstacles)];
        let (sums, totals): (Vec<_>, Vec<_>) = pooled.into_iter().unzip();
        // The three sets' values in one product [3 R, W] x [W, W].
        let values = Tensor::cat(sums, 0).matmul(self.value.weight.val());
        let values = match &self.value.bias {
            Some(b) => values + Tensor::cat(totals, 0) * b.val().unsqueeze_dim::<2>(0),
            None => values,
        };
        let summaries = values.reshape([3, r, width]).swap_dims(0, 1).reshape([r, 3 * width]);
        let h = relu(self.hidden.forward(Tensor::cat(vec![me, summaries], 1)));
        self.out.forward(h)
    }

    /// Action logits `[R, 5]` of the actor for observations `[R, D]` of the scenario `layout`.
    pub fn logits(&self, obs: Tensor<2>, layout: ObsLayout) -> Tensor<2> {
        self.attend(EntitySets::of_observations(obs, layout))
    }

    /// Logits `[N, B, 5]` of the actor for the groups' observations `[N, B, D]` (the layout of
    /// the stacked networks: one group per UAV, all through the one network); an IPPO value
    /// critic's values `[N, B, 1]` the same way.
    pub fn forward(&self, x: Tensor<3>, layout: ObsLayout) -> Tensor<3> {
        let [g, b, d] = x.dims();
        let y = self.logits(x.reshape([g * b, d]), layout);
        let outputs = y.dims()[1];
        y.reshape([g, b, outputs])
    }

    /// A MAPPO value critic's values `[N, B, 1]` for the groups' flat inputs `[N, B, Dv]` (see
    /// [`EntitySets::of_value_inputs`]).
    pub fn central_values(&self, x: Tensor<3>, layout: ObsLayout) -> Tensor<3> {
        let [g, b, d] = x.dims();
        self.attend(EntitySets::of_value_inputs(x.reshape([g * b, d]), layout)).reshape([g, b, 1])
    }
}

impl ClipGradNorm for EntityAttention {
    fn clip_grad_norm(&self, grads: &mut GradientsParams, max_norm: f32) {
        clip_module_grad_norm(grads, self, max_norm);
    }
}

impl SoftUpdate for EntityAttention {
    fn soft_update(self, online: &Self, tau: f32) -> Self {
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

/// MA-SAC's twin attention critics, each one network for every UAV (`masac.critic =
/// "attention"`).
#[derive(Module, Debug)]
pub struct AttentionCritics {
    first: EntityAttention,
    second: EntityAttention,
}

impl AttentionCritics {
    /// Fresh twins of width `width` on `device`.
    pub fn new(width: usize, device: &Device) -> Self {
        Self { first: EntityAttention::critic(width, device), second: EntityAttention::critic(width, device) }
    }

    /// Both twins' action values `[2 G, B, 5]` for the critic sets `sets` of `G B` rows (G
    /// groups of B rows: see [`crate::algo::critic_state::StateView::entity_sets`]), stacked as
    /// the MLP critics' groups (twin k, group i at `k G + i`).
    pub fn forward(&self, sets: EntitySets, groups: usize) -> Tensor<3> {
        let q1 = self.first.attend(sets.clone());
        let q2 = self.second.attend(sets);
        let rows = q1.dims()[0];
        Tensor::cat(vec![q1, q2], 0).reshape([2 * groups, rows / groups, NUM_ACTIONS])
    }
}

impl ClipGradNorm for AttentionCritics {
    fn clip_grad_norm(&self, grads: &mut GradientsParams, max_norm: f32) {
        self.first.clip_grad_norm(grads, max_norm);
        self.second.clip_grad_norm(grads, max_norm);
    }
}

impl SoftUpdate for AttentionCritics {
    fn soft_update(self, online: &Self, tau: f32) -> Self {
        Self { first: self.first.soft_update(&online.first, tau), second: self.second.soft_update(&online.second, tau) }
    }
}
