//! Hand-computed physics, reward, binding, termination and auto-reset values, checked on both
//! engines (fused CPU kernel and tensor ops) on ndarray.

mod common;

use common::*;
use uav_marl::config::Config;
use uav_marl::env::{BatchedEnv, Engine, RewardKind, StepOutput};
use uav_marl::replay::StepLimit;

const ENGINES: [Engine; 2] = [Engine::Fused, Engine::Tensor];

/// Friis minimum transmit power for a UAV at horizontal offset (dx, dy) from the base, at the
/// paper config's constants (2.4 GHz, unit gains, beta = 1, P_R = 1e-12 W, h = 100 m), computed
/// here from eq. 5 without the crate's helpers.
fn friis_w(dx: f64, dy: f64) -> f64 {
    let lambda = 299_792_458.0 / 2.4e9; // 0.1249 m
    let d2 = dx * dx + dy * dy + 100.0 * 100.0;
    (4.0 * std::f64::consts::PI).powi(2) * d2 * 1.0e-12 / (lambda * lambda)
}

fn v(t: &burn::tensor::Tensor<3>) -> Vec<f32> {
    t.clone().try_into_vec_as::<f32>().unwrap()
}
fn v2(t: &burn::tensor::Tensor<2>) -> Vec<f32> {
    t.clone().try_into_vec_as::<f32>().unwrap()
}
fn v1(t: &burn::tensor::Tensor<1>) -> Vec<f32> {
    t.clone().try_into_vec_as::<f32>().unwrap()
}

fn near(a: f32, b: f64, what: &str) {
    assert!((f64::from(a) - b).abs() <= 1e-5 * b.abs().max(1.0), "{what}: got {a}, expected {b}");
}

fn one_step(
    engine: Engine,
    n: usize,
    m: usize,
    uavs: &[[f32; 4]],
    tasks: &[[f32; 2]],
    acts: &[i64],
) -> (BatchedEnv, StepOutput) {
    one_step_with(engine, &hand_config(n, m), uavs, tasks, acts)
}

/// [`one_step`] on a given config (of `hand_config`'s layout).
fn one_step_with(
    engine: Engine,
    cfg: &Config,
    uavs: &[[f32; 4]],
    tasks: &[[f32; 2]],
    acts: &[i64],
) -> (BatchedEnv, StepOutput) {
    let n = cfg.scenario.uavs;
    let mut env = batch(cfg, 1, 7, engine);
    let s = hand_state(&env, uavs, tasks, [600.0, 500.0, 80.0]);
    env.load(s);
    let out = env.step(actions(&cpu(), 1, n, acts));
    (env, out)
}

#[test]
fn move_distance_reward_and_friis_energy() {
    for engine in ENGINES {
        // UAV 0 at (100, 100) at rest thrusts right: v = (30, 0), lands at (130, 100).
        // UAV 1 hovers far away at (900, 900).
        let (env, out) = one_step(
            engine,
            2,
            2,
            &[[100.0, 100.0, 0.0, 0.0], [900.0, 900.0, 0.0, 0.0]],
            &[[400.0, 100.0], [130.0, 700.0]],
            &[3, 4],
        );
        let s = env.snapshot();
        assert_eq!(&s.pos[..4], &[130.0, 100.0, 900.0, 900.0], "{engine:?}");
        assert_eq!(&s.vel[..4], &[30.0, 0.0, 0.0, 0.0], "{engine:?}");
        let terms = v(&out.terms);
        // R_L = -min(|(130,100)-(400,100)| = 270, |(130,100)-(130,700)| = 600) / 1000.
        near(terms[1], -0.27, "R_L of UAV 0");
        near(terms[0], 0.0, "R_F of UAV 0");
        near(terms[2], 0.0, "R_c of UAV 0 (obstacle 617 m away, UAV 1110 m away)");
        let p_t = friis_w(130.0, 100.0); // 3.7e-4 W
        near(terms[3], p_t, "E_com of UAV 0 over one 1 s slot");
        near(v2(&out.reward)[0], -0.27 - 100.0 * p_t, "total reward of UAV 0 (eq. 8)");
        // UAV 1: R_L = -min(|(900,900)-(400,100)|, |(900,900)-(130,700)|) / 1000.
        let d1 = ((500.0f64).powi(2) + 800.0f64.powi(2)).sqrt().min((770.0f64.powi(2) + 200.0f64.powi(2)).sqrt());
        near(terms[4 + 1], -d1 / 1000.0, "R_L of UAV 1");
        near(terms[4 + 3], friis_w(900.0, 900.0), "E_com of UAV 1");
        // Observation of UAV 0 (D = 8 + 3*2 + 3*1 + 4*1 = 21).
        let obs = v(&out.obs);
        assert_eq!(obs.len(), 2 * 21);
        let expect = [0.13, 0.1, 0.5, 0.0, 1.0, 0.0, 0.27, 0.0, 1.0, 0.0, 0.6, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        for (k, e) in expect.iter().enumerate() {
            near(obs[k], *e, &format!("{engine:?} obs[0][{k}]"));
        }
        near(obs[19], (130.0f64 * 130.0 + 100.0 * 100.0 + 100.0 * 100.0).sqrt() / 1000.0, "distance to base / L");
        near(obs[20], 1.0 / 35.0, "step / T");
        assert_eq!(v1(&out.done), vec![0.0]);
    }
}

/// With `sensing.neighbour_state` each sensed UAV shows its velocity / v_max and working flag
/// between its offset and its sensed flag; an unsensed one stays all zeros.
#[test]
fn neighbour_state_shows_sensed_uavs_velocity_and_working_flag() {
    let mut cfg = hand_config(3, 2);
    cfg.sensing.neighbour_state = true;
    for engine in ENGINES {
        let mut env = batch(&cfg, 1, 7, engine);
        // Everyone hovers. UAV 0 rests at (100, 100); UAV 1 at (200, 100) flies north at
        // 20 m/s: 20 * 0.9 * 0.5 = 9 m/s after the brake, at (200, 109). UAV 2 holds task 0
        // at (100, 250) (no longer working); task 1 at (700, 200) is open.
        let mut s = hand_state(
            &env,
            &[[100.0, 100.0, 0.0, 0.0], [200.0, 100.0, 0.0, 20.0], [100.0, 250.0, 0.0, 0.0]],
            &[[100.0, 250.0], [700.0, 200.0]],
            [600.0, 500.0, 80.0],
        );
        (s.free[2], s.bound_task[2], s.task_open[0]) = (0.0, 0.0, 0.0);
        env.load(s);
        let out = env.step(actions(&cpu(), 1, 3, &[4, 4, 4]));
        let obs = v(&out.obs);
        let d = 8 + 3 * 2 + 6 * 2 + 4;
        assert_eq!(obs.len(), 3 * d, "{engine:?}: D = 8 + 3 M + 6 (N - 1) + 4 K");
        #[rustfmt::skip]
        let uav0 = [
            0.1, 0.1, 0.0, 0.0, 1.0, 0.0, // own position, velocity, working, crashed
            0.0, 0.15, 0.0, 0.6, 0.1, 1.0, // tasks: offset, open
            0.1, 0.009, 0.0, 0.15, 1.0, 1.0, // UAV 1, 101 m off: offset, velocity / 60, working, sensed
            0.0, 0.15, 0.0, 0.0, 0.0, 1.0, // UAV 2, 150 m off, holding its task
            0.0, 0.0, 0.0, 0.0, // the obstacle: its buffer edge 510 m off, unsensed
        ];
        for (k, e) in uav0.iter().enumerate() {
            near(obs[k], *e, &format!("{engine:?} obs[0][{k}]"));
        }
        near(obs[28], 3.0f64.sqrt() * 100.0 / 1000.0, "distance to base / L");
        near(obs[29], 1.0 / 35.0, "step / T");
        // UAV 2 sees UAV 1 173 m off, moving and working.
        let others2 = &obs[2 * d + 12..2 * d + 24];
        for (k, e) in [0.0, -0.15, 0.0, 0.0, 1.0, 1.0, 0.1, -0.141, 0.0, 0.15, 1.0, 1.0].iter().enumerate() {
            near(others2[k], *e, &format!("{engine:?} UAV 2's view of the others [{k}]"));
        }
        // Out of range, a UAV is zeros: UAV 1 moved 700 m east in another state.
        let mut far = hand_state(
            &env,
            &[[100.0, 100.0, 0.0, 0.0], [800.0, 100.0, 0.0, 20.0], [100.0, 250.0, 0.0, 0.0]],
            &[[400.0, 400.0], [700.0, 200.0]],
            [600.0, 500.0, 80.0],
        );
        far.steps[0] = 0.0;
        env.load(far);
        let obs = v(&env.observe());
        assert_eq!(&obs[12..18], &[0.0; 6], "{engine:?}: UAV 1 is 700 m from UAV 0");
    }
}

#[test]
fn speed_limit_drag_and_hover_brake() {
    for engine in ENGINES {
        // UAV 0 at 50 m/s thrusts on: 0.9 * 50 + 30 = 75 > 60, clamped to 60. UAV 1 at 50 m/s
        // hovers: 50 * 0.9 * 0.5 = 22.5.
        let (env, _) = one_step(
            engine,
            2,
            2,
            &[[100.0, 100.0, 50.0, 0.0], [100.0, 700.0, 0.0, 50.0]],
            &[[900.0, 100.0], [900.0, 900.0]],
            &[3, 4],
        );
        let s = env.snapshot();
        near(s.vel[0], 60.0, "clamped speed");
        near(s.pos[0], 160.0, "moved 60 m");
        near(s.vel[3], 22.5, "hover brake");
        near(s.pos[3], 722.5, "hover drift");
    }
}

#[test]
fn safety_buffer_penalty_and_obstacle_crash() {
    for engine in ENGINES {
        // Obstacle (600, 500), r = 80, buffer 50. UAV 0 hovers at rest 110 m from the centre:
        // intrusion (80 + 50 - 110) / 50 = 0.4, R_c = -5 * 0.4 = -2.
        // UAV 1 at (600, 645) moving down at 60 m/s thrusts down: 0.9 * 60 + 30 = 84, clamped
        // to 60: lands at (600, 585), 85 m from the centre, outside the body: no crash;
        // intrusion (130 - 85) / 50 = 0.9, R_c = -4.5.
        let (env, out) = one_step(
            engine,
            2,
            2,
            &[[600.0, 390.0, 0.0, 0.0], [600.0, 645.0, 0.0, -60.0]],
            &[[100.0, 900.0], [900.0, 900.0]],
            &[4, 1],
        );
        let terms = v(&out.terms);
        near(terms[2], -2.0, "buffer penalty of UAV 0");
        near(terms[4 + 2], -4.5, "buffer penalty of UAV 1");
        assert_eq!(env.snapshot().crashed, vec![0.0, 0.0], "{engine:?}");
        // Start at 630: the path ends 70 m from the centre, inside the body: a crash, and the
        // intrusion (130 - 70) / 50 clamps to 1.
        let (env, out) = one_step(
            engine,
            2,
            2,
            &[[600.0, 390.0, 0.0, 0.0], [600.0, 630.0, 0.0, -60.0]],
            &[[100.0, 900.0], [900.0, 900.0]],
            &[4, 1],
        );
        let terms = v(&out.terms);
        near(terms[4 + 2], -100.0 - 5.0, "crash penalty plus full intrusion");
        let s = env.snapshot();
        assert_eq!(s.crashed, vec![0.0, 1.0], "{engine:?}");
        assert_eq!(s.free, vec![1.0, 0.0], "{engine:?}");
        assert_eq!(v1(&out.done), vec![0.0], "one UAV still works: the episode goes on");
    }
}

#[test]
fn uavs_that_swap_places_crash_mid_step() {
    for engine in ENGINES {
        // Head-on at 60 m/s, 60 m apart: the end points are again 60 m apart, but the paths
        // meet halfway through the step.
        let (env, out) = one_step(
            engine,
            2,
            2,
            &[[100.0, 300.0, 60.0, 0.0], [160.0, 300.0, -60.0, 0.0]],
            &[[100.0, 900.0], [900.0, 900.0]],
            &[3, 2],
        );
        // Both crashed (crashed flag of each UAV in the final observation, D = 21).
        let next_obs = v(&out.next_obs);
        assert_eq!((next_obs[5], next_obs[21 + 5]), (1.0, 1.0), "{engine:?}");
        // With no UAV left the episode ended and the environment restarted.
        assert_eq!(env.snapshot().crashed, vec![0.0, 0.0]);
        let reward = v2(&out.reward);
        assert!(reward[0] < -100.0 && reward[1] < -100.0, "{engine:?}: {reward:?}");
        assert_eq!(v1(&out.done), vec![1.0], "no UAV left: terminated");
        assert_eq!(v1(&out.terminated), vec![1.0]);
        for limit in [StepLimit::Bootstrap, StepLimit::Terminal] {
            assert_eq!(v1(&limit.terminal_flags(&out)), vec![1.0], "a termination is a terminal either way");
        }
        let ep = v2(&out.episode);
        assert_eq!(&ep[..2], &[0.0, 2.0], "no task, two crashes");
    }
}

#[test]
fn two_uavs_racing_for_one_task() {
    for engine in ENGINES {
        // Task 0 at (500, 200). UAV 0 from (470, 200) thrusts right and lands on it (path
        // distance 0); UAV 1 from (500, 250) thrusts down to (500, 220) (path distance 20 <= 30).
        // Both claim task 0; the nearer claimant, UAV 0, gets it (eqs. 10-11).
        let (env, out) = one_step(
            engine,
            2,
            2,
            &[[470.0, 200.0, 0.0, 0.0], [500.0, 250.0, 0.0, 0.0]],
            &[[500.0, 200.0], [900.0, 900.0]],
            &[3, 1],
        );
        let s = env.snapshot();
        assert_eq!(s.bound_task, vec![0.0, -1.0], "{engine:?}");
        assert_eq!(s.free, vec![0.0, 1.0]);
        assert_eq!(s.task_open, vec![0.0, 1.0]);
        assert_eq!(&s.vel[..2], &[0.0, 0.0], "a bound UAV holds position");
        let terms = v(&out.terms);
        near(terms[0], 100.0, "R_F to the winner");
        near(terms[1], 0.0, "no distance term once bound");
        near(terms[4], 0.0, "no R_F to the loser");
        // The loser is measured against the only open task: |(500,220)-(900,900)|.
        near(terms[4 + 1], -((400.0f64).powi(2) + 680.0f64.powi(2)).sqrt() / 1000.0, "R_L of UAV 1");
        // They end 20 m apart, inside the 40 m safety distance (crash at 5 m):
        // intrusion (40 - 20) / 35, times the penalty 5, for each working UAV.
        near(terms[2], -5.0 * 20.0 / 35.0, "UAV safety penalty of UAV 0");
        near(terms[4 + 2], -5.0 * 20.0 / 35.0, "UAV safety penalty of UAV 1");
        assert_eq!(v1(&out.done), vec![0.0]);
        // Next step UAV 1 flies right (task 0 is done); the winner ignores its action and stays put.
        let mut env = env;
        let out = env.step(actions(&cpu(), 1, 2, &[0, 3]));
        let s = env.snapshot();
        assert_eq!(&s.pos[..2], &[500.0, 200.0]);
        near(v(&out.terms)[0], 0.0, "R_F is paid once");
    }
}

#[test]
fn termination_and_final_observation() {
    for engine in ENGINES {
        // One UAV, one task 20 m ahead: completing it ends the episode (terminated).
        let (env, out) = one_step(engine, 1, 1, &[[500.0, 180.0, 0.0, 0.0]], &[[500.0, 200.0]], &[0]);
        assert_eq!(v1(&out.done), vec![1.0], "{engine:?}");
        assert_eq!(v1(&out.terminated), vec![1.0]);
        for limit in [StepLimit::Bootstrap, StepLimit::Terminal] {
            assert_eq!(v1(&limit.terminal_flags(&out)), vec![1.0], "a termination is a terminal either way");
        }
        let ep = v2(&out.episode);
        assert_eq!(ep[0], 1.0, "one task completed");
        assert_eq!(ep[3], 1.0, "one step");
        let reward = v2(&out.reward)[0];
        near(ep[4], f64::from(reward), "episode return = the single step's reward");
        // next_obs is the final state (UAV bound: working flag 0), obs the new episode's start.
        let next_obs = v(&out.next_obs);
        let obs = v(&out.obs);
        assert_eq!(next_obs[4], 0.0, "bound UAV is no longer working");
        assert_eq!(obs[4], 1.0, "the new episode starts working");
        assert_eq!(*obs.last().unwrap(), 0.0, "the new episode is at step 0");
        let s = env.snapshot();
        assert_eq!(s.resets, vec![1]);
        assert_eq!(s.steps, vec![0.0]);
    }
}

#[test]
fn step_limit_truncates() {
    for engine in ENGINES {
        let cfg = hand_config(2, 2);
        let mut env = batch(&cfg, 1, 7, engine);
        let mut s = hand_state(
            &env,
            &[[100.0, 100.0, 0.0, 0.0], [900.0, 100.0, 0.0, 0.0]],
            &[[100.0, 900.0], [900.0, 900.0]],
            [500.0, 500.0, 80.0],
        );
        s.steps[0] = 34.0;
        env.load(s);
        let out = env.step(actions(&cpu(), 1, 2, &[4, 4]));
        assert_eq!(v1(&out.done), vec![1.0], "{engine:?}");
        assert_eq!(v1(&out.terminated), vec![0.0], "the step limit truncates, it does not terminate");
        assert_eq!(v2(&out.episode)[3], 35.0);
        // What a transition stores: bootstrapped through by default, a terminal when asked.
        assert_eq!(v1(&StepLimit::Bootstrap.terminal_flags(&out)), vec![0.0]);
        assert_eq!(v1(&StepLimit::Terminal.terminal_flags(&out)), vec![1.0]);
    }
}

#[test]
fn one_env_resets_while_the_other_goes_on() {
    for engine in ENGINES {
        let mut cfg = hand_config(1, 1);
        cfg.scenario.layout = uav_marl::env::LayoutMode::Random;
        let mut env = batch(&cfg, 2, 11, engine);
        let mut s = env.snapshot();
        // Env 0: the UAV sits 20 m below its task; env 1: its UAV is far from its task.
        s.pos[..2].copy_from_slice(&[500.0, 180.0]);
        s.task_pos[..2].copy_from_slice(&[500.0, 200.0]);
        s.obstacles[..3].copy_from_slice(&[800.0, 800.0, 60.0]);
        s.pos[2..4].copy_from_slice(&[100.0, 100.0]);
        s.task_pos[2..4].copy_from_slice(&[900.0, 900.0]);
        s.obstacles[3..6].copy_from_slice(&[500.0, 500.0, 60.0]);
        s.steps = vec![5.0, 5.0];
        env.load(s);
        let out = env.step(actions(&cpu(), 2, 1, &[0, 3]));
        assert_eq!(v1(&out.done), vec![1.0, 0.0], "{engine:?}");
        let s = env.snapshot();
        assert_eq!(s.steps, vec![0.0, 6.0]);
        assert_eq!(s.resets, vec![1, 0]);
        // Env 0 restarted at reset 1 of its layout stream; env 1 moved on.
        let layout = uav_marl::env::Layout::sample(env.params(), 11, 0, 1).unwrap();
        assert_eq!(&s.pos[..2], &layout.uavs[0]);
        assert_eq!(&s.task_pos[..2], &layout.tasks[0]);
        assert_eq!(&s.pos[2..4], &[130.0, 100.0]);
        assert_eq!(s.task_open, vec![1.0, 1.0]);
    }
}

#[test]
fn episode_energy_is_the_sum_of_slot_energies() {
    for engine in ENGINES {
        // One UAV from (500, 100) at rest flies "front" toward its task at (500, 300):
        // speeds 30, 57, 81.3 -> 60, 84 -> 60; end points y = 130, 187, 247, 307; the fourth
        // step's path passes the task, which ends the episode. Base station at the origin.
        let cfg = hand_config(1, 1);
        let mut env = batch(&cfg, 1, 7, engine);
        let s = hand_state(&env, &[[500.0, 100.0, 0.0, 0.0]], &[[500.0, 300.0]], [600.0, 500.0, 80.0]);
        env.load(s);
        let mut energy = 0.0;
        for (step, y) in [130.0, 187.0, 247.0, 307.0].into_iter().enumerate() {
            let out = env.step(actions(&cpu(), 1, 1, &[0]));
            near(v(&out.terms)[3], friis_w(500.0, y), &format!("{engine:?} E_com of slot {step}"));
            energy += friis_w(500.0, y);
            let done = v1(&out.done)[0];
            assert_eq!(done, f32::from(step == 3), "{engine:?}: ends at the fourth step");
            if step == 3 {
                let ep = v2(&out.episode);
                near(ep[2], energy, "episode energy E_com-i = sum_n P_T[n] delta (eq. 6)");
                assert_eq!((ep[0], ep[3]), (1.0, 4.0));
            }
        }
    }
}

/// `hand_config(2, 2)` with `reward.kind = kind`.
fn kind_config(kind: RewardKind) -> Config {
    let mut cfg = hand_config(2, 2);
    cfg.reward.kind = kind;
    cfg
}

/// One step under `kind` of two UAVs at rest, with tasks at (400, 100) and (130, 700): UAV 0
/// from `(x, 100)` thrusts right (30 m), UAV 1 hovers at (900, 900).
fn thrust_right_from(engine: Engine, kind: RewardKind, x: f32) -> (BatchedEnv, StepOutput) {
    one_step_with(
        engine,
        &kind_config(kind),
        &[[x, 100.0, 0.0, 0.0], [900.0, 900.0, 0.0, 0.0]],
        &[[400.0, 100.0], [130.0, 700.0]],
        &[3, 4],
    )
}

#[test]
fn coverage_reward_pays_every_uav_for_the_team() {
    for engine in ENGINES {
        // The scene of `move_distance_reward_and_friis_energy`: UAV 0 moves to (130, 100), UAV 1
        // hovers at (900, 900). Task 0 at (400, 100) is nearest to UAV 0 (270 m; UAV 1: 943 m),
        // task 1 at (130, 700) too (600 m; UAV 1: 796 m): covered 870 m, over L = 1000 m and
        // N = 2 UAVs, paid to both, though UAV 1 is nearest to no task.
        let (_, out) = thrust_right_from(engine, RewardKind::Coverage, 100.0);
        let terms = v(&out.terms);
        for i in 0..2 {
            near(terms[4 * i], 0.0, &format!("{engine:?} R_F of UAV {i}"));
            near(terms[4 * i + 1], -0.435, &format!("{engine:?} R_L of UAV {i}"));
        }
        near(v2(&out.reward)[1], -0.435 - 100.0 * friis_w(900.0, 900.0), "total of UAV 1");
        // UAV 0 from (375, 100) thrusts through task 0: the completion's 100 is shared, 50 each,
        // and only task 1 is left, covered by the one working UAV: |(900,900)-(130,700)| = 795.6 m.
        let (env, out) = thrust_right_from(engine, RewardKind::Coverage, 375.0);
        assert_eq!(env.snapshot().task_open, vec![0.0, 1.0], "{engine:?}");
        let terms = v(&out.terms);
        let covered = (770.0f64.powi(2) + 200.0f64.powi(2)).sqrt() / 1000.0;
        for i in 0..2 {
            near(terms[4 * i], 50.0, &format!("{engine:?} shared R_F of UAV {i}"));
            near(terms[4 * i + 1], -covered / 2.0, &format!("{engine:?} R_L of UAV {i}"));
        }
    }
}

#[test]
fn assignment_reward_is_shaping_toward_the_matched_task() {
    let cfg = kind_config(RewardKind::Assignment);
    for engine in ENGINES {
        // Before the step the greedy matching gives UAV 0 task 0 (300 m, the closest pair) and
        // UAV 1 task 1 (796 m); after it UAV 0 is 270 m from task 0. R_L = 0.99 Phi' - Phi with
        // Phi = -distance / L.
        let (_, out) = thrust_right_from(engine, RewardKind::Assignment, 100.0);
        let terms = v(&out.terms);
        let d1 = (770.0f64.powi(2) + 200.0f64.powi(2)).sqrt() / 1000.0;
        near(terms[1], 0.99 * -0.27 + 0.3, &format!("{engine:?} R_L of UAV 0"));
        near(terms[4 + 1], 0.99 * -d1 + d1, &format!("{engine:?} R_L of UAV 1"));
        // Both UAVs are nearest to task 0 (50 m and 150 m); the matching gives it to UAV 0 and
        // task 1 (500 m away) to UAV 1, whose potential is then -0.5 (the nearest task's
        // distance, 150 m, would give -0.15). Both hover at rest: R_L = -0.01 Phi.
        let (_, out) = one_step_with(
            engine,
            &cfg,
            &[[100.0, 100.0, 0.0, 0.0], [300.0, 100.0, 0.0, 0.0]],
            &[[150.0, 100.0], [300.0, 600.0]],
            &[4, 4],
        );
        let terms = v(&out.terms);
        near(terms[1], 0.01 * 0.05, &format!("{engine:?} R_L of UAV 0, matched at 50 m"));
        near(terms[4 + 1], 0.01 * 0.5, &format!("{engine:?} R_L of UAV 1, matched at 500 m"));
        // UAV 0 from (375, 100) completes task 0: its potential goes from -25/1000 to 0 (it no
        // longer works), so R_L = +0.025 beside R_F = 100, paid to it alone.
        let (_, out) = thrust_right_from(engine, RewardKind::Assignment, 375.0);
        let terms = v(&out.terms);
        near(terms[0], 100.0, &format!("{engine:?} R_F of UAV 0"));
        near(terms[1], 0.025, &format!("{engine:?} R_L of UAV 0"));
        near(terms[4], 0.0, &format!("{engine:?} R_F of UAV 1"));
    }
}

#[test]
fn assignment_shaping_telescopes_over_an_episode() {
    // With shaping discount 1, a UAV's R_L summed over an episode is Phi(s_T) - Phi(s_0), and
    // Phi(s_T) = 0 once every task is done: the sum is its matched distance at the start / L,
    // whatever the route (here the oracle's, past the obstacle).
    use uav_marl::env::kernels::cpu_step::greedy_match_dist;
    use uav_marl::oracle::{OraclePolicy, Policy};
    let mut cfg = Config::paper();
    cfg.reward.kind = RewardKind::Assignment;
    cfg.reward.shaping_discount = 1.0;
    for engine in ENGINES {
        let mut env = batch(&cfg, 1, 3, engine);
        let s0 = env.snapshot();
        let mut d0 = vec![0.0; 3];
        greedy_match_dist(&s0.pos, &s0.free, &s0.task_pos, &s0.task_open, &mut Vec::new(), &mut d0);
        let mut sums = [0.0f64; 3];
        let mut obs = env.observe();
        for t in 0..35 {
            let out = env.step(OraclePolicy.act(&env, &obs));
            obs = out.obs.clone();
            let terms = v(&out.terms);
            for (i, sum) in sums.iter_mut().enumerate() {
                *sum += f64::from(terms[4 * i + 1]);
            }
            if v1(&out.done)[0] == 1.0 {
                assert_eq!(v2(&out.episode)[0], 3.0, "{engine:?}: the oracle completes every task (step {t})");
                break;
            }
        }
        for i in 0..3 {
            let expect = f64::from(d0[i]) / 1000.0;
            assert!(expect > 0.05, "UAV {i} starts away from its task");
            assert!((sums[i] - expect).abs() < 1e-4, "{engine:?} UAV {i}: sum of R_L {} vs {expect}", sums[i]);
        }
    }
}

/// Every observation value lies inside `EnvParams::obs_bounds` (the Python package's
/// `observation_space`), on both engines and every parity shape, over random flights that
/// reach the speed limit, the arena's walls and auto-resets. A speed capped to the limit along
/// one axis once read 1.0000001 against a bound of 1.
#[test]
fn observations_stay_within_their_bounds() {
    for (name, cfg) in parity_configs() {
        let p = cfg.env_params().unwrap();
        let (low, high) = p.obs_bounds();
        let d = p.obs_dim();
        assert_eq!((low.len(), high.len()), (d, d), "{name}: one bound pair per observation value");
        for engine in ENGINES {
            let (e, n) = (32, p.n_uavs);
            let mut env = batch(&cfg, e, 11, engine);
            let mut rng = uav_marl::rng::SplitMix64::new(5);
            let mut checked = 0usize;
            for step in 0..150 {
                // Half of the UAVs hold one thrust direction for 12 steps: the speed limit along
                // an axis and the walls are reached, not only random jitter.
                let a: Vec<i64> = (0..e * n)
                    .map(|i| if i % 2 == 0 { ((i / 2 + step / 12) % 4) as i64 } else { i64::from(rng.below(5)) })
                    .collect();
                let out = env.step(actions(&cpu(), e, n, &a));
                for obs in [v(&out.obs), v(&out.next_obs)] {
                    for (i, x) in obs.iter().enumerate() {
                        let c = i % d;
                        assert!(
                            (low[c]..=high[c]).contains(x),
                            "{name} {engine:?}, step {step}: value {c} of the observation is {x}, outside [{}, {}]",
                            low[c],
                            high[c]
                        );
                    }
                    checked += obs.len();
                }
            }
            assert_eq!(checked, 150 * 2 * e * n * d);
        }
    }
}
