//! A curriculum over team size (`[curriculum]`): `train` trains the scenario with fewer UAVs
//! first, one stage per entry of `curriculum.uavs`, then the scenario itself. Each stage is a
//! whole run folder under the run's own (`stage1_n3/`, `stage2_n5/`, ...) that starts from the
//! last stage's attention actor (and attention critics; `--init-from`), and ends at `curriculum.advance_at` training
//! completion or after `curriculum.stage_episodes`; `curriculum.json` lists the stages as they
//! end. A killed curriculum goes on with `train --resume RUN`: finished stages are kept, the
//! stage under way resumes from its checkpoint.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::tensor::Device;

use crate::config::Config;
use crate::eval::EvalRun;
use crate::run::{RunOptions, run};
use crate::run_folder::{checkpoint_episodes, has_checkpoint};

/// The folder of stage `i` (counted from 1) with `n` UAVs in the run folder `out`.
pub fn stage_dir(out: &Path, i: usize, n: usize) -> PathBuf {
    out.join(format!("stage{i}_n{n}"))
}

/// One finished stage, as `curriculum.json` lists it.
fn stage_record(cfg: &Config, dir: &Path, stage_episodes: usize) -> Result<serde_json::Value> {
    let eval: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("eval.json"))
            .with_context(|| format!("reading {}/eval.json", dir.display()))?,
    )?;
    let episodes = checkpoint_episodes(dir).unwrap_or(0);
    let s = &cfg.scenario;
    Ok(serde_json::json!({
        "folder": dir.file_name().map(|f| f.to_string_lossy().into_owned()),
        "uavs": s.uavs,
        "tasks": s.tasks,
        "obstacles": s.obstacles,
        "arena_m": cfg.arena.size_m,
        "episodes": episodes,
        "ended_by": if episodes < stage_episodes as u64 { "curriculum.advance_at" } else { "curriculum.stage_episodes" },
        "test_completion_rate": eval["completion_rate"],
    }))
}

/// Trains the curriculum of `o.cfg` into `o.out` (see the module docs) and returns the final
/// stage's evaluation, on the scenario itself. `o.init_from`, when given, is where the first
/// stage starts from.
pub fn run_curriculum(o: &RunOptions, device: &Device) -> Result<EvalRun> {
    let c = &o.cfg.curriculum;
    anyhow::ensure!(!c.uavs.is_empty(), "the config has no curriculum (curriculum.uavs is empty)");
    let stages: Vec<(PathBuf, Config)> = c
        .uavs
        .iter()
        .enumerate()
        .map(|(i, &n)| {
            let cfg = o.cfg.curriculum_stage(n);
            cfg.validate().with_context(|| format!("curriculum stage {} ({n} UAVs)", i + 1))?;
            Ok((stage_dir(&o.out, i + 1, n), cfg))
        })
        .collect::<Result<_>>()?;
    if !o.resume {
        if let Some((dir, _)) = stages.iter().find(|(dir, _)| dir.exists()) {
            anyhow::bail!(
                "{} already holds a curriculum stage: --resume {} or pass another --out",
                dir.display(),
                o.out.display()
            );
        }
        std::fs::create_dir_all(&o.out).with_context(|| format!("cannot create {}", o.out.display()))?;
        // `--resume OUT` reads the curriculum from here before the last stage writes it again.
        std::fs::write(o.out.join("config.toml"), o.cfg.to_toml()).context("writing config.toml")?;
    }
    let total = stages.len() + 1;
    let mut previous = o.init_from.clone();
    let mut records = Vec::new();
    for (i, (dir, cfg)) in stages.into_iter().enumerate() {
        let s = &cfg.scenario;
        if o.progress {
            eprintln!(
                "curriculum stage {}/{total}: {} UAVs, {} tasks, {} obstacles, {:.0} m arena, in {}",
                i + 1,
                s.uavs,
                s.tasks,
                s.obstacles,
                cfg.arena.size_m,
                dir.display()
            );
        }
        if !dir.join("eval.json").is_file() {
            let resume = has_checkpoint(&dir);
            let stage = RunOptions {
                cfg: cfg.clone(),
                out: dir.clone(),
                resume,
                init_from: if resume { None } else { previous.clone() },
                episodes: c.stage_episodes,
                ..o.clone()
            };
            run(&stage, device)?;
        }
        records.push(stage_record(&cfg, &dir, c.stage_episodes)?);
        std::fs::write(o.out.join("curriculum.json"), format!("{:#}\n", serde_json::Value::Array(records.clone())))
            .context("writing curriculum.json")?;
        previous = Some(dir);
    }
    let s = &o.cfg.scenario;
    if o.progress {
        eprintln!(
            "curriculum stage {total}/{total}: the scenario, {} UAVs, {} tasks, {} obstacles, {:.0} m arena, in {}",
            s.uavs,
            s.tasks,
            s.obstacles,
            o.cfg.arena.size_m,
            o.out.display()
        );
    }
    let resume = has_checkpoint(&o.out);
    run(&RunOptions { resume, init_from: if resume { None } else { previous }, ..o.clone() }, device)
}
