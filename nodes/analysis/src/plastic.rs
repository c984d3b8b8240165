//! Plastic analysis of a stress-probe campaign (DESIGN §4, paper §3).
//!
//! For every converged probe, `deps_E = S dsigma` and `deps_P = deps - deps_E` (tensor
//! components (11, 22, 12), compression positive, `e12` the tensor shear). `|deps_P|` is the
//! Euclidean norm in the (eps11, eps22) plane (the probes live in the principal-stress plane).
//!
//! 1. **Noise floor**: the largest `|deps|` of the converged zero-amplitude control probes
//!    (`level == 0`, `dsigma = 0`, so `deps_P = deps`). A probe is *plastic* when
//!    `|deps_P| > noise_factor * noise_floor`.
//! 2. **Flow direction** `pi`: the principal axis of `sum deps_P deps_P^T` over the plastic
//!    probes in the (eps11, eps22) plane, oriented so that the sum of the projections is
//!    positive; its angle from the eps11 axis in [0, 360) degrees; spread = RMS of the axial
//!    angle between each plastic probe's `deps_P` and `pi`.
//! 3. **Yield normal** `xi = (cos a, sin a)` in the (dsigma11, dsigma22) plane: for each
//!    candidate a, over the converged probes of the amplitude range, the probes with
//!    `x = dsigma . xi >= 0` are fitted by least squares with `|deps_P| = x / E_P + offset`
//!    and those with `x < 0` are predicted `|deps_P| = 0` (the flow rule, Eq. 2 of the paper);
//!    `a` minimises the total squared residual (scan every `scan_step_deg`, then golden
//!    section). Reported: the angle, `E_P` (force/length), the offset (strain), R^2 and RMS
//!    residual of the loading probes, RMS `|deps_P|` of the unloading ones, and the
//!    non-associativity angle `angle(xi) - angle(pi)` in (-180, 180].
//! 4. **Linear range**: starting at the first level with a plastic probe, the largest level k
//!    such that for every k' <= k the line fitted on levels first..k' reproduces every loading
//!    probe of those levels within `linearity_tolerance`, relative to the largest predicted
//!    `|deps_P|` of the probe's level (homogeneity of degree 1). The recommended amplitude
//!    range is [first level above the noise floor, end of the linear range]; xi is fitted on
//!    it (two passes: range from a fit on all levels, then refit).

use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;
use crate::stiffness::mat3_vec;

/// One stress probe: the imposed stress increment and the measured strain increment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbeSample {
    /// Direction index in the principal-stress plane (0..16 in the paper's rose), reporting only.
    pub direction: u32,
    /// Amplitude level: 0 = zero-amplitude control probe, 1.. = multiples of the base amplitude.
    pub level: u32,
    /// Stress increment `[ds11, ds22, ds12]`, force/length, compression positive, tensor.
    pub dsigma: [f64; 3],
    /// Measured strain increment `[de11, de22, de12]`, dimensionless, compression positive,
    /// `de12` the tensor component.
    pub deps: [f64; 3],
    /// Whether the probe reached equilibrium; non-converged probes are excluded and counted.
    pub converged: bool,
}

/// Options of the probe analysis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlasticOptions {
    /// A probe is plastic when `|deps_P| > noise_factor * noise_floor`. Default 3.
    pub noise_factor: f64,
    /// Used instead of the control probes when none is given (strain, >= 0); also a lower
    /// bound of the noise floor. Default 0.
    pub min_noise_floor: f64,
    /// Tolerance of the homogeneity test of the linear range (relative). Default 0.1.
    pub linearity_tolerance: f64,
    /// Angle step of the scan for xi, degrees. Default 0.5.
    pub scan_step_deg: f64,
    /// Fit xi on these levels `[first, last]` (inclusive) instead of the recommended range.
    pub levels: Option<[u32; 2]>,
}

impl Default for PlasticOptions {
    fn default() -> Self {
        PlasticOptions {
            noise_factor: 3.0,
            min_noise_floor: 0.0,
            linearity_tolerance: 0.1,
            scan_step_deg: 0.5,
            levels: None,
        }
    }
}

/// The partition of one converged probe.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProbeResult {
    /// Index of the probe in the input.
    pub index: usize,
    /// Direction index, as given.
    pub direction: u32,
    /// Amplitude level, as given.
    pub level: u32,
    /// The stress increment, as given, force/length.
    pub dsigma: [f64; 3],
    /// `deps_E = S dsigma`, tensor components, compression positive.
    pub deps_e: [f64; 3],
    /// `deps_P = deps - deps_E`, tensor components, compression positive.
    pub deps_p: [f64; 3],
    /// `|deps_P|` in the (eps11, eps22) plane.
    pub norm_p: f64,
    /// Whether `norm_p` exceeds the plastic threshold.
    pub plastic: bool,
}

/// The plastic flow direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlowDirection {
    /// Unit vector `pi` in the (eps11, eps22) plane.
    pub pi: [f64; 2],
    /// Angle of `pi` from the eps11 axis, counter-clockwise, degrees in [0, 360)
    /// (135 isochoric, larger dilatant).
    pub angle_deg: f64,
    /// RMS of the axial angle between each plastic `deps_P` and `pi`, degrees.
    pub spread_deg: f64,
    /// Number of plastic probes used.
    pub probes: usize,
    /// Plastic probes whose `deps_P . pi < 0`.
    pub against: usize,
}

/// The fit of the yield normal and the plastic modulus.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct YieldFit {
    /// Unit vector `xi` in the (dsigma11, dsigma22) plane.
    pub xi: [f64; 2],
    /// Angle of `xi` from the dsigma11 axis, degrees in [0, 360).
    pub angle_deg: f64,
    /// Plastic modulus `E_P = 1 / slope`, force/length (stress).
    pub e_p: f64,
    /// `E_P / P`, dimensionless.
    pub e_p_over_p: f64,
    /// Offset of the line at `dsigma . xi = 0`, strain.
    pub offset: f64,
    /// Coefficient of determination of the loading probes (`dsigma . xi >= 0`).
    pub r2: f64,
    /// RMS residual of the loading probes, strain.
    pub rms_residual: f64,
    /// RMS `|deps_P|` of the unloading probes (`dsigma . xi < 0`), strain (~0 by the flow rule).
    pub unloading_rms: f64,
    /// Number of loading probes fitted.
    pub loading: usize,
    /// Number of unloading probes.
    pub unloading: usize,
    /// The amplitude levels used, inclusive.
    pub levels: [u32; 2],
}

/// The range of amplitudes where the response is homogeneous of degree 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearRange {
    /// First level with a probe above the noise threshold.
    pub first_level: u32,
    /// Last level of the linear range.
    pub last_level: u32,
    /// The tolerance used.
    pub tolerance: f64,
    /// Per level k >= first: the largest relative residual of the fit on levels first..k.
    pub max_relative_residual: Vec<(u32, f64)>,
}

/// Everything the probe analysis reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlasticAnalysis {
    /// The converged probes, partitioned.
    pub probes: Vec<ProbeResult>,
    /// Number of non-converged probes excluded.
    pub excluded_unconverged: usize,
    /// Number of converged control probes (level 0).
    pub control_probes: usize,
    /// Noise floor, strain.
    pub noise_floor: f64,
    /// Plastic threshold `noise_factor * noise_floor`, strain.
    pub threshold: f64,
    /// The flow direction.
    pub flow: FlowDirection,
    /// The yield normal fit.
    pub yield_fit: YieldFit,
    /// `angle(xi) - angle(pi)`, degrees in (-180, 180]; 0 for an associated flow rule.
    pub non_associativity_deg: f64,
    /// The linear range.
    pub linear_range: LinearRange,
    /// Recommended amplitude levels `[first above noise, end of linear range]`.
    pub recommended_levels: [u32; 2],
    /// The pressure P, force/length.
    pub pressure: f64,
}

/// Runs the analysis of module [`crate::plastic`] on a probe campaign, with the compliance
/// `S` (length/force, tensor components: [`crate::stiffness::Stiffness::s`]) and the pressure
/// `P` (force/length, > 0).
pub fn analyse_probes(
    probes: &[ProbeSample],
    compliance: &[[f64; 3]; 3],
    pressure: f64,
    opts: &PlasticOptions,
) -> Result<PlasticAnalysis, AnalysisError> {
    check_inputs(probes, compliance, pressure, opts)?;
    let mut results = Vec::new();
    let mut excluded = 0;
    for (index, p) in probes.iter().enumerate() {
        if !p.converged {
            excluded += 1;
            continue;
        }
        let deps_e = mat3_vec(compliance, p.dsigma);
        let deps_p = [
            p.deps[0] - deps_e[0],
            p.deps[1] - deps_e[1],
            p.deps[2] - deps_e[2],
        ];
        results.push(ProbeResult {
            index,
            direction: p.direction,
            level: p.level,
            dsigma: p.dsigma,
            deps_e,
            deps_p,
            norm_p: deps_p[0].hypot(deps_p[1]),
            plastic: false,
        });
    }
    let controls: Vec<&ProbeResult> = results.iter().filter(|r| r.level == 0).collect();
    let control_probes = controls.len();
    if control_probes == 0 && opts.min_noise_floor <= 0.0 {
        return Err(AnalysisError::Probes(
            "no converged zero-amplitude control probe (level 0) and options.min_noise_floor = 0: no noise floor".into(),
        ));
    }
    let noise_floor = controls
        .iter()
        .map(|r| r.norm_p)
        .fold(opts.min_noise_floor, f64::max);
    let threshold = opts.noise_factor * noise_floor;
    for r in results.iter_mut() {
        r.plastic = r.level > 0 && r.norm_p > threshold;
    }
    let flow = flow_direction(&results)?;

    let mut levels: Vec<u32> = results.iter().map(|r| r.level).filter(|&l| l > 0).collect();
    levels.sort_unstable();
    levels.dedup();
    let first = results
        .iter()
        .filter(|r| r.plastic)
        .map(|r| r.level)
        .min()
        .ok_or_else(|| {
            AnalysisError::Probes("no converged probe above the noise threshold".into())
        })?;
    let max_level = levels.last().copied().unwrap_or(first);

    let (fit_levels, linear_range) = match opts.levels {
        Some(range) => {
            let fit = fit_xi(&results, range, opts.scan_step_deg)?;
            let lr = linear_range(
                &results,
                &levels,
                first,
                fit.xi,
                threshold,
                opts.linearity_tolerance,
            );
            (range, lr)
        }
        None => {
            let fit0 = fit_xi(&results, [first, max_level], opts.scan_step_deg)?;
            let lr0 = linear_range(
                &results,
                &levels,
                first,
                fit0.xi,
                threshold,
                opts.linearity_tolerance,
            );
            let fit1 = fit_xi(&results, [first, lr0.last_level], opts.scan_step_deg)?;
            let lr = linear_range(
                &results,
                &levels,
                first,
                fit1.xi,
                threshold,
                opts.linearity_tolerance,
            );
            ([first, lr.last_level], lr)
        }
    };
    let mut yield_fit = fit_xi(&results, fit_levels, opts.scan_step_deg)?;
    yield_fit.e_p_over_p = yield_fit.e_p / pressure;
    let recommended_levels = [linear_range.first_level, linear_range.last_level];
    Ok(PlasticAnalysis {
        non_associativity_deg: wrap180(yield_fit.angle_deg - flow.angle_deg),
        probes: results,
        excluded_unconverged: excluded,
        control_probes,
        noise_floor,
        threshold,
        flow,
        yield_fit,
        linear_range,
        recommended_levels,
        pressure,
    })
}

fn check_inputs(
    probes: &[ProbeSample],
    s: &[[f64; 3]; 3],
    pressure: f64,
    opts: &PlasticOptions,
) -> Result<(), AnalysisError> {
    for (a, row) in s.iter().enumerate() {
        for (b, v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(AnalysisError::invalid(
                    format!("compliance[{a}][{b}]"),
                    v,
                    "must be finite",
                ));
            }
        }
    }
    if !(pressure.is_finite() && pressure > 0.0) {
        return Err(AnalysisError::invalid(
            "pressure",
            pressure,
            "must be finite and > 0",
        ));
    }
    for (k, p) in probes.iter().enumerate() {
        for c in 0..3 {
            if !p.dsigma[c].is_finite() {
                return Err(AnalysisError::invalid(
                    format!("probes[{k}].dsigma[{c}]"),
                    p.dsigma[c],
                    "must be finite",
                ));
            }
            if !p.deps[c].is_finite() && p.converged {
                return Err(AnalysisError::invalid(
                    format!("probes[{k}].deps[{c}]"),
                    p.deps[c],
                    "must be finite (or mark the probe not converged)",
                ));
            }
        }
    }
    let positive = |name: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(AnalysisError::invalid(
                format!("options.{name}"),
                v,
                "must be finite and > 0",
            ))
        }
    };
    positive("noise_factor", opts.noise_factor)?;
    positive("linearity_tolerance", opts.linearity_tolerance)?;
    positive("scan_step_deg", opts.scan_step_deg)?;
    if !(opts.min_noise_floor.is_finite() && opts.min_noise_floor >= 0.0) {
        return Err(AnalysisError::invalid(
            "options.min_noise_floor",
            opts.min_noise_floor,
            "must be finite and >= 0",
        ));
    }
    if let Some([a, b]) = opts.levels
        && (a == 0 || b < a)
    {
        return Err(AnalysisError::invalid(
            "options.levels",
            format!("[{a}, {b}]"),
            "must be [first, last] with 1 <= first <= last",
        ));
    }
    Ok(())
}

fn flow_direction(results: &[ProbeResult]) -> Result<FlowDirection, AnalysisError> {
    let plastic: Vec<&ProbeResult> = results.iter().filter(|r| r.plastic).collect();
    if plastic.is_empty() {
        return Err(AnalysisError::Probes(
            "no converged probe above the noise threshold".into(),
        ));
    }
    let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
    for r in &plastic {
        let [x, y, _] = r.deps_p;
        a += x * x;
        b += x * y;
        c += y * y;
    }
    // largest eigenvector of [[a, b], [b, c]]: angle 1/2 atan2(2b, a - c)
    let phi = 0.5 * (2.0 * b).atan2(a - c);
    let mut pi = [phi.cos(), phi.sin()];
    let proj: f64 = plastic
        .iter()
        .map(|r| r.deps_p[0] * pi[0] + r.deps_p[1] * pi[1])
        .sum();
    if proj < 0.0 {
        pi = [-pi[0], -pi[1]];
    }
    let angle = wrap360(pi[1].atan2(pi[0]).to_degrees());
    let mut sq = 0.0;
    let mut against = 0;
    for r in &plastic {
        let [x, y, _] = r.deps_p;
        if x * pi[0] + y * pi[1] < 0.0 {
            against += 1;
        }
        let mut d = wrap180(y.atan2(x).to_degrees() - angle);
        if d > 90.0 {
            d -= 180.0;
        } else if d <= -90.0 {
            d += 180.0;
        }
        sq += d * d;
    }
    Ok(FlowDirection {
        pi,
        angle_deg: angle,
        spread_deg: (sq / plastic.len() as f64).sqrt(),
        probes: plastic.len(),
        against,
    })
}

/// Least-squares line `y = a x + b`; `None` if fewer than 2 distinct x.
fn line_fit(pts: &[(f64, f64)]) -> Option<(f64, f64)> {
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx <= 1e-300 {
        return None;
    }
    let a = sxy / sxx;
    Some((a, my - a * mx))
}

struct Split {
    loading: Vec<(f64, f64)>,
    unloading: Vec<f64>,
}

fn split(results: &[ProbeResult], levels: [u32; 2], xi: [f64; 2]) -> Split {
    let mut s = Split {
        loading: Vec::new(),
        unloading: Vec::new(),
    };
    for r in results {
        if r.level < levels[0].max(1) || r.level > levels[1] {
            continue;
        }
        let ds = dsigma_of(r);
        let x = ds[0] * xi[0] + ds[1] * xi[1];
        if x >= 0.0 {
            s.loading.push((x, r.norm_p));
        } else {
            s.unloading.push(r.norm_p);
        }
    }
    s
}

fn dsigma_of(r: &ProbeResult) -> [f64; 2] {
    [r.dsigma[0], r.dsigma[1]]
}

/// Total squared residual of the flow rule for angle `a` (radians), with the fitted line.
fn objective(
    results: &[ProbeResult],
    levels: [u32; 2],
    a: f64,
) -> (f64, Option<(f64, f64)>, Split) {
    let xi = [a.cos(), a.sin()];
    let s = split(results, levels, xi);
    let Some((slope, off)) = line_fit(&s.loading) else {
        return (f64::INFINITY, None, s);
    };
    if slope <= 0.0 {
        return (f64::INFINITY, None, s);
    }
    let mut j: f64 = s
        .loading
        .iter()
        .map(|&(x, y)| (y - slope * x - off).powi(2))
        .sum();
    j += s.unloading.iter().map(|y| y * y).sum::<f64>();
    (j, Some((slope, off)), s)
}

fn fit_xi(
    results: &[ProbeResult],
    levels: [u32; 2],
    step_deg: f64,
) -> Result<YieldFit, AnalysisError> {
    let steps = (360.0 / step_deg).ceil() as usize;
    let h = 360.0 / steps as f64;
    let mut best = (f64::INFINITY, 0.0);
    for k in 0..steps {
        let a = (k as f64 * h).to_radians();
        let (j, _, _) = objective(results, levels, a);
        if j < best.0 {
            best = (j, a);
        }
    }
    if !best.0.is_finite() {
        return Err(AnalysisError::Probes(format!(
            "no direction xi gives a line with positive slope on levels {}..={}",
            levels[0], levels[1]
        )));
    }
    // golden section on [a - h, a + h]
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut lo, mut hi) = (best.1 - h.to_radians(), best.1 + h.to_radians());
    let mut x1 = hi - g * (hi - lo);
    let mut x2 = lo + g * (hi - lo);
    let mut f1 = objective(results, levels, x1).0;
    let mut f2 = objective(results, levels, x2).0;
    for _ in 0..60 {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = objective(results, levels, x1).0;
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = objective(results, levels, x2).0;
        }
    }
    let mid = 0.5 * (lo + hi);
    let a = if objective(results, levels, mid).0 <= best.0 {
        mid
    } else {
        best.1
    };
    let (_, line, s) = objective(results, levels, a);
    let (slope, off) = line.ok_or_else(|| AnalysisError::Probes("degenerate fit of xi".into()))?;
    let n = s.loading.len() as f64;
    let my = s.loading.iter().map(|p| p.1).sum::<f64>() / n;
    let rss: f64 = s
        .loading
        .iter()
        .map(|&(x, y)| (y - slope * x - off).powi(2))
        .sum();
    let tss: f64 = s.loading.iter().map(|&(_, y)| (y - my).powi(2)).sum();
    let xi = [a.cos(), a.sin()];
    Ok(YieldFit {
        xi,
        angle_deg: wrap360(a.to_degrees()),
        e_p: 1.0 / slope,
        e_p_over_p: f64::NAN,
        offset: off,
        r2: if tss > 0.0 { 1.0 - rss / tss } else { 1.0 },
        rms_residual: (rss / n).sqrt(),
        unloading_rms: if s.unloading.is_empty() {
            0.0
        } else {
            (s.unloading.iter().map(|y| y * y).sum::<f64>() / s.unloading.len() as f64).sqrt()
        },
        loading: s.loading.len(),
        unloading: s.unloading.len(),
        levels,
    })
}

fn linear_range(
    results: &[ProbeResult],
    levels: &[u32],
    first: u32,
    xi: [f64; 2],
    threshold: f64,
    tol: f64,
) -> LinearRange {
    let mut out = Vec::new();
    let mut last = first;
    let mut broken = false;
    for &k in levels.iter().filter(|&&l| l >= first) {
        let s = split(results, [first, k], xi);
        let rel = match line_fit(&s.loading) {
            None => 0.0,
            Some((a, b)) => {
                // largest prediction per level, as the scale of that amplitude
                let mut worst: f64 = 0.0;
                for r in results.iter().filter(|r| r.level >= first && r.level <= k) {
                    let ds = dsigma_of(r);
                    let x = ds[0] * xi[0] + ds[1] * xi[1];
                    if x < 0.0 {
                        continue;
                    }
                    let scale = results
                        .iter()
                        .filter(|q| q.level == r.level)
                        .map(|q| {
                            let d = dsigma_of(q);
                            a * (d[0] * xi[0] + d[1] * xi[1]) + b
                        })
                        .fold(threshold, f64::max);
                    worst = worst.max((r.norm_p - a * x - b).abs() / scale);
                }
                worst
            }
        };
        out.push((k, rel));
        if !broken {
            if rel <= tol {
                last = k;
            } else {
                broken = true;
            }
        }
    }
    LinearRange {
        first_level: first,
        last_level: last,
        tolerance: tol,
        max_relative_residual: out,
    }
}

fn wrap360(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    if r >= 360.0 { 0.0 } else { r }
}

fn wrap180(a: f64) -> f64 {
    let r = wrap360(a);
    if r > 180.0 { r - 360.0 } else { r }
}
