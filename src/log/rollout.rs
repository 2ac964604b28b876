//! Recorded rollouts: every step of a few episodes, on the host, for MCAP logs and renderings.
//!
//! Recording reads the step outputs back each step; it is for inspection, not the training hot
//! path. Each environment of the batch records its first episode; frames come from the
//! observations before auto-reset (`StepOutput::next_obs`), so the last frame of an episode is its
//! terminal state.

use anyhow::{Result, ensure};
use burn::tensor::Tensor;

use crate::env::params::{EnvParams, NUM_INFO, NUM_TERMS};
use crate::env::{BatchedEnv, HostState};
use crate::oracle::Policy;

/// The layout of one recorded episode (fixed while it runs).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneLayout {
    /// Task points `[M]`, m.
    pub tasks: Vec<[f32; 2]>,
    /// Obstacles `[K]`: x, y, radius (m).
    pub obstacles: Vec<[f32; 3]>,
    /// Base station, m.
    pub base: [f32; 2],
}

/// The state after one step (or at the start, frame 0) of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Step index: 0 is the initial state, t the state after step t.
    pub step: usize,
    /// UAV positions `[N]`, m.
    pub pos: Vec<[f32; 2]>,
    /// UAV velocities `[N]`, m/s.
    pub vel: Vec<[f32; 2]>,
    /// Whether each UAV is still working (alive, no task yet) `[N]`.
    pub working: Vec<bool>,
    /// Whether each UAV has crashed `[N]`.
    pub crashed: Vec<bool>,
    /// Whether each task is still open `[M]`.
    pub task_open: Vec<bool>,
    /// Action each UAV took to reach this frame (-1 at frame 0) `[N]`.
    pub actions: Vec<i64>,
    /// Reward terms of the step per UAV: R_F, R_L, R_c, E_com (J) `[N]` (zeros at frame 0).
    pub terms: Vec<[f32; NUM_TERMS]>,
    /// Reward of the step per UAV `[N]` (zeros at frame 0).
    pub reward: Vec<f32>,
    /// Transmit power the step was charged per UAV, W: `E_com / delta` (eq. 6) `[N]`.
    pub power_w: Vec<f32>,
    /// Communication energy so far in the episode per UAV, J `[N]`.
    pub energy_j: Vec<f32>,
}

/// One recorded episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Environment of the batch it ran in.
    pub env: usize,
    /// The layout.
    pub layout: SceneLayout,
    /// Frames 0..=T.
    pub frames: Vec<Frame>,
    /// The environment's episode info (see [`crate::env::info`]).
    pub summary: [f32; NUM_INFO],
}

/// Runs `policy` on `env` until every environment has finished its current episode and returns
/// those episodes (one per environment, in environment order). Call it on a freshly built or
/// reset environment to record whole episodes.
pub fn record(env: &mut BatchedEnv, policy: &mut dyn Policy) -> Result<Vec<Episode>> {
    let p = env.params().clone();
    let ne = env.n_envs();
    let start = env.snapshot();
    let mut obs = env.observe();
    let first = host_vec(&obs)?;
    let mut traces: Vec<EpisodeTrace> = (0..ne).map(|e| EpisodeTrace::start(&p, &start, &first, e)).collect();
    // An episode lasts at most `max_steps`; the bound guards against a broken termination.
    for _ in 0..p.max_steps {
        let actions = policy.act(env, &obs);
        let acts = actions.clone().try_into_vec_as::<i64>()?;
        let out = env.step(actions);
        let step = StepSlices {
            next_obs: &host_vec(&out.next_obs)?,
            actions: &acts,
            terms: &host_vec(&out.terms)?,
            reward: &host_vec(&out.reward)?,
            done: &host_vec(&out.done)?,
            episode: &host_vec(&out.episode)?,
        };
        for trace in traces.iter_mut().filter(|t| !t.finished) {
            trace.push(&p, &step);
        }
        obs = out.obs;
        if traces.iter().all(|t| t.finished) {
            return Ok(traces.into_iter().map(|t| t.episode).collect());
        }
    }
    ensure!(traces.iter().all(|t| t.finished), "an episode ran past the step limit of {} steps", p.max_steps);
    Ok(traces.into_iter().map(|t| t.episode).collect())
}

/// One step's host outputs for the whole batch, as [`EpisodeTrace::push`] reads them (shapes
/// as in [`crate::env::StepOutput`]).
#[derive(Debug, Clone, Copy)]
pub struct StepSlices<'a> {
    /// Observations reached by the step, before any auto-reset `[E, N, D]`.
    pub next_obs: &'a [f32],
    /// Actions taken `[E, N]`.
    pub actions: &'a [i64],
    /// Reward terms `[E, N, 4]`.
    pub terms: &'a [f32],
    /// Rewards `[E, N]`.
    pub reward: &'a [f32],
    /// 1 where the episode ended `[E]`.
    pub done: &'a [f32],
    /// Ended episodes' info `[E, 5]`.
    pub episode: &'a [f32],
}

/// One environment's episode recorded step by step (by [`record`], and by the Python
/// package's `render()`).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeTrace {
    /// The episode so far.
    pub episode: Episode,
    /// Whether it has ended.
    pub finished: bool,
}

impl EpisodeTrace {
    /// Starts recording environment `e` at frame 0: the state `s` and the observations `obs`
    /// `[E, N, D]` of the episode's start.
    pub fn start(p: &EnvParams, s: &HostState, obs: &[f32], e: usize) -> Self {
        let episode = Episode {
            env: e,
            layout: layout_of(p, s, e),
            frames: vec![decode_frame(p, obs, e)],
            summary: [0.0; NUM_INFO],
        };
        Self { episode, finished: false }
    }

    /// Appends the frame that the step `out` reached (call only while not finished).
    pub fn push(&mut self, p: &EnvParams, out: &StepSlices) {
        let (e, n) = (self.episode.env, p.n_uavs);
        let mut frame = decode_frame(p, out.next_obs, e);
        let prev = self.episode.frames.last().expect("frame 0 exists");
        frame.step = prev.step + 1;
        for i in 0..n {
            let t = &out.terms[(e * n + i) * NUM_TERMS..(e * n + i + 1) * NUM_TERMS];
            frame.terms[i].copy_from_slice(t);
            frame.actions[i] = out.actions[e * n + i];
            frame.reward[i] = out.reward[e * n + i];
            frame.power_w[i] = if p.dt > 0.0 { t[3] / p.dt } else { 0.0 };
            frame.energy_j[i] = prev.energy_j[i] + t[3];
        }
        self.episode.frames.push(frame);
        if out.done[e] != 0.0 {
            self.finished = true;
            self.episode.summary.copy_from_slice(&out.episode[e * NUM_INFO..(e + 1) * NUM_INFO]);
        }
    }
}

fn host_vec<const D: usize>(t: &Tensor<D>) -> Result<Vec<f32>> {
    Ok(t.clone().try_into_vec_as::<f32>()?)
}

fn layout_of(p: &EnvParams, s: &HostState, e: usize) -> SceneLayout {
    let (m, k) = (p.n_tasks, p.n_obstacles);
    SceneLayout {
        tasks: (0..m).map(|j| [s.task_pos[2 * (e * m + j)], s.task_pos[2 * (e * m + j) + 1]]).collect(),
        obstacles: (0..k)
            .map(|q| {
                let o = &s.obstacles[3 * (e * k + q)..3 * (e * k + q) + 3];
                [o[0], o[1], o[2]]
            })
            .collect(),
        base: [s.base[2 * e], s.base[2 * e + 1]],
    }
}

/// The frame of environment `e` in observations `[E, N, D]` (layout in [`crate::env`]'s module
/// docs).
fn decode_frame(p: &EnvParams, obs: &[f32], e: usize) -> Frame {
    let (n, m, d) = (p.n_uavs, p.n_tasks, p.obs_dim());
    let uav = |i: usize| &obs[(e * n + i) * d..(e * n + i + 1) * d];
    Frame {
        step: 0,
        pos: (0..n).map(|i| [uav(i)[0] * p.arena, uav(i)[1] * p.arena]).collect(),
        vel: (0..n).map(|i| [uav(i)[2] * p.max_speed, uav(i)[3] * p.max_speed]).collect(),
        working: (0..n).map(|i| uav(i)[4] != 0.0).collect(),
        crashed: (0..n).map(|i| uav(i)[5] != 0.0).collect(),
        task_open: (0..m).map(|j| uav(0)[6 + 3 * j + 2] != 0.0).collect(),
        actions: vec![-1; n],
        terms: vec![[0.0; NUM_TERMS]; n],
        reward: vec![0.0; n],
        power_w: vec![0.0; n],
        energy_j: vec![0.0; n],
    }
}
