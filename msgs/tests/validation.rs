//! Layouts, validation errors, names, and the types on a real iceoryx2 service.

mod common;

use std::mem::{size_of, size_of_val};

use common::*;
use dem_msgs::NodeState; // iceoryx2's prelude has a NodeState too
use dem_msgs::*;
use iceoryx2::prelude::{
    AllocationStrategy, LogLevel, NodeBuilder, ZeroCopySend, local, set_log_level,
};

// ---- padding-free layouts ----

/// Destructures a default value exhaustively (so a new field cannot be forgotten) and checks
/// the size of the type is the sum of the sizes of its fields.
macro_rules! assert_padding_free {
    ($ty:ident { $($field:ident),* $(,)? }) => {{
        let $ty { $($field),* } = <$ty as Default>::default();
        let sum = 0 $(+ size_of_val(&$field))*;
        assert_eq!(size_of::<$ty>(), sum, concat!(stringify!($ty), " has padding"));
        sum
    }};
}

#[test]
fn header_is_padding_free() {
    assert_eq!(
        assert_padding_free!(Header {
            stamp_ns,
            step,
            time
        }),
        24
    );
}

#[test]
fn cell_state_is_padding_free() {
    let n = assert_padding_free!(CellState {
        header,
        cell_matrix,
        stress,
        strain,
        log_strain,
        velocity_gradient,
        max_unbalanced_force,
        max_unbalanced_torque,
        kinetic_energy,
        elastic_energy,
        coordination,
        coordination_non_rattlers,
        solid_fraction,
        particles,
        contacts,
    });
    assert_eq!(n, 224);
}

#[test]
fn servo_command_is_padding_free() {
    let n = assert_padding_free!(ServoCommand {
        header,
        sequence,
        law,
        modes,
        _reserved,
        targets,
        strain_rate,
        velocity_gradient,
        law_state,
    });
    assert_eq!(n, 176);
}

#[test]
fn servo_input_is_padding_free() {
    let n = assert_padding_free!(ServoInput {
        header,
        period,
        stress,
        targets,
        handover_state,
        sequence,
        modes,
        handover_valid,
        _reserved,
        handover_law,
    });
    assert_eq!(n, 152);
}

#[test]
fn particle_record_is_padding_free() {
    let n = assert_padding_free!(ParticleRecord {
        x,
        y,
        vx,
        vy,
        omega,
        radius,
        mass,
        fx,
        fy,
        torque,
    });
    assert_eq!(n, 80);
}

#[test]
fn contact_record_is_padding_free() {
    let n = assert_padding_free!(ContactRecord {
        i,
        j,
        shift,
        branch,
        normal_force,
        tangential_force,
        overlap,
        sliding,
        _reserved,
    });
    assert_eq!(n, 64);
}

#[test]
fn snapshot_header_is_padding_free() {
    let n = assert_padding_free!(SnapshotHeader {
        header,
        cell_matrix,
        count,
        kind,
    });
    assert_eq!(n, 64);
}

#[test]
fn job_request_is_padding_free() {
    let n = assert_padding_free!(JobRequest {
        job_id,
        kind,
        spec_len,
        spec,
    });
    assert_eq!(n, 4112);
}

#[test]
fn job_progress_is_padding_free() {
    let n = assert_padding_free!(JobProgress {
        job_id,
        header,
        fraction,
        steps_done,
        message,
    });
    assert_eq!(n, 176);
}

#[test]
fn job_result_is_padding_free() {
    let n = assert_padding_free!(JobResult {
        job_id,
        header,
        status,
        detail_len,
        detail,
    });
    assert_eq!(n, 4136);
}

#[test]
fn node_state_is_padding_free() {
    let n = assert_padding_free!(NodeState {
        stamp_ns,
        sequence,
        pid,
        lifecycle,
        _reserved,
        node_name,
    });
    assert_eq!(n, 88);
}

#[test]
fn event_is_padding_free() {
    let n = assert_padding_free!(Event {
        header,
        severity,
        _reserved,
        code,
        text,
    });
    assert_eq!(n, 288);
}

#[test]
fn lifecycle_command_is_padding_free() {
    let n = assert_padding_free!(LifecycleCommand {
        header,
        node_name,
        transition,
        _reserved,
        at_step,
        sequence,
    });
    assert_eq!(n, 112);
}

#[test]
fn setpoint_command_is_padding_free() {
    let n = assert_padding_free!(SetpointCommand {
        header,
        targets,
        at_step,
        sequence,
        modes,
        _reserved,
    });
    assert_eq!(n, 72);
}

#[test]
fn setpoint_command_refuses_bad_fields() {
    let mut m = setpoint_command();
    m.validate().unwrap();
    m.targets[1] = f64::NAN;
    let e = m.validate().unwrap_err().to_string();
    assert!(e.contains("SetpointCommand.targets"), "{e}");
    let mut m = setpoint_command();
    m.modes[2] = 7;
    let e = m.validate().unwrap_err().to_string();
    assert!(e.contains("SetpointCommand.modes[2]"), "{e}");
    let mut m = setpoint_command();
    m._reserved[0] = 1;
    assert!(m.validate().is_err());
}

#[test]
fn iceoryx2_type_names_are_the_ros_type_names() {
    fn same<T: ZeroCopySend + RosMessage>() {
        // SAFETY: type_name only returns the literal given in #[type_name(...)].
        let iox = unsafe { <T as ZeroCopySend>::type_name() };
        assert_eq!(iox, T::TYPE_NAME);
    }
    same::<Header>();
    same::<CellState>();
    same::<ServoCommand>();
    same::<ServoInput>();
    same::<ParticleRecord>();
    same::<ContactRecord>();
    same::<SnapshotHeader>();
    same::<JobRequest>();
    same::<JobProgress>();
    same::<JobResult>();
    same::<NodeState>();
    same::<Event>();
    same::<LifecycleCommand>();
    same::<SetpointCommand>();
}

// ---- validation ----

fn field_err(r: Result<(), MsgError>) -> (String, String) {
    match r {
        Err(e @ MsgError::Field { .. }) => {
            let text = e.to_string();
            (e.field_path().unwrap_or_default().to_string(), text)
        }
        other => panic!("expected a field error, got {other:?}"),
    }
}

#[test]
fn samples_are_valid() {
    header().validate().unwrap();
    cell_state().validate().unwrap();
    servo_command().validate().unwrap();
    servo_input().validate().unwrap();
    particle(0).validate().unwrap();
    contact(0).validate().unwrap();
    snapshot_header().validate().unwrap();
    particle_snapshot().validate().unwrap();
    contact_snapshot().validate().unwrap();
    job_request().validate().unwrap();
    job_progress().validate().unwrap();
    job_result().validate().unwrap();
    node_state().validate().unwrap();
    event().validate().unwrap();
    lifecycle_command().validate().unwrap();
}

#[test]
fn every_float_of_cell_state_must_be_finite() {
    type Setter = fn(&mut CellState, f64);
    let cases: &[(&str, Setter)] = &[
        ("header.time", |m, v| m.header.time = v),
        ("cell_matrix[2]", |m, v| m.cell_matrix[2] = v),
        ("stress[0]", |m, v| m.stress[0] = v),
        ("stress[2]", |m, v| m.stress[2] = v),
        ("strain[1]", |m, v| m.strain[1] = v),
        ("log_strain[2]", |m, v| m.log_strain[2] = v),
        ("velocity_gradient[3]", |m, v| m.velocity_gradient[3] = v),
        ("max_unbalanced_force", |m, v| m.max_unbalanced_force = v),
        ("max_unbalanced_torque", |m, v| m.max_unbalanced_torque = v),
        ("kinetic_energy", |m, v| m.kinetic_energy = v),
        ("elastic_energy", |m, v| m.elastic_energy = v),
        ("coordination", |m, v| m.coordination = v),
        ("coordination_non_rattlers", |m, v| {
            m.coordination_non_rattlers = v
        }),
        ("solid_fraction", |m, v| m.solid_fraction = v),
    ];
    for (field, set) in cases {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut m = cell_state();
            set(&mut m, bad);
            let (path, text) = field_err(m.validate());
            assert_eq!(&path, field, "{text}");
            assert!(text.starts_with(&format!("CellState.{field}: ")), "{text}");
            assert!(text.contains("not finite"), "{text}");
        }
    }
}

#[test]
fn cell_state_ranges() {
    let mut m = cell_state();
    m.kinetic_energy = -1e-9;
    let (path, text) = field_err(m.validate());
    assert_eq!(path, "kinetic_energy");
    assert!(text.contains(">= 0"), "{text}");
    let mut m = cell_state();
    m.solid_fraction = 1.01;
    let (_, text) = field_err(m.validate());
    assert!(text.contains("0..=1"), "{text}");
    let mut m = cell_state();
    m.cell_matrix = [1.0, 2.0, 2.0, 1.0];
    let (path, text) = field_err(m.validate());
    assert_eq!(path, "cell_matrix");
    assert!(text.contains("determinant"), "{text}");
}

#[test]
fn unknown_codes_are_refused() {
    let mut c = servo_command();
    c.modes[1] = 2;
    let (path, text) = field_err(c.validate());
    assert_eq!(path, "modes[1]");
    assert!(
        text.contains("ServoMode") && text.contains("0 = StrainRate"),
        "{text}"
    );

    let mut r = job_request();
    r.kind = 0;
    let (path, text) = field_err(r.validate());
    assert_eq!(path, "kind");
    assert!(text.contains("JobKind code 0"), "{text}");
    r.kind = 12;
    assert_eq!(field_err(r.validate()).0, "kind");

    let mut r = job_result();
    r.status = 99;
    let (path, text) = field_err(r.validate());
    assert_eq!(path, "status");
    assert!(text.contains("4 = NotConverged"), "{text}");

    let mut n = node_state();
    n.lifecycle = 5;
    assert_eq!(field_err(n.validate()).0, "lifecycle");

    let mut e = event();
    e.severity = 25;
    let (path, text) = field_err(e.validate());
    assert_eq!(path, "severity");
    assert!(text.contains("30 = Warn"), "{text}");

    let mut s = snapshot_header();
    s.kind = 3;
    assert_eq!(field_err(s.validate()).0, "kind");

    assert!(matches!(
        JobKind::try_from(12),
        Err(MsgError::UnknownCode(UnknownCode {
            enum_name: "JobKind",
            code: 12,
            ..
        }))
    ));
    assert_eq!(JobKind::try_from(4).unwrap(), JobKind::RunStage);
}

#[test]
fn strings_too_long_name_the_field_and_the_limit() {
    let mut c = servo_command();
    let e = c.set_law(&"a".repeat(33)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "ServoCommand.law: a string of 33 bytes does not fit; the limit is 32 bytes of UTF-8"
    );
    assert_eq!(c.law().unwrap(), "parrinello_rahman", "unchanged on error");

    let mut p = job_progress();
    let e = p.set_message(&"é".repeat(65)).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("JobProgress.message: a string of 130 bytes"),
        "{e}"
    );
    let mut n = node_state();
    let e = n.set_node_name(&"n".repeat(65)).unwrap_err();
    assert!(e.to_string().contains("limit is 64"), "{e}");
    let mut ev = event();
    let e = ev.set_text(&"t".repeat(257)).unwrap_err();
    assert!(
        e.to_string().starts_with("Event.text:") && e.to_string().contains("256"),
        "{e}"
    );
    assert!(ev.set_text_truncated(&"t".repeat(300)));
    assert_eq!(ev.text().unwrap().len(), 256);
    let e =
        JobRequest::new(1, JobKind::RunStage, &format!("\"{}\"", "a".repeat(4095))).unwrap_err();
    assert!(
        e.to_string().starts_with("JobRequest.spec:") && e.to_string().contains("4096"),
        "{e}"
    );
    let mut r = job_result();
    let e = r.set_detail(&"d".repeat(4097)).unwrap_err();
    assert!(e.to_string().starts_with("JobResult.detail:"), "{e}");
    r.set_detail_truncated(&"d".repeat(5000));
    assert_eq!(r.detail_len, 4096);
    r.validate().unwrap();
    let e = c.set_law("a\0b").unwrap_err();
    assert!(e.to_string().contains("NUL"), "{e}");
}

#[test]
fn length_fields_and_encodings_are_checked() {
    let mut r = job_request();
    r.spec_len = 4097;
    let (path, text) = field_err(r.validate());
    assert_eq!(path, "spec_len");
    assert!(text.contains("0..=4096"), "{text}");

    let mut r = JobRequest::new(1, JobKind::SetFriction, r#"{"mu":0.5}"#).unwrap();
    let mut raw = *r.spec.as_bytes();
    raw[3] = 0xfe;
    r.spec = ByteBuf::from_bytes(raw);
    let (path, text) = field_err(r.validate());
    assert_eq!(path, "spec");
    assert!(text.contains("UTF-8"), "{text}");

    let e = JobRequest::new(1, JobKind::SetFriction, "{mu: 0.5").unwrap_err();
    assert!(e.to_string().contains("JSON"), "{e}");

    let mut res = job_result();
    res.detail_len = 5000;
    assert_eq!(field_err(res.validate()).0, "detail_len");
    // detail may be plain text
    JobResult::new(1, header(), JobStatus::Failed, "blow-up at step 12: NaN")
        .unwrap()
        .validate()
        .unwrap();

    let mut n = node_state();
    n.node_name = NulString::from_bytes({
        let mut b = [0u8; 64];
        b[..3].copy_from_slice(&[b'a', 0xc3, b'b']);
        b
    });
    let (path, text) = field_err(n.validate());
    assert_eq!(path, "node_name");
    assert!(text.contains("UTF-8"), "{text}");

    let mut n = node_state();
    n._reserved[1] = 1;
    assert_eq!(field_err(n.validate()).0, "_reserved");
}

#[test]
fn servo_command_consistency() {
    let mut c = servo_command();
    c.velocity_gradient[1] = 1.0;
    let (path, text) = field_err(c.validate());
    assert_eq!(path, "velocity_gradient");
    assert!(text.contains("-strain_rate"), "{text}");
    assert_eq!(
        ServoCommand::velocity_gradient_of([1.0, 2.0, 3.0]),
        [-1.0, -3.0, -3.0, -2.0]
    );
    let mut c = servo_command();
    c.targets[2] = f64::NAN;
    assert_eq!(field_err(c.validate()).0, "targets[2]");
    let mut c = servo_command();
    c.header.time = f64::INFINITY;
    let (path, text) = field_err(c.validate());
    assert_eq!(path, "header.time");
    assert!(text.starts_with("ServoCommand.header.time"), "{text}");
    for k in 0..3 {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut c = servo_command();
            c.law_state[k] = bad;
            let (path, text) = field_err(c.validate());
            assert_eq!(path, format!("law_state[{k}]"), "{text}");
            assert!(
                text.starts_with(&format!("ServoCommand.law_state[{k}]: ")),
                "{text}"
            );
        }
    }
}

#[test]
fn servo_input_validation() {
    type Setter = fn(&mut ServoInput, f64);
    let cases: &[(&str, Setter)] = &[
        ("header.time", |m, v| m.header.time = v),
        ("period", |m, v| m.period = v),
        ("stress[0]", |m, v| m.stress[0] = v),
        ("stress[2]", |m, v| m.stress[2] = v),
        ("targets[1]", |m, v| m.targets[1] = v),
        ("handover_state[0]", |m, v| m.handover_state[0] = v),
        ("handover_state[2]", |m, v| m.handover_state[2] = v),
    ];
    for (field, set) in cases {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut m = servo_input();
            set(&mut m, bad);
            let (path, text) = field_err(m.validate());
            assert_eq!(&path, field, "{text}");
            assert!(text.starts_with(&format!("ServoInput.{field}: ")), "{text}");
            assert!(text.contains("not finite"), "{text}");
        }
    }
    for bad in [0.0, -0.0, -1e-3] {
        let mut m = servo_input();
        m.period = bad;
        let (path, text) = field_err(m.validate());
        assert_eq!(path, "period");
        assert!(text.contains("> 0"), "{text}");
    }

    let mut m = servo_input();
    m.modes[2] = 3;
    let (path, text) = field_err(m.validate());
    assert_eq!(path, "modes[2]");
    assert!(
        text.starts_with("ServoInput.modes[2]") && text.contains("1 = Stress"),
        "{text}"
    );
    assert!(m.modes().is_err());

    let mut m = servo_input();
    m.handover_valid = 2;
    let (path, text) = field_err(m.validate());
    assert_eq!(path, "handover_valid");
    assert!(text.contains("0 or 1"), "{text}");

    let mut m = servo_input();
    m._reserved[3] = 1;
    assert_eq!(field_err(m.validate()).0, "_reserved");

    let mut m = servo_input();
    let e = m.set_handover_law(&"a".repeat(33)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "ServoInput.handover_law: a string of 33 bytes does not fit; the limit is 32 bytes of UTF-8"
    );
    let e = m.set_handover("pi\0", [1.0, 2.0, 3.0]).unwrap_err();
    assert!(e.to_string().contains("NUL"), "{e}");
    assert_eq!(m, servo_input(), "unchanged on error");
    m.handover_law = NulString::from_bytes({
        let mut b = [0u8; 32];
        b[..2].copy_from_slice(&[b'p', 0xff]);
        b
    });
    let (path, text) = field_err(m.validate());
    assert_eq!(path, "handover_law");
    assert!(text.contains("UTF-8"), "{text}");

    // accessors
    let mut m = servo_input();
    assert_eq!(
        m.modes().unwrap(),
        [ServoMode::Stress, ServoMode::StrainRate, ServoMode::Stress]
    );
    assert!(m.has_handover());
    assert_eq!(m.handover_law().unwrap(), "parrinello_rahman");
    m.clear_handover();
    assert!(!m.has_handover());
    assert_eq!(m.handover_law().unwrap(), "");
    assert_eq!(m.handover_state, [0.0; 3]);
    m.validate().unwrap();
    let c = servo_command();
    m.set_handover(c.law().unwrap(), c.law_state).unwrap();
    assert_eq!(m, servo_input());
}

#[test]
fn records_and_snapshots() {
    let mut p = particle(1);
    p.radius = 0.0;
    assert!(field_err(p.validate()).1.contains("> 0"));
    let mut p = particle(1);
    p.vy = f64::NAN;
    assert_eq!(field_err(p.validate()).0, "vy");

    let mut c = contact(1);
    c.j = c.i;
    c.shift = [0, 0];
    assert_eq!(field_err(c.validate()).0, "j");
    c.shift = [1, 0];
    c.validate().unwrap(); // a disk touching its own image is fine
    let mut c = contact(1);
    c.sliding = 2;
    assert_eq!(field_err(c.validate()).0, "sliding");
    let mut c = contact(1);
    c.overlap = -1e-3;
    assert_eq!(field_err(c.validate()).0, "overlap");
    let mut c = contact(1);
    c._reserved[6] = 9;
    assert_eq!(field_err(c.validate()).0, "_reserved");

    let mut s = particle_snapshot();
    s.particles[2].mass = -1.0;
    let (path, text) = field_err(s.validate());
    assert_eq!(path, "particles[2].mass");
    assert!(
        text.starts_with("ParticleSnapshot.particles[2].mass"),
        "{text}"
    );

    let mut s = particle_snapshot();
    s.particles.pop();
    let (path, text) = field_err(s.validate());
    assert_eq!(path, "header.count");
    assert!(text.contains("count 3 but the slice has 2"), "{text}");

    let mut s = particle_snapshot();
    s.header.header.time = f64::NAN;
    assert_eq!(field_err(s.validate()).0, "header.header.time");

    // shared-memory receivers check the user header against the slice
    let h = SnapshotHeader::new(header(), cell_matrix(), SnapshotKind::Contacts, 4);
    let contacts: Vec<_> = (0..4).map(contact).collect();
    h.validate_contacts(&contacts).unwrap();
    let (path, text) = field_err(h.validate_particles(&[particle(0); 4]));
    assert_eq!(path, "kind");
    assert!(text.contains("1 = Particles"), "{text}");
}

#[test]
fn progress_fraction_range() {
    let mut p = job_progress();
    p.fraction = 1.5;
    let (path, text) = field_err(p.validate());
    assert_eq!(path, "fraction");
    assert!(text.contains("0..=1"), "{text}");
    p.fraction = f64::NAN;
    assert!(field_err(p.validate()).1.contains("not finite"));
}

#[test]
fn lifecycle_command_validation() {
    let m = lifecycle_command();
    assert_eq!(
        m.transition().unwrap(),
        LifecycleTransition::DeactivateAtStep
    );
    assert_eq!(m.node_name().unwrap(), "servo_a");

    let mut m = lifecycle_command();
    m.transition = 0;
    let (path, text) = field_err(m.validate());
    assert_eq!(path, "transition");
    assert!(
        text.starts_with("LifecycleCommand.transition")
            && text.contains("1 = DeactivateAtStep")
            && text.contains("2 = Shutdown"),
        "{text}"
    );
    m.transition = 3;
    assert_eq!(field_err(m.validate()).0, "transition");

    let mut m = lifecycle_command();
    m._reserved[6] = 1;
    assert_eq!(field_err(m.validate()).0, "_reserved");

    let mut m = lifecycle_command();
    m.header.time = f64::NAN;
    let (path, text) = field_err(m.validate());
    assert_eq!(path, "header.time");
    assert!(text.starts_with("LifecycleCommand.header.time"), "{text}");

    let mut m = lifecycle_command();
    let e = m.set_node_name(&"n".repeat(65)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "LifecycleCommand.node_name: a string of 65 bytes does not fit; the limit is 64 bytes of UTF-8"
    );
    let e = m.set_node_name("").unwrap_err();
    assert!(e.to_string().contains("1 to 64 bytes"), "{e}");
    assert!(m.set_node_name("a\0b").is_err());
    assert_eq!(m, lifecycle_command(), "unchanged on error");
    m.set_node_name(&"n".repeat(64)).unwrap();
    m.validate().unwrap();

    let mut m = lifecycle_command();
    m.node_name = NulString::empty();
    assert_eq!(field_err(m.validate()).0, "node_name");
    m.node_name = NulString::from_bytes({
        let mut b = [0u8; 64];
        b[..2].copy_from_slice(&[b's', 0xff]);
        b
    });
    let (path, text) = field_err(m.validate());
    assert_eq!(path, "node_name");
    assert!(text.contains("UTF-8"), "{text}");

    let e = LifecycleCommand::new(header(), "", LifecycleTransition::Shutdown, 0, 1).unwrap_err();
    assert_eq!(e.field_path(), Some("node_name"));
    assert_eq!(
        topic("run_1", topics::SERVO_LIFECYCLE).unwrap(),
        "/dem/run_1/servo_lifecycle"
    );
}

// ---- names ----

#[test]
fn topic_names() {
    assert_eq!(
        topic("run_1", "cell_state").unwrap(),
        "/dem/run_1/cell_state"
    );
    assert_eq!(
        topic("A4b", topics::SERVO_COMMAND).unwrap(),
        "/dem/A4b/servo_command"
    );
    assert_eq!(
        topic("A4b", topics::SERVO_INPUT).unwrap(),
        "/dem/A4b/servo_input"
    );
    assert_eq!(
        topic("r", "sim_0/cell_state").unwrap(),
        "/dem/r/sim_0/cell_state"
    );
    assert_eq!(
        service_name("run_1", "cell_state").unwrap().as_str(),
        topic("run_1", "cell_state").unwrap()
    );

    let bad: &[(&str, &str, &str, &str)] = &[
        ("", "cell_state", "run id", "empty"),
        ("1run", "cell_state", "run id", "digit"),
        ("run__1", "cell_state", "run id", "double underscore"),
        ("run-1", "cell_state", "run id", "'-'"),
        ("run 1", "cell_state", "run id", "' '"),
        ("rün", "cell_state", "run id", "'ü'"),
        ("run", "", "topic name", "empty"),
        ("run", "cell/", "topic name", "empty"),
        ("run", "/cell", "topic name", "empty"),
        ("run", "9cell", "topic name", "digit"),
        ("run", "cell__state", "topic name", "double underscore"),
        ("run", "cell.state", "topic name", "'.'"),
    ];
    for (run, name, role, reason) in bad {
        let e = topic(run, name).unwrap_err();
        let text = e.to_string();
        match &e {
            MsgError::Name { role: r, token, .. } => {
                assert_eq!(r, role, "{text}");
                assert!(
                    run.contains(token.as_str()) || name.contains(token.as_str()),
                    "{text}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert!(text.contains(reason), "{run:?} {name:?}: {text}");
        assert!(service_name(run, name).is_err());
    }
    let e = topic("run", "sim_0/bad__name").unwrap_err();
    assert!(e.to_string().contains("\"bad__name\""), "{e}");
    let long = "a".repeat(250);
    assert!(
        topic("run", &long)
            .unwrap_err()
            .to_string()
            .contains("at most")
    );
}

// ---- the types on real iceoryx2 services (process-local, no shared memory needed) ----

#[test]
fn payloads_travel_over_iceoryx2() -> Result<(), Box<dyn std::error::Error>> {
    set_log_level(LogLevel::Error);
    let node = NodeBuilder::new().create::<local::Service>()?;

    let service = node
        .service_builder(&service_name("msgs_test", topics::CELL_STATE)?)
        .publish_subscribe::<CellState>()
        .open_or_create()?;
    let publisher = service.publisher_builder().create()?;
    let subscriber = service.subscriber_builder().create()?;
    publisher
        .loan_uninit()?
        .write_payload(cell_state())
        .send()?;
    let sample = subscriber.receive()?.ok_or("no cell state")?;
    assert_eq!(*sample.payload(), cell_state());
    sample.payload().validate()?;

    let service = node
        .service_builder(&service_name("msgs_test", topics::SERVO_INPUT)?)
        .publish_subscribe::<ServoInput>()
        .open_or_create()?;
    let publisher = service.publisher_builder().create()?;
    let subscriber = service.subscriber_builder().create()?;
    publisher
        .loan_uninit()?
        .write_payload(servo_input())
        .send()?;
    let sample = subscriber.receive()?.ok_or("no servo input")?;
    assert_eq!(*sample.payload(), servo_input());
    sample.payload().validate()?;

    let service = node
        .service_builder(&service_name("msgs_test", topics::PARTICLES)?)
        .publish_subscribe::<[ParticleRecord]>()
        .user_header::<SnapshotHeader>()
        .open_or_create()?;
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(4)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()?;
    let subscriber = service.subscriber_builder().create()?;
    let n = 37;
    let mut sample = publisher.loan_slice_uninit(n)?;
    *sample.user_header_mut() =
        SnapshotHeader::new(header(), cell_matrix(), SnapshotKind::Particles, n as u32);
    sample.write_from_fn(particle).send()?;
    let got = subscriber.receive()?.ok_or("no snapshot")?;
    got.user_header().validate_particles(got.payload())?;
    assert_eq!(got.payload().len(), n);
    assert_eq!(got.payload()[36], particle(36));

    let service = node
        .service_builder(&service_name("msgs_test", topics::JOB_REQUEST)?)
        .publish_subscribe::<JobRequest>()
        .open_or_create()?;
    let publisher = service.publisher_builder().create()?;
    let subscriber = service.subscriber_builder().create()?;
    publisher
        .loan_uninit()?
        .write_payload(job_request())
        .send()?;
    let got = subscriber.receive()?.ok_or("no job")?;
    assert_eq!(got.payload().spec()?, job_request().spec()?);

    let service = node
        .service_builder(&service_name("msgs_test", topics::SERVO_LIFECYCLE)?)
        .publish_subscribe::<LifecycleCommand>()
        .open_or_create()?;
    let publisher = service.publisher_builder().create()?;
    let subscriber = service.subscriber_builder().create()?;
    publisher
        .loan_uninit()?
        .write_payload(lifecycle_command())
        .send()?;
    let got = subscriber.receive()?.ok_or("no lifecycle command")?;
    got.payload().validate()?;
    assert_eq!(*got.payload(), lifecycle_command());
    Ok(())
}
