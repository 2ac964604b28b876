//! Config parsing and validation: every bad value is a clear error naming the key.

use uav_marl::algo::Algorithm;
use uav_marl::config::{Config, PAPER_TOML};

fn err_of(toml: &str) -> String {
    format!("{:#}", Config::from_toml_str(toml, "test.toml").unwrap_err())
}

#[test]
fn paper_file_equals_the_defaults() {
    assert_eq!(Config::from_toml_str(PAPER_TOML, "paper").unwrap(), Config::default());
    let smoke = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml")).unwrap();
    let smoke = Config::from_toml_str(&smoke, "smoke").unwrap();
    assert_eq!(smoke.scenario.uavs, 2);
    assert_eq!(smoke.comm, Config::default().comm, "keys not given keep the paper's values");
}

#[test]
fn a_run_written_before_a_behaviour_key_keeps_its_former_behaviour() {
    // A run's config.toml from before the COMA keys existed: everything but those two lines.
    let written = Config::paper().to_toml();
    let old: String = written
        .lines()
        .filter(|l| !l.starts_with("target_update_interval") && !l.starts_with("mask_inactive"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(old, written);
    let run = Config::from_run_toml(&old, "runs/old/config.toml").unwrap();
    assert_eq!((run.coma.target_update_interval, run.coma.mask_inactive), (0, false));
    // A config file a user writes takes today's defaults for what it leaves out.
    let user = Config::from_toml_str(&old, "mine.toml").unwrap();
    assert_eq!((user.coma.target_update_interval, user.coma.mask_inactive), (200, true));
    // A run that names the keys keeps them; the differences name both.
    assert_eq!(Config::from_run_toml(&written, "runs/new/config.toml").unwrap(), Config::paper());
    let diff = run.differences(&user);
    assert_eq!(diff, ["coma.mask_inactive = false (true)", "coma.target_update_interval = 0 (200)"], "{diff:?}");
}

#[test]
fn config_round_trips_through_toml() {
    let cfg = Config::paper();
    assert_eq!(Config::from_toml_str(&cfg.to_toml(), "round trip").unwrap(), cfg);
}

#[test]
fn bad_values_name_their_key() {
    for (toml, key) in [
        ("[scenario]\nuavs = 0", "scenario.uavs"),
        ("[scenario]\ntasks = 4", "must not exceed scenario.uavs"),
        ("[scenario]\nmax_steps = 0", "scenario.max_steps"),
        ("[task]\nradius_m = -1.0", "task.radius_m"),
        ("[obstacle]\nbuffer_m = -5.0", "obstacle.buffer_m"),
        ("[obstacle]\nradius_min_m = 100.0\nradius_max_m = 50.0", "obstacle.radius_max_m"),
        ("[arena]\nsize_m = nan", "arena.size_m"),
        ("[dynamics]\ndrag = 1.0", "dynamics.drag"),
        ("[comm]\nsystem_loss = 0.5", "comm.system_loss"),
        ("[collision]\nuav_safety_m = 1.0", "collision.uav_safety_m"),
        ("[reward]\ncrash_penalty = -1.0", "reward.crash_penalty"),
        ("[reward]\nshaping_discount = 0.0", "reward.shaping_discount"),
        ("[reward]\nshaping_discount = 1.01", "reward.shaping_discount"),
        ("[scenario]\nuavs = 40\ntasks = 40\n[task]\nmin_separation_m = 200.0", "too many tasks"),
        ("[scenario]\nlayout = \"fixed\"\n[fixed_layout]\ntasks = [[1.0, 2.0]]", "fixed_layout.tasks has 1 entries"),
        ("[scenario]\nlayout = \"fixed\"\n[fixed_layout]\nbase = [5000.0, 0.0]", "fixed_layout.base[0]"),
        ("[maddpg]\ngumbel_temperature = 0.0", "maddpg.gumbel_temperature"),
        ("[coma]\nrollout_steps = 0", "coma.rollout_steps"),
        ("[coma]\ntd_lambda = 1.5", "coma.td_lambda"),
        ("[vdn]\nepsilon_end = 2.0", "vdn.epsilon_end"),
        ("[vdn]\nlr = -1.0", "vdn.lr"),
        ("[vdn]\nepsilon_decay_transitions = 0", "vdn.epsilon_decay_transitions"),
        ("[vdn]\ngrad_clip_norm = -1.0", "vdn.grad_clip_norm"),
        ("[masac]\ngrad_clip_norm = nan", "masac.grad_clip_norm"),
        ("[maddpg]\ngrad_clip_norm = -0.5", "maddpg.grad_clip_norm"),
        ("[coma]\ncritic_passes = 0", "coma.critic_passes"),
        ("[coma]\nepsilon_start = 1.5", "coma.epsilon_start"),
        ("[coma]\nepsilon_anneal_transitions = 0", "coma.epsilon_anneal_transitions"),
        ("[coma]\ncritic_fit = \"sometimes\"", "critic_fit"),
        ("algorithm = \"vdn\"\n[train]\nimitation_episodes = 100", "only MA-SAC imitates the oracle"),
        ("[train]\nimitation_anchor_episodes = 100", "train.imitation_anchor_episodes"),
        ("[train]\nimitation_episodes = 10\nimitation_anchor_weight = -1.0", "train.imitation_anchor_weight"),
    ] {
        let e = err_of(toml);
        assert!(e.contains(key), "error for {toml:?} should name {key:?}, got: {e}");
        assert!(e.contains("test.toml"), "error should name the file: {e}");
    }
}

/// A QMIX run written before `qmix.lr` existed stepped its mixer at `vdn.lr`: it resumes with
/// `qmix.lr = 0` (that rate), while a user's config takes today's tenth of it.
#[test]
fn a_qmix_run_written_before_the_mixer_rate_resumes_at_vdn_rate() {
    let mut qmix = Config::paper();
    qmix.algorithm = uav_marl::algo::Algorithm::Qmix;
    let mut section = String::new();
    let old: String = qmix
        .to_toml()
        .lines()
        .filter(|l| {
            if l.starts_with('[') {
                section = l.to_string();
            }
            !(section == "[qmix]" && l.starts_with("lr ="))
        })
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(old, qmix.to_toml());
    assert_eq!(Config::from_run_toml(&old, "runs/old_qmix/config.toml").unwrap().qmix.lr, 0.0);
    assert_eq!(Config::from_toml_str(&old, "mine.toml").unwrap().qmix.lr, 5e-5);
    assert_eq!(Config::from_run_toml(&qmix.to_toml(), "runs/new/config.toml").unwrap(), qmix);
}

#[test]
fn absurd_hyper_parameters_are_refused_with_their_reason() {
    for (toml, key, reason) in [
        ("[masac]\nlr = 1e30", "masac.lr = 1000000000000000000000000000000", "must be in (0, 1]: a learning rate"),
        ("[masac]\ninit_alpha = 1e30", "masac.init_alpha", "must be in (0, 100]: the entropy temperature"),
        ("[maddpg]\ngumbel_temperature = 1e30", "maddpg.gumbel_temperature", "must be in [0.01, 100]"),
        ("[maddpg]\ngumbel_temperature = 0.001", "maddpg.gumbel_temperature", "blow up"),
        ("[maddpg]\nlogit_reg = 1e30", "maddpg.logit_reg", "must be in [0, 1]"),
        ("[coma]\nlr_actor = 1e30", "coma.lr_actor", "must be in (0, 1]"),
        ("[coma]\nlr_critic = 0.0", "coma.lr_critic", "must be in (0, 1]"),
        ("[coma]\nentropy_coef = 1e30", "coma.entropy_coef", "must be in [0, 10]: the entropy bonus"),
        ("[coma]\ncritic_passes = 1000", "coma.critic_passes", "must be in 1..=100"),
        ("[vdn]\nlr = 2.0", "vdn.lr", "must be in (0, 1]"),
        ("[qmix]\nlr = 2.0", "qmix.lr", "must be in [0, 1]: the mixer's learning rate, 0 = vdn.lr"),
        ("[qmix]\nlr = -1e-4", "qmix.lr", "must be in [0, 1]"),
        ("[vdn]\nepsilon_decay_transitions = 0", "vdn.epsilon_decay_transitions", "a schedule length"),
        ("[vdn]\nhidden = 100000", "vdn.hidden", "must be in 1..=4096"),
        ("[masac]\ntau = 0.0", "masac.tau", "the share of the online weights"),
        ("[masac]\ngrad_clip_norm = inf", "masac.grad_clip_norm", "must be in [0, inf)"),
        ("[train]\nupdates_per_step = 0", "train.updates_per_step", "train nothing"),
        ("[train]\nstop_at_completion = 1.5", "train.stop_at_completion", "between 0 (off) and 1"),
        ("[arena]\nsize_m = 1e30", "arena.size_m", "must be a length in (0, 1e6] m"),
        ("[arena]\naltitude_m = 1e30", "arena.altitude_m", "must be in [0, 1e6] m"),
        ("[dynamics]\ndt_s = 1e30", "dynamics.dt_s", "must be a time in (0, 3600] s"),
        ("[dynamics]\nmax_speed_mps = 1e30", "dynamics.max_speed_mps", "must be in (0, 1e5] m/s"),
        ("[dynamics]\naccel_mps2 = 1e30", "dynamics.accel_mps2", "must be in (0, 1e5] m/s^2"),
        ("[curriculum]\nadvance_at = nan", "curriculum.advance_at = NaN", "must be a finite number"),
        ("[curriculum]\nadvance_at = -1.0", "curriculum.advance_at = -1", "a completion rate"),
        ("[curriculum]\nadvance_at = 1e30", "curriculum.advance_at", "a completion rate"),
        ("[reward]\ndistance_weight = nan", "reward.distance_weight = NaN", "must be a finite number"),
        ("[curriculum]\nuavs = [1, 2]", "curriculum.uavs = [1, 2]", "masac.actor = \"attention\""),
        ("[masac]\nactor = \"attention\"\n[curriculum]\nuavs = [2, 1]", "curriculum.uavs", "must rise"),
        ("[masac]\nactor = \"attention\"\n[curriculum]\nuavs = [3]", "curriculum.uavs", "below scenario.uavs = 3"),
        (
            "[masac]\nactor = \"attention\"\n[curriculum]\nuavs = [1]\nadvance_at = 0.0",
            "curriculum.advance_at",
            "above 0",
        ),
        (
            "[masac]\nactor = \"attention\"\n[curriculum]\nuavs = [1]\nstage_episodes = 0",
            "curriculum.stage_episodes",
            "at least 1",
        ),
        (
            "[train]\nbatch_size = 2000\nbuffer_capacity = 1000\nwarmup_transitions = 500",
            "train.batch_size",
            "buffer_capacity",
        ),
        (
            "algorithm = \"vdn\"\n[vdn]\nbatch_size = 200000",
            "vdn.batch_size",
            "must not exceed vdn.buffer_capacity (175000)",
        ),
        (
            "algorithm = \"vdn\"\n[vdn]\nbuffer_capacity = 5000",
            "train.warmup_transitions",
            "must not exceed vdn.buffer_capacity",
        ),
    ] {
        let e = err_of(toml);
        assert!(
            e.contains(key) && e.contains(reason),
            "error for {toml:?} should name {key:?} and say {reason:?}, got: {e}"
        );
    }
    // The bounds themselves are allowed (an f32 meets its bound by its decimal value).
    for toml in [
        "[maddpg]\ngumbel_temperature = 0.01",
        "[maddpg]\ngumbel_temperature = 100.0",
        "[masac]\nlr = 1.0\ninit_alpha = 100.0",
        "[coma]\nentropy_coef = 10.0\ncritic_passes = 100",
        "[vdn]\nhidden = 4096\nepsilon_end = 0.0",
    ] {
        Config::from_toml_str(toml, "test.toml").unwrap_or_else(|e| panic!("{toml:?} is allowed: {e:#}"));
    }
}

#[test]
fn unknown_keys_and_bad_types_are_errors() {
    let e = err_of("[scenario]\nuav = 3");
    assert!(e.contains("unknown field `uav`"), "{e}");
    let e = err_of("[scenaro]\nuavs = 3");
    assert!(e.contains("unknown field `scenaro`"), "{e}");
    let e = err_of("[scenario]\nuavs = \"three\"");
    assert!(e.contains("uavs"), "{e}");
    let e = err_of("[scenario]\nlayout = \"grid\"");
    assert!(e.contains("random") && e.contains("fixed"), "{e}");
    let e = err_of("[reward]\nkind = \"closest\"");
    assert!(e.contains("nearest") && e.contains("coverage") && e.contains("assignment"), "{e}");
    let cfg = Config::from_toml_str("[reward]\nkind = \"coverage\"", "test.toml").unwrap();
    assert_eq!(cfg.env_params().unwrap().reward_kind, uav_marl::env::RewardKind::Coverage);
    let e = err_of("algorithm = \"ppo\"");
    assert!(e.contains("masac") && e.contains("maddpg") && e.contains("coma") && e.contains("vdn"), "{e}");
}

#[test]
fn unreadable_file_is_an_error() {
    let e = format!("{:#}", Config::from_file(std::path::Path::new("/no/such/config.toml")).unwrap_err());
    assert!(e.contains("cannot read config file /no/such/config.toml"), "{e}");
}

#[test]
fn a_curriculum_stage_keeps_the_scenarios_proportions_and_density() {
    let large =
        Config::from_file(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/large.toml"))).unwrap();
    // 10 UAVs, 10 tasks, 4 obstacles (24 objects) in 2 km. At 3 UAVs: 3 tasks, round(1.2) = 1
    // obstacle, 7 objects, so 2000 sqrt(7/24) = 1080.1 m (the paper's 7 objects in 1 km); at 5:
    // 5 tasks, 2 obstacles, 2000 sqrt(12/24) = 1414.2 m.
    for (n, tasks, obstacles, size) in [(3, 3, 1, 1080.12f32), (5, 5, 2, 1414.21)] {
        let mut cfg = large.clone();
        cfg.curriculum.advance_at = 0.8;
        let stage = cfg.curriculum_stage(n);
        let s = &stage.scenario;
        assert_eq!((s.uavs, s.tasks, s.obstacles), (n, tasks, obstacles), "N = {n}");
        assert!((stage.arena.size_m - size).abs() < 0.01, "N = {n}: {}", stage.arena.size_m);
        assert!(stage.curriculum.uavs.is_empty());
        // Only the stop changes in the training settings.
        let mut train = cfg.train.clone();
        train.stop_at_completion = 0.8;
        assert_eq!(stage.train, train);
        stage.validate().unwrap();
    }
}

#[test]
fn vdn_keeps_its_own_replay_pace_and_the_others_train_s() {
    use uav_marl::config::ReplayPace;
    let pace = |algo: Algorithm, cfg: &Config| {
        let mut cfg = cfg.clone();
        cfg.algorithm = algo;
        let ReplayPace { batch_size, updates_per_step, buffer_capacity, batch_key, .. } = cfg.replay_pace();
        (batch_size, updates_per_step, buffer_capacity, batch_key)
    };
    let paper = Config::paper();
    assert_eq!(pace(Algorithm::Vdn, &paper), (1024, 2, 175_000, "vdn.batch_size"));
    for algo in [Algorithm::Masac, Algorithm::Maddpg] {
        assert_eq!(pace(algo, &paper), (128, 6, 1_000_000, "train.batch_size"), "{algo:?}");
    }
    // 0 hands a value back to `train`, key by key.
    let mut cfg = paper.clone();
    cfg.vdn.batch_size = 0;
    cfg.vdn.buffer_capacity = 0;
    assert_eq!(pace(Algorithm::Vdn, &cfg), (128, 2, 1_000_000, "train.batch_size"));
    // A VDN run written before VDN had its own pace resumes at train's.
    let mut vdn = paper.clone();
    vdn.algorithm = Algorithm::Vdn;
    let old: String = vdn
        .to_toml()
        .lines()
        .filter(|l| !["batch_size = 1024", "updates_per_step = 2", "buffer_capacity = 175000"].contains(l))
        .map(|l| format!("{l}\n"))
        .collect();
    let run = Config::from_run_toml(&old, "runs/old_vdn/config.toml").unwrap();
    assert_eq!(pace(Algorithm::Vdn, &run), (128, 6, 1_000_000, "train.batch_size"));
}
