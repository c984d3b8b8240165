//! Helpers shared by the engine's tests.
#![allow(dead_code)]

use std::path::PathBuf;

use dem_sim::programme::{LAB_CHECKPOINT, Lab};
use dem_sim::{Cell, ContactLaw, DampingModel, Particles, SimState, Vec2};

/// Mass of a disk of diameter 1 at density 1.
pub const M1: f64 = std::f64::consts::PI / 4.0;

/// A contact law with explicit fields and the global dashpot.
pub fn law(kn: f64, mu: f64, zeta: f64) -> ContactLaw {
    ContactLaw {
        kn,
        kt: kn,
        mu,
        zeta,
        typical_mass: M1,
        damping: DampingModel::Global,
    }
}

/// Disks of the given physical positions and radii (density 1) in `cell`.
pub fn disks(cell: &Cell, r: &[Vec2], radius: &[f64]) -> Particles {
    let inv = cell.h.try_inverse().expect("cell is invertible");
    Particles::new(r.iter().map(|x| inv * x).collect(), radius.to_vec(), 1.0).expect("valid disks")
}

/// A state with the given disks and time step.
pub fn state(particles: Particles, cell: Cell, law: ContactLaw, dt: f64) -> SimState {
    SimState::new(particles, cell, law, dt, 0.1).expect("valid state")
}

/// Path of a committed fixture.
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// The committed equilibrated A4 specimen (400 disks, P = 1, kappa = 1e4, friction restored).
pub fn a4_lab() -> Lab {
    dem_sim::checkpoint::load(&fixture("a4_400.lab.json"), LAB_CHECKPOINT).expect("fixture loads")
}

/// Runs `f` in a dedicated pool of `threads` threads.
pub fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
        .install(f)
}
