//! Plastic analysis of a stress-probe campaign (DESIGN §4, paper §3).
//!
//! For every converged probe, `deps_E = S dsigma` and `deps_P = deps - deps_E` (tensor
//! components (11, 22, 12), compression positive, `e12` the tensor shear). `|deps_P|` is the
//! Euclidean norm in the (eps11, eps22) plane (the probes live in the principal-stress plane).
//! With a yield normal `xi`, a probe is *loading* when `x = dsigma . xi >= 0`, *unloading*
//! otherwise (elastic by the flow rule, Eq. 2 of the paper).
//!
//! 1. **Noise per level** k: `noise_k = max(control, min_noise_floor, RMS |deps_P| of the
//!    unloading probes of level k)`, `control` the largest `|deps|` of the converged
//!    zero-amplitude control probes (`level == 0`). The unloading probes carry the error of the
//!    elastic prediction (which grows with the amplitude) and any small plasticity: the control
//!    probe alone underestimates the noise of a probe of finite amplitude. Level k is *above
//!    noise* when `max |deps_P|` of its loading probes `> level_noise_factor * noise_k`
//!    (default 10: an order of magnitude). The **noise-floor level** `a` is the smallest level
//!    such that it and every larger level are above noise; `noise_floor = noise_a`.
//! 2. **Flow rule fit on levels [a, b]** (the flow rule with the paper's offset, a "restored
//!    elastic region" near the origin when the offset is negative):
//!    `|deps_P| = max(0, x / E_P + offset)` for the loading probes, `0` for the unloading
//!    ones. For a given xi, `(1/E_P, offset)` is the least-squares line of the loading probes
//!    whose prediction is positive (active set iterated to a fixed point from the plain line;
//!    with a positive offset this is the plain least-squares line). `xi = (cos t, sin t)`
//!    minimises the total squared residual (loading and unloading probes of levels a..b),
//!    scanned every `scan_step_deg` over +-90 deg around the current guess, then refined by a
//!    golden section. The first guess is the `|deps_P|`-weighted mean direction of the
//!    `dsigma` of the top level (the direction of largest plastic growth).
//! 3. **Linear range** [a, b]: the relative RMS residual of the fit on levels a..k (xi refitted)
//!    `rho(a..k) = sqrt(mean (|deps_P| - pred)^2) / mean |deps_P|` over its loading probes;
//!    `b` is the largest level with `rho(a..b) <= linearity_tolerance` (default 0.15), `a` if
//!    none. Homogeneity of degree 1 with an offset: one line for every amplitude of the range.
//!    The relative RMS residual of each level under the final fit is reported too.
//! 4. Steps 1-3 are iterated (classification of the unloading probes with the new xi) until
//!    a, b and the classification repeat, at most `iterations` times (deterministic).
//! 5. **Flow direction** `pi`: the principal axis of `sum deps_P deps_P^T` over the *plastic*
//!    probes (`|deps_P| > noise_factor * noise_k` of their level), oriented so that the sum of
//!    the projections is positive; angle from the eps11 axis in [0, 360) degrees; spread =
//!    RMS of the axial angle between each plastic probe's `deps_P` and `pi`.
//!
//! Reported: xi, E_P, offset, R^2, RMS and relative RMS residual of the loading probes, RMS
//! `|deps_P|` of the unloading ones, the non-associativity angle `angle(xi) - angle(pi)` in
//! (-180, 180], the per-level noise and residuals. The recommended amplitude range is [a, b].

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
    /// A probe is plastic (used for the flow direction) when
    /// `|deps_P| > noise_factor * noise_k` of its level. Default 3.
    pub noise_factor: f64,
    /// A level is above noise when the largest `|deps_P|` of its loading probes exceeds
    /// `level_noise_factor * noise_k`. Default 10.
    pub level_noise_factor: f64,
    /// Lower bound of the noise of every level (strain, >= 0). Default 0.
    pub min_noise_floor: f64,
    /// Tolerance of the linear range: largest `rho(a..b)` (RMS residual of the loading
    /// probes of levels a..b over their mean `|deps_P|`). Default 0.15.
    pub linearity_tolerance: f64,
    /// Angle step of the scan for xi, degrees. Default 0.5.
    pub scan_step_deg: f64,
    /// Largest number of xi <-> classification iterations (>= 1). Default 6.
    pub iterations: u32,
    /// Fit xi on these levels `[first, last]` (inclusive) instead of the recommended range.
    pub levels: Option<[u32; 2]>,
}

impl Default for PlasticOptions {
    fn default() -> Self {
        PlasticOptions {
            noise_factor: 3.0,
            level_noise_factor: 10.0,
            min_noise_floor: 0.0,
            linearity_tolerance: 0.15,
            scan_step_deg: 0.5,
            iterations: 6,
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
    /// Offset of the line at `dsigma . xi = 0`, strain (negative: a restored elastic region).
    pub offset: f64,
    /// `dsigma . xi` below which the fitted flow rule predicts no plastic strain,
    /// `max(0, -offset E_P)`, force/length.
    pub elastic_limit: f64,
    /// Coefficient of determination of the loading probes (`dsigma . xi >= 0`).
    pub r2: f64,
    /// RMS residual of the loading probes, strain.
    pub rms_residual: f64,
    /// `rms_residual` / mean `|deps_P|` of the loading probes.
    pub relative_rms_residual: f64,
    /// RMS `|deps_P|` of the unloading probes (`dsigma . xi < 0`), strain (~0 by the flow rule).
    pub unloading_rms: f64,
    /// Number of loading probes fitted.
    pub loading: usize,
    /// Loading probes with a positive prediction (the active set of the line).
    pub active: usize,
    /// Number of unloading probes.
    pub unloading: usize,
    /// The amplitude levels used, inclusive.
    pub levels: [u32; 2],
}

impl YieldFit {
    /// The fitted flow rule `max(0, x / E_P + offset)` at `x = dsigma . xi`.
    pub fn predict(&self, x: f64) -> f64 {
        if x < 0.0 {
            0.0
        } else {
            (x / self.e_p + self.offset).max(0.0)
        }
    }
}

/// The range of amplitudes where the response is homogeneous of degree 1 (with an offset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearRange {
    /// The noise-floor level `a`.
    pub first_level: u32,
    /// `b`: the largest level with `rho(a..b) <= tolerance`.
    pub last_level: u32,
    /// The tolerance on `rho`.
    pub tolerance: f64,
    /// Per level k >= a: `rho(a..k)`, the relative RMS residual of the fit on levels a..k
    /// (xi refitted for each k).
    pub range_residual: Vec<(u32, f64)>,
    /// Per level k (all levels): the RMS residual of its loading probes under the final fit,
    /// over their mean `|deps_P|`.
    pub level_residual: Vec<(u32, f64)>,
}

/// The noise estimate of one amplitude level (with the final xi).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LevelNoise {
    /// Amplitude level.
    pub level: u32,
    /// `noise_k = max(control, min_noise_floor, unloading_rms)`, strain.
    pub noise: f64,
    /// RMS `|deps_P|` of the unloading probes of the level, strain (0 if none).
    pub unloading_rms: f64,
    /// Unloading probes of the level.
    pub unloading: usize,
    /// Loading probes of the level.
    pub loading: usize,
    /// Largest `|deps_P|` of the loading probes, strain.
    pub loading_max: f64,
    /// `loading_max / noise`.
    pub signal_to_noise: f64,
    /// `signal_to_noise > level_noise_factor`.
    pub above_noise: bool,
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
    /// Largest `|deps|` of the control probes (or `min_noise_floor` if larger), strain.
    pub control_noise: f64,
    /// The noise-floor level `a`: the smallest level such that it and every larger level are
    /// above noise.
    pub noise_floor_level: u32,
    /// Noise floor: the noise of level `a`, strain.
    pub noise_floor: f64,
    /// Plastic threshold at level `a`, `noise_factor * noise_floor`, strain.
    pub threshold: f64,
    /// Per-level noise.
    pub levels: Vec<LevelNoise>,
    /// xi <-> classification iterations done.
    pub iterations: u32,
    /// The flow direction.
    pub flow: FlowDirection,
    /// The yield normal fit.
    pub yield_fit: YieldFit,
    /// `angle(xi) - angle(pi)`, degrees in (-180, 180]; 0 for an associated flow rule.
    pub non_associativity_deg: f64,
    /// The linear range.
    pub linear_range: LinearRange,
    /// Recommended amplitude levels `[a, b]`.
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
    let control_probes = results.iter().filter(|r| r.level == 0).count();
    let control_noise = results
        .iter()
        .filter(|r| r.level == 0)
        .map(|r| r.norm_p)
        .fold(opts.min_noise_floor, f64::max);
    let mut levels: Vec<u32> = results.iter().map(|r| r.level).filter(|&l| l > 0).collect();
    levels.sort_unstable();
    levels.dedup();
    let &top = levels
        .last()
        .ok_or_else(|| AnalysisError::Probes("no converged probe with level > 0".into()))?;

    let mut angle = initial_xi(&results, top)?;
    let mut state: Option<(u32, u32, Vec<bool>)> = None;
    let mut iterations = 0;
    let (mut noise, mut lr, mut fit);
    loop {
        iterations += 1;
        let xi = [angle.cos(), angle.sin()];
        noise = level_noise(&results, &levels, xi, control_noise, opts)?;
        let a = noise_floor_level(&noise).ok_or_else(|| {
            AnalysisError::Probes(format!(
                "no level above the noise (largest |deps_P| of the loading probes / noise: {})",
                noise
                    .iter()
                    .map(|n| format!("{}: {:.2}", n.level, n.signal_to_noise))
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        let mut range_residual = Vec::new();
        let mut b = a;
        for &k in levels.iter().filter(|&&k| k >= a) {
            let rho = fit_xi(&results, [a, k], angle, opts.scan_step_deg)
                .map(|f| f.relative_rms_residual)
                .unwrap_or(f64::INFINITY);
            range_residual.push((k, rho));
            if rho <= opts.linearity_tolerance {
                b = k;
            }
        }
        fit = fit_xi(&results, [a, b], angle, opts.scan_step_deg)?;
        lr = LinearRange {
            first_level: a,
            last_level: b,
            tolerance: opts.linearity_tolerance,
            range_residual,
            level_residual: Vec::new(),
        };
        let loading: Vec<bool> = results
            .iter()
            .map(|r| dot(dsigma_of(r), fit.xi) >= 0.0)
            .collect();
        let next = (a, b, loading);
        let done = state.as_ref() == Some(&next) || iterations >= opts.iterations;
        state = Some(next);
        angle = fit.angle_deg.to_radians();
        if done {
            break;
        }
    }
    // the final classification and noise with the final xi
    noise = level_noise(&results, &levels, fit.xi, control_noise, opts)?;
    if let Some(range) = opts.levels {
        fit = fit_xi(&results, range, angle, opts.scan_step_deg)?;
    }
    fit.e_p_over_p = fit.e_p / pressure;
    lr.level_residual = levels
        .iter()
        .map(|&k| (k, residual_of(&results, k, &fit)))
        .collect();
    for r in results.iter_mut() {
        r.plastic = r.level > 0
            && noise
                .iter()
                .find(|n| n.level == r.level)
                .is_some_and(|n| r.norm_p > opts.noise_factor * n.noise);
    }
    let flow = flow_direction(&results)?;
    let a = lr.first_level;
    let noise_floor = noise
        .iter()
        .find(|n| n.level == a)
        .map(|n| n.noise)
        .unwrap_or(control_noise);
    Ok(PlasticAnalysis {
        non_associativity_deg: wrap180(fit.angle_deg - flow.angle_deg),
        probes: results,
        excluded_unconverged: excluded,
        control_probes,
        control_noise,
        noise_floor_level: a,
        noise_floor,
        threshold: opts.noise_factor * noise_floor,
        levels: noise,
        iterations,
        flow,
        yield_fit: fit,
        recommended_levels: [lr.first_level, lr.last_level],
        linear_range: lr,
        pressure,
    })
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// First guess of xi (radians): the `|deps_P|`-weighted mean direction of the `dsigma` of the
/// top level.
fn initial_xi(results: &[ProbeResult], top: u32) -> Result<f64, AnalysisError> {
    let mut v = [0.0, 0.0];
    for r in results.iter().filter(|r| r.level == top) {
        let ds = dsigma_of(r);
        let n = ds[0].hypot(ds[1]);
        if n > 0.0 {
            v[0] += r.norm_p * ds[0] / n;
            v[1] += r.norm_p * ds[1] / n;
        }
    }
    if v[0] == 0.0 && v[1] == 0.0 {
        return Err(AnalysisError::Probes(format!(
            "no plastic strain at the top level {top}: no direction of plastic growth"
        )));
    }
    Ok(v[1].atan2(v[0]))
}

fn level_noise(
    results: &[ProbeResult],
    levels: &[u32],
    xi: [f64; 2],
    control: f64,
    opts: &PlasticOptions,
) -> Result<Vec<LevelNoise>, AnalysisError> {
    let mut out = Vec::new();
    for &k in levels {
        let (mut sq, mut unloading, mut loading, mut loading_max) = (0.0, 0, 0, 0.0f64);
        for r in results.iter().filter(|r| r.level == k) {
            if dot(dsigma_of(r), xi) >= 0.0 {
                loading += 1;
                loading_max = loading_max.max(r.norm_p);
            } else {
                unloading += 1;
                sq += r.norm_p * r.norm_p;
            }
        }
        let unloading_rms = if unloading > 0 {
            (sq / unloading as f64).sqrt()
        } else {
            0.0
        };
        let noise = control.max(unloading_rms);
        if noise <= 0.0 {
            return Err(AnalysisError::Probes(format!(
                "no noise estimate at level {k}: no control probe (level 0), no unloading probe and options.min_noise_floor = 0"
            )));
        }
        let signal_to_noise = loading_max / noise;
        out.push(LevelNoise {
            level: k,
            noise,
            unloading_rms,
            unloading,
            loading,
            loading_max,
            signal_to_noise,
            above_noise: signal_to_noise > opts.level_noise_factor,
        });
    }
    Ok(out)
}

/// The smallest level such that it and every larger level are above noise.
fn noise_floor_level(noise: &[LevelNoise]) -> Option<u32> {
    let mut a = None;
    for n in noise.iter().rev() {
        if !n.above_noise {
            break;
        }
        a = Some(n.level);
    }
    a
}

/// RMS residual of the loading probes of level `k` under `fit`, over their mean `|deps_P|`.
fn residual_of(results: &[ProbeResult], k: u32, fit: &YieldFit) -> f64 {
    let (mut sq, mut sum, mut n) = (0.0, 0.0, 0);
    for r in results.iter().filter(|r| r.level == k) {
        let x = dot(dsigma_of(r), fit.xi);
        if x >= 0.0 {
            sq += (r.norm_p - fit.predict(x)).powi(2);
            sum += r.norm_p;
            n += 1;
        }
    }
    if n == 0 || sum <= 0.0 {
        0.0
    } else {
        (sq / n as f64).sqrt() / (sum / n as f64)
    }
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
    positive("level_noise_factor", opts.level_noise_factor)?;
    if opts.iterations == 0 {
        return Err(AnalysisError::invalid(
            "options.iterations",
            0,
            "must be >= 1",
        ));
    }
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
fn line_fit<'a>(pts: impl Iterator<Item = &'a (f64, f64)> + Clone) -> Option<(f64, f64)> {
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for p in pts.clone() {
        n += 1.0;
        sx += p.0;
        sy += p.1;
    }
    if n < 2.0 {
        return None;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for p in pts {
        sxx += (p.0 - mx) * (p.0 - mx);
        sxy += (p.0 - mx) * (p.1 - my);
    }
    if sxx <= 1e-300 {
        return None;
    }
    let a = sxy / sxx;
    Some((a, my - a * mx))
}

/// The line `y = max(0, a x + b)`: least squares on the points of positive prediction, the
/// active set iterated from the plain line to a fixed point (at most 50 times).
fn hinge_fit(pts: &[(f64, f64)]) -> Option<(f64, f64)> {
    let mut f = line_fit(pts.iter())?;
    let mut active: Vec<bool> = Vec::new();
    for _ in 0..50 {
        let next: Vec<bool> = pts.iter().map(|p| f.0 * p.0 + f.1 > 0.0).collect();
        if next == active {
            break;
        }
        match line_fit(pts.iter().zip(&next).filter(|(_, a)| **a).map(|(p, _)| p)) {
            Some(g) => f = g,
            None => break,
        }
        active = next;
    }
    Some(f)
}

fn hinge(f: (f64, f64), x: f64) -> f64 {
    (f.0 * x + f.1).max(0.0)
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
        let x = dot(dsigma_of(r), xi);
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
    let Some(line) = hinge_fit(&s.loading) else {
        return (f64::INFINITY, None, s);
    };
    if line.0 <= 0.0 {
        return (f64::INFINITY, None, s);
    }
    let mut j: f64 = s
        .loading
        .iter()
        .map(|&(x, y)| (y - hinge(line, x)).powi(2))
        .sum();
    j += s.unloading.iter().map(|y| y * y).sum::<f64>();
    (j, Some(line), s)
}

/// Fit of xi on `levels`, scanning +-90 deg around `center` (radians), then refining.
fn fit_xi(
    results: &[ProbeResult],
    levels: [u32; 2],
    center: f64,
    step_deg: f64,
) -> Result<YieldFit, AnalysisError> {
    let n = (90.0 / step_deg).ceil() as i64;
    let h = (90.0 / n as f64).to_radians();
    let mut best = (f64::INFINITY, center);
    for k in -n..=n {
        let a = center + k as f64 * h;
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
    let (mut lo, mut hi) = (best.1 - h, best.1 + h);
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
    let line = line.ok_or_else(|| AnalysisError::Probes("degenerate fit of xi".into()))?;
    let n = s.loading.len() as f64;
    let my = s.loading.iter().map(|p| p.1).sum::<f64>() / n;
    let rss: f64 = s
        .loading
        .iter()
        .map(|&(x, y)| (y - hinge(line, x)).powi(2))
        .sum();
    let tss: f64 = s.loading.iter().map(|&(_, y)| (y - my).powi(2)).sum();
    let rms = (rss / n).sqrt();
    let e_p = 1.0 / line.0;
    Ok(YieldFit {
        xi: [a.cos(), a.sin()],
        angle_deg: wrap360(a.to_degrees()),
        e_p,
        e_p_over_p: f64::NAN,
        offset: line.1,
        elastic_limit: (-line.1 * e_p).max(0.0),
        r2: if tss > 0.0 { 1.0 - rss / tss } else { 1.0 },
        rms_residual: rms,
        relative_rms_residual: if my > 0.0 { rms / my } else { f64::INFINITY },
        unloading_rms: if s.unloading.is_empty() {
            0.0
        } else {
            (s.unloading.iter().map(|y| y * y).sum::<f64>() / s.unloading.len() as f64).sqrt()
        },
        loading: s.loading.len(),
        active: s.loading.iter().filter(|p| hinge(line, p.0) > 0.0).count(),
        unloading: s.unloading.len(),
        levels,
    })
}

fn wrap360(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    if r >= 360.0 { 0.0 } else { r }
}

fn wrap180(a: f64) -> f64 {
    let r = wrap360(a);
    if r > 180.0 { r - 360.0 } else { r }
}
