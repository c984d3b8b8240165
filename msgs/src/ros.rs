//! ROS 2 side of the messages: `.msg` definitions, MCAP `ros2msg` schemas and the CDR codec.

use byteorder::{BigEndian, ByteOrder, LittleEndian};
use cdr_encoding::CdrDeserializer;
use serde::Serialize;

use crate::check::Check;
use crate::error::{MsgError, Problem};
use crate::snapshot::{ContactSnapshot, ParticleSnapshot};
use crate::strings::NulString;
use crate::types::{
    CellState, ContactRecord, Event, Header, JobProgress, JobRequest, JobResult, LifecycleCommand,
    NodeState, ParticleRecord, ServoCommand, ServoInput, SetpointCommand, SnapshotHeader,
};
use crate::wire::{self, Dec, Decode};

/// The ROS 2 package of the messages.
pub const PACKAGE: &str = "dem_msgs";

/// Encapsulation header of a little-endian plain-CDR (XCDR1) payload: `CDR_LE`, no options.
pub const ENCAPSULATION_CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The line of 80 `=` that separates the definitions in a `ros2msg` schema.
pub const SCHEMA_SEPARATOR: &str =
    "================================================================================";

/// Every message of the package: full type name and `.msg` text.
pub const DEFINITIONS: &[(&str, &str)] = &[
    ("dem_msgs/msg/Header", include_str!("../msg/Header.msg")),
    (
        "dem_msgs/msg/CellState",
        include_str!("../msg/CellState.msg"),
    ),
    (
        "dem_msgs/msg/ServoCommand",
        include_str!("../msg/ServoCommand.msg"),
    ),
    (
        "dem_msgs/msg/ServoInput",
        include_str!("../msg/ServoInput.msg"),
    ),
    (
        "dem_msgs/msg/ParticleRecord",
        include_str!("../msg/ParticleRecord.msg"),
    ),
    (
        "dem_msgs/msg/ContactRecord",
        include_str!("../msg/ContactRecord.msg"),
    ),
    (
        "dem_msgs/msg/SnapshotHeader",
        include_str!("../msg/SnapshotHeader.msg"),
    ),
    (
        "dem_msgs/msg/ParticleSnapshot",
        include_str!("../msg/ParticleSnapshot.msg"),
    ),
    (
        "dem_msgs/msg/ContactSnapshot",
        include_str!("../msg/ContactSnapshot.msg"),
    ),
    (
        "dem_msgs/msg/JobRequest",
        include_str!("../msg/JobRequest.msg"),
    ),
    (
        "dem_msgs/msg/JobProgress",
        include_str!("../msg/JobProgress.msg"),
    ),
    (
        "dem_msgs/msg/JobResult",
        include_str!("../msg/JobResult.msg"),
    ),
    (
        "dem_msgs/msg/NodeState",
        include_str!("../msg/NodeState.msg"),
    ),
    ("dem_msgs/msg/Event", include_str!("../msg/Event.msg")),
    (
        "dem_msgs/msg/LifecycleCommand",
        include_str!("../msg/LifecycleCommand.msg"),
    ),
    (
        "dem_msgs/msg/SetpointCommand",
        include_str!("../msg/SetpointCommand.msg"),
    ),
];

/// The `.msg` text of a package type, by `dem_msgs/msg/Type` or `dem_msgs/Type`.
pub fn definition_of(type_name: &str) -> Option<&'static str> {
    let full = match type_name.strip_prefix("dem_msgs/") {
        Some(rest) if !rest.starts_with("msg/") => format!("dem_msgs/msg/{rest}"),
        _ => type_name.to_string(),
    };
    DEFINITIONS
        .iter()
        .find(|(name, _)| *name == full)
        .map(|(_, text)| *text)
}

/// A message with a ROS 2 definition and a CDR form.
pub trait RosMessage: Sized {
    /// Full ROS 2 type name, e.g. `dem_msgs/msg/CellState` (also the iceoryx2 type name of the
    /// zero-copy types).
    const TYPE_NAME: &'static str;

    /// Every package type this one nests, directly or not, each once (for [`schema_text`]).
    ///
    /// [`schema_text`]: RosMessage::schema_text
    const DEPENDENCIES: &'static [&'static str];

    /// The `.msg` definition.
    fn definition() -> &'static str;

    /// The `ros2msg` schema MCAP wants: the definition, then for each nested type a line of 80
    /// `=`, `MSG: dem_msgs/msg/Nested` and its definition.
    fn schema_text() -> String {
        let mut s = Self::definition().trim_end().to_string();
        for dep in Self::DEPENDENCIES {
            s.push('\n');
            s.push_str(SCHEMA_SEPARATOR);
            s.push_str("\nMSG: ");
            s.push_str(dep);
            s.push('\n');
            s.push_str(definition_of(dep).unwrap_or_default().trim_end());
        }
        s.push('\n');
        s
    }

    /// The CDR payload: [`ENCAPSULATION_CDR_LE`] followed by the little-endian XCDR1
    /// serialisation of the `.msg` fields. Never fails; an invalid message is encoded lossily
    /// (invalid UTF-8 replaced by U+FFFD, a length field beyond its buffer clamped) and will be
    /// refused by [`from_cdr`](RosMessage::from_cdr).
    fn to_cdr(&self) -> Vec<u8>;

    /// Decodes a CDR payload (little or big endian plain CDR; up to 3 bytes of trailing
    /// padding) and validates the message. Errors name the type and the field.
    fn from_cdr(bytes: &[u8]) -> Result<Self, MsgError>;
}

/// Serialises `value` after the encapsulation header.
fn encode<T: Serialize>(value: &T, size_hint: usize) -> Vec<u8> {
    let mut buf = Vec::with_capacity(ENCAPSULATION_CDR_LE.len() + size_hint);
    buf.extend_from_slice(&ENCAPSULATION_CDR_LE);
    // The serializer counts alignment from its own first byte, i.e. from after the
    // encapsulation header, as XCDR1 requires.
    if let Err(e) = cdr_encoding::to_writer::<T, LittleEndian, _>(&mut buf, value) {
        // Writing derived structs of numbers, fixed arrays, strings and sequences of known
        // length into a Vec has no failure path in cdr-encoding 0.11.
        unreachable!("CDR serialisation into a Vec failed: {e}");
    }
    buf
}

/// Checks the encapsulation header and decodes the body as `T`.
pub(crate) fn decode<T: Decode>(type_name: &'static str, bytes: &[u8]) -> Result<T, MsgError> {
    let payload = |problem| MsgError::Payload { type_name, problem };
    if bytes.len() < 4 {
        return Err(payload(Problem::Encapsulation {
            header: bytes.to_vec(),
            reason: "payload shorter than the 4-byte encapsulation header",
        }));
    }
    let (header, body) = bytes.split_at(4);
    if header[0] != 0 || header[1] > 1 {
        return Err(payload(Problem::Encapsulation {
            header: header.to_vec(),
            reason: "only plain CDR is supported (00 01 little endian, 00 00 big endian)",
        }));
    }
    if header[2] != 0 || header[3] > 3 {
        return Err(payload(Problem::Encapsulation {
            header: header.to_vec(),
            reason: "options must be 00 00..00 03 (padding count)",
        }));
    }
    let (value, consumed) = if header[1] == 1 {
        decode_body::<T, LittleEndian>(type_name, body)?
    } else {
        decode_body::<T, BigEndian>(type_name, body)?
    };
    let trailing = body.len() - consumed;
    if trailing > 3 {
        return Err(payload(Problem::TrailingBytes(trailing)));
    }
    Ok(value)
}

fn decode_body<T: Decode, BO: ByteOrder>(
    type_name: &'static str,
    body: &[u8],
) -> Result<(T, usize), MsgError> {
    let mut d = Dec {
        de: CdrDeserializer::<BO>::new(body),
        len: body.len(),
    };
    let value = T::decode(&mut d).map_err(|e| MsgError::Field {
        type_name,
        field: e.field,
        problem: Problem::Cdr(e.detail),
    })?;
    Ok((value, d.de.bytes_consumed()))
}

/// Fills a fixed string from a decoded CDR string, naming the field on error.
fn put<const N: usize>(
    ty: &'static str,
    field: &str,
    dst: &mut NulString<N>,
    s: &str,
) -> Result<(), MsgError> {
    dst.set(s).map_err(|p| MsgError::field(ty, field, p))
}

// ---- conversions between the zero-copy types and their wire twins ----

impl From<&Header> for wire::Header {
    fn from(h: &Header) -> Self {
        wire::Header {
            stamp_ns: h.stamp_ns,
            step: h.step,
            time: h.time,
        }
    }
}

impl From<&wire::Header> for Header {
    fn from(h: &wire::Header) -> Self {
        Header {
            stamp_ns: h.stamp_ns,
            step: h.step,
            time: h.time,
        }
    }
}

impl TryFrom<wire::Header> for Header {
    type Error = MsgError;
    fn try_from(w: wire::Header) -> Result<Self, MsgError> {
        let h = Header::from(&w);
        h.validate()?;
        Ok(h)
    }
}

impl From<&CellState> for wire::CellState {
    fn from(m: &CellState) -> Self {
        wire::CellState {
            header: (&m.header).into(),
            cell_matrix: m.cell_matrix,
            stress: m.stress,
            strain: m.strain,
            log_strain: m.log_strain,
            velocity_gradient: m.velocity_gradient,
            max_unbalanced_force: m.max_unbalanced_force,
            max_unbalanced_torque: m.max_unbalanced_torque,
            kinetic_energy: m.kinetic_energy,
            elastic_energy: m.elastic_energy,
            coordination: m.coordination,
            coordination_non_rattlers: m.coordination_non_rattlers,
            solid_fraction: m.solid_fraction,
            particles: m.particles,
            contacts: m.contacts,
        }
    }
}

impl TryFrom<wire::CellState> for CellState {
    type Error = MsgError;
    fn try_from(w: wire::CellState) -> Result<Self, MsgError> {
        let m = CellState {
            header: (&w.header).into(),
            cell_matrix: w.cell_matrix,
            stress: w.stress,
            strain: w.strain,
            log_strain: w.log_strain,
            velocity_gradient: w.velocity_gradient,
            max_unbalanced_force: w.max_unbalanced_force,
            max_unbalanced_torque: w.max_unbalanced_torque,
            kinetic_energy: w.kinetic_energy,
            elastic_energy: w.elastic_energy,
            coordination: w.coordination,
            coordination_non_rattlers: w.coordination_non_rattlers,
            solid_fraction: w.solid_fraction,
            particles: w.particles,
            contacts: w.contacts,
        };
        m.validate()?;
        Ok(m)
    }
}

impl From<&ServoCommand> for wire::ServoCommand {
    fn from(m: &ServoCommand) -> Self {
        wire::ServoCommand {
            header: (&m.header).into(),
            sequence: m.sequence,
            law: m.law.to_string_lossy(),
            modes: m.modes,
            targets: m.targets,
            strain_rate: m.strain_rate,
            velocity_gradient: m.velocity_gradient,
            law_state: m.law_state,
        }
    }
}

impl TryFrom<wire::ServoCommand> for ServoCommand {
    type Error = MsgError;
    fn try_from(w: wire::ServoCommand) -> Result<Self, MsgError> {
        let mut m = ServoCommand {
            header: (&w.header).into(),
            sequence: w.sequence,
            modes: w.modes,
            targets: w.targets,
            strain_rate: w.strain_rate,
            velocity_gradient: w.velocity_gradient,
            law_state: w.law_state,
            ..ServoCommand::default()
        };
        put("ServoCommand", "law", &mut m.law, &w.law)?;
        m.validate()?;
        Ok(m)
    }
}

impl From<&ServoInput> for wire::ServoInput {
    fn from(m: &ServoInput) -> Self {
        wire::ServoInput {
            header: (&m.header).into(),
            period: m.period,
            stress: m.stress,
            targets: m.targets,
            handover_state: m.handover_state,
            sequence: m.sequence,
            modes: m.modes,
            handover_valid: m.has_handover(),
            handover_law: m.handover_law.to_string_lossy(),
        }
    }
}

impl TryFrom<wire::ServoInput> for ServoInput {
    type Error = MsgError;
    fn try_from(w: wire::ServoInput) -> Result<Self, MsgError> {
        let mut m = ServoInput {
            header: (&w.header).into(),
            period: w.period,
            stress: w.stress,
            targets: w.targets,
            handover_state: w.handover_state,
            sequence: w.sequence,
            modes: w.modes,
            handover_valid: u8::from(w.handover_valid),
            ..ServoInput::default()
        };
        put(
            "ServoInput",
            "handover_law",
            &mut m.handover_law,
            &w.handover_law,
        )?;
        m.validate()?;
        Ok(m)
    }
}

impl From<&ParticleRecord> for wire::ParticleRecord {
    fn from(m: &ParticleRecord) -> Self {
        wire::ParticleRecord {
            x: m.x,
            y: m.y,
            vx: m.vx,
            vy: m.vy,
            omega: m.omega,
            radius: m.radius,
            mass: m.mass,
            fx: m.fx,
            fy: m.fy,
            torque: m.torque,
        }
    }
}

impl From<&wire::ParticleRecord> for ParticleRecord {
    fn from(w: &wire::ParticleRecord) -> Self {
        ParticleRecord {
            x: w.x,
            y: w.y,
            vx: w.vx,
            vy: w.vy,
            omega: w.omega,
            radius: w.radius,
            mass: w.mass,
            fx: w.fx,
            fy: w.fy,
            torque: w.torque,
        }
    }
}

impl TryFrom<wire::ParticleRecord> for ParticleRecord {
    type Error = MsgError;
    fn try_from(w: wire::ParticleRecord) -> Result<Self, MsgError> {
        let m = ParticleRecord::from(&w);
        m.validate()?;
        Ok(m)
    }
}

impl From<&ContactRecord> for wire::ContactRecord {
    fn from(m: &ContactRecord) -> Self {
        wire::ContactRecord {
            i: m.i,
            j: m.j,
            shift: m.shift,
            branch: m.branch,
            normal_force: m.normal_force,
            tangential_force: m.tangential_force,
            overlap: m.overlap,
            sliding: m.is_sliding(),
        }
    }
}

impl From<&wire::ContactRecord> for ContactRecord {
    fn from(w: &wire::ContactRecord) -> Self {
        ContactRecord {
            i: w.i,
            j: w.j,
            shift: w.shift,
            branch: w.branch,
            normal_force: w.normal_force,
            tangential_force: w.tangential_force,
            overlap: w.overlap,
            sliding: u8::from(w.sliding),
            _reserved: [0; 7],
        }
    }
}

impl TryFrom<wire::ContactRecord> for ContactRecord {
    type Error = MsgError;
    fn try_from(w: wire::ContactRecord) -> Result<Self, MsgError> {
        let m = ContactRecord::from(&w);
        m.validate()?;
        Ok(m)
    }
}

impl From<&SnapshotHeader> for wire::SnapshotHeader {
    fn from(m: &SnapshotHeader) -> Self {
        wire::SnapshotHeader {
            header: (&m.header).into(),
            cell_matrix: m.cell_matrix,
            count: m.count,
            kind: m.kind,
        }
    }
}

impl TryFrom<wire::SnapshotHeader> for SnapshotHeader {
    type Error = MsgError;
    fn try_from(w: wire::SnapshotHeader) -> Result<Self, MsgError> {
        let m = SnapshotHeader {
            header: (&w.header).into(),
            cell_matrix: w.cell_matrix,
            count: w.count,
            kind: w.kind,
        };
        m.validate()?;
        Ok(m)
    }
}

/// Checks the header fields of a snapshot in its wire form (field paths of the `.msg`).
fn snapshot_header(
    ty: &'static str,
    header: &wire::Header,
    cell_matrix: &[f64; 4],
) -> Result<Header, MsgError> {
    let h = Header::from(header);
    h.validate().map_err(|e| e.nested(ty, "header"))?;
    Check { ty }.cell_matrix("cell_matrix", cell_matrix)?;
    Ok(h)
}

impl From<&ParticleSnapshot> for wire::ParticleSnapshot {
    fn from(m: &ParticleSnapshot) -> Self {
        wire::ParticleSnapshot {
            header: (&m.header.header).into(),
            cell_matrix: m.header.cell_matrix,
            particles: m.particles.iter().map(Into::into).collect(),
        }
    }
}

impl TryFrom<wire::ParticleSnapshot> for ParticleSnapshot {
    type Error = MsgError;
    fn try_from(w: wire::ParticleSnapshot) -> Result<Self, MsgError> {
        let header = snapshot_header("ParticleSnapshot", &w.header, &w.cell_matrix)?;
        let particles: Vec<ParticleRecord> = w.particles.iter().map(ParticleRecord::from).collect();
        for (k, r) in particles.iter().enumerate() {
            r.validate()
                .map_err(|e| e.nested("ParticleSnapshot", &format!("particles[{k}]")))?;
        }
        ParticleSnapshot::new(header, w.cell_matrix, particles)
    }
}

impl From<&ContactSnapshot> for wire::ContactSnapshot {
    fn from(m: &ContactSnapshot) -> Self {
        wire::ContactSnapshot {
            header: (&m.header.header).into(),
            cell_matrix: m.header.cell_matrix,
            contacts: m.contacts.iter().map(Into::into).collect(),
        }
    }
}

impl TryFrom<wire::ContactSnapshot> for ContactSnapshot {
    type Error = MsgError;
    fn try_from(w: wire::ContactSnapshot) -> Result<Self, MsgError> {
        let header = snapshot_header("ContactSnapshot", &w.header, &w.cell_matrix)?;
        let contacts: Vec<ContactRecord> = w.contacts.iter().map(ContactRecord::from).collect();
        for (k, r) in contacts.iter().enumerate() {
            r.validate()
                .map_err(|e| e.nested("ContactSnapshot", &format!("contacts[{k}]")))?;
        }
        ContactSnapshot::new(header, w.cell_matrix, contacts)
    }
}

impl From<&JobRequest> for wire::JobRequest {
    fn from(m: &JobRequest) -> Self {
        wire::JobRequest {
            job_id: m.job_id,
            kind: m.kind,
            spec: m.spec.to_string_lossy(m.spec_len),
        }
    }
}

impl TryFrom<wire::JobRequest> for JobRequest {
    type Error = MsgError;
    fn try_from(w: wire::JobRequest) -> Result<Self, MsgError> {
        let mut m = JobRequest {
            job_id: w.job_id,
            kind: w.kind,
            ..JobRequest::default()
        };
        m.set_spec(&w.spec)?;
        m.validate()?;
        Ok(m)
    }
}

impl From<&JobProgress> for wire::JobProgress {
    fn from(m: &JobProgress) -> Self {
        wire::JobProgress {
            job_id: m.job_id,
            header: (&m.header).into(),
            fraction: m.fraction,
            steps_done: m.steps_done,
            message: m.message.to_string_lossy(),
        }
    }
}

impl TryFrom<wire::JobProgress> for JobProgress {
    type Error = MsgError;
    fn try_from(w: wire::JobProgress) -> Result<Self, MsgError> {
        let mut m = JobProgress {
            job_id: w.job_id,
            header: (&w.header).into(),
            fraction: w.fraction,
            steps_done: w.steps_done,
            ..JobProgress::default()
        };
        put("JobProgress", "message", &mut m.message, &w.message)?;
        m.validate()?;
        Ok(m)
    }
}

impl From<&JobResult> for wire::JobResult {
    fn from(m: &JobResult) -> Self {
        wire::JobResult {
            job_id: m.job_id,
            header: (&m.header).into(),
            status: m.status,
            detail: m.detail.to_string_lossy(m.detail_len),
        }
    }
}

impl TryFrom<wire::JobResult> for JobResult {
    type Error = MsgError;
    fn try_from(w: wire::JobResult) -> Result<Self, MsgError> {
        let mut m = JobResult {
            job_id: w.job_id,
            header: (&w.header).into(),
            status: w.status,
            ..JobResult::default()
        };
        m.set_detail(&w.detail)?;
        m.validate()?;
        Ok(m)
    }
}

impl From<&NodeState> for wire::NodeState {
    fn from(m: &NodeState) -> Self {
        wire::NodeState {
            stamp_ns: m.stamp_ns,
            sequence: m.sequence,
            pid: m.pid,
            lifecycle: m.lifecycle,
            node_name: m.node_name.to_string_lossy(),
        }
    }
}

impl TryFrom<wire::NodeState> for NodeState {
    type Error = MsgError;
    fn try_from(w: wire::NodeState) -> Result<Self, MsgError> {
        let mut m = NodeState {
            stamp_ns: w.stamp_ns,
            sequence: w.sequence,
            pid: w.pid,
            lifecycle: w.lifecycle,
            ..NodeState::default()
        };
        put("NodeState", "node_name", &mut m.node_name, &w.node_name)?;
        m.validate()?;
        Ok(m)
    }
}

impl From<&Event> for wire::Event {
    fn from(m: &Event) -> Self {
        wire::Event {
            header: (&m.header).into(),
            severity: m.severity,
            code: m.code,
            text: m.text.to_string_lossy(),
        }
    }
}

impl TryFrom<wire::Event> for Event {
    type Error = MsgError;
    fn try_from(w: wire::Event) -> Result<Self, MsgError> {
        let mut m = Event {
            header: (&w.header).into(),
            severity: w.severity,
            code: w.code,
            ..Event::default()
        };
        put("Event", "text", &mut m.text, &w.text)?;
        m.validate()?;
        Ok(m)
    }
}

impl From<&LifecycleCommand> for wire::LifecycleCommand {
    fn from(m: &LifecycleCommand) -> Self {
        wire::LifecycleCommand {
            header: (&m.header).into(),
            node_name: m.node_name.to_string_lossy(),
            transition: m.transition,
            at_step: m.at_step,
            sequence: m.sequence,
        }
    }
}

impl TryFrom<wire::LifecycleCommand> for LifecycleCommand {
    type Error = MsgError;
    fn try_from(w: wire::LifecycleCommand) -> Result<Self, MsgError> {
        let mut m = LifecycleCommand {
            header: (&w.header).into(),
            transition: w.transition,
            at_step: w.at_step,
            sequence: w.sequence,
            ..LifecycleCommand::default()
        };
        put(
            "LifecycleCommand",
            "node_name",
            &mut m.node_name,
            &w.node_name,
        )?;
        m.validate()?;
        Ok(m)
    }
}

impl From<&SetpointCommand> for wire::SetpointCommand {
    fn from(m: &SetpointCommand) -> Self {
        wire::SetpointCommand {
            header: (&m.header).into(),
            targets: m.targets,
            at_step: m.at_step,
            sequence: m.sequence,
            modes: m.modes,
        }
    }
}

impl TryFrom<wire::SetpointCommand> for SetpointCommand {
    type Error = MsgError;
    fn try_from(w: wire::SetpointCommand) -> Result<Self, MsgError> {
        let m = SetpointCommand {
            header: (&w.header).into(),
            targets: w.targets,
            at_step: w.at_step,
            sequence: w.sequence,
            modes: w.modes,
            _reserved: [0; 5],
        };
        m.validate()?;
        Ok(m)
    }
}

// ---- the trait for every type ----

macro_rules! ros_message {
    ($($ty:ident [$($dep:literal),*];)*) => {$(
        impl RosMessage for $ty {
            const TYPE_NAME: &'static str = concat!("dem_msgs/msg/", stringify!($ty));
            const DEPENDENCIES: &'static [&'static str] = &[$($dep),*];

            fn definition() -> &'static str {
                include_str!(concat!("../msg/", stringify!($ty), ".msg"))
            }

            fn to_cdr(&self) -> Vec<u8> {
                encode(&wire::$ty::from(self), std::mem::size_of::<wire::$ty>())
            }

            fn from_cdr(bytes: &[u8]) -> Result<Self, MsgError> {
                let w: wire::$ty = decode(stringify!($ty), bytes)?;
                $ty::try_from(w)
            }
        }
    )*};
}

ros_message! {
    Header [];
    CellState ["dem_msgs/msg/Header"];
    ServoCommand ["dem_msgs/msg/Header"];
    ServoInput ["dem_msgs/msg/Header"];
    ParticleRecord [];
    ContactRecord [];
    SnapshotHeader ["dem_msgs/msg/Header"];
    ParticleSnapshot ["dem_msgs/msg/Header", "dem_msgs/msg/ParticleRecord"];
    ContactSnapshot ["dem_msgs/msg/Header", "dem_msgs/msg/ContactRecord"];
    JobRequest [];
    JobProgress ["dem_msgs/msg/Header"];
    JobResult ["dem_msgs/msg/Header"];
    NodeState [];
    Event ["dem_msgs/msg/Header"];
    LifecycleCommand ["dem_msgs/msg/Header"];
    SetpointCommand ["dem_msgs/msg/Header"];
}
