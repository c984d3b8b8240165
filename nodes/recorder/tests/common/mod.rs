//! Sample messages, unique names and scratch folders shared by the tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use dem_msgs::*;

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A run id no other test (or test process) uses.
pub fn unique_run(tag: &str) -> String {
    format!(
        "rec_{tag}_{}_{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// A fresh, empty scratch folder under the target dir.
pub fn scratch(tag: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!(
        "dem-recorder-{tag}-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("creating a scratch folder");
    dir
}

pub const T0: u64 = 1_765_000_000_000_000_000;

pub fn header(k: u64) -> Header {
    Header {
        stamp_ns: T0 + 1_000_000 * k,
        step: 1000 + 10 * k,
        time: 0.25 * k as f64 + 1e-3,
    }
}

pub fn cell_state(k: u64) -> CellState {
    let x = k as f64;
    CellState {
        header: header(k),
        cell_matrix: [31.25 + 1e-3 * x, 0.125, -0.0625, 29.75 - 1e-3 * x],
        stress: [1.0001 + x * 1e-6, 1.25e-1, -3.5e-6 * x],
        strain: [-1.5e-3, 2.0e-2 * x, 7.0e-5],
        log_strain: [-1.4e-3, 2.02e-2, -0.0],
        velocity_gradient: [1.0e-5, -2.0e-7, -2.0e-7, -1.0e-4 * x],
        max_unbalanced_force: 3.2e-5 / (1.0 + x),
        max_unbalanced_torque: 5e-324,
        kinetic_energy: 4.5e-9,
        elastic_energy: 0.0125 + x,
        coordination: 4.07,
        coordination_non_rattlers: 4.12,
        solid_fraction: 0.8213,
        particles: 5600,
        contacts: 11_390 + k as u32,
    }
}

pub fn servo_command(k: u64) -> ServoCommand {
    let mut c = ServoCommand {
        header: header(k),
        sequence: k,
        targets: [1.0, 1e-4, 0.0],
        law_state: [-2.5e-6, 1e-4 * k as f64, 3e-9],
        ..ServoCommand::default()
    };
    c.set_law(if k.is_multiple_of(2) {
        "pi"
    } else {
        "parrinello_rahman"
    })
    .expect("law name");
    c.set_modes([ServoMode::Stress, ServoMode::StrainRate, ServoMode::Stress]);
    c.set_strain_rate([-2.5e-6 * k as f64, 1e-4, 3e-9]);
    c
}

pub fn servo_input(k: u64) -> ServoInput {
    let mut m = ServoInput {
        header: header(k),
        period: 0.05,
        stress: [0.9987, 1.25e-1 * k as f64, -3.5e-6],
        targets: [1.0, 1e-4, 0.0],
        sequence: k,
        ..ServoInput::default()
    };
    m.set_modes([ServoMode::Stress, ServoMode::StrainRate, ServoMode::Stress]);
    if !k.is_multiple_of(3) {
        m.set_handover("pi", [-2.5e-6, 1e-4, 3e-9])
            .expect("handover");
    }
    m
}

pub fn event(k: u64) -> Event {
    Event::new(
        header(k),
        Severity::Warn,
        Event::CODE_SERVO_LOST,
        &format!("servo lost at step {}; pausing — π", 1000 + k),
    )
    .expect("event")
}

pub fn node_state(k: u64) -> NodeState {
    let mut n = NodeState {
        stamp_ns: T0 + 1_000_000 * k + 7,
        sequence: k,
        pid: 31_337,
        lifecycle: Lifecycle::Active.code(),
        ..NodeState::default()
    };
    n.set_node_name("sim_0").expect("node name");
    n
}

pub fn job_request(k: u64) -> JobRequest {
    JobRequest::new(
        42 + k,
        JobKind::RunStage,
        &format!(r#"{{"stage":"probe","k":{k},"name":"A4 — π/4"}}"#),
    )
    .expect("job request")
}

pub fn job_progress(k: u64) -> JobProgress {
    let mut p = JobProgress {
        job_id: 42,
        header: header(k),
        fraction: (k % 8) as f64 / 8.0,
        steps_done: 150_000 + k,
        ..JobProgress::default()
    };
    p.set_message(&format!("biaxial: eps22 = {k} %"))
        .expect("message");
    p
}

pub fn job_result(k: u64) -> JobResult {
    JobResult::new(
        42 + k,
        header(k),
        JobStatus::NotConverged,
        &format!(r#"{{"error":"equilibrium not reached","k":{k}}}"#),
    )
    .expect("job result")
}

pub fn lifecycle_command(k: u64) -> LifecycleCommand {
    LifecycleCommand::new(
        header(k),
        "servo_a",
        LifecycleTransition::DeactivateAtStep,
        4_000_050_017 + k,
        k,
    )
    .expect("lifecycle command")
}

pub fn particle_snapshot(k: u64) -> ParticleSnapshot {
    let particles = (0..3)
        .map(|i| {
            let i = i as f64;
            ParticleRecord {
                x: 1.5 + i,
                y: -2.25 + 0.5 * i,
                vx: 1e-3 * i,
                vy: -2e-4,
                omega: 0.01 - i * 1e-3,
                radius: 0.35 + 0.01 * i,
                mass: 0.4 + 0.02 * i,
                fx: -0.3,
                fy: 0.7 * i,
                torque: 1e-3,
            }
        })
        .collect();
    ParticleSnapshot::new(header(k), [31.25, 0.125, -0.0625, 29.75], particles).expect("snapshot")
}

/// The bytes of a padding-free repr(C) message.
pub fn bytes_of<T: Copy>(m: &T) -> Vec<u8> {
    // SAFETY: the dem_msgs types are repr(C) without padding: every byte is initialised.
    unsafe {
        std::slice::from_raw_parts((m as *const T).cast::<u8>(), std::mem::size_of::<T>()).to_vec()
    }
}
