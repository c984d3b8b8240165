//! `dem`, the command line, on real processes: the demo launch file, Ctrl-C with no orphan and
//! no iceoryx2 node left, two concurrent launches that stay isolated, a runtime servo swap at a
//! requested step (and an automatic one, and a refused deactivation), malformed launch files
//! and `dem topic list/echo/hz` while a launch runs.
//!
//! Needs the binaries: `cargo build --release -p dem-cli -p dem-bus`.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use dem_servo::ServoLaw;
use dem_sim::checkpoint;
use dem_sim::programme::{LAB_CHECKPOINT, Lab};
use dem_tests::{Logged, node_binary, process_exists};
use serde_json::Value;

const MODULUS: f64 = 5000.0;
const RELAX: f64 = 0.2;
const MAX_RATE: f64 = 0.005;

/// The tests that run simulations take turns (2 cores); the others run freely.
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn dem() -> PathBuf {
    node_binary("dem")
}

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fixture() -> PathBuf {
    workspace().join("nodes/sim/tests/fixtures/a4_400.lab.json")
}

fn run_id(tag: &str) -> String {
    format!("cli_{tag}_{}", std::process::id())
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(run_id(tag));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A launch file of a servo (`servo_name`, law `{law}`) and a required sim running
/// `{periods}` periods on the fixture.
fn write_launch(dir: &Path, run: &str, servo_name: &str, periods: u64, grace_s: f64) -> PathBuf {
    let text = format!(
        r#"run = "{run}"
grace_s = {grace_s:?}

[args]
law = "pi"
periods = "{periods}"

[[node]]
name = "{servo_name}"
exec = "dem-servo"
args = ["--run", "{{run}}", "--node-name", "{{name}}", "--law", "{{law}}",
        "--modulus", "{MODULUS}", "--relax-time", "{RELAX}", "--max-rate", "{MAX_RATE}"]

[[node]]
name = "sim"
exec = "dem-sim"
after = ["{servo_name}"]
required = true
args = ["--run", "{{run}}", "--node-name", "{{name}}", "--checkpoint", "{fixture}",
        "--periods", "{{periods}}", "--max-pause-s", "60"]
"#,
        fixture = fixture().display()
    );
    let path = dir.join(format!("{run}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn launch(file: &Path, sets: &[String]) -> Logged {
    let mut args = vec!["launch".to_string(), file.display().to_string()];
    for s in sets {
        args.extend(["--set".to_string(), s.clone()]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    Logged::spawn(&dem(), &args)
}

/// `dem ARGS...`: (success, stdout, stderr).
fn dem_run(args: &[&str]) -> (bool, String, String) {
    let out = std::process::Command::new(dem())
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running dem {args:?}: {e}"));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn json_of(args: &[&str]) -> Value {
    let (ok, out, err) = dem_run(args);
    assert!(ok, "dem {args:?} failed: {err}");
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("dem {args:?}: {e}: {out}"))
}

/// The iceoryx2 nodes registered at services of `run`.
fn nodes_of(run: &str) -> Vec<Value> {
    json_of(&["node", "list", "--run", run, "--json"])
        .as_array()
        .cloned()
        .unwrap_or_default()
}

/// Waits until `n` alive nodes of `run` exist.
fn wait_nodes(run: &str, n: usize, launch: &Logged) {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(30) {
        let alive = nodes_of(run)
            .iter()
            .filter(|v| v["state"] == "alive")
            .count();
        if alive >= n {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("{n} nodes of run {run} did not appear\n{}", launch.dump());
}

/// Waits until the run's lock step turns: `n` nodes and a servo command seen.
fn wait_running(run: &str, n: usize, launch: &Logged) {
    wait_nodes(run, n, launch);
    let (ok, out, err) = dem_run(&[
        "topic",
        "echo",
        "servo_command",
        "--run",
        run,
        "--count",
        "1",
        "--json",
        "--wait-s",
        "30",
    ]);
    assert!(
        ok && !out.is_empty(),
        "no servo command in run {run}: {err}\n{}",
        launch.dump()
    );
}

/// The pids of `[launch] started `x` (pid N)` lines.
fn started_pids(l: &Logged) -> Vec<(String, u32)> {
    l.stderr()
        .iter()
        .filter_map(|line| {
            let rest = line.strip_prefix("[launch] started `")?;
            let (name, rest) = rest.split_once('`')?;
            let pid = rest
                .strip_prefix(" (pid ")?
                .split(')')
                .next()?
                .parse()
                .ok()?;
            Some((name.to_string(), pid))
        })
        .collect()
}

/// The sim's JSON summary: the `[sim] {...}` line of the launch's stdout.
fn summary(l: &Logged) -> Value {
    let line = l
        .stdout()
        .into_iter()
        .rev()
        .find(|s| s.starts_with("[sim] {"))
        .unwrap_or_else(|| panic!("no [sim] summary\n{}", l.dump()));
    serde_json::from_str(&line["[sim] ".len()..]).unwrap()
}

fn fixture_lab() -> Lab {
    checkpoint::load(&fixture(), LAB_CHECKPOINT).unwrap()
}

fn law(name: &str) -> ServoLaw {
    let mut l = ServoLaw::by_name(name, MODULUS, RELAX).unwrap();
    l.set_max_rate(MAX_RATE);
    l
}

/// In-process reference of the fixture with the checkpoint's targets: `pi` (taking over the
/// checkpoint's law state, as an attaching servo does), then the laws of `swaps` from their
/// steps on, each taking over from the previous one as the servo node does (same kind:
/// state handed over; another kind: fresh). Returns the final digest.
fn reference(periods: u64, swaps: &[(u64, &str)]) -> String {
    let mut lab = fixture_lab();
    let mut current = law("pi");
    current.take_over_from(&lab.servo);
    for _ in 0..periods {
        if let Some((_, name)) = swaps.iter().find(|(s, _)| *s == lab.sim.step) {
            let mut next = law(name);
            next.take_over_from(&current);
            current = next;
        }
        lab.control_step_with(|t, obs| Ok(current.command(t, obs)))
            .unwrap();
    }
    checkpoint::digest(&lab.sim)
}

#[test]
fn demo_launch_file_finishes_with_prefixed_logs() {
    let _g = serial();
    let run = run_id("demo");
    let file = workspace().join("launch_scripts/lockstep_demo.toml");
    let mut l = launch(&file, &[format!("run={run}")]);
    let status = l.wait(Duration::from_secs(120)).expect("dem launch hangs");
    assert!(status.success(), "dem launch failed\n{}", l.dump());
    let s = summary(&l);
    let lab = fixture_lab();
    assert_eq!(s["run"], run.as_str());
    assert_eq!(s["periods"], 3000);
    assert_eq!(s["steps"], lab.sim.step + 3000 * lab.control_period);
    assert_eq!(s["last_law"], "pi");
    let err = l.stderr();
    assert!(
        err.iter()
            .any(|e| e.starts_with("[servo] dem-servo[servo]: law `pi` serving run")),
        "servo log not prefixed\n{}",
        l.dump()
    );
    assert!(
        err.iter()
            .any(|e| e == "[launch] required node `sim` finished: stopping the others"),
        "{}",
        l.dump()
    );
    assert!(
        err.iter()
            .any(|e| e.starts_with("[launch] `servo` stopped (exit status 0)")),
        "the servo stops cleanly on SIGTERM\n{}",
        l.dump()
    );
    assert_eq!(started_pids(&l).len(), 2);
    for (_, pid) in started_pids(&l) {
        assert!(!process_exists(pid), "pid {pid} left behind");
    }
    assert!(nodes_of(&run).is_empty(), "{:?}", nodes_of(&run));
}

/// The composed demo (simulator and servo law in one process) ends in the lock-step demo's
/// state, bit for bit, with one process started.
#[test]
fn composed_demo_ends_where_the_lockstep_demo_ends() {
    let _g = serial();
    let mut digests = Vec::new();
    for (demo, processes) in [("lockstep_demo", 2), ("composed_demo", 1)] {
        let run = run_id(demo);
        let file = workspace().join(format!("launch_scripts/{demo}.toml"));
        let mut l = launch(&file, &[format!("run={run}")]);
        let status = l.wait(Duration::from_secs(120)).expect("dem launch hangs");
        assert!(status.success(), "{demo} failed\n{}", l.dump());
        assert_eq!(started_pids(&l).len(), processes, "{demo}\n{}", l.dump());
        let s = summary(&l);
        assert_eq!(s["periods"], 3000, "{demo}: {s}");
        digests.push(s["digest"].as_str().unwrap_or_default().to_string());
    }
    assert!(!digests[0].is_empty());
    assert_eq!(digests[0], digests[1], "composed vs separate processes");
}

#[test]
fn ctrl_c_stops_every_node_within_the_grace_period() {
    let _g = serial();
    let run = run_id("sigint");
    let dir = temp_dir("sigint");
    let grace = 3.0;
    let file = write_launch(&dir, &run, "servo", 1_000_000_000, grace);
    let mut l = launch(&file, &[]);
    wait_running(&run, 2, &l);
    let pids = started_pids(&l);
    assert_eq!(pids.len(), 2, "{}", l.dump());
    std::thread::sleep(Duration::from_millis(300));
    let t = Instant::now();
    l.signal("INT");
    let status = l
        .wait(Duration::from_secs_f64(grace + 2.0))
        .unwrap_or_else(|| panic!("dem launch did not stop after SIGINT"));
    let took = t.elapsed();
    assert!(
        took < Duration::from_secs_f64(grace + 1.0),
        "took {took:?} (grace {grace} s)\n{}",
        l.dump()
    );
    assert_eq!(status.code(), Some(130), "{}", l.dump());
    let err = l.stderr().join("\n");
    // reverse start order: the sim (started last) is stopped first
    let sim_at = err.find("stopping `sim`").expect("sim stopped");
    let servo_at = err.find("stopping `servo`").expect("servo stopped");
    assert!(sim_at < servo_at, "{err}");
    for (name, pid) in &pids {
        assert!(!process_exists(*pid), "`{name}` (pid {pid}) survived");
    }
    // no node of the run is left, alive or dead, and none of the children's pids
    assert!(nodes_of(&run).is_empty(), "{:?}", nodes_of(&run));
    let all = json_of(&["node", "list", "--json"]);
    for n in all.as_array().unwrap() {
        let pid = n["pid"].as_u64().unwrap_or(0) as u32;
        assert!(
            !pids.iter().any(|(_, p)| *p == pid),
            "iceoryx2 node of a child left: {n}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn concurrent_launches_with_different_run_ids_stay_isolated() {
    let _g = serial();
    let dir = temp_dir("iso");
    let periods = 2000;
    let file = write_launch(&dir, "template", "servo", periods, 5.0);
    let digest = |l: &mut Logged| {
        let status = l.wait(Duration::from_secs(180)).expect("dem launch hangs");
        assert!(status.success(), "{}", l.dump());
        let s = summary(l);
        let events = s["events"].to_string();
        // the only event: parrinello_rahman replaces the checkpoint's pi at the first boundary
        assert!(!events.contains("ServoLost"), "{events}\n{}", l.dump());
        s["digest"].as_str().unwrap().to_string()
    };
    let sets = |run: &str, law: &str| vec![format!("run={run}"), format!("law={law}")];
    let solo_pi = digest(&mut launch(&file, &sets(&run_id("solo_pi"), "pi")));
    let solo_pr = digest(&mut launch(
        &file,
        &sets(&run_id("solo_pr"), "parrinello_rahman"),
    ));
    assert_ne!(solo_pi, solo_pr, "the two laws must give different states");
    let mut a = launch(&file, &sets(&run_id("iso_a"), "pi"));
    let mut b = launch(&file, &sets(&run_id("iso_b"), "parrinello_rahman"));
    let (da, db) = (digest(&mut a), digest(&mut b));
    assert_eq!(da, solo_pi, "run iso_a was disturbed");
    assert_eq!(db, solo_pr, "run iso_b was disturbed");
    assert_eq!(
        da,
        reference(periods, &[]),
        "the bus run equals the in-process run"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn swap_args<'a>(run: &'a str, old: &'a str, new: &'a str, law: &'a str) -> Vec<String> {
    [
        "servo",
        "swap",
        "--run",
        run,
        "--old",
        old,
        "--law",
        law,
        "--node-name",
        new,
        "--modulus",
        &MODULUS.to_string(),
        "--relax-time",
        &RELAX.to_string(),
        "--max-rate",
        &MAX_RATE.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn scheduled_step(l: &Logged) -> u64 {
    let line = l
        .wait_line(
            |s| s.starts_with("dem servo swap: scheduled at step "),
            Duration::from_secs(30),
        )
        .unwrap_or_else(|| panic!("the swap was not scheduled\n{}", l.dump()));
    line["dem servo swap: scheduled at step ".len()..]
        .split(':')
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn servo_swap_mid_run_records_the_law_change_at_the_requested_step() {
    let _g = serial();
    let run = run_id("swap");
    let dir = temp_dir("swap");
    let lab = fixture_lab();
    let (start, period) = (lab.sim.step, lab.control_period);
    let periods = 30_000;
    let file = write_launch(&dir, &run, "servo_a", periods, 5.0);
    let mut l = launch(&file, &[]);
    wait_running(&run, 2, &l);

    // 1. at a requested step: pi -> parrinello_rahman (another kind: starts fresh)
    let n1 = start + 10_000 * period;
    let mut args = swap_args(&run, "servo_a", "servo_b", "parrinello_rahman");
    args.extend(["--at-step".to_string(), n1.to_string()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut first = Logged::spawn(&dem(), &args);
    assert_eq!(scheduled_step(&first), n1);
    // the old servo answers up to the boundary and leaves
    l.wait_line(
        |s| s.starts_with("[launch] `servo_a` finished (exit status 0)"),
        Duration::from_secs(120),
    )
    .unwrap_or_else(|| panic!("servo_a did not deactivate\n{}", l.dump()));

    // 2. automatic step: parrinello_rahman -> pi
    let args = swap_args(&run, "servo_b", "servo_c", "pi");
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut second = Logged::spawn(&dem(), &args);
    let n2 = scheduled_step(&second);
    assert!(n2 > n1 && (n2 - start).is_multiple_of(period), "n2 = {n2}");
    let status = first.wait(Duration::from_secs(120)).expect("servo_b ends");
    assert!(status.success(), "{}", first.dump());
    assert!(
        first
            .stderr()
            .iter()
            .any(|s| s.contains(&format!("reached until-step {n2}"))),
        "{}",
        first.dump()
    );

    // 3. a deactivation at a boundary already answered is refused, naming the step (first
    // make sure servo_c has answered boundary n2 or a later one)
    let start_wait = Instant::now();
    loop {
        let v = json_of(&[
            "topic",
            "echo",
            "servo_command",
            "--run",
            &run,
            "--count",
            "1",
            "--json",
        ]);
        if v["msg"]["law"] == "pi" && v["msg"]["header"]["step"].as_u64().unwrap() >= n2 {
            break;
        }
        assert!(
            start_wait.elapsed() < Duration::from_secs(60),
            "servo_c never answered: {v}"
        );
    }
    let (ok, _, err) = dem_run(&[
        "servo",
        "lifecycle",
        "--run",
        &run,
        "--node",
        "servo_c",
        "--transition",
        "deactivate_at_step",
        "--at-step",
        &n2.to_string(),
    ]);
    assert!(!ok, "deactivating at an answered boundary must be refused");
    assert!(
        err.contains("refused") && err.contains("already answered"),
        "{err}"
    );

    let status = l.wait(Duration::from_secs(300)).expect("the run completes");
    assert!(status.success(), "{}", l.dump());
    second.signal("TERM");
    assert!(second.wait(Duration::from_secs(10)).is_some());
    let s = summary(&l);
    assert_eq!(s["steps"], start + periods * period);
    let events: Vec<String> = s["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_str().unwrap().to_string())
        .collect();
    let changed: Vec<&String> = events.iter().filter(|e| e.contains("LawChanged")).collect();
    assert_eq!(changed.len(), 2, "{events:?}");
    assert!(
        changed[0].contains(&format!("step: {n1}"))
            && changed[0].contains("to: \"parrinello_rahman\""),
        "{events:?}"
    );
    assert!(
        changed[1].contains(&format!("step: {n2}")) && changed[1].contains("to: \"pi\""),
        "{events:?}"
    );
    assert!(
        !events.iter().any(|e| e.contains("ServoLost")),
        "a swap loses no step and does not pause: {events:?}"
    );
    assert_eq!(s["last_law"], "pi");
    // the same swaps in one process give the same final state
    assert_eq!(
        s["digest"].as_str().unwrap(),
        reference(periods, &[(n1, "parrinello_rahman"), (n2, "pi")])
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn malformed_launch_files_name_the_place() {
    let dir = temp_dir("bad");
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "unknown_key.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\nargz = []\n",
            &["unknown_key.toml", "line 5", "unknown field `argz`"],
        ),
        (
            "unknown_top.toml",
            "run = \"r\"\ngrace = 2\n[[node]]\nname = \"a\"\nexec = \"sh\"\n",
            &["unknown_top.toml", "line 2", "unknown field `grace`"],
        ),
        (
            "missing_after.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\n\n[[node]]\nname = \"b\"\nexec = \"sh\"\nafter = [\"a\", \"ghost\"]\n",
            &[
                "missing_after.toml:9",
                "node[1] `b`.after[1]",
                "unknown node `ghost`",
            ],
        ),
        (
            "cycle.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\nafter = [\"c\"]\n[[node]]\nname = \"b\"\nexec = \"sh\"\nafter = [\"a\"]\n[[node]]\nname = \"c\"\nexec = \"sh\"\nafter = [\"b\"]\n",
            &["cycle.toml:2", "dependency cycle a -> c -> b -> a"],
        ),
        (
            "bad_run.toml",
            "# a comment\nrun = \"run-1\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\n",
            &["bad_run.toml:2", "run: invalid run id \"run-1\"", "'-'"],
        ),
        (
            "duplicate.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\n",
            &[
                "duplicate.toml:6",
                "node[1].name",
                "duplicate node name `a`",
            ],
        ),
        (
            "bad_exec.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"dem-no-such-node\"\n",
            &["bad_exec.toml:4", "exec", "`dem-no-such-node` not found"],
        ),
        (
            "bad_restart.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\nrestart = \"always\"\n",
            &["bad_restart.toml", "line 5", "`never` or `on-failure`"],
        ),
        (
            "bad_subst.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\nargs = [\"-c\", \"echo {nope}\"]\n",
            &[
                "bad_subst.toml:5",
                "args[1]",
                "unknown substitution `{nope}`",
            ],
        ),
    ];
    for (name, text, needles) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let (ok, _, err) = dem_run(&["launch", path.to_str().unwrap()]);
        assert!(!ok, "{name} must be refused");
        assert!(
            !err.contains("[launch] started"),
            "{name}: nothing may start: {err}"
        );
        for n in *needles {
            assert!(err.contains(n), "{name}: `{n}` missing in: {err}");
        }
    }
    // a bad --set names the option
    let ok = dir.join("ok.toml");
    std::fs::write(&ok, "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\n").unwrap();
    let (good, _, err) = dem_run(&["launch", ok.to_str().unwrap(), "--set", "run=9lives"]);
    assert!(
        !good && err.contains("--set run=9lives") && err.contains("digit"),
        "{err}"
    );
    let (good, _, err) = dem_run(&["launch", ok.to_str().unwrap(), "--set", "speed=2"]);
    assert!(!good && err.contains("unknown key `speed`"), "{err}");
    // and a failing node stops the launch, naming the node and its status
    let fail = dir.join("fail.toml");
    std::fs::write(
        &fail,
        "run = \"r\"\n[[node]]\nname = \"sleeper\"\nexec = \"sleep\"\nargs = [\"30\"]\nready = \"started\"\n[[node]]\nname = \"bad\"\nexec = \"sh\"\nafter = [\"sleeper\"]\nargs = [\"-c\", \"echo oops; exit 3\"]\n",
    )
    .unwrap();
    let t = Instant::now();
    let (good, out, err) = dem_run(&["launch", fail.to_str().unwrap()]);
    assert!(!good, "{err}");
    assert!(out.contains("[bad] oops"), "{out}");
    assert!(err.contains("node `bad` failed: exit status 3"), "{err}");
    assert!(err.contains("stopping `sleeper` (SIGTERM)"), "{err}");
    assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn topic_list_echo_and_hz_see_a_running_launch() {
    let _g = serial();
    let run = run_id("topics");
    let dir = temp_dir("topics");
    let file = write_launch(&dir, &run, "servo", 1_000_000_000, 3.0);
    let mut l = launch(&file, &[]);
    wait_running(&run, 2, &l);
    let list = json_of(&["topic", "list", "--run", &run, "--json"]);
    let find = |topic: &str| {
        let name = format!("/dem/{run}/{topic}");
        list.as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name.as_str())
            .cloned()
            .unwrap_or_else(|| panic!("{name} not listed: {list}"))
    };
    for (topic, ty, publishers, subscribers) in [
        ("servo_input", "dem_msgs/msg/ServoInput", 1, 1),
        ("servo_command", "dem_msgs/msg/ServoCommand", 1, 1),
        ("events", "dem_msgs/msg/Event", 2, 0),
        ("servo_lifecycle", "dem_msgs/msg/LifecycleCommand", 0, 1),
    ] {
        let s = find(topic);
        assert_eq!(s["kind"], "publish_subscribe", "{s}");
        assert_eq!(s["type"], ty, "{s}");
        assert_eq!(s["publishers"], publishers, "{s}");
        assert_eq!(s["subscribers"], subscribers, "{s}");
    }
    assert_eq!(find("servo_input_ready")["kind"], "event");
    // nothing of another run
    assert!(
        list.as_array().unwrap().iter().all(|s| s["name"]
            .as_str()
            .unwrap()
            .starts_with(&format!("/dem/{run}/"))),
        "{list}"
    );
    let (ok, table, err) = dem_run(&["topic", "list", "--run", &run]);
    assert!(ok, "{err}");
    assert!(
        table
            .lines()
            .any(|r| r.starts_with(&format!("/dem/{run}/servo_input "))
                && r.contains("dem_msgs/msg/ServoInput")),
        "{table}"
    );

    // echo: every field, as JSON and as text
    let (ok, out, err) = dem_run(&[
        "topic",
        "echo",
        "servo_input",
        "--run",
        &run,
        "--count",
        "3",
        "--json",
    ]);
    assert!(ok, "{err}");
    let msgs: Vec<Value> = out
        .lines()
        .map(|s| serde_json::from_str(s).unwrap())
        .collect();
    assert_eq!(msgs.len(), 3, "{out}");
    for m in &msgs {
        assert_eq!(m["type"], "dem_msgs/msg/ServoInput");
        for f in [
            "header",
            "period",
            "stress",
            "targets",
            "handover_state",
            "sequence",
            "modes",
            "handover_valid",
            "handover_law",
        ] {
            assert!(!m["msg"][f].is_null(), "{f} missing: {m}");
        }
    }
    let steps: Vec<u64> = msgs
        .iter()
        .map(|m| m["msg"]["header"]["step"].as_u64().unwrap())
        .collect();
    assert!(steps.windows(2).all(|w| w[1] > w[0]), "{steps:?}");
    let (ok, out, err) = dem_run(&[
        "topic",
        "echo",
        &format!("/dem/{run}/servo_command"),
        "--count",
        "1",
    ]);
    assert!(ok, "{err}");
    for f in [
        "header:",
        "  step: ",
        "sequence: ",
        "law: \"pi\"",
        "modes: ",
        "strain_rate: ",
        "law_state: ",
        "---",
    ] {
        assert!(out.contains(f), "`{f}` missing in\n{out}");
    }

    // hz: one report of the lock step's rate
    let (ok, out, err) = dem_run(&[
        "topic",
        "hz",
        "servo_input",
        "--run",
        &run,
        "--window",
        "1",
        "--reports",
        "1",
    ]);
    assert!(ok, "{err}");
    let rate: f64 = out
        .lines()
        .find_map(|s| s.strip_prefix("average rate: "))
        .unwrap_or_else(|| panic!("{out}"))
        .parse()
        .unwrap();
    assert!(rate > 10.0, "{out}");
    assert!(out.contains("min: ") && out.contains("std dev: "), "{out}");
    // a topic that does not exist is an error naming it
    let (ok, _, err) = dem_run(&["topic", "echo", "nothing", "--run", &run, "--wait-s", "0.2"]);
    assert!(!ok && err.contains(&format!("/dem/{run}/nothing")), "{err}");

    l.signal("INT");
    assert!(l.wait(Duration::from_secs(10)).is_some(), "{}", l.dump());
    assert!(nodes_of(&run).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Processes (not zombies) of process group `pgid`.
fn group_members(pgid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in dir.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        let Some((_, rest)) = stat.rsplit_once(')') else {
            continue;
        };
        let f: Vec<&str> = rest.split_whitespace().collect();
        // fields after the command: state ppid pgrp ...
        if f.len() > 2 && f[0] != "Z" && f[2] == pgid.to_string() {
            out.push(pid);
        }
    }
    out
}

#[test]
fn a_sigkilled_node_is_swept_and_restarted_without_changing_the_trajectory() {
    let _g = serial();
    let run = run_id("restart");
    let dir = temp_dir("restart");
    let periods = 12_000;
    let file = write_launch(&dir, &run, "servo", periods, 5.0);
    let text = std::fs::read_to_string(&file).unwrap().replace(
        "name = \"servo\"\n",
        "name = \"servo\"\nrestart = \"on-failure\"\nmax_restarts = 2\n",
    );
    std::fs::write(&file, text).unwrap();
    let mut l = launch(&file, &[]);
    wait_running(&run, 2, &l);
    let (_, servo_pid) = started_pids(&l)
        .into_iter()
        .find(|(n, _)| n == "servo")
        .unwrap();
    let _ = std::process::Command::new("kill")
        .args(["-KILL", &servo_pid.to_string()])
        .status();
    l.wait_line(
        |s| s.starts_with("[launch] restarting `servo` (restart 1 of 2)"),
        Duration::from_secs(30),
    )
    .unwrap_or_else(|| panic!("no restart\n{}", l.dump()));
    let status = l.wait(Duration::from_secs(300)).expect("the run completes");
    assert!(status.success(), "{}", l.dump());
    let err = l.stderr().join("\n");
    assert!(
        err.contains("`servo` failed (killed by signal 9 (SIGKILL))"),
        "{err}"
    );
    let s = summary(&l);
    let events = s["events"].to_string();
    assert!(
        events.contains("ServoLost") && events.contains("ServoAttached"),
        "{events}"
    );
    assert_eq!(
        s["digest"].as_str().unwrap(),
        reference(periods, &[]),
        "a restarted servo continues exactly where the killed one stopped"
    );
    // the killed node's resources are gone (swept by the launcher or the simulator)
    assert!(nodes_of(&run).is_empty(), "{:?}", nodes_of(&run));
    let all = json_of(&["node", "list", "--json"]);
    assert!(
        !all.as_array()
            .unwrap()
            .iter()
            .any(|n| n["pid"].as_u64() == Some(u64::from(servo_pid))),
        "{all}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_node_ignoring_sigterm_is_killed_at_the_end_of_the_grace_period() {
    let dir = temp_dir("stubborn");
    let file = dir.join("stubborn.toml");
    std::fs::write(
        &file,
        "run = \"stubborn\"\ngrace_s = 1.0\n[[node]]\nname = \"stubborn\"\nexec = \"sh\"\n\
         ready = \"started\"\nargs = [\"-c\", \"trap '' TERM INT; echo ready; sleep 60; echo late\"]\n",
    )
    .unwrap();
    let mut l = launch(&file, &[]);
    l.wait_line(|s| s == "[stubborn] ready", Duration::from_secs(10))
        .unwrap_or_else(|| panic!("{}", l.dump()));
    let (_, pgid) = started_pids(&l)[0].clone();
    assert!(group_members(pgid).len() >= 2, "sh and its sleep");
    let t = Instant::now();
    l.signal("INT");
    let status = l.wait(Duration::from_secs(5)).expect("dem launch stops");
    assert!(
        t.elapsed() < Duration::from_millis(2500),
        "{:?}",
        t.elapsed()
    );
    assert_eq!(status.code(), Some(130));
    assert!(
        l.stderr()
            .iter()
            .any(|s| s.contains("`stubborn` did not stop within the grace period (1.0 s): SIGKILL")),
        "{}",
        l.dump()
    );
    assert!(
        group_members(pgid).is_empty(),
        "orphans: {:?}",
        group_members(pgid)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
