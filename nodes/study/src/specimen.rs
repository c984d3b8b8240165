//! The fixed specimen of a study: prepared, loaded biaxially to the investigation point,
//! forked and finely equilibrated exactly as a campaign does it (in this process, with the
//! lab's own servo law), then cached as a checkpoint keyed by everything that defines it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use dem_analysis::{Stiffness, StiffnessOptions};
use dem_orchestrator::campaign::Resolved;
use dem_sim::checkpoint::{self, digest};
use dem_sim::probe::HoldOutcome;
use dem_sim::programme::{BiaxialSpec, InProcess, LAB_CHECKPOINT, Lab, prepare};
use serde::{Deserialize, Serialize};

/// An equilibrated investigation point.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct InvestigationPoint {
    /// The lab held at the point (finely equilibrated).
    pub lab: Lab,
    /// The stress ratio `sigma22/sigma11` asked for.
    pub ratio: f64,
    /// What the fine equilibration measured.
    pub hold: HoldOutcome,
    /// Wall time of the preparation, loading and hold, s.
    pub wall_seconds: f64,
}

/// What defines a point (the cache key).
#[derive(Serialize)]
struct PointKey<'a> {
    preparation: &'a dem_sim::programme::PreparationSpec,
    biaxial: &'a BiaxialSpec,
    ratio: f64,
    fine: &'a dem_sim::diagnostics::EquilibriumCriteria,
    max_steps: u64,
    check_every: u64,
}

/// Kind name of a cached investigation point.
pub const POINT_KIND: &str = "study_point";

/// The cache file of the point `ratio` of `campaign` under `cache`.
pub fn cache_path(cache: &Path, campaign: &Resolved, ratio: f64) -> PathBuf {
    cache.join(point_key(campaign, ratio))
}

/// The name of the point's cache file: the disks, the seed and a digest of everything that
/// defines the point (independent of where the cache is, so a cache can be moved).
pub fn point_key(campaign: &Resolved, ratio: f64) -> String {
    let key = PointKey {
        preparation: &campaign.preparation,
        biaxial: &campaign.biaxial,
        ratio,
        fine: &campaign.fine,
        max_steps: campaign.hold_max_steps,
        check_every: campaign.hold_check_every,
    };
    let d = digest(&key);
    format!(
        "point_n{}_s{}_{}.ckpt",
        campaign.preparation.gas.particles,
        campaign.preparation.gas.seed,
        &d[..16]
    )
}

/// The investigation point at `ratio`: read from `cache` if made before with the same
/// definition, else made (and cached). `progress` gets stage names.
pub fn investigation_point(
    campaign: &Resolved,
    ratio: f64,
    cache: &Path,
    mut progress: impl FnMut(&str),
) -> Result<InvestigationPoint> {
    let path = cache_path(cache, campaign, ratio);
    if path.exists() {
        return checkpoint::load(&path, POINT_KIND)
            .with_context(|| format!("reading the cached point {}", path.display()));
    }
    let started = std::time::Instant::now();
    progress("preparation");
    let (mut lab, _) =
        prepare(&campaign.preparation, |_, _| {}).context("preparing the specimen of the study")?;
    progress("biaxial loading");
    let spec = BiaxialSpec {
        stop_stress_ratio: Some(ratio),
        ..campaign.biaxial
    };
    let mut fork: Option<Lab> = None;
    let mut ctl = InProcess(lab.servo.clone());
    let (curve, _) = lab
        .biaxial_with(
            &mut ctl,
            &spec,
            |_| {},
            &[ratio],
            |_, l| {
                fork = Some(l.clone());
                Ok(())
            },
        )
        .context("biaxial loading to the investigation point")?;
    let Some(mut point) = fork else {
        let peak = curve
            .iter()
            .map(|s| s.stress[1] / s.stress[0])
            .fold(f64::NEG_INFINITY, f64::max);
        return Err(anyhow!(
            "the investigation point sigma22/sigma11 = {ratio} was not reached before the axial \
             strain {} (peak ratio {peak:.4}): lower `investigation.stress_ratios` or raise \
             `biaxial.max_axial_strain` in the campaign",
            spec.max_axial_strain
        ));
    };
    progress("fine equilibration");
    let mut ctl = InProcess(point.servo.clone());
    let hold = point
        .hold_investigation_point(
            &mut ctl,
            &campaign.fine,
            campaign.hold_max_steps,
            campaign.hold_check_every,
        )
        .context("fine equilibration of the investigation point")?;
    point.servo = ctl.0;
    if !hold.converged {
        return Err(anyhow!(
            "the investigation point was not finely equilibrated within {} steps \
             (investigation.max_steps of the campaign): {:?}",
            hold.steps,
            hold.equilibrium
        ));
    }
    let out = InvestigationPoint {
        lab: point,
        ratio,
        hold,
        wall_seconds: started.elapsed().as_secs_f64(),
    };
    std::fs::create_dir_all(cache)
        .with_context(|| format!("creating the cache directory {}", cache.display()))?;
    checkpoint::save(&path, &out, POINT_KIND)
        .with_context(|| format!("caching the point in {}", path.display()))?;
    Ok(out)
}

/// The elastic stiffness of the point's contact network (DESIGN §4).
pub fn point_stiffness(point: &InvestigationPoint) -> Result<Stiffness> {
    let net = dem_bus::snapshot::network_snapshot(&point.lab.sim);
    dem_analysis::stiffness(&net, &StiffnessOptions::default())
        .map_err(|e| anyhow!("stiffness matrix of the investigation point: {e}"))
}

/// A lab checkpoint of the point, for users who want to probe it with the campaign tools.
pub fn save_lab(point: &InvestigationPoint, path: &Path) -> Result<()> {
    checkpoint::save(path, &point.lab, LAB_CHECKPOINT)
        .with_context(|| format!("writing {}", path.display()))
}
