//! The loading-curve figure of a biaxial test (like the paper's Figs. 1-2): `q/p` and the
//! volumetric strain against the axial strain, as SVG.

use std::path::Path;

use anyhow::{Context, Result};
use dem_sim::programme::Sample;
use plotters::coord::Shift;
use plotters::prelude::*;

fn range(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let lo = values.clone().fold(f64::INFINITY, f64::min);
    let hi = values.fold(f64::NEG_INFINITY, f64::max);
    let pad = 0.05 * (hi - lo).max(1e-12);
    (lo - pad, hi + pad)
}

/// One panel: `value` of every sample against the axial strain in percent.
fn panel(
    area: &DrawingArea<SVGBackend, Shift>,
    label: &str,
    curve: &[Sample],
    value: impl Fn(&Sample) -> f64,
) -> Result<()> {
    let (x0, x1) = range(curve.iter().map(|s| 100.0 * s.strain[1]));
    let (y0, y1) = range(curve.iter().map(&value));
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("axial strain eps22 (%), compression > 0")
        .y_desc(label)
        .draw()?;
    chart.draw_series(LineSeries::new(
        curve.iter().map(|s| (100.0 * s.strain[1], value(s))),
        BLUE.stroke_width(2),
    ))?;
    Ok(())
}

/// Writes `<path>`: two panels sharing the axial-strain axis (compression positive).
pub fn loading_curve(path: &Path, title: &str, curve: &[Sample]) -> Result<()> {
    let root = SVGBackend::new(path, (900, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let (top, bottom) = root.split_vertically(330);
    panel(&top, "q/p", curve, |s| s.q_over_p)?;
    panel(
        &bottom,
        "volumetric strain (%), compression > 0",
        curve,
        |s| 100.0 * s.volumetric_strain,
    )?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
