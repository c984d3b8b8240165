//! Helpers for the integration tests of the DEM laboratory: loading curves and their
//! comparison.

use dem_sim::programme::{BiaxialSpec, Family, PreparationSpec, Sample, prepare};

/// Prepares a specimen of `family` and loads it biaxially to `max_axial_strain`, recording a
/// sample every `record_every` steps.
pub fn loading_curve(
    family: Family,
    n: usize,
    seed: u64,
    max_axial_strain: f64,
    record_every: u64,
) -> anyhow::Result<Vec<Sample>> {
    let spec = PreparationSpec::family(family, n, seed);
    let (mut lab, report) = prepare(&spec, |_, _| {})?;
    eprintln!(
        "{family:?}: prepared, z* = {:.3}, solid fraction {:.4}",
        report.coordination.z_star, report.solid_fraction
    );
    let biaxial = BiaxialSpec {
        max_axial_strain,
        record_every,
        ..BiaxialSpec::default()
    };
    Ok(lab.biaxial(&biaxial, |_| {})?)
}

/// `q/p` at axial strain `eps22`, linearly interpolated along a curve (None outside it).
pub fn q_over_p_at(curve: &[Sample], eps22: f64) -> Option<f64> {
    curve.windows(2).find_map(|w| {
        let (a, b) = (w[0].strain[1], w[1].strain[1]);
        (a <= eps22 && eps22 <= b && b > a).then(|| {
            let t = (eps22 - a) / (b - a);
            w[0].q_over_p + t * (w[1].q_over_p - w[0].q_over_p)
        })
    })
}
