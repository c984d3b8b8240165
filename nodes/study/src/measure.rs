//! Error measures of a setting against the tight reference (DESIGN §7): the relative error of
//! `deps` and of `deps_P = deps - S dsigma` over the probe set, and the errors of the derived
//! flow direction `pi`, yield normal `xi` and plastic modulus `E_P` (the plastic analysis of
//! `dem-analysis` on the set).
//!
//! Aggregate relative error of a set of vectors `x_k` against `r_k`:
//! `sqrt(sum |x_k - r_k|^2 / sum |r_k|^2)` (Euclidean norm over the three tensor components),
//! which weighs each probe by its size and is not dominated by one small probe; the largest
//! per-probe `|x_k - r_k| / |r_k|` is reported beside it.

use dem_analysis::{PlasticOptions, ProbeSample, Stiffness, analyse_probes};
use serde::{Deserialize, Serialize};

use crate::runner::ProbeRun;

/// pi, xi and E_P of a probe set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Derived {
    /// Angle of the flow direction `pi` from the eps11 axis, degrees.
    pub pi_deg: f64,
    /// Angle of the yield normal `xi` from the dsigma11 axis, degrees.
    pub xi_deg: f64,
    /// Plastic modulus over the pressure, `E_P / P`.
    pub e_p_over_p: f64,
    /// Plastic probes the flow direction was measured on.
    pub plastic_probes: usize,
}

/// pi, xi and E_P of the converged probes of `runs`, or why they cannot be had.
pub fn derive(runs: &[ProbeRun], stiffness: &Stiffness, pressure: f64) -> Result<Derived, String> {
    let samples: Vec<ProbeSample> = runs
        .iter()
        .filter_map(|r| {
            r.deps.map(|deps| ProbeSample {
                direction: r.key.direction,
                level: r.key.level,
                dsigma: r.spec.dsigma,
                deps,
                converged: r.converged,
            })
        })
        .collect();
    let a = analyse_probes(&samples, &stiffness.s, pressure, &PlasticOptions::default())
        .map_err(|e| e.to_string())?;
    Ok(Derived {
        pi_deg: a.flow.angle_deg,
        xi_deg: a.yield_fit.angle_deg,
        e_p_over_p: a.yield_fit.e_p_over_p,
        plastic_probes: a.flow.probes,
    })
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Aggregate and largest per-pair relative error of `pairs` `(x, reference)`; `None` when
/// there is no pair or the reference is zero.
pub fn relative_error(pairs: &[([f64; 3], [f64; 3])]) -> Option<(f64, f64)> {
    let (mut num, mut den, mut worst) = (0.0, 0.0, 0.0f64);
    for (x, r) in pairs {
        let d = norm(sub(*x, *r));
        let rn = norm(*r);
        num += d * d;
        den += rn * rn;
        if rn > 0.0 {
            worst = worst.max(d / rn);
        }
    }
    (den > 0.0).then(|| ((num / den).sqrt(), worst))
}

/// The difference of two angles in degrees, wrapped to (-180, 180].
pub fn angle_difference(a: f64, b: f64) -> f64 {
    let mut d = (a - b) % 360.0;
    if d > 180.0 {
        d -= 360.0;
    } else if d <= -180.0 {
        d += 360.0;
    }
    d
}

/// The errors of one setting.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Errors {
    /// Aggregate relative error of `deps` over the non-control probes.
    pub deps: Option<f64>,
    /// Largest per-probe relative error of `deps`.
    pub deps_max: Option<f64>,
    /// Aggregate relative error of `deps_P` over the probes that are plastic in the reference.
    pub deps_p: Option<f64>,
    /// `pi - pi_ref`, degrees.
    pub pi_deg: Option<f64>,
    /// `xi - xi_ref`, degrees.
    pub xi_deg: Option<f64>,
    /// `E_P / E_P,ref - 1`.
    pub e_p: Option<f64>,
}

/// The errors of `runs` against `reference` (matched by probe key; the control probe is left
/// out of the deps errors). `plastic_in_reference` selects the probes of the `deps_P` error:
/// those whose reference `|deps_P|` is above `plastic_floor`.
pub fn errors(
    runs: &[ProbeRun],
    reference: &[ProbeRun],
    stiffness: &Stiffness,
    plastic_floor: f64,
    derived: Option<&Derived>,
    reference_derived: Option<&Derived>,
) -> Errors {
    let mut total = Vec::new();
    let mut plastic = Vec::new();
    for r in runs.iter().filter(|r| r.key.level > 0) {
        let Some(x) = r.deps.filter(|_| r.converged) else {
            continue;
        };
        let Some(reference) = reference
            .iter()
            .find(|q| q.key == r.key)
            .and_then(|q| q.deps.filter(|_| q.converged))
        else {
            continue;
        };
        total.push((x, reference));
        let elastic = stiffness.elastic_strain(r.spec.dsigma);
        let (xp, rp) = (sub(x, elastic), sub(reference, elastic));
        if norm(rp) > plastic_floor {
            plastic.push((xp, rp));
        }
    }
    let deps = relative_error(&total);
    let mut e = Errors {
        deps: deps.map(|d| d.0),
        deps_max: deps.map(|d| d.1),
        deps_p: relative_error(&plastic).map(|d| d.0),
        ..Errors::default()
    };
    if let (Some(d), Some(r)) = (derived, reference_derived) {
        e.pi_deg = Some(angle_difference(d.pi_deg, r.pi_deg));
        e.xi_deg = Some(angle_difference(d.xi_deg, r.xi_deg));
        e.e_p = Some(d.e_p_over_p / r.e_p_over_p - 1.0);
    }
    e
}

/// The departure of `deps` from the elastic `S dsigma` over the non-control probes
/// (aggregate and largest), and the mean `|S dsigma|` (for the noise-floor test of the
/// amplitude knob).
pub fn elastic_departure(runs: &[ProbeRun], stiffness: &Stiffness) -> (Option<(f64, f64)>, f64) {
    let pairs: Vec<_> = runs
        .iter()
        .filter(|r| r.key.level > 0 && r.converged)
        .filter_map(|r| r.deps.map(|d| (d, stiffness.elastic_strain(r.spec.dsigma))))
        .collect();
    let mean = if pairs.is_empty() {
        0.0
    } else {
        pairs.iter().map(|(_, e)| norm(*e)).sum::<f64>() / pairs.len() as f64
    };
    (relative_error(&pairs), mean)
}

/// `|deps|` of the control probe of `runs`, if it ran.
pub fn control_noise(runs: &[ProbeRun]) -> Option<f64> {
    runs.iter()
        .find(|r| r.key.level == 0)
        .and_then(|r| r.deps)
        .map(norm)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_error_weighs_by_size() {
        let pairs = [
            ([1.01, 0.0, 0.0], [1.0, 0.0, 0.0]),
            ([0.0, 0.2, 0.0], [0.0, 0.1, 0.0]),
        ];
        let (agg, worst) = relative_error(&pairs).unwrap();
        assert!((worst - 1.0).abs() < 1e-12);
        let expect = ((0.01f64.powi(2) + 0.1f64.powi(2)) / (1.0 + 0.01)).sqrt();
        assert!((agg - expect).abs() < 1e-12);
        assert!(relative_error(&[]).is_none());
    }

    #[test]
    fn angles_wrap() {
        assert_eq!(angle_difference(359.0, 1.0), -2.0);
        assert_eq!(angle_difference(1.0, 359.0), 2.0);
        assert_eq!(angle_difference(190.0, 10.0), 180.0);
    }
}
