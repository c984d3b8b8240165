//! Charts of a study (SVG by plotters, PNG through the rasteriser of `dem-analysis`):
//!
//! - per knob, cost (wall time of the probe set, s) against error (aggregate relative error
//!   of `deps` against the reference), both on log axes, one labelled point per setting; the
//!   Pareto front joined; the error bound dashed; settings that failed (blow-up, servo
//!   oscillation, unconverged probes) as red crosses on the top edge, labelled with the cause,
//!   so the chart shows where the method stops working; settings below the noise floor grey;
//! - for `specimen.particles`, pi and xi against the number of disks with error bars (one
//!   standard deviation over the seeds).

use anyhow::{Result, anyhow};
use plotters::chart::MeshStyle;
use plotters::prelude::*;

use crate::runner::FailureKind;
use crate::study::{SettingResult, SweepResult};

pub(crate) fn de<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing: {e:?}")
}

pub(crate) type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The chart area of both kinds of chart: caption, margins, label areas, linear axes.
pub(crate) fn frame<'a, 'b>(
    root: &'a DrawingArea<SVGBackend<'b>, plotters::coord::Shift>,
    title: &str,
    x: (f64, f64),
    y: (f64, f64),
) -> Result<Chart<'a, 'b>> {
    ChartBuilder::on(root)
        .caption(title, ("sans-serif", 17))
        .margin(15)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(de)
}

/// The look of the axes of every study chart: label and description fonts, grid colours.
pub(crate) fn house_style<'m, 'a, 'b, X, Y, DB>(
    m: &'m mut MeshStyle<'a, 'b, X, Y, DB>,
) -> &'m mut MeshStyle<'a, 'b, X, Y, DB>
where
    X: Ranged,
    Y: Ranged,
    DB: DrawingBackend,
{
    m.label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(205, 205, 205))
}

/// The legend of the labelled series, at `position`.
pub(crate) fn legend<'a, 'b: 'a>(
    c: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
) -> Result<()> {
    c.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 12))
        .position(position)
        .draw()
        .map_err(de)
}

pub(crate) fn pow10_label(v: &f64) -> String {
    let r = v.round();
    if (v - r).abs() < 1e-9 {
        format!("1e{}", r as i64)
    } else {
        String::new()
    }
}

/// What a failed setting is called on the chart.
pub fn failure_label(s: &SettingResult) -> Option<&'static str> {
    match &s.failure {
        Some((FailureKind::BlowUp, _)) => Some("blow-up"),
        Some((FailureKind::ServoOscillation, _)) => Some("oscillation"),
        Some((FailureKind::InvalidSetting, _)) => Some("refused"),
        Some((FailureKind::Other, _)) => Some("failed"),
        Some((FailureKind::NotConverged, _)) => Some("not converged"),
        Some((FailureKind::Skipped, _)) => Some("skipped"),
        None if s.converged < s.probes => Some("not converged"),
        None if s.error().is_none() => Some("no error"),
        None => None,
    }
}

/// The cost-error chart of one sweep, as an SVG document.
pub fn pareto_svg(sweep: &SweepResult, bound: f64, title: &str) -> Result<String> {
    let s = &sweep.settings;
    let good: Vec<usize> = (0..s.len())
        .filter(|&i| failure_label(&s[i]).is_none())
        .collect();
    let floor = 1e-12;
    let lx = |v: f64| v.max(1e-6).log10();
    let ly = |v: f64| v.max(floor).log10();
    let xs: Vec<f64> = s
        .iter()
        .filter(|r| r.wall_seconds > 0.0)
        .map(|r| lx(r.wall_seconds))
        .collect();
    let ys: Vec<f64> = good
        .iter()
        .filter_map(|&i| s[i].error())
        .map(ly)
        .chain([ly(bound)])
        .collect();
    let (x0, x1) = span(&xs, 0.15);
    let (y0, mut y1) = span(&ys, 0.15);
    let any_failed = good.len() < s.len();
    // room above the data for the failures: five stacked rows
    let top = y1 + 0.45 * (y1 - y0).max(0.5);
    if any_failed {
        y1 = top + 0.05 * (top - y0);
    }
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (760, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(de)?;
        let mut c = frame(&root, title, (x0, x1), (y0, y1))?;
        house_style(
            c.configure_mesh()
                .x_desc("wall time of the probe set, s (log)")
                .y_desc("relative error of deps (log)")
                .x_label_formatter(&pow10_label)
                .y_label_formatter(&pow10_label)
                .x_labels((x1 - x0).ceil() as usize + 2)
                .y_labels((y1 - y0).ceil() as usize + 2),
        )
        .draw()
        .map_err(de)?;
        // the bound
        let bl = ly(bound);
        let n = 40;
        c.draw_series((0..n).filter(|k| k % 2 == 0).map(|k| {
            let a = x0 + (x1 - x0) * k as f64 / n as f64;
            let b = x0 + (x1 - x0) * (k + 1) as f64 / n as f64;
            PathElement::new(
                vec![(a, bl), (b, bl)],
                RGBColor(44, 160, 44).stroke_width(1),
            )
        }))
        .map_err(de)?
        .label(format!("bound {bound:e}"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RGBColor(44, 160, 44)));
        // the Pareto front
        let front: Vec<(f64, f64)> = sweep
            .pareto
            .iter()
            .filter_map(|&i| Some((lx(s[i].wall_seconds), ly(s[i].error()?))))
            .collect();
        c.draw_series(std::iter::once(PathElement::new(
            front.clone(),
            RGBColor(31, 119, 180).stroke_width(2),
        )))
        .map_err(de)?
        .label("Pareto front")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RGBColor(31, 119, 180)));
        for &i in &good {
            let Some(e) = s[i].error() else { continue };
            let p = (lx(s[i].wall_seconds), ly(e));
            let col = if s[i].below_noise_floor {
                RGBColor(150, 150, 150)
            } else if Some(i) == sweep.cheapest_within_bound {
                RGBColor(44, 160, 44)
            } else {
                RGBColor(31, 119, 180)
            };
            c.draw_series(std::iter::once(Circle::new(p, 5, col.filled())))
                .map_err(de)?;
            let mut label = s[i].value.to_string();
            if s[i].below_noise_floor {
                label.push_str(" (below noise)");
            }
            if Some(i) == sweep.cheapest_within_bound {
                label.push_str(" (default)");
            }
            c.draw_series(std::iter::once(Text::new(
                label,
                (p.0, p.1),
                ("sans-serif", 12).into_font().color(&BLACK),
            )))
            .map_err(de)?;
        }
        // failures along the top edge, stacked in the sweep's order so labels do not overlap
        let step = 0.06 * (top - y0);
        let failed = s
            .iter()
            .enumerate()
            .filter_map(|(i, r)| Some((i, r, failure_label(r)?)));
        for (k, (i, r, why)) in failed.enumerate() {
            let p = (
                lx(r.wall_seconds.max(10f64.powf(x0))),
                top - step * (k % 5) as f64,
            );
            c.draw_series(std::iter::once(Cross::new(
                p,
                6,
                RGBColor(214, 39, 40).stroke_width(2),
            )))
            .map_err(de)?;
            c.draw_series(std::iter::once(Text::new(
                format!("{}: {why}", s[i].value),
                (p.0, p.1),
                ("sans-serif", 11).into_font().color(&RGBColor(214, 39, 40)),
            )))
            .map_err(de)?;
        }
        legend(&mut c, SeriesLabelPosition::LowerLeft)?;
        root.present().map_err(de)?;
    }
    Ok(buf)
}

/// pi and xi against the number of disks, with one-standard-deviation bars over the seeds.
pub fn sizes_svg(sweep: &SweepResult, title: &str) -> Result<String> {
    let pts: Vec<(f64, [[f64; 2]; 3])> = sweep
        .sizes
        .iter()
        .filter_map(|s| Some(((s.particles as f64).log10(), s.mean_std?)))
        .collect();
    let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
    let ys: Vec<f64> = pts
        .iter()
        .flat_map(|p| {
            [
                p.1[0][0] - p.1[0][1],
                p.1[0][0] + p.1[0][1],
                p.1[1][0] - p.1[1][1],
                p.1[1][0] + p.1[1][1],
            ]
        })
        .collect();
    let (x0, x1) = span(&xs, 0.15);
    let (y0, y1) = span(&ys, 0.15);
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (760, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(de)?;
        let mut c = frame(&root, title, (x0, x1), (y0, y1))?;
        house_style(
            c.configure_mesh()
                .x_desc("number of disks (log10)")
                .y_desc("angle, degrees"),
        )
        .draw()
        .map_err(de)?;
        for (k, (name, col)) in [
            ("pi", RGBColor(31, 119, 180)),
            ("xi", RGBColor(214, 39, 40)),
        ]
        .into_iter()
        .enumerate()
        {
            c.draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1[k][0])),
                col.stroke_width(2),
            ))
            .map_err(de)?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col));
            for p in &pts {
                let [m, sd] = p.1[k];
                c.draw_series(std::iter::once(PathElement::new(
                    vec![(p.0, m - sd), (p.0, m + sd)],
                    col.stroke_width(2),
                )))
                .map_err(de)?;
                c.draw_series(std::iter::once(Circle::new((p.0, m), 4, col.filled())))
                    .map_err(de)?;
            }
        }
        legend(&mut c, SeriesLabelPosition::UpperRight)?;
        root.present().map_err(de)?;
    }
    Ok(buf)
}

/// `[min, max]` of `v` widened by `pad` of its width (at least 0.5 wide).
pub(crate) fn span(v: &[f64], pad: f64) -> (f64, f64) {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let w = (hi - lo).max(0.5);
    let mid = 0.5 * (lo + hi);
    (
        mid - 0.5 * w * (1.0 + 2.0 * pad),
        mid + 0.5 * w * (1.0 + 2.0 * pad),
    )
}

/// The title of a knob's chart.
pub fn title(sweep: &SweepResult, study: &str) -> String {
    let from = match sweep.from {
        crate::spec::SweepBase::Baseline => "",
        crate::spec::SweepBase::Reference => " (others at the reference)",
    };
    format!(
        "{study}: cost against error, knob {}{from}",
        sweep.knob.name()
    )
}
