//! Shared helpers for the integration tests.
#![allow(dead_code)] // each test binary uses a different subset

use burn::tensor::{Device, Int, Tensor, TensorData};
use uav_marl::config::Config;
use uav_marl::env::LayoutMode;
use uav_marl::env::{BatchedEnv, Engine, HostState, StepOutput};
use uav_marl::rng::SplitMix64;

pub mod updates;

/// The CPU backends of this build (ndarray, and flex where built in).
pub fn cpu_devices() -> Vec<(&'static str, Device)> {
    let mut devices = vec![("ndarray", cpu())];
    if let Ok(flex) = uav_marl::backend::BackendKind::Flex.device() {
        devices.push(("flex", flex));
    }
    devices
}

/// One wgpu test at a time in a test binary: hold the guard for the whole test. A binary's
/// tests run in parallel threads on one wgpu device, and where wgpu runs on GL (no Vulkan
/// driver) its context lock times out under load ("Could not lock adapter context. This is
/// most-likely a deadlock.") while another thread's long submission holds it.
pub fn wgpu_turn() -> std::sync::MutexGuard<'static, ()> {
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TURN.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The CPU test device.
#[allow(deprecated)]
pub fn cpu() -> Device {
    Device::ndarray()
}

/// The paper config with a fixed layout of `n` UAVs, `m` tasks and one obstacle, for hand-made states.
pub fn hand_config(n: usize, m: usize) -> Config {
    let mut cfg = Config::paper();
    cfg.scenario.uavs = n;
    cfg.scenario.tasks = m;
    cfg.scenario.layout = LayoutMode::Fixed;
    cfg.fixed_layout.uav_starts = (0..n).map(|i| [100.0 + 100.0 * i as f32, 50.0]).collect();
    cfg.fixed_layout.tasks = (0..m).map(|j| [100.0 + 200.0 * j as f32, 900.0]).collect();
    cfg.fixed_layout.obstacles = vec![[600.0, 500.0, 80.0]];
    cfg.fixed_layout.base = [0.0, 0.0];
    cfg
}

/// A one-environment state: UAVs `(x, y, vx, vy)`, tasks `(x, y)`, one obstacle, base at the origin.
pub fn hand_state(env: &BatchedEnv, uavs: &[[f32; 4]], tasks: &[[f32; 2]], obstacle: [f32; 3]) -> HostState {
    let mut s = env.snapshot();
    assert_eq!(s.n_envs, 1);
    for (i, u) in uavs.iter().enumerate() {
        s.pos[2 * i..2 * i + 2].copy_from_slice(&u[..2]);
        s.vel[2 * i..2 * i + 2].copy_from_slice(&u[2..]);
        s.free[i] = 1.0;
        s.crashed[i] = 0.0;
    }
    for (j, t) in tasks.iter().enumerate() {
        s.task_pos[2 * j..2 * j + 2].copy_from_slice(t);
        s.task_open[j] = 1.0;
    }
    s.obstacles.copy_from_slice(&obstacle);
    s.base.copy_from_slice(&[0.0, 0.0]);
    s
}

/// Actions tensor `[E, N]` from a flat list.
pub fn actions(device: &Device, e: usize, n: usize, a: &[i64]) -> Tensor<2, Int> {
    Tensor::from_data(TensorData::new(a.to_vec(), [e, n]), device)
}

/// Seeded host-random actions `[E, N]`.
pub fn random_actions(rng: &mut SplitMix64, device: &Device, e: usize, n: usize) -> Tensor<2, Int> {
    let a: Vec<i64> = (0..e * n).map(|_| i64::from(rng.below(5))).collect();
    actions(device, e, n, &a)
}

/// All outputs of a step as host vectors, in a fixed order.
pub fn flat(out: &StepOutput) -> Vec<Vec<f32>> {
    vec![
        out.obs.clone().try_into_vec_as::<f32>().unwrap(),
        out.next_obs.clone().try_into_vec_as::<f32>().unwrap(),
        out.reward.clone().try_into_vec_as::<f32>().unwrap(),
        out.terms.clone().try_into_vec_as::<f32>().unwrap(),
        out.done.clone().try_into_vec_as::<f32>().unwrap(),
        out.terminated.clone().try_into_vec_as::<f32>().unwrap(),
        out.episode.clone().try_into_vec_as::<f32>().unwrap(),
    ]
}

/// Asserts two step outputs agree within `tol` (absolute, scaled by magnitude above 1).
pub fn assert_close(a: &[Vec<f32>], b: &[Vec<f32>], tol: f32, what: &str) {
    const NAMES: [&str; 7] = ["obs", "next_obs", "reward", "terms", "done", "terminated", "episode"];
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x.len(), y.len(), "{what}: {} lengths differ", NAMES[k]);
        for (i, (u, v)) in x.iter().zip(y).enumerate() {
            let scale = u.abs().max(v.abs()).max(1.0);
            assert!((u - v).abs() <= tol * scale, "{what}: {}[{i}] differs: {u} vs {v}", NAMES[k]);
        }
    }
}

/// Builds a batch on the CPU test device.
pub fn batch(cfg: &Config, e: usize, seed: u64, engine: Engine) -> BatchedEnv {
    BatchedEnv::new(&cfg.env_params().unwrap(), e, seed, &cpu(), engine).expect("valid test config")
}

/// The shapes the engines are checked on against the tensor-op reference: the paper scenario, a
/// larger one (5 UAVs, 4 tasks, 2 obstacles), the large team of `configs/large.toml` (10 UAVs,
/// 10 tasks, 4 obstacles), two UAVs and the smallest (1 UAV, 1 task, no obstacle).
pub fn parity_configs() -> Vec<(&'static str, Config)> {
    let mut big = Config::paper();
    big.scenario.uavs = 5;
    big.scenario.tasks = 4;
    big.scenario.obstacles = 2;
    let mut lone = Config::paper();
    lone.scenario.uavs = 1;
    lone.scenario.tasks = 1;
    lone.scenario.obstacles = 0;
    let mut pair = Config::paper();
    pair.scenario.uavs = 2;
    pair.scenario.tasks = 2;
    let mut neighbours = big.clone();
    neighbours.sensing.neighbour_state = true;
    vec![
        ("paper", Config::paper()),
        ("5x4x2", big),
        ("5x4x2 neighbour state", neighbours),
        ("10x10x4", large()),
        ("2x2x1", pair),
        ("1x1x0", lone),
    ]
}

/// `configs/large.toml`: 10 UAVs, 10 tasks, 4 obstacles.
pub fn large() -> Config {
    Config::from_file(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/large.toml"))).unwrap()
}

/// Writes the small scenario with a training schedule of seconds (16 envs, batch 64, 300
/// warm-up transitions, a row and a checkpoint every 100 episodes; MAPPO and IPPO on the same
/// 16 envs with rollouts of 8 steps in 2 minibatches) into `dir/tiny.toml`.
pub fn tiny_config(dir: &std::path::Path) -> std::path::PathBuf {
    let smoke = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml")).unwrap();
    let path = dir.join("tiny.toml");
    let train = "[train]\nenvs = 16\nbatch_size = 64\nwarmup_transitions = 300\nbuffer_capacity = 5000\n\
                 log_every_episodes = 100\ncheckpoint_every_episodes = 100\n\
                 [ppo]\nenvs = 0\nrollout_steps = 8\nminibatches = 2\n";
    std::fs::write(&path, format!("{smoke}\n{train}")).unwrap();
    path
}

/// Checks what marl-eval's `data_process_pipeline` relies on in a `results.json` or
/// `references.json` written by `compare` or `sweep merge`, and returns the algorithm names:
/// one environment and task; per run, steps `step_0..step_k` each with an integer
/// `step_count` and exactly the metrics of `absolute_metrics` (lists of numbers), at least
/// one step per run.
pub fn check_marl_eval(path: &std::path::Path) -> Vec<String> {
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let envs = doc.as_object().unwrap();
    assert_eq!(envs.len(), 1, "one environment");
    let tasks = envs["uav_marl"].as_object().unwrap();
    assert_eq!(tasks.len(), 1, "one task");
    let algos = tasks.values().next().unwrap().as_object().unwrap();
    for (algo, runs) in algos {
        for (run, body) in runs.as_object().unwrap() {
            assert!(run.starts_with("run_"), "{algo} {run}");
            let body = body.as_object().unwrap();
            let absolute = body["absolute_metrics"].as_object().unwrap();
            let names: Vec<&String> = absolute.keys().collect();
            assert_eq!(names.len(), uav_marl::compare::MARL_EVAL_METRICS.len(), "{algo} {run}: {names:?}");
            for (name, values) in absolute {
                let values = values.as_array().unwrap();
                assert!(!values.is_empty() && values.iter().all(|v| v.is_f64()), "{algo} {run} {name}");
            }
            let n_steps = body.len() - 1;
            assert!(n_steps > 0, "{algo} {run}: no steps");
            for k in 0..n_steps {
                let step = body[&format!("step_{k}")].as_object().unwrap();
                assert!(step["step_count"].is_u64(), "{algo} {run} step_{k}");
                let mut metrics: Vec<&String> = step.keys().filter(|k| *k != "step_count").collect();
                metrics.sort();
                let mut want = names.clone();
                want.sort();
                assert_eq!(metrics, want, "{algo} {run} step_{k}: the same metrics as absolute_metrics");
                assert!(step.values().all(|v| v.is_u64() || v.as_array().is_some_and(|a| a.len() == 1)));
            }
        }
    }
    algos.keys().cloned().collect()
}

/// Options of a quiet run of `cfg` into `out`: `episodes` episodes of seed `seed` on `engine`,
/// `eval_episodes` test episodes, no renderings or MCAP.
pub fn run_options(
    cfg: &Config,
    out: &std::path::Path,
    seed: u64,
    episodes: usize,
    eval_episodes: usize,
    engine: Engine,
) -> uav_marl::run::RunOptions {
    uav_marl::run::RunOptions {
        cfg: cfg.clone(),
        out: out.to_path_buf(),
        resume: false,
        init_from: None,
        episodes,
        seed,
        engine,
        eval_episodes,
        render_at: vec![],
        mcap_every: None,
        mcap_episodes: 1,
        progress: false,
        profile: false,
    }
}
