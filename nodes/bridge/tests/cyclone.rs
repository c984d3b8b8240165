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
                std::thread::sleep(Duration::from_millis(50));
                self.drain();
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
                std::thread::sleep(Duration::from_millis(50));
                self.drain();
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
    let t0 = Instant::now();
    let mut k = 1u64;
    let mut invalid_steps = Vec::new();
    loop {
        let mut m = cell_state(k);
        if k.is_multiple_of(7) {
            m.stress[1] = f64::NAN;
            invalid_steps.push(m.header.step);
        }
        publisher.send_copy(m).unwrap();
        k += 1;
        std::thread::sleep(Duration::from_millis(5));
        if reader.child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the reader got too few samples:\n{}\n{}",
            reader.dump(),
            bridge.dump()
        );
    }
    let status = reader.wait_exit(Duration::from_secs(5));
    assert!(status.success(), "{}\n{}", reader.dump(), bridge.dump());
    let samples: Vec<(serde_json::Value, f64)> = reader
        .json_lines()
        .into_iter()
        .filter_map(|v| Some((v.get("sample")?.clone(), v.get("t")?.as_f64()?)))
        .collect();
    assert!(samples.len() >= count, "{}", reader.dump());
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
    let span = samples.last().unwrap().1 - samples[0].1;
    let mean = span / (samples.len() - 1) as f64;
    assert!(mean > 0.014, "mean interval {mean} s under a 50 Hz limit");
    let status = bridge.stop();
    assert!(status.success(), "{}", bridge.dump());
    let stats = bridge
        .err_lines
        .iter()
        .find(|l| l.contains("cell_state ToRos"))
        .cloned()
        .unwrap_or_default();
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
