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
//! The tests: a remote worker gives the same probes as a local one; a remote worker killed
//! mid-probe has its job re-queued; a network partition (the veth cut) mid-probe has the job
//! re-queued, and once healed, the old job's late reply is discarded by the new link.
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

/// Two namespaces joined by a veth pair: `a` is 10.77.<n>.1 on veth `va`, `b` 10.77.<n>.2 on
/// `vb`; multicast (DDS discovery) is routed on the veth. Nothing else is in either.
struct Pair {
    a: Netns,
    b: Netns,
    va: String,
    vb: String,
}

impl Pair {
    /// A network partition: `b`'s end of the veth goes down, so neither side hears the other.
    fn cut(&self) {
        self.b.ip(&["link", "set", &self.vb, "down"]);
    }

    /// Heals [`Pair::cut`]: the veth up again, and the multicast routes (the kernel drops a
    /// device's routes when it goes down) put back.
    fn heal(&self) {
        self.b.ip(&["link", "set", &self.vb, "up"]);
        for (ns, dev) in [(&self.a, &self.va), (&self.b, &self.vb)] {
            ns.ip(&["route", "replace", "224.0.0.0/4", "dev", dev]);
        }
    }
}

fn two_namespaces() -> Pair {
    let (a, b) = (Netns::new(), Netns::new());
    let n = std::process::id() % 250;
    // one pair per test of this process: names and subnets of their own
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let k = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let n = (n + 5 * k) % 250;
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
    Pair { a, b, va, vb }
}

fn campaign(dir: &Path, name: &str, local: usize, remote: Option<(&str, u16)>) -> PathBuf {
    campaign_with(dir, name, local, remote, false)
}

/// [`campaign`], recording each worker's topics into `mcap/` if `record`.
fn campaign_with(
    dir: &Path,
    name: &str,
    local: usize,
    remote: Option<(&str, u16)>,
    record: bool,
) -> PathBuf {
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
record = {record}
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
    agent_with(b, dir, worker, domain, &[])
}

fn agent_with(b: &Netns, dir: &Path, worker: &str, domain: u16, extra: &[&str]) -> Child {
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
    .arg(dir.join(format!("cache_{worker}")))
    .args(extra);
    spawn(cmd, Some(&dir.join(format!("{worker}.agent.log"))))
}

#[test]
fn a_remote_worker_over_dds_gives_bit_identical_probes() {
    let tag = std::process::id().to_string();
    let dir = std::env::temp_dir().join(format!("dem_scale_out_{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    let Pair { a, b, .. } = two_namespaces();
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
    let Pair { a, b, .. } = two_namespaces();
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
            // kill the whole remote worker at once: its job (checkpoint transfer and probe)
            // takes a few hundred milliseconds at most, so waiting could let it finish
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

/// Process ids of the `dem-sim` processes serving run `run`.
fn sim_pids(run: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).to_string())
            .collect();
        if args.first().is_some_and(|a| a.ends_with("dem-sim"))
            && args.windows(2).any(|w| w[0] == "--run" && w[1] == run)
        {
            pids.push(pid);
        }
    }
    pids
}

fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{sig}"), &pid.to_string()])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        eprintln!("SIG{sig} to {pid}: no such process");
    }
}

/// Processes stopped with SIGSTOP, continued when this is dropped (a failing test leaves no
/// stopped process behind).
struct Paused(Vec<u32>);

impl Paused {
    fn pause(&mut self, pid: u32) {
        signal(pid, "STOP");
        self.0.push(pid);
    }

    fn resume(&mut self, pid: u32) {
        signal(pid, "CONT");
        self.0.retain(|p| *p != pid);
    }
}

impl Drop for Paused {
    fn drop(&mut self) {
        for pid in &self.0 {
            signal(*pid, "CONT");
        }
    }
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

/// Waits until `cond` holds for the text of `path`; panics naming `what` after `timeout`.
fn wait_log(path: &Path, what: &str, timeout: Duration, cond: impl Fn(&str) -> bool) -> String {
    wait_log_showing(path, what, timeout, cond, &[])
}

/// [`wait_log`], whose panic also shows the logs `also` (the other side of an exchange).
fn wait_log_showing(
    path: &Path,
    what: &str,
    timeout: Duration,
    cond: impl Fn(&str) -> bool,
    also: &[&Path],
) -> String {
    let t0 = Instant::now();
    loop {
        let text = read(path);
        if cond(&text) {
            return text;
        }
        if t0.elapsed() >= timeout {
            let others: String = also
                .iter()
                .map(|p| format!("\n{}:\n{}", p.display(), read(p)))
                .collect();
            panic!(
                "{what}: not within {:.0} s; {}:\n{text}{others}",
                timeout.as_secs_f64(),
                path.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The last job the link sent: (its DDS job id, its kind code).
fn last_sent(link_log: &str) -> Option<(u64, u32)> {
    link_log.lines().rev().find_map(|l| {
        let rest = l.strip_prefix("dem-bridge link: job ")?;
        let (_, after) = rest.split_once(", kind ")?;
        let (kind, after) = after.split_once(") sent to ")?;
        let id = after.rsplit_once(" as job ")?.1.trim().parse().ok()?;
        Some((id, kind.parse().ok()?))
    })
}

/// The summary lines of the links (`dem-bridge link: summary {...}`), in order.
fn link_summaries(link_log: &str) -> Vec<Value> {
    link_log
        .lines()
        .filter_map(|l| l.strip_prefix("dem-bridge link: summary "))
        .filter_map(|j| serde_json::from_str(j).ok())
        .collect()
}

/// Waits until the journal shows a probe running on the remote worker (worker 1) that is not
/// in `seen`, and returns its id.
fn remote_probe_running(run: &mut Child, out: &Path, seen: &[String]) -> String {
    let t0 = Instant::now();
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(240),
            "no probe ever ran on the remote worker"
        );
        assert!(
            matches!(run.0.try_wait(), Ok(None)),
            "the campaign ended before a probe ran on the remote worker"
        );
        let running = journal(out).and_then(|j| {
            j["entries"]
                .as_object()
                .unwrap()
                .iter()
                .find_map(|(id, e)| {
                    (id.starts_with("probe_")
                        && !seen.contains(id)
                        && e["status"] == "running"
                        && e["attempts"]
                            .as_array()
                            .and_then(|a| a.last())
                            .is_some_and(|a| a["worker"] == 1 && a["outcome"] == "running"))
                    .then(|| id.clone())
                })
        });
        if let Some(id) = running {
            return id;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits for a probe on the remote worker and pauses the remote simulator (SIGSTOP) while it
/// runs a job of that probe that has started and not ended, so that the job cannot end
/// (retrying with the next remote probe if the job ended first). Returns the probe's journal
/// id, the paused job's DDS id and the simulator's pid.
fn pause_a_remote_probe(
    run: &mut Child,
    out: &Path,
    link_log: &Path,
    agent_log: &Path,
    remote_run: &str,
    sim_log: &Path,
    paused: &mut Paused,
) -> (String, u64, u32) {
    let mut seen = Vec::new();
    loop {
        let probe = remote_probe_running(run, out, &seen);
        // the worker starts its simulator with its first job
        let t0 = Instant::now();
        let pids = loop {
            let pids = sim_pids(remote_run);
            if !pids.is_empty() || t0.elapsed() > Duration::from_secs(30) {
                break pids;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        assert_eq!(pids.len(), 1, "one remote simulator: {pids:?}");
        // paused once it serves (a job then reaches it and waits)
        wait_log(
            sim_log,
            "the remote simulator serves",
            Duration::from_secs(60),
            |t| t.contains("serving jobs on"),
        );
        paused.pause(pids[0]);
        std::thread::sleep(Duration::from_millis(1000));
        let (id, kind) = last_sent(&read(link_log)).expect("the link logs the jobs it sends");
        let log = read(agent_log);
        let started = log.contains(&format!("job {id} ({kind}) started"));
        let answered = log.contains(&format!("job {id} ({kind}) answered"));
        if started && !answered {
            return (probe, id, pids[0]);
        }
        // the job ended before the pause: the next remote probe
        paused.resume(pids[0]);
        seen.push(probe);
    }
}

/// A campaign with 1 local and 1 remote worker whose remote job of a probe is paused
/// ([`pause_a_remote_probe`]), the worker started with `agent_args`.
struct PausedRun {
    dir: PathBuf,
    pair: Pair,
    reference: std::collections::BTreeMap<String, ([u64; 3], bool)>,
    _agent: Child,
    agent_log: PathBuf,
    name: String,
    out: PathBuf,
    link_log: PathBuf,
    run: Child,
    paused: Paused,
    remote_run: String,
    probe: String,
    job: u64,
    remote_sim: u32,
}

impl PausedRun {
    fn start(tag: &str, domain: u16, agent_args: &[&str]) -> PausedRun {
        let dir = std::env::temp_dir().join(format!("dem_scale_out_{tag}"));
        let _ = std::fs::remove_dir_all(&dir);
        let pair = two_namespaces();
        let reference = shm_reference(&dir, tag);
        let worker = format!("w{tag}");
        let agent = agent_with(&pair.b, &dir, &worker, domain, agent_args);
        let agent_log = dir.join(format!("{worker}.agent.log"));
        let name = format!("so{tag}d");
        let out = dir.join(format!("out_{name}"));
        let link_log = out.join(format!("logs/{name}_w1.link.log"));
        let mut cmd = pair.a.command(binaries());
        cmd.arg(campaign(&dir, &name, 1, Some((&worker, domain))))
            .arg("--quiet");
        let mut run = spawn(cmd, None);
        let mut paused = Paused(Vec::new());
        let remote_run = format!("{worker}_w0");
        let (probe, job, remote_sim) = pause_a_remote_probe(
            &mut run,
            &out,
            &link_log,
            &agent_log,
            &remote_run,
            &dir.join(format!("cache_{worker}/logs/{remote_run}.sim.log")),
            &mut paused,
        );
        eprintln!("paused remote job {job} of {probe} (simulator pid {remote_sim})");
        PausedRun {
            dir,
            pair,
            reference,
            _agent: agent,
            agent_log,
            name,
            out,
            link_log,
            run,
            paused,
            remote_run,
            probe,
            job,
            remote_sim,
        }
    }
}

/// A network partition during a remote probe, then a late reply on purpose.
///
/// While the remote worker runs a probe, its simulator is paused (SIGSTOP) so that the job
/// cannot end, and the veth is cut. The link's heartbeat deadline fires, the orchestrator
/// re-queues the probe, and a new link looks for the worker. The local simulator is paused
/// meanwhile, so the campaign cannot end before the new link finds the worker. The veth is
/// healed; the new link cancels what the worker runs (the worker's own link deadline is long
/// here), the worker stops the paused simulator, and the old job's answer reaches the new
/// link, which must discard it (it never sent that job id). Then the local simulator goes on
/// and the campaign completes with the probes of the shared-memory run, bit for bit, each
/// recorded once.
#[test]
fn a_partition_requeues_the_remote_probe_and_the_late_reply_is_discarded() {
    let tag = format!("{}p", std::process::id());
    // the worker's own link deadline is long here: the new link's cancel ends the old job
    let PausedRun {
        dir,
        pair,
        reference,
        _agent,
        agent_log,
        name,
        out,
        link_log,
        run,
        mut paused,
        probe,
        job: old_job,
        remote_sim,
        ..
    } = PausedRun::start(&tag, 21, &["--link-deadline-s", "600"]);
    // the local simulator (a restart for another thread count happens before the probes)
    let local_run = format!("{name}_w0");
    let local_sims = sim_pids(&local_run);
    assert!(!local_sims.is_empty(), "no local simulator");
    eprintln!("pausing the local simulator {local_sims:?}");
    for pid in &local_sims {
        paused.pause(*pid);
    }
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        sim_pids(&local_run),
        local_sims,
        "the local simulator was replaced"
    );

    pair.cut();
    let t_cut = Instant::now();
    let log = wait_log(
        &link_log,
        "the link loses the worker",
        Duration::from_secs(60),
        |t| t.contains(&format!("job {old_job} given up")),
    );
    eprintln!(
        "link lost the worker {:.1} s after the cut",
        t_cut.elapsed().as_secs_f64()
    );
    let answers_before = log.matches(" answers (ping ").count();
    pair.heal();
    let t_heal = Instant::now();
    wait_log(
        &link_log,
        "a new link finds the worker",
        Duration::from_secs(120),
        |t| t.matches(" answers (ping ").count() > answers_before,
    );
    eprintln!(
        "a new link found the worker {:.1} s after the heal",
        t_heal.elapsed().as_secs_f64()
    );
    // the remote simulator stays paused: the new link's cancel stops it, and the old job's
    // cancelled answer is the late reply
    let log = wait_log_showing(
        &link_log,
        "the new link discards the old job's late reply",
        Duration::from_secs(120),
        |t| t.contains(&format!("discarded a late reply for job {old_job} ")),
        &[&agent_log],
    );
    eprintln!(
        "{}",
        log.lines()
            .find(|l| l.contains("discarded a late reply"))
            .unwrap_or_default()
    );
    for pid in &local_sims {
        paused.resume(*pid);
    }

    let (ok, text) = run.finish(Duration::from_secs(300));
    let s = summary(ok, &text);
    assert!(s["worker_restarts"].as_u64().unwrap() >= 1, "{s}");
    assert_eq!(probes(&out), reference, "with a partition vs without");
    let j = journal(&out).unwrap();
    let entries = j["entries"].as_object().unwrap();
    // the paused probe: given up on worker 1 as a death, then done once
    let attempts = entries[&probe]["attempts"].as_array().unwrap();
    assert!(
        attempts
            .iter()
            .any(|a| a["worker"] == 1 && a["outcome"].as_str().unwrap().starts_with("worker died")),
        "{probe}: {attempts:?}"
    );
    // no result recorded twice: the late reply never reached the orchestrator
    for (id, e) in entries {
        let done = e["attempts"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|a| a["outcome"] == "done")
            .count();
        assert_eq!(done, 1, "{id}: {e}");
    }
    // the new link cancelled the old job on the worker: its simulator stopped, not run on
    let log = read(&agent_log);
    assert!(
        log.contains(&format!("cancelling job {old_job} (a new link started)")),
        "{log}"
    );
    assert!(
        log.contains(&format!("simulator pid {remote_sim} stopped")),
        "{log}"
    );
    assert!(!process_exists(remote_sim));
    paused.0.retain(|p| *p != remote_sim);
    let log = read(&link_log);
    assert!(
        log.contains("the worker cancelled the jobs of an earlier link"),
        "{log}"
    );
    let sums = link_summaries(&log);
    let last = sums.last().expect("the last link's summary");
    assert_eq!(last["end"], "ended", "{sums:?}");
    assert!(
        last["late_replies_discarded"].as_u64().unwrap() >= 1,
        "{sums:?}"
    );
    assert!(
        sums.iter().any(|s| s["end"] == "lost"),
        "the lost link's summary: {sums:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Remote job cancel: a worker that hears no link while it runs a job stops the job.
///
/// As in the partition test, the remote simulator is paused during a job of a probe (so the
/// job cannot end by itself) and the veth is cut. The worker runs with a 2 s link deadline:
/// it must cancel the job and stop that simulator (its process is gone) while the partition
/// lasts, and start a fresh one. Healed, the campaign completes with the shared-memory run's
/// probes bit for bit.
#[test]
fn a_remote_worker_that_loses_its_link_cancels_its_job() {
    let tag = format!("{}c", std::process::id());
    let PausedRun {
        dir,
        pair,
        reference,
        _agent,
        agent_log,
        out,
        run,
        mut paused,
        remote_run,
        probe,
        job,
        remote_sim,
        ..
    } = PausedRun::start(&tag, 22, &["--link-deadline-s", "2"]);

    pair.cut();
    let t_cut = Instant::now();
    let log = wait_log(
        &agent_log,
        "the worker cancels its job",
        Duration::from_secs(60),
        |t| {
            t.lines()
                .any(|l| l.contains(&format!("job {job} (")) && l.contains(") cancelled ("))
        },
    );
    let t_cancel = t_cut.elapsed();
    let line = log
        .lines()
        .find(|l| l.contains(&format!("job {job} (")) && l.contains(") cancelled ("))
        .unwrap()
        .to_string();
    eprintln!("{:.1} s after the cut: {line}", t_cancel.as_secs_f64());
    assert!(line.contains("no link heard for"), "{line}");
    assert!(
        line.contains(&format!("simulator pid {remote_sim} stopped")),
        "{line}"
    );
    // still cut off: the simulator is gone, a fresh one serves
    assert!(
        !process_exists(remote_sim),
        "the cancelled job's simulator runs on"
    );
    let t0 = Instant::now();
    let fresh = loop {
        let pids = sim_pids(&remote_run);
        if !pids.is_empty() {
            break pids;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no fresh remote simulator"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(!fresh.contains(&remote_sim), "{fresh:?}");
    paused.0.clear();

    pair.heal();
    let (ok, text) = run.finish(Duration::from_secs(300));
    let s = summary(ok, &text);
    assert!(s["worker_restarts"].as_u64().unwrap() >= 1, "{s}");
    assert_eq!(probes(&out), reference, "with the job cancelled vs without");
    let j = journal(&out).unwrap();
    let attempts = j["entries"][&probe]["attempts"].as_array().unwrap();
    assert!(
        attempts
            .iter()
            .any(|a| a["worker"] == 1 && a["outcome"].as_str().unwrap().starts_with("worker died")),
        "{probe}: {attempts:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The recorder's summary (its last JSON line, with `messages` per topic) in `log`.
fn recorder_summary(log: &Path) -> Value {
    read(log)
        .lines()
        .rev()
        .find_map(|l| {
            serde_json::from_str::<Value>(l)
                .ok()
                .filter(|v| v.get("messages").is_some())
        })
        .unwrap_or_else(|| panic!("no recorder summary in {}:\n{}", log.display(), read(log)))
}

/// Remote topics in the orchestrator's MCAP: a recording campaign with a remote worker. The
/// link asks the worker for its simulator's `cell_state`, `events` and `job_progress`, and
/// publishes them on the iceoryx2 topics of the remote worker's run, where the orchestrator's
/// recorder of that worker records them: its MCAP holds the remote simulator's messages.
#[test]
fn a_remote_workers_topics_are_in_the_campaign_mcap() {
    let tag = format!("{}r", std::process::id());
    let dir = std::env::temp_dir().join(format!("dem_scale_out_{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let pair = two_namespaces();
    let worker = format!("w{tag}");
    let domain = 23;
    let _agent = agent(&pair.b, &dir, &worker, domain);
    let name = format!("so{tag}d");
    let out = dir.join(format!("out_{name}"));
    let mut cmd = pair.a.command(binaries());
    cmd.arg(campaign_with(&dir, &name, 1, Some((&worker, domain)), true))
        .arg("--quiet");
    let (ok, text) = spawn(cmd, None).finish(Duration::from_secs(300));
    summary(ok, &text);
    let j = journal(&out).unwrap();
    let remote_jobs = done_on(&j, 1);
    assert!(
        !remote_jobs.is_empty(),
        "the remote worker ran nothing: {j}"
    );
    let remote = recorder_summary(&out.join(format!("logs/{name}_w1.recorder.log")));
    let local = recorder_summary(&out.join(format!("logs/{name}_w0.recorder.log")));
    eprintln!("remote worker's recording: {remote}\nlocal worker's recording: {local}");
    let count = |v: &Value, topic: &str| v["messages"][topic].as_u64().unwrap_or(0);
    // job_progress comes every 100 control periods of a job, and the remote worker's probes
    // may all be shorter than that; cell_state comes every period
    assert!(
        count(&remote, "cell_state") > 0,
        "no remote cell_state recorded: {remote}"
    );
    let file = PathBuf::from(remote["file"].as_str().unwrap());
    assert!(
        std::fs::metadata(&file).is_ok_and(|m| m.len() > 0),
        "{}",
        file.display()
    );
    // what the links published is what the recorder could record
    let link_log = read(&out.join(format!("logs/{name}_w1.link.log")));
    let published: u64 = link_summaries(&link_log)
        .iter()
        .map(|s| s["telemetry"]["cell_state"].as_u64().unwrap_or(0))
        .sum();
    assert!(
        published >= count(&remote, "cell_state"),
        "{published} published, {remote}"
    );
    eprintln!("link summaries: {:?}", link_summaries(&link_log));
    let _ = std::fs::remove_dir_all(&dir);
}
