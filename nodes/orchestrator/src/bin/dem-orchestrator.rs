//! `dem-orchestrator CAMPAIGN.toml`: runs (or resumes) a stress-probe campaign. Prints a JSON
//! summary as the last line of stdout; exit status 0 when the campaign is complete, 2 when a
//! signal interrupted it (run the same command again to resume), 1 on error.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use dem_orchestrator::campaign::CampaignFile;
use dem_orchestrator::run::{Options, default_bin_dir, run_campaign};

/// Large arrays on huge pages ([`dem_sim::huge_pages`]).
#[global_allocator]
static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;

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
    /// Start `dem-analysis --live <name> --out <output>/analysis_live` before the workers: it
    /// follows the results on /dem/<name>/ as they arrive; wait for it at the end.
    #[arg(long)]
    live_analysis: bool,
    /// Longest wait, seconds, for the live analysis and the campaign's recorder to attach
    /// before the first result is published (0: do not wait).
    #[arg(long, default_value_t = 10.0)]
    subscriber_wait: f64,
    /// Do not run the analysis at the end of a complete campaign.
    #[arg(long)]
    no_analysis: bool,
    /// Forget the journal entries whose id starts with this prefix (repeatable; e.g.
    /// `probe_` re-runs every probe, `probe_p1_` those of point 1): they run again.
    #[arg(long)]
    forget: Vec<String>,
}

/// Starts `dem-analysis --live` for campaign `name` (its log in `<output>/logs`).
fn start_live_analysis(name: &str, output: &Path, bin_dir: &Path) -> Result<Child> {
    use std::os::unix::process::CommandExt;
    let logs = output.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let log = logs.join(format!("{name}.analysis_live.log"));
    let out = std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
    let err = out.try_clone().context("cloning a log handle")?;
    let bin = bin_dir.join("dem-analysis");
    let mut cmd = Command::new(&bin);
    cmd.args(["--live", name, "--out"])
        .arg(output.join("analysis_live"))
        .args(["--exit-with-parent", "--node-name"])
        .arg(format!("analysis_live_{name}"))
        // its own process group: a Ctrl-C reaches the orchestrator, which ends the results
        .process_group(0)
        .env("IOX2_LOG_LEVEL", "error")
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err);
    dem_bus::parent::name_this_process_as_parent(&mut cmd)
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))
}

/// Waits for `child` up to `timeout` (then kills it); describes how it ended.
fn wait_child(child: &mut Child, timeout: Duration) -> String {
    let deadline = Instant::now() + timeout;
    loop {
        match child.try_wait() {
            Ok(Some(s)) => return s.to_string(),
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            Ok(None) => {
                let _ = child.kill();
                let _ = child.wait();
                return format!("killed after {} s", timeout.as_secs());
            }
            Err(e) => return format!("unknown ({e})"),
        }
    }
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
        result_subscribers: usize::from(args.live_analysis),
        subscriber_wait: Duration::from_secs_f64(args.subscriber_wait.max(0.0)),
    };
    let mut live = if args.live_analysis {
        Some(start_live_analysis(
            &resolved.name,
            &resolved.output,
            &opts.bin_dir,
        )?)
    } else {
        None
    };
    let summary = run_campaign(&resolved, &opts, stop);
    if let Some(child) = &mut live {
        // it ends with the `end` document of run_campaign; after an error there is none:
        // SIGTERM makes it write what arrived
        if summary.is_err() {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
        }
        let status = wait_child(child, Duration::from_secs(600));
        eprintln!(
            "dem-orchestrator: live analysis in {}: {status}",
            resolved.output.join("analysis_live").display()
        );
    }
    let summary = summary?;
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
