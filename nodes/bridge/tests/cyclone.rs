//! dem-bridge against a foreign DDS implementation (Eclipse Cyclone DDS from Python), all DDS
//! traffic inside a network namespace the test creates (only `lo`, multicast routed on it).
//! iceoryx2 shared memory is shared across network namespaces, so the test's own iceoryx2
//! ports and a real dem-servo run outside while the bridge and the Python peer run inside.
//!
//! Needs root (CAP_SYS_ADMIN for `unshare -n`) and `python3` with `pip install cyclonedds`
//! (`.ci/run` installs it); without them the tests FAIL, saying what is missing.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use dem_bridge::CODE_BRIDGE_REJECTED;
use dem_msgs::{CellState, Event, Header, LifecycleCommand};
use dem_ports::{self as ports};
use iceoryx2::prelude::PortFactory as _;

/// Cyclone on `lo` only, multicast allowed.
const CYCLONE_URI: &str = "<CycloneDDS><Domain Id=\"any\"><General><Interfaces>\
    <NetworkInterface name=\"lo\" multicast=\"true\"/></Interfaces>\
    <AllowMulticast>true</AllowMulticast></General></Domain></CycloneDDS>";

fn peer_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/cyclone_peer.py")
}

fn unique_run(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "br{tag}_{}_{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// Fails (never skips) when python3 or cyclonedds is missing.
fn require_cyclonedds() {
    let out = Command::new("python3")
        .args(["-c", "import cyclonedds.domain, cyclonedds.idl"])
        .output();
    match out {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "the Python Cyclone DDS peer is missing: install it with `python3 -m pip install \
             cyclonedds` (.ci/run does): {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!(
            "python3 is missing ({e}): install python3, then `python3 -m pip install cyclonedds`"
        ),
    }
}

/// A network namespace held open by a `sleep` child, with `lo` up and multicast routed on it.
struct Netns {
    holder: Child,
}

impl Netns {
    fn new() -> Netns {
        let probe = Command::new("unshare").args(["-n", "true"]).output();
        match probe {
            Ok(o) if o.status.success() => {}
            Ok(o) => panic!(
                "cannot create a network namespace: `unshare -n` failed ({}): this test needs \
                 root, i.e. the CAP_SYS_ADMIN capability (CI runs as root); it does not skip",
                String::from_utf8_lossy(&o.stderr).trim()
            ),
            Err(e) => panic!(
                "cannot create a network namespace: `unshare` (util-linux) could not run: {e}; \
                 this test needs util-linux and root (CAP_SYS_ADMIN)"
            ),
        }
        let holder = Command::new("unshare")
            .args(["-n", "sleep", "600"])
            .stdin(Stdio::null())
            .spawn()
            .expect("spawning the namespace holder");
        let ns = Netns { holder };
        let own = std::fs::read_link("/proc/self/ns/net").unwrap();
        let t0 = Instant::now();
        loop {
            let theirs = std::fs::read_link(format!("/proc/{}/ns/net", ns.holder.id()));
            if matches!(&theirs, Ok(l) if *l != own) {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "the namespace holder never entered a new network namespace"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        for args in [
            &["link", "set", "lo", "up"][..],
            &["link", "set", "lo", "multicast", "on"],
            &["route", "add", "224.0.0.0/4", "dev", "lo"],
        ] {
            let o = ns.command("ip").args(args).output().unwrap();
            assert!(
                o.status.success(),
                "ip {args:?} in the namespace: {} (needs CAP_NET_ADMIN)",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        // nothing but lo in there
        let links = ns.command("ip").args(["-o", "link"]).output().unwrap();
        let links = String::from_utf8_lossy(&links.stdout).to_string();
        assert_eq!(links.lines().count(), 1, "{links}");
        ns
    }

    /// `program` inside the namespace.
    fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("nsenter");
        c.arg(format!("--net=/proc/{}/ns/net", self.holder.id()))
            .arg("--")
            .arg(program);
        c.env("CYCLONEDDS_URI", CYCLONE_URI)
            .env_remove("ROS_DOMAIN_ID")
            .env("IOX2_LOG_LEVEL", "Error");
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = self.holder.kill();
        let _ = self.holder.wait();
    }
}

/// A child whose output lines arrive on channels; killed on drop.
struct Proc {
    name: String,
    child: Child,
    out: Receiver<String>,
    err: Receiver<String>,
    out_lines: Vec<String>,
    err_lines: Vec<String>,
}

impl Proc {
    fn spawn(name: &str, mut cmd: Command) -> Proc {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        let (tx, out) = channel();
        let stdout = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for l in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(l);
            }
        });
        let (tx, err) = channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for l in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(l);
            }
        });
        Proc {
            name: name.to_string(),
            child,
            out,
            err,
            out_lines: Vec::new(),
            err_lines: Vec::new(),
        }
    }

    fn drain(&mut self) {
        while let Ok(l) = self.out.try_recv() {
            self.out_lines.push(l);
        }
        while let Ok(l) = self.err.try_recv() {
            self.err_lines.push(l);
        }
    }

    /// After the process exited: every line it wrote, up to the end of both pipes (the reader
    /// threads then hang up), waiting at most `timeout` in all (a child the process left
    /// behind may hold the pipes open). A fixed pause instead lost the last lines, which a
    /// node prints as it ends, on a loaded machine.
    fn drain_to_end(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        for (rx, lines) in [
            (&self.out, &mut self.out_lines),
            (&self.err, &mut self.err_lines),
        ] {
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match rx.recv_timeout(left) {
                    Ok(l) => lines.push(l),
                    Err(_) => break,
                }
            }
        }
    }

    /// Waits for a line of stdout (or stderr) containing `needle`.
    fn wait_line(&mut self, needle: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            self.drain();
            if let Some(l) = self
                .out_lines
                .iter()
                .chain(&self.err_lines)
                .find(|l| l.contains(needle))
            {
                return l.clone();
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                self.drain_to_end(Duration::from_secs(10));
                if let Some(l) = self
                    .out_lines
                    .iter()
                    .chain(&self.err_lines)
                    .find(|l| l.contains(needle))
                {
                    return l.clone();
                }
                panic!(
                    "{} exited ({status}) before `{needle}`:\n{}",
                    self.name,
                    self.dump()
                );
            }
            assert!(
                t0.elapsed() < timeout,
                "{}: no `{needle}` within {timeout:?}:\n{}",
                self.name,
                self.dump()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn wait_exit(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                self.drain_to_end(Duration::from_secs(10));
                return s;
            }
            if t0.elapsed() > timeout {
                self.drain();
                panic!(
                    "{} did not exit within {timeout:?}:\n{}",
                    self.name,
                    self.dump()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGTERM, then wait.
    fn stop(&mut self) -> std::process::ExitStatus {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        self.wait_exit(Duration::from_secs(10))
    }

    fn json_lines(&mut self) -> Vec<serde_json::Value> {
        self.drain();
        self.out_lines
            .iter()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    fn dump(&self) -> String {
        format!(
            "--- stdout\n{}\n--- stderr\n{}",
            self.out_lines.join("\n"),
            self.err_lines.join("\n")
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn start_bridge(ns: &Netns, run: &str, topics: &str) -> Proc {
    let dir = std::env::temp_dir().join(format!("dem_bridge_test_{run}"));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("bridge.toml");
    std::fs::write(&cfg, format!("run = \"{run}\"\npoll_ms = 1\n{topics}")).unwrap();
    let mut c = ns.command(env!("CARGO_BIN_EXE_dem-bridge"));
    c.arg("run").arg("--config").arg(&cfg);
    let mut p = Proc::spawn("dem-bridge", c);
    p.wait_line("dem-bridge: ready", Duration::from_secs(20));
    p
}

fn python(ns: &Netns, args: &[&str]) -> Proc {
    let mut c = ns.command("python3");
    c.arg("-u").arg(peer_script()).args(args);
    Proc::spawn(&format!("cyclone_peer {}", args[0]), c)
}

fn cell_state(k: u64) -> CellState {
    let x = k as f64;
    CellState {
        header: Header {
            stamp_ns: 1_000_000 + k,
            step: 100 * k,
            time: 0.25 * x,
        },
        cell_matrix: [30.0 + 0.001 * x, 0.01, -0.02, 30.0 - 0.001 * x],
        stress: [1.0 + x, 2.0 + x, -0.125],
        strain: [1e-4 * x, -2e-4 * x, 3e-6],
        log_strain: [1e-4 * x, -2e-4 * x, 3e-6],
        velocity_gradient: [-1e-5, 2e-7, 2e-7, 1e-5],
        max_unbalanced_force: 1e-3 / (1.0 + x),
        max_unbalanced_torque: 2e-3,
        kinetic_energy: 3e-7,
        elastic_energy: 0.5,
        coordination: 4.0,
        coordination_non_rattlers: 4.2,
        solid_fraction: 0.82,
        particles: 400,
        contacts: 800 + k as u32,
    }
}

/// Calls `publish(k)` for k = 1, 2, ... every `period` until the Python reader ends (it has
/// read what it waits for); fails after `timeout`.
fn publish_until_read(
    reader: &mut Proc,
    bridge: &Proc,
    period: Duration,
    timeout: Duration,
    mut publish: impl FnMut(u64),
) {
    let t0 = Instant::now();
    for k in 1u64.. {
        publish(k);
        std::thread::sleep(period);
        if reader.child.try_wait().unwrap().is_some() {
            return;
        }
        assert!(
            t0.elapsed() < timeout,
            "the reader got too few samples:\n{}\n{}",
            reader.dump(),
            bridge.dump()
        );
    }
}

/// Waits for the Python reader to end, and its samples with their arrival times (at least
/// `count`).
fn read_samples(reader: &mut Proc, bridge: &Proc, count: usize) -> Vec<(serde_json::Value, f64)> {
    let status = reader.wait_exit(Duration::from_secs(5));
    assert!(status.success(), "{}\n{}", reader.dump(), bridge.dump());
    let samples: Vec<(serde_json::Value, f64)> = reader
        .json_lines()
        .into_iter()
        .filter_map(|v| Some((v.get("sample")?.clone(), v.get("t")?.as_f64()?)))
        .collect();
    assert!(samples.len() >= count, "{}", reader.dump());
    samples
}

/// Mean interval between the arrivals of `samples`, seconds.
fn mean_interval(samples: &[(serde_json::Value, f64)]) -> f64 {
    let span = samples.last().map_or(0.0, |s| s.1) - samples.first().map_or(0.0, |s| s.1);
    span / (samples.len().max(2) - 1) as f64
}

/// Stops the bridge (it must exit cleanly) and returns its counters line of `topic_dir`
/// (`cell_state ToRos`).
fn stop_and_stats(bridge: &mut Proc, topic_dir: &str) -> String {
    let status = bridge.stop();
    assert!(status.success(), "{}", bridge.dump());
    bridge
        .err_lines
        .iter()
        .find(|l| l.contains(topic_dir))
        .cloned()
        .unwrap_or_default()
}

fn json_f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// (a) CellState published on iceoryx2 reaches a Cyclone DDS subscriber with the IDL of
/// `dem_msgs::msg::dds_::CellState_`, every field intact, no faster than the rate limit; an
/// invalid local message is not forwarded.
#[test]
fn cyclone_subscriber_receives_bridged_cell_states() {
    require_cyclonedds();
    let ns = Netns::new();
    let run = unique_run("a");
    let node = ports::node(&format!("test_pub_{run}")).unwrap();
    let service = ports::pubsub::<CellState>(&node, &run, "cell_state").unwrap();
    let publisher = service.publisher_builder().create().unwrap();
    let count = 8;
    let mut reader = python(
        &ns,
        &[
            "read",
            "--topic",
            &format!("rt/dem/{run}/cell_state"),
            "--type",
            "CellState",
            "--count",
            &count.to_string(),
            "--timeout",
            "25",
        ],
    );
    reader.wait_line("\"ready\"", Duration::from_secs(15));
    let mut bridge = start_bridge(
        &ns,
        &run,
        "[[topic]]\nname = \"cell_state\"\ndirection = \"to_ros\"\nrate_hz = 50\ndepth = 50\n",
    );
    // publish at ~200 Hz until the reader has enough; every 7th is invalid (NaN stress)
    let mut invalid_steps = Vec::new();
    publish_until_read(
        &mut reader,
        &bridge,
        Duration::from_millis(5),
        Duration::from_secs(30),
        |k| {
            let mut m = cell_state(k);
            if k.is_multiple_of(7) {
                m.stress[1] = f64::NAN;
                invalid_steps.push(m.header.step);
            }
            publisher.send_copy(m).unwrap();
        },
    );
    let samples = read_samples(&mut reader, &bridge, count);
    for (s, _) in &samples {
        let step = s["header"]["step"].as_u64().unwrap();
        assert!(
            !invalid_steps.contains(&step),
            "invalid message forwarded: {s}"
        );
        let k = step / 100;
        let want = cell_state(k);
        assert_eq!(s["header"]["stamp_ns"].as_u64(), Some(want.header.stamp_ns));
        assert_eq!(s["header"]["time"].as_f64(), Some(want.header.time));
        assert_eq!(json_f64s(&s["cell_matrix"]), want.cell_matrix);
        assert_eq!(json_f64s(&s["stress"]), want.stress);
        assert_eq!(json_f64s(&s["strain"]), want.strain);
        assert_eq!(json_f64s(&s["log_strain"]), want.log_strain);
        assert_eq!(json_f64s(&s["velocity_gradient"]), want.velocity_gradient);
        assert_eq!(
            s["max_unbalanced_force"].as_f64(),
            Some(want.max_unbalanced_force)
        );
        assert_eq!(s["solid_fraction"].as_f64(), Some(want.solid_fraction));
        assert_eq!(
            s["coordination_non_rattlers"].as_f64(),
            Some(want.coordination_non_rattlers)
        );
        assert_eq!(s["particles"].as_u64(), Some(400));
        assert_eq!(s["contacts"].as_u64(), Some(u64::from(want.contacts)));
    }
    // the rate limit: 50 Hz while ~200 Hz are published
    let mean = mean_interval(&samples);
    assert!(mean > 0.014, "mean interval {mean} s under a 50 Hz limit");
    let stats = stop_and_stats(&mut bridge, "cell_state ToRos");
    assert!(
        stats.contains("rate-limited") && !stats.contains("refused 0,"),
        "{stats}"
    );
    eprintln!("{stats}");
}

fn dem_servo() -> PathBuf {
    let bin = Path::new(env!("CARGO_BIN_EXE_dem-bridge"))
        .parent()
        .unwrap()
        .join("dem-servo");
    assert!(
        bin.exists(),
        "{} is missing: build it first (`cargo build --release -p dem-bus`; the workspace test \
         command builds it)",
        bin.display()
    );
    bin
}

fn dem_sim() -> PathBuf {
    dem_servo().with_file_name("dem-sim")
}

/// (d) A set-point published by a Cyclone DDS node reaches a running `dem-sim` over the
/// bridge, validated on the way: the simulator applies it at the next boundary and its answer
/// (bridged back to DDS) says so.
#[test]
fn cyclone_setpoints_change_the_targets_of_a_running_simulator() {
    require_cyclonedds();
    let ns = Netns::new();
    let run = unique_run("d");
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/tests/fixtures/a4_400.lab.json");
    let mut sim_cmd = Command::new(dem_sim());
    sim_cmd
        .args(["--run", &run, "--checkpoint", fixture.to_str().unwrap()])
        .args(["--periods", "200000", "--compose-servo"])
        .args(["--servo-modulus", "5000", "--servo-relax-time", "0.2"])
        .env("IOX2_LOG_LEVEL", "Error");
    let mut sim = Proc::spawn("dem-sim", sim_cmd);
    let mut bridge = start_bridge(
        &ns,
        &run,
        "[[topic]]\nname = \"setpoint\"\ndirection = \"from_ros\"\n\
         [[topic]]\nname = \"events\"\ndirection = \"to_ros\"\n",
    );
    let mut peer = python(
        &ns,
        &[
            "setpoint",
            "--run",
            &run,
            "--targets",
            "1:1.05,0:0.0001,1:0",
            "--sequence",
            "77",
            "--timeout",
            "25",
        ],
    );
    let status = peer.wait_exit(Duration::from_secs(30));
    assert!(
        status.success(),
        "{}\n{}\n{}",
        peer.dump(),
        bridge.dump(),
        sim.dump()
    );
    let applied = peer
        .json_lines()
        .into_iter()
        .filter_map(|v| v.get("event").cloned())
        .find(|e| e["code"].as_u64() == Some(u64::from(dem_msgs::SetpointCommand::EVENT_APPLIED)))
        .unwrap_or_else(|| panic!("no applied event\n{}", peer.dump()));
    let text = applied["text"].as_str().unwrap();
    assert!(
        text.starts_with("setpoint 77 applied at step ") && text.contains("Stress(1.05)"),
        "{text}"
    );
    sim.stop();
    let status = bridge.stop();
    assert!(status.success(), "{}", bridge.dump());
}

/// (b) The bridge shows in the ROS 2 graph (`ros_discovery_info`) as `/dem/<run>/dem_bridge`,
/// and LifecycleCommands published by a Cyclone DDS node reach a real dem-servo over the
/// bridge: it accepts `deactivate_at_step`, answers on `events` (bridged back to DDS), and
/// stops on `shutdown`.
#[test]
fn cyclone_lifecycle_commands_reach_a_dem_servo() {
    require_cyclonedds();
    let ns = Netns::new();
    let run = unique_run("b");
    let servo_name = format!("servo_{run}");
    let node = ports::node(&format!("test_obs_{run}")).unwrap();
    let lifecycle = ports::pubsub::<LifecycleCommand>(&node, &run, "servo_lifecycle").unwrap();
    let observed = lifecycle.subscriber_builder().create().unwrap();
    let mut servo_cmd = Command::new(dem_servo());
    servo_cmd
        .args(["--run", &run, "--node-name", &servo_name])
        .args(["--modulus", "5000", "--relax-time", "0.2"])
        .env("IOX2_LOG_LEVEL", "Error");
    let mut servo = Proc::spawn("dem-servo", servo_cmd);
    // the servo subscribes to servo_lifecycle: 2 subscribers with ours
    let t0 = Instant::now();
    while lifecycle.dynamic_config().number_of_subscribers() < 2 {
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "dem-servo never subscribed:\n{}",
            servo.dump()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut bridge = start_bridge(
        &ns,
        &run,
        "[[topic]]\nname = \"servo_lifecycle\"\ndirection = \"from_ros\"\n\
         [[topic]]\nname = \"events\"\ndirection = \"to_ros\"\n",
    );
    // the bridge is in the ROS 2 graph: node dem_bridge in /dem/<run>, with its reader and writer
    let mut graph = python(
        &ns,
        &[
            "graph",
            "--namespace",
            &format!("/dem/{run}"),
            "--node",
            "dem_bridge",
            "--timeout",
            "15",
        ],
    );
    let status = graph.wait_exit(Duration::from_secs(25));
    assert!(status.success(), "{}\n{}", graph.dump(), bridge.dump());
    let me = graph
        .json_lines()
        .into_iter()
        .find(|v| v["node"].as_str() == Some(&format!("/dem/{run}/dem_bridge")))
        .unwrap();
    assert!(
        me["readers"].as_u64() >= Some(1) && me["writers"].as_u64() >= Some(1),
        "{me}"
    );
    let mut peer = python(
        &ns,
        &[
            "lifecycle",
            "--run",
            &run,
            "--node",
            &servo_name,
            "--command",
            "1:5000:41",
            "--command",
            "2:0:42",
            "--timeout",
            "25",
        ],
    );
    let status = peer.wait_exit(Duration::from_secs(30));
    assert!(
        status.success(),
        "{}\n{}\n{}",
        peer.dump(),
        bridge.dump(),
        servo.dump()
    );
    let events: Vec<serde_json::Value> = peer
        .json_lines()
        .into_iter()
        .filter_map(|v| v.get("event").cloned())
        .collect();
    let accepted = |seq: u64| {
        events.iter().any(|e| {
            e["code"].as_u64() == Some(u64::from(LifecycleCommand::EVENT_ACCEPTED))
                && e["text"]
                    .as_str()
                    .unwrap()
                    .contains(&format!("`{servo_name}`: lifecycle command {seq} accepted"))
        })
    };
    assert!(accepted(41) && accepted(42), "{events:?}");
    // the servo stopped on the shutdown
    let status = servo.wait_exit(Duration::from_secs(10));
    assert!(status.success(), "{}", servo.dump());
    // and the commands on shared memory are exactly what the peer sent
    let mut got = Vec::new();
    while let Some(s) = observed.receive().unwrap() {
        got.push(*s);
    }
    assert_eq!(got.len(), 2, "{got:?}");
    assert_eq!(got[0].node_name().unwrap(), servo_name);
    assert_eq!(
        (got[0].transition, got[0].at_step, got[0].sequence),
        (1, 5000, 41)
    );
    assert_eq!((got[1].transition, got[1].sequence), (2, 42));
    let status = bridge.stop();
    assert!(status.success(), "{}", bridge.dump());
}

/// (c) Malformed and out-of-range DDS samples (NaN, unknown code, empty / too long name, a
/// sample too short or too long for the type) are refused: nothing reaches shared memory, the
/// bridge keeps running, and an Event naming the field is published for each.
#[test]
fn malformed_dds_samples_are_refused_with_the_field_named() {
    require_cyclonedds();
    let ns = Netns::new();
    let run = unique_run("c");
    let node = ports::node(&format!("test_obs_{run}")).unwrap();
    let observed = ports::pubsub::<LifecycleCommand>(&node, &run, "servo_lifecycle")
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let events = ports::pubsub::<Event>(&node, &run, "events")
        .unwrap()
        .subscriber_builder()
        .buffer_size(dem_ports::BUFFER)
        .create()
        .unwrap();
    let mut bridge = start_bridge(
        &ns,
        &run,
        "[[topic]]\nname = \"servo_lifecycle\"\ndirection = \"from_ros\"\n",
    );
    let mut texts = Vec::new();
    let collect = |texts: &mut Vec<String>| {
        while let Some(e) = events.receive().unwrap() {
            assert_eq!(e.code, CODE_BRIDGE_REJECTED);
            texts.push(e.text().unwrap().to_string());
        }
    };
    for variant in ["values", "short", "long"] {
        let mut peer = python(&ns, &["bad", "--run", &run, "--variant", variant]);
        let status = peer.wait_exit(Duration::from_secs(30));
        assert!(status.success(), "{}\n{}", peer.dump(), bridge.dump());
        std::thread::sleep(Duration::from_millis(100));
        collect(&mut texts);
    }
    let t0 = Instant::now();
    while texts.len() < 6 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
        collect(&mut texts);
    }
    let all = texts.join("\n");
    assert_eq!(texts.len(), 6, "{all}\n{}", bridge.dump());
    for needle in [
        "LifecycleCommand.header.time",
        "LifecycleCommand.transition",
        "LifecycleCommand.node_name",
        "LifecycleCommand.sequence",
        "LifecycleCommand.(end)",
    ] {
        assert!(all.contains(needle), "no refusal naming {needle}:\n{all}");
    }
    assert!(
        texts
            .iter()
            .all(|t| t.contains(&format!("rt/dem/{run}/servo_lifecycle"))),
        "{all}"
    );
    assert!(
        observed.receive().unwrap().is_none(),
        "something was forwarded"
    );
    // still alive and forwarding a good command
    assert!(
        bridge.child.try_wait().unwrap().is_none(),
        "{}",
        bridge.dump()
    );
    let mut peer = python(
        &ns,
        &[
            "lifecycle",
            "--run",
            &run,
            "--node",
            "nobody",
            "--command",
            "2:0:99",
            "--timeout",
            "2",
        ],
    );
    let _ = peer.wait_exit(Duration::from_secs(15)); // nobody answers: exits 1 after 2 s
    let good = observed.receive().unwrap().map(|s| *s);
    assert_eq!(good.map(|g| g.sequence), Some(99), "{}", bridge.dump());
    let status = bridge.stop();
    assert!(status.success(), "{}", bridge.dump());
    let stats = bridge
        .err_lines
        .iter()
        .find(|l| l.contains("servo_lifecycle FromRos"))
        .cloned()
        .unwrap();
    assert!(
        stats.contains("forwarded 1,") && stats.contains("refused 6,"),
        "{stats}"
    );
}

/// Disk `i` of snapshot `k`: every field a distinct, exactly representable value.
fn particle(k: u64, i: usize) -> dem_msgs::ParticleRecord {
    let (x, f) = (i as f64, k as f64);
    dem_msgs::ParticleRecord {
        x: x + 0.5 * f,
        y: 2.0 * x - 0.25,
        vx: 1e-3 * x,
        vy: -1e-3 * f,
        omega: 0.125 * x,
        radius: 0.5 + (i % 7) as f64 / 16.0,
        mass: 1.0 + x / 1024.0,
        fx: -x,
        fy: f,
        torque: x * f / 8.0,
    }
}

/// (d) Bulk particle arrays on request: a particle snapshot topic mapped with `bulk = true`,
/// `stride = 4`, `max_particles = 150` and `rate_hz = 5`. Snapshots of 1000 disks published on
/// iceoryx2 at ~40 Hz reach a Cyclone subscriber (the IDL of
/// `dem_msgs::msg::dds_::ParticleSnapshot_`, a sequence of `ParticleRecord_`) as 143 disks
/// (stride ceil(1000 / 150) = 7 beats 4: records 0, 7, ..., 994), every field of every disk
/// equal to the published one, no faster than 5 Hz; an invalid snapshot (a disk of radius
/// NaN) is not forwarded.
#[test]
fn cyclone_subscriber_receives_down_sampled_particle_snapshots() {
    use dem_msgs::{SnapshotHeader, SnapshotKind};
    use iceoryx2::prelude::AllocationStrategy;
    require_cyclonedds();
    let ns = Netns::new();
    let run = unique_run("d");
    let n = 1000;
    let node = ports::node(&format!("test_pub_{run}")).unwrap();
    let service =
        ports::slice_pubsub::<dem_msgs::ParticleRecord>(&node, &run, "particles").unwrap();
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(n)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .unwrap();
    let count = 4;
    let mut reader = python(
        &ns,
        &[
            "read",
            "--topic",
            &format!("rt/dem/{run}/particles"),
            "--type",
            "ParticleSnapshot",
            "--count",
            &count.to_string(),
            "--timeout",
            "40",
        ],
    );
    reader.wait_line("\"ready\"", Duration::from_secs(15));
    let mut bridge = start_bridge(
        &ns,
        &run,
        "[[topic]]\nname = \"particles\"\ndirection = \"to_ros\"\nbulk = true\nstride = 4\n\
         max_particles = 150\nrate_hz = 5\ndepth = 20\n",
    );
    let mut invalid_steps = Vec::new();
    publish_until_read(
        &mut reader,
        &bridge,
        Duration::from_millis(25),
        Duration::from_secs(45),
        |k| {
            let mut records: Vec<_> = (0..n).map(|i| particle(k, i)).collect();
            if k.is_multiple_of(5) {
                // a disk that is not sampled: the whole snapshot is still refused
                records[3].radius = f64::NAN;
                invalid_steps.push(100 * k);
            }
            let header = SnapshotHeader::new(
                Header {
                    stamp_ns: 5_000 + k,
                    step: 100 * k,
                    time: 0.5 * k as f64,
                },
                [40.0, 0.125, -0.25, 40.0 + k as f64 / 64.0],
                SnapshotKind::Particles,
                n as u32,
            );
            let mut sample = publisher.loan_slice_uninit(n).unwrap();
            *sample.user_header_mut() = header;
            sample.write_from_fn(|i| records[i]).send().unwrap();
        },
    );
    let samples = read_samples(&mut reader, &bridge, count);
    for (s, _) in &samples {
        let step = s["header"]["step"].as_u64().unwrap();
        assert!(
            !invalid_steps.contains(&step),
            "invalid snapshot forwarded: step {step}"
        );
        let k = step / 100;
        assert_eq!(s["header"]["stamp_ns"].as_u64(), Some(5_000 + k));
        assert_eq!(s["header"]["time"].as_f64(), Some(0.5 * k as f64));
        assert_eq!(
            json_f64s(&s["cell_matrix"]),
            [40.0, 0.125, -0.25, 40.0 + k as f64 / 64.0]
        );
        let disks = s["particles"].as_array().unwrap();
        assert_eq!(disks.len(), 143, "1000 disks at stride 7");
        for (j, d) in disks.iter().enumerate() {
            let want = particle(k, 7 * j);
            let got = [
                "x", "y", "vx", "vy", "omega", "radius", "mass", "fx", "fy", "torque",
            ]
            .map(|f| d[f].as_f64().unwrap());
            let want = [
                want.x,
                want.y,
                want.vx,
                want.vy,
                want.omega,
                want.radius,
                want.mass,
                want.fx,
                want.fy,
                want.torque,
            ];
            assert_eq!(got, want, "snapshot {k}, disk {j} (record {})", 7 * j);
        }
    }
    // the rate limit: 5 Hz while ~40 Hz are published
    let mean = mean_interval(&samples);
    assert!(mean > 0.15, "mean interval {mean} s under a 5 Hz limit");
    let stats = stop_and_stats(&mut bridge, "particles ToRos");
    assert!(
        stats.contains("rate-limited") && !stats.contains("refused 0,"),
        "{stats}"
    );
    eprintln!(
        "{} snapshots received, mean interval {mean:.3} s; {stats}",
        samples.len()
    );
}
