//! `dem-bridge`: bridges chosen iceoryx2 topics of a run to ROS 2 (DDS) and back, and emits the
//! `dem_msgs` ROS 2 interface package.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(about = "DDS bridge of the DEM node system (ROS 2 node dem_bridge in /dem/<run>)")]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Bridge the topics of a configuration file until SIGINT/SIGTERM.
    Run {
        /// The bridge's TOML file (topics, directions, rates, QoS).
        #[arg(long)]
        config: PathBuf,
        /// Run id; overrides the file's `run`.
        #[arg(long)]
        run: Option<String>,
    },
    /// Check a configuration file and print what would be bridged.
    Check {
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        run: Option<String>,
    },
    /// Write the ROS 2 interface package `dem_msgs` (package.xml, CMakeLists.txt, msg/) into DIR.
    EmitMsgs {
        /// Directory that receives `dem_msgs/` (e.g. the `src/` of a colcon workspace).
        dir: PathBuf,
    },
}

fn main() -> Result<()> {
    match Args::parse().command {
        Command::Run { config, run } => {
            let cfg = dem_bridge::config::load(&config, run.as_deref())?;
            dem_bridge::bridge::run_until_signalled(cfg)
        }
        Command::Check { config, run } => {
            let cfg = dem_bridge::config::load(&config, run.as_deref())?;
            println!(
                "run {} node {} domain {}",
                cfg.run, cfg.node_name, cfg.domain_id
            );
            for t in &cfg.topics {
                println!(
                    "{:?} {} {} {:?} depth {} {:?} rate {:?}",
                    t.direction,
                    t.ros_name(&cfg.run),
                    t.kind.dds_type_name(),
                    t.reliability,
                    t.depth,
                    t.durability,
                    t.min_interval.map(|i| 1.0 / i.as_secs_f64())
                );
            }
            Ok(())
        }
        Command::EmitMsgs { dir } => {
            let root = dem_msgs::package::write_package(&dir)?;
            println!("{}", root.display());
            Ok(())
        }
    }
}
