//! The chart of a rigidity sweep (SVG by plotters, in the frame of the study charts): the
//! smallest generalised eigenvalue of the particle stiffness `K_uu` and the weakest
//! macroscopic modulus against the knob, both on log axes; the floppy tolerance dashed;
//! the settings where the analysis stops with `FloppyModes` as red crosses on the top edge,
//! labelled with the number of floppy modes; the rigidity boundary as a vertical line.
//!
//! x axis: `log10(K_T/K_N)` for `stiffness.kt_ratio` (the setting `K_T = 0` one decade left of
//! the smallest positive one, labelled `0`); the fraction removed for
//! `stiffness.removed_fraction` (each point labelled with its `z*`), with the frictional
//! isostatic `z* = 3` (interpolated between the points) drawn grey.

use anyhow::Result;
use dem_analysis::rigidity::{RigidityKnob, RigidityPoint};
use plotters::prelude::*;

use crate::chart::{Chart, de, frame, house_style, legend, pow10_label, span};
use crate::rigidity::{boundary, chart_x, z_crossing};

const BLUE: RGBColor = RGBColor(31, 119, 180);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const GREEN: RGBColor = RGBColor(44, 160, 44);
const RED: RGBColor = RGBColor(214, 39, 40);
const DARK_RED: RGBColor = RGBColor(140, 20, 20);
const GREY: RGBColor = RGBColor(120, 120, 120);

/// A dashed straight line from `a` to `b` (20 dashes).
fn dashed(c: &mut Chart<'_, '_>, a: (f64, f64), b: (f64, f64), col: RGBColor) -> Result<()> {
    let n = 40;
    let at = |k: usize| {
        let t = k as f64 / n as f64;
        (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)
    };
    c.draw_series(
        (0..n)
            .filter(|k| k % 2 == 0)
            .map(|k| PathElement::new(vec![at(k), at(k + 1)], col.stroke_width(2))),
    )
    .map_err(de)?;
    Ok(())
}

/// One data series: `(x, log10 y)` for the points that have a positive value.
fn series(
    points: &[RigidityPoint],
    xs: &[f64],
    f: impl Fn(&RigidityPoint) -> Option<f64>,
) -> Vec<(f64, f64)> {
    points
        .iter()
        .zip(xs)
        .filter_map(|(p, &x)| Some((x, f(p).filter(|&v| v > 0.0)?.log10())))
        .collect()
}

/// The chart of a sweep, as an SVG document. `floppy_tolerance` is the eigenvalue below which
/// a mode counts as floppy; moduli are charted over `kn` (dimensionless).
pub fn rigidity_svg(
    points: &[RigidityPoint],
    knob: RigidityKnob,
    kn: f64,
    floppy_tolerance: f64,
    title: &str,
) -> Result<String> {
    let xs = chart_x(points, knob);
    let lambda = series(points, &xs, |p| p.smallest_eigenvalue);
    let rigid = series(points, &xs, |p| {
        p.smallest_rigid_eigenvalue
            .filter(|_| p.floppy_modes.is_some_and(|f| f > 0))
    });
    let modulus = series(points, &xs, |p| p.moduli.map(|m| m.weakest / kn));
    let tol = floppy_tolerance.log10();
    let ys: Vec<f64> = lambda
        .iter()
        .chain(&rigid)
        .chain(&modulus)
        .map(|p| p.1)
        .chain([tol])
        .collect();
    let (x0, x1) = match knob {
        RigidityKnob::KtRatio => span(&xs, 0.08),
        RigidityKnob::RemovedFraction => {
            // linear: a little room on the left, room for the failure labels on the right
            let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let w = if hi > lo { hi - lo } else { 0.1 };
            (lo - 0.05 * w, hi + 0.2 * w)
        }
    };
    let (y0, y1) = span(&ys, 0.08);
    let failed: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].stopped.is_some())
        .collect();
    let top = y1 + 0.25 * (y1 - y0);
    let y1 = if failed.is_empty() {
        y1
    } else {
        top + 0.05 * (top - y0)
    };
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (760, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(de)?;
        let mut c = frame(&root, title, (x0, x1), (y0, y1))?;
        let zero_x = match knob {
            RigidityKnob::KtRatio => points.iter().zip(&xs).find(|(p, _)| p.value == 0.0),
            RigidityKnob::RemovedFraction => None,
        }
        .map(|(_, &x)| x);
        let x_label = |v: &f64| match zero_x {
            Some(z) if (v - z).abs() < 1e-9 => "0".to_string(),
            Some(z) if *v < z => String::new(),
            _ => pow10_label(v),
        };
        let mut mesh = c.configure_mesh();
        match knob {
            RigidityKnob::KtRatio => {
                mesh.x_desc("K_T / K_N (log; the left point is K_T = 0)")
                    .x_label_formatter(&x_label)
                    .x_labels((x1 - x0).ceil() as usize + 2);
            }
            RigidityKnob::RemovedFraction => {
                mesh.x_desc(
                    "fraction of the force-carrying contacts removed, weakest first (points: z*)",
                );
            }
        }
        house_style(
            mesh.y_desc("smallest eigenvalue of K_uu z = l D z; modulus / K_N (log)")
                .y_label_formatter(&pow10_label)
                .y_labels((y1 - y0).ceil() as usize + 2),
        )
        .draw()
        .map_err(de)?;
        dashed(&mut c, (x0, tol), (x1, tol), GREEN)?;
        c.draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
            .map_err(de)?
            .label(format!("floppy tolerance {floppy_tolerance:e}"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], GREEN));
        if knob == RigidityKnob::RemovedFraction
            && let Some(x3) = z_crossing(points, &xs, 3.0)
        {
            dashed(&mut c, (x3, y0), (x3, top), GREY)?;
            c.draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
                .map_err(de)?
                .label("z* = 3 (frictional isostatic), interpolated")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], GREY));
        }
        if let Some((bx, text)) = boundary(points, &xs, knob, floppy_tolerance) {
            c.draw_series(std::iter::once(PathElement::new(
                vec![(bx, y0), (bx, top)],
                DARK_RED.stroke_width(2),
            )))
            .map_err(de)?
            .label(text)
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], DARK_RED));
        }
        for (data, name, col) in [
            (&lambda, "smallest eigenvalue", BLUE),
            (&rigid, "softest non-floppy mode", RGBColor(120, 170, 220)),
            (&modulus, "weakest modulus of C / K_N", ORANGE),
        ] {
            if data.is_empty() {
                continue;
            }
            c.draw_series(LineSeries::new(data.iter().copied(), col.stroke_width(2)))
                .map_err(de)?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col));
            c.draw_series(data.iter().map(|&p| Circle::new(p, 4, col.filled())))
                .map_err(de)?;
        }
        if knob == RigidityKnob::RemovedFraction {
            for (p, &x) in points.iter().zip(&xs) {
                let Some(l) = p.smallest_eigenvalue.filter(|&v| v > 0.0) else {
                    continue;
                };
                c.draw_series(std::iter::once(Text::new(
                    format!("{:.2}", p.z_star),
                    (x, l.log10()),
                    ("sans-serif", 10).into_font().color(&BLACK),
                )))
                .map_err(de)?;
            }
        }
        // failures along the top edge, stacked in three rows so labels do not overlap
        let step = 0.06 * (top - y0);
        for (k, &i) in failed.iter().enumerate() {
            let p = &points[i];
            let at = (xs[i], top - step * (k % 3) as f64);
            c.draw_series(std::iter::once(Cross::new(at, 6, RED.stroke_width(2))))
                .map_err(de)?;
            let mut why = match p.floppy_modes {
                Some(f) if f > 0 => format!("{f} floppy"),
                _ => "failed".to_string(),
            };
            if p.condense_error.is_some() {
                why.push_str(", no C");
            }
            c.draw_series(std::iter::once(Text::new(
                why,
                (at.0 + 0.012 * (x1 - x0), at.1),
                ("sans-serif", 11).into_font().color(&RED),
            )))
            .map_err(de)?;
        }
        if !failed.is_empty() {
            c.draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
                .map_err(de)?
                .label("stopped: FloppyModes (no C: condensed C singular)")
                .legend(|(x, y)| Cross::new((x + 8, y), 5, RED.stroke_width(2)));
        }
        let corner = match knob {
            RigidityKnob::KtRatio => SeriesLabelPosition::LowerRight,
            RigidityKnob::RemovedFraction => SeriesLabelPosition::LowerLeft,
        };
        legend(&mut c, corner)?;
        root.present().map_err(de)?;
    }
    Ok(buf)
}
