//! Recorded rollouts as MCAP files for Foxglove (docs/design.md section 5), and their inspection.
//!
//! Topics (all `json` messages with `jsonschema` schemas):
//! - `/scene/static` (`foxglove.SceneUpdate`, shown by the 3D panel): once per episode, at its
//!   start, a deletion of the previous episode's static entities and the new ones (obstacles as
//!   cylinders with their safety buffers, the base station as a cube). On their own topic, so that
//!   after a seek Foxglove (which refills the latest message per topic) still shows them.
//! - `/scene` (`foxglove.SceneUpdate`): per step each UAV as a sphere coloured by state (working
//!   blue, done green, crashed red) with its trajectory so far, its link to the base station on
//!   the frames whose step it was charged for (it transmitted) and a label, and each task point
//!   as a sphere (open orange, done green) with a label; the same entity ids every step, so each
//!   message replaces the last.
//! - `/uav/<i>` (`uav_marl.UavStep`, for the Plot panel): per step and UAV the action, position,
//!   velocity, each reward term, the transmit power `P_T[n]` and the energy so far.
//! - `/episode` (`uav_marl.EpisodeSummary`): per episode the completed tasks, crashes, return,
//!   energy and steps.
//!
//! `log_time` is simulation time in nanoseconds, episodes laid one after another with one empty
//! step between them. A metadata record `run_config` holds the config, seed, policy and
//! checkpoint; the config is attached as `config.toml`. Files are written under
//! `<name>.mcap.tmp` and renamed when complete.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result, bail};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Compression, WriteOptions, Writer};
use serde_json::{Value, json};

use super::rollout::Episode;
use crate::env::EnvParams;
use crate::env::info;

/// Schema name of the scene topic, recognized by Foxglove's 3D panel.
pub const SCENE_SCHEMA: &str = "foxglove.SceneUpdate";
/// Schema name of the per-UAV step topics.
pub const UAV_SCHEMA: &str = "uav_marl.UavStep";
/// Schema name of the episode topic.
pub const EPISODE_SCHEMA: &str = "uav_marl.EpisodeSummary";

/// What a recording says about where it came from (the `run_config` metadata record).
#[derive(Debug, Clone)]
pub struct RunInfo {
    /// The config as TOML (also attached as `config.toml`).
    pub config_toml: String,
    /// Seed of the run.
    pub seed: u64,
    /// Algorithm or policy name (`masac`, `oracle`, `random`).
    pub policy: String,
    /// Checkpoint folder, if a learned policy.
    pub checkpoint: Option<String>,
}

/// Writes `episodes` into one MCAP file at `path` (see the module docs for the layout).
pub fn write(path: &Path, p: &EnvParams, episodes: &[Episode], run: &RunInfo) -> Result<()> {
    if p.dt <= 0.0 {
        bail!("the step length must be positive to lay episodes on a timeline (got {} s)", p.dt);
    }
    let mut tmp_name = path.as_os_str().to_owned();
    tmp_name.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp_name);
    let file = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let options = WriteOptions::new().compression(Some(Compression::Zstd)).profile("").library("uav-marl");
    let mut w = options.create(BufWriter::new(file)).context("cannot start the MCAP file")?;
    let no_meta = BTreeMap::new();
    let scene_schema = w.add_schema(SCENE_SCHEMA, "jsonschema", SCENE_JSONSCHEMA.as_bytes())?;
    let uav_schema = w.add_schema(UAV_SCHEMA, "jsonschema", UAV_JSONSCHEMA.as_bytes())?;
    let episode_schema = w.add_schema(EPISODE_SCHEMA, "jsonschema", EPISODE_JSONSCHEMA.as_bytes())?;
    let scene = w.add_channel(scene_schema, "/scene", "json", &no_meta)?;
    let statics = w.add_channel(scene_schema, "/scene/static", "json", &no_meta)?;
    let uavs: Vec<u16> = (0..p.n_uavs)
        .map(|i| w.add_channel(uav_schema, &format!("/uav/{i}"), "json", &no_meta))
        .collect::<Result<_, _>>()?;
    let summary = w.add_channel(episode_schema, "/episode", "json", &no_meta)?;
    let mut seq = 0u32;
    let mut put = |w: &mut Writer<BufWriter<File>>, channel: u16, t: u64, v: &Value| -> Result<()> {
        seq += 1;
        let header = MessageHeader { channel_id: channel, sequence: seq, log_time: t, publish_time: t };
        w.write_to_known_channel(&header, &serde_json::to_vec(v)?)?;
        Ok(())
    };
    let step_ns = (f64::from(p.dt) * 1e9).round() as u64;
    let mut t0 = 0u64;
    for (k, ep) in episodes.iter().enumerate() {
        put(&mut w, statics, t0, &static_scene(p, ep, t0))?;
        for f in &ep.frames {
            let t = t0 + f.step as u64 * step_ns + 1;
            put(&mut w, scene, t, &frame_scene(p, ep, f.step, t))?;
            for (i, &ch) in uavs.iter().enumerate() {
                let v = json!({
                    "episode": k, "step": f.step, "uav": i, "action": f.actions[i],
                    "x": f.pos[i][0], "y": f.pos[i][1], "vx": f.vel[i][0], "vy": f.vel[i][1],
                    "working": f.working[i], "crashed": f.crashed[i],
                    "r_f": f.terms[i][0], "r_l": f.terms[i][1], "r_c": f.terms[i][2], "e_com_j": f.terms[i][3],
                    "reward": f.reward[i], "p_t_w": f.power_w[i], "energy_j": f.energy_j[i],
                });
                put(&mut w, ch, t, &v)?;
            }
        }
        let end = t0 + ep.frames.len().saturating_sub(1) as u64 * step_ns + 2;
        let s = &ep.summary;
        let v = json!({
            "episode": k, "env": ep.env, "completed_tasks": s[info::COMPLETED], "tasks": p.n_tasks,
            "crashes": s[info::CRASHES], "return": s[info::RETURN], "energy_j": s[info::ENERGY],
            "steps": s[info::STEPS],
        });
        put(&mut w, summary, end, &v)?;
        t0 = end + step_ns;
    }
    let mut meta = BTreeMap::new();
    meta.insert("config".to_string(), run.config_toml.clone());
    meta.insert("seed".to_string(), run.seed.to_string());
    meta.insert("policy".to_string(), run.policy.clone());
    meta.insert("checkpoint".to_string(), run.checkpoint.clone().unwrap_or_default());
    meta.insert("episodes".to_string(), episodes.len().to_string());
    w.write_metadata(&Metadata { name: "run_config".into(), metadata: meta })?;
    w.attach(&Attachment {
        log_time: 0,
        create_time: 0,
        name: "config.toml".into(),
        media_type: "application/toml".into(),
        data: Cow::Borrowed(run.config_toml.as_bytes()),
    })?;
    w.finish().context("cannot finish the MCAP file")?;
    let file = w.into_inner().into_inner().map_err(|e| e.into_error()).context("cannot flush the MCAP file")?;
    file.sync_all()?;
    drop(file);
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
}

const WORLD: &str = "world";
const UAV_BLUE: [f32; 4] = [0.12, 0.47, 0.71, 1.0];
const DONE_GREEN: [f32; 4] = [0.17, 0.63, 0.17, 1.0];
const CRASH_RED: [f32; 4] = [0.84, 0.15, 0.16, 1.0];
const TASK_ORANGE: [f32; 4] = [1.0, 0.5, 0.05, 1.0];

fn stamp(t: u64) -> Value {
    json!({ "sec": t / 1_000_000_000, "nsec": t % 1_000_000_000 })
}

fn color(c: [f32; 4]) -> Value {
    json!({ "r": c[0], "g": c[1], "b": c[2], "a": c[3] })
}

fn pose(x: f32, y: f32, z: f32) -> Value {
    json!({ "position": { "x": x, "y": y, "z": z }, "orientation": { "x": 0, "y": 0, "z": 0, "w": 1 } })
}

fn entity(id: &str, t: u64, parts: Value) -> Value {
    let mut e = json!({
        "timestamp": stamp(t), "frame_id": WORLD, "id": id, "lifetime": stamp(0), "frame_locked": false,
        "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": [],
    });
    for (k, v) in parts.as_object().expect("parts are an object") {
        e[k] = v.clone();
    }
    e
}

fn text(x: f32, y: f32, z: f32, s: &str) -> Value {
    json!({ "pose": pose(x, y, z), "billboard": true, "font_size": 14, "scale_invariant": true,
            "color": color([0.1, 0.1, 0.1, 1.0]), "text": s })
}

/// Size of a UAV or task sphere, m: visible at the arena's scale.
fn marker(p: &EnvParams) -> f32 {
    p.arena / 60.0
}

/// Clears the previous episode and publishes the static objects.
fn static_scene(p: &EnvParams, ep: &Episode, t: u64) -> Value {
    let h = p.altitude;
    let mut entities = Vec::new();
    for (q, o) in ep.layout.obstacles.iter().enumerate() {
        let cyl = |r: f32, c: [f32; 4]| {
            json!({ "pose": pose(o[0], o[1], h), "size": { "x": 2.0 * r, "y": 2.0 * r, "z": 2.0 * h },
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": color(c) })
        };
        let body = cyl(o[2], [0.3, 0.3, 0.3, 1.0]);
        let buffer = cyl(o[2] + p.buffer, [1.0, 0.6, 0.0, 0.25]);
        let label = text(o[0], o[1], 2.0 * h + marker(p), &format!("obstacle {q}"));
        entities.push(entity(&format!("obstacle_{q}"), t, json!({ "cylinders": [body, buffer], "texts": [label] })));
    }
    let [bx, by] = ep.layout.base;
    let s = 1.5 * marker(p);
    let cube = json!({ "pose": pose(bx, by, s / 2.0), "size": { "x": s, "y": s, "z": s }, "color": color([0.2, 0.2, 0.5, 1.0]) });
    entities.push(entity("base", t, json!({ "cubes": [cube], "texts": [text(bx, by, 2.0 * s, "base station")] })));
    json!({ "deletions": [{ "timestamp": stamp(t), "type": 1, "id": "" }], "entities": entities })
}

/// The moving objects at one frame.
fn frame_scene(p: &EnvParams, ep: &Episode, step: usize, t: u64) -> Value {
    let h = p.altitude;
    let s = marker(p);
    let f = &ep.frames[step];
    let [bx, by] = ep.layout.base;
    let mut entities = Vec::new();
    for i in 0..p.n_uavs {
        let [x, y] = f.pos[i];
        let c = if f.crashed[i] {
            CRASH_RED
        } else if f.working[i] {
            UAV_BLUE
        } else {
            DONE_GREEN
        };
        let sphere = json!({ "pose": pose(x, y, h), "size": { "x": s, "y": s, "z": s }, "color": color(c) });
        let points: Vec<Value> =
            ep.frames[..=step].iter().map(|g| json!({ "x": g.pos[i][0], "y": g.pos[i][1], "z": h })).collect();
        let line = |points: Vec<Value>, c: [f32; 4]| {
            json!({ "type": 0, "pose": pose(0.0, 0.0, 0.0), "thickness": 2.0, "scale_invariant": true,
                    "points": points, "color": color(c), "colors": [], "indices": [] })
        };
        let mut lines = vec![line(points, [c[0], c[1], c[2], 0.8])];
        // The link is drawn on the frames whose step was charged: eq. 6 bills a UAV for the
        // step it starts while working (so not frame 0, and still the frame it finishes on).
        if step > 0 && ep.frames[step - 1].working[i] {
            let link = vec![json!({ "x": x, "y": y, "z": h }), json!({ "x": bx, "y": by, "z": 0.0 })];
            lines.push(line(link, [0.5, 0.5, 0.8, 0.5]));
        }
        let label = text(x, y, h + s, &format!("UAV {i}"));
        entities.push(entity(&format!("uav_{i}"), t, json!({ "spheres": [sphere], "lines": lines, "texts": [label] })));
    }
    for (j, task) in ep.layout.tasks.iter().enumerate() {
        let c = if f.task_open[j] { TASK_ORANGE } else { DONE_GREEN };
        let z = h - s;
        let sphere =
            json!({ "pose": pose(task[0], task[1], z), "size": { "x": s, "y": s, "z": s }, "color": color(c) });
        let label = text(task[0], task[1], z - s, &format!("task {j}"));
        entities.push(entity(&format!("task_{j}"), t, json!({ "spheres": [sphere], "texts": [label] })));
    }
    json!({ "deletions": [], "entities": entities })
}

/// The part of Foxglove's `SceneUpdate` schema these files use (JSON Schema).
const SCENE_JSONSCHEMA: &str = r##"{
  "title": "foxglove.SceneUpdate",
  "description": "An update to the entities displayed in a 3D scene",
  "$defs": {
    "time": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
    "vec3": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}},
    "color": {"type": "object", "properties": {"r": {"type": "number"}, "g": {"type": "number"}, "b": {"type": "number"}, "a": {"type": "number"}}},
    "pose": {"type": "object", "properties": {
      "position": {"$ref": "#/$defs/vec3"},
      "orientation": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}}}},
    "shape": {"type": "object", "properties": {"pose": {"$ref": "#/$defs/pose"}, "size": {"$ref": "#/$defs/vec3"}, "color": {"$ref": "#/$defs/color"}}},
    "cylinder": {"type": "object", "properties": {"pose": {"$ref": "#/$defs/pose"}, "size": {"$ref": "#/$defs/vec3"},
      "bottom_scale": {"type": "number"}, "top_scale": {"type": "number"}, "color": {"$ref": "#/$defs/color"}}},
    "line": {"type": "object", "properties": {"type": {"type": "integer", "description": "0 line strip, 1 line loop, 2 line list"},
      "pose": {"$ref": "#/$defs/pose"}, "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
      "points": {"type": "array", "items": {"$ref": "#/$defs/vec3"}}, "color": {"$ref": "#/$defs/color"},
      "colors": {"type": "array", "items": {"$ref": "#/$defs/color"}}, "indices": {"type": "array", "items": {"type": "integer"}}}},
    "text": {"type": "object", "properties": {"pose": {"$ref": "#/$defs/pose"}, "billboard": {"type": "boolean"},
      "font_size": {"type": "number"}, "scale_invariant": {"type": "boolean"}, "color": {"$ref": "#/$defs/color"}, "text": {"type": "string"}}}
  },
  "type": "object",
  "properties": {
    "deletions": {"type": "array", "items": {"type": "object", "properties": {
      "timestamp": {"$ref": "#/$defs/time"}, "type": {"type": "integer", "description": "0 matching id, 1 all"}, "id": {"type": "string"}}}},
    "entities": {"type": "array", "items": {"type": "object", "properties": {
      "timestamp": {"$ref": "#/$defs/time"}, "frame_id": {"type": "string"}, "id": {"type": "string"},
      "lifetime": {"$ref": "#/$defs/time"}, "frame_locked": {"type": "boolean"},
      "metadata": {"type": "array", "items": {"type": "object", "properties": {"key": {"type": "string"}, "value": {"type": "string"}}}},
      "arrows": {"type": "array"}, "triangles": {"type": "array"}, "models": {"type": "array"},
      "cubes": {"type": "array", "items": {"$ref": "#/$defs/shape"}},
      "spheres": {"type": "array", "items": {"$ref": "#/$defs/shape"}},
      "cylinders": {"type": "array", "items": {"$ref": "#/$defs/cylinder"}},
      "lines": {"type": "array", "items": {"$ref": "#/$defs/line"}},
      "texts": {"type": "array", "items": {"$ref": "#/$defs/text"}}}}}
  }
}"##;

const UAV_JSONSCHEMA: &str = r##"{
  "title": "uav_marl.UavStep",
  "description": "One UAV after one step (step 0: the initial state)",
  "type": "object",
  "properties": {
    "episode": {"type": "integer"}, "step": {"type": "integer"}, "uav": {"type": "integer"},
    "action": {"type": "integer", "description": "0 front, 1 back, 2 left, 3 right, 4 hover; -1 at step 0"},
    "x": {"type": "number", "description": "m"}, "y": {"type": "number", "description": "m"},
    "vx": {"type": "number", "description": "m/s"}, "vy": {"type": "number", "description": "m/s"},
    "working": {"type": "boolean"}, "crashed": {"type": "boolean"},
    "r_f": {"type": "number", "description": "task reward R_F (eq. 8)"},
    "r_l": {"type": "number", "description": "distance reward R_L (eq. 8)"},
    "r_c": {"type": "number", "description": "collision reward R_c (eq. 8)"},
    "e_com_j": {"type": "number", "description": "communication energy of the step, J (eq. 6)"},
    "reward": {"type": "number"},
    "p_t_w": {"type": "number", "description": "transmit power charged this step, W (eqs. 3-5)"},
    "energy_j": {"type": "number", "description": "communication energy so far in the episode, J"}
  }
}"##;

const EPISODE_JSONSCHEMA: &str = r##"{
  "title": "uav_marl.EpisodeSummary",
  "type": "object",
  "properties": {
    "episode": {"type": "integer"}, "env": {"type": "integer"},
    "completed_tasks": {"type": "number"}, "tasks": {"type": "integer"}, "crashes": {"type": "number"},
    "return": {"type": "number"}, "energy_j": {"type": "number", "description": "J"}, "steps": {"type": "number"}
  }
}"##;

/// One channel of an inspected file.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChannelInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name (empty without a schema).
    pub schema: String,
    /// Schema encoding.
    pub schema_encoding: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Messages on the channel.
    pub messages: u64,
}

/// What `inspect` reports about an MCAP file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Inspection {
    /// Channels by id.
    pub channels: Vec<ChannelInfo>,
    /// All messages.
    pub messages: u64,
    /// First and last `log_time`, ns.
    pub time_range_ns: (u64, u64),
    /// Chunks in the file.
    pub chunks: u32,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Attachments: name, media type and size in bytes.
    pub attachments: Vec<(String, String, u64)>,
}

/// Reads the summary of an MCAP file; a clear error for a file that is not MCAP, and for a
/// truncated one, how many of its messages are still readable.
pub fn inspect(path: &Path) -> Result<Inspection> {
    let buf = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if buf.len() < 8 || &buf[..8] != mcap::MAGIC {
        bail!("{} is not an MCAP file (it does not start with the MCAP magic bytes)", path.display());
    }
    let summary = match mcap::Summary::read(&buf) {
        Ok(Some(s)) => s,
        Ok(None) => bail!("{} has no summary section; {}", path.display(), recoverable(&buf)),
        Err(e) => bail!("{} is truncated or damaged ({e}); {}", path.display(), recoverable(&buf)),
    };
    let stats = summary.stats.clone().unwrap_or_default();
    let mut channels: Vec<_> = summary.channels.values().cloned().collect();
    channels.sort_by_key(|c| c.id);
    let channels = channels
        .iter()
        .map(|c| ChannelInfo {
            topic: c.topic.clone(),
            schema: c.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
            schema_encoding: c.schema.as_ref().map(|s| s.encoding.clone()).unwrap_or_default(),
            message_encoding: c.message_encoding.clone(),
            messages: stats.channel_message_counts.get(&c.id).copied().unwrap_or(0),
        })
        .collect();
    let mut metadata = BTreeMap::new();
    for index in &summary.metadata_indexes {
        let m = mcap::read::metadata(&buf, index).with_context(|| format!("metadata '{}' unreadable", index.name))?;
        metadata.insert(m.name, m.metadata);
    }
    let attachments =
        summary.attachment_indexes.iter().map(|a| (a.name.clone(), a.media_type.clone(), a.data_size)).collect();
    Ok(Inspection {
        channels,
        messages: stats.message_count,
        time_range_ns: (stats.message_start_time, stats.message_end_time),
        chunks: stats.chunk_count,
        metadata,
        attachments,
    })
}

/// Counts the messages a linear read gets through before the damage.
fn recoverable(buf: &[u8]) -> String {
    let mut n = 0u64;
    let Ok(stream) = mcap::MessageStream::new_with_options(buf, mcap::read::Options::IgnoreEndMagic.into()) else {
        return "no chunk is recoverable".into();
    };
    for m in stream {
        if m.is_err() {
            break;
        }
        n += 1;
    }
    if n == 0 {
        "no chunk is recoverable".into()
    } else {
        format!("{n} messages in its complete chunks are recoverable")
    }
}
