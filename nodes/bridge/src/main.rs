//! `dem-bridge`: bridges chosen iceoryx2 topics of a run to ROS 2 (DDS) and back, and emits the
//! `dem_msgs` ROS 2 interface package.

use std::path::PathBuf;

use std::time::Duration;

use anyhow::{Context, Result};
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
    /// A remote sim worker: serve the ROS 2 job service /dem/<name>/jobs and run the jobs on a
    /// local dem-sim --serve + dem-servo (started here), until SIGINT/SIGTERM.
    Worker {
        /// The worker's name (a ROS 2 name token), as in the campaign's `[[run.remote]]`.
        #[arg(long)]
        name: String,
        /// DDS domain (default ROS_DOMAIN_ID, else 0).
        #[arg(long)]
        domain: Option<u16>,
        /// Cache of files by digest, scratch space and logs (default
        /// $TMPDIR/dem_worker_<name>).
        #[arg(long)]
        cache: Option<PathBuf>,
        /// Directory of dem-sim and dem-servo (default: this executable's).
        #[arg(long)]
        bin_dir: Option<PathBuf>,
        /// Engine threads of the simulator (default: the cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Seconds without hearing a link (its heartbeat or a request) after which the running
        /// job is cancelled and its simulator stopped, [0.5, 3600].
        #[arg(long, default_value_t = 5.0)]
        link_deadline_s: f64,
    },
    /// The orchestrator's end of a remote worker (started by dem-orchestrator): serve the
    /// iceoryx2 job service of RUN and carry its jobs to worker NAME over DDS. Exit code 3:
    /// the worker did not answer; 4: the worker was lost.
    Link {
        /// The remote worker's name.
        #[arg(long)]
        worker: String,
        /// The iceoryx2 run id whose /dem/<run>/jobs the link serves.
        #[arg(long)]
        run: String,
        /// DDS domain (default ROS_DOMAIN_ID, else 0).
        #[arg(long)]
        domain: Option<u16>,
        /// Seconds without a heartbeat after which the worker is lost.
        #[arg(long, default_value_t = 3.0)]
        deadline_s: f64,
        /// Seconds to wait for the worker at start.
        #[arg(long, default_value_t = 30.0)]
        connect_s: f64,
        /// The servo of the jobs, JSON {"law","modulus","relax_time","max_rate"}.
        #[arg(long)]
        servo: String,
        /// Stop when the parent process exits.
        #[arg(long)]
        exit_with_parent: bool,
        /// Ask the worker for its simulator's cell_state, events and job_progress and publish
        /// them on the iceoryx2 topics of RUN (the orchestrator passes it when it records).
        #[arg(long)]
        telemetry: bool,
    },
    /// Measure the job round trip to a remote worker: N pings (a job answered at once).
    Ping {
        /// The remote worker's name.
        #[arg(long)]
        worker: String,
        /// DDS domain (default ROS_DOMAIN_ID, else 0).
        #[arg(long)]
        domain: Option<u16>,
        /// Round trips to time.
        #[arg(long, default_value_t = 200)]
        count: usize,
    },
    /// Write the ROS 2 interface package `dem_msgs` (package.xml, CMakeLists.txt, msg/) into DIR.
    EmitMsgs {
        /// Directory that receives `dem_msgs/` (e.g. the `src/` of a colcon workspace).
        dir: PathBuf,
    },
}

fn domain(d: Option<u16>) -> u16 {
    d.or_else(|| std::env::var("ROS_DOMAIN_ID").ok()?.trim().parse().ok())
        .unwrap_or(0)
}

fn check_seconds(field: &str, v: f64, lo: f64, hi: f64) -> Result<Duration> {
    if !(v.is_finite() && v >= lo && v <= hi) {
        anyhow::bail!("--{field} = {v}: allowed [{lo}, {hi}] seconds");
    }
    Ok(Duration::from_secs_f64(v))
}

fn main() -> Result<()> {
    match Args::parse().command {
        Command::Worker {
            name,
            domain: d,
            cache,
            bin_dir,
            threads,
            link_deadline_s,
        } => {
            let link_deadline = check_seconds("link-deadline-s", link_deadline_s, 0.5, 3600.0)?;
            let bin_dir = match bin_dir {
                Some(b) => b,
                None => std::env::current_exe()
                    .context("locating the running executable")?
                    .parent()
                    .map(PathBuf::from)
                    .context("the executable's directory")?,
            };
            let cache =
                cache.unwrap_or_else(|| std::env::temp_dir().join(format!("dem_worker_{name}")));
            let threads = threads
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            dem_bridge::remote::agent::run(dem_bridge::remote::agent::AgentConfig {
                name,
                domain_id: domain(d),
                cache,
                bin_dir,
                threads,
                link_deadline,
            })
        }
        Command::Link {
            worker,
            run,
            domain: d,
            deadline_s,
            connect_s,
            servo,
            exit_with_parent,
            telemetry,
        } => {
            use dem_bridge::remote::link::{self, LINK_LOST, LINK_UNREACHABLE, LinkEnd};
            dem_bridge::remote::parse_servo(&servo).context("--servo")?;
            let cfg = link::LinkConfig {
                worker,
                run,
                domain_id: domain(d),
                deadline: check_seconds("deadline-s", deadline_s, 0.1, 3600.0)?,
                connect: check_seconds("connect-s", connect_s, 0.1, 36000.0)?,
                servo,
                exit_with_parent,
                telemetry,
            };
            match link::run(cfg) {
                Ok(()) => Ok(()),
                Err(e) => {
                    eprintln!("dem-bridge link: {e:#}");
                    let code = match e.downcast_ref::<LinkEnd>() {
                        Some(LinkEnd::Unreachable(..)) => LINK_UNREACHABLE,
                        Some(LinkEnd::Lost(..)) => LINK_LOST,
                        None => 1,
                    };
                    std::process::exit(code)
                }
            }
        }
        Command::Ping {
            worker,
            domain: d,
            count,
        } => {
            use dem_bridge::remote::link::{Link, LinkConfig};
            let stop = std::sync::atomic::AtomicBool::new(false);
            let mut link = Link::new(LinkConfig {
                worker: worker.clone(),
                run: format!("ping_{}", std::process::id()),
                domain_id: domain(d),
                deadline: Duration::from_secs(10),
                connect: Duration::from_secs(30),
                servo: String::new(),
                exit_with_parent: false,
                telemetry: false,
            })?;
            link.connect(&stop)?;
            let mut times = Vec::with_capacity(count);
            for _ in 0..count.max(1) {
                times.push(link.ping(Duration::from_secs(5))?.as_secs_f64() * 1e3);
            }
            times.sort_by(f64::total_cmp);
            let q = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
            println!(
                "{{\"worker\":\"{worker}\",\"round_trips\":{},\"p50_ms\":{:.3},\"p90_ms\":{:.3},\"p99_ms\":{:.3},\"max_ms\":{:.3}}}",
                times.len(),
                q(0.5),
                q(0.9),
                q(0.99),
                q(1.0)
            );
            Ok(())
        }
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
