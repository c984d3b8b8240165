//! The binaries as processes: `dem-recorder` finishes its file and exits 0 on SIGINT/SIGTERM
//! with a JSON summary, leaves a readable file when SIGKILLed, writes a bag folder; `dem-replay`
//! publishes a file into another run byte for byte and describes it with `--info`.

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::*;
use dem_bus::ports::{self, Svc};
use dem_msgs::*;
use dem_recorder::*;
use iceoryx2::prelude::Node;
use iceoryx2::service::port_factory::PortFactory;

const N: u64 = 20;

fn spawn_recorder(run: &str, extra: &[&str]) -> Result<Child> {
    Command::new(env!("CARGO_BIN_EXE_dem-recorder"))
        .args([
            "--run",
            run,
            "--topics",
            "cell_state,events",
            "--flush-ms",
            "50",
        ])
        .args(["--node-name", &format!("rec_{run}")])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("spawning dem-recorder")
}

fn signal(child: &Child, sig: &str) -> Result<()> {
    let ok = Command::new("kill")
        .args([&format!("-{sig}"), &child.id().to_string()])
        .status()?
        .success();
    if !ok {
        bail!("kill -{sig} {} failed", child.id());
    }
    Ok(())
}

/// Waits until the recorder subscribed to `/dem/<run>/cell_state` and `/dem/<run>/events`.
fn wait_for_subscribers(node: &Node<Svc>, run: &str) -> Result<()> {
    let cells = ports::pubsub::<CellState>(node, run, topics::CELL_STATE)?;
    let events = ports::pubsub::<Event>(node, run, topics::EVENTS)?;
    let deadline = Instant::now() + Duration::from_secs(30);
    while cells.dynamic_config().number_of_subscribers() == 0
        || events.dynamic_config().number_of_subscribers() == 0
    {
        if Instant::now() > deadline {
            bail!("the recorder did not subscribe within 30 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// Publishes N cell states and N events into `run`; returns them.
fn publish(node: &Node<Svc>, run: &str) -> Result<(Vec<CellState>, Vec<Event>)> {
    let cp = ports::pubsub::<CellState>(node, run, topics::CELL_STATE)?
        .publisher_builder()
        .create()?;
    let ep = ports::pubsub::<Event>(node, run, topics::EVENTS)?
        .publisher_builder()
        .create()?;
    let (mut cells, mut events) = (Vec::new(), Vec::new());
    for k in 0..N {
        let mut c = cell_state(k);
        c.header.stamp_ns = wall_clock_ns();
        cp.send_copy(c)?;
        cells.push(c);
        let mut e = event(k);
        e.header.stamp_ns = wall_clock_ns();
        ep.send_copy(e)?;
        events.push(e);
        std::thread::sleep(Duration::from_millis(2));
    }
    // keep the publishers until the recorder has taken everything
    std::thread::sleep(Duration::from_millis(300));
    Ok((cells, events))
}

fn last_json_line(out: &[u8]) -> Result<serde_json::Value> {
    let text = String::from_utf8_lossy(out);
    let line = text.lines().last().context("no output")?;
    serde_json::from_str(line).with_context(|| format!("not JSON: {line}"))
}

fn check_file(path: &Path, cells: &[CellState], events: &[Event]) -> Result<Recording> {
    let rec = McapReader::open(path)?.read()?;
    let got: Vec<Vec<u8>> = rec.typed::<CellState>("cell_state").map(bytes_of).collect();
    assert_eq!(got, cells.iter().map(bytes_of).collect::<Vec<_>>());
    let got: Vec<Vec<u8>> = rec.typed::<Event>("events").map(bytes_of).collect();
    assert_eq!(got, events.iter().map(bytes_of).collect::<Vec<_>>());
    Ok(rec)
}

#[test]
fn sigterm_and_sigint_finish_the_file_and_exit_zero() -> Result<()> {
    for sig in ["TERM", "INT"] {
        let run = unique_run(&format!("bin_{}", sig.to_lowercase()));
        let dir = scratch("bin");
        let out = dir.join("rec.mcap");
        let child = spawn_recorder(&run, &["--out", &out.display().to_string()])?;
        let node = ports::node(&format!("pub_{run}"))?;
        wait_for_subscribers(&node, &run)?;
        let (cells, events) = publish(&node, &run)?;
        signal(&child, sig)?;
        let output = child.wait_with_output()?;
        assert!(
            output.status.success(),
            "SIG{sig}: {:?}\n{}",
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
        let json = last_json_line(&output.stdout)?;
        assert_eq!(json["messages"]["cell_state"], N, "{json}");
        assert_eq!(json["messages"]["events"], N, "{json}");
        assert_eq!(json["total"], 2 * N, "{json}");
        let rec = check_file(&out, &cells, &events)?;
        assert_eq!(rec.source, Source::Summary, "SIG{sig}: a finished file");
    }
    Ok(())
}

#[test]
fn sigkill_leaves_every_flushed_message_readable() -> Result<()> {
    let run = unique_run("bin_kill");
    let bag = scratch("binkill").join("killed");
    let mut child = spawn_recorder(&run, &["--bag-dir", &bag.display().to_string()])?;
    let node = ports::node(&format!("pub_{run}"))?;
    wait_for_subscribers(&node, &run)?;
    let (cells, events) = publish(&node, &run)?; // ends 300 ms after the last message: flushed
    child.kill()?;
    child.wait()?;
    let rec = check_file(&bag.join("killed_0.mcap"), &cells, &events)?;
    assert_eq!(rec.source, Source::Linear);
    let t = rec
        .truncation
        .as_ref()
        .context("a killed file is truncated")?;
    assert_eq!(t.lost_bytes, 0, "{t:?}");
    // metadata.yaml follows the flushes: it counts what the file holds
    let meta = std::fs::read_to_string(bag.join("metadata.yaml"))?;
    assert!(
        meta.contains(&format!("  message_count: {}\n", 2 * N)),
        "{meta}"
    );
    Ok(())
}

#[test]
fn bag_folder_and_replay_into_another_run() -> Result<()> {
    let run = unique_run("bin_bag");
    let bag = scratch("binbag").join("my_bag");
    let child = spawn_recorder(&run, &["--bag-dir", &bag.display().to_string()])?;
    let node = ports::node(&format!("pub_{run}"))?;
    wait_for_subscribers(&node, &run)?;
    let (cells, events) = publish(&node, &run)?;
    signal(&child, "INT")?;
    let output = child.wait_with_output()?;
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let file = bag.join("my_bag_0.mcap");
    check_file(&file, &cells, &events)?;
    let meta = std::fs::read_to_string(bag.join("metadata.yaml"))?;
    assert!(
        meta.contains("relative_file_paths:\n    - \"my_bag_0.mcap\""),
        "{meta}"
    );
    assert!(
        meta.contains(&format!("message_count: {}", 2 * N)),
        "{meta}"
    );

    // --out outside the bag folder is refused
    let other = scratch("binbag2").join("x.mcap");
    let bad = spawn_recorder(
        &run,
        &[
            "--bag-dir",
            &bag.display().to_string(),
            "--out",
            &other.display().to_string(),
        ],
    )?
    .wait_with_output()?;
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("is not in the bag folder"));

    // --info
    let info = Command::new(env!("CARGO_BIN_EXE_dem-replay"))
        .arg(&file)
        .arg("--info")
        .output()?;
    assert!(info.status.success());
    let info = last_json_line(&info.stdout)?;
    assert_eq!(info["messages"], 2 * N);
    assert_eq!(info["complete"], true);

    // replay into another run, at the recorded pace, into subscribers of that run
    let run2 = unique_run("bin_bag2");
    let sub_node = ports::node("sub_bin_bag2")?;
    let cs = ports::pubsub::<CellState>(&sub_node, &run2, topics::CELL_STATE)?
        .subscriber_builder()
        .create()?;
    let es = ports::pubsub::<Event>(&sub_node, &run2, topics::EVENTS)?
        .subscriber_builder()
        .create()?;
    let mut replay = Command::new(env!("CARGO_BIN_EXE_dem-replay"))
        .arg(&file)
        .args(["--run", &run2, "--realtime", "--node-name", "replay_bin"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let (mut got_c, mut got_e) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(30);
    while (got_c.len() + got_e.len()) < 2 * N as usize && Instant::now() < deadline {
        let mut any = false;
        while let Some(s) = cs.receive()? {
            got_c.push(bytes_of(&*s));
            any = true;
        }
        while let Some(s) = es.receive()? {
            got_e.push(bytes_of(&*s));
            any = true;
        }
        if !any {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    let status = replay.wait()?;
    assert!(status.success());
    let mut stdout = String::new();
    if let Some(mut o) = replay.stdout.take() {
        std::io::Read::read_to_string(&mut o, &mut stdout)?;
    }
    let json = last_json_line(stdout.as_bytes())?;
    assert_eq!(json["total"], 2 * N, "{json}");
    assert_eq!(got_c, cells.iter().map(bytes_of).collect::<Vec<_>>());
    assert_eq!(got_e, events.iter().map(bytes_of).collect::<Vec<_>>());
    Ok(())
}
