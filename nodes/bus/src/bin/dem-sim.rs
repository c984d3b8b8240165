//! `dem-sim`: the simulator node. Loads a lab checkpoint, runs a loading stage in lock step
//! with a `dem-servo` process over iceoryx2 (pausing while no servo is attached), and writes
//! the final checkpoint and the boundary-by-boundary trajectory. The last line of stdout is a
//! JSON summary. SIGINT/SIGTERM stop the run at the next control boundary; the checkpoint and
//! the trajectory up to there are still written (nothing computed is lost).

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use dem_bus::lockstep::{LockstepConfig, SimEnd};
use dem_servo::{ComponentMode, Targets};
use dem_sim::checkpoint;
use dem_sim::programme::{LAB_CHECKPOINT, Lab};

#[derive(Parser)]
#[command(about = "Simulator node (lock step with dem-servo over iceoryx2)")]
struct Args {
    /// Run id (a ROS 2 name token): services are /dem/<run>/...
    #[arg(long)]
    run: String,
    /// Lab checkpoint to start from.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Targets of the stage, `mode:value` for 11, 22, 12 with mode `stress` (force/length) or
    /// `rate` (strain rate, 1/time, compression positive); default: those of the checkpoint.
    #[arg(long)]
    targets: Option<String>,
    /// Control periods to run.
    #[arg(long)]
    periods: u64,
    /// Final checkpoint.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Trajectory CSV: step and the exact bits of the stress and the commanded strain rate.
    #[arg(long)]
    trajectory: Option<PathBuf>,
    /// Give up after waiting this many seconds for a servo (default: wait for ever).
    #[arg(long)]
    max_pause_s: Option<f64>,
    /// Busy-poll before blocking, microseconds.
    #[arg(long, default_value_t = 50)]
    spin_us: u64,
    /// iceoryx2 node name.
    #[arg(long, default_value = "sim")]
    node_name: String,
    /// Refresh the network diagnostics of the published cell state (rattlers, unbalanced
    /// forces, coordination: a pass over the contacts) every this many periods; 0: never.
    #[arg(long, default_value_t = 10)]
    diagnostics_every: u64,
}

fn parse_targets(text: &str) -> Result<Targets> {
    let parts: Vec<&str> = text.split(',').collect();
    if parts.len() != 3 {
        bail!("--targets `{text}`: needs three `mode:value` entries (11, 22, 12)");
    }
    let mut t = Targets::default();
    for (k, p) in parts.iter().enumerate() {
        let (mode, value) = p.split_once(':').with_context(|| {
            format!("--targets entry `{p}`: expected `stress:VALUE` or `rate:VALUE`")
        })?;
        let v: f64 = value
            .parse()
            .with_context(|| format!("--targets entry `{p}`: `{value}` is not a number"))?;
        if !v.is_finite() {
            bail!("--targets entry `{p}`: value must be finite");
        }
        t.modes[k] = match mode {
            "stress" => ComponentMode::Stress(v),
            "rate" => ComponentMode::StrainRate(v),
            other => bail!("--targets entry `{p}`: mode `{other}`, allowed `stress` or `rate`"),
        };
    }
    Ok(t)
}

fn hex3(v: [f64; 3]) -> String {
    v.iter()
        .map(|x| format!("{:016x}", x.to_bits()))
        .collect::<Vec<_>>()
        .join(",")
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut lab: Lab = checkpoint::load(&args.checkpoint, LAB_CHECKPOINT)?;
    if let Some(t) = &args.targets {
        lab.targets = parse_targets(t)?;
    }
    let cfg = LockstepConfig {
        spin: Duration::from_micros(args.spin_us),
        max_pause: args.max_pause_s.map(Duration::from_secs_f64),
        ..LockstepConfig::default()
    };
    let mut link = SimEnd::new(&args.run, &args.node_name, cfg)?;
    let state_node = dem_bus::ports::node(&format!("{}_state", args.node_name))?;
    let cell_pub = dem_bus::ports::pubsub::<dem_msgs::CellState>(
        &state_node,
        &args.run,
        dem_msgs::topics::CELL_STATE,
    )?
    .publisher_builder()
    .create()
    .context("creating the cell_state publisher")?;
    let mut net = dem_bus::state::NetworkDiagnostics::measure(&mut lab)?;
    link.set_handover(lab.servo.name(), lab.servo.state());
    let mut traj = match &args.trajectory {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    if let Some(w) = traj.as_mut() {
        writeln!(w, "step,stress_bits,strain_rate_bits")?;
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed))
        .context("installing the signal handler")?;
    let start = std::time::Instant::now();
    let mut done = 0u64;
    for _ in 0..args.periods {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            eprintln!(
                "dem-sim: stopped by signal at step {} after {done} periods",
                lab.sim.step
            );
            break;
        }
        let mut rate = [0.0; 3];
        let step = lab.sim.step;
        let stress = lab.control_step_with(|targets, obs| {
            rate = link
                .exchange(targets, obs)
                .map_err(|e| dem_sim::SimError::invalid("lock step", step, e.to_string()))?;
            Ok(rate)
        })?;
        if let Some(w) = traj.as_mut() {
            writeln!(w, "{step},{},{}", hex3(stress), hex3(rate))?;
        }
        done += 1;
        if args.diagnostics_every > 0 && done.is_multiple_of(args.diagnostics_every) {
            net = dem_bus::state::NetworkDiagnostics::measure(&mut lab)?;
        }
        // the stress of the new boundary is computed (and cached) by the next control step
        // anyway; publishing the state of the boundary just reached costs one message
        let boundary_stress = lab.stress()?;
        match dem_bus::state::cell_state(&lab, boundary_stress, &net) {
            Ok(msg) => {
                cell_pub.send_copy(msg).context("publishing cell_state")?;
            }
            Err(e) => eprintln!(
                "dem-sim: cell_state not published at step {}: {e}",
                lab.sim.step
            ),
        }
    }
    if let Some(mut w) = traj {
        w.flush()?;
    }
    if let Some(out) = &args.out {
        checkpoint::save(out, &lab, LAB_CHECKPOINT)?;
    }
    let summary = serde_json::json!({
        "run": args.run,
        "steps": lab.sim.step,
        "periods": done,
        "interrupted": done < args.periods,
        "seconds": start.elapsed().as_secs_f64(),
        "digest": checkpoint::digest(&lab.sim),
        "events": link.log.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>(),
        "last_law": link.last_law().map(|(l, _)| l.clone()),
    });
    println!("{summary}");
    Ok(())
}
