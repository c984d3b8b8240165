//! The figures of a campaign analysis, like the paper's (DESIGN §4): drawn as SVG with
//! plotters, rasterised to PNG with resvg and an embedded font (DejaVu Sans, subset), so the
//! PNGs need no system font and look like the SVGs.
//!
//! - `loading_curve`: q/p and eps_v against eps22, investigation points marked (Figs 1-2);
//! - `rose_p{i}`: the stress increments of the probes in the (dsigma11/P, dsigma22/P) plane
//!   (Fig 3);
//! - `elastic_p{i}`: the elastic responses `deps_E = S dsigma` in the (eps11, eps22) plane
//!   (Fig 4);
//! - `increments_p{i}`: `deps_E` and `deps_P` end points with the flow direction pi (Figs 5-6);
//! - `plastic_p{i}`: `|deps_P|` against `dsigma . xi` (loading probes), fitted line, linear
//!   range framed (Figs 7-9); `plastic_all`: every point on one plot (Fig 7);
//! - `network_p{i}`: force chains (contacts as bands of width proportional to F_N from the
//!   centre of i along the branch, sliding contacts red, rattlers shaded) and the cell.

use std::sync::{Arc, OnceLock};

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use resvg::usvg;

use crate::run::{PointAnalysis, RunAnalysis, SetAnalysis};

/// DejaVu Sans, subset (assets/LICENSE-DejaVu.txt).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans-subset.ttf");

/// One figure: file stem, caption for the report, and the SVG text (or why it failed).
pub struct Figure {
    /// File stem, e.g. `rose_p0`.
    pub name: String,
    /// What it shows (for the report).
    pub caption: String,
    /// The SVG document.
    pub svg: Result<String>,
}

fn de<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing: {e:?}")
}

const PALETTE: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 128),
    RGBColor(128, 0, 0),
];

fn color(k: usize) -> RGBColor {
    PALETTE[k % PALETTE.len()]
}

fn superscript(n: i32) -> String {
    let digits = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut s = String::new();
    if n < 0 {
        s.push('⁻');
    }
    for c in n.unsigned_abs().to_string().chars() {
        s.push(digits[c.to_digit(10).unwrap() as usize]);
    }
    s
}

/// A power of ten for axis labels: values are multiplied by `factor` and the label says
/// `×10^e`.
fn scale_for(max_abs: f64) -> (f64, String) {
    if !(max_abs.is_finite() && max_abs > 0.0) {
        return (1.0, String::new());
    }
    let e = max_abs.log10().floor() as i32;
    if (-1..=1).contains(&e) {
        (1.0, String::new())
    } else {
        (10f64.powi(-e), format!(" ×10{}", superscript(e)))
    }
}

fn trim(s: String) -> String {
    if s.contains('.') && !s.contains('e') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn tick(v: &f64) -> String {
    let a = v.abs();
    if a < 1e-12 {
        "0".into()
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        trim(format!("{v:.1}"))
    } else if a >= 1.0 {
        trim(format!("{v:.2}"))
    } else if a >= 0.01 {
        trim(format!("{v:.3}"))
    } else {
        format!("{v:.1e}")
    }
}

fn point_label(p: &PointAnalysis) -> String {
    match p.summary.stress_ratio {
        Some(r) => format!("p{} (σ22/σ11 = {:.3})", p.summary.index, r),
        None => format!(
            "p{} (target σ22/σ11 = {})",
            p.summary.index, p.summary.target_stress_ratio
        ),
    }
}

fn specimen(a: &RunAnalysis) -> String {
    let s = &a.summary;
    match s.kappa {
        Some(k) => format!("{} ({}, κ = {:.0e})", s.name, s.family, k),
        None => format!("{} ({})", s.name, s.family),
    }
}

/// Pads `[lo, hi]` by 6 % (and a unit range if degenerate).
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let d = hi - lo;
    if d <= 0.0 {
        let m = lo.abs().max(1e-30);
        return (lo - m, hi + m);
    }
    (lo - 0.06 * d, hi + 0.06 * d)
}

const W: u32 = 760;
const H: u32 = 720;

/// Chart ranges with equal scales on both axes around the data `[x0,x1] x [y0,y1]`, for a
/// plotting area of `pw x ph` pixels.
fn equal_axes(x: (f64, f64), y: (f64, f64), pw: f64, ph: f64) -> ((f64, f64), (f64, f64)) {
    let (x0, x1) = padded(x.0, x.1);
    let (y0, y1) = padded(y.0, y.1);
    let sx = (x1 - x0) / pw;
    let sy = (y1 - y0) / ph;
    let s = sx.max(sy);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    (
        (cx - 0.5 * s * pw, cx + 0.5 * s * pw),
        (cy - 0.5 * s * ph, cy + 0.5 * s * ph),
    )
}

struct Frame {
    caption: String,
    x_desc: String,
    y_desc: String,
}

const X_AREA: u32 = 50;
const Y_AREA: u32 = 80;
const MARGIN: u32 = 15;
const CAPTION: u32 = 18;

/// Pixel size of the plotting area of a chart built by [`chart`] on a `w x h` area.
fn plot_pixels(w: u32, h: u32, caption: &str) -> (f64, f64) {
    let mut buf = String::new();
    let root = SVGBackend::with_string(&mut buf, (w, h)).into_drawing_area();
    let c = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", CAPTION))
        .margin(MARGIN)
        .x_label_area_size(X_AREA)
        .y_label_area_size(Y_AREA)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)
        .expect("a chart on a string backend");
    let (pw, ph) = c.plotting_area().dim_in_pixel();
    (pw.max(1) as f64, ph.max(1) as f64)
}

type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn chart<'a, 'b>(
    root: &'a DrawingArea<SVGBackend<'b>, Shift>,
    f: &Frame,
    x: (f64, f64),
    y: (f64, f64),
) -> Result<Chart<'a, 'b>> {
    let mut c = ChartBuilder::on(root)
        .caption(&f.caption, ("sans-serif", CAPTION))
        .margin(MARGIN)
        .x_label_area_size(X_AREA)
        .y_label_area_size(Y_AREA)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(de)?;
    c.configure_mesh()
        .x_desc(f.x_desc.as_str())
        .y_desc(f.y_desc.as_str())
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 15))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(210, 210, 210))
        .draw()
        .map_err(de)?;
    Ok(c)
}

fn axes_through_origin(c: &mut Chart, x: (f64, f64), y: (f64, f64)) -> Result<()> {
    let style = BLACK.mix(0.5).stroke_width(1);
    c.draw_series(std::iter::once(PathElement::new(
        vec![(x.0, 0.0), (x.1, 0.0)],
        style,
    )))
    .map_err(de)?;
    c.draw_series(std::iter::once(PathElement::new(
        vec![(0.0, y.0), (0.0, y.1)],
        style,
    )))
    .map_err(de)?;
    Ok(())
}

fn dashed(c: &mut Chart, a: (f64, f64), b: (f64, f64), style: ShapeStyle, n: usize) -> Result<()> {
    let segs = (0..n).filter(|k| k % 2 == 0).map(|k| {
        let t0 = k as f64 / n as f64;
        let t1 = (k + 1) as f64 / n as f64;
        PathElement::new(
            vec![
                (a.0 + t0 * (b.0 - a.0), a.1 + t0 * (b.1 - a.1)),
                (a.0 + t1 * (b.0 - a.0), a.1 + t1 * (b.1 - a.1)),
            ],
            style,
        )
    });
    c.draw_series(segs).map_err(de)?;
    Ok(())
}

fn legend<'a, 'b: 'a>(c: &mut Chart<'a, 'b>) -> Result<()> {
    c.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 12))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(de)?;
    Ok(())
}

fn svg_doc(
    w: u32,
    h: u32,
    draw: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
) -> Result<String> {
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(de)?;
        draw(&root)?;
        root.present().map_err(de)?;
    }
    Ok(buf)
}

/// Levels of a probe set, sorted, with their index for colours.
fn levels_of(s: &SetAnalysis) -> Vec<u32> {
    let mut l: Vec<u32> = s
        .probes
        .iter()
        .map(|p| p.level)
        .filter(|&l| l > 0)
        .collect();
    l.sort_unstable();
    l.dedup();
    l
}

fn set_tag(s: &SetAnalysis) -> &'static str {
    if s.set == "large" { " (large set)" } else { "" }
}

fn set_suffix(s: &SetAnalysis) -> &'static str {
    if s.set == "large" { "_large" } else { "" }
}

fn loading_curve(a: &RunAnalysis) -> Option<Figure> {
    let lc = a.input.loading_curve.as_ref()?;
    if lc.step.is_empty() {
        return None;
    }
    let caption = format!("Loading curve of {}", specimen(a));
    let svg = svg_doc(W, 2 * H - 200, |root| {
        let panels = root.split_evenly((2, 1));
        let x: Vec<f64> = lc.eps22.iter().map(|e| 100.0 * e).collect();
        let xr = padded(
            x.iter().copied().fold(f64::INFINITY, f64::min),
            x.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
        // investigation points: the row of the fork step, else the nearest step
        let marks: Vec<(usize, String)> = a
            .points
            .iter()
            .filter_map(|p| {
                let pi = a.input.points.iter().find(|q| q.index == p.summary.index)?;
                let step = pi.fork_step?;
                let k = (0..lc.step.len()).min_by_key(|&k| lc.step[k].abs_diff(step))?;
                Some((k, format!("p{}", p.summary.index)))
            })
            .collect();
        for (panel, (ys, name, desc)) in panels.iter().zip([
            (
                lc.q_over_p.clone(),
                "q/p",
                "q/p = (σ22 − σ11)/(σ22 + σ11)".to_string(),
            ),
            (
                lc.eps_v.iter().map(|e| 100.0 * e).collect::<Vec<f64>>(),
                "εv",
                "εv = ε11 + ε22 (%, contraction +)".to_string(),
            ),
        ]) {
            let yr = padded(
                ys.iter().copied().fold(f64::INFINITY, f64::min),
                ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            );
            let f = Frame {
                caption: format!(
                    "{name} vs axial strain, {} (cf. paper Figs 1-2)",
                    specimen(a)
                ),
                x_desc: "ε22 (axial strain, %, compression +)".into(),
                y_desc: desc,
            };
            let mut c = chart(panel, &f, xr, yr)?;
            c.draw_series(LineSeries::new(
                x.iter().copied().zip(ys.iter().copied()),
                color(0).stroke_width(2),
            ))
            .map_err(de)?
            .label(format!("{name} (biaxial test, σ11 = P)"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color(0).stroke_width(2)));
            for (m, (k, label)) in marks.iter().enumerate() {
                let pt = (x[*k], ys[*k]);
                c.draw_series(std::iter::once(Circle::new(pt, 5, color(3).filled())))
                    .map_err(de)?;
                // labels offset in pixels, stacked so that close points stay readable
                c.draw_series(std::iter::once(
                    EmptyElement::at(pt)
                        + Text::new(
                            format!(
                                "{label}: ε22 = {:.3} %, q/p = {:.3}",
                                x[*k], lc.q_over_p[*k]
                            ),
                            (10, 6 + 16 * m as i32),
                            ("sans-serif", 13).into_font().color(&color(3)),
                        ),
                ))
                .map_err(de)?;
            }
            legend(&mut c)?;
        }
        Ok(())
    });
    Some(Figure {
        name: "loading_curve".into(),
        caption: format!(
            "{caption}: normalised deviator q/p and volumetric strain against the axial strain, investigation points marked (paper Figs 1-2)."
        ),
        svg,
    })
}

fn rose(a: &RunAnalysis, p: &PointAnalysis, s: &SetAnalysis) -> Figure {
    let pr = a.summary.pressure;
    let levels = levels_of(s);
    let all: Vec<(f64, f64)> = s
        .probes
        .iter()
        .map(|q| (q.dsigma[0] / pr, q.dsigma[1] / pr))
        .collect();
    let caption = format!(
        "Stress-increment rose, {}, {}{}",
        specimen(a),
        point_label(p),
        set_tag(s)
    );
    let svg = svg_doc(W, H, |root| {
        let m = all
            .iter()
            .map(|v| v.0.abs().max(v.1.abs()))
            .fold(0.0, f64::max)
            .max(1e-30);
        let (pw, ph) = plot_pixels(W, H, &caption);
        let (xr, yr) = equal_axes((-1.1 * m, 1.1 * m), (-1.1 * m, 1.1 * m), pw, ph);
        let f = Frame {
            caption: caption.clone(),
            x_desc: "δσ11 / P".into(),
            y_desc: "δσ22 / P".into(),
        };
        let mut c = chart(root, &f, xr, yr)?;
        axes_through_origin(&mut c, xr, yr)?;
        // a ray per direction to its largest probe, lettered A, B, ... like the paper
        let mut dirs: Vec<u32> = s
            .probes
            .iter()
            .filter(|q| q.level > 0)
            .map(|q| q.direction)
            .collect();
        dirs.sort_unstable();
        dirs.dedup();
        for d in dirs {
            let Some(q) = s
                .probes
                .iter()
                .filter(|q| q.direction == d && q.level > 0)
                .max_by(|u, v| u.level.cmp(&v.level))
            else {
                continue;
            };
            let end = (q.dsigma[0] / pr, q.dsigma[1] / pr);
            c.draw_series(std::iter::once(PathElement::new(
                vec![(0.0, 0.0), end],
                BLACK.mix(0.3).stroke_width(1),
            )))
            .map_err(de)?;
            let letter = char::from_u32('A' as u32 + d % 26).unwrap_or('?');
            c.draw_series(std::iter::once(Text::new(
                format!("{letter}"),
                (end.0 * 1.06, end.1 * 1.06),
                ("sans-serif", 13),
            )))
            .map_err(de)?;
        }
        for (k, &l) in levels.iter().enumerate() {
            let pts: Vec<(f64, f64)> = s
                .probes
                .iter()
                .filter(|q| q.level == l)
                .map(|q| (q.dsigma[0] / pr, q.dsigma[1] / pr))
                .collect();
            let amp = pts.iter().map(|v| v.0.hypot(v.1)).fold(0.0, f64::max);
            c.draw_series(pts.iter().map(|&v| Circle::new(v, 4, color(k).filled())))
                .map_err(de)?
                .label(format!("level {l}: |δσ|/P = {amp:.2e}"))
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, color(k).filled()));
        }
        let ctrl = s.probes.iter().filter(|q| q.level == 0).count();
        if ctrl > 0 {
            c.draw_series(std::iter::once(Cross::new(
                (0.0, 0.0),
                6,
                BLACK.stroke_width(2),
            )))
            .map_err(de)?
            .label(format!("control probe(s), δσ = 0 ({ctrl})"))
            .legend(|(x, y)| Cross::new((x + 10, y), 6, BLACK.stroke_width(2)));
        }
        legend(&mut c)?;
        Ok(())
    });
    Figure {
        name: format!("rose_p{}{}", p.summary.index, set_suffix(s)),
        caption: format!(
            "{caption}: the imposed stress increments of the probes, directions lettered from δσ11 > 0 counter-clockwise (paper Fig 3)."
        ),
        svg,
    }
}

/// Strain pairs (11, 22) scaled for display, and the scale label.
fn scaled(v: &[(f64, f64)]) -> (f64, String) {
    scale_for(
        v.iter()
            .map(|p| p.0.abs().max(p.1.abs()))
            .fold(0.0, f64::max),
    )
}

fn elastic_fig(a: &RunAnalysis, p: &PointAnalysis, s: &SetAnalysis) -> Option<Figure> {
    let pl = s.plastic.as_ref().ok()?;
    let levels = levels_of(s);
    let caption = format!(
        "Elastic response, {}, {}{}",
        specimen(a),
        point_label(p),
        set_tag(s)
    );
    let all: Vec<(f64, f64)> = pl
        .probes
        .iter()
        .map(|r| (r.deps_e[0], r.deps_e[1]))
        .collect();
    let (f, unit) = scaled(&all);
    let svg = svg_doc(W, H, |root| {
        let m = all
            .iter()
            .map(|v| v.0.abs().max(v.1.abs()))
            .fold(0.0, f64::max)
            .max(1e-30)
            * f;
        let (pw, ph) = plot_pixels(W, H, &caption);
        let (xr, yr) = equal_axes((-m, m), (-m, m), pw, ph);
        let fr = Frame {
            caption: caption.clone(),
            x_desc: format!("δε11 elastic{unit}"),
            y_desc: format!("δε22 elastic{unit}"),
        };
        let mut c = chart(root, &fr, xr, yr)?;
        axes_through_origin(&mut c, xr, yr)?;
        for (k, &l) in levels.iter().enumerate() {
            let mut pts: Vec<(u32, (f64, f64))> = pl
                .probes
                .iter()
                .filter(|r| r.level == l)
                .map(|r| (r.direction, (r.deps_e[0] * f, r.deps_e[1] * f)))
                .collect();
            pts.sort_by_key(|x| x.0);
            let mut ring: Vec<(f64, f64)> = pts.iter().map(|x| x.1).collect();
            if let Some(&first) = ring.first() {
                ring.push(first);
            }
            c.draw_series(std::iter::once(PathElement::new(
                ring,
                color(k).mix(0.6).stroke_width(1),
            )))
            .map_err(de)?;
            c.draw_series(pts.iter().map(|x| Circle::new(x.1, 3, color(k).filled())))
                .map_err(de)?
                .label(format!("level {l}"))
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, color(k).filled()));
        }
        legend(&mut c)?;
        Ok(())
    });
    Some(Figure {
        name: format!("elastic_p{}{}", p.summary.index, set_suffix(s)),
        caption: format!(
            "{caption}: δε^E = S δσ of every probe, S the compliance of the contact network, one ring per amplitude level (paper Fig 4)."
        ),
        svg,
    })
}

fn increments_fig(a: &RunAnalysis, p: &PointAnalysis, s: &SetAnalysis) -> Option<Figure> {
    let pl = s.plastic.as_ref().ok()?;
    let caption = format!(
        "Elastic vs plastic increments, {}, {}{}",
        specimen(a),
        point_label(p),
        set_tag(s)
    );
    let mut all: Vec<(f64, f64)> = pl
        .probes
        .iter()
        .map(|r| (r.deps_e[0], r.deps_e[1]))
        .collect();
    all.extend(pl.probes.iter().map(|r| (r.deps_p[0], r.deps_p[1])));
    let (f, unit) = scaled(&all);
    let svg = svg_doc(W, H, |root| {
        let m = all
            .iter()
            .map(|v| v.0.abs().max(v.1.abs()))
            .fold(0.0, f64::max)
            .max(1e-30)
            * f;
        let (pw, ph) = plot_pixels(W, H, &caption);
        let (xr, yr) = equal_axes((-m, m), (-m, m), pw, ph);
        let fr = Frame {
            caption: caption.clone(),
            x_desc: format!("δε11{unit}"),
            y_desc: format!("δε22{unit}"),
        };
        let mut c = chart(root, &fr, xr, yr)?;
        axes_through_origin(&mut c, xr, yr)?;
        let pi = pl.flow.pi;
        let r = 1.5 * m;
        dashed(
            &mut c,
            (-r * pi[0], -r * pi[1]),
            (r * pi[0], r * pi[1]),
            color(2).stroke_width(2),
            40,
        )?;
        c.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (0.85 * m * pi[0], 0.85 * m * pi[1])],
            color(2).stroke_width(3),
        )))
        .map_err(de)?
        .label(format!(
            "flow direction π: {:.1}° (spread {:.1}°)",
            pl.flow.angle_deg, pl.flow.spread_deg
        ))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color(2).stroke_width(3)));
        // isochoric direction (135 deg) for reference
        let iso = std::f64::consts::FRAC_1_SQRT_2;
        dashed(
            &mut c,
            (0.0, 0.0),
            (-r * iso, r * iso),
            BLACK.mix(0.35).stroke_width(1),
            30,
        )?;
        c.draw_series(
            pl.probes
                .iter()
                .filter(|r| r.level > 0)
                .map(|r| Circle::new((r.deps_e[0] * f, r.deps_e[1] * f), 3, color(0).filled())),
        )
        .map_err(de)?
        .label("δε^E (elastic)")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, color(0).filled()));
        c.draw_series(pl.probes.iter().filter(|r| r.level > 0).map(|r| {
            let style = if r.plastic {
                color(3).filled()
            } else {
                color(3).stroke_width(1)
            };
            Circle::new((r.deps_p[0] * f, r.deps_p[1] * f), 3, style)
        }))
        .map_err(de)?
        .label("δε^P (plastic; open: below noise threshold)")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, color(3).filled()));
        legend(&mut c)?;
        Ok(())
    });
    Some(Figure {
        name: format!("increments_p{}{}", p.summary.index, set_suffix(s)),
        caption: format!(
            "{caption}: end points of δε^E and δε^P = δε − δε^E of every probe in the (ε11, ε22) plane, the fitted flow direction π (green) and the isochoric direction 135° (grey dashed) (paper Figs 5-6)."
        ),
        svg,
    })
}

/// Loading probes of a set as (dsigma.xi / P, |deps_P|, level).
fn loading_points(pl: &crate::plastic::PlasticAnalysis, pr: f64) -> Vec<(f64, f64, u32)> {
    let xi = pl.yield_fit.xi;
    pl.probes
        .iter()
        .filter(|r| r.level > 0)
        .map(|r| {
            (
                (r.dsigma[0] * xi[0] + r.dsigma[1] * xi[1]) / pr,
                r.norm_p,
                r.level,
            )
        })
        .filter(|v| v.0 >= 0.0)
        .collect()
}

fn plastic_fig(a: &RunAnalysis, p: &PointAnalysis, s: &SetAnalysis) -> Option<Figure> {
    let pl = s.plastic.as_ref().ok()?;
    let pr = a.summary.pressure;
    let levels = levels_of(s);
    let yf = &pl.yield_fit;
    let caption = format!(
        "Plastic strain vs active stress, {}, {}{}",
        specimen(a),
        point_label(p),
        set_tag(s)
    );
    let pts = loading_points(pl, pr);
    let ymax = pts.iter().map(|v| v.1).fold(pl.noise_floor, f64::max);
    let (f, unit) = scale_for(ymax);
    let svg = svg_doc(W, H, |root| {
        let xmax = pts.iter().map(|v| v.0).fold(0.0, f64::max).max(1e-30);
        let xr = (0.0, 1.05 * xmax);
        let yr = (0.0, 1.08 * ymax * f);
        let fr = Frame {
            caption: caption.clone(),
            x_desc: format!("δσ · ξ / P   (ξ at {:.1}°)", yf.angle_deg),
            y_desc: format!("‖δε^P‖{unit}"),
        };
        let mut c = chart(root, &fr, xr, yr)?;
        // linear range: frame up to the largest active stress of its last level
        let x_lin = pts
            .iter()
            .filter(|v| v.2 <= pl.linear_range.last_level)
            .map(|v| v.0)
            .fold(0.0, f64::max);
        let line = |x: f64| yf.predict(x * pr) * f;
        let y_lin = pts
            .iter()
            .filter(|v| v.2 <= pl.linear_range.last_level)
            .map(|v| v.1 * f)
            .fold(line(x_lin), f64::max);
        c.draw_series(std::iter::once(Rectangle::new(
            [(0.0, 0.0), (1.03 * x_lin, 1.05 * y_lin)],
            BLACK.mix(0.6).stroke_width(1),
        )))
        .map_err(de)?
        .label(format!(
            "linear range: levels {}..{} (RMS residual ≤ {} of the mean)",
            pl.linear_range.first_level, pl.linear_range.last_level, pl.linear_range.tolerance
        ))
        .legend(|(x, y)| {
            Rectangle::new(
                [(x, y - 5), (x + 20, y + 5)],
                BLACK.mix(0.6).stroke_width(1),
            )
        });
        dashed(
            &mut c,
            (0.0, pl.noise_floor * f),
            (xr.1, pl.noise_floor * f),
            BLACK.mix(0.4).stroke_width(1),
            60,
        )?;
        c.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, pl.noise_floor * f), (0.0, pl.noise_floor * f)],
            BLACK.mix(0.4).stroke_width(1),
        )))
        .map_err(de)?
        .label(format!(
            "noise floor {:.2e} (noise of level {}, the first above noise)",
            pl.noise_floor, pl.noise_floor_level
        ))
        .legend(|(x, y)| {
            PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.4).stroke_width(1))
        });
        c.draw_series(LineSeries::new(
            (0..=50).map(|k| {
                let x = xr.1 * k as f64 / 50.0;
                (x, line(x))
            }),
            color(3).stroke_width(2),
        ))
        .map_err(de)?
        .label(format!(
            "fit: E_P/P = {:.3e}, offset {:.2e}, R² = {:.4}",
            yf.e_p_over_p, yf.offset, yf.r2
        ))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color(3).stroke_width(2)));
        for (k, &l) in levels.iter().enumerate() {
            c.draw_series(
                pts.iter()
                    .filter(|v| v.2 == l)
                    .map(|v| Circle::new((v.0, v.1 * f), 4, color(k).filled())),
            )
            .map_err(de)?
            .label(format!("level {l}"))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, color(k).filled()));
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font(("sans-serif", 12))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(de)?;
        Ok(())
    });
    Some(Figure {
        name: format!("plastic_p{}{}", p.summary.index, set_suffix(s)),
        caption: format!(
            "{caption}: ‖δε^P‖ against the active part δσ·ξ of the loading probes (δσ·ξ ≥ 0), all amplitudes, with the fitted flow rule ‖δε^P‖ = max(0, δσ·ξ/E_P + offset) and the linear range framed (paper Figs 7-9)."
        ),
        svg,
    })
}

fn plastic_all(a: &RunAnalysis) -> Option<Figure> {
    let pr = a.summary.pressure;
    let series: Vec<(&PointAnalysis, &crate::plastic::PlasticAnalysis)> = a
        .points
        .iter()
        .filter_map(|p| {
            let s = p.sets.iter().find(|s| s.set == "small")?;
            Some((p, s.plastic.as_ref().ok()?))
        })
        .collect();
    if series.len() < 2 {
        return None;
    }
    let caption = format!(
        "Plastic strain vs active stress, all points, {}",
        specimen(a)
    );
    let pts: Vec<Vec<(f64, f64, u32)>> = series
        .iter()
        .map(|(_, pl)| loading_points(pl, pr))
        .collect();
    let ymax = pts
        .iter()
        .flatten()
        .map(|v| v.1)
        .fold(0.0, f64::max)
        .max(1e-30);
    let xmax = pts
        .iter()
        .flatten()
        .map(|v| v.0)
        .fold(0.0, f64::max)
        .max(1e-30);
    let (f, unit) = scale_for(ymax);
    let svg = svg_doc(W, H, |root| {
        let xr = (0.0, 1.05 * xmax);
        let yr = (0.0, 1.08 * ymax * f);
        let fr = Frame {
            caption: caption.clone(),
            x_desc: "δσ · ξ / P   (ξ fitted per point)".into(),
            y_desc: format!("‖δε^P‖{unit}"),
        };
        let mut c = chart(root, &fr, xr, yr)?;
        for (k, ((p, pl), pts)) in series.iter().zip(&pts).enumerate() {
            let yf = &pl.yield_fit;
            let x_lin = pts
                .iter()
                .filter(|v| v.2 <= pl.linear_range.last_level)
                .map(|v| v.0)
                .fold(0.0, f64::max);
            c.draw_series(LineSeries::new(
                (0..=20).map(|j| {
                    let x = x_lin * j as f64 / 20.0;
                    (x, yf.predict(x * pr) * f)
                }),
                color(k).stroke_width(2),
            ))
            .map_err(de)?;
            c.draw_series(
                pts.iter()
                    .map(|v| Circle::new((v.0, v.1 * f), 3, color(k).filled())),
            )
            .map_err(de)?
            .label(format!(
                "{}: ξ {:.1}°, π {:.1}°, E_P/P {:.3e}",
                point_label(p),
                yf.angle_deg,
                pl.flow.angle_deg,
                yf.e_p_over_p
            ))
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, color(k).filled()));
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font(("sans-serif", 12))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(de)?;
        Ok(())
    });
    Some(Figure {
        name: "plastic_all".into(),
        caption: format!(
            "{caption}: ‖δε^P‖ against δσ·ξ for every investigation point, each with its own ξ, fitted lines drawn over the linear range (paper Fig 7)."
        ),
        svg,
    })
}

fn network_fig(a: &RunAnalysis, p: &PointAnalysis) -> Option<Figure> {
    let net = p.network.as_ref()?;
    let st = p.stiffness.as_ref();
    let caption = format!("Force chains, {}, {}", specimen(a), point_label(p));
    let [h11, h12, h21, h22] = net.cell_matrix;
    let corners = [(0.0, 0.0), (h11, h21), (h11 + h12, h21 + h22), (h12, h22)];
    let fmax = net
        .contacts
        .iter()
        .map(|c| c.normal_force)
        .fold(0.0, f64::max);
    let mut rattler = vec![false; net.particles.len()];
    if let Some(st) = st {
        for &r in &st.rattlers {
            rattler[r as usize] = true;
        }
    }
    let svg = svg_doc(W, H, |root| {
        let xs = corners.iter().map(|c| c.0);
        let ys = corners.iter().map(|c| c.1);
        let x = (
            xs.clone().fold(f64::INFINITY, f64::min) - 1.0,
            xs.fold(f64::NEG_INFINITY, f64::max) + 1.0,
        );
        let y = (
            ys.clone().fold(f64::INFINITY, f64::min) - 1.0,
            ys.fold(f64::NEG_INFINITY, f64::max) + 1.0,
        );
        let (pw, ph) = plot_pixels(W, H, &caption);
        let (xr, yr) = equal_axes(x, y, pw, ph);
        let fr = Frame {
            caption: caption.clone(),
            x_desc: "x (mean diameters d)".into(),
            y_desc: "y (d)".into(),
        };
        let mut c = chart(root, &fr, xr, yr)?;
        let disk = |px: f64, py: f64, r: f64| -> Vec<(f64, f64)> {
            (0..20)
                .map(|k| {
                    let t = k as f64 * std::f64::consts::TAU / 20.0;
                    (px + r * t.cos(), py + r * t.sin())
                })
                .collect()
        };
        c.draw_series(net.particles.iter().enumerate().map(|(k, q)| {
            let fill = if rattler[k] {
                RGBColor(250, 200, 150)
            } else {
                RGBColor(225, 225, 232)
            };
            Polygon::new(disk(q.x, q.y, q.radius), fill.filled())
        }))
        .map_err(de)?;
        c.draw_series(std::iter::once(Polygon::new(
            vec![(0.0, 0.0), (0.0, 0.0)],
            RGBColor(250, 200, 150).filled(),
        )))
        .map_err(de)?
        .label(format!(
            "rattlers ({})",
            st.map(|s| s.rattlers.len()).unwrap_or(0)
        ))
        .legend(|(x, y)| {
            Rectangle::new(
                [(x, y - 5), (x + 14, y + 5)],
                RGBColor(250, 200, 150).filled(),
            )
        });
        let wmax = 0.45; // band width of the largest force, d
        let band = |i: usize, b: [f64; 2], fnorm: f64| -> Vec<(f64, f64)> {
            let q = net.particles[i];
            let l = b[0].hypot(b[1]).max(1e-30);
            let (nx, ny) = (-b[1] / l, b[0] / l);
            let w = 0.5 * wmax * fnorm;
            vec![
                (q.x + w * nx, q.y + w * ny),
                (q.x + b[0] + w * nx, q.y + b[1] + w * ny),
                (q.x + b[0] - w * nx, q.y + b[1] - w * ny),
                (q.x - w * nx, q.y - w * ny),
            ]
        };
        let sliding = net
            .contacts
            .iter()
            .filter(|ct| ct.normal_force > 0.0 && ct.sliding)
            .count();
        for slide in [false, true] {
            let col = if slide { color(3) } else { BLACK };
            c.draw_series(
                net.contacts
                    .iter()
                    .filter(|ct| ct.normal_force > 0.0 && ct.sliding == slide)
                    .map(|ct| {
                        Polygon::new(
                            band(ct.i as usize, ct.branch, ct.normal_force / fmax.max(1e-300)),
                            col.filled(),
                        )
                    }),
            )
            .map_err(de)?;
        }
        c.draw_series(std::iter::once(PathElement::new(vec![(0.0, 0.0)], BLACK)))
            .map_err(de)?
            .label(format!(
                "contacts, width ∝ F_N (max {fmax:.3} force/length)"
            ))
            .legend(|(x, y)| Rectangle::new([(x, y - 2), (x + 20, y + 2)], BLACK.filled()));
        c.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0)],
            color(3),
        )))
        .map_err(de)?
        .label(format!("sliding contacts ({sliding})"))
        .legend(|(x, y)| Rectangle::new([(x, y - 2), (x + 20, y + 2)], color(3).filled()));
        let mut outline = corners.to_vec();
        outline.push(corners[0]);
        c.draw_series(std::iter::once(PathElement::new(
            outline,
            color(0).stroke_width(2),
        )))
        .map_err(de)?
        .label("periodic cell")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color(0).stroke_width(2)));
        legend(&mut c)?;
        Ok(())
    });
    Some(Figure {
        name: format!("network_p{}", p.summary.index),
        caption: format!(
            "{caption}: every force-carrying contact drawn from the centre of disk i along its branch vector (periodic images outside the cell), width proportional to F_N; rattlers shaded orange."
        ),
        svg,
    })
}

/// Every figure of an analysis, in a fixed order.
pub fn all_figures(a: &RunAnalysis) -> Vec<Figure> {
    let mut out = Vec::new();
    out.extend(loading_curve(a));
    out.extend(plastic_all(a));
    for p in &a.points {
        for s in &p.sets {
            out.push(rose(a, p, s));
            out.extend(elastic_fig(a, p, s));
            out.extend(increments_fig(a, p, s));
            out.extend(plastic_fig(a, p, s));
        }
        out.extend(network_fig(a, p));
    }
    out
}

fn options() -> &'static usvg::Options<'static> {
    static OPTS: OnceLock<usvg::Options<'static>> = OnceLock::new();
    OPTS.get_or_init(|| {
        let mut db = usvg::fontdb::Database::new();
        db.load_font_data(FONT.to_vec());
        db.set_sans_serif_family("DejaVu Sans");
        usvg::Options {
            font_family: "DejaVu Sans".into(),
            fontdb: Arc::new(db),
            ..usvg::Options::default()
        }
    })
}

/// Rasterises an SVG document (at 1.5x its size) to PNG bytes, with the embedded font.
pub fn svg_to_png(svg: &str) -> Result<Vec<u8>> {
    let tree = usvg::Tree::from_str(svg, options()).map_err(|e| anyhow!("parsing SVG: {e}"))?;
    let scale = 1.5;
    let size = tree.size();
    let (w, h) = (
        (size.width() * scale).ceil() as u32,
        (size.height() * scale).ceil() as u32,
    );
    let mut pixmap = resvg::tiny_skia::Pixmap::new(w, h)
        .ok_or_else(|| anyhow!("cannot allocate a {w} x {h} image"))?;
    pixmap.fill(resvg::tiny_skia::Color::WHITE);
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::from_scale(scale, scale),
        &mut pixmap.as_mut(),
    );
    pixmap
        .encode_png()
        .map_err(|e| anyhow!("encoding PNG: {e}"))
}
