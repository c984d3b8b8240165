//! `dem-recorder`: records the topics of a run (fixed-size messages and snapshot slices) from iceoryx2 into an MCAP file with
//! rosbag2 conventions. SIGINT/SIGTERM finish the file (summary, indexes) and exit 0. The last
//! line of stdout is a JSON summary (messages per topic).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use dem_recorder::{
    Compression, DEFAULT_TOPICS, McapWriter, Recorder, RecorderConfig, WriterOptions,
    write_bag_info, write_bag_metadata,
};

#[derive(Parser)]
#[command(about = "Record the topics of a run (iceoryx2) into an MCAP file (rosbag2 conventions)")]
struct Args {
    /// Run id (a ROS 2 name token): the services are /dem/<run>/<topic>.
    #[arg(long)]
    run: String,
    /// The MCAP file to write (truncated if it exists). Optional with --bag-dir.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Topics relative to the run, comma separated; a topic's type follows from its last
    /// segment (cell_state, servo_input, servo_command, events, node_state, job_request,
    /// job_progress, job_result, campaign_results, servo_lifecycle; particles and contacts
    /// are snapshot slices, recorded as ParticleSnapshot / ContactSnapshot).
    #[arg(long, value_delimiter = ',', default_values_t = DEFAULT_TOPICS.iter().map(|s| s.to_string()))]
    topics: Vec<String>,
    /// Make DIR a rosbag2 bag folder: the MCAP file goes into it (default name
    /// <DIR name>_0.mcap) and DIR/metadata.yaml is written on exit.
    #[arg(long)]
    bag_dir: Option<PathBuf>,
    /// Target uncompressed chunk size, bytes.
    #[arg(long, default_value_t = mcap::WriteOptions::DEFAULT_CHUNK_SIZE)]
    chunk_size: u64,
    /// Close the open chunk and flush the file every this many milliseconds.
    #[arg(long, default_value_t = 1000)]
    flush_ms: u64,
    /// Highest rate of one fixed-size topic recorded without loss, Hz (1..=1e6). The time
    /// between polls follows from it and the subscriber buffers: half the time such a topic
    /// takes to fill its buffer.
    #[arg(long, default_value_t = dem_recorder::DEFAULT_MAX_RATE_HZ)]
    max_rate_hz: f64,
    /// The same for the snapshot slice topics (particles, contacts), Hz (1..=1e6).
    #[arg(long, default_value_t = dem_recorder::DEFAULT_MAX_SLICE_RATE_HZ)]
    max_slice_rate_hz: f64,
    /// Longest time between polls, microseconds (100..=1000000): bounds the wait of a
    /// loss-free publisher and the reaction to a signal.
    #[arg(long, default_value_t = dem_recorder::DEFAULT_POLL_MAX.as_micros() as u64)]
    poll_max_us: u64,
    /// Chunk compression: zstd, lz4 or none.
    #[arg(long, default_value = "zstd")]
    compression: String,
    /// iceoryx2 node name.
    #[arg(long, default_value = "recorder")]
    node_name: String,
    /// Stop (finishing the file) when the process that started this one exits.
    #[arg(long)]
    exit_with_parent: bool,
}

/// The MCAP path: `--out`, which must lie in the bag folder if there is one, or
/// `<DIR>/<DIR name>_0.mcap`.
fn output_path(out: Option<&Path>, bag_dir: Option<&Path>) -> Result<PathBuf> {
    match (out, bag_dir) {
        (Some(out), None) => Ok(out.to_path_buf()),
        (None, None) => bail!("give --out FILE.mcap, or --bag-dir DIR"),
        (out, Some(dir)) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("creating bag folder {}", dir.display()))?;
            let dir_c = dir
                .canonicalize()
                .with_context(|| format!("resolving bag folder {}", dir.display()))?;
            match out {
                None => {
                    let name = dir_c
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_else(|| "bag".to_string());
                    Ok(dir.join(format!("{name}_0.mcap")))
                }
                Some(out) => {
                    let parent = match out.parent() {
                        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
                        _ => PathBuf::from("."),
                    };
                    let parent_c = parent
                        .canonicalize()
                        .with_context(|| format!("resolving the folder of {}", out.display()))?;
                    if parent_c != dir_c {
                        bail!(
                            "--out {} is not in the bag folder {}: a bag's files lie directly \
                             in its folder (or omit --out)",
                            out.display(),
                            dir.display()
                        );
                    }
                    Ok(out.to_path_buf())
                }
            }
        }
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    dem_msgs::validate_token("run id", &args.run)?;
    let compression = match args.compression.as_str() {
        "zstd" => Compression::Zstd,
        "lz4" => Compression::Lz4,
        "none" => Compression::None,
        other => bail!("--compression {other}: allowed zstd, lz4, none"),
    };
    let out = output_path(args.out.as_deref(), args.bag_dir.as_deref())?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    if args.exit_with_parent {
        dem_ports::parent::stop_when_parent_exits(stop.clone(), "dem-recorder");
    }
    let options = WriterOptions {
        chunk_size: args.chunk_size,
        compression,
        ..WriterOptions::default()
    };
    let cfg = RecorderConfig {
        run: args.run.clone(),
        topics: args.topics.clone(),
        max_rate_hz: args.max_rate_hz,
        max_slice_rate_hz: args.max_slice_rate_hz,
        poll_max: Duration::from_micros(args.poll_max_us),
        flush_every: Duration::from_millis(args.flush_ms),
        node_name: args.node_name.clone(),
    };
    // before the file is created: a bad value leaves nothing behind
    cfg.validate()
        .context("--max-rate-hz, --max-slice-rate-hz or --poll-max-us")?;
    let writer = McapWriter::create(&out, &options)?;
    let mut recorder = Recorder::new(cfg, writer)?;
    eprintln!(
        "dem-recorder: recording {} of run {} into {}, polling every {:.1} ms",
        args.topics.join(", "),
        args.run,
        out.display(),
        recorder.interval().as_secs_f64() * 1e3
    );
    let start = Instant::now();
    // in a bag folder, metadata.yaml follows every flush, so it matches the file even after a
    // kill; on a normal exit it is rewritten from the finished file
    let file_name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let result = match &args.bag_dir {
        Some(dir) => {
            write_bag_info(dir, &recorder.writer_mut().stats().bag_info(&file_name))?;
            recorder.run_with(&stop, |stats| {
                write_bag_info(dir, &stats.bag_info(&file_name)).map(|_| ())
            })
        }
        None => recorder.run(&stop),
    };
    // finish the file whatever happened, so what was recorded stays readable
    let summary = recorder.finish()?;
    result?;
    let metadata = match &args.bag_dir {
        Some(dir) => Some(write_bag_metadata(dir)?),
        None => None,
    };
    let mut json = summary.to_json();
    json["file"] = out.display().to_string().into();
    json["run"] = args.run.into();
    json["seconds"] = start.elapsed().as_secs_f64().into();
    if let Some(m) = metadata {
        json["bag_metadata"] = m.display().to_string().into();
    }
    println!("{json}");
    Ok(())
}
