//! How often the recorder polls, and what that costs in samples: its interval follows from the
//! subscriber buffers and the rates it must record without loss; a burst that fills a
//! fixed-size topic's buffer between two passes is recorded whole, and beyond the buffer the
//! oldest samples are lost (so the buffer, not luck, is what the interval relies on); bad
//! settings are refused with the field's name.

mod common;

use std::io::Cursor;
use std::time::Duration;

use anyhow::Result;
use common::*;
use dem_bus::ports;
use dem_msgs::*;
use dem_recorder::*;

fn memory_writer() -> McapWriter<Cursor<Vec<u8>>> {
    McapWriter::new(
        Cursor::new(Vec::new()),
        "memory",
        "x.mcap",
        &WriterOptions::default(),
    )
    .expect("writer")
}

type MemRecorder = Recorder<Cursor<Vec<u8>>>;

/// A recorder of `topics` of a fresh run, with `edit` applied to its default settings; and
/// the run.
fn recorder_of(
    tag: &str,
    topics: &[&str],
    edit: impl FnOnce(&mut RecorderConfig),
) -> Result<(MemRecorder, String)> {
    let run = unique_run(tag);
    let mut cfg = RecorderConfig::new(&run);
    cfg.topics = topics.iter().map(|t| t.to_string()).collect();
    cfg.node_name = format!("recorder_{tag}");
    edit(&mut cfg);
    Ok((Recorder::new(cfg, memory_writer())?, run))
}

fn recorder(
    tag: &str,
    topics: &[&str],
    edit: impl FnOnce(&mut RecorderConfig),
) -> Result<MemRecorder> {
    Ok(recorder_of(tag, topics, edit)?.0)
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

#[test]
fn the_interval_follows_the_buffers_and_the_rates() -> Result<()> {
    // a worker's recorder: fixed-size topics only, each holding max_buffer samples
    let worker = recorder(
        "pace_worker",
        &["cell_state", "events", "job_progress"],
        |_| {},
    )?;
    let smallest = [
        ports::max_buffer::<CellState>(),
        ports::max_buffer::<Event>(),
        ports::max_buffer::<JobProgress>(),
    ]
    .into_iter()
    .min()
    .expect("three topics");
    let want = smallest as f64 / (2.0 * DEFAULT_MAX_RATE_HZ);
    assert!(
        (secs(worker.interval()) - want).abs() < 1e-6,
        "{:?} vs {want} s",
        worker.interval()
    );
    // far less often than the 0.2-1 ms of 8-sample buffers
    assert!(
        worker.interval() >= Duration::from_millis(5),
        "{:?}",
        worker.interval()
    );

    // twice the rate: half the interval
    let fast = recorder(
        "pace_fast",
        &["cell_state", "events", "job_progress"],
        |c| c.max_rate_hz = 2.0 * DEFAULT_MAX_RATE_HZ,
    )?;
    assert!(
        (secs(fast.interval()) - want / 2.0).abs() < 1e-6,
        "{:?}",
        fast.interval()
    );

    // snapshot slices hold BUFFER slices: they set the pace at their own rate
    let slices = recorder("pace_slices", &["cell_state", "particles"], |_| {})?;
    let want = ports::BUFFER as f64 / (2.0 * DEFAULT_MAX_SLICE_RATE_HZ);
    assert!(
        (secs(slices.interval()) - want).abs() < 1e-6,
        "{:?}",
        slices.interval()
    );

    // loss-free results only: no bound but poll_max
    let results = recorder(
        "pace_results",
        &["campaign_results", "points/particles"],
        |c| c.poll_max = Duration::from_millis(7),
    )?;
    assert_eq!(results.interval(), Duration::from_millis(7));
    Ok(())
}

#[test]
fn a_full_buffer_between_two_passes_is_recorded_whole() -> Result<()> {
    let (mut rec, run) = recorder_of("pace_burst", &["cell_state"], |_| {})?;
    let node = ports::node("pub_pace_burst")?;
    let publisher = ports::pubsub::<CellState>(&node, &run, topics::CELL_STATE)?
        .publisher_builder()
        .create()?;
    let buffer = ports::max_buffer::<CellState>();
    // what a topic at max_rate_hz publishes in twice the interval fits
    let per_interval = DEFAULT_MAX_RATE_HZ * secs(rec.interval());
    assert!(
        2.0 * per_interval <= buffer as f64 + 1e-9,
        "{per_interval} per interval"
    );

    for k in 0..buffer as u64 {
        publisher.send_copy(cell_state(k))?;
    }
    assert_eq!(rec.poll_once()?, buffer);
    assert_eq!(rec.summary().topics["cell_state"].written, buffer as u64);

    // three more than the buffer: the three oldest are overwritten
    let extra = 3u64;
    let first = buffer as u64;
    for k in first..first + buffer as u64 + extra {
        publisher.send_copy(cell_state(k))?;
    }
    assert_eq!(rec.poll_once()?, buffer);
    let summary = rec.finish()?;
    assert_eq!(summary.topics["cell_state"].written, 2 * buffer as u64);
    Ok(())
}

#[test]
fn bad_pacing_settings_are_refused_naming_the_field() {
    type Edit = fn(&mut RecorderConfig);
    let bad: [(&str, Edit); 6] = [
        ("max_rate_hz", |c| c.max_rate_hz = 0.0),
        ("max_rate_hz", |c| c.max_rate_hz = f64::NAN),
        ("max_rate_hz", |c| c.max_rate_hz = 2.0 * MAX_RATE_HZ),
        ("max_slice_rate_hz", |c| {
            c.max_slice_rate_hz = 0.5 * MIN_RATE_HZ
        }),
        ("poll_max", |c| c.poll_max = Duration::ZERO),
        ("poll_max", |c| c.poll_max = 2 * MAX_POLL_MAX),
    ];
    for (field, edit) in bad {
        let mut cfg = RecorderConfig::new("pace_bad");
        edit(&mut cfg);
        let e = cfg.validate().expect_err("refused");
        let text = format!("{e:#}");
        assert!(
            text.contains(field) && text.contains("must be within"),
            "{text}"
        );
        // and the recorder refuses it before it opens anything
        let e = Recorder::new(cfg, memory_writer()).err().expect("refused");
        assert!(format!("{e:#}").contains(field));
    }
    assert!(RecorderConfig::new("pace_good").validate().is_ok());
}
