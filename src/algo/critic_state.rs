//! What a centralized critic sees as the global state (`train.critic_state`):
//!
//! - `observations`: every UAV's observation concatenated, `N D` values (the paper's CTDE
//!   critics). `D` itself grows with N, so this grows with N^2 (810 values at N = 10);
//! - `entities`: each entity of the scene once, `6N + 3M + 3K + 3` values (33 on the paper
//!   scenario, 105 at N = 10): every UAV's position / L, velocity / v_max, working and crashed
//!   flags; every task's position / L; every task's open flag; every obstacle's position / L and
//!   (radius + buffer) / L; the base station's position / L; the step / T. It is built from the
//!   observations (each UAV's own part, the task flags, the step) and the episode's layout row
//!   (the static scene: tasks, obstacles, base station), so it holds what the environment's
//!   state holds, sensed or not. Each UAV's critic also gets that UAV's own observation (MAPPO's
//!   agent-specific global state), `D` values that grow with N, not N^2: the offsets to the
//!   tasks and the others that the absolute positions would make it learn first (a short
//!   training without them learned less: docs/baselines.md, "The critics' global state").

use burn::tensor::{Int, Tensor};
use serde::{Deserialize, Serialize};

use super::attention::{EntitySets, ObsLayout};
use super::nets::{global_state, one_hot, to_groups};
use crate::env::{EnvParams, NUM_ACTIONS};

/// Which global state the centralized critics see.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CriticState {
    /// Every UAV's observation concatenated (`N D` values).
    #[default]
    Observations,
    /// Each entity of the scene once (`6N + 3M + 3K + 3` values), and each UAV's own
    /// observation beside it for that UAV's critic.
    Entities,
}

/// How the global state is built for one scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateView {
    /// The kind of state.
    pub kind: CriticState,
    /// UAVs N.
    pub n: usize,
    /// Observation values per UAV D.
    pub d: usize,
    m: usize,
    k: usize,
    neighbour_state: bool,
    inv_arena: f32,
    buffer: f32,
}

impl StateView {
    /// The view of `kind` on the scenario of `p`.
    pub fn new(kind: CriticState, p: &EnvParams) -> Self {
        Self {
            kind,
            n: p.n_uavs,
            d: p.obs_dim(),
            m: p.n_tasks,
            k: p.n_obstacles,
            neighbour_state: p.neighbour_state,
            inv_arena: 1.0 / p.arena,
            buffer: p.buffer,
        }
    }

    /// The concatenated observations of `n` UAVs with `d` values each (needs no scenario).
    pub fn observations(n: usize, d: usize) -> Self {
        Self { kind: CriticState::Observations, n, d, m: 0, k: 0, neighbour_state: false, inv_arena: 1.0, buffer: 0.0 }
    }

    /// Where the entity sets lie in one UAV's observation (for a view built with
    /// [`StateView::new`]; [`StateView::observations`] knows no task or obstacle count).
    pub fn obs_layout(&self) -> ObsLayout {
        ObsLayout { n: self.n, m: self.m, k: self.k, neighbour_state: self.neighbour_state }
    }

    /// Values of the state each UAV's critic sees.
    pub fn dim(&self) -> usize {
        match self.kind {
            CriticState::Observations => self.n * self.d,
            CriticState::Entities => self.shared_dim() + self.d,
        }
    }

    /// Values of the global state shared by all UAVs ([`StateView::of`]).
    pub fn shared_dim(&self) -> usize {
        match self.kind {
            CriticState::Observations => self.n * self.d,
            CriticState::Entities => 6 * self.n + 3 * self.m + 3 * self.k + 3,
        }
    }

    /// The state each UAV's critic sees, per seed of the rows (`obs` `[S B, N, D]`, `layout`
    /// `[S B, L]` as in [`StateView::of`]): `[S N, B, dim]`, seed-major.
    pub fn per_uav(&self, obs: &Tensor<3>, layout: Option<&Tensor<2>>, seeds: usize) -> Tensor<3> {
        let shared = global_state(&self.of(obs, layout), seeds, self.n);
        match self.kind {
            CriticState::Observations => shared,
            CriticState::Entities => Tensor::cat(vec![shared, to_groups(obs.clone(), seeds)], 2),
        }
    }

    /// What each UAV's attention critic sees (`masac.critic = "attention"`), for rows of one
    /// seed: observations `obs` `[B, N, D]` in episodes whose layout rows are `layout` `[B, 2N +
    /// 2M + 3K + 2]` (metres), the UAVs taking `actions` `[B, N]` (indices as floats); `others`
    /// from [`super::nets::others_index`]. The sets have `N B` rows, UAV i's at `i B` (the
    /// critics' groups):
    /// - own values and tasks: the UAV's own observation's;
    /// - the other UAVs, sensed or not: offset / L, velocity / v_max, working flag, one-hot
    ///   action and the alive flag (crashed UAVs are masked out);
    /// - the obstacles, sensed or not: offset / L, (radius + buffer) / L and a flag of 1.
    pub fn entity_sets(
        &self,
        obs: &Tensor<3>,
        layout: &Tensor<2>,
        actions: Tensor<2>,
        others: &Tensor<1, Int>,
    ) -> EntitySets {
        let [b, n, d] = obs.dims();
        let own_rows = to_groups(obs.clone(), 1).reshape([n * b, d]);
        let mut sets = EntitySets::own_and_tasks(own_rows, self.obs_layout());
        let (uavs, obstacles) = self.scene(obs, layout, Some(actions), others);
        let groups = |x: Tensor<4>| {
            let [_, _, count, dim] = x.dims();
            x.swap_dims(0, 1).reshape([n * b, count, dim])
        };
        sets.uavs = uavs.map(groups);
        sets.obstacles = obstacles.map(groups);
        sets
    }

    /// What each UAV's attention state-value critic sees (MAPPO with `ppo.critic =
    /// "attention"`), as one flat input per UAV `[N, B, D + 6 (N - 1) + 4 K]` (what
    /// [`EntitySets::of_value_inputs`] reads back): its own observation, then the other UAVs,
    /// sensed or not (offset / L, velocity / v_max, working flag, alive flag), then the
    /// obstacles, sensed or not (offset / L, (radius + buffer) / L, a flag of 1); arguments as
    /// [`StateView::entity_sets`].
    pub fn value_inputs(&self, obs: &Tensor<3>, layout: &Tensor<2>, others: &Tensor<1, Int>) -> Tensor<3> {
        let [b, n, _] = obs.dims();
        let (uavs, obstacles) = self.scene(obs, layout, None, others);
        let flat = |x: Tensor<4>| {
            let [_, _, count, dim] = x.dims();
            x.reshape([b, n, count * dim])
        };
        let parts = std::iter::once(obs.clone()).chain(uavs.map(flat)).chain(obstacles.map(flat)).collect();
        Tensor::cat(parts, 2).swap_dims(0, 1)
    }

    /// Each UAV's view of the whole scene: the other UAVs `[B, N, N - 1, dim]` (offset / L,
    /// velocity / v_max, working flag, the one-hot action when `actions` are given, alive flag)
    /// and the obstacles `[B, N, K, 4]`; `None` for a set without entities.
    fn scene(
        &self,
        obs: &Tensor<3>,
        layout: &Tensor<2>,
        actions: Option<Tensor<2>>,
        others: &Tensor<1, Int>,
    ) -> (Option<Tensor<4>>, Option<Tensor<4>>) {
        let [b, n, _] = obs.dims();
        let (m, k, s) = (self.m, self.k, self.inv_arena);
        let pos = obs.clone().narrow(2, 0, 2); // [B, N, 2]
        let uavs = (n > 1).then(|| {
            let alive = obs.clone().narrow(2, 5, 1).neg() + 1.0;
            let mut values = vec![pos.clone(), obs.clone().narrow(2, 2, 3)];
            values.extend(actions.map(|a| one_hot(a.unsqueeze_dim::<3>(2), NUM_ACTIONS))); // [B, N, 5]
            values.push(alive);
            let all = Tensor::cat(values, 2); // [B, N, dim]
            let dim = all.dims()[2];
            let other = all.select(1, others.clone()).reshape([b, n, n - 1, dim]);
            let from = pos.clone().unsqueeze_dim::<4>(2).expand([b, n, n - 1, 2]);
            let offset = other.clone().narrow(3, 0, 2) - from;
            Tensor::cat(vec![offset, other.narrow(3, 2, dim - 2)], 3)
        });
        let obstacles = (k > 0).then(|| {
            let obstacles = layout.clone().narrow(1, 2 * n + 2 * m, 3 * k).reshape([b, 1, k, 3]) * s;
            let at = obstacles.clone().narrow(3, 0, 2).expand([b, n, k, 2]);
            let offset = at - pos.clone().unsqueeze_dim::<4>(2).expand([b, n, k, 2]);
            let keep_out = (obstacles.narrow(3, 2, 1) + self.buffer * s).expand([b, n, k, 1]);
            let flag = keep_out.ones_like();
            Tensor::cat(vec![offset, keep_out, flag], 3)
        });
        (uavs, obstacles)
    }

    /// Whether building the state needs the episodes' layout rows.
    pub fn needs_layouts(&self) -> bool {
        self.kind == CriticState::Entities
    }

    /// The state shared by the critics (without the own observation of `entities`), `[B,
    /// S_shared]`, of each row of observations `obs` `[B, N, D]`, in episodes whose
    /// layout rows (metres, see [`crate::env::Layout::to_row`]) are `layout` `[B, 2N + 2M + 3K +
    /// 2]` (needed for `entities`).
    ///
    /// # Panics
    /// For `entities` without `layout` (a learner that needs them asks for them, see
    /// [`StateView::needs_layouts`]).
    pub fn of(&self, obs: &Tensor<3>, layout: Option<&Tensor<2>>) -> Tensor<2> {
        let [b, n, d] = obs.dims();
        if self.kind == CriticState::Observations {
            return obs.clone().reshape([b, n * d]);
        }
        let layout = layout.expect("the entity state needs the episodes' layout rows");
        let (m, k, s) = (self.m, self.k, self.inv_arena);
        let first = obs.clone().narrow(1, 0, 1).reshape([b, d]);
        let mut parts = vec![
            obs.clone().narrow(2, 0, 6).reshape([b, 6 * n]),
            layout.clone().narrow(1, 2 * n, 2 * m) * s,
            first.clone().narrow(1, 6, 3 * m).reshape([b, m, 3]).narrow(2, 2, 1).reshape([b, m]),
        ];
        if k > 0 {
            let obstacles = layout.clone().narrow(1, 2 * n + 2 * m, 3 * k).reshape([b, k, 3]) * s;
            let keep_out = obstacles.clone().narrow(2, 2, 1) + self.buffer * s;
            parts.push(Tensor::cat(vec![obstacles.narrow(2, 0, 2), keep_out], 2).reshape([b, 3 * k]));
        }
        parts.push(layout.clone().narrow(1, 2 * n + 2 * m + 3 * k, 2) * s);
        parts.push(first.narrow(1, d - 1, 1));
        Tensor::cat(parts, 1)
    }
}
