//! `uav-marl inspect`: what an MCAP file holds.

use std::path::PathBuf;

use anyhow::Result;

use uav_marl::log::mcap::{self as mcap_log};

#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// The MCAP file.
    file: PathBuf,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn inspect(args: InspectArgs) -> Result<()> {
    let r = mcap_log::inspect(&args.file)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!("{}: {} messages in {} chunks", args.file.display(), r.messages, r.chunks);
    let (t0, t1) = r.time_range_ns;
    println!("log_time {:.3} s .. {:.3} s ({t0} .. {t1} ns)", t0 as f64 * 1e-9, t1 as f64 * 1e-9);
    println!("{:<12} {:<26} {:<11} {:<9} {:>9}", "topic", "schema", "schema enc", "msg enc", "messages");
    for c in &r.channels {
        println!(
            "{:<12} {:<26} {:<11} {:<9} {:>9}",
            c.topic, c.schema, c.schema_encoding, c.message_encoding, c.messages
        );
    }
    for (name, media, bytes) in &r.attachments {
        println!("attachment {name} ({media}, {bytes} bytes)");
    }
    for (name, entries) in &r.metadata {
        println!("metadata {name}:");
        for (k, v) in entries {
            if v.contains('\n') {
                println!("  {k}: ({} lines)", v.lines().count());
            } else {
                println!("  {k}: {v}");
            }
        }
    }
    Ok(())
}
