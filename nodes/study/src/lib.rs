//! `dem_study`: speed against accuracy (DESIGN §7). On one fixed, finely equilibrated
//! investigation point of a campaign's specimen, a study sweeps one knob at a time (time-step
//! factor, probe ramp rate, equilibrium tolerances, servo law, gains and control period,
//! damping, probe amplitude, number of disks), runs the same probes at every setting, and
//! charts wall time against the error relative to a tight reference run (computed once and
//! cached). Settings past a method's limit are run too: they fail with an error that names the
//! cause and the knob, and the chart shows where.
//!
//! - [`spec`]: the study file (TOML) and the knobs;
//! - [`settings`]: the value of every knob for one run and how it is applied;
//! - [`specimen`]: the investigation point, made like a campaign makes it, cached;
//! - [`runner`]: the probe set at one setting, probes in parallel;
//! - [`measure`]: the error measures (deps, deps_P, pi, xi, E_P);
//! - [`study`]: the run (reference, sweeps, Pareto fronts, defaults);
//! - [`chart`], [`outputs`]: charts (SVG, PNG), CSV, JSON and the Markdown summary;
//! - [`rigidity`], [`rigidity_chart`]: where the stiffness matrix becomes singular, a sweep
//!   of `stiffness.kt_ratio` or `stiffness.removed_fraction` on a network snapshot, charted
//!   with the rigidity boundary (the command `dem-rigidity`).
//!
//! Units: the scene's `P`, `d`, `t0 = sqrt(m/P)`; strains dimensionless, compression positive.
//! Results do not depend on the number of parallel probes (each probe is deterministic and
//! independent); wall times do.

#![warn(missing_docs)]

pub mod chart;
pub mod measure;
pub mod outputs;
pub mod rigidity;
pub mod rigidity_chart;
pub mod runner;
pub mod settings;
pub mod spec;
pub mod specimen;
pub mod study;

pub use spec::{Knob, KnobValue, StudyFile};
pub use study::{Event, RunOptions, StudyResult, run_study};
