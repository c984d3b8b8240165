//! Sample messages and proptest strategies shared by the integration tests.
#![allow(dead_code)]

use dem_msgs::*;
use proptest::prelude::*;

// ---- fixed, non-trivial samples ----

pub fn header() -> Header {
    Header {
        stamp_ns: 1_765_000_000_123_456_789,
        step: 4_000_000_017,
        time: 1234.5678,
    }
}

pub fn cell_matrix() -> [f64; 4] {
    [31.25, 0.125, -0.0625, 29.75]
}

pub fn cell_state() -> CellState {
    CellState {
        header: header(),
        cell_matrix: cell_matrix(),
        stress: [1.0001, 1.25e-1, -3.5e-6],
        strain: [-1.5e-3, 2.0e-2, 7.0e-5],
        log_strain: [-1.4e-3, 2.02e-2, 6.9e-5],
        velocity_gradient: [1.0e-5, -2.0e-7, -2.0e-7, -1.0e-4],
        max_unbalanced_force: 3.2e-5,
        max_unbalanced_torque: 1.1e-6,
        kinetic_energy: 4.5e-9,
        elastic_energy: 0.0125,
        coordination: 4.07,
        coordination_non_rattlers: 4.12,
        solid_fraction: 0.8213,
        particles: 5600,
        contacts: 11_390,
    }
}

pub fn servo_command() -> ServoCommand {
    let mut c = ServoCommand {
        header: header(),
        sequence: 77,
        targets: [1.0, 1e-4, 0.0],
        law_state: [-2.5e-6, 1e-4, 3e-9],
        ..ServoCommand::default()
    };
    c.set_law("parrinello_rahman").unwrap();
    c.set_modes([ServoMode::Stress, ServoMode::StrainRate, ServoMode::Stress]);
    c.set_strain_rate([-2.5e-6, 1e-4, 3e-9]);
    c
}

pub fn servo_input() -> ServoInput {
    let mut m = ServoInput {
        header: header(),
        period: 0.05,
        stress: [0.9987, 1.25e-1, -3.5e-6],
        targets: [1.0, 1e-4, 0.0],
        sequence: 78,
        ..ServoInput::default()
    };
    m.set_modes([ServoMode::Stress, ServoMode::StrainRate, ServoMode::Stress]);
    m.set_handover("parrinello_rahman", [-2.5e-6, 1e-4, 3e-9])
        .unwrap();
    m
}

pub fn particle(k: usize) -> ParticleRecord {
    let k = k as f64;
    ParticleRecord {
        x: 1.5 + k,
        y: -2.25 + 0.5 * k,
        vx: 1e-3 * k,
        vy: -2e-4,
        omega: 0.01 - k * 1e-3,
        radius: 0.35 + 0.01 * k,
        mass: 0.4 + 0.02 * k,
        fx: -0.3,
        fy: 0.7 * k,
        torque: 1e-3,
    }
}

pub fn contact(k: u32) -> ContactRecord {
    ContactRecord {
        i: k,
        j: k + 3,
        shift: [0, -1],
        branch: [0.7, -0.31],
        normal_force: 0.9 + f64::from(k),
        tangential_force: -0.27,
        overlap: 1.5e-4,
        sliding: u8::from(k % 2 == 1),
        _reserved: [0; 7],
    }
}

pub fn snapshot_header() -> SnapshotHeader {
    SnapshotHeader::new(header(), cell_matrix(), SnapshotKind::Particles, 3)
}

pub fn particle_snapshot() -> ParticleSnapshot {
    ParticleSnapshot::new(header(), cell_matrix(), (0..3).map(particle).collect()).unwrap()
}

pub fn contact_snapshot() -> ContactSnapshot {
    ContactSnapshot::new(header(), cell_matrix(), (0..4).map(contact).collect()).unwrap()
}

pub fn job_request() -> JobRequest {
    JobRequest::new(
        42,
        JobKind::RunStage,
        r#"{"stage":"probe","direction_deg":135.0,"amplitude":1e-5,"name":"A4 — π/4"}"#,
    )
    .unwrap()
}

pub fn job_progress() -> JobProgress {
    let mut p = JobProgress {
        job_id: 42,
        header: header(),
        fraction: 0.375,
        steps_done: 150_000,
        ..JobProgress::default()
    };
    p.set_message("biaxial: eps22 = 0.75 %, q/p = 0.41")
        .unwrap();
    p
}

pub fn job_result() -> JobResult {
    JobResult::new(
        42,
        header(),
        JobStatus::NotConverged,
        r#"{"error":"equilibrium not reached","force":3.1e-3}"#,
    )
    .unwrap()
}

pub fn node_state() -> NodeState {
    let mut n = NodeState {
        stamp_ns: 1_765_000_000_999_000_000,
        sequence: 9,
        pid: 31_337,
        lifecycle: Lifecycle::Active.code(),
        ..NodeState::default()
    };
    n.set_node_name("sim_0").unwrap();
    n
}

pub fn event() -> Event {
    Event::new(
        header(),
        Severity::Warn,
        Event::CODE_SERVO_LOST,
        "servo lost at step 4000000017; pausing",
    )
    .unwrap()
}

pub fn lifecycle_command() -> LifecycleCommand {
    LifecycleCommand::new(
        header(),
        "servo_a",
        LifecycleTransition::DeactivateAtStep,
        4_000_050_017,
        3,
    )
    .unwrap()
}

pub fn setpoint_command() -> SetpointCommand {
    SetpointCommand::new(
        header(),
        [ServoMode::Stress, ServoMode::StrainRate, ServoMode::Stress],
        [1.25, -3.5e-5, 0.0],
        4_000_060_017,
        9,
    )
}

// ---- strategies of valid messages ----

pub fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e6..1e6f64,
        prop::num::f64::NORMAL,
        prop::num::f64::SUBNORMAL,
        Just(0.0),
        Just(-0.0),
    ]
}

pub fn non_negative() -> impl Strategy<Value = f64> {
    prop_oneof![
        0.0..1e6f64,
        prop::num::f64::NORMAL.prop_map(f64::abs),
        Just(0.0)
    ]
}

pub fn positive() -> impl Strategy<Value = f64> {
    prop_oneof![1e-9..1e6f64, prop::num::f64::NORMAL.prop_map(f64::abs)]
}

pub fn unit() -> impl Strategy<Value = f64> {
    prop_oneof![0.0..=1.0f64, Just(0.0), Just(1.0)]
}

pub fn cell() -> impl Strategy<Value = [f64; 4]> {
    (1.0..1e3f64, -0.9..0.9f64, -0.9..0.9f64, 1.0..1e3f64).prop_map(|(a, b, c, d)| [a, b, c, d])
}

/// Unicode text without NUL of at most `max_bytes` bytes.
pub fn text(max_bytes: usize) -> impl Strategy<Value = String> {
    prop::collection::vec(
        any::<char>().prop_filter("no NUL", |c| *c != '\0'),
        0..=max_bytes / 4,
    )
    .prop_map(String::from_iter)
}

pub fn arb_header() -> impl Strategy<Value = Header> {
    (any::<u64>(), any::<u64>(), finite()).prop_map(|(stamp_ns, step, time)| Header {
        stamp_ns,
        step,
        time,
    })
}

pub fn arb_cell_state() -> impl Strategy<Value = CellState> {
    (
        (
            arb_header(),
            cell(),
            prop::array::uniform3(finite()),
            prop::array::uniform3(finite()),
            prop::array::uniform3(finite()),
            prop::array::uniform4(finite()),
        ),
        (
            prop::array::uniform6(non_negative()),
            unit(),
            any::<u32>(),
            any::<u32>(),
        ),
    )
        .prop_map(
            |((header, cell_matrix, stress, strain, log_strain, l), (nn, phi, np, nc))| CellState {
                header,
                cell_matrix,
                stress,
                strain,
                log_strain,
                velocity_gradient: l,
                max_unbalanced_force: nn[0],
                max_unbalanced_torque: nn[1],
                kinetic_energy: nn[2],
                elastic_energy: nn[3],
                coordination: nn[4],
                coordination_non_rattlers: nn[5],
                solid_fraction: phi,
                particles: np,
                contacts: nc,
            },
        )
}

pub fn arb_servo_command() -> impl Strategy<Value = ServoCommand> {
    (
        arb_header(),
        any::<u64>(),
        text(32),
        prop::array::uniform3(0u8..=1),
        prop::array::uniform3(finite()),
        prop::array::uniform3(finite()),
        prop::array::uniform3(finite()),
    )
        .prop_map(|(header, sequence, law, modes, targets, rate, law_state)| {
            let mut c = ServoCommand {
                header,
                sequence,
                modes,
                targets,
                law_state,
                ..ServoCommand::default()
            };
            c.set_law(&law).unwrap();
            c.set_strain_rate(rate);
            c
        })
}

pub fn arb_servo_input() -> impl Strategy<Value = ServoInput> {
    (
        (
            arb_header(),
            positive(),
            prop::array::uniform3(finite()),
            prop::array::uniform3(finite()),
            prop::array::uniform3(finite()),
        ),
        (
            any::<u64>(),
            prop::array::uniform3(0u8..=1),
            0u8..=1,
            text(32),
        ),
    )
        .prop_map(
            |((header, period, stress, targets, state), (sequence, modes, valid, law))| {
                let mut m = ServoInput {
                    header,
                    period,
                    stress,
                    targets,
                    handover_state: state,
                    sequence,
                    modes,
                    handover_valid: valid,
                    ..ServoInput::default()
                };
                m.set_handover_law(&law).unwrap();
                m
            },
        )
}

pub fn arb_particle() -> impl Strategy<Value = ParticleRecord> {
    (
        prop::array::uniform5(finite()),
        positive(),
        positive(),
        prop::array::uniform3(finite()),
    )
        .prop_map(|(a, radius, mass, f)| ParticleRecord {
            x: a[0],
            y: a[1],
            vx: a[2],
            vy: a[3],
            omega: a[4],
            radius,
            mass,
            fx: f[0],
            fy: f[1],
            torque: f[2],
        })
}

pub fn arb_contact() -> impl Strategy<Value = ContactRecord> {
    (
        any::<u32>(),
        any::<u32>(),
        prop::array::uniform2(any::<i32>()),
        prop::array::uniform2(finite()),
        non_negative(),
        finite(),
        non_negative(),
        0u8..=1,
    )
        .prop_filter("a real contact", |(i, j, s, b, ..)| {
            (i != j || *s != [0, 0]) && *b != [0.0, 0.0]
        })
        .prop_map(
            |(i, j, shift, branch, fnorm, ftan, overlap, sliding)| ContactRecord {
                i,
                j,
                shift,
                branch,
                normal_force: fnorm,
                tangential_force: ftan,
                overlap,
                sliding,
                _reserved: [0; 7],
            },
        )
}

pub fn arb_snapshot_header() -> impl Strategy<Value = SnapshotHeader> {
    (arb_header(), cell(), any::<u32>(), 1u32..=2).prop_map(|(header, cell_matrix, count, kind)| {
        SnapshotHeader {
            header,
            cell_matrix,
            count,
            kind,
        }
    })
}

pub fn arb_particle_snapshot() -> impl Strategy<Value = ParticleSnapshot> {
    (
        arb_header(),
        cell(),
        prop::collection::vec(arb_particle(), 0..12),
    )
        .prop_map(|(h, c, p)| ParticleSnapshot::new(h, c, p).unwrap())
}

pub fn arb_contact_snapshot() -> impl Strategy<Value = ContactSnapshot> {
    (
        arb_header(),
        cell(),
        prop::collection::vec(arb_contact(), 0..12),
    )
        .prop_map(|(h, c, p)| ContactSnapshot::new(h, c, p).unwrap())
}

pub fn json_doc() -> impl Strategy<Value = String> {
    prop_oneof![
        Just(String::new()),
        (text(1000), finite(), any::<i64>()).prop_map(|(s, x, n)| {
            serde_json::json!({"name": s, "x": x, "n": n, "list": [1, 2, 3]}).to_string()
        }),
    ]
}

pub fn arb_job_request() -> impl Strategy<Value = JobRequest> {
    (any::<u64>(), 1u32..=7, json_doc()).prop_map(|(id, kind, spec)| {
        JobRequest::new(id, JobKind::try_from(kind).unwrap(), &spec).unwrap()
    })
}

pub fn arb_job_progress() -> impl Strategy<Value = JobProgress> {
    (any::<u64>(), arb_header(), unit(), any::<u64>(), text(128)).prop_map(
        |(job_id, header, fraction, steps_done, msg)| {
            let mut p = JobProgress {
                job_id,
                header,
                fraction,
                steps_done,
                ..JobProgress::default()
            };
            p.set_message(&msg).unwrap();
            p
        },
    )
}

pub fn arb_job_result() -> impl Strategy<Value = JobResult> {
    (any::<u64>(), arb_header(), 1u32..=4, text(4096)).prop_map(|(id, h, status, detail)| {
        JobResult::new(id, h, JobStatus::try_from(status).unwrap(), &detail).unwrap()
    })
}

pub fn arb_node_state() -> impl Strategy<Value = NodeState> {
    (any::<u64>(), any::<u64>(), any::<u32>(), 0u8..=4, text(64)).prop_map(
        |(stamp_ns, sequence, pid, lifecycle, name)| {
            let mut n = NodeState {
                stamp_ns,
                sequence,
                pid,
                lifecycle,
                ..NodeState::default()
            };
            n.set_node_name(&name).unwrap();
            n
        },
    )
}

pub fn arb_event() -> impl Strategy<Value = Event> {
    (arb_header(), 1u8..=5, any::<u32>(), text(256)).prop_map(|(h, sev, code, t)| {
        Event::new(h, Severity::try_from(sev * 10).unwrap(), code, &t).unwrap()
    })
}

pub fn arb_lifecycle_command() -> impl Strategy<Value = LifecycleCommand> {
    (
        arb_header(),
        text(64).prop_filter("a non-empty name", |s| !s.is_empty()),
        1u8..=2,
        any::<u64>(),
        any::<u64>(),
    )
        .prop_map(|(h, name, transition, at_step, sequence)| {
            LifecycleCommand::new(
                h,
                &name,
                LifecycleTransition::try_from(transition).unwrap(),
                at_step,
                sequence,
            )
            .unwrap()
        })
}
