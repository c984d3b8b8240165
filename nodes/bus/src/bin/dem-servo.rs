//! `dem-servo`: the stress-servo controller node. Answers the simulator's servo inputs in lock
//! step with a law from the `dem-servo` registry, between `--from-step` and `--until-step`
//! (a runtime swap is one servo ending where the next begins). It obeys lifecycle commands on
//! `/dem/<run>/servo_lifecycle` naming its `--node-name`: `deactivate_at_step N` moves its
//! until-step to `N` (refused if boundary `N` was already answered), `shutdown` stops it (this
//! is what `dem servo swap` sends). SIGINT/SIGTERM stop it at the next wait; the simulator then
//! pauses until another servo attaches.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use dem_bus::compose::ServoSettings;
use dem_bus::lockstep::{LockstepConfig, ServoEnd, ServoExit};

#[derive(Parser)]
#[command(about = "Stress-servo controller node (lock step with dem-sim over iceoryx2)")]
struct Args {
    /// Run id (a ROS 2 name token): services are /dem/<run>/...
    #[arg(long)]
    run: String,
    /// Law name in the registry: pi, parrinello_rahman.
    #[arg(long, default_value = "pi")]
    law: String,
    /// Modulus used to tune the gains (force/length).
    #[arg(long)]
    modulus: f64,
    /// Closed-loop time constant (time unit of the scene).
    #[arg(long)]
    relax_time: f64,
    /// Rate cap of stress-controlled components (1/time); default: none.
    #[arg(long)]
    max_rate: Option<f64>,
    /// First control boundary (step) this servo answers.
    #[arg(long, default_value_t = 0)]
    from_step: u64,
    /// Stop before answering this boundary (step): the step of a swap.
    #[arg(long)]
    until_step: Option<u64>,
    /// iceoryx2 node name.
    #[arg(long, default_value = "servo")]
    node_name: String,
    /// Busy-poll before blocking, microseconds.
    #[arg(long, default_value_t = 50)]
    spin_us: u64,
    /// Stop when the process that started this one exits (supervisors that may be killed).
    #[arg(long)]
    exit_with_parent: bool,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let law = ServoSettings {
        law: args.law.clone(),
        modulus: args.modulus,
        relax_time: args.relax_time,
        max_rate: args.max_rate,
    }
    .build()
    .context("--law / --modulus / --relax-time / --max-rate")?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the signal handler")?;
    if args.exit_with_parent {
        dem_bus::parent::stop_when_parent_exits(stop.clone(), "dem-servo");
    }
    let cfg = LockstepConfig {
        spin: Duration::from_micros(args.spin_us),
        ..LockstepConfig::default()
    };
    let mut servo = ServoEnd::new(
        &args.run,
        &args.node_name,
        law,
        args.from_step,
        args.until_step,
        cfg,
    )?;
    eprintln!(
        "dem-servo[{}]: law `{}` serving run `{}` from step {}",
        args.node_name, args.law, args.run, args.from_step
    );
    let exit = servo.serve(&stop)?;
    let why = match exit {
        ServoExit::UntilStep(s) => format!(
            "reached until-step {} at boundary {s}",
            servo.until_step().unwrap_or(s)
        ),
        ServoExit::Stopped if stop.load(Ordering::Relaxed) => "stopped by signal".to_string(),
        ServoExit::Stopped => "stopped by a lifecycle shutdown".to_string(),
    };
    eprintln!(
        "dem-servo[{}]: {why} after {} commands (took over state: {:?})",
        args.node_name, servo.commands, servo.took_over
    );
    Ok(())
}
