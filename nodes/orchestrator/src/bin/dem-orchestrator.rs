//! `dem-orchestrator CAMPAIGN.toml`: runs (or resumes) a stress-probe campaign. Prints a JSON
//! summary as the last line of stdout; exit status 0 when the campaign is complete, 2 when a
//! signal interrupted it (run the same command again to resume), 1 on error.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use clap::Parser;
use dem_orchestrator::campaign::CampaignFile;
use dem_orchestrator::run::{Options, default_bin_dir, run_campaign};

#[derive(Parser)]
#[command(about = "Run or resume a stress-probe campaign over a pool of dem-sim workers")]
struct Args {
    /// The campaign file (TOML).
    campaign: PathBuf,
    /// Override `run.workers`.
    #[arg(long)]
    workers: Option<usize>,
    /// Override `output` (the run directory).
    #[arg(long)]
    output: Option<PathBuf>,
    /// Directory of dem-sim, dem-servo and dem-recorder (default: this program's).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
    /// Only check the campaign file and print the resolved campaign.
    #[arg(long)]
    check: bool,
    /// Engine threads of each worker for probes and holds (default: cores / workers).
    #[arg(long)]
    engine_threads: Option<usize>,
    /// Do not run the analysis at the end of a complete campaign.
    #[arg(long)]
    no_analysis: bool,
    /// Forget the journal entries whose id starts with this prefix (repeatable; e.g.
    /// `probe_` re-runs every probe, `probe_p1_` those of point 1): they run again.
    #[arg(long)]
    forget: Vec<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut file = CampaignFile::load(&args.campaign)?;
    if let Some(w) = args.workers {
        file.run.workers = w;
    }
    if let Some(o) = &args.output {
        file.output = o.clone();
    }
    let resolved = file
        .resolve()
        .with_context(|| format!("campaign file {}", args.campaign.display()))?;
    if args.check {
        println!("{}", serde_json::to_string_pretty(&resolved)?);
        return Ok(());
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the signal handler")?;
    let opts = Options {
        bin_dir: match args.bin_dir {
            Some(d) => d,
            None => default_bin_dir()?,
        },
        progress: !args.quiet,
        max_deaths: 3,
        forget: args.forget.clone(),
        engine_threads: args.engine_threads,
    };
    let summary = run_campaign(&resolved, &opts, stop)?;
    if summary.complete && !args.no_analysis {
        // the main job ends with the analysis of the run directory (stiffness, flow rule,
        // figures, summary.json, report.md in <output>/analysis)
        let dir = &resolved.output;
        let analysis = dem_analysis::run::analyse_run(dir)
            .with_context(|| format!("analysing {}", dir.display()))?;
        let out = dem_analysis::run::write_outputs(&analysis, &dir.join("analysis"))?;
        eprintln!(
            "dem-orchestrator: analysis written to {} ({} files{})",
            dir.join("analysis").display(),
            out.files.len(),
            if out.figure_errors.is_empty() {
                String::new()
            } else {
                format!("; figure errors: {}", out.figure_errors.join("; "))
            }
        );
    }
    println!("{}", serde_json::to_string(&summary)?);
    if summary.interrupted {
        std::process::exit(2);
    }
    Ok(())
}
