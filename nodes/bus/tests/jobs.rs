//! `dem-sim --serve` as a job server, in lock step with a `dem-servo` process: load a
//! checkpoint, run a stage, write a checkpoint, publish a snapshot, refuse a malformed spec,
//! shut down.

use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use dem_bus::jobs::{self, Job, TargetMode};
use dem_msgs::{ContactRecord, JobKind, JobRequest, JobResult, JobStatus, ParticleRecord};
use dem_sim::checkpoint;
use dem_sim::programme::{LAB_CHECKPOINT, Lab};
use iceoryx2::port::client::Client;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::PortFactory;

/// Kills the children still running when dropped (on a failed assertion).
struct Children(Vec<(&'static str, Child)>);

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in self.0.iter_mut() {
            if let Ok(None) = c.try_wait() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

type JobClient = Client<dem_bus::ports::Svc, JobRequest, (), JobResult, ()>;

fn ask(client: &JobClient, request: JobRequest, timeout: Duration) -> JobResult {
    let pending = client.send_copy(request).expect("sending the job");
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(r) = pending.receive().expect("receiving the result") {
            return *r;
        }
        assert!(
            Instant::now() < deadline,
            "no answer to job {} within {timeout:?}",
            request.job_id
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Waits for one snapshot on `sub`: its header and records.
fn receive_slice<T: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    sub: &Subscriber<dem_bus::ports::Svc, [T], dem_msgs::SnapshotHeader>,
    timeout: Duration,
) -> (dem_msgs::SnapshotHeader, Vec<T>) {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(s) = sub.receive().expect("receiving a snapshot") {
            return (*s.user_header(), s.payload().to_vec());
        }
        assert!(Instant::now() < deadline, "no snapshot within {timeout:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn ask_job(client: &JobClient, id: u64, job: &Job, timeout: Duration) -> JobResult {
    ask(client, job.request(id).expect("request"), timeout)
}

#[test]
fn serve_load_run_write_reject_shutdown() {
    let tag = format!(
        "jobs_{}_{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .expect("clock")
            .as_nanos()
            % 1_000_000_000
    );
    let run = tag.clone();
    let fixture =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../sim/tests/fixtures/a4_400.lab.json");
    let out = std::env::temp_dir().join(format!("dem_{tag}.lab.json"));
    let lab0: Lab = checkpoint::load(&fixture, LAB_CHECKPOINT).expect("fixture");

    let mut children = Children(Vec::new());
    let sim = Command::new(env!("CARGO_BIN_EXE_dem-sim"))
        .args([
            "--run",
            &run,
            "--serve",
            "--node-name",
            &format!("sim_{tag}"),
        ])
        .spawn()
        .expect("spawning dem-sim");
    children.0.push(("dem-sim", sim));
    let servo = Command::new(env!("CARGO_BIN_EXE_dem-servo"))
        .args([
            "--run",
            &run,
            "--modulus",
            "5000",
            "--relax-time",
            "0.2",
            "--max-rate",
            "0.005",
            "--node-name",
            &format!("servo_{tag}"),
        ])
        .spawn()
        .expect("spawning dem-servo");
    children.0.push(("dem-servo", servo));

    let node = dem_bus::ports::node(&format!("client_{tag}")).expect("node");
    let service = jobs::service(&node, &run).expect("job service");
    let client = service.client_builder().create().expect("client");
    // wait for the server to be up
    let deadline = Instant::now() + Duration::from_secs(20);
    while service.dynamic_config().number_of_servers() == 0 {
        assert!(Instant::now() < deadline, "dem-sim never served");
        std::thread::sleep(Duration::from_millis(20));
    }

    let t = Duration::from_secs(120);
    // run_stage before any checkpoint: rejected
    let stage = Job::RunStage {
        targets: [
            (TargetMode::Stress, 1.0),
            (TargetMode::Stress, 1.0),
            (TargetMode::Stress, 0.0),
        ],
        periods: 200,
        stop_stress_ratio: None,
    };
    let r = ask_job(&client, 1, &stage, t);
    assert_eq!(r.status(), Ok(JobStatus::Rejected));
    assert!(r.detail().expect("detail").contains("no lab loaded"));

    let r = ask_job(
        &client,
        2,
        &Job::LoadCheckpoint {
            path: fixture.clone(),
        },
        t,
    );
    assert_eq!(r.status(), Ok(JobStatus::Ok), "{:?}", r.detail());

    let progress = dem_bus::ports::pubsub::<dem_msgs::JobProgress>(
        &node,
        &run,
        dem_msgs::topics::JOB_PROGRESS,
    )
    .expect("job_progress service")
    .subscriber_builder()
    .create()
    .expect("job_progress subscriber");
    let r = ask_job(&client, 3, &stage, t);
    assert_eq!(r.status(), Ok(JobStatus::Ok), "{:?}", r.detail());
    let detail: serde_json::Value =
        serde_json::from_str(r.detail().expect("detail")).expect("json detail");
    assert_eq!(detail["periods"], 200);
    // the stage reported its progress (the subscriber keeps the last few reports)
    let mut last = None;
    while let Some(sample) = progress.receive().expect("receive progress") {
        last = Some(*sample);
    }
    let last = last.expect("progress reports of job 3");
    assert_eq!(last.job_id, 3);
    assert_eq!(last.fraction, 1.0);
    assert_eq!(last.steps_done, 200 * lab0.control_period);

    let r = ask_job(&client, 4, &Job::WriteCheckpoint { path: out.clone() }, t);
    assert_eq!(r.status(), Ok(JobStatus::Ok), "{:?}", r.detail());
    let lab1: Lab = checkpoint::load(&out, LAB_CHECKPOINT).expect("written checkpoint");
    assert_eq!(lab1.sim.step, lab0.sim.step + 200 * lab0.control_period);
    assert_eq!(detail["step"], lab1.sim.step);
    let _ = std::fs::remove_file(&out);

    // publish_snapshot: the state just checkpointed, on both slice services
    let psub =
        dem_bus::snapshot::slice_pubsub::<ParticleRecord>(&node, &run, dem_msgs::topics::PARTICLES)
            .expect("particles service")
            .subscriber_builder()
            .create()
            .expect("particles subscriber");
    let csub =
        dem_bus::snapshot::slice_pubsub::<ContactRecord>(&node, &run, dem_msgs::topics::CONTACTS)
            .expect("contacts service")
            .subscriber_builder()
            .create()
            .expect("contacts subscriber");
    let r = ask_job(&client, 11, &Job::PublishSnapshot, t);
    assert_eq!(r.status(), Ok(JobStatus::Ok), "{:?}", r.detail());
    let snap: serde_json::Value =
        serde_json::from_str(r.detail().expect("detail")).expect("json detail");
    let (ph, particles) = receive_slice(&psub, t);
    let (ch, contacts) = receive_slice(&csub, t);
    ph.validate_particles(&particles).expect("valid particles");
    ch.validate_contacts(&contacts).expect("valid contacts");
    assert_eq!(particles.len(), 400);
    assert_eq!(particles.len(), lab1.sim.particles.s.len());
    let expected = lab1
        .sim
        .neighbors
        .fnorm
        .iter()
        .filter(|f| **f > 0.0)
        .count();
    assert!(expected > 0);
    assert_eq!(contacts.len(), expected);
    assert_eq!(snap["particles"], 400);
    assert_eq!(snap["contacts"], expected);
    assert_eq!(snap["step"], lab1.sim.step);
    assert_eq!(ph.header.step, lab1.sim.step);
    assert_eq!(
        ph.cell_matrix,
        dem_bus::snapshot::cell_matrix(&lab1.sim.cell.h)
    );
    let area = lab1.sim.cell.area();
    let got = dem_bus::snapshot::contact_stress(&contacts, area);
    let reference =
        dem_sim::stress::stress_tensor(&lab1.sim, dem_sim::stress::StressKind::LoveWeber)
            - dem_sim::stress::kinetic_sum(&lab1.sim) / area;
    let want = [
        reference[(0, 0)],
        reference[(0, 1)],
        reference[(1, 0)],
        reference[(1, 1)],
    ];
    let scale = want.iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(scale > 0.0);
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() <= 1e-9 * scale,
            "contact stress {got:?} vs {want:?}"
        );
    }

    // malformed: an unknown field, a missing field, an invalid value
    for (id, spec, field) in [
        (5, r#"{"job":"set_friction","mu":0.3,"nu":1}"#, "nu"),
        (
            6,
            r#"{"job":"run_stage","targets":[["stress",1.0],["stress",1.0],["stress",0.0]]}"#,
            "periods",
        ),
        (7, r#"{"job":"set_friction","mu":-1.0}"#, "mu"),
    ] {
        let kind = if field == "periods" {
            JobKind::RunStage
        } else {
            JobKind::SetFriction
        };
        let r = ask(
            &client,
            JobRequest::new(id, kind, spec).expect("request"),
            t,
        );
        assert_eq!(r.status(), Ok(JobStatus::Rejected), "{:?}", r.detail());
        let d = r.detail().expect("detail");
        assert!(d.contains(field), "{d}");
    }
    // a failing job does not kill the server
    let r = ask_job(
        &client,
        8,
        &Job::LoadCheckpoint {
            path: PathBuf::from("/nonexistent/lab.json"),
        },
        t,
    );
    assert_eq!(r.status(), Ok(JobStatus::Failed), "{:?}", r.detail());
    let r = ask_job(&client, 9, &Job::SetFriction { mu: 0.3 }, t);
    assert_eq!(r.status(), Ok(JobStatus::Ok), "{:?}", r.detail());

    let r = ask_job(&client, 10, &Job::Shutdown, t);
    assert_eq!(r.status(), Ok(JobStatus::Ok), "{:?}", r.detail());
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(s) = children.0[0].1.try_wait().expect("waiting for dem-sim") {
            break s;
        }
        assert!(Instant::now() < deadline, "dem-sim did not exit");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "dem-sim exit: {status:?}");
}
