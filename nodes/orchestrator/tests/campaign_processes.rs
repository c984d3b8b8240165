//! End-to-end campaigns in separate processes: the orchestrator, and per worker a `dem-sim`
//! and a `dem-servo` in lock step over iceoryx2. A 200-disk A4 specimen, one investigation
//! point at sigma22/sigma11 = 1.2 (and one at 9, beyond the peak: reported as not reached),
//! 4 directions x 2 levels and a control probe.
//!
//! One test runs the sequence, because every part compares with the first run:
//! 1. two workers, uninterrupted: signs, homogeneity in an unloading direction, control probe;
//! 2. one worker: every probe bit-identical (independent of the order and of the worker);
//!    and two workers in composition mode (servo law inside each simulator): the same bits;
//! 3. the orchestrator killed (SIGKILL) with some probes done, then resumed: bit-identical, and
//!    the journal shows that no finished job ran again; the workers exit with it;
//! 4. a worker's simulator killed while it runs a probe: the job is re-queued, the campaign
//!    completes bit-identically.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use dem_tests::{Child, node_binary, process_exists};
use serde_json::Value;

fn campaign(dir: &Path, name: &str, workers: usize) -> PathBuf {
    campaign_with(dir, name, workers, "")
}

/// [`campaign`] with `run_extra` appended to its `[run]` section.
fn campaign_with(dir: &Path, name: &str, workers: usize, run_extra: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let record = if run_extra.contains("record") {
        ""
    } else {
        "record = false"
    };
    let text = format!(
        r#"
name = "{name}"
family = "A4"
output = "out_{name}"

[specimen]
particles = 200
seed = 3

[investigation]
# 9 lies far beyond the peak of the specimen: reported as not reached, the rest runs
stress_ratios = [1.2, 9.0]

[probes]
directions = 4
levels = [1, 2]

[run]
workers = {workers}
oversubscribe = true
{record}
{run_extra}
"#
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn orchestrator(path: &Path) -> Child {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_dem-orchestrator"));
    // the node binaries must sit next to it
    for node in ["dem-sim", "dem-servo"] {
        node_binary(node);
    }
    Child::spawn(&exe, &[path.to_str().unwrap(), "--quiet"])
}

fn run_to_end(path: &Path) -> Value {
    let (ok, out) = orchestrator(path).finish(Duration::from_secs(600));
    assert!(ok, "orchestrator failed: {out}");
    let last = out.lines().last().unwrap_or_default();
    let summary: Value = serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(summary["complete"], true, "{summary}");
    summary
}

fn journal(out: &Path) -> Option<Value> {
    let text = std::fs::read_to_string(out.join("journal.json")).ok()?;
    let v: Value = serde_json::from_str(&text).ok()?;
    Some(v["payload"].clone())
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

fn deps(out: &Path, id: &str) -> [f64; 3] {
    probes(out)[id].0.map(f64::from_bits)
}

fn norm(d: [f64; 3]) -> f64 {
    d[0].hypot(d[1])
}

fn done_probes(j: &Value) -> usize {
    j["entries"]
        .as_object()
        .map(|m| {
            m.iter()
                .filter(|(id, e)| id.starts_with("probe_") && e["status"] == "done")
                .count()
        })
        .unwrap_or(0)
}

fn wait_for(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn sim_pids(out: &Path, name: &str, workers: usize) -> Vec<u32> {
    (0..workers)
        .filter_map(|k| {
            std::fs::read_to_string(out.join(format!("logs/{name}_w{k}.sim.pid")))
                .ok()?
                .trim()
                .parse()
                .ok()
        })
        .collect()
}

#[test]
fn campaigns_are_deterministic_resumable_and_survive_worker_deaths() {
    let dir = std::env::temp_dir().join(format!("dem_campaign_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let tag = std::process::id();

    // 1. two workers
    let name_a = format!("ca{tag}");
    let out_a = dir.join(format!("out_{name_a}"));
    run_to_end(&campaign(&dir, &name_a, 2));
    let a = probes(&out_a);
    assert_eq!(a.len(), 9, "{a:?}");
    assert!(a.values().all(|(_, c)| *c), "every probe converges: {a:?}");
    // signs: dsigma11 > 0 compresses along 1, dsigma22 > 0 along 2 (compression positive)
    let d0 = deps(&out_a, "p0_d00_k01");
    let d1 = deps(&out_a, "p0_d01_k01");
    assert!(d0[0] > 0.0 && d0[1] < 0.0, "{d0:?}");
    assert!(d1[1] > 0.0 && d1[0] < 0.0, "{d1:?}");
    // direction 3 (dsigma22 < 0) unloads the axial stress: doubling the amplitude doubles deps
    let u1 = deps(&out_a, "p0_d03_k01");
    let u2 = deps(&out_a, "p0_d03_k02");
    let ratio = norm(u2) / norm(u1);
    assert!(
        (1.9..=2.1).contains(&ratio),
        "unloading homogeneity {ratio}"
    );
    assert!(u1[1] < 0.0, "{u1:?}");
    // the control probe only sees creep and noise: far below a level-1 response
    let c = deps(&out_a, "p0_control");
    assert!(norm(c) < 0.01 * norm(u1), "control {c:?} vs level 1 {u1:?}");
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(out_a.join("campaign.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["points"][0]["reached"], true);
    assert_eq!(manifest["points"][0]["hold"]["converged"], true);
    assert_eq!(manifest["points"][0]["probes"]["done"], 9);
    assert_eq!(manifest["points"][1]["reached"], false, "{manifest}");
    assert_eq!(manifest["not_reached"], serde_json::json!([9.0]));
    let peak = manifest["peak_stress_ratio"].as_f64().unwrap();
    assert!(peak > 1.2 && peak < 9.0, "{peak}");
    for f in [
        "loading_curve.csv",
        "probes.csv",
        "probes.json",
        "points/point_p0.network.json",
    ] {
        assert!(out_a.join(f).exists(), "{f}");
    }

    // an isotropic probe on the isotropic (prepared) state, run by a worker of its own
    let resolved =
        dem_orchestrator::campaign::CampaignFile::load(&dir.join(format!("{name_a}.toml")))
            .unwrap()
            .resolve()
            .unwrap();
    let servo = dem_orchestrator::run::servo_args(&resolved, false).unwrap();
    let bin_dir = node_binary("dem-sim").parent().unwrap().to_path_buf();
    let mut worker = dem_orchestrator::worker::Worker::start(
        &format!("iso{tag}"),
        0,
        &bin_dir,
        &dir.join("iso_logs"),
        None,
        1,
    )
    .unwrap();
    let load = dem_bus::jobs::Job::LoadCheckpoint {
        path: out_a.join("checkpoints/prepared.ckpt.json"),
    };
    worker.run(&load, &servo).unwrap();
    let mut spec = resolved.probe_spec(&dem_orchestrator::campaign::ProbeKey {
        point: 0,
        direction: 0,
        level: 2,
        large: false,
    });
    // the 45 deg probe of level 2: 4e-3 P on each component
    let p = resolved.preparation.scale.pressure;
    spec.dsigma = [4e-3 * p, 4e-3 * p, 0.0];
    let result = dir.join("iso_probe.json");
    let answer = worker
        .run(
            &dem_bus::jobs::Job::Probe {
                spec,
                result: result.clone(),
            },
            &servo,
        )
        .unwrap();
    worker.shutdown();
    let rec: dem_bus::jobs::ProbeRecord =
        dem_sim::checkpoint::load(&result, dem_bus::jobs::PROBE_KIND).unwrap();
    let iso = rec.outcome.deps;
    assert!(rec.outcome.converged, "{answer:?}");
    let anisotropy = (iso[0] - iso[1]).abs() / (0.5 * (iso[0] + iso[1]));
    eprintln!("isotropic probe: deps {iso:?}, |e11 - e22| / mean = {anisotropy:.4}");
    assert!(iso[0] > 0.0 && iso[1] > 0.0);
    // 200 disks: the fabric of a finite isotropic specimen is isotropic to a few per cent
    // (measured 0.8%)
    assert!(
        anisotropy < 0.03,
        "isotropic probe gives e11 = {}, e22 = {}",
        iso[0],
        iso[1]
    );

    // the unloading probe is elastic: deps agrees with S dsigma of the contact network
    let network: dem_analysis::network::NetworkSnapshot = serde_json::from_str(
        &std::fs::read_to_string(out_a.join("points/point_p0.network.json")).unwrap(),
    )
    .unwrap();
    let stiff = dem_analysis::stiffness::stiffness(&network, &Default::default()).unwrap();
    let ds = resolved.dsigma(&dem_orchestrator::campaign::ProbeKey {
        point: 0,
        direction: 3,
        level: 1,
        large: false,
    });
    let de = stiff.elastic_strain(ds);
    let err = (de[0] - u1[0]).hypot(de[1] - u1[1]) / norm(u1);
    eprintln!("unloading probe: deps {u1:?}, S dsigma {de:?}, relative difference {err:.4}");
    assert!(err < 0.05, "unloading probe vs elastic prediction: {err}");

    // 2. one worker: same bits
    let name_b = format!("cb{tag}");
    let out_b = dir.join(format!("out_{name_b}"));
    run_to_end(&campaign(&dir, &name_b, 1));
    assert_eq!(probes(&out_b), a, "one worker vs two");

    // 2b. composition mode: the servo law inside each simulator's process, same bits
    let name_e = format!("ce{tag}");
    let out_e = dir.join(format!("out_{name_e}"));
    let extra = "compose_servo = true\nrecord = true\nsnapshot_every = 50";
    run_to_end(&campaign_with(&dir, &name_e, 2, extra));
    assert_eq!(probes(&out_e), a, "composed servo vs servo processes");
    let logs = out_e.join("logs");
    let mut snapshots = 0;
    for k in 0..2 {
        // periodic snapshots, recorded by each worker's recorder
        let mcap = out_e.join(format!("mcap/{name_e}_w{k}.mcap"));
        let rec = dem_recorder::McapReader::open(&mcap)
            .unwrap()
            .read()
            .unwrap();
        snapshots += rec
            .messages
            .iter()
            .filter(|m| matches!(m.message, dem_recorder::AnyMessage::ParticleSnapshot(_)))
            .count();
        let sim_log = std::fs::read_to_string(logs.join(format!("{name_e}_w{k}.sim.log")))
            .unwrap_or_default();
        assert!(
            sim_log.contains("composition mode"),
            "worker {k} log: {sim_log}"
        );
        assert!(
            !logs.join(format!("{name_e}_w{k}.servo.log")).exists(),
            "worker {k} started a servo process"
        );
    }
    assert!(snapshots > 10, "{snapshots} periodic snapshots recorded");

    // 3. kill the orchestrator once some probes are done, then resume
    let name_c = format!("cc{tag}");
    let out_c = dir.join(format!("out_{name_c}"));
    let path_c = campaign(&dir, &name_c, 2);
    let mut first = orchestrator(&path_c);
    wait_for("3 finished probes", Duration::from_secs(300), || {
        journal(&out_c).is_some_and(|j| done_probes(&j) >= 3)
    });
    let pids = sim_pids(&out_c, &name_c, 2);
    first.kill();
    let before = journal(&out_c).unwrap();
    let done_before: Vec<String> = before["entries"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(_, e)| e["status"] == "done")
        .map(|(id, _)| id.clone())
        .collect();
    assert!(done_before.len() < 12, "killed too late: {done_before:?}");
    // the workers follow their supervisor
    wait_for("the workers to exit", Duration::from_secs(10), || {
        pids.iter().all(|p| !process_exists(*p))
    });
    run_to_end(&path_c);
    assert_eq!(probes(&out_c), a, "resumed vs uninterrupted");
    let after = journal(&out_c).unwrap();
    assert_eq!(after["sessions"], 2);
    for id in &done_before {
        let attempts = after["entries"][id]["attempts"].as_array().unwrap();
        assert_eq!(attempts.len(), 1, "{id} ran again: {attempts:?}");
        assert_eq!(attempts[0]["session"], 1, "{id}");
    }
    let resumed = after["entries"]
        .as_object()
        .unwrap()
        .values()
        .filter(|e| {
            e["attempts"]
                .as_array()
                .unwrap()
                .iter()
                .any(|a| a["session"] == 2)
        })
        .count();
    assert!(resumed > 0, "the resume ran nothing");

    // 4. kill a worker's simulator while it runs a probe
    let name_d = format!("cd{tag}");
    let out_d = dir.join(format!("out_{name_d}"));
    let path_d = campaign(&dir, &name_d, 2);
    let run = orchestrator(&path_d);
    let mut killed = None;
    wait_for(
        "a probe running on worker 0",
        Duration::from_secs(300),
        || {
            let Some(j) = journal(&out_d) else {
                return false;
            };
            let running = j["entries"].as_object().unwrap().iter().any(|(id, e)| {
                id.starts_with("probe_")
                    && e["status"] == "running"
                    && e["attempts"]
                        .as_array()
                        .and_then(|a| a.last())
                        .is_some_and(|a| a["worker"] == 0 && a["outcome"] == "running")
            });
            if running && let Some(&pid) = sim_pids(&out_d, &name_d, 2).first() {
                let _ = std::process::Command::new("kill")
                    .args(["-KILL", &pid.to_string()])
                    .status();
                killed = Some(pid);
                return true;
            }
            false
        },
    );
    assert!(killed.is_some());
    let (ok, out) = run.finish(Duration::from_secs(600));
    assert!(ok, "{out}");
    let summary: Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["complete"], true, "{summary}");
    assert!(
        summary["worker_restarts"].as_u64().unwrap() >= 1,
        "{summary}"
    );
    let j = journal(&out_d).unwrap();
    let died = j["entries"]
        .as_object()
        .unwrap()
        .values()
        .flat_map(|e| e["attempts"].as_array().unwrap().iter())
        .any(|a| a["outcome"].as_str().unwrap().starts_with("worker died"));
    assert!(died, "no attempt recorded the death");
    assert_eq!(probes(&out_d), a, "with a worker death vs without");
    let _ = std::fs::remove_dir_all(&dir);
}
