//! The zero-copy payload types.
//!
//! Every type is `#[repr(C)]`, holds no pointer and has no padding: fields are ordered by
//! alignment and explicit `_reserved` fields (always zero) fill what would be padding, so the
//! bytes on shared memory are fully defined and both sides of a service agree on the layout.
//! The layouts are locked by compile-time size assertions at the end of this file.
//!
//! Units and signs (see the `.msg` files): lengths in the mean diameter d, forces per unit
//! length of disk, stresses in force/length, time in t0 = sqrt(m/P). Stress and strain are
//! compression positive; index 1 is x (lateral), 2 is y (axial), 12 the tensor shear.

use std::time::{SystemTime, UNIX_EPOCH};

use iceoryx2::prelude::ZeroCopySend;

use crate::check::Check;
use crate::codes::{
    JobKind, JobStatus, Lifecycle, LifecycleTransition, ServoMode, Severity, SnapshotKind,
};
use crate::error::{MsgError, Problem};
use crate::strings::{ByteBuf, NulString};

/// Nanoseconds since the Unix epoch, now (0 if the clock is before the epoch).
pub fn wall_clock_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Stamp of every message: wall clock, engine step and simulation time.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/Header")]
pub struct Header {
    /// Wall-clock time of publication, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// Engine step counter: steps taken since the scene started.
    pub step: u64,
    /// Simulation time, in units of t0 = sqrt(m/P) (the time unit of the scene).
    pub time: f64,
}

impl Header {
    /// A header stamped with the wall clock now.
    pub fn now(step: u64, time: f64) -> Self {
        Header {
            stamp_ns: wall_clock_ns(),
            step,
            time,
        }
    }

    /// Checks `time` is finite.
    pub fn validate(&self) -> Result<(), MsgError> {
        Check { ty: "Header" }.finite("time", self.time)
    }
}

/// State of the bi-periodic cell after a step: geometry, stress, strain, equilibrium measures.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/CellState")]
pub struct CellState {
    /// Stamp: the step after which the state was measured.
    pub header: Header,
    /// Cell matrix H, row-major `[H11, H12, H21, H22]`; its columns are the cell vectors.
    /// Length (d). Determinant > 0.
    pub cell_matrix: [f64; 4],
    /// Stress `[s11, s22, s12]` (Love-Weber), force/length, compression positive.
    pub stress: [f64; 3],
    /// Strain `[e11, e22, e12] = -sym(H H_ref^-1 - I)` relative to the start of the loading
    /// stage; dimensionless, compression positive, `e12` the tensor component.
    pub strain: [f64; 3],
    /// Accumulated logarithmic strain `[e11, e22, e12]`; dimensionless, compression positive.
    pub log_strain: [f64; 3],
    /// Velocity gradient `L = dH/dt H^-1`, row-major `[L11, L12, L21, L22]`, 1/t0. Extension
    /// positive: under a strain rate `eps_dot` (compression positive) `L = -eps_dot`.
    pub velocity_gradient: [f64; 4],
    /// Largest net force on a non-rattler, in units of P d (>= 0).
    pub max_unbalanced_force: f64,
    /// Largest net torque on a non-rattler, in units of P d^2 (>= 0).
    pub max_unbalanced_torque: f64,
    /// Fluctuating kinetic energy (translation + rotation) per unit thickness, P d^2 (>= 0).
    pub kinetic_energy: f64,
    /// Elastic energy of the contacts per unit thickness, P d^2 (>= 0).
    pub elastic_energy: f64,
    /// Coordination number z = 2 contacts / particles (>= 0).
    pub coordination: f64,
    /// Coordination number z* of the non-rattlers (>= 0).
    pub coordination_non_rattlers: f64,
    /// Solid fraction: disk area / cell area (0..=1).
    pub solid_fraction: f64,
    /// Number of particles.
    pub particles: u32,
    /// Number of force-carrying contacts.
    pub contacts: u32,
}

impl CellState {
    /// Checks every float is finite, H has a positive determinant, the energies, unbalanced
    /// measures and coordinations are >= 0 and the solid fraction is in 0..=1.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check { ty: "CellState" };
        self.header
            .validate()
            .map_err(|e| e.nested(c.ty, "header"))?;
        c.cell_matrix("cell_matrix", &self.cell_matrix)?;
        c.finite_all("stress", &self.stress)?;
        c.finite_all("strain", &self.strain)?;
        c.finite_all("log_strain", &self.log_strain)?;
        c.finite_all("velocity_gradient", &self.velocity_gradient)?;
        c.non_negative("max_unbalanced_force", self.max_unbalanced_force)?;
        c.non_negative("max_unbalanced_torque", self.max_unbalanced_torque)?;
        c.non_negative("kinetic_energy", self.kinetic_energy)?;
        c.non_negative("elastic_energy", self.elastic_energy)?;
        c.non_negative("coordination", self.coordination)?;
        c.non_negative("coordination_non_rattlers", self.coordination_non_rattlers)?;
        c.within("solid_fraction", self.solid_fraction, 0.0, 1.0, "0..=1")?;
        Ok(())
    }
}

/// Command of the stress servo to the simulator: the strain rate to apply from a control
/// boundary on.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/ServoCommand")]
pub struct ServoCommand {
    /// The control boundary the command applies to: `header.step` is the step at which it
    /// takes effect; `header.time` the simulation time of that step.
    pub header: Header,
    /// Sequence number of the command, counted by the servo from 0.
    pub sequence: u64,
    /// Registry name of the law that produced the command (`pi`, `parrinello_rahman`), at most
    /// 32 bytes of UTF-8. See [`ServoCommand::law`] and [`ServoCommand::set_law`].
    pub law: NulString<32>,
    /// Control mode per component `[11, 22, 12]`: 0 = strain rate, 1 = stress
    /// ([`ServoMode`]).
    pub modes: [u8; 3],
    /// Always zero.
    pub _reserved: [u8; 5],
    /// Target per component: a strain rate (1/t0) where the mode is strain rate, a stress
    /// (force/length) where it is stress. Compression positive.
    pub targets: [f64; 3],
    /// The law's output strain rate `[eps_dot_11, eps_dot_22, eps_dot_12]`, 1/t0,
    /// compression positive.
    pub strain_rate: [f64; 3],
    /// Velocity gradient to apply, `L = -strain_rate` (symmetric), row-major
    /// `[L11, L12, L21, L22]`, 1/t0.
    pub velocity_gradient: [f64; 4],
    /// The law's internal state after computing this command, per component `[11, 22, 12]`,
    /// so that a replacement servo of the same law can take it over (the simulator hands it
    /// back as [`ServoInput::handover_state`]). For the PI law the integral of the stress
    /// error, stress*t0 (force/length * t0); for the Parrinello-Rahman law the cell strain
    /// rate, 1/t0. Finite.
    pub law_state: [f64; 3],
}

/// The control modes `[11, 22, 12]` of `modes`, errors naming `ty.modes[i]`.
fn servo_modes(ty: &'static str, modes: &[u8; 3]) -> Result<[ServoMode; 3], MsgError> {
    let mut out = [ServoMode::StrainRate; 3];
    for (i, (&m, o)) in modes.iter().zip(&mut out).enumerate() {
        *o = ServoMode::try_from(m).map_err(|e| e.nested(ty, &format!("modes[{i}]")))?;
    }
    Ok(out)
}

impl ServoCommand {
    /// `L = -eps_dot` for a strain rate `[e11, e22, e12]`: row-major `[-e11, -e12, -e12, -e22]`.
    pub fn velocity_gradient_of(strain_rate: [f64; 3]) -> [f64; 4] {
        let [e11, e22, e12] = strain_rate;
        [-e11, -e12, -e12, -e22]
    }

    /// Sets `strain_rate` and the matching `velocity_gradient`.
    pub fn set_strain_rate(&mut self, strain_rate: [f64; 3]) {
        self.strain_rate = strain_rate;
        self.velocity_gradient = Self::velocity_gradient_of(strain_rate);
    }

    /// The law's registry name.
    pub fn law(&self) -> Result<&str, MsgError> {
        Check { ty: "ServoCommand" }.wrap("law", self.law.as_str())
    }

    /// Sets the law's registry name; fails if longer than 32 bytes or containing NUL.
    pub fn set_law(&mut self, law: &str) -> Result<(), MsgError> {
        Check { ty: "ServoCommand" }.wrap("law", self.law.set(law))
    }

    /// The control modes.
    pub fn modes(&self) -> Result<[ServoMode; 3], MsgError> {
        servo_modes("ServoCommand", &self.modes)
    }

    /// Sets the control modes.
    pub fn set_modes(&mut self, modes: [ServoMode; 3]) {
        self.modes = modes.map(ServoMode::code);
    }

    /// Checks the header, the law name, the modes, that every float (`law_state` included) is
    /// finite and that `velocity_gradient` is exactly `-strain_rate` ([`ServoCommand::velocity_gradient_of`]).
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check { ty: "ServoCommand" };
        self.header
            .validate()
            .map_err(|e| e.nested(c.ty, "header"))?;
        self.law()?;
        self.modes()?;
        c.reserved("_reserved", &self._reserved)?;
        c.finite_all("targets", &self.targets)?;
        c.finite_all("strain_rate", &self.strain_rate)?;
        c.finite_all("velocity_gradient", &self.velocity_gradient)?;
        c.finite_all("law_state", &self.law_state)?;
        let expected = Self::velocity_gradient_of(self.strain_rate);
        if self.velocity_gradient != expected {
            return Err(c.err(
                "velocity_gradient",
                Problem::Inconsistent(format!(
                    "{:?} is not -strain_rate = {expected:?} (row-major [-e11, -e12, -e12, -e22])",
                    self.velocity_gradient
                )),
            ));
        }
        Ok(())
    }
}

/// What the simulator sends the servo at every control boundary of the lock step: the measured
/// stress, the targets, the length of the coming control period and the state of the law that
/// produced the last applied command (for a replacement servo to take over).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/ServoInput")]
pub struct ServoInput {
    /// The control boundary: `header.step` is its step, `header.time` the simulation time
    /// (t0).
    pub header: Header,
    /// Duration of the coming control period, t0; finite and > 0.
    pub period: f64,
    /// Measured stress `[s11, s22, s12]`, force/length, compression positive.
    pub stress: [f64; 3],
    /// Target per component `[11, 22, 12]`: a strain rate (1/t0) where the mode is strain
    /// rate, a stress (force/length) where it is stress. Compression positive.
    pub targets: [f64; 3],
    /// The [`ServoCommand::law_state`] of the last command the simulator applied (zeros if
    /// none); its unit is the law's (stress*t0 for `pi`, 1/t0 for `parrinello_rahman`).
    pub handover_state: [f64; 3],
    /// Boundaries published by this simulator run, counted from 0 (for duplicate detection).
    pub sequence: u64,
    /// Control mode per component `[11, 22, 12]`: 0 = strain rate, 1 = stress
    /// ([`ServoMode`], the codes of [`ServoCommand::modes`]).
    pub modes: [u8; 3],
    /// 1 if `handover_state` and `handover_law` are meaningful, else 0.
    pub handover_valid: u8,
    /// Always zero.
    pub _reserved: [u8; 4],
    /// Registry name of the law that produced `handover_state` (empty if none), at most 32
    /// bytes of UTF-8. See [`ServoInput::handover_law`] and [`ServoInput::set_handover_law`].
    pub handover_law: NulString<32>,
}

impl ServoInput {
    /// The control modes.
    pub fn modes(&self) -> Result<[ServoMode; 3], MsgError> {
        servo_modes("ServoInput", &self.modes)
    }

    /// Sets the control modes.
    pub fn set_modes(&mut self, modes: [ServoMode; 3]) {
        self.modes = modes.map(ServoMode::code);
    }

    /// Registry name of the law that produced `handover_state` (empty if none).
    pub fn handover_law(&self) -> Result<&str, MsgError> {
        Check { ty: "ServoInput" }.wrap("handover_law", self.handover_law.as_str())
    }

    /// Sets the handover law's registry name; fails if longer than 32 bytes or containing NUL.
    pub fn set_handover_law(&mut self, law: &str) -> Result<(), MsgError> {
        Check { ty: "ServoInput" }.wrap("handover_law", self.handover_law.set(law))
    }

    /// Whether `handover_state` and `handover_law` are meaningful.
    pub fn has_handover(&self) -> bool {
        self.handover_valid != 0
    }

    /// Sets the handover from the last applied command: `handover_law` = its law,
    /// `handover_state` = its `law_state`, `handover_valid` = 1. Fails (leaving the message
    /// unchanged) if the law name is longer than 32 bytes or contains NUL.
    pub fn set_handover(&mut self, law: &str, state: [f64; 3]) -> Result<(), MsgError> {
        self.set_handover_law(law)?;
        self.handover_state = state;
        self.handover_valid = 1;
        Ok(())
    }

    /// Clears the handover: empty law, zero state, `handover_valid` = 0.
    pub fn clear_handover(&mut self) {
        self.handover_law = NulString::empty();
        self.handover_state = [0.0; 3];
        self.handover_valid = 0;
    }

    /// Checks the header, `period` finite and > 0, that every other float is finite, the
    /// modes, `handover_valid` 0 or 1, the reserved bytes and the handover law name.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check { ty: "ServoInput" };
        self.header
            .validate()
            .map_err(|e| e.nested(c.ty, "header"))?;
        c.positive("period", self.period)?;
        c.finite_all("stress", &self.stress)?;
        c.finite_all("targets", &self.targets)?;
        c.finite_all("handover_state", &self.handover_state)?;
        self.modes()?;
        c.flag("handover_valid", self.handover_valid)?;
        c.reserved("_reserved", &self._reserved)?;
        self.handover_law()?;
        Ok(())
    }
}

/// One disk of a particle snapshot (element of the `[ParticleRecord]` slice).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/ParticleRecord")]
pub struct ParticleRecord {
    /// Physical position x = (H s)_x, length (d).
    pub x: f64,
    /// Physical position y = (H s)_y, length (d).
    pub y: f64,
    /// Fluctuating velocity v'_x (velocity minus the affine field L x), length/t0.
    pub vx: f64,
    /// Fluctuating velocity v'_y, length/t0.
    pub vy: f64,
    /// Angular velocity, rad/t0, counter-clockwise positive.
    pub omega: f64,
    /// Radius, length (d), > 0.
    pub radius: f64,
    /// Mass per unit thickness (areal density x disk area), the scene's mass unit, > 0.
    pub mass: f64,
    /// Net force on the disk, x component, force per unit length (units of P d).
    pub fx: f64,
    /// Net force on the disk, y component, force per unit length (units of P d).
    pub fy: f64,
    /// Net torque on the disk, units of P d^2, counter-clockwise positive.
    pub torque: f64,
}

impl ParticleRecord {
    /// Checks every float is finite and radius and mass are > 0.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check {
            ty: "ParticleRecord",
        };
        c.finite("x", self.x)?;
        c.finite("y", self.y)?;
        c.finite("vx", self.vx)?;
        c.finite("vy", self.vy)?;
        c.finite("omega", self.omega)?;
        c.positive("radius", self.radius)?;
        c.positive("mass", self.mass)?;
        c.finite("fx", self.fx)?;
        c.finite("fy", self.fy)?;
        c.finite("torque", self.torque)?;
        Ok(())
    }
}

/// One contact of a contact-network snapshot (element of the `[ContactRecord]` slice), between
/// disk `i` and the image of disk `j`. `n = branch / |branch|`, `t = (-n_y, n_x)`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/ContactRecord")]
pub struct ContactRecord {
    /// Index of the first disk.
    pub i: u32,
    /// Index of the second disk.
    pub j: u32,
    /// Periodic image shift of `j`, in cell vectors: the contact is with
    /// `j + shift[0] a1 + shift[1] a2`.
    pub shift: [i32; 2],
    /// Branch vector `l_ij` from the centre of `i` to the centre of the image of `j`, length (d).
    pub branch: [f64; 2],
    /// Normal force, repulsive, force per unit length (>= 0).
    pub normal_force: f64,
    /// Tangential force on `j` along `t = (-n_y, n_x)`, force per unit length.
    pub tangential_force: f64,
    /// Overlap `r_i + r_j - |branch|`, length (d) (>= 0).
    pub overlap: f64,
    /// 1 if the contact slides (`|F_T| = mu F_N`), else 0.
    pub sliding: u8,
    /// Always zero.
    pub _reserved: [u8; 7],
}

impl ContactRecord {
    /// Whether the contact slides.
    pub fn is_sliding(&self) -> bool {
        self.sliding != 0
    }

    /// Checks the floats are finite, the branch is non-zero, the normal force and the overlap
    /// are >= 0, `sliding` is 0 or 1 and a disk touches only another image of itself.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check {
            ty: "ContactRecord",
        };
        if self.i == self.j && self.shift == [0, 0] {
            return Err(c.err(
                "j",
                Problem::OutOfRange {
                    value: self.j.to_string(),
                    allowed: "j != i, or a non-zero image shift".to_string(),
                },
            ));
        }
        c.finite_all("branch", &self.branch)?;
        if self.branch == [0.0, 0.0] {
            return Err(c.err(
                "branch",
                Problem::OutOfRange {
                    value: "[0.0, 0.0]".to_string(),
                    allowed: "a non-zero vector".to_string(),
                },
            ));
        }
        c.non_negative("normal_force", self.normal_force)?;
        c.finite("tangential_force", self.tangential_force)?;
        c.non_negative("overlap", self.overlap)?;
        c.flag("sliding", self.sliding)?;
        c.reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}

/// Header of a particle or contact snapshot: the iceoryx2 user header of a `[ParticleRecord]`
/// or `[ContactRecord]` slice.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/SnapshotHeader")]
pub struct SnapshotHeader {
    /// Stamp: the step after which the snapshot was taken.
    pub header: Header,
    /// Cell matrix H, row-major `[H11, H12, H21, H22]`; its columns are the cell vectors.
    /// Length (d). Determinant > 0.
    pub cell_matrix: [f64; 4],
    /// Number of records in the slice.
    pub count: u32,
    /// What the records are: [`SnapshotKind`] code (1 = particles, 2 = contacts).
    pub kind: u32,
}

impl SnapshotHeader {
    /// A header for `count` records of `kind`.
    pub fn new(header: Header, cell_matrix: [f64; 4], kind: SnapshotKind, count: u32) -> Self {
        SnapshotHeader {
            header,
            cell_matrix,
            count,
            kind: kind.code(),
        }
    }

    /// The kind of the records.
    pub fn kind(&self) -> Result<SnapshotKind, MsgError> {
        Check {
            ty: "SnapshotHeader",
        }
        .code("kind", SnapshotKind::try_from(self.kind))
    }

    /// Checks the header, the cell matrix and the kind.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check {
            ty: "SnapshotHeader",
        };
        self.header
            .validate()
            .map_err(|e| e.nested(c.ty, "header"))?;
        c.cell_matrix("cell_matrix", &self.cell_matrix)?;
        self.kind()?;
        Ok(())
    }

    fn validate_for(&self, kind: SnapshotKind, len: usize) -> Result<(), MsgError> {
        let c = Check {
            ty: "SnapshotHeader",
        };
        self.validate()?;
        if self.kind != kind.code() {
            return Err(c.err(
                "kind",
                Problem::OutOfRange {
                    value: self.kind.to_string(),
                    allowed: format!("{} = {} for this slice", kind.code(), kind.name()),
                },
            ));
        }
        if self.count as usize != len {
            return Err(c.err(
                "count",
                Problem::Inconsistent(format!(
                    "count {} but the slice has {len} records",
                    self.count
                )),
            ));
        }
        Ok(())
    }

    /// Checks the header is one of particles, with `count == records.len()`, and every record
    /// (errors name `SnapshotHeader.count` or `ParticleSnapshot.particles[k].field`).
    pub fn validate_particles(&self, records: &[ParticleRecord]) -> Result<(), MsgError> {
        self.validate_for(SnapshotKind::Particles, records.len())?;
        for (k, r) in records.iter().enumerate() {
            r.validate()
                .map_err(|e| e.nested("ParticleSnapshot", &format!("particles[{k}]")))?;
        }
        Ok(())
    }

    /// Checks the header is one of contacts, with `count == records.len()`, and every record
    /// (errors name `SnapshotHeader.count` or `ContactSnapshot.contacts[k].field`).
    pub fn validate_contacts(&self, records: &[ContactRecord]) -> Result<(), MsgError> {
        self.validate_for(SnapshotKind::Contacts, records.len())?;
        for (k, r) in records.iter().enumerate() {
            r.validate()
                .map_err(|e| e.nested("ContactSnapshot", &format!("contacts[{k}]")))?;
        }
        Ok(())
    }
}

/// A job for a sim node, sent by the orchestrator.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/JobRequest")]
pub struct JobRequest {
    /// Identifier of the job, unique within a campaign.
    pub job_id: u64,
    /// What to do: [`JobKind`] code (0 is unset and refused).
    pub kind: u32,
    /// Length of `spec` in bytes, at most 4096.
    pub spec_len: u32,
    /// The job's parameters: a UTF-8 JSON document (empty for none) in the first `spec_len`
    /// bytes.
    pub spec: ByteBuf<4096>,
}

impl JobRequest {
    /// Capacity of `spec`, in bytes.
    pub const SPEC_CAPACITY: usize = 4096;

    /// A request; fails if `spec` is longer than 4096 bytes, contains NUL or is neither empty
    /// nor a JSON document.
    pub fn new(job_id: u64, kind: JobKind, spec: &str) -> Result<Self, MsgError> {
        let mut r = JobRequest {
            job_id,
            kind: kind.code(),
            ..JobRequest::default()
        };
        r.set_spec(spec)?;
        Ok(r)
    }

    /// The job kind.
    pub fn kind(&self) -> Result<JobKind, MsgError> {
        Check { ty: "JobRequest" }.code("kind", JobKind::try_from(self.kind))
    }

    /// The spec document.
    pub fn spec(&self) -> Result<&str, MsgError> {
        let c = Check { ty: "JobRequest" };
        if self.spec_len as usize > Self::SPEC_CAPACITY {
            return Err(c.err(
                "spec_len",
                Problem::OutOfRange {
                    value: self.spec_len.to_string(),
                    allowed: format!("0..={}", Self::SPEC_CAPACITY),
                },
            ));
        }
        c.wrap("spec", self.spec.get(self.spec_len))
    }

    /// Sets the spec document; fails if longer than 4096 bytes, containing NUL or neither empty
    /// nor JSON. On error the request is unchanged.
    pub fn set_spec(&mut self, spec: &str) -> Result<(), MsgError> {
        let c = Check { ty: "JobRequest" };
        check_json(c, "spec", spec)?;
        self.spec_len = c.wrap("spec", self.spec.set(spec))?;
        Ok(())
    }

    /// Checks the kind, `spec_len <= 4096`, and that the spec is UTF-8 without NUL and either
    /// empty or a JSON document.
    pub fn validate(&self) -> Result<(), MsgError> {
        self.kind()?;
        let spec = self.spec()?;
        check_json(Check { ty: "JobRequest" }, "spec", spec)
    }
}

/// Checks `s` is empty or a JSON document.
fn check_json(c: Check, field: &str, s: &str) -> Result<(), MsgError> {
    if s.is_empty() {
        return Ok(());
    }
    serde_json::from_str::<serde::de::IgnoredAny>(s)
        .map(|_| ())
        .map_err(|e| {
            c.err(
                field,
                Problem::OutOfRange {
                    value: format!("text that is not JSON ({e})"),
                    allowed: "empty, or a UTF-8 JSON document".to_string(),
                },
            )
        })
}

/// Progress report of a running job.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/JobProgress")]
pub struct JobProgress {
    /// The job reported on.
    pub job_id: u64,
    /// When, and at which step, the report was made.
    pub header: Header,
    /// Fraction of the job done, 0..=1.
    pub fraction: f64,
    /// Engine steps taken by the job so far.
    pub steps_done: u64,
    /// Human-readable progress note, at most 128 bytes of UTF-8.
    pub message: NulString<128>,
}

impl JobProgress {
    /// The progress note.
    pub fn message(&self) -> Result<&str, MsgError> {
        Check { ty: "JobProgress" }.wrap("message", self.message.as_str())
    }

    /// Sets the progress note; fails if longer than 128 bytes or containing NUL.
    pub fn set_message(&mut self, message: &str) -> Result<(), MsgError> {
        Check { ty: "JobProgress" }.wrap("message", self.message.set(message))
    }

    /// Checks the header, `fraction` in 0..=1 and the message.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check { ty: "JobProgress" };
        self.header
            .validate()
            .map_err(|e| e.nested(c.ty, "header"))?;
        c.within("fraction", self.fraction, 0.0, 1.0, "0..=1")?;
        self.message()?;
        Ok(())
    }
}

/// Final result of a job.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/JobResult")]
pub struct JobResult {
    /// The job reported on.
    pub job_id: u64,
    /// When, and at which step, the job ended.
    pub header: Header,
    /// Outcome: [`JobStatus`] code (0 is unset and refused).
    pub status: u32,
    /// Length of `detail` in bytes, at most 4096.
    pub detail_len: u32,
    /// A UTF-8 JSON result document, or the error text, in the first `detail_len` bytes.
    pub detail: ByteBuf<4096>,
}

impl JobResult {
    /// Capacity of `detail`, in bytes.
    pub const DETAIL_CAPACITY: usize = 4096;

    /// A result; fails if `detail` is longer than 4096 bytes or contains NUL.
    pub fn new(
        job_id: u64,
        header: Header,
        status: JobStatus,
        detail: &str,
    ) -> Result<Self, MsgError> {
        let mut r = JobResult {
            job_id,
            header,
            status: status.code(),
            ..JobResult::default()
        };
        r.set_detail(detail)?;
        Ok(r)
    }

    /// The outcome.
    pub fn status(&self) -> Result<JobStatus, MsgError> {
        Check { ty: "JobResult" }.code("status", JobStatus::try_from(self.status))
    }

    /// The result document or error text.
    pub fn detail(&self) -> Result<&str, MsgError> {
        let c = Check { ty: "JobResult" };
        if self.detail_len as usize > Self::DETAIL_CAPACITY {
            return Err(c.err(
                "detail_len",
                Problem::OutOfRange {
                    value: self.detail_len.to_string(),
                    allowed: format!("0..={}", Self::DETAIL_CAPACITY),
                },
            ));
        }
        c.wrap("detail", self.detail.get(self.detail_len))
    }

    /// Sets the detail; fails if longer than 4096 bytes or containing NUL.
    pub fn set_detail(&mut self, detail: &str) -> Result<(), MsgError> {
        self.detail_len = Check { ty: "JobResult" }.wrap("detail", self.detail.set(detail))?;
        Ok(())
    }

    /// Sets the detail, cut to 4096 bytes at a character boundary (error texts can be long).
    pub fn set_detail_truncated(&mut self, detail: &str) {
        self.detail_len = self.detail.set_truncated(detail);
    }

    /// Checks the header, the status, `detail_len <= 4096` and the detail text.
    pub fn validate(&self) -> Result<(), MsgError> {
        self.header
            .validate()
            .map_err(|e| e.nested("JobResult", "header"))?;
        self.status()?;
        self.detail()?;
        Ok(())
    }
}

/// Heartbeat and lifecycle state of a node.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/NodeState")]
pub struct NodeState {
    /// Wall-clock time of the heartbeat, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// Heartbeat counter of this node, from 0.
    pub sequence: u64,
    /// Operating-system process id of the node.
    pub pid: u32,
    /// Primary lifecycle state: [`Lifecycle`] code (0 = unconfigured, 1 = inactive,
    /// 2 = active, 3 = finalized, 4 = error processing).
    pub lifecycle: u8,
    /// Always zero.
    pub _reserved: [u8; 3],
    /// Name of the node, at most 64 bytes of UTF-8.
    pub node_name: NulString<64>,
}

impl NodeState {
    /// The lifecycle state.
    pub fn lifecycle(&self) -> Result<Lifecycle, MsgError> {
        Check { ty: "NodeState" }.code("lifecycle", Lifecycle::try_from(self.lifecycle))
    }

    /// The node name.
    pub fn node_name(&self) -> Result<&str, MsgError> {
        Check { ty: "NodeState" }.wrap("node_name", self.node_name.as_str())
    }

    /// Sets the node name; fails if longer than 64 bytes or containing NUL.
    pub fn set_node_name(&mut self, name: &str) -> Result<(), MsgError> {
        Check { ty: "NodeState" }.wrap("node_name", self.node_name.set(name))
    }

    /// Checks the lifecycle code, the reserved bytes and the node name.
    pub fn validate(&self) -> Result<(), MsgError> {
        self.lifecycle()?;
        Check { ty: "NodeState" }.reserved("_reserved", &self._reserved)?;
        self.node_name()?;
        Ok(())
    }
}

/// A log or event message of a node.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/Event")]
pub struct Event {
    /// When, and at which step, the event happened.
    pub header: Header,
    /// [`Severity`] code: 10 debug, 20 info, 30 warn, 40 error, 50 fatal (as
    /// `rcl_interfaces/msg/Log`).
    pub severity: u8,
    /// Always zero.
    pub _reserved: [u8; 3],
    /// What happened: one of the `Event::CODE_*` constants or a node-specific code.
    pub code: u32,
    /// Human-readable text, at most 256 bytes of UTF-8.
    pub text: NulString<256>,
}

impl Event {
    /// No particular meaning.
    pub const CODE_GENERIC: u32 = 0;
    /// The servo stopped answering; the sim pauses.
    pub const CODE_SERVO_LOST: u32 = 1;
    /// A servo attached; the sim continues.
    pub const CODE_SERVO_ATTACHED: u32 = 2;
    /// The servo law was swapped at the control boundary `header.step`.
    pub const CODE_SERVO_SWAPPED: u32 = 3;
    /// The simulation blew up (NaN, excessive overlap, kinetic-energy jump).
    pub const CODE_BLOW_UP: u32 = 4;
    /// A job event (accepted, started, finished).
    pub const CODE_JOB: u32 = 5;

    /// An event; fails if `text` is longer than 256 bytes or contains NUL.
    pub fn new(
        header: Header,
        severity: Severity,
        code: u32,
        text: &str,
    ) -> Result<Self, MsgError> {
        let mut e = Event {
            header,
            severity: severity.code(),
            code,
            ..Event::default()
        };
        e.set_text(text)?;
        Ok(e)
    }

    /// The severity.
    pub fn severity(&self) -> Result<Severity, MsgError> {
        Check { ty: "Event" }.code("severity", Severity::try_from(self.severity))
    }

    /// The text.
    pub fn text(&self) -> Result<&str, MsgError> {
        Check { ty: "Event" }.wrap("text", self.text.as_str())
    }

    /// Sets the text; fails if longer than 256 bytes or containing NUL.
    pub fn set_text(&mut self, text: &str) -> Result<(), MsgError> {
        Check { ty: "Event" }.wrap("text", self.text.set(text))
    }

    /// Sets the text, cut to 256 bytes at a character boundary (and before a NUL). Returns
    /// whether it was cut.
    pub fn set_text_truncated(&mut self, text: &str) -> bool {
        self.text.set_truncated(text)
    }

    /// Checks the header, the severity, the reserved bytes and the text.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check { ty: "Event" };
        self.header
            .validate()
            .map_err(|e| e.nested(c.ty, "header"))?;
        self.severity()?;
        c.reserved("_reserved", &self._reserved)?;
        self.text()?;
        Ok(())
    }
}

/// A lifecycle transition asked of a servo node: deactivate at a control boundary (the old
/// servo's half of a runtime swap) or shut down. Sent on `/dem/<run>/servo_lifecycle`; the
/// servo named by `node_name` answers with an [`Event`] of code
/// [`LifecycleCommand::EVENT_ACCEPTED`] or [`LifecycleCommand::EVENT_REFUSED`].
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/LifecycleCommand")]
pub struct LifecycleCommand {
    /// When it was sent; `header.step` is the latest step the sender knew of (0 if none).
    pub header: Header,
    /// iceoryx2 node name of the target servo, 1 to 64 bytes of UTF-8.
    pub node_name: NulString<64>,
    /// [`LifecycleTransition`] code: 1 = deactivate at `at_step`, 2 = shut down (0 is unset
    /// and refused).
    pub transition: u8,
    /// Always zero.
    pub _reserved: [u8; 7],
    /// The control boundary (engine step) of a deactivation: the servo answers no boundary at
    /// or after it. Ignored (send 0) for a shutdown.
    pub at_step: u64,
    /// Sequence number chosen by the sender; the answer's text carries it.
    pub sequence: u64,
}

impl LifecycleCommand {
    /// Event code of a servo's answer: the transition is accepted.
    pub const EVENT_ACCEPTED: u32 = 16;
    /// Event code of a servo's answer: the transition is refused (the text says why, and
    /// `header.step` is the last boundary the servo answered).
    pub const EVENT_REFUSED: u32 = 17;

    /// A command for `node_name`; fails if the name is empty, longer than 64 bytes or contains
    /// NUL.
    pub fn new(
        header: Header,
        node_name: &str,
        transition: LifecycleTransition,
        at_step: u64,
        sequence: u64,
    ) -> Result<Self, MsgError> {
        let mut m = LifecycleCommand {
            header,
            transition: transition.code(),
            at_step,
            sequence,
            ..LifecycleCommand::default()
        };
        m.set_node_name(node_name)?;
        Ok(m)
    }

    /// The transition.
    pub fn transition(&self) -> Result<LifecycleTransition, MsgError> {
        Check {
            ty: "LifecycleCommand",
        }
        .code("transition", LifecycleTransition::try_from(self.transition))
    }

    /// The target node's name.
    pub fn node_name(&self) -> Result<&str, MsgError> {
        let c = Check {
            ty: "LifecycleCommand",
        };
        let name = c.wrap("node_name", self.node_name.as_str())?;
        if name.is_empty() {
            return Err(c.err(
                "node_name",
                Problem::OutOfRange {
                    value: "\"\"".to_string(),
                    allowed: "a node name of 1 to 64 bytes".to_string(),
                },
            ));
        }
        Ok(name)
    }

    /// Sets the target node's name; fails if it is empty, longer than 64 bytes or contains
    /// NUL. On error the command is unchanged.
    pub fn set_node_name(&mut self, name: &str) -> Result<(), MsgError> {
        let c = Check {
            ty: "LifecycleCommand",
        };
        let mut buf = self.node_name;
        c.wrap("node_name", buf.set(name))?;
        if name.is_empty() {
            return Err(c.err(
                "node_name",
                Problem::OutOfRange {
                    value: "\"\"".to_string(),
                    allowed: "a node name of 1 to 64 bytes".to_string(),
                },
            ));
        }
        self.node_name = buf;
        Ok(())
    }

    /// Checks the header, the node name, the transition code and the reserved bytes.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check {
            ty: "LifecycleCommand",
        };
        self.header
            .validate()
            .map_err(|e| e.nested(c.ty, "header"))?;
        self.node_name()?;
        self.transition()?;
        c.reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}

/// New targets for the stage a simulator runs (a set-point change while running), from a
/// local tool or, through the bridge, a ROS 2 node. Sent on `/dem/<run>/setpoint`. The
/// simulator applies it at the control boundary `at_step` (0: the next boundary; a step that
/// is not a boundary: the first boundary after it), records the step, and answers on
/// `/dem/<run>/events` with an [`Event`] of code [`SetpointCommand::EVENT_APPLIED`] or
/// [`SetpointCommand::EVENT_REFUSED`] whose text carries `sequence`. Only the stage of a
/// one-stage run or of a `run_stage` job takes set-points: a probe, a preparation or a hold
/// point follows its own protocol and refuses them.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dem_msgs/msg/SetpointCommand")]
pub struct SetpointCommand {
    /// When it was sent; `header.step` is the latest step the sender knew of (0 if none).
    pub header: Header,
    /// Target per component `[11, 22, 12]`: a strain rate (1/t0) where the mode is strain
    /// rate, a stress (force/length) where it is stress. Compression positive. Finite.
    pub targets: [f64; 3],
    /// The control boundary (engine step) from which the targets hold; 0: the next one.
    pub at_step: u64,
    /// Sequence number chosen by the sender; the answer's text carries it.
    pub sequence: u64,
    /// Control mode per component `[11, 22, 12]`: 0 = strain rate, 1 = stress
    /// ([`ServoMode`]).
    pub modes: [u8; 3],
    /// Always zero.
    pub _reserved: [u8; 5],
}

impl SetpointCommand {
    /// Event code of the simulator's answer: the targets were applied at the step named in
    /// the event's header.
    pub const EVENT_APPLIED: u32 = 18;
    /// Event code of the simulator's answer: refused (the text says why).
    pub const EVENT_REFUSED: u32 = 19;

    /// A set-point change to `modes` and `targets` at boundary `at_step` (0: the next one).
    pub fn new(
        header: Header,
        modes: [ServoMode; 3],
        targets: [f64; 3],
        at_step: u64,
        sequence: u64,
    ) -> Self {
        SetpointCommand {
            header,
            targets,
            at_step,
            sequence,
            modes: modes.map(ServoMode::code),
            _reserved: [0; 5],
        }
    }

    /// The control modes.
    pub fn modes(&self) -> Result<[ServoMode; 3], MsgError> {
        servo_modes("SetpointCommand", &self.modes)
    }

    /// Checks the header, that the targets are finite, the modes and the reserved bytes.
    pub fn validate(&self) -> Result<(), MsgError> {
        let c = Check {
            ty: "SetpointCommand",
        };
        self.header
            .validate()
            .map_err(|e| e.nested(c.ty, "header"))?;
        c.finite_all("targets", &self.targets)?;
        self.modes()?;
        c.reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}

// Layouts are part of the shared-memory protocol: any change must be deliberate.
const _: () = {
    use std::mem::{align_of, size_of};
    assert!(size_of::<Header>() == 24);
    assert!(size_of::<CellState>() == 224);
    assert!(size_of::<ServoCommand>() == 176);
    assert!(size_of::<ServoInput>() == 152);
    assert!(size_of::<ParticleRecord>() == 80);
    assert!(size_of::<ContactRecord>() == 64);
    assert!(size_of::<SnapshotHeader>() == 64);
    assert!(size_of::<JobRequest>() == 4112);
    assert!(size_of::<JobProgress>() == 176);
    assert!(size_of::<JobResult>() == 4136);
    assert!(size_of::<NodeState>() == 88);
    assert!(size_of::<Event>() == 288);
    assert!(size_of::<SetpointCommand>() == 24 + 24 + 8 + 8 + 8);
    assert!(size_of::<LifecycleCommand>() == 112);
    assert!(align_of::<LifecycleCommand>() == 8);
    assert!(align_of::<CellState>() == 8);
    assert!(align_of::<ContactRecord>() == 8);
    assert!(align_of::<ServoCommand>() == 8);
    assert!(align_of::<ServoInput>() == 8);
};
