//! `dem_analysis`: the elastic stiffness matrix of an equilibrated DEM contact network and the
//! plastic analysis of stress probes (DESIGN §4, paper §3).
//!
//! - [`network`]: the input, a [`NetworkSnapshot`] of particles and contacts, validated.
//! - [`stiffness`]: the elastic matrix (every force-carrying contact, sliding or not, with
//!   `K_N` and `K_T`), recursive rattler removal, floppy-mode detection and the static
//!   condensation to the macroscopic 3x3 stiffness `C` and compliance `S = C^-1`, by a sparse
//!   Cholesky factorisation (faer), plus a dense cross-check.
//! - [`plastic`]: `deps_P = deps - S dsigma` per probe, noise floor, flow direction `pi`,
//!   yield normal `xi`, plastic modulus `E_P` and the linear range of amplitudes.
//! - [`input`]: what the analysis of a campaign needs ([`RunInput`]: manifest fields, a network
//!   per investigation point, the probes), read from a run directory by
//!   [`RunInput::from_dir`] or built by another source (live subscriber, MCAP replay).
//! - [`live`]: the campaign's result documents and networks on its topics, assembled into a
//!   [`RunInput`] ([`live::Assembler`]); [`sources`]: live subscribers and MCAP logs.
//! - [`run`]: the analysis of a campaign ([`analyse`], [`analyse_run`]) and its outputs
//!   ([`write_outputs`]: `summary.json`, `probes_analysis.csv`, figures, `report.md`).
//! - [`figures`]: the paper's figures as SVG (plotters) and PNG (resvg, embedded font).
//! - [`report`]: the Markdown report.
//! - [`rigidity`]: where the stiffness matrix becomes singular: a sweep of `K_T / K_N` or of
//!   the fraction of contacts removed, with floppy modes, lowest eigenvalues and moduli.
//!
//! Conventions: lengths in the mean diameter d, forces per unit length of disk, stresses and
//! stiffnesses C in force/length. Stress and strain are **compression positive**, components
//! ordered `[11, 22, 12]` with index 1 = x, 2 = y, and `12` the **tensor** shear component
//! (engineering shear strain is `2 e12`). Rotations are counter-clockwise positive. Results
//! are deterministic (sequential, no hash-map iteration in the numerics): bit-identical run
//! to run. The crate does not depend on the engine (only on the messages, the service QoS of
//! `dem-ports` and the MCAP reader of `dem-recorder`).

#![warn(missing_docs)]
// Index loops over 3x3 matrices and DOF vectors read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

pub mod error;
pub mod figures;
pub mod input;
pub mod live;
pub mod network;
pub mod plastic;
pub mod report;
pub mod rigidity;
pub mod run;
pub mod sources;
pub mod stiffness;

pub use error::AnalysisError;
pub use input::{LoadingCurve, PointInput, ProbeInput, RunInput, RunMeta};
pub use network::{Contact, NetworkSnapshot, Particle};
pub use plastic::{
    FlowDirection, LinearRange, PlasticAnalysis, PlasticOptions, ProbeResult, ProbeSample,
    YieldFit, analyse_probes,
};
pub use run::{
    AnalysisOptions, Outputs, PointAnalysis, PointSummary, RunAnalysis, Summary, analyse,
    analyse_run, analyse_run_with, analyse_with, write_outputs,
};
pub use stiffness::{
    Assembly, FloppyMode, FloppyPolicy, GeometricEffect, LowestEigenvalues, Rattlers, Stiffness,
    StiffnessOptions, find_rattlers, geometric_effect, stiffness, stiffness_dense,
};
