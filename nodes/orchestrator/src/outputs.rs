//! The outputs of a campaign in its directory: `loading_curve.csv`, `probes.csv` and the
//! `campaign.json` manifest naming every file (written atomically; rewritten at the end of
//! every session, so an interrupted campaign still has a manifest of what it has).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use dem_bus::jobs::{CURVE_KIND, HOLD_KIND, PROBE_KIND, ProbeRecord};
use dem_sim::probe::HoldOutcome;
use dem_sim::programme::Sample;
use serde_json::json;

use crate::campaign::{ProbeKey, Resolved};
use crate::journal::{Journal, Status};
use crate::run::{Layout, RunSummary, forks_reached};

fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

/// `loading_curve.csv` from the biaxial job's curve file.
pub fn write_loading_curve(layout: &Layout) -> Result<()> {
    let curve: Vec<Sample> = dem_sim::checkpoint::load(&layout.curve(), CURVE_KIND)?;
    let mut text = String::from(
        "step,time_t0,eps11,eps22,eps12,eps_v,s11_P,s22_P,s12_P,q_over_p,z,z_star,solid_fraction\n",
    );
    for s in &curve {
        let _ = writeln!(
            text,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.step,
            s.time,
            s.strain[0],
            s.strain[1],
            s.strain[2],
            s.volumetric_strain,
            s.stress[0],
            s.stress[1],
            s.stress[2],
            s.q_over_p,
            s.z,
            s.z_star,
            s.solid_fraction
        );
    }
    write_atomic(&layout.path("loading_curve.csv"), &text)
}

/// `path` relative to the run directory.
pub fn relative(layout: &Layout, path: std::path::PathBuf) -> std::path::PathBuf {
    path.strip_prefix(&layout.root)
        .map(std::path::Path::to_path_buf)
        .unwrap_or(path)
}

/// The entry of probe `key` in `probes.json` (also its `probe` document on the results topic).
pub fn probe_entry(layout: &Layout, key: &ProbeKey, rec: &ProbeRecord) -> serde_json::Value {
    let o = &rec.outcome;
    json!({
        "id": key.id(),
        "point": key.point,
        "direction": key.direction,
        "level": key.level,
        "large_set": key.large,
        "dsigma": rec.spec.dsigma,
        "deps": o.deps,
        "converged": o.converged,
        "steps": o.steps,
        "ramp_steps": o.ramp_steps,
        "wall_seconds": rec.wall_seconds,
        "stress_start": o.stress_start,
        "stress_end": o.stress_end,
        "file": relative(layout, layout.probe(key)),
    })
}

/// The entry of point `i` in the manifest's `points`, without its probe counts (also its
/// `point` document on the results topic): `fork` as in [`forks_reached`], `hold` the outcome
/// of its hold, if written.
pub fn point_entry(
    layout: &Layout,
    i: usize,
    target_ratio: f64,
    fork: Option<&(usize, u64, f64)>,
    hold: Option<&HoldOutcome>,
) -> serde_json::Value {
    let rel = |p| relative(layout, p);
    json!({
        "index": i,
        "target_stress_ratio": target_ratio,
        "reached": fork.is_some(),
        "fork_step": fork.map(|f| f.1),
        "stress_ratio": fork.map(|f| f.2),
        "fork_checkpoint": fork.map(|_| rel(layout.fork(i))),
        "checkpoint": hold.map(|_| rel(layout.point(i))),
        "network": hold.map(|_| rel(layout.network(i))),
        "hold": hold.map(|h| json!({
            "file": rel(layout.hold(i)),
            "converged": h.converged,
            "steps": h.steps,
            "creep": h.creep,
            "equilibrium": h.equilibrium,
        })),
    })
}

/// `probes.csv`, the probe records present, and the manifest.
pub fn write_all(
    r: &Resolved,
    layout: &Layout,
    journal: &Journal,
    summary: &RunSummary,
) -> Result<()> {
    let p = r.preparation.scale.pressure;
    let forks = forks_reached(journal);
    let mut csv = String::from(
        "id,point,stress_ratio,direction,angle_deg,level,large_set,ds11_P,ds22_P,de11,de22,de12,\
         converged,steps,ramp_steps,wall_s,force,torque,stress,kinetic\n",
    );
    let mut points = Vec::new();
    let mut probes_json = Vec::new();
    let rel = |path: std::path::PathBuf| -> std::path::PathBuf {
        path.strip_prefix(&layout.root)
            .map(std::path::Path::to_path_buf)
            .unwrap_or(path)
    };
    for (i, ratio_target) in r.stress_ratios.iter().enumerate() {
        let fork = forks.iter().find(|f| f.0 == i);
        let hold: Option<HoldOutcome> = dem_sim::checkpoint::load(&layout.hold(i), HOLD_KIND).ok();
        let mut counts = [0usize; 3]; // done, not converged, failed
        let rose = r.rose(i);
        for key in &rose {
            let id = format!("probe_{}", key.id());
            match journal.status(&id) {
                Some(Status::Done) => counts[0] += 1,
                Some(Status::NotConverged) => counts[1] += 1,
                Some(Status::Failed) => counts[2] += 1,
                _ => {}
            }
            let Ok(rec) = dem_sim::checkpoint::load::<ProbeRecord>(&layout.probe(key), PROBE_KIND)
            else {
                continue;
            };
            let o = &rec.outcome;
            probes_json.push(probe_entry(layout, key, &rec));
            let angle = f64::from(key.direction) * 360.0 / f64::from(r.probes.directions);
            let _ = writeln!(
                csv,
                "{},{i},{},{},{angle},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                key.id(),
                fork.map_or(f64::NAN, |f| f.2),
                key.direction,
                key.level,
                key.large,
                rec.spec.dsigma[0] / p,
                rec.spec.dsigma[1] / p,
                o.deps[0],
                o.deps[1],
                o.deps[2],
                o.converged,
                o.steps,
                o.ramp_steps,
                rec.wall_seconds,
                o.equilibrium.force,
                o.equilibrium.torque,
                o.equilibrium.stress,
                o.equilibrium.kinetic
            );
        }
        let mut entry = point_entry(layout, i, *ratio_target, fork, hold.as_ref());
        entry["probes"] = json!({
            "total": rose.len(),
            "done": counts[0],
            "not_converged": counts[1],
            "failed": counts[2],
        });
        points.push(entry);
    }
    write_atomic(&layout.path("probes.csv"), &csv)?;
    write_atomic(
        &layout.path("probes.json"),
        &serde_json::to_string_pretty(&probes_json)?,
    )?;
    let biaxial = journal.detail("biaxial");
    let mcap: Vec<_> = std::iter::once(layout.mcap(&r.name))
        .chain((0..r.workers).map(|k| layout.mcap(&format!("{}_w{k}", r.name))))
        .filter(|p| p.exists())
        .map(rel)
        .collect();
    let manifest = json!({
        "name": r.name,
        "family": r.family,
        "campaign": r,
        "complete": summary.complete,
        "sessions": journal.sessions,
        "last_session": summary,
        "preparation": journal.detail("prepare"),
        "biaxial": biaxial,
        "not_reached": biaxial.and_then(|b| b.get("not_reached")),
        "peak_stress_ratio": biaxial.and_then(|b| b.get("peak_ratio")),
        "points": points,
        "files": {
            "journal": rel(layout.journal()),
            "loading_curve_csv": "loading_curve.csv",
            "loading_curve": rel(layout.curve()),
            "probes_csv": "probes.csv",
            "probes_json": "probes.json",
            "probes_dir": "probes",
            "prepared_checkpoint": rel(layout.prepared()),
            "biaxial_end_checkpoint": rel(layout.biaxial_end()),
            "mcap": mcap,
            "logs": rel(layout.logs()),
        },
        "pressure": r.preparation.scale.pressure,
        "kn": r.preparation.kappa * r.preparation.scale.pressure,
        "kt": r.preparation.kappa * r.preparation.kt_over_kn * r.preparation.scale.pressure,
        "warnings": r.warnings,
    });
    write_atomic(
        &layout.path("campaign.json"),
        &serde_json::to_string_pretty(&manifest)?,
    )
}
