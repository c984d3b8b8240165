//! `dem-replay`: publishes an MCAP recording back onto the iceoryx2 services of its run (or of
//! `--run`), in log-time order, byte for byte. SIGINT/SIGTERM stop it. The last line of stdout is
//! a JSON summary (messages per topic).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use clap::Parser;
use dem_recorder::{McapReader, ReplayOptions, Speed, replay_recording};

#[derive(Parser)]
#[command(about = "Replay an MCAP recording onto the iceoryx2 services of a run")]
struct Args {
    /// The MCAP file.
    file: PathBuf,
    /// Publish into this run instead of the recorded one.
    #[arg(long)]
    run: Option<String>,
    /// Only these topics (relative to the run, or full names), comma separated.
    #[arg(long, value_delimiter = ',')]
    topics: Option<Vec<String>>,
    /// Only messages whose log time (ns since the Unix epoch) is >= this.
    #[arg(long)]
    start_ns: Option<u64>,
    /// Only messages whose log time (ns since the Unix epoch) is < this.
    #[arg(long)]
    end_ns: Option<u64>,
    /// Keep the recorded spacing of the messages (default: as fast as possible).
    #[arg(long)]
    realtime: bool,
    /// With --realtime: play this many times faster than recorded.
    #[arg(long, requires = "realtime")]
    rate: Option<f64>,
    /// Print what the file holds (topics, counts, time range, truncation) and exit.
    #[arg(long)]
    info: bool,
    /// Keep the publishers this many milliseconds after the last message (iceoryx2 drops the
    /// samples a vanished publisher left undelivered).
    #[arg(long, default_value_t = 1000)]
    linger_ms: u64,
    /// iceoryx2 node name.
    #[arg(long, default_value = "replay")]
    node_name: String,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let recording = McapReader::open(&args.file)?.read()?;
    if args.info {
        let topics: serde_json::Map<String, serde_json::Value> = recording
            .topics
            .iter()
            .map(|(k, t)| {
                (
                    k.clone(),
                    serde_json::json!({"type": t.type_name, "messages": t.messages, "unknown_type": t.unknown}),
                )
            })
            .collect();
        let info = serde_json::json!({
            "file": args.file.display().to_string(),
            "messages": recording.messages.len(),
            "chunks": recording.chunks,
            "start_ns": recording.messages.first().map(|m| m.log_time),
            "end_ns": recording.messages.last().map(|m| m.log_time),
            "topics": topics,
            "complete": recording.is_complete(),
            "truncation": recording.truncation.as_ref().map(|t| serde_json::json!({
                "offset": t.offset, "lost_bytes": t.lost_bytes, "reason": t.reason,
            })),
            "summary_problem": recording.summary_problem,
        });
        println!("{info}");
        return Ok(());
    }
    if let Some(t) = &recording.truncation {
        eprintln!(
            "dem-replay: {}: truncated ({}); replaying the {} messages before offset {}",
            args.file.display(),
            t.reason,
            recording.messages.len(),
            t.offset
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    let speed = match (args.realtime, args.rate) {
        (false, _) => Speed::Fast,
        (true, None) => Speed::Recorded,
        (true, Some(r)) => Speed::Scaled(r),
    };
    let options = ReplayOptions {
        run: args.run,
        speed,
        topics: args.topics,
        start_ns: args.start_ns,
        end_ns: args.end_ns,
        node_name: args.node_name,
        linger: std::time::Duration::from_millis(args.linger_ms),
    };
    let counts = replay_recording(&recording, &options, &stop)?;
    let mut json = counts.to_json();
    json["file"] = args.file.display().to_string().into();
    json["stopped"] = stop.load(Ordering::Relaxed).into();
    println!("{json}");
    Ok(())
}
