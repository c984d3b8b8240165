//! Owned snapshots: the header and records of a particle or contact snapshot in one value, for
//! MCAP logging, replay and the DDS bridge (on shared memory they travel as a slice with the
//! [`SnapshotHeader`] as user header).

use crate::codes::SnapshotKind;
use crate::error::MsgError;
use crate::types::{ContactRecord, Header, ParticleRecord, SnapshotHeader};

/// Every disk of the specimen at one step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ParticleSnapshot {
    /// Stamp, cell matrix, `count == particles.len()` and `kind == Particles`.
    pub header: SnapshotHeader,
    /// The disks, in the engine's particle order.
    pub particles: Vec<ParticleRecord>,
}

impl ParticleSnapshot {
    /// A snapshot of `particles`, with the header's count and kind filled in.
    ///
    /// # Errors
    /// If there are more than `u32::MAX` particles.
    pub fn new(
        header: Header,
        cell_matrix: [f64; 4],
        particles: Vec<ParticleRecord>,
    ) -> Result<Self, MsgError> {
        let count = count_of("ParticleSnapshot", "particles", particles.len())?;
        Ok(ParticleSnapshot {
            header: SnapshotHeader::new(header, cell_matrix, SnapshotKind::Particles, count),
            particles,
        })
    }

    /// Checks the header (kind, count) and every record. Errors name `ParticleSnapshot` and
    /// the path in this struct (`header.count`, `particles[3].radius`).
    pub fn validate(&self) -> Result<(), MsgError> {
        self.header
            .validate_particles(&self.particles)
            .map_err(|e| rehome(e, "ParticleSnapshot"))
    }
}

/// The force-carrying contact network at one step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ContactSnapshot {
    /// Stamp, cell matrix, `count == contacts.len()` and `kind == Contacts`.
    pub header: SnapshotHeader,
    /// The contacts, in the engine's contact order.
    pub contacts: Vec<ContactRecord>,
}

impl ContactSnapshot {
    /// A snapshot of `contacts`, with the header's count and kind filled in.
    ///
    /// # Errors
    /// If there are more than `u32::MAX` contacts.
    pub fn new(
        header: Header,
        cell_matrix: [f64; 4],
        contacts: Vec<ContactRecord>,
    ) -> Result<Self, MsgError> {
        let count = count_of("ContactSnapshot", "contacts", contacts.len())?;
        Ok(ContactSnapshot {
            header: SnapshotHeader::new(header, cell_matrix, SnapshotKind::Contacts, count),
            contacts,
        })
    }

    /// Checks the header (kind, count) and every record. Errors name `ContactSnapshot` and
    /// the path in this struct (`header.count`, `contacts[3].overlap`).
    pub fn validate(&self) -> Result<(), MsgError> {
        self.header
            .validate_contacts(&self.contacts)
            .map_err(|e| rehome(e, "ContactSnapshot"))
    }
}

fn count_of(ty: &'static str, field: &str, len: usize) -> Result<u32, MsgError> {
    u32::try_from(len).map_err(|_| {
        MsgError::field(
            ty,
            field,
            crate::error::Problem::OutOfRange {
                value: format!("{len} records"),
                allowed: format!("at most {} records", u32::MAX),
            },
        )
    })
}

/// Errors of the embedded `SnapshotHeader` become errors of its `header` field.
fn rehome(e: MsgError, ty: &'static str) -> MsgError {
    if e.type_name() == Some("SnapshotHeader") {
        e.nested(ty, "header")
    } else {
        e
    }
}
