//! Recorded rollouts: frames equal the environment's own state, MCAP files read back with the
//! `mcap` crate, `inspect` reports damage clearly, and the pictures decode at their size.

mod common;

use std::collections::BTreeMap;

use common::*;
use uav_marl::config::Config;
use uav_marl::env::Engine;
use uav_marl::log::mcap::{self as mcap_log, RunInfo};
use uav_marl::log::metrics::{LogRow, read_csv};
use uav_marl::log::rollout::{Episode, record};
use uav_marl::log::{render, reward_curve};
use uav_marl::oracle::{OraclePolicy, Policy};

fn smoke() -> Config {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/smoke.toml")).unwrap();
    Config::from_toml_str(&text, "smoke").unwrap()
}

fn recorded(cfg: &Config, envs: usize, seed: u64) -> Vec<Episode> {
    let mut env = batch(cfg, envs, seed, Engine::Fused);
    record(&mut env, &mut OraclePolicy).unwrap()
}

fn run_info(cfg: &Config) -> RunInfo {
    RunInfo { config_toml: cfg.to_toml(), seed: 7, policy: "oracle".into(), checkpoint: None }
}

#[test]
fn frames_equal_the_environment_state_and_its_energy() {
    let cfg = smoke();
    let p = cfg.env_params().unwrap();
    let eps = recorded(&cfg, 4, 3);
    // The same batch stepped again by hand: the (deterministic) oracle takes the same actions.
    let mut env = batch(&cfg, 4, 3, Engine::Fused);
    let mut obs = env.observe();
    let mut steps = 0;
    for t in 0..p.max_steps {
        let before = env.snapshot();
        let out = env.step(OraclePolicy.act(&env, &obs));
        let after = env.snapshot();
        let terms = out.terms.clone().try_into_vec_as::<f32>().unwrap();
        for (e, ep) in eps.iter().enumerate() {
            if t + 1 >= ep.frames.len() {
                continue;
            }
            let f = &ep.frames[t + 1];
            assert_eq!(f.step, t + 1);
            for i in 0..p.n_uavs {
                let k = e * p.n_uavs + i;
                if t + 2 < ep.frames.len() {
                    // Not the terminal frame: the live state holds the same positions.
                    for c in 0..2 {
                        assert!((f.pos[i][c] - after.pos[2 * k + c]).abs() < 1e-3, "env {e} uav {i} step {t}");
                    }
                }
                // The charged power is eq. 5's at the new position, for a UAV working before the step.
                let e_com = terms[k * 4 + 3];
                assert!((f.power_w[i] * p.dt - e_com).abs() <= 1e-6 * e_com.max(1.0));
                let (bx, by) = (before.base[2 * e], before.base[2 * e + 1]);
                let expect = before.free[k] * p.transmit_power(f.pos[i][0] - bx, f.pos[i][1] - by);
                assert!((f.power_w[i] - expect).abs() <= 1e-3 * expect.max(1e-6), "{} vs {expect}", f.power_w[i]);
            }
        }
        obs = out.obs;
        steps += 1;
        if eps.iter().all(|ep| ep.frames.len() <= t + 2) {
            break;
        }
    }
    assert!(steps >= 3);
    for ep in &eps {
        let energy: f32 = ep.frames.last().unwrap().energy_j.iter().sum();
        assert!((energy - ep.summary[2]).abs() <= 1e-4 * energy.max(1e-6), "energy {energy} vs {:?}", ep.summary);
        assert_eq!(ep.summary[3] as usize + 1, ep.frames.len(), "frames 0..=T");
    }
}

#[test]
fn mcap_reads_back_with_schemas_counts_times_metadata_and_attachment() {
    let cfg = smoke();
    let p = cfg.env_params().unwrap();
    let eps = recorded(&cfg, 3, 5);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.mcap");
    mcap_log::write(&path, &p, &eps, &run_info(&cfg)).unwrap();
    assert!(!dir.path().join("out.mcap.tmp").exists());
    let buf = std::fs::read(&path).unwrap();
    let frames: usize = eps.iter().map(|e| e.frames.len()).sum();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut last_time: BTreeMap<String, u64> = BTreeMap::new();
    let mut uav0 = Vec::new();
    let mut scenes = Vec::new();
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.clone();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(m.channel.message_encoding, "json");
        let expect = match topic.as_str() {
            "/scene" | "/scene/static" => "foxglove.SceneUpdate",
            "/episode" => "uav_marl.EpisodeSummary",
            t if t.starts_with("/uav/") => "uav_marl.UavStep",
            t => panic!("unexpected topic {t}"),
        };
        assert_eq!(schema.name, expect);
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if let Some(&t) = last_time.get(&topic) {
            assert!(m.log_time > t, "log_time strictly increasing on {topic}");
        }
        last_time.insert(topic.clone(), m.log_time);
        if topic == "/uav/0" {
            uav0.push(v);
        } else if topic == "/scene" {
            assert!(v["entities"].as_array().unwrap().iter().all(|e| e["frame_id"] == "world"));
            scenes.push(v);
        }
        *counts.entry(topic).or_default() += 1;
    }
    let uav_messages: usize = (0..p.n_uavs).map(|i| counts[&format!("/uav/{i}")]).sum();
    assert_eq!(uav_messages, frames * p.n_uavs, "one message per step and UAV");
    assert_eq!(counts["/scene"], frames, "a scene per step");
    assert_eq!(counts["/scene/static"], eps.len(), "the static objects once per episode");
    assert_eq!(counts["/episode"], eps.len());
    let flat: Vec<_> = eps.iter().flat_map(|e| e.frames.iter()).collect();
    for (v, f) in uav0.iter().zip(&flat) {
        assert_eq!(v["x"].as_f64().unwrap() as f32, f.pos[0][0]);
        assert_eq!(v["y"].as_f64().unwrap() as f32, f.pos[0][1]);
        assert_eq!(v["p_t_w"].as_f64().unwrap() as f32, f.power_w[0]);
    }
    // The link to the base station is drawn exactly on the frames whose step was charged:
    // never frame 0, and also the frame on which a UAV finishes its task.
    let mut finishing = 0;
    for (v, f) in scenes.iter().zip(&flat) {
        for i in 0..p.n_uavs {
            let uav = v["entities"].as_array().unwrap().iter().find(|e| e["id"] == format!("uav_{i}")).unwrap();
            let link = uav["lines"].as_array().unwrap().len() == 2;
            assert_eq!(link, f.power_w[i] > 0.0, "UAV {i} at step {}: link {link}, P_T {}", f.step, f.power_w[i]);
            finishing += usize::from(link && !f.working[i]);
        }
    }
    assert!(finishing > 0, "some UAV finishes in the recording");
    let info = mcap_log::inspect(&path).unwrap();
    assert_eq!(info.messages as usize, counts.values().sum::<usize>());
    let run = &info.metadata["run_config"];
    assert_eq!(run["seed"], "7");
    assert_eq!(run["policy"], "oracle");
    assert_eq!(run["config"], cfg.to_toml());
    assert_eq!(info.attachments.len(), 1);
    assert_eq!(info.attachments[0].0, "config.toml");
    assert_eq!(info.attachments[0].2 as usize, cfg.to_toml().len());
    assert!(info.time_range_ns.1 > info.time_range_ns.0);
}

#[test]
fn inspect_names_truncated_and_foreign_files() {
    let cfg = smoke();
    let eps = recorded(&cfg, 2, 1);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("whole.mcap");
    mcap_log::write(&path, &cfg.env_params().unwrap(), &eps, &run_info(&cfg)).unwrap();
    let buf = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &buf[..buf.len() * 2 / 3]).unwrap();
    let err = format!("{:#}", mcap_log::inspect(&cut).unwrap_err());
    assert!(err.contains("truncated") && err.contains("recoverable"), "{err}");
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "not a recording").unwrap();
    let err = format!("{:#}", mcap_log::inspect(&text).unwrap_err());
    assert!(err.contains("not an MCAP file"), "{err}");
}

#[test]
fn pictures_decode_at_their_size() {
    let cfg = smoke();
    let p = cfg.env_params().unwrap();
    let eps = recorded(&cfg, 1, 2);
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("episode.png");
    render::render(&png, &p, &eps[0], &render::title("oracle", &p, &eps[0]), 640).unwrap();
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (640, 640));
    // Not blank: the trajectories and the obstacle are drawn.
    let rgb = img.to_rgb8();
    let coloured = rgb.pixels().filter(|px| px.0.iter().max().unwrap() - px.0.iter().min().unwrap() > 60).count();
    assert!(coloured > 500, "{coloured} coloured pixels");
    let svg = dir.path().join("episode.svg");
    render::render(&svg, &p, &eps[0], "oracle", 640).unwrap();
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    assert!(render::render(&dir.path().join("x.jpg"), &p, &eps[0], "t", 640).is_err());

    let rows: Vec<LogRow> = (1..=5)
        .map(|k| {
            let line = format!(
                "{},1000,{},1,-2,-3,0.5,{},0.1,0.2,10,1,0.5,{},{}",
                k * 1000,
                10 * k,
                0.1 * k as f64,
                100 * k,
                k
            );
            LogRow::parse_csv_line(&line).unwrap()
        })
        .collect();
    let csv = dir.path().join("metrics.csv");
    let text: String = std::iter::once(LogRow::CSV_HEADER.to_string())
        .chain(rows.iter().map(LogRow::csv_line))
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&csv, text).unwrap();
    let back = read_csv(&csv).unwrap();
    assert_eq!(back.len(), 5);
    assert_eq!(back[4].episodes, 5000);
    assert_eq!(back[2].mean_return, 30.0);
    let curve = dir.path().join("reward_curve.png");
    reward_curve(&back, "MA-SAC", &curve).unwrap();
    let img = image::open(&curve).unwrap();
    assert_eq!((img.width(), img.height()), (900, 840));
    std::fs::write(&csv, "episodes,oops\n1,2\n").unwrap();
    assert!(format!("{:#}", read_csv(&csv).unwrap_err()).contains("not a training log"));
    // Progress lines: a row's means, or for a last row with no episode since the one before
    // (its means NaN, as a stop between rows writes it) words instead of NaN.
    let line = rows[2].progress_line();
    assert!(line.contains("episodes    3000  return    30.00  completion 0.300  crash 0.100"), "{line}");
    let empty =
        LogRow::parse_csv_line("5000,0,NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,0.5,NaN,NaN,600,7.2,NaN,NaN,9000").unwrap();
    let line = empty.progress_line();
    assert!(line.contains("no episode finished since the last row") && !line.contains("NaN"), "{line}");
}

#[test]
fn the_large_team_records_and_renders() {
    // Ten UAVs, ten tasks, four obstacles: every UAV and task is in each scene message, and the
    // picture shows them all.
    let cfg = large();
    let p = cfg.env_params().unwrap();
    let eps = recorded(&cfg, 2, 4);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("large.mcap");
    mcap_log::write(&path, &p, &eps, &run_info(&cfg)).unwrap();
    let buf = std::fs::read(&path).unwrap();
    let mut scenes = 0;
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/scene" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let ids: Vec<&str> = v["entities"].as_array().unwrap().iter().map(|e| e["id"].as_str().unwrap()).collect();
            assert!((0..10).all(|i| ids.contains(&format!("uav_{i}").as_str())), "{ids:?}");
            assert_eq!(ids.len(), 20, "ten UAVs and ten tasks: {ids:?}");
            scenes += 1;
        }
    }
    assert_eq!(scenes, eps.iter().map(|e| e.frames.len()).sum::<usize>());
    let png = dir.path().join("large.png");
    render::render(&png, &p, &eps[0], "oracle", 640).unwrap();
    assert_eq!(image::open(&png).unwrap().width(), 640);
}
