//! `dem_msgs`: the message package of the DEM node system.
//!
//! - **Zero-copy payloads** for iceoryx2 ([`CellState`], the servo lock step [`ServoInput`] and
//!   [`ServoCommand`], [`SnapshotHeader`] with `[ParticleRecord]` / `[ContactRecord]` slices,
//!   the job protocol [`JobRequest`], [`JobProgress`], [`JobResult`], the heartbeat
//!   [`NodeState`], [`Event`] and the servo's [`LifecycleCommand`]): `#[repr(C)]`,
//!   no pointers, no padding (explicit `_reserved` fields, always zero), with an explicit
//!   iceoryx2 type name equal to the ROS 2 type name (`dem_msgs/msg/CellState`).
//! - **ROS 2 definitions**: the `.msg` files of package `dem_msgs` (in `msgs/msg/`), embedded,
//!   and the [`RosMessage`] trait giving the MCAP `ros2msg` schema and the CDR payload
//!   (XCDR1, little endian, with the 4-byte encapsulation header) through the serde twins of
//!   [`wire`].
//! - **Validation**: every type has a `validate()` that rejects non-finite floats, unknown
//!   codes, bad strings and out-of-range values with a [`MsgError`] naming the type, the field
//!   and the allowed range. `from_cdr` validates too, so a node never has to trust a payload.
//! - **Names**: [`topic`] and [`service_name`] give `/dem/<run_id>/<name>`.
//!
//! Units: lengths in the mean diameter d, forces per unit length of disk, stresses in
//! force/length, time in t0 = sqrt(m/P). Stress and strain are compression positive; index 1 is
//! x (lateral), 2 is y (axial) and 12 the tensor shear component.

mod check;
mod codes;
mod error;
mod names;
pub mod package;
mod ros;
mod snapshot;
mod strings;
mod types;
pub mod wire;

pub use codes::{
    JobKind, JobStatus, Lifecycle, LifecycleTransition, ServoMode, Severity, SnapshotKind,
};
pub use error::{MsgError, Problem, UnknownCode};
pub use names::{MAX_TOPIC_LEN, NAMESPACE, service_name, topic, topics, validate_token};
pub use ros::{
    DEFINITIONS, ENCAPSULATION_CDR_LE, PACKAGE, RosMessage, SCHEMA_SEPARATOR, definition_of,
};
pub use snapshot::{ContactSnapshot, ParticleSnapshot};
pub use strings::{ByteBuf, NulString};
pub use types::{
    CellState, ContactRecord, Event, Header, JobProgress, JobRequest, JobResult, LifecycleCommand,
    NodeState, ParticleRecord, ServoCommand, ServoInput, SetpointCommand, SnapshotHeader,
    wall_clock_ns,
};
