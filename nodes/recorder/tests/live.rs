//! Live over iceoryx2, in one process: publisher threads and the recorder library record
//! CellState, ServoCommand and Event; the file is replayed into fresh subscribers, whose
//! payload bytes must equal the originals byte for byte.

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use common::*;
use dem_bus::ports::{self, Svc};
use dem_msgs::*;
use dem_recorder::*;
use iceoryx2::port::subscriber::Subscriber;

const N: u64 = 40;
const GAP: Duration = Duration::from_millis(2);

/// Publishes `N` messages made by `make`, stamped with the wall clock at sending, `GAP`
/// apart; returns them as sent.
fn publisher<T: FixedMessage + Send>(
    run: &str,
    topic: &'static str,
    make: fn(u64) -> T,
    stamp: fn(&mut T, u64),
) -> JoinHandle<Result<Vec<T>>> {
    let run = run.to_string();
    std::thread::spawn(move || {
        let node = ports::node(&format!("pub_{}", topic.replace('/', "_")))?;
        let publisher = ports::pubsub::<T>(&node, &run, topic)?
            .publisher_builder()
            .create()?;
        let mut sent = Vec::new();
        for k in 0..N {
            let mut m = make(k);
            stamp(&mut m, wall_clock_ns());
            publisher.send_copy(m)?;
            sent.push(m);
            std::thread::sleep(GAP);
        }
        Ok(sent)
    })
}

fn stamp_header_cs(m: &mut CellState, t: u64) {
    m.header.stamp_ns = t;
}
fn stamp_header_sc(m: &mut ServoCommand, t: u64) {
    m.header.stamp_ns = t;
}
fn stamp_header_ev(m: &mut Event, t: u64) {
    m.header.stamp_ns = t;
}

struct Subs {
    cell: Subscriber<Svc, CellState, ()>,
    cmd: Subscriber<Svc, ServoCommand, ()>,
    ev: Subscriber<Svc, Event, ()>,
    _node: iceoryx2::prelude::Node<Svc>,
}

#[derive(Default, Debug)]
struct Got {
    cell: Vec<Vec<u8>>,
    cmd: Vec<Vec<u8>>,
    ev: Vec<Vec<u8>>,
}

impl Subs {
    fn new(run: &str, node: &str) -> Result<Subs> {
        let n = ports::node(node)?;
        Ok(Subs {
            cell: ports::pubsub::<CellState>(&n, run, topics::CELL_STATE)?
                .subscriber_builder()
                .create()?,
            cmd: ports::pubsub::<ServoCommand>(&n, run, topics::SERVO_COMMAND)?
                .subscriber_builder()
                .create()?,
            ev: ports::pubsub::<Event>(&n, run, topics::EVENTS)?
                .subscriber_builder()
                .create()?,
            _node: n,
        })
    }

    fn drain(&self, got: &mut Got) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = self.cell.receive()? {
            got.cell.push(bytes_of(&*s));
            n += 1;
        }
        while let Some(s) = self.cmd.receive()? {
            got.cmd.push(bytes_of(&*s));
            n += 1;
        }
        while let Some(s) = self.ev.receive()? {
            got.ev.push(bytes_of(&*s));
            n += 1;
        }
        Ok(n)
    }
}

fn join<T>(h: JoinHandle<T>) -> Result<T> {
    h.join().map_err(|_| anyhow::anyhow!("a thread panicked"))
}

fn all_bytes<T: Copy>(v: &[T]) -> Vec<Vec<u8>> {
    v.iter().map(bytes_of).collect()
}

#[test]
fn record_live_then_replay_byte_for_byte() -> Result<()> {
    let run = unique_run("live");
    let dir = scratch("live");
    let path = dir.join("live.mcap");

    // the recorder, on its own thread (iceoryx2 ports are not Send)
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let recorder = {
        let (run, path, stop) = (run.clone(), path.clone(), stop.clone());
        std::thread::spawn(move || -> Result<RecordSummary> {
            let options = WriterOptions {
                chunk_size: 4096,
                ..WriterOptions::default()
            };
            let writer = McapWriter::create(&path, &options)?;
            let mut cfg = RecorderConfig::new(&run);
            cfg.topics = vec!["cell_state".into(), "servo_command".into(), "events".into()];
            cfg.node_name = "recorder_live".into();
            cfg.flush_every = Duration::from_millis(20);
            let mut rec = Recorder::new(cfg, writer)?;
            ready_tx.send(()).context("signalling readiness")?;
            rec.run(&stop)?;
            rec.finish()
        })
    };
    ready_rx
        .recv_timeout(Duration::from_secs(20))
        .context("the recorder did not start")?;

    let cells = publisher(&run, topics::CELL_STATE, cell_state, stamp_header_cs);
    let cmds = publisher(&run, topics::SERVO_COMMAND, servo_command, stamp_header_sc);
    let evs = publisher(&run, topics::EVENTS, event, stamp_header_ev);
    let cells: Vec<CellState> = join(cells)??;
    let cmds: Vec<ServoCommand> = join(cmds)??;
    let evs: Vec<Event> = join(evs)??;
    std::thread::sleep(Duration::from_millis(200));
    stop.store(true, Ordering::Relaxed);
    let summary = join(recorder)??;
    for t in ["cell_state", "servo_command", "events"] {
        assert_eq!(summary.topics[t].written, N, "{t}: {summary:?}");
        assert_eq!(summary.topics[t].invalid, 0);
        assert_eq!(summary.topics[t].non_canonical, 0);
    }

    // the file holds exactly what was published
    let rec = McapReader::open(&path)?.read()?;
    assert_eq!(rec.source, Source::Summary);
    let file_cells: Vec<CellState> = rec.typed::<CellState>("cell_state").copied().collect();
    let file_cmds: Vec<ServoCommand> = rec
        .typed::<ServoCommand>("servo_command")
        .copied()
        .collect();
    let file_evs: Vec<Event> = rec.typed::<Event>("events").copied().collect();
    assert_eq!(all_bytes(&file_cells), all_bytes(&cells));
    assert_eq!(all_bytes(&file_cmds), all_bytes(&cmds));
    assert_eq!(all_bytes(&file_evs), all_bytes(&evs));
    let topic = dem_msgs::topic(&run, "cell_state")?;
    assert!(rec.topics.contains_key(&topic), "{:?}", rec.topics.keys());

    // replay at the recorded pace into fresh subscribers of the same run
    let (ready_tx, ready_rx) = mpsc::channel();
    let listener = {
        let run = run.clone();
        std::thread::spawn(move || -> Result<Got> {
            let subs = Subs::new(&run, "replay_sub")?;
            ready_tx.send(()).context("signalling readiness")?;
            let mut got = Got::default();
            let deadline = Instant::now() + Duration::from_secs(30);
            while (got.cell.len() + got.cmd.len() + got.ev.len()) < 3 * N as usize
                && Instant::now() < deadline
            {
                if subs.drain(&mut got)? == 0 {
                    std::thread::sleep(Duration::from_micros(100));
                }
            }
            Ok(got)
        })
    };
    ready_rx
        .recv_timeout(Duration::from_secs(20))
        .context("the subscriber did not start")?;
    let never = AtomicBool::new(false);
    let options = ReplayOptions {
        speed: Speed::Recorded,
        node_name: "replay_live".into(),
        ..ReplayOptions::default()
    };
    let counts = replay(&path, &options, &never)?;
    assert_eq!(counts.total(), 3 * N, "{counts:?}");
    let got = join(listener)??;
    assert_eq!(got.cell, all_bytes(&cells), "CellState bytes after replay");
    assert_eq!(got.cmd, all_bytes(&cmds), "ServoCommand bytes after replay");
    assert_eq!(got.ev, all_bytes(&evs), "Event bytes after replay");

    // fast, into another run, two topics, a time window: only those messages arrive
    let run2 = unique_run("live2");
    let done = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let listener = {
        let (run2, done) = (run2.clone(), done.clone());
        std::thread::spawn(move || -> Result<Got> {
            let subs = Subs::new(&run2, "replay_sub2")?;
            ready_tx.send(()).context("signalling readiness")?;
            let mut got = Got::default();
            while !done.load(Ordering::Relaxed) {
                if subs.drain(&mut got)? == 0 {
                    std::thread::sleep(Duration::from_micros(100));
                }
            }
            subs.drain(&mut got)?;
            Ok(got)
        })
    };
    ready_rx
        .recv_timeout(Duration::from_secs(20))
        .context("the subscriber did not start")?;
    let (start, end) = (cells[10].header.stamp_ns, cells[16].header.stamp_ns);
    let options = ReplayOptions {
        run: Some(run2.clone()),
        speed: Speed::Fast,
        topics: Some(vec!["cell_state".into(), format!("/dem/{run}/events")]),
        start_ns: Some(start),
        end_ns: Some(end),
        node_name: "replay_live2".into(),
        linger: Duration::from_millis(300),
    };
    let counts = replay(&path, &options, &never)?;
    done.store(true, Ordering::Relaxed);
    let got = join(listener)??;
    assert_eq!(got.cell, all_bytes(&cells[10..16]));
    assert!(got.cmd.is_empty(), "servo_command was filtered out");
    let want_ev: Vec<Event> = evs
        .iter()
        .filter(|e| e.header.stamp_ns >= start && e.header.stamp_ns < end)
        .copied()
        .collect();
    assert_eq!(got.ev, all_bytes(&want_ev));
    assert_eq!(counts.total() as usize, 6 + want_ev.len());
    Ok(())
}

#[test]
fn an_invalid_sample_is_counted_not_recorded() -> Result<()> {
    let run = unique_run("invalid");
    let dir = scratch("invalid");
    let path = dir.join("invalid.mcap");
    let writer = McapWriter::create(&path, &WriterOptions::default())?;
    let mut cfg = RecorderConfig::new(&run);
    cfg.topics = vec!["cell_state".into()];
    cfg.node_name = "recorder_invalid".into();
    let mut rec = Recorder::new(cfg, writer)?;
    let node = ports::node("pub_invalid")?;
    let publisher = ports::pubsub::<CellState>(&node, &run, topics::CELL_STATE)?
        .publisher_builder()
        .create()?;
    let mut bad = cell_state(1);
    bad.solid_fraction = f64::NAN;
    publisher.send_copy(cell_state(0))?;
    publisher.send_copy(bad)?;
    publisher.send_copy(cell_state(2))?;
    let deadline = Instant::now() + Duration::from_secs(5);
    while rec.summary().topics["cell_state"].written + rec.summary().topics["cell_state"].invalid
        < 3
        && Instant::now() < deadline
    {
        rec.poll_once()?;
    }
    let summary = rec.finish()?;
    assert_eq!(summary.topics["cell_state"].written, 2);
    assert_eq!(summary.topics["cell_state"].invalid, 1);
    let json = summary.to_json();
    assert_eq!(json["messages"]["cell_state"], 2);
    assert_eq!(json["invalid"]["cell_state"], 1);
    let file = McapReader::open(&path)?.read()?;
    let got: Vec<&CellState> = file.typed::<CellState>("cell_state").collect();
    assert_eq!(got, vec![&cell_state(0), &cell_state(2)]);
    Ok(())
}

#[test]
fn an_unknown_topic_is_refused_with_the_known_names() {
    let mut cfg = RecorderConfig::new(&unique_run("unknown"));
    // (particles and contacts are recorded too: slices of snapshots)
    cfg.topics = vec!["velocities".into()];
    cfg.node_name = "recorder_unknown".into();
    let writer = McapWriter::new(
        std::io::Cursor::new(Vec::new()),
        "memory",
        "x.mcap",
        &WriterOptions::default(),
    )
    .expect("writer");
    let e = Recorder::new(cfg, writer).err().expect("refused");
    let text = format!("{e:#}");
    assert!(
        text.contains("velocities") && text.contains("cell_state"),
        "{text}"
    );
}
