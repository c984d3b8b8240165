//! `dem-lab`: the in-process laboratory. Prepares a specimen from a scene file and runs its
//! biaxial compression, writing the loading curve (CSV), the preparation report, a checkpoint
//! of the prepared specimen, the loading-curve figure (SVG) and a summary (JSON) into
//! `<output>/<name>/`.

mod figure;

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use dem_sim::checkpoint;
use dem_sim::programme::{LAB_CHECKPOINT, Lab, Sample, prepare};
use dem_sim::scene::Scene;
use indicatif::{ProgressBar, ProgressStyle};

/// Large arrays on huge pages ([`dem_sim::huge_pages`]).
#[global_allocator]
static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;

#[derive(Parser)]
#[command(about = "Prepare a specimen and run its biaxial test, in-process")]
struct Args {
    /// Scene file (TOML), e.g. launch_scripts/small.toml.
    scene: PathBuf,
    /// Output directory; the run goes to `<output>/<scene name>`.
    #[arg(long, default_value = "runs")]
    output: PathBuf,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Start from this prepared-specimen checkpoint instead of preparing one.
    #[arg(long)]
    from_checkpoint: Option<PathBuf>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build_global()
        .context("starting the thread pool")?;
    let scene = Scene::read(&args.scene)?;
    let dir = args.output.join(&scene.name);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let ckpt = dir.join("prepared.ckpt.json");
    let started = Instant::now();
    let bar = ProgressBar::new_spinner();
    bar.set_style(ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {msg}",
    )?);
    let mut lab: Lab = match &args.from_checkpoint {
        Some(path) => checkpoint::load(path, LAB_CHECKPOINT)?,
        None => {
            bar.set_message(format!(
                "preparing {} disks ({:?})",
                scene.preparation.gas.particles, scene.family
            ));
            let (lab, report) = prepare(&scene.preparation, |stage, step| {
                bar.set_message(format!("preparation: {stage}, step {step}"));
                bar.tick();
            })?;
            std::fs::write(
                dir.join("preparation.json"),
                serde_json::to_string_pretty(&report)?,
            )?;
            checkpoint::save(&ckpt, &lab, LAB_CHECKPOINT)?;
            eprintln!(
                "prepared in {:.1} s: z = {:.3}, z* = {:.3}, rattlers {:.1}%, solid fraction {:.4}, c = {} (limit {:.3})",
                started.elapsed().as_secs_f64(),
                report.coordination.z,
                report.coordination.z_star,
                100.0 * report.coordination.rattler_fraction,
                report.solid_fraction,
                report.c,
                report.c_limit
            );
            lab
        }
    };
    let csv_path = dir.join("loading_curve.csv");
    let mut csv = std::io::BufWriter::new(std::fs::File::create(&csv_path)?);
    writeln!(
        csv,
        "step,time_t0,eps11,eps22,eps12,eps_v,s11_over_P,s22_over_P,s12_over_P,q_over_p,z,z_star,solid_fraction"
    )?;
    let biaxial_start = Instant::now();
    let max = scene.biaxial.max_axial_strain;
    println!(
        "{:>10} {:>10} {:>10} {:>8} {:>7} {:>7} {:>7}",
        "eps22", "eps_v", "q/p", "s22/s11", "z", "z*", "phi"
    );
    let mut rows: Vec<Sample> = Vec::new();
    let result = lab.biaxial(&scene.biaxial, |s| {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.step,
            s.time,
            s.strain[0],
            s.strain[1],
            s.strain[2],
            s.volumetric_strain,
            s.stress[0],
            s.stress[1],
            s.stress[2],
            s.q_over_p,
            s.z,
            s.z_star,
            s.solid_fraction
        );
        bar.set_message(format!(
            "biaxial: eps22 = {:.5} of {max}, q/p = {:.4}",
            s.strain[1], s.q_over_p
        ));
        bar.tick();
        eprintln!(
            "{:>10.6} {:>10.6} {:>10.5} {:>8.4} {:>7.3} {:>7.3} {:>7.4}",
            s.strain[1],
            s.volumetric_strain,
            s.q_over_p,
            s.stress[1] / s.stress[0],
            s.z,
            s.z_star,
            s.solid_fraction
        );
        rows.push(*s);
    });
    csv.flush()?;
    bar.finish_and_clear();
    let curve = result
        .context("biaxial compression (the curve recorded so far is in loading_curve.csv)")?;
    let last = curve.last().copied();
    let figure_path = dir.join("loading_curve.svg");
    figure::loading_curve(
        &figure_path,
        &format!(
            "{} ({:?}, {} disks): biaxial compression, sigma11 = P",
            scene.name,
            scene.family,
            lab.sim.particles.len()
        ),
        &curve,
    )?;
    let summary = serde_json::json!({
        "scene": scene,
        "biaxial_seconds": biaxial_start.elapsed().as_secs_f64(),
        "total_seconds": started.elapsed().as_secs_f64(),
        "samples": curve.len(),
        "final": last,
        "loading_curve": csv_path.file_name().and_then(|f| f.to_str()),
        "figure": figure_path.file_name().and_then(|f| f.to_str()),
        "prepared_checkpoint": ckpt.file_name().and_then(|f| f.to_str()),
    });
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;
    println!(
        "wrote {} ({} samples) and summary.json in {:.1} s",
        csv_path.display(),
        curve.len(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
