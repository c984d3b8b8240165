//! `dem-study FILE`: runs (or resumes) a speed-against-accuracy study and writes its charts,
//! CSV files, `study.json` and `summary.md` into the study's output directory.

use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::{Context, Result};
use clap::Parser;
use dem_study::{Event, RunOptions, StudyFile, outputs, run_study};
use indicatif::{ProgressBar, ProgressStyle};

/// Large arrays on huge pages ([`dem_sim::huge_pages`]).
#[global_allocator]
static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;

/// Speed against accuracy: sweeps knobs on one investigation point and charts wall time
/// against error relative to a tight reference.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// The study file (TOML; see docs/study.md).
    file: PathBuf,
    /// Probes run at a time (default: the study file's `workers`, else the cores).
    #[arg(long)]
    workers: Option<usize>,
    /// Print a line per probe (id, steps, converged, wall time).
    #[arg(long, short)]
    verbose: bool,
    /// Check the study file and its campaign, then exit.
    #[arg(long)]
    check: bool,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let file = StudyFile::load(&args.file)?;
    let campaign = dem_study::study::resolve_campaign(&file)?;
    if args.check {
        println!(
            "study {}: campaign {} ({} disks), point {} (ratio {}), {} sweeps",
            file.name,
            campaign.name,
            campaign.preparation.gas.particles,
            file.point,
            campaign.stress_ratios[file.point],
            file.sweep.len()
        );
        return Ok(());
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let workers = args.workers.or(file.workers).unwrap_or(cores);
    if !(1..=64).contains(&workers) {
        anyhow::bail!("--workers {workers} is invalid: allowed 1..=64");
    }
    let verbose = args.verbose;
    let bar = Mutex::new(None::<ProgressBar>);
    let style = ProgressStyle::with_template("{prefix:>28} [{bar:30}] {pos}/{len} {elapsed}")
        .context("progress style")?
        .progress_chars("=> ");
    let on_event = |e: Event| {
        let Ok(mut slot) = bar.lock() else { return };
        match e {
            Event::Stage(s) => {
                if let Some(b) = slot.take() {
                    b.finish_and_clear();
                }
                eprintln!("dem-study: {s}");
                let b = ProgressBar::new(0).with_style(style.clone());
                b.set_prefix(s);
                *slot = Some(b);
            }
            Event::Setting(knob, value, probes) => {
                if let Some(b) = slot.take() {
                    b.finish_and_clear();
                }
                let b = ProgressBar::new(probes as u64).with_style(style.clone());
                b.set_prefix(format!("{} = {value}", knob.name()));
                *slot = Some(b);
            }
            Event::ProbeDone(id, steps, converged, wall) => {
                if verbose {
                    eprintln!(
                        "dem-study:   {id}: {steps} steps, {} in {wall:.2} s",
                        if converged {
                            "converged"
                        } else {
                            "NOT converged"
                        }
                    );
                }
                if let Some(b) = slot.as_ref() {
                    if b.length() == Some(0) {
                        b.set_length(u64::MAX);
                    }
                    b.inc(1);
                }
            }
            Event::SettingDone(r) => {
                if let Some(b) = slot.take() {
                    b.finish_and_clear();
                }
                let err = r.error().map_or("-".to_string(), |e| format!("{e:.2e}"));
                let note = dem_study::chart::failure_label(&r).unwrap_or("");
                eprintln!(
                    "dem-study: {} = {}: {:.1} s, error {err} {note}",
                    r.knob.name(),
                    r.value,
                    r.wall_seconds
                );
            }
        }
    };
    let opts = RunOptions {
        workers,
        on_event: &on_event,
    };
    let started = std::time::Instant::now();
    let result = run_study(&file, &opts)?;
    if let Ok(mut slot) = bar.lock()
        && let Some(b) = slot.take()
    {
        b.finish_and_clear();
    }
    let files = outputs::write_outputs(&result, &file.output)?;
    println!(
        "study {} done in {:.0} s; outputs in {}:",
        file.name,
        started.elapsed().as_secs_f64(),
        file.output.display()
    );
    for f in files {
        println!("  {}", f.display());
    }
    Ok(())
}
