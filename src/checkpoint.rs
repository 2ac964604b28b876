//! A run's learner and its checkpoints: a fresh learner built from the run's config, or one
//! restored from a checkpoint with its counts. Checkpoints are written atomically beside the
//! previous one, each file's checksum in `meta.json`, checked on every load (`eval`, `render`,
//! `--resume`, sweeps), so that a damaged file is refused by name instead of evaluated as if
//! sound.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::tensor::Device;

use crate::algo::{Algorithm, Learner, coma, critic_state, maddpg, masac, mlp_or_attention, ppo, vdn};
use crate::config::Config;
use crate::state_file::StateFile;

/// The key of `meta.json` that maps each file of the checkpoint to its checksum.
const CHECKSUMS: &str = "checksums";

/// How far a training has come (per seed of a batch: the seeds of one batch share updates,
/// transitions and time, and differ in episodes).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counts {
    /// Episodes finished (all of the seed's environments).
    pub episodes: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Transitions collected (all of the seed's environments).
    pub transitions: u64,
    /// Training wall time so far, s (over every resumed part).
    pub seconds: f64,
}

/// Where a training starts: a learner restored from a checkpoint with the counts it had reached,
/// a fresh one at zero, or one initialized from another run at zero.
pub struct Resume {
    /// The learner (networks, targets, temperature, optimizer states).
    pub learner: Box<dyn Learner>,
    /// Its counts, one per seed.
    pub counts: Vec<Counts>,
    /// Whether the replay warm-up is collected by uniformly random actions (a fresh learner);
    /// a restored or initialized learner collects it with its own policy.
    pub random_warmup: bool,
    /// The training loop's state where the checkpoint is exact (written at a stop, or with
    /// `train.exact_checkpoints`): the resumed run goes on from it as if never stopped.
    pub exact: Option<StateFile>,
}

/// The key that sets what each observation holds per other UAV, and so every network's input
/// shape at every team size.
const OBS_KEY: &str = "sensing.neighbour_state";

/// The config keys that set the team's share of a learner's network shapes (besides the
/// algorithm's own, [`net_keys`]): a checkpoint loads only into networks of the same values.
const SHAPE_KEYS: [&str; 6] =
    ["algorithm", "scenario.uavs", "scenario.tasks", "scenario.obstacles", "train.share_params", "train.critic_state"];

/// The differences between `cfg` and `source` in `keys`, as `key = cfg's value (source's)`.
fn differences_in(cfg: &Config, source: &Config, keys: &[&str]) -> Vec<String> {
    cfg.differences(source).into_iter().filter(|d| keys.contains(&d.split(" = ").next().unwrap_or_default())).collect()
}

/// The keys of the algorithm's own section that set its networks' shapes: the width, the
/// network kinds, the attention networks' task relations and claims, QMIX's mixer; with
/// `acting`, only the actors'.
fn net_keys(algorithm: Algorithm, acting: bool) -> &'static [&'static str] {
    match (algorithm, acting) {
        (Algorithm::Masac, false) => {
            &["masac.hidden", "masac.actor", "masac.critic", "masac.task_relations", "masac.task_claims"]
        }
        (Algorithm::Masac, true) => &["masac.hidden", "masac.actor", "masac.task_relations", "masac.task_claims"],
        (Algorithm::Mappo | Algorithm::Ippo, false) => {
            &["ppo.hidden", "ppo.actor", "ppo.critic", "ppo.task_relations", "ppo.task_claims"]
        }
        (Algorithm::Mappo | Algorithm::Ippo, true) => {
            &["ppo.hidden", "ppo.actor", "ppo.task_relations", "ppo.task_claims"]
        }
        (Algorithm::Maddpg, _) => &["maddpg.hidden"],
        (Algorithm::Coma, _) => &["coma.hidden"],
        (Algorithm::Vdn, _) | (Algorithm::Qmix, true) => &["vdn.hidden"],
        (Algorithm::Qmix, false) => &["vdn.hidden", "qmix.mixing_embed", "qmix.hypernet_embed"],
    }
}

/// Where `cfg` builds networks of other shapes than `source` (a run's stored config) does, as
/// `key = cfg's value (source's)`: empty when a checkpoint of `source` loads under `cfg`, all of
/// it, or with `acting` only what acting needs (its actors). The attention networks' weights fit
/// any team, so with attention actors on both sides the team's keys set only MLP critics, which
/// `--init-from` leaves fresh and acting does not use.
fn shape_differences(cfg: &Config, source: &Config, acting: bool) -> Vec<String> {
    use mlp_or_attention::NetKind::Attention;
    let attention = cfg.net_kinds().0 == Attention && source.net_kinds().0 == Attention;
    let team: &[&str] = match (attention, acting) {
        (true, _) => &["algorithm"],
        (false, false) => &SHAPE_KEYS,
        (false, true) => &SHAPE_KEYS[..5],
    };
    differences_in(cfg, source, &[team, &[OBS_KEY], net_keys(cfg.algorithm, acting)].concat())
}

impl Resume {
    /// A fresh learner of `cfg.algorithm` for `seeds` at zero.
    pub fn fresh(cfg: &Config, seeds: &[u64], device: &Device) -> Result<Self> {
        Ok(Self {
            learner: new_learner(cfg, seeds, device)?,
            counts: vec![Counts::default(); seeds.len()],
            random_warmup: true,
            exact: None,
        })
    }

    /// The learner of the last checkpoint of the one-seed run folder `run` (networks, targets,
    /// temperature, optimizer states and reward statistics), to train a new run of `cfg` from,
    /// with the counts at zero: `train --init-from`. The networks must have the same shapes:
    /// a difference in a key that sets them is an error naming the key and both values.
    pub fn init_from(cfg: &Config, seeds: &[u64], device: &Device, run: &Path) -> Result<Self> {
        anyhow::ensure!(seeds.len() == 1, "--init-from starts one seed from one run's learner, not {}", seeds.len());
        anyhow::ensure!(
            !run.join("batch").exists(),
            "{} is a batch of several seeds: pass one seed's folder ({}/seed_S)",
            run.display(),
            run.display()
        );
        let stored = run.join("config.toml");
        anyhow::ensure!(stored.is_file(), "{} is not a run folder (no config.toml)", run.display());
        let source = Config::from_run_file(&stored)?;
        let shape = shape_differences(cfg, &source, false);
        anyhow::ensure!(
            shape.is_empty(),
            "--init-from {}: its networks have other shapes: {} (this run's value, then that run's); \
             these networks' sizes follow the team, the tasks, the obstacles, sharing, the critic state, the width \
             and the network kinds ({})",
            run.display(),
            shape.join(", "),
            net_keys(cfg.algorithm, false).join(", ")
        );
        use mlp_or_attention::NetKind::Attention;
        let critic = cfg.net_kinds().1;
        let team = differences_in(cfg, &source, &SHAPE_KEYS);
        let critics_differ = cfg.net_kinds().0 == Attention && !team.is_empty();
        if critics_differ {
            let loaded = match (cfg.algorithm == Algorithm::Masac, critic == Attention) {
                (true, true) => "its attention actor and critics are loaded; the temperature starts afresh",
                (true, false) => "only its attention actor is loaded; the critics and the temperature start afresh",
                (false, true) => {
                    "its attention actor and critic are loaded with the value statistics; the optimizers start afresh"
                }
                (false, false) => {
                    "only its attention actor is loaded; the critics, the value statistics and the optimizers start afresh"
                }
            };
            eprintln!("note: {} has another scenario ({}): {loaded}", run.display(), team.join(", "));
        }
        recover_checkpoint(run)?;
        let ckpt = run.join("checkpoint");
        anyhow::ensure!(ckpt.join("meta.json").is_file(), "{} has no checkpoint to initialize from", run.display());
        let learner = load_learner(cfg, seeds, device, &ckpt, critics_differ)
            .with_context(|| format!("initializing from {}", ckpt.display()))?;
        Ok(Self { learner, counts: vec![Counts::default()], random_warmup: false, exact: None })
    }
}

/// Checks that `cfg.algorithm` can train `seeds` (at least one; several only where it batches
/// seeds).
fn check_seeds(cfg: &Config, seeds: &[u64]) -> Result<()> {
    anyhow::ensure!(!seeds.is_empty(), "at least one seed is needed");
    anyhow::ensure!(
        seeds.len() == 1 || cfg.batches_seeds(),
        "{} trains one seed at a time; run its seeds one after the other",
        cfg.learner_label()
    );
    Ok(())
}

/// A fresh learner of `cfg.algorithm` for the scenario of `cfg`, training `seeds` as one batch;
/// `init(seed)` runs before each seed's networks are built.
fn build(cfg: &Config, seeds: &[u64], device: &Device, init: impl Fn(u64)) -> Result<Box<dyn Learner>> {
    check_seeds(cfg, seeds)?;
    let p = cfg.env_params()?;
    let (n, d) = (p.n_uavs, p.obs_dim());
    let view = critic_state::StateView::new(cfg.train.critic_state, &p);
    let share = cfg.train.share_params;
    let seed = |s: u64| {
        init(s);
        s
    };
    Ok(match (cfg.algorithm, seeds) {
        (Algorithm::Masac, _) => {
            let mut parts: Vec<masac::Masac> =
                seeds.iter().map(|&s| masac::Masac::new(cfg.masac.clone(), view, share, seed(s), device)).collect();
            match parts.len() {
                1 => Box::new(parts.remove(0)),
                _ => Box::new(masac::Masac::stack(parts)),
            }
        }
        (Algorithm::Maddpg, &[s]) => Box::new(maddpg::Maddpg::new(cfg.maddpg.clone(), view, share, seed(s), device)),
        (Algorithm::Coma, &[s]) => Box::new(coma::Coma::new(cfg.coma.clone(), view, share, seed(s), device)),
        (Algorithm::Vdn, &[s]) => Box::new(vdn::Vdn::new(cfg.vdn.clone(), n, d, share, seed(s), device)),
        (Algorithm::Qmix, &[s]) => Box::new(vdn::Vdn::qmix(cfg.vdn.clone(), &cfg.qmix, view, share, seed(s), device)),
        (algo @ (Algorithm::Mappo | Algorithm::Ippo), &[s]) => {
            Box::new(ppo::Ppo::new(cfg.ppo.clone(), algo, view, share, seed(s), device))
        }
        _ => unreachable!("checked by check_seeds"),
    })
}

/// A fresh learner of `cfg.algorithm` for the scenario of `cfg`, training `seeds` as one batch.
/// Each seed's networks are initialized from the device generator seeded with that seed, so a
/// seed starts from the same weights alone and in a batch. On a GPU they are initialized on the
/// CPU backend ([`crate::backend::init_device`]) and moved over through a checkpoint, so a seed
/// starts from the same weights on every backend.
pub fn new_learner(cfg: &Config, seeds: &[u64], device: &Device) -> Result<Box<dyn Learner>> {
    let Some(cpu) = crate::backend::init_device(device) else {
        return build(cfg, seeds, device, |s| device.seed(s));
    };
    let host = build(cfg, seeds, &cpu, |s| cpu.seed(s))?;
    static MOVES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let k = MOVES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("uav-marl-init-{}-{k}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let moved = host.save(&dir).and_then(|()| build(cfg, seeds, device, |_| ())?.restore(&dir, false));
    let _ = std::fs::remove_dir_all(&dir);
    moved
}

/// The run folder and the checkpoint folder that `path` names (a `train --out` folder, or a
/// checkpoint folder itself: a run's `checkpoint` or `checkpoint.old`), and whether it named the
/// checkpoint folder itself.
pub fn policy_folders(path: &Path) -> (PathBuf, PathBuf, bool) {
    if path.join("meta.json").is_file() && !path.join("checkpoint").exists() {
        let full = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        let run = full.parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        return (run, path.to_path_buf(), true);
    }
    (path.to_path_buf(), path.join("checkpoint"), false)
}

/// The policy of the one-seed run (or checkpoint folder) `path` under `cfg`: what acting needs
/// of its last checkpoint (`eval --checkpoint`, `render`, `export`, Python's `Policy.load`),
/// its exploring actions drawn from the streams of `seed` (`None`: the run's own seed).
///
/// # Errors
/// If `path` holds a batch of several seeds, or its checkpoint is missing, damaged or does
/// not fit `cfg` (the error names the file, or the config keys whose values build other actors
/// than the run's `config.toml`).
pub fn load_policy(cfg: &Config, path: &Path, device: &Device, seed: Option<u64>) -> Result<Box<dyn Learner>> {
    let (dir, checkpoint, itself) = policy_folders(path);
    let stored = dir.join("config.toml");
    if stored.is_file() {
        let shape = shape_differences(cfg, &Config::from_run_file(&stored)?, true);
        anyhow::ensure!(
            shape.is_empty(),
            "{} holds other networks than this config builds: {} (this config's value, then the run's config.toml's); \
             without --config, eval and render use the run's own config.toml (--set still applies)",
            dir.display(),
            shape.join(", ")
        );
    }
    // The seed only steers exploration, which evaluation does not use; without readable
    // metadata the learner files themselves tell what is missing.
    let seeds = if itself { seeds_in(&checkpoint) } else { checkpoint_seeds(&dir) }.unwrap_or_else(|_| vec![0]);
    anyhow::ensure!(
        seeds.len() == 1,
        "{} holds the checkpoint of a batch of seeds {seeds:?}; pass one seed's folder (seed_<s>) instead",
        dir.display()
    );
    load_learner(cfg, &[seed.unwrap_or(seeds[0])], device, &checkpoint, true)
}

/// Restores a learner of `cfg.algorithm` for `seeds` from `dir` with its optimizer states (to
/// resume training), or only what acting needs when `policy_only` (evaluation).
pub fn load_learner(
    cfg: &Config,
    seeds: &[u64],
    device: &Device,
    dir: &Path,
    policy_only: bool,
) -> Result<Box<dyn Learner>> {
    verify_or_warn(dir)?;
    build(cfg, seeds, device, |_| ())?.restore(dir, policy_only)
}

/// Puts `dir/checkpoint.old` back as `dir/checkpoint` when a run was killed between the two
/// renames of [`write_checkpoint`] (the old one moved aside, the new one not yet in place).
pub fn recover_checkpoint(dir: &Path) -> Result<()> {
    let (old, target) = (dir.join("checkpoint.old"), dir.join("checkpoint"));
    if !target.exists() && old.join("meta.json").is_file() {
        std::fs::rename(&old, &target).context("restoring the previous checkpoint")?;
    }
    Ok(())
}

/// Writes a checkpoint of `learner` (which trains `seeds`, with `counts` per seed) to
/// `dir/checkpoint` atomically: into `checkpoint.tmp`, then swapped in, so that a killed run
/// always leaves the last complete checkpoint (as `checkpoint`, or as `checkpoint.old` for
/// [`recover_checkpoint`]); the one before stays as `checkpoint.old`, the fallback when the
/// newest is damaged. `meta.json` holds the algorithm, the seeds, the counts (for one seed:
/// `episodes` as a number, else one per seed) and the checksum of every other file (see
/// [`verify`]); `exported_from` names the batch a single-seed learner was cut from (its
/// optimizer states then start afresh). `exact` (the training loop's state) makes it an exact
/// checkpoint (`exact.json`, `exact.bin`; `"exact": true` in `meta.json`).
pub fn write_checkpoint(
    learner: &dyn Learner,
    dir: &Path,
    seeds: &[u64],
    counts: &[Counts],
    exported_from: Option<&Path>,
    exact: Option<&StateFile>,
) -> Result<()> {
    recover_checkpoint(dir)?;
    let tmp = dir.join("checkpoint.tmp");
    let old = dir.join("checkpoint.old");
    let target = dir.join("checkpoint");
    for d in [&tmp, &old] {
        if d.exists() {
            std::fs::remove_dir_all(d).with_context(|| format!("removing {}", d.display()))?;
        }
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let written = learner
        .save(&tmp)
        .and_then(|()| exact.map_or(Ok(()), |state| state.write(&tmp)))
        .and_then(|()| checksums(&tmp));
    let checksums = match written {
        Ok(sums) => sums,
        Err(e) => {
            // A full disk: free what the half-written checkpoint took; the last one stays.
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e.context(format!(
                "cannot write the checkpoint into {} (the previous one in {} is kept)",
                tmp.display(),
                target.display()
            )));
        }
    };
    let episodes: Vec<u64> = counts.iter().map(|c| c.episodes).collect();
    let mut meta = serde_json::json!({
        "algorithm": learner.algorithm().name(),
        "seeds": seeds,
        "episodes": if episodes.len() == 1 { serde_json::json!(episodes[0]) } else { serde_json::json!(episodes) },
        "updates": counts[0].updates,
        "transitions": counts[0].transitions,
        "seconds": counts[0].seconds,
        "exact": exact.is_some(),
        CHECKSUMS: checksums,
    });
    if let Some(batch) = exported_from {
        meta["exported_from"] = serde_json::json!(batch.display().to_string());
    }
    let meta_path = tmp.join("meta.json");
    if let Err(e) = std::fs::write(&meta_path, meta.to_string()) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e)
            .with_context(|| format!("cannot write {} (the previous checkpoint is kept)", meta_path.display()));
    }
    if target.exists() {
        std::fs::rename(&target, &old).context("moving the previous checkpoint aside")?;
    }
    std::fs::rename(&tmp, &target).context("moving the new checkpoint in place")?;
    Ok(())
}

/// `dir/checkpoint/meta.json` (after [`recover_checkpoint`]) and its path; `missing` starts the
/// error when there is none.
fn read_meta(dir: &Path, missing: &str) -> Result<(serde_json::Value, std::path::PathBuf)> {
    recover_checkpoint(dir)?;
    read_meta_of(&dir.join("checkpoint"), missing)
}

/// `checkpoint/meta.json` of the checkpoint folder `checkpoint` itself, and its path.
fn read_meta_of(checkpoint: &Path, missing: &str) -> Result<(serde_json::Value, std::path::PathBuf)> {
    let meta_path = checkpoint.join("meta.json");
    let text = std::fs::read_to_string(&meta_path)
        .with_context(|| format!("{missing}: cannot read {}", meta_path.display()))?;
    let meta =
        serde_json::from_str(&text).with_context(|| format!("corrupt checkpoint metadata {}", meta_path.display()))?;
    Ok((meta, meta_path))
}

/// The seeds that the checkpoint in `dir/checkpoint` trains (seed 0 for a checkpoint from
/// before seeds were recorded).
pub fn checkpoint_seeds(dir: &Path) -> Result<Vec<u64>> {
    recover_checkpoint(dir)?;
    seeds_in(&dir.join("checkpoint"))
}

/// The seeds that the checkpoint folder `checkpoint` itself trains (a run's `checkpoint` or
/// `checkpoint.old`; nothing is moved).
pub fn seeds_in(checkpoint: &Path) -> Result<Vec<u64>> {
    let (meta, _) = read_meta_of(checkpoint, "no checkpoint")?;
    Ok(match meta["seeds"].as_array() {
        Some(v) => v.iter().filter_map(serde_json::Value::as_u64).collect(),
        None => vec![0],
    })
}

/// The episodes that the checkpoint folder `checkpoint` itself was written at, if its
/// metadata is readable.
pub fn episodes_in(checkpoint: &Path) -> Option<u64> {
    read_meta_of(checkpoint, "no checkpoint").ok()?.0["episodes"].as_u64()
}

/// Reads `dir/checkpoint` (written by [`write_checkpoint`]) for a training of `cfg` on `seeds`.
pub fn read_checkpoint(cfg: &Config, dir: &Path, seeds: &[u64], device: &Device) -> Result<Resume> {
    let (meta, meta_path) = read_meta(dir, "no checkpoint to resume from")?;
    let ckpt = dir.join("checkpoint");
    let corrupt = |key: &str| format!("corrupt checkpoint metadata {}: no `{key}` count", meta_path.display());
    let algorithm = meta["algorithm"].as_str().unwrap_or("masac");
    if algorithm != cfg.algorithm.name() {
        bail!(
            "the checkpoint in {} was trained with {algorithm}, but the config names {}",
            ckpt.display(),
            cfg.algorithm.name()
        );
    }
    if let Some(saved) = meta["seeds"].as_array() {
        let saved: Vec<u64> = saved.iter().filter_map(serde_json::Value::as_u64).collect();
        if saved != seeds {
            bail!("the checkpoint in {} trains seeds {saved:?}, not {seeds:?}", ckpt.display());
        }
    }
    let episodes: Vec<u64> = match &meta["episodes"] {
        serde_json::Value::Array(v) => {
            v.iter().map(|e| e.as_u64().with_context(|| corrupt("episodes"))).collect::<Result<_>>()?
        }
        e => vec![e.as_u64().with_context(|| corrupt("episodes"))?],
    };
    anyhow::ensure!(episodes.len() == seeds.len(), "{}", corrupt("episodes"));
    if let Some(batch) = meta["exported_from"].as_str() {
        eprintln!(
            "note: {} was exported from the batched training in {batch}; its optimizer states start afresh",
            ckpt.display()
        );
    }
    let learner = load_learner(cfg, seeds, device, &ckpt, false).map_err(|e| match previous_sound(dir) {
        Some(hint) => e.context(hint),
        None => e,
    })?;
    let updates = meta["updates"].as_u64().with_context(|| corrupt("updates"))?;
    let transitions = meta["transitions"].as_u64().unwrap_or(0);
    let seconds = meta["seconds"].as_f64().unwrap_or(0.0);
    let counts = episodes.into_iter().map(|episodes| Counts { episodes, updates, transitions, seconds }).collect();
    let exact = StateFile::read(&ckpt)?;
    Ok(Resume { learner, counts, random_warmup: false, exact })
}

/// The checksum of one checkpoint file as `meta.json` records it: `xxh3:` and the 64-bit XXH3
/// hash of its bytes in hex.
fn checksum_of(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read checkpoint file {}", path.display()))?;
    Ok(format!("xxh3:{:016x}", xxhash_rust::xxh3::xxh3_64(&bytes)))
}

/// The checksum of every file in `dir` but `meta.json`, by file name.
fn checksums(dir: &Path) -> Result<BTreeMap<String, String>> {
    let mut sums = BTreeMap::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let path = entry?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if path.is_file() && name != "meta.json" {
            sums.insert(name, checksum_of(&path)?);
        }
    }
    Ok(sums)
}

/// What [`verify`] found in a checkpoint folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integrity {
    /// Every file that `meta.json` lists has its recorded checksum (this many files).
    Sound(usize),
    /// The checkpoint records no checksums (written before they were, or without `meta.json`):
    /// nothing could be checked.
    Unchecked,
}

/// Checks every file of the checkpoint folder `ckpt` (a `.../checkpoint`) against the checksum
/// its `meta.json` records; a missing or changed file is an error that names it and says the
/// checkpoint is damaged.
pub fn verify(ckpt: &Path) -> Result<Integrity> {
    let meta_path = ckpt.join("meta.json");
    let Ok(text) = std::fs::read_to_string(&meta_path) else { return Ok(Integrity::Unchecked) };
    let meta: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("corrupt checkpoint metadata {}", meta_path.display()))?;
    let Some(sums) = meta.get(CHECKSUMS) else { return Ok(Integrity::Unchecked) };
    let sums = sums.as_object().with_context(|| format!("corrupt checksums in {}", meta_path.display()))?;
    for (name, want) in sums {
        let path = ckpt.join(name);
        anyhow::ensure!(path.is_file(), "the checkpoint in {} is damaged: its file {name} is missing", ckpt.display());
        let got = checksum_of(&path)?;
        if Some(got.as_str()) != want.as_str() {
            bail!(
                "the checkpoint in {} is damaged: {} has checksum {got}, not the {} recorded when it was written",
                ckpt.display(),
                path.display(),
                want.as_str().unwrap_or("(unreadable)")
            );
        }
    }
    Ok(Integrity::Sound(sums.len()))
}

/// [`verify`], with a warning on stderr for a checkpoint without checksums.
pub fn verify_or_warn(ckpt: &Path) -> Result<()> {
    if verify(ckpt)? == Integrity::Unchecked {
        eprintln!(
            "warning: the checkpoint in {} records no checksums (written by an older uav-marl): its files cannot be checked for damage",
            ckpt.display()
        );
    }
    Ok(())
}

/// Where the run folder `dir` keeps a sound previous checkpoint (`checkpoint.old` with every
/// checksum matching), the advice to resume from it.
fn previous_sound(dir: &Path) -> Option<String> {
    let old: PathBuf = dir.join("checkpoint.old");
    let Ok(Integrity::Sound(_)) = verify(&old) else { return None };
    let episodes = std::fs::read_to_string(old.join("meta.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .map_or_else(String::new, |m| format!(" (at {} episodes)", m["episodes"]));
    Some(format!(
        "the previous checkpoint {}{episodes} is sound: move it in place of {} to resume from it",
        old.display(),
        dir.join("checkpoint").display()
    ))
}
