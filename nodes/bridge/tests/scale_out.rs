//! Scale-out over DDS: a campaign whose second worker runs in a second network namespace,
//! joined to the orchestrator's by a veth pair (10.x addresses, nothing else), and is reached
//! only over DDS (`dem-bridge link` in the orchestrator's namespace, `dem-bridge worker` in
//! the worker's). Shared memory is common to both namespaces, but the remote worker's
//! services have names of their own and it reads and writes files only in its own cache:
//! everything it gets and gives crosses DDS.
//!
//! A 200-disk A4 specimen, one investigation point at sigma22/sigma11 = 1.2, 4 directions x 2
//! levels and a control probe (the scene of `dem-orchestrator`'s end-to-end test).
//!
//! Needs root (CAP_SYS_ADMIN for `unshare -n`, CAP_NET_ADMIN for the veth pair) and the node
//! binaries (`cargo build --release -p dem-bus -p dem-orchestrator -p dem-bridge`). A test that
//! cannot create its namespaces fails and names the missing privilege.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dem_tests::{Child, node_binary, process_exists};
use serde_json::Value;

/// A network namespace held open by a `sleep` child.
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
            .args(["-n", "sleep", "900"])
            .stdin(Stdio::null())
            .spawn()
            .expect("spawning the namespace holder");
        let ns = Netns {
            holder: Child(holder),
        };
        let own = std::fs::read_link("/proc/self/ns/net").unwrap();
        let t0 = Instant::now();
        loop {
            let theirs = std::fs::read_link(format!("/proc/{}/ns/net", ns.pid()));
            if matches!(&theirs, Ok(l) if *l != own) {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(5), "no new namespace");
            std::thread::sleep(Duration::from_millis(5));
        }
        ns
    }

    fn pid(&self) -> u32 {
        self.holder.0.id()
    }

    /// `program` inside the namespace.
    fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("nsenter");
        c.arg(format!("--net=/proc/{}/ns/net", self.pid()))
            .arg("--")
            .arg(program);
        c.env_remove("ROS_DOMAIN_ID").env("IOX2_LOG_LEVEL", "Error");
        c
    }

    fn ip(&self, args: &[&str]) {
        let o = self.command("ip").args(args).output().unwrap();
        assert!(
            o.status.success(),
            "ip {args:?} in the namespace: {} (needs CAP_NET_ADMIN)",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

/// Two namespaces joined by a veth pair: `a` is 10.77.<n>.1, `b` 10.77.<n>.2; multicast (DDS
/// discovery) is routed on the veth. Nothing else is in either.
fn two_namespaces() -> (Netns, Netns) {
    let (a, b) = (Netns::new(), Netns::new());
    let n = std::process::id() % 250;
    let (va, vb) = (format!("dva{n}"), format!("dvb{n}"));
    let o = Command::new("ip")
        .args([
            "link",
            "add",
            &va,
            "netns",
            &a.pid().to_string(),
            "type",
            "veth",
            "peer",
            "name",
            &vb,
            "netns",
            &b.pid().to_string(),
        ])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "cannot create the veth pair: {} (this test needs root: CAP_NET_ADMIN)",
        String::from_utf8_lossy(&o.stderr)
    );
    for (ns, dev, addr) in [(&a, &va, 1), (&b, &vb, 2)] {
        ns.ip(&["link", "set", "lo", "up"]);
        ns.ip(&["addr", "add", &format!("10.77.{n}.{addr}/24"), "dev", dev]);
        ns.ip(&["link", "set", dev, "multicast", "on"]);
        ns.ip(&["link", "set", dev, "up"]);
        ns.ip(&["route", "add", "224.0.0.0/4", "dev", dev]);
        let links = ns.command("ip").args(["-o", "link"]).output().unwrap();
        let links = String::from_utf8_lossy(&links.stdout).to_string();
        assert_eq!(links.lines().count(), 2, "lo and the veth only: {links}");
    }
    (a, b)
}

fn campaign(dir: &Path, name: &str, local: usize, remote: Option<(&str, u16)>) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let remote = remote
        .map(|(w, d)| {
            format!(
                "\n[[run.remote]]\nname = \"{w}\"\ndomain_id = {d}\ndeadline_s = 1.5\nconnect_s = 10\n"
            )
        })
        .unwrap_or_default();
    let text = format!(
        r#"
name = "{name}"
family = "A4"
output = "out_{name}"

[specimen]
particles = 200
seed = 3

[investigation]
stress_ratios = [1.2]

[probes]
directions = 4
levels = [1, 2]

[run]
workers = {local}
oversubscribe = true
record = false
{remote}"#
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn binaries() -> PathBuf {
    for node in ["dem-sim", "dem-servo", "dem-orchestrator"] {
        node_binary(node);
    }
    let bridge = PathBuf::from(env!("CARGO_BIN_EXE_dem-bridge"));
    // the orchestrator starts its links from its own directory
    assert_eq!(
        bridge.parent(),
        node_binary("dem-orchestrator").parent(),
        "dem-bridge and dem-orchestrator must be built into the same directory"
    );
    node_binary("dem-orchestrator")
}

fn spawn(mut cmd: Command, log: Option<&Path>) -> Child {
    cmd.stdin(Stdio::null()).stdout(Stdio::piped());
    if let Some(log) = log {
        cmd.stderr(std::fs::File::create(log).unwrap());
    }
    Child(cmd.spawn().expect("spawning"))
}

fn summary(ok: bool, out: &str) -> Value {
    assert!(ok, "orchestrator failed: {out}");
    let last = out.lines().last().unwrap_or_default();
    let v: Value = serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(v["complete"], true, "{v}");
    v
}

/// The probes of a run by id: (deps bits, converged).
fn probes(out: &Path) -> std::collections::BTreeMap<String, ([u64; 3], bool)> {
    let text = std::fs::read_to_string(out.join("probes.json")).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let d = &p["deps"];
            let bits = [0, 1, 2].map(|k| d[k].as_f64().unwrap().to_bits());
            (
                p["id"].as_str().unwrap().to_string(),
                (bits, p["converged"].as_bool().unwrap()),
            )
        })
        .collect()
}

fn journal(out: &Path) -> Option<Value> {
    let text = std::fs::read_to_string(out.join("journal.json")).ok()?;
    let v: Value = serde_json::from_str(&text).ok()?;
    Some(v["payload"].clone())
}

/// Journal ids of the jobs whose finished attempt ran on `worker`.
fn done_on(j: &Value, worker: u64) -> Vec<String> {
    j["entries"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(_, e)| {
            e["attempts"]
                .as_array()
                .unwrap()
                .iter()
                .any(|a| a["worker"] == worker && a["outcome"] == "done")
        })
        .map(|(id, _)| id.clone())
        .collect()
}

fn shm_reference(dir: &Path, tag: &str) -> std::collections::BTreeMap<String, ([u64; 3], bool)> {
    let name = format!("so{tag}m");
    let orch = binaries();
    let mut cmd = Command::new(&orch);
    cmd.arg(campaign(dir, &name, 2, None))
        .arg("--quiet")
        .env("IOX2_LOG_LEVEL", "Error");
    let (ok, out) = spawn(cmd, None).finish(Duration::from_secs(300));
    summary(ok, &out);
    let p = probes(&dir.join(format!("out_{name}")));
    assert_eq!(p.len(), 9, "{p:?}");
    p
}

fn agent(b: &Netns, dir: &Path, worker: &str, domain: u16) -> Child {
    let mut cmd = b.command(env!("CARGO_BIN_EXE_dem-bridge"));
    cmd.args([
        "worker",
        "--name",
        worker,
        "--domain",
        &domain.to_string(),
        "--threads",
        "1",
        "--cache",
    ])
    .arg(dir.join(format!("cache_{worker}")));
    spawn(cmd, Some(&dir.join(format!("{worker}.agent.log"))))
}

#[test]
fn a_remote_worker_over_dds_gives_bit_identical_probes() {
    let tag = std::process::id().to_string();
    let dir = std::env::temp_dir().join(format!("dem_scale_out_{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    let (a, b) = two_namespaces();
    let reference = shm_reference(&dir, &tag);

    let worker = format!("w{tag}");
    let domain = 17;
    let _agent = agent(&b, &dir, &worker, domain);
    let name = format!("so{tag}d");
    let out = dir.join(format!("out_{name}"));
    let mut cmd = a.command(binaries());
    cmd.arg(campaign(&dir, &name, 1, Some((&worker, domain))))
        .arg("--quiet");
    let t0 = Instant::now();
    let (ok, text) = spawn(cmd, None).finish(Duration::from_secs(300));
    let s = summary(ok, &text);
    eprintln!(
        "1 local + 1 remote worker: {:.1} s ({s})",
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(probes(&out), reference, "over DDS vs on shared memory");
    let j = journal(&out).unwrap();
    let remote_jobs = done_on(&j, 1);
    eprintln!("jobs done by the remote worker: {remote_jobs:?}");
    assert!(
        remote_jobs.iter().any(|id| id.starts_with("probe_")),
        "the remote worker ran no probe: {j}"
    );
    // what the remote worker fetched is in its cache by digest, verified
    let blobs = std::fs::read_dir(dir.join(format!("cache_{worker}/blobs")))
        .unwrap()
        .count();
    assert!(blobs >= 1, "no file crossed to the remote worker");
    let agent_log = std::fs::read_to_string(dir.join(format!("{worker}.agent.log"))).unwrap();
    assert!(agent_log.contains("fetched"), "{agent_log}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_remote_worker_killed_mid_probe_has_its_job_requeued() {
    let tag = format!("{}k", std::process::id());
    let dir = std::env::temp_dir().join(format!("dem_scale_out_{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    let (a, b) = two_namespaces();
    let reference = shm_reference(&dir, &tag);

    let worker = format!("w{tag}");
    let domain = 18;
    let mut agent = agent(&b, &dir, &worker, domain);
    let name = format!("so{tag}d");
    let out = dir.join(format!("out_{name}"));
    let mut cmd = a.command(binaries());
    cmd.arg(campaign(&dir, &name, 1, Some((&worker, domain))))
        .arg("--quiet");
    let mut run = spawn(cmd, None);
    // a probe running on the remote worker (worker 1)
    let t0 = Instant::now();
    let killed = loop {
        assert!(
            t0.elapsed() < Duration::from_secs(240),
            "no probe ever ran on the remote worker"
        );
        assert!(
            matches!(run.0.try_wait(), Ok(None)),
            "the campaign ended before a probe ran on the remote worker"
        );
        let running = journal(&out).is_some_and(|j| {
            j["entries"].as_object().unwrap().iter().any(|(id, e)| {
                id.starts_with("probe_")
                    && e["status"] == "running"
                    && e["attempts"]
                        .as_array()
                        .and_then(|a| a.last())
                        .is_some_and(|a| a["worker"] == 1 && a["outcome"] == "running")
            })
        });
        if running {
            // let the probe start on the remote simulator, then kill the whole remote worker
            std::thread::sleep(Duration::from_millis(300));
            let pid = agent.0.id();
            agent.kill();
            break pid;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(!process_exists(killed));
    let (ok, text) = run.finish(Duration::from_secs(300));
    let s = summary(ok, &text);
    assert!(s["worker_restarts"].as_u64().unwrap() >= 1, "{s}");
    let j = journal(&out).unwrap();
    let died: Vec<&Value> = j["entries"]
        .as_object()
        .unwrap()
        .values()
        .flat_map(|e| e["attempts"].as_array().unwrap().iter())
        .filter(|a| a["outcome"].as_str().unwrap().starts_with("worker died"))
        .collect();
    assert!(!died.is_empty(), "no attempt recorded the death: {j}");
    assert!(died.iter().all(|a| a["worker"] == 1), "{died:?}");
    assert_eq!(
        probes(&out),
        reference,
        "with the remote worker lost vs without"
    );
    let link_log =
        std::fs::read_to_string(out.join(format!("logs/{name}_w1.link.log"))).unwrap_or_default();
    assert!(link_log.contains("lost"), "{link_log}");
    let _ = std::fs::remove_dir_all(&dir);
}
