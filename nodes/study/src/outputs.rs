//! The outputs of a study in its run directory: `study.json` (everything), one CSV and one
//! chart (SVG and PNG) per knob, and `summary.md`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::chart;
use crate::spec::Knob;
use crate::study::{StudyResult, SweepResult};

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:e}"))
}

/// The CSV of one sweep: one row per setting.
pub fn sweep_csv(sweep: &SweepResult) -> String {
    let mut s = String::new();
    if sweep.knob == Knob::Particles {
        s.push_str("particles,seeds,pi_mean_deg,pi_std_deg,xi_mean_deg,xi_std_deg,ep_over_p_mean,ep_over_p_std,wall_seconds_per_seed\n");
        for r in &sweep.sizes {
            let m = r.mean_std;
            let f = |k: usize, j: usize| m.map_or(String::new(), |m| format!("{:e}", m[k][j]));
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{:e}",
                r.particles,
                r.seeds.len(),
                f(0, 0),
                f(0, 1),
                f(1, 0),
                f(1, 1),
                f(2, 0),
                f(2, 1),
                r.wall_seconds
            );
        }
        return s;
    }
    s.push_str("value,wall_seconds,steps,model_cost_steps,probes,converged,deps_error,deps_error_max,deps_p_error,pi_error_deg,xi_error_deg,ep_relative_error,control_noise,below_noise_floor,pareto,default,failure\n");
    for (i, r) in sweep.settings.iter().enumerate() {
        let failure = crate::chart::failure_label(r).unwrap_or("");
        let detail = r
            .failure
            .as_ref()
            .map_or(String::new(), |f| f.1.replace([',', '\n', '"'], ";"));
        let _ = writeln!(
            s,
            "{},{:e},{},{:.0},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.value,
            r.wall_seconds,
            r.steps,
            r.model_cost(sweep.command_steps),
            r.probes,
            r.converged,
            opt(r.errors.deps),
            opt(r.errors.deps_max),
            opt(r.errors.deps_p),
            opt(r.errors.pi_deg),
            opt(r.errors.xi_deg),
            opt(r.errors.e_p),
            opt(r.control_noise),
            r.below_noise_floor,
            sweep.pareto.contains(&i),
            sweep.cheapest_within_bound == Some(i),
            if detail.is_empty() {
                failure.to_string()
            } else {
                format!("{failure}: {detail}")
            }
        );
    }
    s
}

/// The file stem of a sweep's chart and CSV: the knob (`time_step_c`), with
/// `_from_reference` when the other knobs were at the reference.
pub fn sweep_stem(sweep: &SweepResult) -> String {
    match sweep.from {
        crate::spec::SweepBase::Baseline => sweep.knob.file_stem(),
        crate::spec::SweepBase::Reference => format!("{}_from_reference", sweep.knob.file_stem()),
    }
}

/// Writes every output; returns the files written.
pub fn write_outputs(study: &StudyResult, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let json = serde_json::to_string_pretty(study).context("encoding study.json")?;
    let p = dir.join("study.json");
    write(&p, json.as_bytes())?;
    files.push(p);
    for sweep in &study.sweeps {
        let stem = sweep_stem(sweep);
        let p = dir.join(format!("{stem}.csv"));
        write(&p, sweep_csv(sweep).as_bytes())?;
        files.push(p);
        let svg = if sweep.knob == Knob::Particles {
            chart::sizes_svg(
                sweep,
                &format!("{}: pi and xi against the number of disks", study.name),
            )
        } else {
            let mut title = chart::title(sweep, &study.name);
            if sweep.knob == Knob::TimeStep
                && let Some(Ok([stable, _])) = &study.critical_c
            {
                title.push_str(&format!(
                    "; critical c {stable:.3} (estimate {:.3})",
                    study.c_limit_estimate
                ));
            }
            chart::pareto_svg(sweep, study.bound, &title)
        }
        .with_context(|| format!("chart of {}", sweep.knob.name()))?;
        let p = dir.join(format!("{stem}.svg"));
        write(&p, svg.as_bytes())?;
        files.push(p);
        let png = dem_analysis::figures::svg_to_png(&svg)
            .with_context(|| format!("rasterising the chart of {}", sweep.knob.name()))?;
        let p = dir.join(format!("{stem}.png"));
        write(&p, &png)?;
        files.push(p);
    }
    let p = dir.join("summary.md");
    write(&p, summary_md(study).as_bytes())?;
    files.push(p);
    Ok(files)
}

/// The Markdown summary: per knob the default chosen, the Pareto front and the failures.
pub fn summary_md(study: &StudyResult) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Study `{}`\n", study.name);
    let _ = writeln!(
        s,
        "Campaign `{}`, {} disks, investigation point sigma22/sigma11 = {}. Error: aggregate \
         relative error of deps against the reference (c = {}, ramp rate {:.3e} P/t0, \
         tolerances {:e}, control period {}); bound {:e}. Estimated stability limit of c: {:.4}. \
         Floppy modes at the point: {}.\n",
        study.campaign,
        study.particles,
        study.ratio,
        study.reference_settings.c,
        study.reference_settings.ramp_rate,
        study.reference_settings.criteria.force,
        study.reference_settings.servo.control_period,
        study.bound,
        study.c_limit_estimate,
        study.floppy_modes,
    );
    match &study.reference_derived {
        Ok(d) => {
            let _ = writeln!(
                s,
                "Reference: pi = {:.2} deg, xi = {:.2} deg, E_P/P = {:.4e} ({} plastic probes), \
                 probe set {:.1} s.\n",
                d.pi_deg, d.xi_deg, d.e_p_over_p, d.plastic_probes, study.reference_wall_seconds
            );
        }
        Err(e) => {
            let _ = writeln!(s, "Reference: pi/xi/E_P not derived: {e}\n");
        }
    }
    for sweep in &study.sweeps {
        let from = match sweep.from {
            crate::spec::SweepBase::Baseline => "other knobs at the campaign's values",
            crate::spec::SweepBase::Reference => "other knobs at the reference's values",
        };
        let _ = writeln!(s, "## `{}` ({from})\n", sweep.knob.name());
        let _ = writeln!(
            s,
            "Chart: [`{0}.svg`]({0}.svg), data: [`{0}.csv`]({0}.csv).\n",
            sweep_stem(sweep)
        );
        if sweep.knob == Knob::Particles {
            s.push_str("| disks | seeds | pi (deg) | xi (deg) | E_P/P | wall s/seed |\n|---|---|---|---|---|---|\n");
            for r in &sweep.sizes {
                let cell = |k: usize| {
                    r.mean_std.map_or("-".to_string(), |m| {
                        format!("{:.3} ± {:.3}", m[k][0], m[k][1])
                    })
                };
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {:.1} |",
                    r.particles,
                    r.seeds.len(),
                    cell(0),
                    cell(1),
                    cell(2),
                    r.wall_seconds
                );
            }
            s.push('\n');
            continue;
        }
        let _ = writeln!(
            s,
            "Cost model of the defaults: steps + {:.2} steps per servo command (the lock-step \
             exchange).\n",
            sweep.command_steps
        );
        s.push_str("| value | wall s | steps | model cost | deps err | deps_P err | pi err deg | xi err deg | E_P err | note |\n|---|---|---|---|---|---|---|---|---|---|\n");
        for (i, r) in sweep.settings.iter().enumerate() {
            let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2e}"));
            let mut note = crate::chart::failure_label(r).unwrap_or("").to_string();
            if r.below_noise_floor {
                note.push_str("below noise floor ");
            }
            if sweep.pareto.contains(&i) {
                note.push_str("Pareto ");
            }
            if sweep.cheapest_within_bound == Some(i) {
                note.push_str("**default**");
            }
            let _ = writeln!(
                s,
                "| {} | {:.2} | {} | {:.0} | {} | {} | {} | {} | {} | {} |",
                r.value,
                r.wall_seconds,
                r.steps,
                r.model_cost(sweep.command_steps),
                f(r.errors.deps),
                f(r.errors.deps_p),
                f(r.errors.pi_deg),
                f(r.errors.xi_deg),
                f(r.errors.e_p),
                note.trim()
            );
        }
        if sweep.knob == Knob::TimeStep {
            match &study.critical_c {
                Some(Ok([stable, unstable])) => {
                    let _ = writeln!(
                        s,
                        "\nMeasured critical c on the point (bisection of short holds): stable at \
                         {stable:.4}, unstable at {unstable:.4}; the two-disk estimate is {:.4} \
                         (ratio {:.2}).",
                        study.c_limit_estimate,
                        stable / study.c_limit_estimate
                    );
                }
                Some(Err(e)) => {
                    let _ = writeln!(s, "\nCritical c not measured: {e}");
                }
                None => {}
            }
        }
        if let Some(p) = sweep.order {
            let _ = writeln!(s, "\nFitted order of the error in c: {p:.2}.");
        }
        for r in sweep.settings.iter().filter(|r| r.failure.is_some()) {
            if let Some((_, msg)) = &r.failure {
                let _ = writeln!(s, "\n- {} = {}: {}", sweep.knob.name(), r.value, msg);
            }
        }
        s.push('\n');
    }
    s
}
