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
δε^E = S δσ with S = C⁻¹, δε^P = δε − δε^E. π: principal axis of the δε^P above 3× the noise floor (largest |δε| of the zero-amplitude control probe), angle from the ε11 axis (135° isochoric, larger dilatant). \
ξ: the direction minimising the scatter of ‖δε^P‖ against δσ·ξ (δσ·ξ ≥ 0), E_P the inverse slope of the fitted line (with an offset). \
Linear range: the levels over which that line reproduces every loading probe within the tolerance (homogeneity of degree 1). Full numbers in `summary.json`, per-probe δε^E and δε^P in `probes_analysis.csv`.\n\n",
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
                    "Plastic analysis ({} set, level unit |δσ|/P = {:.3e}): π = {:.2}° (spread {:.2}°, {} plastic probes, {} against), ξ = {:.2}°, ξ − π = {:.2}°, E_P = {:.4e} (E_P/P = {:.4e}), offset {:.3e} = {:.1} noise floors, R² = {:.4}, RMS residual {:.2e}, unloading RMS ‖δε^P‖ {:.2e} ({} loading / {} unloading probes on levels {}..{}); linear range levels {}..{} (relative residual per level: {}).\n",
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
                    r.offset_over_noise,
                    r.r2,
                    r.rms_residual,
                    r.unloading_rms,
                    r.loading,
                    r.unloading,
                    r.fit_levels[0],
                    r.fit_levels[1],
                    r.linear_range[0],
                    r.linear_range[1],
                    r.max_relative_residual
                        .iter()
                        .map(|(k, v)| format!("{k}: {v:.3}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                );
                o.push_str("| level | \\|δσ\\|/P | probes | plastic | loading | max ‖δε^P‖ | RMS ‖δε^P‖ loading | RMS ‖δε^P‖ unloading |\n|---|---|---|---|---|---|---|---|\n");
                for l in &r.per_level {
                    let _ = writeln!(
                        o,
                        "| {} | {:.3e} | {} | {} | {} | {:.3e} | {:.3e} | {:.3e} |",
                        l.level,
                        l.amplitude_over_p,
                        l.probes,
                        l.plastic,
                        l.loading,
                        l.max_norm_p,
                        l.rms_norm_p_loading,
                        l.rms_norm_p_unloading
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
