//! `dem-analysis --run DIR [--out DIR/analysis]`: analyses a campaign's run directory (the
//! stiffness of every investigation point's network, the plastic analysis of its probes) and
//! writes `summary.json`, `probes_analysis.csv`, the figures (SVG and PNG) and `report.md`.
//!
//! `dem-analysis --live NAME --out DIR` does the same from the topics of the running campaign
//! NAME (`/dem/NAME/campaign_results`, `/dem/NAME/points/{particles,contacts}`), rewriting
//! `summary.json` and `probes_analysis.csv` as results arrive and everything when the campaign
//! ends; `dem-analysis --mcap FILE --out DIR` does it from an MCAP log of those topics. The
//! three give the same outputs for the same campaign.
//!
//! Exit status: 0 when every point was analysed, 1 when some point or figure has an error or
//! the input is partial (the rest is written, the errors are in `summary.json`), 2 when the
//! input cannot be analysed at all (then `summary.json` holds only the error).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{ArgGroup, Parser};
use dem_analysis::run::{RunAnalysis, probes_csv, summary_json};
use dem_analysis::sources::{LiveSubscriber, assemble_mcap};
use dem_analysis::{AnalysisOptions, analyse_with, write_outputs};

/// Analyse a stress-probe campaign: its run directory, its live topics or an MCAP log.
#[derive(Parser, Debug)]
#[command(version, about)]
#[command(group(ArgGroup::new("input").required(true).args(["run", "live", "mcap"])))]
struct Args {
    /// The run directory (with campaign.json, probes.json, loading_curve.csv, points/).
    #[arg(long)]
    run: Option<PathBuf>,
    /// Subscribe to the topics of the running campaign NAME (/dem/NAME/campaign_results and
    /// /dem/NAME/points/{particles,contacts}) until it ends. Needs --out.
    #[arg(long, value_name = "NAME")]
    live: Option<String>,
    /// Read those topics from an MCAP log (`mcap/<name>.mcap` of a recorded campaign). Needs
    /// --out.
    #[arg(long, value_name = "FILE")]
    mcap: Option<PathBuf>,
    /// With --mcap: the campaign, if the log has several.
    #[arg(long)]
    name: Option<String>,
    /// Output directory (default: RUN/analysis; required with --live and --mcap).
    #[arg(long)]
    out: Option<PathBuf>,
    /// With --live: stop waiting for the end of the campaign after this many seconds (0: no
    /// limit) and write what arrived.
    #[arg(long, default_value_t = 0.0)]
    timeout: f64,
    /// With --live: rewrite the interim summary.json and probes_analysis.csv at most this
    /// often, seconds.
    #[arg(long, default_value_t = 2.0)]
    interim_every: f64,
    /// With --live: stop (writing what arrived) when the process that started this one exits.
    #[arg(long)]
    exit_with_parent: bool,
    /// With --live: iceoryx2 node name.
    #[arg(long, default_value = "analysis")]
    node_name: String,
    /// Use the imposed stress increments `dsigma` instead of the measured ones
    /// (`stress_end - stress_start`) for the elastic strain and `dsigma . xi`.
    #[arg(long)]
    nominal_dsigma: bool,
    /// Lower bound of the noise floor, strain (default: the library's, 0).
    #[arg(long)]
    min_noise_floor: Option<f64>,
    /// A probe is plastic when |deps_P| exceeds this many times the noise of its level
    /// (default: the library's, 3).
    #[arg(long)]
    noise_factor: Option<f64>,
    /// A level is above the noise when its largest loading |deps_P| exceeds this many times
    /// the noise of the level (default: the library's, 10).
    #[arg(long)]
    level_noise_factor: Option<f64>,
    /// Tolerance of the linear-range test: RMS residual over the mean |deps_P| of the range
    /// (default: the library's, 0.15).
    #[arg(long)]
    linearity_tolerance: Option<f64>,
    /// Fit xi and E_P on these amplitude levels, `FIRST,LAST` (default: the recommended
    /// range, from the first level above the noise to the end of the linear range).
    #[arg(long, value_delimiter = ',')]
    fit_levels: Option<Vec<u32>>,
}

fn write_error(out: &Path, e: &anyhow::Error) {
    let doc = serde_json::json!({ "error": format!("{e:#}") });
    if std::fs::create_dir_all(out).is_ok() {
        let _ = std::fs::write(
            out.join("summary.json"),
            serde_json::to_string_pretty(&doc).unwrap_or_default() + "\n",
        );
    }
}

/// Writes `text` to `dir/name` through a temporary file (a reader never sees half of it).
fn write_atomic(dir: &Path, name: &str, text: &str) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let tmp = dir.join(format!(".{name}.tmp"));
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, dir.join(name)).with_context(|| format!("renaming to {name}"))
}

/// `--live`: the analysis of what arrived, rewritten as it arrives; `Ok(partial)`.
fn live(
    args: &Args,
    name: &str,
    out: &Path,
    opts: &AnalysisOptions,
) -> Result<(RunAnalysis, bool)> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    if args.exit_with_parent {
        dem_ports::parent::stop_when_parent_exits(stop.clone(), "dem-analysis");
    }
    let mut sub = LiveSubscriber::new(name, &args.node_name)?;
    eprintln!(
        "dem-analysis: live analysis of campaign {name}: {} into {}",
        sub.assembler.topics().results,
        out.display()
    );
    let start = Instant::now();
    let every = Duration::from_secs_f64(args.interim_every.max(0.0));
    let mut last_interim: Option<Instant> = None;
    let mut dirty = false;
    let mut sleep = Duration::from_micros(500);
    let partial = loop {
        let n = sub.poll()?;
        dirty |= n > 0;
        if sub.assembler.ended().is_some() {
            // everything published before `end` is in the buffers already
            while sub.poll()? > 0 {}
            break false;
        }
        if stop.load(Ordering::Relaxed) {
            eprintln!("dem-analysis: stopped before the campaign ended: writing what arrived");
            break true;
        }
        if args.timeout > 0.0 && start.elapsed().as_secs_f64() > args.timeout {
            eprintln!(
                "dem-analysis: no end of campaign {name} after {} s: writing what arrived",
                args.timeout
            );
            break true;
        }
        if dirty
            && sub.assembler.has_campaign()
            && last_interim.is_none_or(|t| t.elapsed() >= every)
        {
            match sub.assembler.input() {
                Ok(input) => {
                    let a = analyse_with(&input, opts);
                    write_atomic(out, "summary.json", &summary_json(&a))?;
                    write_atomic(out, "probes_analysis.csv", &probes_csv(&a))?;
                }
                Err(e) => eprintln!("dem-analysis: interim: {e:#}"),
            }
            last_interim = Some(Instant::now());
            dirty = false;
        }
        if n == 0 {
            std::thread::sleep(sleep);
            sleep = (sleep * 2).min(Duration::from_millis(20));
        } else {
            sleep = Duration::from_micros(500);
        }
    };
    let input = sub.assembler.input()?;
    eprintln!(
        "dem-analysis: {} documents, {} points, {} probes",
        sub.assembler.documents,
        input.points.len(),
        input.probes.len()
    );
    Ok((analyse_with(&input, opts), partial))
}

fn main() -> ExitCode {
    let args = Args::parse();
    let out = match (&args.out, &args.run) {
        (Some(o), _) => o.clone(),
        (None, Some(run)) => run.join("analysis"),
        (None, None) => {
            eprintln!("dem-analysis: --live and --mcap need --out DIR");
            return ExitCode::from(2);
        }
    };
    let t0 = Instant::now();
    let mut opts = AnalysisOptions {
        measured_dsigma: !args.nominal_dsigma,
        ..AnalysisOptions::default()
    };
    // unset options keep the library's defaults (the orchestrator's end-of-campaign analysis
    // uses those too, so both agree)
    if let Some(v) = args.min_noise_floor {
        opts.plastic.min_noise_floor = v;
    }
    if let Some(v) = args.noise_factor {
        opts.plastic.noise_factor = v;
    }
    if let Some(v) = args.level_noise_factor {
        opts.plastic.level_noise_factor = v;
    }
    if let Some(v) = args.linearity_tolerance {
        opts.plastic.linearity_tolerance = v;
    }
    if let Some(l) = &args.fit_levels {
        if l.len() != 2 {
            eprintln!("dem-analysis: --fit-levels takes FIRST,LAST (two levels), got {l:?}");
            return ExitCode::from(2);
        }
        opts.plastic.levels = Some([l[0], l[1]]);
    }
    let (source, result) = if let Some(run) = &args.run {
        (
            run.display().to_string(),
            dem_analysis::input::RunInput::from_dir(run).map(|i| (analyse_with(&i, &opts), false)),
        )
    } else if let Some(file) = &args.mcap {
        (
            file.display().to_string(),
            assemble_mcap(file, args.name.as_deref()).and_then(|a| {
                let partial = a.ended() != Some(true) || !a.has_campaign();
                a.input().map(|i| {
                    let partial = partial || !i.warnings.is_empty();
                    (analyse_with(&i, &opts), partial)
                })
            }),
        )
    } else {
        let name = args.live.clone().unwrap_or_default();
        (format!("campaign {name}"), live(&args, &name, &out, &opts))
    };
    let (analysis, partial) = match result {
        Ok(a) => a,
        Err(e) => {
            eprintln!("dem-analysis: {source}: {e:#}");
            write_error(&out, &e);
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
    let mut failed = partial || !outputs.figure_errors.is_empty();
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
