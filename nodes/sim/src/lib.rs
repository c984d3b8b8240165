//! `dem-sim`: a 2D discrete-element engine for polydisperse disks in a deformable bi-periodic
//! cell, with the contact law of the stress-probing study (linear spring-dashpot normal contact,
//! tangential spring with Coulomb friction).
//!
//! The engine knows nothing of transport: a caller owns a [`SimState`], hands it to
//! [`Engine::step`] with the velocity gradient it wants, and reads stress and diagnostics from
//! it. [`programme`] runs preparation and biaxial loading in-process with a servo law of
//! `dem-servo`; later node binaries are thin shells around the same calls.
//!
//! Conventions: lengths in units of the mean diameter `d`, forces per unit thickness,
//! **compression positive** for stress and strain, indices 1 = x (lateral), 2 = y (axial).

pub mod cell;
pub mod checkpoint;
pub mod diagnostics;
pub mod engine;
pub mod error;
pub mod force_blocks;
pub mod forces;
#[cfg(target_arch = "x86_64")]
mod fused_avx2;
pub mod gas;
pub mod huge_pages;
pub mod lammps;
pub mod neighbors;
pub mod oscillation;
pub mod params;
pub mod particles;
pub mod probe;
pub mod probe_trace;
pub mod programme;
pub mod scene;
pub mod share_plan;
#[cfg(target_arch = "x86_64")]
mod simd;
pub mod space_order;
pub mod stability;
pub mod stability_probe;
pub mod stress;
pub mod team;
pub mod tiling;

pub use cell::{Cell, Mat2, Vec2};
pub use engine::{Engine, SimState};
pub use error::{SimError, SimResult};
pub use params::{ContactLaw, DampingModel, TimeStep};
pub use particles::Particles;
