//! Where the stiffness matrix becomes singular: the run of a rigidity sweep
//! ([`dem_analysis::rigidity`]) on a network snapshot file and its outputs, `<stem>.json`,
//! `<stem>.csv` and the chart `<stem>.svg` / `<stem>.png` (stem `stiffness_kt_ratio` or
//! `stiffness_removed_fraction`). The command is `dem-rigidity`.
//!
//! Units: `K_T/K_N`, eigenvalues and moduli over `K_N` are dimensionless; moduli in the JSON
//! are in force/length (stress), compression positive.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use dem_analysis::NetworkSnapshot;
use dem_analysis::rigidity::{RigidityKnob, RigidityPoint, RigiditySweep, rigidity_sweep};
use serde::{Deserialize, Serialize};

use crate::rigidity_chart::rigidity_svg;

/// The default values of a knob: `K_T/K_N` from 1 down to 1e-12 and 0; or 0 to 30% of the
/// contacts removed in steps of 2%.
pub fn default_values(knob: RigidityKnob) -> Vec<f64> {
    match knob {
        RigidityKnob::KtRatio => {
            let mut v = vec![1.0, 0.3, 0.1, 0.03, 0.01];
            v.extend((3..=12).map(|e| 10f64.powi(-e)));
            v.push(0.0);
            v
        }
        RigidityKnob::RemovedFraction => (0..=15).map(|k| 0.02 * k as f64).collect(),
    }
}

/// A rigidity sweep and its results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigidityRun {
    /// Name of the network (for titles).
    pub name: String,
    /// `K_N` of the network, force/length per length.
    pub kn: f64,
    /// Non-rattlers and `z*` of the network as given (before the knob).
    pub base_z_star: f64,
    /// What was swept.
    pub sweep: RigiditySweep,
    /// One point per value, in the order of `sweep.values`.
    pub points: Vec<RigidityPoint>,
}

/// Runs `sweep` on `net`. Errors name the invalid field and its allowed range.
pub fn run(name: &str, net: &NetworkSnapshot, sweep: &RigiditySweep) -> Result<RigidityRun> {
    let points = rigidity_sweep(net, sweep).context("rigidity sweep")?;
    let r = dem_analysis::find_rattlers(net, sweep.options.min_contacts);
    let active = r.active.iter().filter(|&&a| a).count();
    Ok(RigidityRun {
        name: name.to_string(),
        kn: net.kn,
        base_z_star: if active > 0 {
            2.0 * r.active_contacts.len() as f64 / active as f64
        } else {
            0.0
        },
        sweep: sweep.clone(),
        points,
    })
}

/// The x coordinate of every point on the chart: `log10(K_T/K_N)` (`K_T = 0` one decade
/// left of the smallest positive ratio, or at -13 without one) or the fraction removed.
pub fn chart_x(points: &[RigidityPoint], knob: RigidityKnob) -> Vec<f64> {
    match knob {
        RigidityKnob::KtRatio => {
            let min = points
                .iter()
                .filter(|p| p.value > 0.0)
                .map(|p| p.value.log10())
                .fold(f64::INFINITY, f64::min);
            let zero = if min.is_finite() { min - 1.0 } else { -13.0 };
            points
                .iter()
                .map(|p| if p.value > 0.0 { p.value.log10() } else { zero })
                .collect()
        }
        RigidityKnob::RemovedFraction => points.iter().map(|p| p.value).collect(),
    }
}

/// The first `x` (in the order of the points) where `z*` crosses `z` downwards, linearly
/// interpolated between two consecutive points: where the counting boundary `z* = z` lies
/// on a chart of the removed fraction.
pub fn z_crossing(points: &[RigidityPoint], xs: &[f64], z: f64) -> Option<f64> {
    (1..points.len()).find_map(|k| {
        let (a, b) = (points[k - 1].z_star, points[k].z_star);
        (a >= z && b < z).then(|| xs[k - 1] + (a - z) / (a - b) * (xs[k] - xs[k - 1]))
    })
}

/// The rigidity boundary: where on the chart (x) and its legend text. In the order of
/// decreasing rigidity (decreasing `K_T/K_N`, increasing fraction removed) it lies between the
/// last setting that ran and the first that stopped; for `K_T/K_N` at the ratio where the
/// smallest eigenvalue, interpolated on log axes, meets the floppy tolerance when both
/// settings have one. `None` when no setting stopped.
pub fn boundary(
    points: &[RigidityPoint],
    xs: &[f64],
    knob: RigidityKnob,
    floppy_tolerance: f64,
) -> Option<(f64, String)> {
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| match knob {
        RigidityKnob::KtRatio => points[b].value.total_cmp(&points[a].value),
        RigidityKnob::RemovedFraction => points[a].value.total_cmp(&points[b].value),
    });
    let first = order.iter().position(|&i| points[i].stopped.is_some())?;
    let s = order[first];
    let Some(&r) = first.checked_sub(1).map(|k| &order[k]) else {
        return Some((
            xs[s],
            format!("stopped from {} = {}", knob.name(), points[s].value),
        ));
    };
    let (pr, ps) = (&points[r], &points[s]);
    match knob {
        RigidityKnob::KtRatio => {
            let lam = |p: &RigidityPoint| p.smallest_eigenvalue.filter(|&l| l > 0.0);
            if let (Some(lr), Some(ls), true) = (lam(pr), lam(ps), ps.value > 0.0) {
                let t = (floppy_tolerance.log10() - lr.log10()) / (ls.log10() - lr.log10());
                let x = xs[r] + t.clamp(0.0, 1.0) * (xs[s] - xs[r]);
                Some((x, format!("stops below K_T/K_N = {:.1e}", 10f64.powf(x))))
            } else {
                Some((
                    0.5 * (xs[r] + xs[s]),
                    format!(
                        "rigid down to K_T/K_N = {}, floppy at {}",
                        value_text(pr.value),
                        value_text(ps.value)
                    ),
                ))
            }
        }
        RigidityKnob::RemovedFraction => Some((
            0.5 * (xs[r] + xs[s]),
            format!(
                "floppy from {:.0}% removed (z* {:.3}; rigid at {:.3})",
                100.0 * ps.value,
                ps.z_star,
                pr.z_star
            ),
        )),
    }
}

/// A knob value as text: `1e-8` rather than `0.00000001` below 1e-3.
pub fn value_text(v: f64) -> String {
    if v != 0.0 && v.abs() < 1e-3 {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:e}"))
}

fn clean(s: &str) -> String {
    s.replace([',', '\n', '"'], ";")
}

/// The CSV: one row per setting. Moduli over `K_N`; `stopped` is `FloppyModes`, another
/// error's text, or empty when the analysis with `stiffness.floppy = "error"` ran.
pub fn csv(run: &RigidityRun) -> String {
    let mut s = String::from(
        "value,kt_ratio,removed_contacts,active_particles,active_contacts,z_star,dofs,constraints,dofs_minus_constraints,floppy_modes,rotational_modes,smallest_eigenvalue,smallest_rigid_eigenvalue,bulk_over_kn,shear_over_kn,weakest_over_kn,stopped,condense_error\n",
    );
    for p in &run.points {
        let m =
            |f: fn(&dem_analysis::rigidity::Moduli) -> f64| opt(p.moduli.map(|m| f(&m) / run.kn));
        let stopped = match &p.stopped {
            None => String::new(),
            Some(_) if p.stopped_floppy() => "FloppyModes".to_string(),
            Some(e) => clean(e),
        };
        let _ = writeln!(
            s,
            "{},{:e},{},{},{},{:.6},{},{},{},{},{},{},{},{},{},{},{},{}",
            value_text(p.value),
            p.kt_ratio,
            p.removed_contacts,
            p.active_particles,
            p.active_contacts,
            p.z_star,
            p.dofs,
            p.constraints,
            p.maxwell_count(),
            p.floppy_modes.map_or(String::new(), |f| f.to_string()),
            p.rotational_modes.map_or(String::new(), |f| f.to_string()),
            opt(p.smallest_eigenvalue),
            opt(p.smallest_rigid_eigenvalue),
            m(|m| m.bulk),
            m(|m| m.shear),
            m(|m| m.weakest),
            stopped,
            p.condense_error.as_deref().map_or(String::new(), clean)
        );
    }
    s
}

/// The chart of a run, as an SVG document.
pub fn svg(run: &RigidityRun) -> Result<String> {
    let title = format!(
        "{}: where K_uu becomes singular, knob {} (z* = {:.2})",
        run.name,
        run.sweep.knob.name(),
        run.base_z_star
    );
    rigidity_svg(
        &run.points,
        run.sweep.knob,
        run.kn,
        run.sweep.options.floppy_tolerance,
        &title,
    )
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

/// Writes `<stem>.json`, `<stem>.csv`, `<stem>.svg` and `<stem>.png` into `dir` (created);
/// returns the files written. Byte-identical for the same run.
pub fn write_outputs(run: &RigidityRun, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let stem = run.sweep.knob.file_stem();
    let json = serde_json::to_string_pretty(run).context("encoding the sweep")? + "\n";
    let svg = svg(run).context("drawing the chart")?;
    let png = dem_analysis::figures::svg_to_png(&svg).context("rasterising the chart")?;
    let mut files = Vec::new();
    for (ext, bytes) in [
        ("json", json.as_bytes()),
        ("csv", csv(run).as_bytes()),
        ("svg", svg.as_bytes()),
        ("png", png.as_slice()),
    ] {
        let p = dir.join(format!("{stem}.{ext}"));
        write(&p, bytes)?;
        files.push(p);
    }
    Ok(files)
}
