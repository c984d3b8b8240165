//! `dem`: the command line of the DEM node system.
//!
//! * `dem launch FILE [--set key=value]... [--dry-run]`: starts the nodes of a launch file as
//!   supervised processes (see [`launch`]);
//! * `dem node list [--run RUN] [--json]`, `dem node cleanup`: the iceoryx2 nodes, alive or
//!   dead, and the removal of what dead ones left behind;
//! * `dem topic list [--run RUN] [--json]`, `dem topic echo TOPIC [--count N] [--json]`,
//!   `dem topic hz TOPIC [--window S]`: the services of the runs, like `ros2 topic`;
//! * `dem servo swap ...`, `dem servo lifecycle ...`: the runtime controller swap (see
//!   [`servo`]).

mod graph;
mod launch;
mod proc;
mod servo;
mod topic;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Result, anyhow};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "dem",
    version,
    about = "Command line of the DEM node system: launch, introspection, servo swap"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start the nodes of a launch file as supervised processes; Ctrl-C stops them all.
    Launch {
        /// The launch file (TOML).
        file: PathBuf,
        /// Override `run`, `grace_s` or a key of the file's [args] table.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Check the file and print the start order and commands, start nothing.
        #[arg(long)]
        dry_run: bool,
    },
    /// iceoryx2 nodes.
    Node {
        #[command(subcommand)]
        cmd: NodeCmd,
    },
    /// Topics (iceoryx2 services under /dem/).
    Topic {
        #[command(subcommand)]
        cmd: TopicCmd,
    },
    /// The stress servo: runtime swap and lifecycle transitions.
    Servo {
        #[command(subcommand)]
        cmd: ServoCmd,
    },
    /// Publish an MCAP log back onto its topics (runs `dem-replay` with these arguments,
    /// e.g. `dem replay run.mcap --run other --topics cell_state --realtime`).
    Replay {
        /// Arguments of dem-replay (see `dem replay -- --help`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// A speed-against-accuracy study (runs `dem-study` with these arguments, e.g.
    /// `dem study launch_scripts/study_small.toml`; fields in docs/study.md).
    Study {
        /// Arguments of dem-study (the study file, `--workers N`, `--check`, `-v`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Record topics of a run to MCAP (runs `dem-recorder` with these arguments, e.g.
    /// `dem record --run demo --out demo.mcap --bag-dir demo_bag`).
    Record {
        /// Arguments of dem-recorder (see `dem record -- --help`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

/// Runs a sibling binary with `args`, passing its exit code through.
fn delegate(exec: &str, args: &[String]) -> Result<i32, String> {
    let path = proc::resolve_exec(exec, std::path::Path::new("."))?;
    let status = std::process::Command::new(&path)
        .args(args)
        .status()
        .map_err(|e| format!("running {}: {e}", path.display()))?;
    Ok(status.code().unwrap_or(1))
}

#[derive(Subcommand)]
enum NodeCmd {
    /// List the iceoryx2 nodes: name, pid, alive/dead, executable and the runs they serve.
    List {
        /// Only nodes registered at services of this run.
        #[arg(long)]
        run: Option<String>,
        /// One JSON array instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Remove the stale resources of dead nodes.
    Cleanup,
}

#[derive(Subcommand)]
enum TopicCmd {
    /// List the services under /dem/ with their payload type and port counts.
    List {
        /// Only this run's services.
        #[arg(long)]
        run: Option<String>,
        /// One JSON array instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Print the messages of a topic, every field.
    Echo {
        /// /dem/<run>/<name>, or <name> with --run.
        topic: String,
        #[arg(long)]
        run: Option<String>,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        /// One JSON object per line instead of YAML-like text.
        #[arg(long)]
        json: bool,
        /// Wait this long for the topic to appear, seconds.
        #[arg(long, default_value_t = 10.0)]
        wait_s: f64,
    },
    /// Print the rate of a topic every second: average, min/max/std of the intervals.
    Hz {
        /// /dem/<run>/<name>, or <name> with --run.
        topic: String,
        #[arg(long)]
        run: Option<String>,
        /// Window of the statistics, seconds.
        #[arg(long, default_value_t = 10.0)]
        window: f64,
        /// Stop after this many reports.
        #[arg(long)]
        reports: Option<u64>,
        /// Wait this long for the topic to appear, seconds.
        #[arg(long, default_value_t = 10.0)]
        wait_s: f64,
    },
}

#[derive(Subcommand)]
enum ServoCmd {
    /// Replace a running servo by a new one at a control boundary.
    ///
    /// Starts `dem-servo --from-step N` with the new law and sends `deactivate_at_step N` to
    /// the old servo. A law of the same kind takes over the handed-over state; a law of a
    /// different kind starts fresh. The simulator records the law change at step N.
    Swap(servo::SwapArgs),
    /// Send a lifecycle transition (deactivate_at_step, shutdown) to a servo.
    Lifecycle(servo::LifecycleArgs),
    /// Change the targets of the running stage at a control boundary (a `SetpointCommand`)
    /// and wait for the simulator's answer.
    Setpoint(servo::SetpointArgs),
}

fn duration(s: f64, what: &str) -> Result<Duration> {
    if s.is_finite() && s >= 0.0 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(anyhow!("{what} = {s}: allowed: finite and >= 0"))
    }
}

fn node_list(run: Option<&str>, json: bool) -> Result<()> {
    if let Some(r) = run {
        dem_msgs::validate_token("run id", r).map_err(|e| anyhow!("--run {r}: {e}"))?;
    }
    let nodes: Vec<graph::NodeInfo> = graph::list_nodes()?
        .into_iter()
        .filter(|n| run.is_none_or(|r| n.runs.iter().any(|x| x == r)))
        .collect();
    if json {
        println!("{}", serde_json::to_string(&nodes)?);
        return Ok(());
    }
    if nodes.is_empty() {
        println!(
            "no iceoryx2 nodes{}",
            run.map(|r| format!(" of run `{r}`")).unwrap_or_default()
        );
        return Ok(());
    }
    let width = nodes.iter().map(|n| n.name.len()).max().unwrap_or(4).max(4);
    println!(
        "{:<width$}  {:>8}  {:<12}  {:<16}  RUNS",
        "NAME", "PID", "STATE", "EXECUTABLE"
    );
    for n in &nodes {
        println!(
            "{:<width$}  {:>8}  {:<12}  {:<16}  {}",
            n.name,
            n.pid.map_or_else(|| "?".to_string(), |p| p.to_string()),
            n.state,
            n.executable,
            n.runs.join(",")
        );
    }
    Ok(())
}

fn run(cli: Cli) -> Result<i32> {
    match cli.cmd {
        Cmd::Launch { file, set, dry_run } => launch::launch(&file, &set, dry_run),
        Cmd::Node { cmd } => match cmd {
            NodeCmd::List { run, json } => node_list(run.as_deref(), json).map(|()| 0),
            NodeCmd::Cleanup => {
                graph::quiet_logs();
                let s = graph::sweep_dead_nodes()?;
                for (name, pid) in &s.cleaned {
                    println!("cleaned dead node `{name}` (pid {pid:?})");
                }
                for (name, pid, e) in &s.failed {
                    println!("could not clean dead node `{name}` (pid {pid:?}): {e}");
                }
                println!(
                    "{} dead nodes cleaned, {} failed",
                    s.cleaned.len(),
                    s.failed.len()
                );
                Ok(i32::from(!s.failed.is_empty()))
            }
        },
        Cmd::Topic { cmd } => match cmd {
            TopicCmd::List { run, json } => topic::list(run.as_deref(), json).map(|()| 0),
            TopicCmd::Echo {
                topic,
                run,
                count,
                json,
                wait_s,
            } => topic::echo(
                &topic,
                run.as_deref(),
                count,
                json,
                duration(wait_s, "--wait-s")?,
            )
            .map(|()| 0),
            TopicCmd::Hz {
                topic,
                run,
                window,
                reports,
                wait_s,
            } => {
                let window = duration(window, "--window")?;
                if window.is_zero() {
                    return Err(anyhow!("--window must be > 0"));
                }
                topic::hz(
                    &topic,
                    run.as_deref(),
                    window,
                    reports,
                    duration(wait_s, "--wait-s")?,
                )
                .map(|()| 0)
            }
        },
        Cmd::Servo { cmd } => match cmd {
            ServoCmd::Swap(a) => servo::swap(&a),
            ServoCmd::Lifecycle(a) => servo::lifecycle(&a).map(|()| 0),
            ServoCmd::Setpoint(a) => servo::setpoint(&a).map(|()| 0),
        },
        Cmd::Replay { args } => delegate("dem-replay", &args).map_err(|e| anyhow!(e)),
        Cmd::Record { args } => delegate("dem-recorder", &args).map_err(|e| anyhow!(e)),
        Cmd::Study { args } => delegate("dem-study", &args).map_err(|e| anyhow!(e)),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // iceoryx2 without a config file warns on every use; IOX2_LOG_LEVEL still applies
    graph::quiet_logs();
    match run(cli) {
        Ok(code) => ExitCode::from(u8::try_from(code).unwrap_or(1)),
        Err(e) => {
            eprintln!("dem: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
