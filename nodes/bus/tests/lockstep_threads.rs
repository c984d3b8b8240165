//! The lock step inside one process (simulator and servo ends on two threads): the trajectory
//! equals the in-process law bit for bit, and a stale or duplicate input is answered once.
//! (Its presence also makes `cargo test` build this package's node binaries, which the
//! cross-process tests in `tests/` run.)

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use dem_bus::lockstep::{LockstepConfig, ServoEnd, SimEnd};
use dem_servo::{ServoLaw, Targets};
use dem_sim::checkpoint;
use dem_sim::programme::{LAB_CHECKPOINT, Lab};

fn fixture() -> Lab {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../sim/tests/fixtures/a4_400.lab.json");
    checkpoint::load(&path, LAB_CHECKPOINT).unwrap()
}

fn law() -> ServoLaw {
    let mut l = ServoLaw::by_name("parrinello_rahman", 5000.0, 0.2).unwrap();
    l.set_max_rate(0.005);
    l
}

#[test]
fn two_threads_in_lock_step_match_the_in_process_law() {
    let run = format!("threads_{}", std::process::id());
    let cfg = LockstepConfig {
        max_pause: Some(Duration::from_secs(30)),
        ..LockstepConfig::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let servo_stop = stop.clone();
    let servo_run = run.clone();
    let servo = std::thread::spawn(move || {
        let mut end = ServoEnd::new(&servo_run, "t_servo", law(), 0, None, cfg).unwrap();
        end.serve(&servo_stop).unwrap();
        end.commands
    });
    let t0 = fixture().scale.time_unit();
    let targets = Targets::biaxial(1.0, 1e-3 / t0);
    let mut remote = fixture();
    remote.targets = targets;
    let mut link = SimEnd::new(&run, "t_sim", cfg).unwrap();
    link.set_handover(remote.servo.name(), remote.servo.state());
    // the servo thread attaches in its own time (late on a loaded machine): start once it has,
    // so that the boundary log holds the law change only, not a wait for the first servo
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while link.servos_attached() == 0 {
        assert!(
            std::time::Instant::now() < deadline,
            "the servo thread did not attach within 30 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut local = fixture();
    local.targets = targets;
    let mut l = law();
    l.take_over_from(&local.servo);
    let periods = 300;
    for _ in 0..periods {
        let a = remote
            .control_step_with(|t, o| {
                link.exchange(t, o)
                    .map_err(|e| dem_sim::SimError::invalid("lock step", o.step, e.to_string()))
            })
            .unwrap();
        let b = local.control_step_with(|t, o| Ok(l.command(t, o))).unwrap();
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
    }
    assert_eq!(
        checkpoint::digest(&remote.sim),
        checkpoint::digest(&local.sim)
    );
    stop.store(true, Ordering::Relaxed);
    assert_eq!(servo.join().unwrap(), periods, "one command per boundary");
    // the checkpoint's in-process law was `pi`: the first boundary records the change
    assert_eq!(
        link.log,
        vec![dem_bus::lockstep::BoundaryEvent::LawChanged {
            step: fixture().sim.step,
            from: "pi".into(),
            to: "parrinello_rahman".into()
        }]
    );
}

#[test]
fn node_binaries_exist_and_refuse_bad_flags() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem-servo"))
        .args([
            "--run",
            "x",
            "--law",
            "bang_bang",
            "--modulus",
            "1",
            "--relax-time",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bang_bang") && err.contains("parrinello_rahman"),
        "{err}"
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem-sim"))
        .args([
            "--run",
            "x",
            "--checkpoint",
            "/nonexistent.json",
            "--periods",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.json"));
}
