//! Where the stiffness matrix becomes singular: a sweep of one knob that lowers the rigidity
//! of a contact network, with the stiffness analysed at every setting.
//!
//! Two knobs, named as on the command line:
//!
//! - `stiffness.kt_ratio`: the tangential contact stiffness `K_T` set to this multiple of
//!   `K_N` (dimensionless, `0..=1e3`). A disk network of coordination `z*` (non-rattlers) is
//!   rigid in 2D above `z* = 3` with friction (`3 N*` DOFs, 2 constraints per contact) and
//!   above `z* = 4` without (`2 N*` DOFs, 1 constraint per contact). So on a network with
//!   `3 < z* < 4`, lowering `K_T` leaves it rigid down to `K_T = 0`, but its softest modes
//!   soften in proportion to `K_T`, and at `K_T = 0` it has floppy modes: one rotation per
//!   disk, plus `2 N* - 2 - rank(normal constraints) >= 2 N* - 2 - N_c` translational ones.
//! - `stiffness.removed_fraction`: this fraction of the force-carrying contacts (`0..1`)
//!   removed, weakest normal force first (ties by index), rattlers then removed recursively
//!   as always. `z*` falls; floppy modes appear near `z* = 3` (with friction).
//!
//! At each setting the analysis is run twice: with [`FloppyPolicy::Error`] (does it stop,
//! and with which message) and with [`FloppyPolicy::Condense`] (the floppy count, the lowest
//! generalised eigenvalues of `K_uu` and the moduli of the rigid rest). Deterministic.

use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;
use crate::network::NetworkSnapshot;
use crate::stiffness::{FloppyPolicy, Stiffness, StiffnessOptions, find_rattlers, stiffness};

/// The knob of a rigidity sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RigidityKnob {
    /// `K_T / K_N`, dimensionless, `0..=1e3` (`stiffness.kt_ratio`).
    #[serde(rename = "stiffness.kt_ratio")]
    KtRatio,
    /// Fraction of the force-carrying contacts removed, weakest first, `0..1`
    /// (`stiffness.removed_fraction`).
    #[serde(rename = "stiffness.removed_fraction")]
    RemovedFraction,
}

impl RigidityKnob {
    /// The knob's name (`stiffness.kt_ratio`).
    pub fn name(self) -> &'static str {
        match self {
            RigidityKnob::KtRatio => "stiffness.kt_ratio",
            RigidityKnob::RemovedFraction => "stiffness.removed_fraction",
        }
    }

    /// A file-name-safe form of the name (`stiffness_kt_ratio`).
    pub fn file_stem(self) -> String {
        self.name().replace('.', "_")
    }

    /// The knob by name; the error lists the names.
    pub fn from_name(name: &str) -> Result<Self, AnalysisError> {
        match name {
            "stiffness.kt_ratio" => Ok(RigidityKnob::KtRatio),
            "stiffness.removed_fraction" => Ok(RigidityKnob::RemovedFraction),
            other => Err(AnalysisError::invalid(
                "knob",
                other,
                "allowed `stiffness.kt_ratio` or `stiffness.removed_fraction`",
            )),
        }
    }

    /// Checks one value of the knob; the error names the field and the allowed range.
    pub fn check(self, field: &str, v: f64) -> Result<(), AnalysisError> {
        let ok = match self {
            RigidityKnob::KtRatio => v.is_finite() && (0.0..=1e3).contains(&v),
            RigidityKnob::RemovedFraction => v.is_finite() && (0.0..1.0).contains(&v),
        };
        if ok {
            return Ok(());
        }
        let allowed = match self {
            RigidityKnob::KtRatio => "allowed 0..=1e3 (K_T / K_N)",
            RigidityKnob::RemovedFraction => "allowed 0 <= f < 1 (fraction of contacts)",
        };
        Err(AnalysisError::invalid(field, v, allowed))
    }
}

/// What to sweep, on which base setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigiditySweep {
    /// The knob swept.
    pub knob: RigidityKnob,
    /// Its values, in the order run (1..=200 of them).
    pub values: Vec<f64>,
    /// `K_T / K_N` while the other knob is swept (`None`: the network's own).
    pub kt_ratio: Option<f64>,
    /// Removed fraction while the other knob is swept.
    pub removed_fraction: f64,
    /// Rattler threshold and floppy tolerance (`floppy` is ignored: both policies are run).
    pub options: StiffnessOptions,
}

impl RigiditySweep {
    /// Checks every value and the base setting; the error names the field and the range.
    pub fn check(&self) -> Result<(), AnalysisError> {
        if self.values.is_empty() || self.values.len() > 200 {
            return Err(AnalysisError::invalid(
                format!("{}.values", self.knob.name()),
                format!("{} values", self.values.len()),
                "allowed 1..=200 values",
            ));
        }
        for (k, &v) in self.values.iter().enumerate() {
            self.knob
                .check(&format!("{}.values[{k}]", self.knob.name()), v)?;
        }
        if let Some(r) = self.kt_ratio {
            RigidityKnob::KtRatio.check(RigidityKnob::KtRatio.name(), r)?;
        }
        RigidityKnob::RemovedFraction
            .check(RigidityKnob::RemovedFraction.name(), self.removed_fraction)?;
        let tol = self.options.floppy_tolerance;
        if !(tol.is_finite() && tol > 0.0 && tol < 1.0) {
            return Err(AnalysisError::invalid(
                "stiffness.floppy_tolerance",
                tol,
                "allowed 0 < tolerance < 1",
            ));
        }
        let reg = self.options.regularisation;
        if !(reg.is_finite() && reg > 0.0 && reg < tol) {
            return Err(AnalysisError::invalid(
                "stiffness.regularisation",
                reg,
                "allowed 0 < regularisation < floppy_tolerance",
            ));
        }
        if !(1..=16).contains(&self.options.min_contacts) {
            return Err(AnalysisError::invalid(
                "stiffness.min_contacts",
                self.options.min_contacts,
                "allowed 1..=16",
            ));
        }
        Ok(())
    }
}

/// Macroscopic moduli of the condensed stiffness, force/length (stress), compression
/// positive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Moduli {
    /// Bulk modulus `dp / d(e11 + e22)` under isotropic strain, `p = (s11 + s22)/2`:
    /// `(C11 + C12 + C21 + C22) / 4` in the (11, 22) block of C.
    pub bulk: f64,
    /// Shear modulus `ds12 / (2 de12)`: `C[2][2] / 2`.
    pub shear: f64,
    /// Smallest eigenvalue of the energy form `K*/A`: the stiffness of the softest
    /// macroscopic strain.
    pub weakest: f64,
}

impl Moduli {
    /// The moduli of a condensed stiffness.
    pub fn of(s: &Stiffness) -> Self {
        let c = &s.c;
        let f = &s.energy_form;
        let eig = nalgebra::Matrix3::from_fn(|a, b| f[a][b]).symmetric_eigenvalues();
        Moduli {
            bulk: 0.25 * (c[0][0] + c[0][1] + c[1][0] + c[1][1]),
            shear: 0.5 * c[2][2],
            weakest: eig.min(),
        }
    }
}

/// The analysis of the network at one setting of the knob.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigidityPoint {
    /// The knob's value.
    pub value: f64,
    /// `K_T / K_N` used, dimensionless.
    pub kt_ratio: f64,
    /// Force-carrying contacts removed (weakest first).
    pub removed_contacts: usize,
    /// Non-rattler disks `N*`.
    pub active_particles: usize,
    /// Force-carrying contacts between non-rattlers `N_c`.
    pub active_contacts: usize,
    /// `z* = 2 N_c / N*` (0 without a network).
    pub z_star: f64,
    /// Particle DOFs `3 N* - 2` (global translation fixed).
    pub dofs: usize,
    /// Scalar constraints: 2 per contact with `K_T > 0`, 1 with `K_T = 0`.
    pub constraints: usize,
    /// Floppy modes found (generalised eigenvalue below the tolerance), rotations of an
    /// unconstrained disk included; `None` when the condensation failed before counting.
    pub floppy_modes: Option<usize>,
    /// Of those, the modes that are mostly rotation (rotational share above 1/2).
    pub rotational_modes: Option<usize>,
    /// Smallest generalised eigenvalue of `K_uu z = lambda D z`, dimensionless.
    pub smallest_eigenvalue: Option<f64>,
    /// Smallest one above the floppy tolerance (the softest mode of the rigid part).
    pub smallest_rigid_eigenvalue: Option<f64>,
    /// The error of the analysis with `stiffness.floppy = "error"` (`None`: it ran).
    pub stopped: Option<String>,
    /// Moduli with `stiffness.floppy = "condense"`, force/length.
    pub moduli: Option<Moduli>,
    /// The error of the condensation, if it failed.
    pub condense_error: Option<String>,
}

impl RigidityPoint {
    /// Whether the analysis with `stiffness.floppy = "error"` stopped with `FloppyModes`.
    pub fn stopped_floppy(&self) -> bool {
        self.stopped.is_some() && self.floppy_modes.is_some_and(|f| f > 0)
    }

    /// `dofs - constraints`: by Maxwell-Calladine, floppy modes minus states of self-stress.
    pub fn maxwell_count(&self) -> i64 {
        self.dofs as i64 - self.constraints as i64
    }
}

/// The network of a setting: `K_T = kt_ratio K_N`, and the weakest `removed_fraction` of the
/// force-carrying contacts made force-free. Returns it with the number removed.
pub fn modified_network(
    net: &NetworkSnapshot,
    kt_ratio: Option<f64>,
    removed_fraction: f64,
) -> (NetworkSnapshot, usize) {
    let mut out = net.clone();
    if let Some(r) = kt_ratio {
        out.kt = r * net.kn;
    }
    let mut carrying: Vec<usize> = (0..net.contacts.len())
        .filter(|&k| net.contacts[k].normal_force > 0.0)
        .collect();
    carrying.sort_by(|&a, &b| {
        net.contacts[a]
            .normal_force
            .total_cmp(&net.contacts[b].normal_force)
            .then(a.cmp(&b))
    });
    let removed = ((removed_fraction * carrying.len() as f64).round() as usize).min(carrying.len());
    for &k in &carrying[..removed] {
        out.contacts[k].normal_force = 0.0;
    }
    (out, removed)
}

/// Runs the sweep on `net` (validated first). Errors only for invalid input; a setting where
/// the analysis fails is a point with the error recorded.
pub fn rigidity_sweep(
    net: &NetworkSnapshot,
    sweep: &RigiditySweep,
) -> Result<Vec<RigidityPoint>, AnalysisError> {
    net.validate()?;
    sweep.check()?;
    Ok(sweep
        .values
        .iter()
        .map(|&value| {
            let (kt, removed) = match sweep.knob {
                RigidityKnob::KtRatio => (Some(value), sweep.removed_fraction),
                RigidityKnob::RemovedFraction => (sweep.kt_ratio, value),
            };
            let (m, removed) = modified_network(net, kt, removed);
            analyse_point(&m, value, removed, &sweep.options)
        })
        .collect())
}

/// The analysis of one modified network.
fn analyse_point(
    net: &NetworkSnapshot,
    value: f64,
    removed_contacts: usize,
    options: &StiffnessOptions,
) -> RigidityPoint {
    let r = find_rattlers(net, options.min_contacts);
    let active_particles = r.active.iter().filter(|&&a| a).count();
    let active_contacts = r.active_contacts.len();
    let per_contact = if net.kt > 0.0 { 2 } else { 1 };
    let error = StiffnessOptions {
        floppy: FloppyPolicy::Error,
        ..*options
    };
    let condense = StiffnessOptions {
        floppy: FloppyPolicy::Condense,
        ..*options
    };
    let stopped = stiffness(net, &error).err();
    let mut p = RigidityPoint {
        value,
        kt_ratio: net.kt / net.kn,
        removed_contacts,
        active_particles,
        active_contacts,
        z_star: if active_particles > 0 {
            2.0 * active_contacts as f64 / active_particles as f64
        } else {
            0.0
        },
        dofs: (3 * active_particles).saturating_sub(2),
        constraints: per_contact * active_contacts,
        floppy_modes: None,
        rotational_modes: None,
        smallest_eigenvalue: None,
        smallest_rigid_eigenvalue: None,
        stopped: stopped.as_ref().map(|e| e.to_string()),
        moduli: None,
        condense_error: None,
    };
    match stiffness(net, &condense) {
        Ok(s) => {
            p.floppy_modes = Some(s.floppy_modes.len());
            p.rotational_modes = Some(
                s.floppy_modes
                    .iter()
                    .filter(|m| m.rotational_fraction > 0.5)
                    .count(),
            );
            p.smallest_eigenvalue = s.lowest_eigenvalues.smallest;
            p.smallest_rigid_eigenvalue = s.lowest_eigenvalues.smallest_rigid;
            p.moduli = Some(Moduli::of(&s));
        }
        Err(e) => {
            if let AnalysisError::FloppyModes { count, .. } = &e {
                p.floppy_modes = Some(*count);
            }
            p.condense_error = Some(e.to_string());
        }
    }
    // a singular condensed C (no compliance) still has a floppy count from the error path
    if p.floppy_modes.is_none()
        && let Some(AnalysisError::FloppyModes { count, .. }) = &stopped
    {
        p.floppy_modes = Some(*count);
    }
    p
}
