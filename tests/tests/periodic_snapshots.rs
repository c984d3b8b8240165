//! Periodic snapshots: `dem-sim --snapshot-every N` publishes the particles and the contact
//! network every N control periods while someone subscribes, and `dem-recorder` given the
//! `particles,contacts` topics records them at that rate, each one the state at its boundary.

use std::time::{Duration, Instant};

use dem_msgs::{ContactSnapshot, ParticleSnapshot};
use dem_recorder::{AnyMessage, McapReader};
use dem_sim::checkpoint;
use dem_sim::programme::{LAB_CHECKPOINT, Lab};
use dem_tests::{Child, node_binary};
use iceoryx2::service::port_factory::PortFactory as _;

fn fixture() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../nodes/sim/tests/fixtures/a4_400.lab.json")
}

#[test]
fn snapshots_are_published_and_recorded_every_n_periods() {
    let run = format!("snapshots_{}", std::process::id());
    let dir = std::env::temp_dir().join(&run);
    std::fs::create_dir_all(&dir).unwrap();
    let mcap = dir.join("run.mcap");
    let lab: Lab = checkpoint::load(&fixture(), LAB_CHECKPOINT).unwrap();
    let (start, period, n) = (lab.sim.step, lab.control_period, lab.sim.particles.s.len());
    let mut recorder = Child::spawn(
        &node_binary("dem-recorder"),
        &[
            "--run",
            &run,
            "--out",
            mcap.to_str().unwrap(),
            "--topics",
            "cell_state,particles,contacts",
            "--flush-ms",
            "100",
        ],
    );
    // the simulator builds snapshots only for subscribers: wait for the recorder's
    let node = dem_bus::ports::node(&format!("probe_{run}")).unwrap();
    let service = dem_bus::ports::slice_pubsub::<dem_msgs::ParticleRecord>(
        &node,
        &run,
        dem_msgs::topics::PARTICLES,
    )
    .unwrap();
    let t0 = Instant::now();
    while service.dynamic_config().number_of_subscribers() == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "recorder never subscribed"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let (every, periods) = (50u64, 500u64);
    let sim = Child::spawn(
        &node_binary("dem-sim"),
        &[
            "--run",
            &run,
            "--checkpoint",
            fixture().to_str().unwrap(),
            "--periods",
            &periods.to_string(),
            "--snapshot-every",
            &every.to_string(),
            "--compose-servo",
            "--servo-modulus",
            "5000",
            "--servo-relax-time",
            "0.2",
            "--servo-max-rate",
            "0.005",
        ],
    );
    let (ok, out) = sim.finish(Duration::from_secs(120));
    assert!(ok, "dem-sim failed: {out}");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["snapshots_published"], periods / every, "{summary}");
    std::thread::sleep(Duration::from_millis(300));
    recorder.terminate(Duration::from_secs(10));
    let rec = McapReader::open(&mcap).unwrap().read().unwrap();
    let particles: Vec<&ParticleSnapshot> = rec
        .messages
        .iter()
        .filter_map(|m| match &m.message {
            AnyMessage::ParticleSnapshot(p) => Some(p),
            _ => None,
        })
        .collect();
    let contacts: Vec<&ContactSnapshot> = rec
        .messages
        .iter()
        .filter_map(|m| match &m.message {
            AnyMessage::ContactSnapshot(c) => Some(c),
            _ => None,
        })
        .collect();
    assert_eq!(
        particles.len() as u64,
        periods / every,
        "particle snapshots"
    );
    assert_eq!(contacts.len() as u64, periods / every, "contact snapshots");
    for (k, p) in particles.iter().enumerate() {
        let step = start + (k as u64 + 1) * every * period;
        assert_eq!(p.header.header.step, step, "snapshot {k}");
        assert_eq!(p.particles.len(), n, "snapshot {k}");
        assert_eq!(contacts[k].header.header.step, step, "contacts {k}");
        assert!(!contacts[k].contacts.is_empty(), "contacts {k}");
    }
    // the last one is the final state of the run
    let last = particles.last().unwrap();
    assert_eq!(last.header.header.step, summary["steps"].as_u64().unwrap());
    let _ = std::fs::remove_dir_all(&dir);
}
