//! The analysis of a whole campaign: per investigation point the stiffness of its network and
//! the plastic analysis of its probes, then `summary.json`, a per-probe table, the figures and
//! `report.md` (DESIGN §4).
//!
//! [`analyse`] works on a [`RunInput`], whatever its source; [`analyse_run`] reads a run
//! directory first ([`RunInput::from_dir`]); [`write_outputs`] writes everything. An error of
//! one point (missing network, NaN in it, a network without rigid core, a probe set without a
//! plastic probe) is reported in that point's `error` and the others are analysed; only an
//! unusable manifest fails the run.
//!
//! `summary.json` is byte-for-byte deterministic for the same input: no time, no path of the
//! machine, no hash-map order, floats printed by `serde_json` (shortest round-trip form).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::input::{PointInput, ProbeInput, RunInput};
use crate::network::NetworkSnapshot;
use crate::plastic::{PlasticAnalysis, PlasticOptions, ProbeSample, analyse_probes};
use crate::stiffness::{Stiffness, StiffnessOptions, geometric_effect, stiffness};

/// Base amplitude of the small probe set: `2 sqrt(2) P 1e-3` (paper Fig 7).
pub const SMALL_UNIT: f64 = 2.0 * std::f64::consts::SQRT_2 * 1e-3;
/// Base amplitude of the large probe set: `2 sqrt(2) P 1e-2` (paper Fig 9).
pub const LARGE_UNIT: f64 = 2.0 * std::f64::consts::SQRT_2 * 1e-2;

/// Options of the analysis of a campaign.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AnalysisOptions {
    /// Options of the stiffness computation (default: the elastic matrix, no geometric term).
    pub stiffness: StiffnessOptions,
    /// Options of the probe analysis.
    pub plastic: PlasticOptions,
    /// Use the measured stress increment `stress_end - stress_start` of each probe (when every
    /// probe of the point has it) instead of the imposed `dsigma`, for `deps_E = S dsigma`
    /// and for `dsigma . xi`. Default true: the servo reaches the imposed increment only
    /// within its stress tolerance (1e-4 P for probes), a few per cent of a level-1
    /// increment, and `deps` responds to the measured one.
    pub measured_dsigma: bool,
}

impl Default for AnalysisOptions {
    fn default() -> Self {
        AnalysisOptions {
            stiffness: StiffnessOptions::default(),
            plastic: PlasticOptions::default(),
            measured_dsigma: true,
        }
    }
}

/// The campaign-level part of the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Campaign name.
    pub name: String,
    /// Specimen family (A3..B5).
    pub family: String,
    /// `kappa = K_N / P`, if known.
    pub kappa: Option<f64>,
    /// Confining pressure P, force/length.
    pub pressure: f64,
    /// `K_N`, `K_T` from the manifest, force/length per length, if known.
    pub kn: Option<f64>,
    /// See `kn`.
    pub kt: Option<f64>,
    /// Number of probe directions of the campaign, if known.
    pub directions: Option<u32>,
    /// Amplitude levels of the campaign, if known.
    pub levels: Option<Vec<u32>>,
    /// Whether the campaign finished, if known.
    pub campaign_complete: Option<bool>,
    /// Options of the analysis.
    pub options: AnalysisOptions,
    /// Per investigation point, in the manifest's order.
    pub points: Vec<PointSummary>,
    /// Probes naming a point that is not in the manifest (ids).
    pub orphan_probes: Vec<String>,
    /// Problems that did not stop the analysis.
    pub warnings: Vec<String>,
    /// Version of dem-analysis.
    pub analysis_version: String,
}

/// One investigation point in the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointSummary {
    /// Index of the point.
    pub index: u32,
    /// Target stress ratio `sigma22/sigma11`.
    pub target_stress_ratio: f64,
    /// Reached stress ratio, if known.
    pub stress_ratio: Option<f64>,
    /// Whether the point was reached.
    pub reached: bool,
    /// Whether the hold at constant stress converged, if known.
    pub hold_converged: Option<bool>,
    /// Source of the network (path relative to the run directory).
    pub network: Option<String>,
    /// Why the point has no stiffness (and so no plastic analysis); absent when it has.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Network statistics and stiffness; absent with `error`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub elastic: Option<ElasticSummary>,
    /// Probes of this point: counts and excluded ids.
    pub probes: ProbeCounts,
    /// Which stress increment the analysis used: `measured` (`stress_end - stress_start`) or
    /// `nominal` (the imposed `dsigma`).
    pub dsigma_source: String,
    /// How far the measured stress increments are from the imposed ones, if measured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stress_control: Option<StressControl>,
    /// Plastic analysis of the small set (levels in `2 sqrt(2) P 1e-3`), if it has probes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plastic: Option<PlasticSummary>,
    /// Plastic analysis of the large set (levels in `2 sqrt(2) P 1e-2`), if it has probes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plastic_large: Option<PlasticSummary>,
}

/// Network statistics and the elastic stiffness of a point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ElasticSummary {
    /// Engine step of the snapshot.
    pub step: u64,
    /// Number of disks.
    pub particles: usize,
    /// Number of contacts with `F_N > 0`.
    pub force_carrying_contacts: usize,
    /// Coordination number `2 N_c / N` over all disks (`N_c` force-carrying contacts).
    pub z: f64,
    /// Coordination number of the non-rattlers, `2 N_c* / N*`.
    pub z_star: f64,
    /// Number of rattlers (removed recursively).
    pub rattlers: usize,
    /// Rattlers / disks.
    pub rattler_fraction: f64,
    /// Disk area / cell area.
    pub solid_fraction: f64,
    /// Sliding contacts (`|F_T| = mu F_N`), counted among the force-carrying ones.
    pub sliding_contacts: usize,
    /// Number of floppy (zero-energy) modes of the non-rattler network.
    pub floppy_modes: usize,
    /// Disks moving in a floppy mode.
    pub floppy_particles: usize,
    /// `C`, force/length: `(ds11, ds22, ds12) = C (de11, de22, de12)`, tensor components,
    /// compression positive (the elastic matrix: no geometric term).
    pub c: [[f64; 3]; 3],
    /// `C / P`, dimensionless.
    pub c_over_p: [[f64; 3]; 3],
    /// `S = C^-1`, length/force: `deps_E = S dsigma`.
    pub s: [[f64; 3]; 3],
    /// `|C_geo - C|_F / |C|_F` with the geometric pre-stress term (order 1/kappa); absent if
    /// that computation failed (see `geometric_error`).
    pub geometric_effect: Option<f64>,
    /// Why the geometric variant failed (e.g. indefinite under the pre-stress).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub geometric_error: Option<String>,
}

/// Measured against imposed stress increments of the analysed probes of a point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StressControl {
    /// Largest `|measured - imposed| / P` (components 11, 22, 12).
    pub max_error_over_p: f64,
    /// RMS of `|measured - imposed| / P`.
    pub rms_error_over_p: f64,
    /// Largest `|measured - imposed| / |imposed|` over the probes with level > 0.
    pub max_relative_error: f64,
    /// Steps of the control probe(s) (largest), if known.
    pub control_steps: Option<u64>,
    /// Median steps of the probes with level > 0, if known.
    pub median_probe_steps: Option<u64>,
}

/// Probe counts of a point.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ProbeCounts {
    /// Probes of the point in the input.
    pub total: usize,
    /// Converged probes with finite numbers (analysed).
    pub analysed: usize,
    /// Zero-amplitude control probes (level 0), converged.
    pub control: usize,
    /// Ids of the probes that did not converge (excluded).
    pub excluded_unconverged: Vec<String>,
    /// Ids of converged probes with a non-finite `dsigma` or `deps` (excluded), with the reason.
    pub excluded_invalid: Vec<String>,
}

/// The plastic analysis of one probe set of a point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlasticSummary {
    /// `small` or `large`.
    pub set: String,
    /// Base amplitude of a level, `|dsigma| / P` per level unit.
    pub level_unit_over_p: f64,
    /// Probes of the set analysed (converged, finite, control probes included).
    pub probes: usize,
    /// Why the analysis failed; the fields below are then absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The results.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub result: Option<PlasticResult>,
}

/// The numbers of a successful plastic analysis.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlasticResult {
    /// Largest `|deps|` of the zero-amplitude control probes, strain.
    pub control_noise: f64,
    /// The noise-floor level `a`: the smallest level such that it and every larger level
    /// are above noise (largest loading `|deps_P|` > `level_noise_factor` x the level's noise).
    pub noise_floor_level: u32,
    /// Noise floor: the noise of level `a`, `max(control, RMS |deps_P| of its unloading
    /// probes)`, strain.
    pub noise_floor: f64,
    /// Plastic threshold at level `a`, `noise_factor * noise_floor`, strain.
    pub threshold: f64,
    /// xi <-> classification iterations done.
    pub iterations: u32,
    /// Plastic probes (`|deps_P|` above `noise_factor` x the noise of their level).
    pub plastic_probes: usize,
    /// Flow direction `pi`: angle from the eps11 axis, degrees in [0, 360) (135 isochoric).
    pub pi_deg: f64,
    /// Unit vector pi in the (eps11, eps22) plane.
    pub pi: [f64; 2],
    /// RMS axial angle between the plastic `deps_P` and pi, degrees.
    pub pi_spread_deg: f64,
    /// Plastic probes with `deps_P . pi < 0`.
    pub pi_against: usize,
    /// Yield normal `xi`: angle from the dsigma11 axis, degrees in [0, 360).
    pub xi_deg: f64,
    /// Unit vector xi in the (dsigma11, dsigma22) plane.
    pub xi: [f64; 2],
    /// `angle(xi) - angle(pi)`, degrees in (-180, 180]; 0 if associated.
    pub non_associativity_deg: f64,
    /// Plastic modulus `E_P`, force/length.
    pub e_p: f64,
    /// `E_P / P`.
    pub e_p_over_p: f64,
    /// Offset of the line `|deps_P| = max(0, dsigma.xi / E_P + offset)`, strain.
    pub offset: f64,
    /// `max(0, -offset E_P) / P`: the extent of the restored elastic region along xi.
    pub elastic_limit_over_p: f64,
    /// `offset / noise_floor` (the paper's "restored elastic region" is many noise floors).
    pub offset_over_noise: f64,
    /// R^2 of the loading probes (`dsigma . xi >= 0`).
    pub r2: f64,
    /// RMS residual of the loading probes, strain.
    pub rms_residual: f64,
    /// `rms_residual` / mean `|deps_P|` of the loading probes of the fit.
    pub relative_rms_residual: f64,
    /// RMS `|deps_P|` of the unloading probes, strain.
    pub unloading_rms: f64,
    /// Loading / unloading probes of the fit.
    pub loading: usize,
    /// See `loading`.
    pub unloading: usize,
    /// Levels the fit used, inclusive.
    pub fit_levels: [u32; 2],
    /// Linear range `[a, b]`: `a` the noise-floor level, `b` the largest level with
    /// `rho(a..b) <= linearity_tolerance`.
    pub linear_range: [u32; 2],
    /// Tolerance on `rho` (relative RMS residual of the loading probes of the range).
    pub linearity_tolerance: f64,
    /// Per level k >= a: `rho(a..k)` of the fit on levels a..k (xi refitted).
    pub range_residual: Vec<(u32, f64)>,
    /// Recommended levels `[a, b]` (the linear range).
    pub recommended_levels: [u32; 2],
    /// The same as `|dsigma| / P` (mean amplitude of the probes of those levels).
    pub recommended_amplitude_over_p: [f64; 2],
    /// Per amplitude level (control probes excluded).
    pub per_level: Vec<LevelStats>,
}

/// The probes of one amplitude level: how `|deps_P|` grows with the amplitude.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LevelStats {
    /// Amplitude level.
    pub level: u32,
    /// Mean `|dsigma| / P` of its probes.
    pub amplitude_over_p: f64,
    /// Probes analysed.
    pub probes: usize,
    /// Probes above the plastic threshold.
    pub plastic: usize,
    /// Loading probes (`dsigma . xi >= 0`).
    pub loading: usize,
    /// Largest `|deps_P|`, strain.
    pub max_norm_p: f64,
    /// RMS `|deps_P|` of the loading probes, strain.
    pub rms_norm_p_loading: f64,
    /// RMS `|deps_P|` of the unloading probes (`dsigma . xi < 0`), strain.
    pub rms_norm_p_unloading: f64,
    /// Noise of the level, `max(control, rms_norm_p_unloading)`, strain.
    pub noise: f64,
    /// Largest loading `|deps_P|` / noise.
    pub signal_to_noise: f64,
    /// `signal_to_noise > level_noise_factor`.
    pub above_noise: bool,
    /// RMS residual of the loading probes under the final fit / their mean `|deps_P|`.
    pub relative_residual: f64,
}

fn per_level(a: &PlasticAnalysis, pressure: f64) -> Vec<LevelStats> {
    let mut levels: Vec<u32> = a
        .probes
        .iter()
        .map(|r| r.level)
        .filter(|&l| l > 0)
        .collect();
    levels.sort_unstable();
    levels.dedup();
    let xi = a.yield_fit.xi;
    let rms = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
        }
    };
    levels
        .into_iter()
        .map(|l| {
            let rs: Vec<_> = a.probes.iter().filter(|r| r.level == l).collect();
            let noise = a.levels.iter().find(|n| n.level == l);
            let (mut load, mut unload) = (Vec::new(), Vec::new());
            for r in &rs {
                if r.dsigma[0] * xi[0] + r.dsigma[1] * xi[1] >= 0.0 {
                    load.push(r.norm_p);
                } else {
                    unload.push(r.norm_p);
                }
            }
            LevelStats {
                level: l,
                amplitude_over_p: rs
                    .iter()
                    .map(|r| r.dsigma[0].hypot(r.dsigma[1]) / pressure)
                    .sum::<f64>()
                    / rs.len() as f64,
                probes: rs.len(),
                plastic: rs.iter().filter(|r| r.plastic).count(),
                loading: load.len(),
                max_norm_p: rs.iter().map(|r| r.norm_p).fold(0.0, f64::max),
                rms_norm_p_loading: rms(&load),
                rms_norm_p_unloading: rms(&unload),
                noise: noise.map_or(f64::NAN, |n| n.noise),
                signal_to_noise: noise.map_or(f64::NAN, |n| n.signal_to_noise),
                above_noise: noise.is_some_and(|n| n.above_noise),
                relative_residual: a
                    .linear_range
                    .level_residual
                    .iter()
                    .find(|(k, _)| *k == l)
                    .map_or(f64::NAN, |(_, v)| *v),
            }
        })
        .collect()
}

/// Analysis of one probe set, with what the figures need.
#[derive(Debug, Clone, PartialEq)]
pub struct SetAnalysis {
    /// `small` or `large`.
    pub set: String,
    /// The probes analysed (same order as `plastic.probes` entries' `index`).
    pub probes: Vec<ProbeInput>,
    /// The plastic analysis, or its error.
    pub plastic: Result<PlasticAnalysis, String>,
}

/// Analysis of one point, with what the figures need.
#[derive(Debug, Clone, PartialEq)]
pub struct PointAnalysis {
    /// Its summary entry.
    pub summary: PointSummary,
    /// The network (if read).
    pub network: Option<NetworkSnapshot>,
    /// The stiffness (if computed).
    pub stiffness: Option<Stiffness>,
    /// The probe sets analysed.
    pub sets: Vec<SetAnalysis>,
}

/// The analysis of a campaign: the summary and what the figures and the report need.
#[derive(Debug, Clone, PartialEq)]
pub struct RunAnalysis {
    /// The summary (`summary.json`).
    pub summary: Summary,
    /// Per point.
    pub points: Vec<PointAnalysis>,
    /// The input (loading curve, probes) for the figures.
    pub input: RunInput,
}

/// Reads a run directory and analyses it: [`RunInput::from_dir`] then [`analyse`].
pub fn analyse_run(dir: &Path) -> Result<RunAnalysis> {
    analyse_run_with(dir, &AnalysisOptions::default())
}

/// [`analyse_run`] with explicit options.
pub fn analyse_run_with(dir: &Path, opts: &AnalysisOptions) -> Result<RunAnalysis> {
    let input = RunInput::from_dir(dir)?;
    Ok(analyse_with(&input, opts))
}

fn z_of(contacts: usize, particles: usize) -> f64 {
    if particles == 0 {
        0.0
    } else {
        2.0 * contacts as f64 / particles as f64
    }
}

fn elastic(
    net: &NetworkSnapshot,
    pressure: f64,
    opts: &StiffnessOptions,
) -> Result<(ElasticSummary, Stiffness), String> {
    let (st, geometric, geometric_error) = match geometric_effect(net, opts) {
        Ok(g) => (g.without, Some(g.relative_change), None),
        Err(ge) => {
            let st = stiffness(net, opts).map_err(|e| e.to_string())?;
            (st, None, Some(ge.to_string()))
        }
    };
    let n = net.particles.len();
    let carrying: Vec<_> = net
        .contacts
        .iter()
        .filter(|c| c.normal_force > 0.0)
        .collect();
    let disk_area: f64 = net
        .particles
        .iter()
        .map(|p| std::f64::consts::PI * p.radius * p.radius)
        .sum();
    let mut c_over_p = st.c;
    for row in c_over_p.iter_mut() {
        for v in row.iter_mut() {
            *v /= pressure;
        }
    }
    Ok((
        ElasticSummary {
            step: net.step,
            particles: n,
            force_carrying_contacts: carrying.len(),
            z: z_of(carrying.len(), n),
            z_star: z_of(st.active_contacts, st.active_particles),
            rattlers: st.rattlers.len(),
            rattler_fraction: if n == 0 {
                0.0
            } else {
                st.rattlers.len() as f64 / n as f64
            },
            solid_fraction: disk_area / net.area(),
            sliding_contacts: carrying.iter().filter(|c| c.sliding).count(),
            floppy_modes: st.floppy_modes.len(),
            floppy_particles: st.floppy_particles().len(),
            c: st.c,
            c_over_p,
            s: st.s,
            geometric_effect: geometric,
            geometric_error,
        },
        st,
    ))
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Mean `|dsigma|/P` (11-22 plane) of the analysed probes of `level`.
fn amplitude_of(probes: &[ProbeInput], level: u32, pressure: f64) -> f64 {
    let a: Vec<f64> = probes
        .iter()
        .filter(|p| p.level == level)
        .map(|p| p.dsigma[0].hypot(p.dsigma[1]) / pressure)
        .collect();
    if a.is_empty() {
        f64::NAN
    } else {
        a.iter().sum::<f64>() / a.len() as f64
    }
}

fn plastic_set(
    set: &str,
    probes: Vec<ProbeInput>,
    s: &[[f64; 3]; 3],
    pressure: f64,
    opts: &PlasticOptions,
    measured: bool,
) -> (PlasticSummary, SetAnalysis) {
    let samples: Vec<ProbeSample> = probes
        .iter()
        .map(|p| ProbeSample {
            direction: p.direction,
            level: p.level,
            dsigma: if measured {
                p.measured_dsigma().unwrap_or(p.dsigma)
            } else {
                p.dsigma
            },
            deps: p.deps,
            converged: p.converged,
        })
        .collect();
    let plastic = analyse_probes(&samples, s, pressure, opts).map_err(|e| {
        // name probes by id, not by their index in this set
        let mut msg = e.to_string();
        for (k, p) in probes.iter().enumerate().rev() {
            msg = msg.replace(&format!("probes[{k}]"), &format!("probe {}", p.id));
        }
        msg
    });
    let unit = if set == "large" {
        LARGE_UNIT
    } else {
        SMALL_UNIT
    };
    let result = plastic.as_ref().ok().map(|a| PlasticResult {
        control_noise: a.control_noise,
        noise_floor_level: a.noise_floor_level,
        noise_floor: a.noise_floor,
        threshold: a.threshold,
        iterations: a.iterations,
        plastic_probes: a.probes.iter().filter(|r| r.plastic).count(),
        pi_deg: a.flow.angle_deg,
        pi: a.flow.pi,
        pi_spread_deg: a.flow.spread_deg,
        pi_against: a.flow.against,
        xi_deg: a.yield_fit.angle_deg,
        xi: a.yield_fit.xi,
        non_associativity_deg: a.non_associativity_deg,
        e_p: a.yield_fit.e_p,
        e_p_over_p: a.yield_fit.e_p_over_p,
        offset: a.yield_fit.offset,
        elastic_limit_over_p: a.yield_fit.elastic_limit / pressure,
        offset_over_noise: if a.noise_floor > 0.0 {
            a.yield_fit.offset / a.noise_floor
        } else {
            f64::NAN
        },
        r2: a.yield_fit.r2,
        rms_residual: a.yield_fit.rms_residual,
        relative_rms_residual: a.yield_fit.relative_rms_residual,
        unloading_rms: a.yield_fit.unloading_rms,
        loading: a.yield_fit.loading,
        unloading: a.yield_fit.unloading,
        fit_levels: a.yield_fit.levels,
        linear_range: [a.linear_range.first_level, a.linear_range.last_level],
        linearity_tolerance: a.linear_range.tolerance,
        range_residual: a.linear_range.range_residual.clone(),
        recommended_levels: a.recommended_levels,
        recommended_amplitude_over_p: [
            amplitude_of(&probes, a.recommended_levels[0], pressure),
            amplitude_of(&probes, a.recommended_levels[1], pressure),
        ],
        per_level: per_level(a, pressure),
    });
    (
        PlasticSummary {
            set: set.to_string(),
            level_unit_over_p: unit,
            probes: probes.len(),
            error: plastic.as_ref().err().cloned(),
            result,
        },
        SetAnalysis {
            set: set.to_string(),
            probes,
            plastic,
        },
    )
}

fn stress_control(probes: &[ProbeInput], pressure: f64) -> StressControl {
    let (mut max, mut sq, mut rel) = (0.0f64, 0.0, 0.0f64);
    for q in probes {
        let m = q.measured_dsigma().expect("checked by the caller");
        let e = ((m[0] - q.dsigma[0]).powi(2)
            + (m[1] - q.dsigma[1]).powi(2)
            + (m[2] - q.dsigma[2]).powi(2))
        .sqrt();
        max = max.max(e / pressure);
        sq += (e / pressure).powi(2);
        let n = (q.dsigma[0].powi(2) + q.dsigma[1].powi(2) + q.dsigma[2].powi(2)).sqrt();
        if q.level > 0 && n > 0.0 {
            rel = rel.max(e / n);
        }
    }
    let mut steps: Vec<u64> = probes
        .iter()
        .filter(|q| q.level > 0)
        .filter_map(|q| q.steps)
        .collect();
    steps.sort_unstable();
    StressControl {
        max_error_over_p: max,
        rms_error_over_p: if probes.is_empty() {
            0.0
        } else {
            (sq / probes.len() as f64).sqrt()
        },
        max_relative_error: rel,
        control_steps: probes
            .iter()
            .filter(|q| q.level == 0)
            .filter_map(|q| q.steps)
            .max(),
        median_probe_steps: steps.get(steps.len() / 2).copied(),
    }
}

fn analyse_point(
    p: &PointInput,
    probes: &[&ProbeInput],
    pressure: f64,
    opts: &AnalysisOptions,
    warnings: &mut Vec<String>,
) -> PointAnalysis {
    let (sopts, popts) = (&opts.stiffness, &opts.plastic);
    let mut counts = ProbeCounts {
        total: probes.len(),
        ..Default::default()
    };
    let mut usable: Vec<ProbeInput> = Vec::new();
    for q in probes {
        if !q.converged {
            counts.excluded_unconverged.push(q.id.clone());
        } else if !finite3(&q.dsigma) || !finite3(&q.deps) {
            counts.excluded_invalid.push(format!(
                "{}: non-finite dsigma {:?} or deps {:?}",
                q.id, q.dsigma, q.deps
            ));
        } else {
            usable.push((*q).clone());
        }
    }
    counts.analysed = usable.len();
    counts.control = usable.iter().filter(|q| q.level == 0).count();
    let measured = opts.measured_dsigma
        && !usable.is_empty()
        && usable.iter().all(|q| q.measured_dsigma().is_some());
    if opts.measured_dsigma && !measured && !usable.is_empty() {
        warnings.push(format!(
            "point {}: some probes have no stress_start/stress_end: the imposed dsigma is used",
            p.index
        ));
    }
    let control = measured.then(|| stress_control(&usable, pressure));
    if let Some(sc) = &control
        && let (Some(c), Some(m)) = (sc.control_steps, sc.median_probe_steps)
        && 4 * c < m
    {
        warnings.push(format!(
            "point {}: the control probe ran {c} steps, the probes a median {m}: its noise floor does not measure the drift over a probe's duration",
            p.index
        ));
    }
    let mut summary = PointSummary {
        index: p.index,
        target_stress_ratio: p.target_ratio,
        stress_ratio: p.ratio,
        reached: p.reached,
        hold_converged: p.hold_converged,
        network: p.network_source.clone(),
        error: None,
        elastic: None,
        probes: counts,
        dsigma_source: if measured { "measured" } else { "nominal" }.into(),
        stress_control: control,
        plastic: None,
        plastic_large: None,
    };
    let net = match &p.network {
        Ok(n) => n,
        Err(e) => {
            summary.error = Some(e.clone());
            return PointAnalysis {
                summary,
                network: None,
                stiffness: None,
                sets: Vec::new(),
            };
        }
    };
    let (el, st) = match elastic(net, pressure, sopts) {
        Ok(x) => x,
        Err(e) => {
            summary.error = Some(format!("stiffness of point {}: {e}", p.index));
            return PointAnalysis {
                summary,
                network: Some(net.clone()),
                stiffness: None,
                sets: Vec::new(),
            };
        }
    };
    summary.elastic = Some(el);
    let mut sets = Vec::new();
    for (name, large) in [("small", false), ("large", true)] {
        // control probes (level 0) serve both sets
        let set: Vec<ProbeInput> = usable
            .iter()
            .filter(|q| q.level == 0 || q.large_set == large)
            .cloned()
            .collect();
        if !set.iter().any(|q| q.level > 0) {
            continue;
        }
        let (ps, sa) = plastic_set(name, set, &st.s, pressure, popts, measured);
        if large {
            summary.plastic_large = Some(ps);
        } else {
            summary.plastic = Some(ps);
        }
        sets.push(sa);
    }
    if sets.is_empty() && !probes.is_empty() {
        summary.plastic = Some(PlasticSummary {
            set: "small".into(),
            level_unit_over_p: SMALL_UNIT,
            probes: usable.len(),
            error: Some(format!(
                "no analysable probe with level > 0 among the {} probes of point {}",
                probes.len(),
                p.index
            )),
            result: None,
        });
    }
    PointAnalysis {
        summary,
        network: Some(net.clone()),
        stiffness: Some(st),
        sets,
    }
}

/// Analyses a campaign with [`AnalysisOptions::default`] (the default options of
/// [`stiffness`] and [`analyse_probes`], measured stress increments).
pub fn analyse(input: &RunInput) -> RunAnalysis {
    analyse_with(input, &AnalysisOptions::default())
}

/// [`analyse`] with explicit options.
pub fn analyse_with(input: &RunInput, opts: &AnalysisOptions) -> RunAnalysis {
    let pressure = input.meta.pressure;
    let mut warnings = input.warnings.clone();
    let known: Vec<u32> = input.points.iter().map(|p| p.index).collect();
    let mut orphan_probes = Vec::new();
    for q in &input.probes {
        if !known.contains(&q.point) {
            orphan_probes.push(q.id.clone());
            warnings.push(format!(
                "probe {} names point {}, which is not among the points of the manifest {:?}: ignored",
                q.id, q.point, known
            ));
        }
    }
    let mut points = Vec::new();
    for p in &input.points {
        let probes: Vec<&ProbeInput> = input.probes.iter().filter(|q| q.point == p.index).collect();
        if probes.is_empty() {
            warnings.push(format!("point {} has no probes", p.index));
        }
        points.push(analyse_point(p, &probes, pressure, opts, &mut warnings));
    }
    let m = &input.meta;
    RunAnalysis {
        summary: Summary {
            name: m.name.clone(),
            family: m.family.clone(),
            kappa: m.kappa,
            pressure,
            kn: m.kn,
            kt: m.kt,
            directions: m.directions,
            levels: m.levels.clone(),
            campaign_complete: m.complete,
            options: *opts,
            points: points.iter().map(|p| p.summary.clone()).collect(),
            orphan_probes,
            warnings,
            analysis_version: env!("CARGO_PKG_VERSION").to_string(),
        },
        points,
        input: input.clone(),
    }
}

/// What [`write_outputs`] wrote.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Outputs {
    /// Every file written, in order.
    pub files: Vec<PathBuf>,
    /// Figures that could not be drawn, with the reason (the rest is written).
    pub figure_errors: Vec<String>,
}

/// The deterministic JSON text of `summary.json`.
pub fn summary_json(a: &RunAnalysis) -> String {
    let mut s = serde_json::to_string_pretty(&a.summary).expect("summary serialises");
    s.push('\n');
    s
}

/// The per-probe table: the imposed and the analysed stress increment (measured or imposed,
/// see [`AnalysisOptions::measured_dsigma`]), `deps`, `deps_E = S dsigma` and
/// `deps_P = deps - deps_E` of every analysed probe, force/length and strain (CSV,
/// deterministic).
pub fn probes_csv(a: &RunAnalysis) -> String {
    let mut out = String::from(
        "point,set,id,direction,level,imposed_dsigma11,imposed_dsigma22,imposed_dsigma12,dsigma11,dsigma22,dsigma12,deps11,deps22,deps12,deps_e11,deps_e22,deps_e12,deps_p11,deps_p22,deps_p12,norm_p,plastic,dsigma_dot_xi\n",
    );
    for p in &a.points {
        for s in &p.sets {
            let Ok(pl) = &s.plastic else { continue };
            for r in &pl.probes {
                let q = &s.probes[r.index];
                let x = r.dsigma[0] * pl.yield_fit.xi[0] + r.dsigma[1] * pl.yield_fit.xi[1];
                out.push_str(&format!(
                    "{},{},{},{},{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{},{:e}\n",
                    p.summary.index,
                    s.set,
                    q.id,
                    r.direction,
                    r.level,
                    q.dsigma[0],
                    q.dsigma[1],
                    q.dsigma[2],
                    r.dsigma[0],
                    r.dsigma[1],
                    r.dsigma[2],
                    q.deps[0],
                    q.deps[1],
                    q.deps[2],
                    r.deps_e[0],
                    r.deps_e[1],
                    r.deps_e[2],
                    r.deps_p[0],
                    r.deps_p[1],
                    r.deps_p[2],
                    r.norm_p,
                    r.plastic,
                    x
                ));
            }
        }
    }
    out
}

/// Writes `summary.json`, `probes_analysis.csv`, the figures (SVG and PNG) and `report.md`
/// into `out_dir` (created). A figure that fails is reported in [`Outputs::figure_errors`],
/// the rest is still written.
pub fn write_outputs(a: &RunAnalysis, out_dir: &Path) -> Result<Outputs> {
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let mut out = Outputs::default();
    let write = |name: &str, bytes: &[u8], out: &mut Outputs| -> Result<()> {
        let path = out_dir.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
        out.files.push(path);
        Ok(())
    };
    write("summary.json", summary_json(a).as_bytes(), &mut out)?;
    write("probes_analysis.csv", probes_csv(a).as_bytes(), &mut out)?;
    let figures = crate::figures::all_figures(a);
    let mut drawn = Vec::new();
    for fig in figures {
        match fig.svg {
            Ok(svg) => {
                write(&format!("{}.svg", fig.name), svg.as_bytes(), &mut out)?;
                match crate::figures::svg_to_png(&svg) {
                    Ok(png) => write(&format!("{}.png", fig.name), &png, &mut out)?,
                    Err(e) => out.figure_errors.push(format!("{}.png: {e:#}", fig.name)),
                }
                drawn.push((fig.name, fig.caption));
            }
            Err(e) => out.figure_errors.push(format!("{}: {e:#}", fig.name)),
        }
    }
    let report = crate::report::report_md(a, &drawn, &out.figure_errors);
    write("report.md", report.as_bytes(), &mut out)?;
    Ok(out)
}
