//! `--exit-with-parent` when the supervisor is gone before the child looks at its parent: a
//! node whose parent is not the one its supervisor named (`DEM_PARENT_PID`) stops at once,
//! instead of watching its new parent (init or a subreaper) for ever; a node whose parent is
//! the one named keeps running.

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use dem_bus::parent::PARENT_PID_ENV;

/// Kills the child if it is still running when dropped (on a failed assertion).
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// `dem-sim --serve --exit-with-parent` with `DEM_PARENT_PID` set to `named`.
fn serving_sim(tag: &str, named: u32) -> Reaped {
    let run = format!("parent_{tag}_{}", std::process::id());
    let child = Command::new(env!("CARGO_BIN_EXE_dem-sim"))
        .args([
            "--serve",
            "--exit-with-parent",
            "--max-pause-s",
            "5",
            "--run",
        ])
        .arg(&run)
        .args(["--node-name", &format!("sim_{run}")])
        .env(PARENT_PID_ENV, named.to_string())
        .env("IOX2_LOG_LEVEL", "error")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting dem-sim");
    Reaped(child)
}

/// Waits up to `limit` for the child to exit; its exit status if it did.
fn exits_within(child: &mut Reaped, limit: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if let Some(status) = child.0.try_wait().expect("polling the child") {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

#[test]
fn a_node_whose_named_parent_has_gone_stops_at_once() {
    // this test process is the child's parent; the one named is not (this test's own parent)
    let mut sim = serving_sim("gone", std::os::unix::process::parent_id());
    let status = exits_within(&mut sim, Duration::from_secs(20));
    if status.is_none() {
        // its stderr ends only with it
        let _ = sim.0.kill();
        let _ = sim.0.wait();
    }
    let mut err = String::new();
    if let Some(mut e) = sim.0.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    let status = status.unwrap_or_else(|| panic!("dem-sim still running after 20 s: {err}"));
    assert!(err.contains("has gone"), "{status}: {err}");
}

#[test]
fn a_node_whose_named_parent_is_its_parent_keeps_running() {
    let mut sim = serving_sim("here", std::process::id());
    assert_eq!(exits_within(&mut sim, Duration::from_secs(2)), None);
}
