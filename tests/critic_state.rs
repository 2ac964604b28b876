//! The entity state of the centralized critics, by hand: each UAV, task, obstacle, the base
//! station and the step once, from the observations and the layout rows, on both engines, and
//! each UAV's own observation beside it.

mod common;

use common::*;
use uav_marl::algo::critic_state::{CriticState, StateView};
use uav_marl::env::Engine;

#[test]
fn entity_state_equals_the_scene_by_hand() {
    // Two UAVs at (100, 50) and (200, 50), tasks at (100, 900) and (300, 900), the obstacle
    // (600, 500) of radius 80 with its 50 m buffer, the base at the origin, L = 1000 m.
    let cfg = hand_config(2, 2);
    let p = cfg.env_params().unwrap();
    let view = StateView::new(CriticState::Entities, &p);
    // The shared part, and each UAV's own observation beside it.
    assert_eq!(view.dim(), 6 * 2 + 3 * 2 + 3 + 3 + p.obs_dim());
    assert_eq!(StateView::new(CriticState::Observations, &p).dim(), 2 * p.obs_dim());
    #[rustfmt::skip]
    let start = [
        0.1, 0.05, 0.0, 0.0, 1.0, 0.0,   0.2, 0.05, 0.0, 0.0, 1.0, 0.0, // UAVs
        0.1, 0.9, 0.3, 0.9,   1.0, 1.0, // task positions, open flags
        0.6, 0.5, 0.13,   0.0, 0.0,   0.0, // obstacle with its keep-out radius, base, step
    ];
    for engine in [Engine::Fused, Engine::Tensor] {
        let mut env = batch(&cfg, 1, 0, engine);
        let state = view.of(&env.observe(), Some(&env.layouts())).try_into_vec_as::<f32>().unwrap();
        let diff = state.iter().zip(&start).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(diff < 1e-6, "{engine:?}: {state:?}");
        let per_uav = view.per_uav(&env.observe(), Some(&env.layouts()), 1);
        assert_eq!(per_uav.dims(), [2, 1, view.dim()]);
        let per_uav = per_uav.try_into_vec_as::<f32>().unwrap();
        let obs = env.observe().try_into_vec_as::<f32>().unwrap();
        for i in 0..2 {
            let row = &per_uav[i * view.dim()..(i + 1) * view.dim()];
            assert_eq!(&row[..24], &state[..], "UAV {i}: the shared part");
            assert_eq!(&row[24..], &obs[i * p.obs_dim()..(i + 1) * p.obs_dim()], "UAV {i}: its own observation");
        }
        // After a step forward: positions, velocities and the step from the new state.
        let layout = env.layouts();
        let out = env.step(actions(&cpu(), 1, 2, &[0, 0]));
        let after = env.snapshot();
        let state = view.of(&out.next_obs, Some(&layout)).try_into_vec_as::<f32>().unwrap();
        for i in 0..2 {
            let want = [
                after.pos[2 * i] / 1000.0,
                after.pos[2 * i + 1] / 1000.0,
                after.vel[2 * i] / p.max_speed,
                after.vel[2 * i + 1] / p.max_speed,
            ];
            for (c, w) in want.iter().enumerate() {
                assert!((state[6 * i + c] - w).abs() < 1e-6, "{engine:?} UAV {i} value {c}: {state:?}");
            }
            assert!(after.vel[2 * i + 1] > 0.0, "the UAVs moved forward");
        }
        assert!((state[23] - 1.0 / 35.0).abs() < 1e-6, "step 1 of 35: {}", state[23]);
        let still = state[12..23].iter().zip(&start[12..23]).all(|(a, b)| (a - b).abs() < 1e-6);
        assert!(still, "{engine:?}: the static scene and the open tasks: {state:?}");
    }
}

/// What MAPPO's attention critic reads (`ppo.critic = "attention"`), by hand: each UAV's own
/// observation, then the other UAV (offset / L, velocity / v_max, working and alive flags), then
/// the obstacle (offset / L, keep-out radius / L, flag), on both engines.
#[test]
fn value_inputs_are_each_uavs_scene_by_hand() {
    // Two UAVs at (100, 50) and (200, 50), the obstacle (600, 500) of radius 80 with its 50 m
    // buffer, L = 1000 m.
    let cfg = hand_config(2, 2);
    let p = cfg.env_params().unwrap();
    let view = StateView::new(CriticState::Observations, &p);
    let d = p.obs_dim();
    let others = uav_marl::algo::nets::others_index(2, &cpu());
    #[rustfmt::skip]
    let scene = [
        [0.1, 0.0, 0.0, 0.0, 1.0, 1.0,   0.5, 0.45, 0.13, 1.0], // UAV 0: UAV 1, the obstacle
        [-0.1, 0.0, 0.0, 0.0, 1.0, 1.0,   0.4, 0.45, 0.13, 1.0], // UAV 1: UAV 0, the obstacle
    ];
    for engine in [Engine::Fused, Engine::Tensor] {
        let env = batch(&cfg, 1, 0, engine);
        let x = view.value_inputs(&env.observe(), &env.layouts(), &others);
        assert_eq!(x.dims(), [2, 1, d + 6 + 4]);
        let x = x.try_into_vec_as::<f32>().unwrap();
        let obs = env.observe().try_into_vec_as::<f32>().unwrap();
        for i in 0..2 {
            let row = &x[i * (d + 10)..(i + 1) * (d + 10)];
            assert_eq!(&row[..d], &obs[i * d..(i + 1) * d], "{engine:?} UAV {i}: its own observation");
            let diff = row[d..].iter().zip(&scene[i]).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
            assert!(diff < 1e-6, "{engine:?} UAV {i}: {:?}", &row[d..]);
        }
    }
}
