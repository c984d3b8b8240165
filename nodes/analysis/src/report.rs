//! `report.md`: the summary of a campaign analysis as Markdown, with the figures embedded by
//! relative links to their SVGs and what each corresponds to in the paper.

use std::fmt::Write;

use crate::run::{PlasticSummary, RunAnalysis};

fn f(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "–".into(),
    }
}

fn e(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.3e}"),
        _ => "–".into(),
    }
}

fn matrix(m: &[[f64; 3]; 3]) -> String {
    let mut s = String::new();
    for row in m {
        let _ = writeln!(
            s,
            "    [{:>12.5e} {:>12.5e} {:>12.5e}]",
            row[0], row[1], row[2]
        );
    }
    s
}

fn plastic_row(p: &Option<PlasticSummary>) -> [String; 9] {
    let r = p.as_ref().and_then(|p| p.result.as_ref());
    [
        f(r.map(|r| r.pi_deg), 1)
            + &r.map(|r| format!(" ± {:.1}", r.pi_spread_deg))
                .unwrap_or_default(),
        f(r.map(|r| r.xi_deg), 1),
        f(r.map(|r| r.non_associativity_deg), 1),
        e(r.map(|r| r.e_p_over_p)),
        e(r.map(|r| r.offset)),
        f(r.map(|r| r.r2), 4),
        r.map(|r| format!("{}..{}", r.linear_range[0], r.linear_range[1]))
            .unwrap_or_else(|| "–".into()),
        e(r.map(|r| r.noise_floor)),
        r.map(|r| {
            format!(
                "{:.2e}..{:.2e}",
                r.recommended_amplitude_over_p[0], r.recommended_amplitude_over_p[1]
            )
        })
        .unwrap_or_else(|| "–".into()),
    ]
}

/// The Markdown report. `figures` are the (file stem, caption) of the figures written,
/// `figure_errors` those that failed.
pub fn report_md(
    a: &RunAnalysis,
    figures: &[(String, String)],
    figure_errors: &[String],
) -> String {
    let s = &a.summary;
    let mut o = String::new();
    let _ = writeln!(o, "# Stress-probe analysis of `{}`\n", s.name);
    let _ = writeln!(
        o,
        "Family **{}**, κ = K_N/P = {}, P = {} (force/length), K_N = {}, K_T = {}; {} probe directions, levels {}; campaign complete: {}. dem-analysis {}.\n",
        s.family,
        s.kappa
            .map(|k| format!("{k:e}"))
            .unwrap_or_else(|| "?".into()),
        s.pressure,
        s.kn.map(|k| k.to_string()).unwrap_or_else(|| "?".into()),
        s.kt.map(|k| k.to_string()).unwrap_or_else(|| "?".into()),
        s.directions
            .map(|d| d.to_string())
            .unwrap_or_else(|| "?".into()),
        s.levels
            .as_ref()
            .map(|l| format!("{l:?}"))
            .unwrap_or_else(|| "?".into()),
        s.campaign_complete
            .map(|c| c.to_string())
            .unwrap_or_else(|| "?".into()),
        s.analysis_version,
    );
    o.push_str(
        "Conventions: stresses and strains compression positive, components (11, 22, 12) with 1 = x (lateral) and 2 = y (axial), 12 the tensor shear. \
Stiffness: the elastic matrix of every force-carrying contact (K_N, K_T, sliding contacts included), rattlers removed recursively, static condensation to the 3x3 C (no geometric term; its relative effect is reported). \
δε^E = S δσ with S = C⁻¹, δε^P = δε − δε^E. Loading probes: δσ·ξ ≥ 0; unloading: δσ·ξ < 0 (elastic by the flow rule). \
Noise of a level: max(largest ‖δε‖ of the zero-amplitude control probe, RMS ‖δε^P‖ of the unloading probes of the level: the error of the elastic prediction); a level is above noise when its largest loading ‖δε^P‖ exceeds 10× (level_noise_factor) its noise; the noise-floor level a is the smallest level from which every level is above noise. \
π: principal axis of the δε^P above 3× (noise_factor) the noise of their level, angle from the ε11 axis (135° isochoric, larger dilatant). \
ξ: the direction minimising the squared residuals of the flow rule ‖δε^P‖ = max(0, δσ·ξ/E_P + offset) (loading probes) and ‖δε^P‖ = 0 (unloading) on the levels of the linear range; E_P the inverse slope; a negative offset is the paper's restored elastic region. \
Linear range [a, b]: b the largest level such that the fit on levels a..b has ρ = RMS residual / mean ‖δε^P‖ of its loading probes ≤ the tolerance (homogeneity of degree 1 with an offset); ξ and the classification are iterated to a fixed point. Full numbers in `summary.json`, per-probe δε^E and δε^P in `probes_analysis.csv`.\n\n",
    );

    o.push_str("## Summary per investigation point\n\n");
    o.push_str("| point | target σ22/σ11 | reached | z | z* | solid fraction | rattlers | floppy modes | π (°) | ξ (°) | ξ − π (°) | E_P/P | offset | R² | linear range (levels) | noise floor | recommended \\|δσ\\|/P | excluded (unconverged) |\n");
    o.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for p in &s.points {
        let el = p.elastic.as_ref();
        let pr = plastic_row(&p.plastic);
        let _ = writeln!(
            o,
            "| p{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            p.index,
            p.target_stress_ratio,
            f(p.stress_ratio, 4),
            f(el.map(|e| e.z), 3),
            f(el.map(|e| e.z_star), 3),
            f(el.map(|e| e.solid_fraction), 4),
            el.map(|e| e.rattlers.to_string())
                .unwrap_or_else(|| "–".into()),
            el.map(|e| e.floppy_modes.to_string())
                .unwrap_or_else(|| "–".into()),
            pr[0],
            pr[1],
            pr[2],
            pr[3],
            pr[4],
            pr[5],
            pr[6],
            pr[7],
            pr[8],
            p.probes.excluded_unconverged.len(),
        );
    }
    o.push('\n');
    for p in &s.points {
        let _ = writeln!(
            o,
            "### Point p{} (target σ22/σ11 = {})\n",
            p.index, p.target_stress_ratio
        );
        if let Some(err) = &p.error {
            let _ = writeln!(o, "**Not analysed**: {err}\n");
        }
        if let Some(el) = &p.elastic {
            let _ = writeln!(
                o,
                "Network at step {}: {} disks, {} force-carrying contacts ({} sliding), {} rattlers, {} floppy mode(s) ({} disks). Geometric term: relative change of C {}.\n",
                el.step,
                el.particles,
                el.force_carrying_contacts,
                el.sliding_contacts,
                el.rattlers,
                el.floppy_modes,
                el.floppy_particles,
                el.geometric_effect
                    .map(|g| format!("{g:.2e}"))
                    .unwrap_or_else(|| format!(
                        "not computed ({})",
                        el.geometric_error.clone().unwrap_or_default()
                    )),
            );
            let _ = writeln!(
                o,
                "C / P (rows δσ11, δσ22, δσ12; columns δε11, δε22, δε12):\n\n{}",
                matrix(&el.c_over_p)
            );
        }
        let _ = writeln!(
            o,
            "Probes: {} in total, {} analysed ({} control), {} not converged{}, {} invalid{}.\n",
            p.probes.total,
            p.probes.analysed,
            p.probes.control,
            p.probes.excluded_unconverged.len(),
            if p.probes.excluded_unconverged.is_empty() {
                String::new()
            } else {
                format!(" ({})", p.probes.excluded_unconverged.join(", "))
            },
            p.probes.excluded_invalid.len(),
            if p.probes.excluded_invalid.is_empty() {
                String::new()
            } else {
                format!(" ({})", p.probes.excluded_invalid.join("; "))
            },
        );
        for ps in [&p.plastic, &p.plastic_large].into_iter().flatten() {
            if let Some(err) = &ps.error {
                let _ = writeln!(o, "Plastic analysis ({} set) failed: {err}\n", ps.set);
            }
            if let Some(r) = &ps.result {
                let _ = writeln!(
                    o,
                    "Plastic analysis ({} set, level unit |δσ|/P = {:.3e}): π = {:.2}° (spread {:.2}°, {} plastic probes, {} against), ξ = {:.2}°, ξ − π = {:.2}°, E_P = {:.4e} (E_P/P = {:.4e}), offset {:.3e} (elastic region δσ·ξ/P < {:.3e}), R² = {:.4}, RMS residual {:.2e} ({:.1} % of the mean ‖δε^P‖), unloading RMS ‖δε^P‖ {:.2e} ({} loading / {} unloading probes on levels {}..{}, {} iterations). Noise: control probe {:.2e}, noise-floor level {} (noise {:.2e}). Linear range levels {}..{}, ρ(a..k) ≤ {} (ρ per k: {}).\n",
                    ps.set,
                    ps.level_unit_over_p,
                    r.pi_deg,
                    r.pi_spread_deg,
                    r.plastic_probes,
                    r.pi_against,
                    r.xi_deg,
                    r.non_associativity_deg,
                    r.e_p,
                    r.e_p_over_p,
                    r.offset,
                    r.elastic_limit_over_p,
                    r.r2,
                    r.rms_residual,
                    100.0 * r.relative_rms_residual,
                    r.unloading_rms,
                    r.loading,
                    r.unloading,
                    r.fit_levels[0],
                    r.fit_levels[1],
                    r.iterations,
                    r.control_noise,
                    r.noise_floor_level,
                    r.noise_floor,
                    r.linear_range[0],
                    r.linear_range[1],
                    r.linearity_tolerance,
                    r.range_residual
                        .iter()
                        .map(|(k, v)| format!("{k}: {v:.3}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                );
                o.push_str("| level | \\|δσ\\|/P | probes | plastic | loading | max ‖δε^P‖ | RMS ‖δε^P‖ loading | RMS ‖δε^P‖ unloading | noise | max loading / noise | above noise | relative residual of the fit |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
                for l in &r.per_level {
                    let _ = writeln!(
                        o,
                        "| {} | {:.3e} | {} | {} | {} | {:.3e} | {:.3e} | {:.3e} | {:.3e} | {:.1} | {} | {:.3} |",
                        l.level,
                        l.amplitude_over_p,
                        l.probes,
                        l.plastic,
                        l.loading,
                        l.max_norm_p,
                        l.rms_norm_p_loading,
                        l.rms_norm_p_unloading,
                        l.noise,
                        l.signal_to_noise,
                        if l.above_noise { "yes" } else { "no" },
                        l.relative_residual
                    );
                }
                o.push('\n');
            }
        }
    }
    if !s.orphan_probes.is_empty() || !s.warnings.is_empty() {
        o.push_str("## Warnings\n\n");
        for w in &s.warnings {
            let _ = writeln!(o, "- {w}");
        }
        o.push('\n');
    }
    o.push_str("## Figures\n\nEach figure is also written as PNG beside its SVG.\n\n");
    for (name, caption) in figures {
        let _ = writeln!(o, "### {name}\n\n{caption}\n\n![{name}]({name}.svg)\n");
    }
    if !figure_errors.is_empty() {
        o.push_str("Figures that could not be drawn:\n\n");
        for fe in figure_errors {
            let _ = writeln!(o, "- {fe}");
        }
    }
    o
}
