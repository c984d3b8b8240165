//! `dem-rigidity --network FILE --out DIR`: where the stiffness matrix of a contact network
//! becomes singular. Sweeps one knob that lowers the network's rigidity,
//! `stiffness.kt_ratio` (`K_T/K_N`, default 1 down to 1e-12 and 0) or
//! `stiffness.removed_fraction` (weakest contacts removed, default 0 to 0.3), analyses the
//! stiffness at every setting and writes `<stem>.json`, `<stem>.csv`, `<stem>.svg` and
//! `<stem>.png` into DIR (stem `stiffness_kt_ratio` or `stiffness_removed_fraction`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use dem_analysis::StiffnessOptions;
use dem_analysis::input::read_network;
use dem_analysis::rigidity::{RigidityKnob, RigiditySweep};
use dem_study::rigidity;

/// Large arrays on huge pages ([`dem_sim::huge_pages`]).
#[global_allocator]
static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;

/// Where the stiffness matrix becomes singular: floppy modes, lowest eigenvalues and moduli
/// of a network against K_T/K_N or the fraction of contacts removed.
#[derive(Parser, Debug)]
#[command(version, allow_negative_numbers = true)]
struct Args {
    /// The network snapshot (JSON, e.g. `points/point_p1.network.json` of a run directory).
    #[arg(long)]
    network: PathBuf,
    /// Output directory (created).
    #[arg(long)]
    out: PathBuf,
    /// The knob swept: `stiffness.kt_ratio` or `stiffness.removed_fraction`.
    #[arg(long, default_value = "stiffness.kt_ratio")]
    knob: String,
    /// The knob's values, comma separated (default: see the command's description).
    #[arg(long, value_delimiter = ',')]
    values: Option<Vec<f64>>,
    /// K_T/K_N while the removed fraction is swept (default: the network's own), 0..=1e3.
    #[arg(long)]
    kt_ratio: Option<f64>,
    /// Fraction of contacts removed while K_T/K_N is swept, 0 <= f < 1.
    #[arg(long, default_value_t = 0.0)]
    removed_fraction: f64,
    /// Rattler threshold `stiffness.min_contacts`, 1..=16.
    #[arg(long, default_value_t = 2)]
    min_contacts: usize,
    /// `stiffness.floppy_tolerance`: a mode is floppy below this generalised eigenvalue,
    /// in (0, 1).
    #[arg(long, default_value_t = 1e-9)]
    floppy_tolerance: f64,
    /// Name in the chart's title (default: the file's stem).
    #[arg(long)]
    name: Option<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let knob = RigidityKnob::from_name(&args.knob).context("--knob")?;
    let net = read_network(&args.network).map_err(anyhow::Error::msg)?;
    let sweep = RigiditySweep {
        knob,
        values: args
            .values
            .clone()
            .unwrap_or_else(|| rigidity::default_values(knob)),
        kt_ratio: args.kt_ratio,
        removed_fraction: args.removed_fraction,
        options: StiffnessOptions {
            min_contacts: args.min_contacts,
            floppy_tolerance: args.floppy_tolerance,
            regularisation: StiffnessOptions::default()
                .regularisation
                .min(1e-3 * args.floppy_tolerance),
            ..StiffnessOptions::default()
        },
    };
    let name = args.name.clone().unwrap_or_else(|| {
        args.network
            .file_stem()
            .map_or("network".to_string(), |s| s.to_string_lossy().into_owned())
    });
    let run = rigidity::run(&name, &net, &sweep)?;
    for p in &run.points {
        println!(
            "{} = {}: z* {:.3}, floppy {}, smallest eigenvalue {}, {}",
            knob.name(),
            rigidity::value_text(p.value),
            p.z_star,
            p.floppy_modes.map_or("-".to_string(), |f| f.to_string()),
            p.smallest_eigenvalue
                .map_or("-".to_string(), |l| format!("{l:.3e}")),
            if p.stopped_floppy() {
                "stopped: FloppyModes".to_string()
            } else if let Some(e) = &p.stopped {
                format!("stopped: {e}")
            } else {
                "rigid".to_string()
            }
        );
    }
    for f in rigidity::write_outputs(&run, &args.out)? {
        println!("  {}", f.display());
    }
    Ok(())
}
