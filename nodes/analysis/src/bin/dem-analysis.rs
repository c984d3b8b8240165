//! `dem-analysis --run DIR [--out DIR/analysis]`: analyses a campaign's run directory (the
//! stiffness of every investigation point's network, the plastic analysis of its probes) and
//! writes `summary.json`, `probes_analysis.csv`, the figures (SVG and PNG) and `report.md`.
//!
//! Exit status: 0 when every point was analysed, 1 when some point or figure has an error
//! (the rest is written, the errors are in `summary.json`), 2 when the run directory cannot
//! be analysed at all (then `summary.json` holds only the error).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;
use dem_analysis::{AnalysisOptions, analyse_run_with, write_outputs};

/// Analyse a stress-probe campaign's run directory.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// The run directory (with campaign.json, probes.json, loading_curve.csv, points/).
    #[arg(long)]
    run: PathBuf,
    /// Output directory (default: RUN/analysis).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Use the imposed stress increments `dsigma` instead of the measured ones
    /// (`stress_end - stress_start`) for the elastic strain and `dsigma . xi`.
    #[arg(long)]
    nominal_dsigma: bool,
    /// Lower bound of the noise floor, strain (default 0: the control probe alone sets it).
    #[arg(long, default_value_t = 0.0)]
    min_noise_floor: f64,
    /// A probe is plastic when |deps_P| exceeds this many noise floors.
    #[arg(long, default_value_t = 3.0)]
    noise_factor: f64,
    /// Relative tolerance of the linear-range (homogeneity) test.
    #[arg(long, default_value_t = 0.1)]
    linearity_tolerance: f64,
    /// Fit xi and E_P on these amplitude levels, `FIRST,LAST` (default: the recommended
    /// range, from the first level above the noise to the end of the linear range).
    #[arg(long, value_delimiter = ',')]
    fit_levels: Option<Vec<u32>>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.run.join("analysis"));
    let t0 = Instant::now();
    let mut opts = AnalysisOptions {
        measured_dsigma: !args.nominal_dsigma,
        ..AnalysisOptions::default()
    };
    opts.plastic.min_noise_floor = args.min_noise_floor;
    opts.plastic.noise_factor = args.noise_factor;
    opts.plastic.linearity_tolerance = args.linearity_tolerance;
    if let Some(l) = &args.fit_levels {
        if l.len() != 2 {
            eprintln!("dem-analysis: --fit-levels takes FIRST,LAST (two levels), got {l:?}");
            return ExitCode::from(2);
        }
        opts.plastic.levels = Some([l[0], l[1]]);
    }
    let analysis = match analyse_run_with(&args.run, &opts) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("dem-analysis: {}: {e:#}", args.run.display());
            let doc = serde_json::json!({ "error": format!("{e:#}") });
            if std::fs::create_dir_all(&out).is_ok() {
                let _ = std::fs::write(
                    out.join("summary.json"),
                    serde_json::to_string_pretty(&doc).unwrap_or_default() + "\n",
                );
            }
            return ExitCode::from(2);
        }
    };
    let t_analysis = t0.elapsed().as_secs_f64();
    let outputs = match write_outputs(&analysis, &out) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("dem-analysis: writing {}: {e:#}", out.display());
            return ExitCode::from(2);
        }
    };
    let mut failed = !outputs.figure_errors.is_empty();
    for p in &analysis.summary.points {
        let name = format!(
            "point p{} (target ratio {})",
            p.index, p.target_stress_ratio
        );
        if let Some(e) = &p.error {
            failed = true;
            eprintln!("{name}: {e}");
            continue;
        }
        let el = p
            .elastic
            .as_ref()
            .expect("a point without error has its stiffness");
        let mut line = format!(
            "{name}: z = {:.3}, z* = {:.3}, solid fraction {:.4}, {} rattlers, {} floppy modes",
            el.z, el.z_star, el.solid_fraction, el.rattlers, el.floppy_modes
        );
        for ps in [&p.plastic, &p.plastic_large].into_iter().flatten() {
            match (&ps.result, &ps.error) {
                (Some(r), _) => line.push_str(&format!(
                    "; [{}] pi = {:.1} deg, xi = {:.1} deg, E_P/P = {:.3e}, linear range {}..{}, noise floor {:.2e}",
                    ps.set, r.pi_deg, r.xi_deg, r.e_p_over_p, r.linear_range[0], r.linear_range[1], r.noise_floor
                )),
                (None, Some(e)) => {
                    failed = true;
                    line.push_str(&format!("; [{}] plastic analysis failed: {e}", ps.set));
                }
                _ => {}
            }
        }
        println!("{line}");
    }
    for w in &analysis.summary.warnings {
        eprintln!("warning: {w}");
    }
    for e in &outputs.figure_errors {
        eprintln!("figure: {e}");
    }
    println!(
        "wrote {} files to {} (analysis {:.2} s, total {:.2} s)",
        outputs.files.len(),
        out.display(),
        t_analysis,
        t0.elapsed().as_secs_f64()
    );
    if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}
