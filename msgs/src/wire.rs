//! The CDR wire form: serde twins of the messages whose fields follow the `.msg` files exactly
//! (reserved bytes and length fields are gone, strings are `String`, sequences `Vec`).
//!
//! They serialise with `cdr-encoding` to XCDR1 as ROS 2 expects, so the MCAP recorder and a DDS
//! bridge (`ros2-client` takes any `Serialize + Deserialize` type) share one codec. Converting
//! to a zero-copy type (`TryFrom`) checks string lengths and runs its `validate()`; converting
//! from one (`From`) never fails (invalid UTF-8 in a buffer becomes U+FFFD, a length field
//! beyond the buffer is clamped).

use byteorder::ByteOrder;
use cdr_encoding::CdrDeserializer;
use serde::{Deserialize, Serialize};

use crate::error::join_path;

/// A decoding failure at a field path.
#[derive(Debug)]
pub(crate) struct DecodeError {
    pub field: String,
    pub detail: String,
}

impl DecodeError {
    fn under(mut self, name: &str) -> Self {
        self.field = join_path(name, &self.field);
        self
    }
}

/// The CDR decoder over one payload body (after the encapsulation header).
pub(crate) struct Dec<'a, BO> {
    pub de: CdrDeserializer<'a, BO>,
    pub len: usize,
}

impl<BO: ByteOrder> Dec<'_, BO> {
    pub fn remaining(&self) -> usize {
        self.len.saturating_sub(self.de.bytes_consumed())
    }
}

/// Field-by-field decoding with the same `cdr-encoding` deserializer the derived `Deserialize`
/// uses (CDR has no framing, so decoding a struct is decoding its fields in turn), which lets
/// an error name the field it happened in.
pub(crate) trait Decode: Sized {
    /// A lower bound of the encoded size, to refuse impossible sequence lengths before
    /// allocating.
    const MIN_SIZE: usize;
    fn decode<BO: ByteOrder>(d: &mut Dec<'_, BO>) -> Result<Self, DecodeError>;
}

macro_rules! serde_decode {
    ($($ty:ty = $min:expr),* $(,)?) => {$(
        impl Decode for $ty {
            const MIN_SIZE: usize = $min;
            fn decode<BO: ByteOrder>(d: &mut Dec<'_, BO>) -> Result<Self, DecodeError> {
                <$ty as Deserialize>::deserialize(&mut d.de).map_err(|e| DecodeError {
                    field: String::new(),
                    detail: e.to_string(),
                })
            }
        }
    )*};
}

serde_decode! {
    u8 = 1, bool = 1, u32 = 4, i32 = 4, u64 = 8, f64 = 8, String = 4,
    [u8; 3] = 3, [i32; 2] = 8, [f64; 2] = 16, [f64; 3] = 24, [f64; 4] = 32,
}

impl<T: Decode> Decode for Vec<T> {
    const MIN_SIZE: usize = 4;
    fn decode<BO: ByteOrder>(d: &mut Dec<'_, BO>) -> Result<Self, DecodeError> {
        let n = u32::decode(d)? as usize;
        let remaining = d.remaining();
        if T::MIN_SIZE > 0 && n > remaining / T::MIN_SIZE {
            return Err(DecodeError {
                field: String::new(),
                detail: format!(
                    "a sequence of {n} elements of at least {} bytes each cannot fit the \
                     remaining {remaining} bytes",
                    T::MIN_SIZE
                ),
            });
        }
        let mut v = Vec::with_capacity(n);
        for k in 0..n {
            v.push(T::decode(d).map_err(|e| e.under(&format!("[{k}]")))?);
        }
        Ok(v)
    }
}

macro_rules! wire_struct {
    ($(
        $(#[$meta:meta])*
        $name:ident { $($(#[$fmeta:meta])* $field:ident: $ty:ty),* $(,)? }
    )*) => {$(
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: $ty,)*
        }

        impl Decode for $name {
            const MIN_SIZE: usize = 0 $(+ <$ty as Decode>::MIN_SIZE)*;
            fn decode<BO: ByteOrder>(d: &mut Dec<'_, BO>) -> Result<Self, DecodeError> {
                Ok($name {
                    $($field: <$ty as Decode>::decode(d).map_err(|e| e.under(stringify!($field)))?,)*
                })
            }
        }
    )*};
}

wire_struct! {
    /// `dem_msgs/msg/Header`.
    Header { stamp_ns: u64, step: u64, time: f64 }

    /// `dem_msgs/msg/CellState`.
    CellState {
        header: Header,
        cell_matrix: [f64; 4],
        stress: [f64; 3],
        strain: [f64; 3],
        log_strain: [f64; 3],
        velocity_gradient: [f64; 4],
        max_unbalanced_force: f64,
        max_unbalanced_torque: f64,
        kinetic_energy: f64,
        elastic_energy: f64,
        coordination: f64,
        coordination_non_rattlers: f64,
        solid_fraction: f64,
        particles: u32,
        contacts: u32,
    }

    /// `dem_msgs/msg/ServoCommand`.
    ServoCommand {
        header: Header,
        sequence: u64,
        law: String,
        modes: [u8; 3],
        targets: [f64; 3],
        strain_rate: [f64; 3],
        velocity_gradient: [f64; 4],
        law_state: [f64; 3],
    }

    /// `dem_msgs/msg/ServoInput`.
    ServoInput {
        header: Header,
        period: f64,
        stress: [f64; 3],
        targets: [f64; 3],
        handover_state: [f64; 3],
        sequence: u64,
        modes: [u8; 3],
        handover_valid: bool,
        handover_law: String,
    }

    /// `dem_msgs/msg/ParticleRecord`.
    ParticleRecord {
        x: f64, y: f64, vx: f64, vy: f64, omega: f64, radius: f64, mass: f64,
        fx: f64, fy: f64, torque: f64,
    }

    /// `dem_msgs/msg/ContactRecord`.
    ContactRecord {
        i: u32,
        j: u32,
        shift: [i32; 2],
        branch: [f64; 2],
        normal_force: f64,
        tangential_force: f64,
        overlap: f64,
        sliding: bool,
    }

    /// `dem_msgs/msg/SnapshotHeader`.
    SnapshotHeader { header: Header, cell_matrix: [f64; 4], count: u32, kind: u32 }

    /// `dem_msgs/msg/ParticleSnapshot`.
    ParticleSnapshot { header: Header, cell_matrix: [f64; 4], particles: Vec<ParticleRecord> }

    /// `dem_msgs/msg/ContactSnapshot`.
    ContactSnapshot { header: Header, cell_matrix: [f64; 4], contacts: Vec<ContactRecord> }

    /// `dem_msgs/msg/JobRequest`.
    JobRequest { job_id: u64, kind: u32, spec: String }

    /// `dem_msgs/msg/JobProgress`.
    JobProgress { job_id: u64, header: Header, fraction: f64, steps_done: u64, message: String }

    /// `dem_msgs/msg/JobResult`.
    JobResult { job_id: u64, header: Header, status: u32, detail: String }

    /// `dem_msgs/msg/NodeState`.
    NodeState { stamp_ns: u64, sequence: u64, pid: u32, lifecycle: u8, node_name: String }

    /// `dem_msgs/msg/Event`.
    Event { header: Header, severity: u8, code: u32, text: String }

    /// `dem_msgs/msg/LifecycleCommand`.
    LifecycleCommand { header: Header, node_name: String, transition: u8, at_step: u64, sequence: u64 }

    /// `dem_msgs/msg/SetpointCommand`.
    SetpointCommand { header: Header, targets: [f64; 3], at_step: u64, sequence: u64, modes: [u8; 3] }
}
