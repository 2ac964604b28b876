//! Short trainings of MA-SAC and the baselines on the small scenario beat the random policy by a
//! clear margin.

mod common;

use common::*;
use uav_marl::algo::Algorithm;
use uav_marl::algo::Learner;
use uav_marl::checkpoint::Resume;
use uav_marl::config::Config;
use uav_marl::env::Engine;
use uav_marl::eval::{evaluate, test_seed};
use uav_marl::oracle::RandomPolicy;
use uav_marl::train::{Greedy, LogRow, SoloSink, Spec, train};

/// A fresh learner for seed 0 on the CPU backend.
fn fresh(cfg: &Config) -> Resume {
    Resume::fresh(cfg, &[0], &cpu()).unwrap()
}

fn smoke() -> Config {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml")).unwrap();
    Config::from_toml_str(&text, "smoke").unwrap()
}

/// Trains `algo` for `episodes` on the small scenario (ndarray) and returns its evaluated
/// completion rate and return beside the random policy's, on 500 test episodes.
fn train_and_compare(cfg: &Config, episodes: usize) -> (f64, f64, f64, f64) {
    let device = cpu();
    device.seed(0);
    let mut rows: Vec<LogRow> = Vec::new();
    let dir = tempfile::tempdir().unwrap();
    let on_row = |r: &LogRow, l: &dyn Learner| {
        assert_eq!(l.algorithm(), cfg.algorithm);
        rows.push(r.clone());
        Ok(())
    };
    let mut sink = SoloSink { dir: Some(dir.path()), seed: 0, on_row };
    let learner = train(
        &Spec { cfg, seeds: &[0], device: &device, engine: Engine::Fused, episodes, progress: false },
        fresh(cfg),
        &mut sink,
    )
    .unwrap();
    assert!(rows.len() >= episodes / cfg.train.log_every_episodes, "a row per log interval: {}", rows.len());
    assert!(rows.last().unwrap().episodes >= episodes as u64);
    assert!(rows.iter().skip(1).all(|r| r.critic_loss.is_finite()));
    let meta = std::fs::read_to_string(dir.path().join("checkpoint/meta.json")).unwrap();
    assert!(meta.contains(&format!("\"episodes\":{}", rows.last().unwrap().episodes)), "{meta}");
    assert!(meta.contains(&format!("\"algorithm\":\"{}\"", cfg.algorithm.name())), "{meta}");
    assert!(!dir.path().join("checkpoint.tmp").exists());
    let mut env = batch(cfg, 100, test_seed(0), Engine::Fused);
    let trained = evaluate(&mut env, &mut Greedy(learner.as_ref()), 500, false).unwrap().metrics;
    let mut env = batch(cfg, 100, test_seed(0), Engine::Fused);
    let random = evaluate(&mut env, &mut RandomPolicy, 500, false).unwrap().metrics;
    eprintln!("{}: trained {trained:?}\nrandom: {random:?}", cfg.algorithm.name());
    (trained.completion_rate, trained.mean_return, random.completion_rate, random.mean_return)
}

/// The small scenario with a short off-policy schedule.
fn short(algo: Algorithm) -> Config {
    let mut cfg = smoke();
    cfg.algorithm = algo;
    cfg.train.envs = 32;
    cfg.train.batch_size = 256;
    cfg.train.warmup_transitions = 2000;
    cfg.train.updates_per_step = 2;
    cfg.train.buffer_capacity = 100_000;
    cfg.train.log_every_episodes = 1000;
    cfg
}

/// Each algorithm's short training beats the random policy by a clear margin. One test runs
/// them one after another: the backend's random stream is shared by a process's threads, so
/// parallel trainings would not be reproducible.
#[test]
fn short_trainings_beat_random() {
    let mut masac = short(Algorithm::Masac);
    masac.masac.tau = 0.01;
    // Faster targets than the 50,000-episode defaults, for runs of a few thousand episodes.
    let mut maddpg = short(Algorithm::Maddpg);
    maddpg.maddpg.tau = 0.01;
    let mut vdn = short(Algorithm::Vdn);
    // The short schedule's pace instead of VDN's own (batches of 1,024, 2 per step).
    (vdn.vdn.batch_size, vdn.vdn.updates_per_step, vdn.vdn.buffer_capacity) = (0, 0, 0);
    vdn.vdn.lr = 1e-3;
    vdn.vdn.epsilon_decay_transitions = 60_000;
    // On-policy: many cheap updates on small rollouts (16 envs x 8 steps), no replay.
    let mut coma = short(Algorithm::Coma);
    coma.train.envs = 16;
    // MA-SAC's critics on the entity state instead of the concatenated observations.
    let mut entities = masac.clone();
    entities.train.critic_state = uav_marl::algo::critic_state::CriticState::Entities;
    // MA-SAC imitating the oracle (DAgger) for the whole short run: 0.45 here against 0.08.
    let mut imitating = short(Algorithm::Masac);
    imitating.train.imitation_episodes = 1500;
    // MA-SAC with the entity-attention actor and critics (tests at 0.795 after 4,000 episodes
    // in a trial run; the attention actor with MLP critics got 0.36 at 5,000).
    let mut attention = masac.clone();
    attention.masac.actor = uav_marl::algo::mlp_or_attention::NetKind::Attention;
    attention.masac.critic = uav_marl::algo::mlp_or_attention::NetKind::Attention;
    // MAPPO on 256 environments in rollouts of 4 steps (the paper scenario's 1,024 envs would
    // finish the short run in a few updates).
    let mut mappo = short(Algorithm::Mappo);
    mappo.ppo.envs = 256;
    let mut failures = Vec::new();
    let runs = [
        (masac, 5000),
        (entities, 5000),
        (maddpg, 5000),
        (vdn, 8000),
        (coma, 40_000),
        (imitating, 1500),
        (attention, 2500),
        (mappo, 15_000),
    ];
    for (cfg, episodes) in runs {
        let (completion, ret, random_completion, random_ret) = train_and_compare(&cfg, episodes);
        if !(completion >= random_completion + 0.1 && ret > random_ret) {
            failures.push(format!(
                "{}: completion {completion} return {ret} vs random {random_completion} / {random_ret}",
                cfg.algorithm.name()
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn divergence_stops_training_and_keeps_the_last_good_checkpoint() {
    let mut cfg = smoke();
    cfg.train.envs = 16;
    cfg.train.batch_size = 64;
    // Updates start after about 130 episodes; the checkpoint at 100 is written before them.
    cfg.train.warmup_transitions = 2000;
    cfg.train.buffer_capacity = 10_000;
    cfg.train.log_every_episodes = 100;
    cfg.train.checkpoint_every_episodes = 100;
    // Distance terms of 1e30 per step: the squared TD errors overflow f32 at the first update.
    cfg.reward.distance_weight = 1e30;
    let device = cpu();
    device.seed(0);
    let dir = tempfile::tempdir().unwrap();
    let mut sink = SoloSink { dir: Some(dir.path()), seed: 0, on_row: |_: &LogRow, _: &dyn Learner| Ok(()) };
    let err = train(
        &Spec { cfg: &cfg, seeds: &[0], device: &device, engine: Engine::Fused, episodes: 1000, progress: false },
        fresh(&cfg),
        &mut sink,
    )
    .err()
    .unwrap();
    let msg = format!("{err:#}");
    assert!(msg.contains("training diverged") && msg.contains("last good checkpoint"), "{msg}");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("checkpoint/meta.json")).unwrap()).unwrap();
    assert_eq!(meta["updates"], 0, "the kept checkpoint predates the blow-up: {meta}");
}

#[test]
fn a_single_uav_trains_too() {
    let mut cfg = smoke();
    cfg.scenario.uavs = 1;
    cfg.scenario.tasks = 1;
    cfg.fixed_layout.uav_starts.truncate(1);
    cfg.fixed_layout.tasks.truncate(1);
    cfg.train.envs = 8;
    cfg.train.batch_size = 32;
    cfg.train.warmup_transitions = 100;
    cfg.train.buffer_capacity = 2000;
    cfg.train.log_every_episodes = 50;
    let device = cpu();
    let mut rows = 0;
    let on_row = |r: &LogRow, _: &dyn Learner| {
        rows += 1;
        assert!(r.updates == 0 || r.critic_loss.is_finite());
        Ok(())
    };
    train(
        &Spec { cfg: &cfg, seeds: &[0], device: &device, engine: Engine::Fused, episodes: 100, progress: false },
        fresh(&cfg),
        &mut SoloSink { dir: None, seed: 0, on_row },
    )
    .unwrap();
    assert!(rows >= 2);
}

#[test]
fn a_kill_mid_write_leaves_a_resumable_log_and_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    // A torn last row (no newline, too few values) is dropped on resume, an error otherwise.
    let csv = dir.path().join("metrics.csv");
    let row = |k: u64| format!("{},100,1,1,0,0,0,0.5,0,0.2,1,1,0.5,{},{},0.05,NaN,{}", k * 100, k, k, k * 3500);
    std::fs::write(&csv, format!("{}\n{}\n{}\n300,100,1,", LogRow::CSV_HEADER, row(1), row(2))).unwrap();
    assert!(uav_marl::log::metrics::read_csv(&csv).is_err());
    let rows = uav_marl::log::metrics::read_csv_for_resume(&csv).unwrap();
    assert_eq!(rows.iter().map(|r| r.episodes).collect::<Vec<_>>(), [100, 200]);
    assert_eq!((rows[0].epsilon, rows[1].env_steps), (0.05, 7000.0));
    // A log of the older layout (no epsilon and q_mean columns) still reads, those as NaN;
    // a row of the newer layout under its header does not.
    let old_row = |k: u64| format!("{},100,1,1,0,0,0,0.5,0,0.2,1,1,0.5,{},{}", k * 100, k, k);
    std::fs::write(&csv, format!("{}\n{}\n{}\n", LogRow::CSV_HEADER_V1, old_row(1), old_row(2))).unwrap();
    let rows = uav_marl::log::metrics::read_csv(&csv).unwrap();
    assert_eq!(rows.len(), 2);
    assert!(rows[1].epsilon.is_nan() && rows[1].q_mean.is_nan() && rows[1].entropy == 0.5);
    std::fs::write(&csv, format!("{}\n{}\n", LogRow::CSV_HEADER_V1, row(1))).unwrap();
    assert!(uav_marl::log::metrics::read_csv(&csv).is_err());
    // A log of the layout before `env_steps` reads too, that column as NaN.
    let v2_row = |k: u64| format!("{},100,1,1,0,0,0,0.5,0,0.2,1,1,0.5,{},{},0.05,NaN", k * 100, k, k);
    std::fs::write(&csv, format!("{}\n{}\n", LogRow::CSV_HEADER_V2, v2_row(1))).unwrap();
    let rows = uav_marl::log::metrics::read_csv(&csv).unwrap();
    assert!(rows[0].env_steps.is_nan() && rows[0].epsilon == 0.05);
    // A kill between the two renames of a checkpoint swap leaves only checkpoint.old.
    std::fs::create_dir_all(dir.path().join("checkpoint.old")).unwrap();
    std::fs::write(dir.path().join("checkpoint.old/meta.json"), "{\"episodes\":100}").unwrap();
    uav_marl::checkpoint::recover_checkpoint(dir.path()).unwrap();
    assert!(dir.path().join("checkpoint/meta.json").is_file() && !dir.path().join("checkpoint.old").exists());
}
