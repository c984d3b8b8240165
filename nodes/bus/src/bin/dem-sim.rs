//! `dem-sim`: the simulator node. Loads a lab checkpoint, runs a loading stage in lock step
//! with a `dem-servo` process over iceoryx2 (pausing while no servo is attached), and writes
//! the final checkpoint and the boundary-by-boundary trajectory. The last line of stdout is a
//! JSON summary. SIGINT/SIGTERM stop the run at the next control boundary; the checkpoint and
//! the trajectory up to there are still written (nothing computed is lost).
//!
//! With `--compose-servo` (composition mode) the servo law runs in this process instead, built
//! from the `--servo-*` settings, with the same arithmetic and handover rule as a `dem-servo`
//! process (bit-identical results, no lock-step round trip).
//!
//! With `--serve` the node instead answers jobs ([`dem_bus::jobs::Job`]) on the
//! request-response service `/dem/<run>/jobs` until a `shutdown` job or a signal.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use dem_bus::compose::{ComposedServo, ServoLink, ServoSettings};
use dem_bus::jobs::Job;
use dem_bus::lockstep::{LockstepConfig, SimEnd};
use dem_bus::ports::Svc;
use dem_bus::state::NetworkDiagnostics;
use dem_msgs::{Header, JobStatus};
use dem_servo::Targets;
use dem_sim::checkpoint;
use dem_sim::programme::{LAB_CHECKPOINT, Lab};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::Node;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

/// Large arrays on huge pages ([`dem_sim::huge_pages`]).
#[global_allocator]
static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;

#[derive(Parser)]
#[command(about = "Simulator node (lock step with dem-servo over iceoryx2)")]
struct Args {
    /// Run id (a ROS 2 name token): services are /dem/<run>/...
    #[arg(long)]
    run: String,
    /// Lab checkpoint to start from (optional with --serve).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Targets of the stage, `mode:value` for 11, 22, 12 with mode `stress` (force/length) or
    /// `rate` (strain rate, 1/time, compression positive); default: those of the checkpoint.
    #[arg(long)]
    targets: Option<String>,
    /// Control periods to run (required without --serve).
    #[arg(long)]
    periods: Option<u64>,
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
    /// While nobody subscribes to `cell_state`, neither the message nor its diagnostics are
    /// built (the topic keeps no history).
    #[arg(long, default_value_t = 10)]
    diagnostics_every: u64,
    /// Publish the particle and contact snapshots every this many control periods of a stage
    /// (0: only on a `publish_snapshot` job and at investigation points). Built only while
    /// someone subscribes (a recorder given the `particles,contacts` topics, a viewer).
    #[arg(long, default_value_t = 0)]
    snapshot_every: u64,
    /// Serve jobs on /dem/<run>/jobs instead of running one stage.
    #[arg(long)]
    serve: bool,
    /// How the engine's step uses the pool's threads (RAYON_NUM_THREADS) when there are
    /// several: `team` (a persistent team kept spinning between the step's passes) or `rayon`
    /// (the pool itself). Same bits either way.
    #[arg(long, default_value = "team", value_parser = ["team", "rayon"])]
    parallel: String,
    /// With `--parallel team` and several threads: bind the team's threads to cores, member
    /// `t` to core `t mod cores` and the node's own thread to the first (for a node that has
    /// the machine to itself; two workers on one machine should not both pin). Same bits.
    #[arg(long)]
    pin_threads: bool,
    /// Stop when the process that started this one exits (supervisors that may be killed).
    #[arg(long)]
    exit_with_parent: bool,
    /// Composition mode: run the servo law in this process (no `dem-servo` process and no
    /// lock-step traffic; bit-identical to a `dem-servo` with the same `--servo-*` settings).
    #[arg(long)]
    compose_servo: bool,
    /// Composition mode: law name in the registry (pi, parrinello_rahman).
    #[arg(long, default_value = "pi", requires = "compose_servo")]
    servo_law: String,
    /// Composition mode: modulus the gains are tuned for (force/length, > 0).
    #[arg(long, requires = "compose_servo")]
    servo_modulus: Option<f64>,
    /// Composition mode: closed-loop time constant (time unit of the scene, > 0).
    #[arg(long, requires = "compose_servo")]
    servo_relax_time: Option<f64>,
    /// Composition mode: rate cap of stress-controlled components (1/time, > 0).
    #[arg(long, requires = "compose_servo")]
    servo_max_rate: Option<f64>,
}

fn hex3(v: [f64; 3]) -> String {
    v.iter()
        .map(|x| format!("{:016x}", x.to_bits()))
        .collect::<Vec<_>>()
        .join(",")
}

type Traj = std::io::BufWriter<std::fs::File>;

/// What the per-period loop needs, shared by the one-stage and the serve modes.
struct Stage {
    link: ServoLink,
    cell_pub: Publisher<Svc, dem_msgs::CellState, ()>,
    /// The `cell_state` service, to see whether anyone subscribes.
    cell_service: PortFactory<Svc, dem_msgs::CellState, ()>,
    net: NetworkDiagnostics,
    /// A refresh of `net` was skipped because nobody subscribed to `cell_state`.
    net_stale: bool,
    diagnostics_every: u64,
    stop: Arc<AtomicBool>,
    /// The snapshot publishers, created at the start with `--snapshot-every`, else by the
    /// first `publish_snapshot` job.
    snapshots: Option<dem_bus::snapshot::SnapshotPublishers>,
    /// Periodic snapshots every this many periods of a stage (0: none).
    snapshot_every: u64,
    /// Periodic snapshots sent so far.
    snapshots_sent: u64,
    /// Set-point changes of the running stage (`/dem/<run>/setpoint`).
    setpoints: dem_bus::setpoint::Setpoints,
    /// The event publisher of a composed simulator (over the lock step, its link's is used).
    own_events: Option<Publisher<Svc, dem_msgs::Event, ()>>,
    /// Progress of the job being served (`JobProgress` on `job_progress`).
    progress_pub: Publisher<Svc, dem_msgs::JobProgress, ()>,
    /// The job being served, if any: its stage reports progress.
    current_job: Option<u64>,
    /// `--parallel`: how the engine of a loaded lab uses the pool's threads.
    parallel: String,
    /// `--pin-threads`: whether that team is bound to cores.
    pin_threads: bool,
}

/// How a run of periods ended.
struct StageEnd {
    done: u64,
    interrupted: bool,
    ratio_reached: bool,
}

impl Stage {
    /// Runs up to `periods` control periods in lock step with the servo, publishing the cell
    /// state at every boundary; stops early on a signal or once `s22 >= ratio * s11`.
    fn run(
        &mut self,
        lab: &mut Lab,
        periods: u64,
        mut traj: Option<&mut Traj>,
        stop_stress_ratio: Option<f64>,
    ) -> Result<StageEnd> {
        let mut done = 0u64;
        let mut interrupted = false;
        let mut ratio_reached = false;
        // about a hundred progress reports per stage
        let report_every = (periods / 100).max(1);
        for _ in 0..periods {
            if self.stop.load(Ordering::Relaxed) {
                eprintln!(
                    "dem-sim: stopped by signal at step {} after {done} periods",
                    lab.sim.step
                );
                interrupted = true;
                break;
            }
            self.apply_setpoints(lab, true, "stage")?;
            let mut rate = [0.0; 3];
            let step = lab.sim.step;
            let link = &mut self.link;
            let stress = lab.control_step_with(|targets, obs| {
                rate = link
                    .exchange(targets, obs)
                    .map_err(|e| dem_sim::SimError::invalid("lock step", step, e.to_string()))?;
                Ok(rate)
            })?;
            if let Some((law, state)) = self.link.last_law()
                && law == lab.servo.name()
            {
                lab.servo.set_state(*state);
            }
            if let Some(w) = traj.as_deref_mut() {
                writeln!(w, "{step},{},{}", hex3(stress), hex3(rate))?;
            }
            done += 1;
            let monitored = self.monitored();
            self.refresh_diagnostics(lab, done, monitored)?;
            // the stress of the new boundary is computed (and cached) by the next control step
            // anyway; publishing the state of the boundary just reached costs one message
            let boundary_stress = lab.stress()?;
            if monitored {
                match dem_bus::state::cell_state(lab, boundary_stress, &self.net) {
                    Ok(msg) => {
                        self.cell_pub
                            .send_copy(msg)
                            .context("publishing cell_state")?;
                    }
                    Err(e) => eprintln!(
                        "dem-sim: cell_state not published at step {}: {e}",
                        lab.sim.step
                    ),
                }
            }
            self.periodic_snapshot(lab, done);
            if let Some(job) = self.current_job
                && (done.is_multiple_of(report_every) || done == periods)
            {
                self.report(job, lab, done, periods);
            }
            if let Some(r) = stop_stress_ratio
                && boundary_stress[1] >= r * boundary_stress[0]
            {
                ratio_reached = true;
                break;
            }
        }
        let dropped = self.setpoints.drop_pending("the stage ended");
        self.answer_setpoints(lab, &dropped);
        Ok(StageEnd {
            done,
            interrupted,
            ratio_reached,
        })
    }

    /// Reads the set-point commands at the boundary `lab` is at and applies the due ones to
    /// its targets when the stage takes set-points (`accepting`), else refuses them.
    fn apply_setpoints(&mut self, lab: &mut Lab, accepting: bool, stage: &str) -> Result<()> {
        let answers =
            self.setpoints
                .at_boundary(lab.sim.step, accepting, stage, &mut lab.targets)?;
        self.answer_setpoints(lab, &answers);
        Ok(())
    }

    /// Logs and publishes the answers to set-point commands (best effort).
    fn answer_setpoints(&mut self, lab: &Lab, answers: &[dem_bus::setpoint::SetpointAnswer]) {
        use dem_bus::setpoint::SetpointAnswer;
        use dem_msgs::{SetpointCommand, Severity};
        for a in answers {
            let (severity, code, text) = match a {
                SetpointAnswer::Applied {
                    sequence,
                    step,
                    targets,
                } => (
                    Severity::Info,
                    SetpointCommand::EVENT_APPLIED,
                    format!("setpoint {sequence} applied at step {step}: {targets:?}"),
                ),
                SetpointAnswer::Refused { sequence, reason } => (
                    Severity::Warn,
                    SetpointCommand::EVENT_REFUSED,
                    format!("setpoint {sequence} refused: {reason}"),
                ),
            };
            eprintln!("dem-sim: {text}");
            let (step, time) = (lab.sim.step, lab.sim.time);
            if !self.link.event(severity, code, step, time, &text)
                && let Some(p) = &self.own_events
                && let Ok(e) = dem_msgs::Event::new(Header::now(step, time), severity, code, &text)
            {
                let _ = p.send_copy(e);
            }
        }
    }

    /// Publishes the progress of `job` (best effort: monitoring must not stop the run).
    fn report(&self, job: u64, lab: &Lab, done: u64, periods: u64) {
        let mut p = dem_msgs::JobProgress {
            job_id: job,
            header: dem_msgs::Header::now(lab.sim.step, lab.sim.time),
            fraction: done as f64 / periods.max(1) as f64,
            steps_done: done * lab.control_period,
            ..Default::default()
        };
        let _ = p.set_message(&format!("run_stage: {done} of {periods} control periods"));
        if p.validate().is_ok() {
            let _ = self.progress_pub.send_copy(p);
        }
    }

    /// Publishes the snapshots after `periods` periods of a stage when they are due and
    /// someone subscribes (best effort: monitoring must not stop the run).
    fn periodic_snapshot(&mut self, lab: &Lab, periods: u64) {
        if self.snapshot_every == 0 || !periods.is_multiple_of(self.snapshot_every) {
            return;
        }
        if let Some(p) = &self.snapshots {
            match p.publish_if_subscribed(&lab.sim) {
                Ok(Some(_)) => self.snapshots_sent += 1,
                Ok(None) => {}
                Err(e) => eprintln!(
                    "dem-sim: snapshot at step {} not published: {e:#}",
                    lab.sim.step
                ),
            }
        }
    }

    /// Whether anyone subscribes to `cell_state` now. The topic keeps no history, so while
    /// nobody does, the message and its network diagnostics are not even built.
    fn monitored(&self) -> bool {
        self.cell_service.dynamic_config().number_of_subscribers() > 0
    }

    /// Refreshes the network diagnostics every `diagnostics_every` periods (`periods` done so
    /// far) while `monitored`; a refresh skipped for want of a subscriber is made up at the
    /// first monitored period.
    fn refresh_diagnostics(&mut self, lab: &mut Lab, periods: u64, monitored: bool) -> Result<()> {
        let every = self.diagnostics_every;
        if every == 0 || !(periods.is_multiple_of(every) || self.net_stale) {
            return Ok(());
        }
        if monitored {
            self.net = NetworkDiagnostics::measure(lab)?;
            self.net_stale = false;
        } else {
            self.net_stale = true;
        }
        Ok(())
    }

    /// Makes `lab` the lab of the stage: hands its servo state over and measures its network.
    fn adopt(&mut self, lab: &mut Lab) -> Result<()> {
        self.net = NetworkDiagnostics::measure(lab)?;
        self.net_stale = false;
        self.link.set_handover(lab.servo.name(), lab.servo.state());
        Ok(())
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    // The whole node runs on a thread of the engine's pool (RAYON_NUM_THREADS threads): the
    // engine's parallel passes then start on a pool thread, and with one thread they run
    // inline. Called from outside the pool, every pass (several per step) would be handed to a
    // pool thread and waited for, a wake-up per pass: measured, that doubled the time of a
    // 5600-disk probe on one thread and cost a fifth of it in system time.
    let pool = rayon::ThreadPoolBuilder::new()
        .thread_name(|k| format!("dem-sim-{k}"))
        .build()
        .context("starting the engine's thread pool")?;
    pool.install(move || node(args))
}

/// Gives `lab`'s engine a thread team of the pool's size with `--parallel team` and more than
/// one thread.
fn use_threads(lab: &mut Lab, parallel: &str, pin: bool) -> Result<()> {
    if pin && parallel != "team" {
        bail!("--pin-threads binds the threads of a team: it needs --parallel team");
    }
    let threads = if parallel == "team" {
        rayon::current_num_threads()
    } else {
        1
    };
    if pin {
        lab.engine_mut()
            .use_pinned_team(threads)
            .context("--parallel team --pin-threads")
    } else {
        lab.engine_mut()
            .use_team(threads)
            .context("--parallel team")
    }
}

/// The node, on a thread of the engine's pool.
fn node(args: Args) -> Result<()> {
    if !args.serve && (args.checkpoint.is_none() || args.periods.is_none()) {
        bail!("--checkpoint and --periods are required (unless --serve)");
    }
    let mut lab: Option<Lab> = match &args.checkpoint {
        Some(p) => Some(checkpoint::load(p, LAB_CHECKPOINT)?),
        None => None,
    };
    if let Some(l) = lab.as_mut() {
        use_threads(l, &args.parallel, args.pin_threads)?;
    }
    if let (Some(t), Some(l)) = (&args.targets, lab.as_mut()) {
        l.targets = dem_bus::convert::parse_targets(t).context("--targets")?;
    }
    let cfg = LockstepConfig {
        spin: Duration::from_micros(args.spin_us),
        max_pause: args.max_pause_s.map(Duration::from_secs_f64),
        ..LockstepConfig::default()
    };
    let link = if args.compose_servo {
        let settings = ServoSettings {
            law: args.servo_law.clone(),
            modulus: args
                .servo_modulus
                .context("--compose-servo needs --servo-modulus (force/length, > 0)")?,
            relax_time: args
                .servo_relax_time
                .context("--compose-servo needs --servo-relax-time (time, > 0)")?,
            max_rate: args.servo_max_rate,
        };
        let law = settings.build().context("--servo-law / --servo-*")?;
        eprintln!(
            "dem-sim: composition mode, servo law `{}` in this process",
            law.name()
        );
        ServoLink::Composed(ComposedServo::new(law))
    } else {
        ServoLink::Bus(Box::new(SimEnd::new(&args.run, &args.node_name, cfg)?))
    };
    let state_node = dem_bus::ports::node(&format!("{}_state", args.node_name))?;
    let cell_service = dem_bus::ports::pubsub::<dem_msgs::CellState>(
        &state_node,
        &args.run,
        dem_msgs::topics::CELL_STATE,
    )?;
    let cell_pub = cell_service
        .publisher_builder()
        .create()
        .context("creating the cell_state publisher")?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the signal handler")?;
    if args.exit_with_parent {
        dem_bus::parent::stop_when_parent_exits(stop.clone(), "dem-sim");
    }
    let progress_pub = dem_bus::ports::pubsub::<dem_msgs::JobProgress>(
        &state_node,
        &args.run,
        dem_msgs::topics::JOB_PROGRESS,
    )?
    .publisher_builder()
    .create()
    .context("creating the job_progress publisher")?;
    // a composed simulator has no lock step whose event publisher it could use
    let own_events = if link.is_composed() {
        Some(
            dem_bus::ports::pubsub::<dem_msgs::Event>(
                &state_node,
                &args.run,
                dem_msgs::topics::EVENTS,
            )?
            .publisher_builder()
            .create()
            .context("creating the events publisher")?,
        )
    } else {
        None
    };
    let mut stage = Stage {
        progress_pub,
        current_job: None,
        link,
        cell_pub,
        cell_service,
        net: NetworkDiagnostics::default(),
        net_stale: false,
        diagnostics_every: args.diagnostics_every,
        stop,
        snapshots: None,
        snapshot_every: args.snapshot_every,
        snapshots_sent: 0,
        setpoints: dem_bus::setpoint::Setpoints::new(&state_node, &args.run)?,
        own_events,
        parallel: args.parallel.clone(),
        pin_threads: args.pin_threads,
    };
    if args.snapshot_every > 0 {
        // sized for the checkpoint if there is one; the slices grow by powers of two
        let (n, c) = lab.as_ref().map_or((1, 1), |l| {
            (l.sim.particles.s.len(), l.sim.neighbors.contacts())
        });
        stage.snapshots = Some(dem_bus::snapshot::SnapshotPublishers::new(
            &state_node,
            &args.run,
            n,
            c,
        )?);
    }
    if let Some(l) = lab.as_mut() {
        stage.adopt(l)?;
    }
    match (args.serve, lab, args.periods) {
        (true, lab, _) => serve(&args, &state_node, &mut stage, lab),
        (false, Some(lab), Some(periods)) => one_stage(&args, &mut stage, lab, periods),
        _ => bail!("--checkpoint and --periods are required (unless --serve)"),
    }
}

/// The one-stage mode: run `periods`, write the checkpoint and the trajectory, print a summary.
fn one_stage(args: &Args, stage: &mut Stage, mut lab: Lab, periods: u64) -> Result<()> {
    let mut traj = match &args.trajectory {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    if let Some(w) = traj.as_mut() {
        writeln!(w, "step,stress_bits,strain_rate_bits")?;
    }
    let start = std::time::Instant::now();
    let end = stage.run(&mut lab, periods, traj.as_mut(), None)?;
    if let Some(mut w) = traj {
        w.flush()?;
    }
    if let Some(out) = &args.out {
        checkpoint::save(out, &lab, LAB_CHECKPOINT)?;
    }
    let summary = serde_json::json!({
        "run": args.run,
        "steps": lab.sim.step,
        "periods": end.done,
        "interrupted": end.done < periods,
        "seconds": start.elapsed().as_secs_f64(),
        "digest": checkpoint::digest(&lab.sim),
        "events": stage.link.events().iter().map(|e| format!("{e:?}")).collect::<Vec<_>>(),
        "composed_servo": stage.link.is_composed(),
        "snapshots_published": stage.snapshots_sent,
        "setpoints": stage.setpoints.log.iter().map(|a| format!("{a:?}")).collect::<Vec<_>>(),
        "last_law": stage.link.last_law().map(|(l, _)| l.clone()),
    });
    println!("{summary}");
    Ok(())
}

/// The lock step as the controller of a lab stage run by a job: each boundary is exchanged
/// with the servo, the cell state is published, progress is reported, and a signal stops the
/// stage at a boundary. The lab's servo state follows the servo's after every period, so a
/// checkpoint written during or after the stage hands the right state to the next servo.
struct LinkCtl<'a> {
    stage: &'a mut Stage,
    job: u64,
    label: &'static str,
    start_step: u64,
    budget_steps: u64,
    periods: u64,
}

impl<'a> LinkCtl<'a> {
    fn new(stage: &'a mut Stage, lab: &Lab, job: u64, label: &'static str, budget: u64) -> Self {
        LinkCtl {
            stage,
            job,
            label,
            start_step: lab.sim.step,
            budget_steps: budget.max(1),
            periods: 0,
        }
    }
}

impl dem_sim::programme::Controller for LinkCtl<'_> {
    fn command(
        &mut self,
        targets: &Targets,
        obs: &dem_servo::Observation,
    ) -> dem_sim::SimResult<[f64; 3]> {
        if self.stage.stop.load(Ordering::Relaxed) {
            return Err(dem_sim::SimError::Interrupted {
                step: obs.step,
                reason: "signal received".into(),
            });
        }
        self.stage
            .link
            .exchange(targets, obs)
            .map_err(|e| dem_sim::SimError::Interrupted {
                step: obs.step,
                reason: format!("lock step: {e:#}"),
            })
    }

    fn set_integral_factor(&mut self, factor: f64) -> dem_sim::SimResult<()> {
        match &mut self.stage.link {
            ServoLink::Composed(servo) => servo.set_integral_factor(factor).map_err(|e| {
                dem_sim::SimError::invalid("probes.integral_factor", factor, format!("{e:#}"))
            }),
            ServoLink::Bus(_) if factor == 1.0 => Ok(()),
            ServoLink::Bus(_) => Err(dem_sim::SimError::invalid(
                "probes.integral_factor",
                factor,
                "1 with a servo process (its gains are its own): run the servo composed into \
                 the simulator (dem-sim --compose-servo, campaign run.compose_servo = true)",
            )),
        }
    }

    fn after_period(&mut self, lab: &mut Lab) -> dem_sim::SimResult<()> {
        self.periods += 1;
        let step = lab.sim.step;
        self.stage
            .apply_setpoints(lab, false, self.label)
            .map_err(|e| dem_sim::SimError::Interrupted {
                step,
                reason: format!("{e:#}"),
            })?;
        if let Some((law, state)) = self.stage.link.last_law()
            && law == lab.servo.name()
        {
            lab.servo.set_state(*state);
        }
        let step = lab.sim.step;
        let io = |e: anyhow::Error| dem_sim::SimError::Interrupted {
            step,
            reason: format!("{e:#}"),
        };
        let monitored = self.stage.monitored();
        self.stage
            .refresh_diagnostics(lab, self.periods, monitored)
            .map_err(io)?;
        if monitored {
            let stress = lab.stress()?;
            if let Ok(msg) = dem_bus::state::cell_state(lab, stress, &self.stage.net) {
                // monitoring is best effort: a full subscriber must not stop the stage
                let _ = self.stage.cell_pub.send_copy(msg);
            }
        }
        self.stage.periodic_snapshot(lab, self.periods);
        if self.periods.is_multiple_of(100) {
            let done = lab.sim.step - self.start_step;
            let mut p = dem_msgs::JobProgress {
                job_id: self.job,
                header: Header::now(lab.sim.step, lab.sim.time),
                fraction: (done as f64 / self.budget_steps as f64).min(1.0),
                steps_done: done,
                ..Default::default()
            };
            let _ = p.set_message(&format!("{}: {done} steps", self.label));
            if p.validate().is_ok() {
                let _ = self.stage.progress_pub.send_copy(p);
            }
        }
        Ok(())
    }
}

fn no_lab(job: &str) -> Outcome {
    rejected(format!(
        "{job}: no lab loaded (send a load_checkpoint or prepare job first)"
    ))
}

/// Outcome of one job: status and detail, and whether the node should stop.
struct Outcome {
    status: JobStatus,
    detail: String,
    exit: bool,
}

fn ok(detail: serde_json::Value) -> Outcome {
    Outcome {
        status: JobStatus::Ok,
        detail: detail.to_string(),
        exit: false,
    }
}

fn rejected(detail: String) -> Outcome {
    Outcome {
        status: JobStatus::Rejected,
        detail,
        exit: false,
    }
}

/// The snapshot publishers of the stage, created on first use.
fn snapshot_publishers<'a>(
    stage: &'a mut Stage,
    node: &Node<Svc>,
    run: &str,
    lab: &Lab,
) -> Result<&'a dem_bus::snapshot::SnapshotPublishers> {
    if stage.snapshots.is_none() {
        stage.snapshots = Some(dem_bus::snapshot::SnapshotPublishers::new(
            node,
            run,
            lab.sim.particles.s.len(),
            lab.sim.neighbors.contacts(),
        )?);
    }
    stage
        .snapshots
        .as_ref()
        .context("snapshot publishers were just created")
}

/// Publishes the particle and contact snapshots of `lab` (a `publish_snapshot` job: built and
/// sent whether or not anyone subscribes).
fn publish_snapshot(stage: &mut Stage, node: &Node<Svc>, run: &str, lab: &Lab) -> Result<Outcome> {
    let sent = snapshot_publishers(stage, node, run, lab)?.publish(&lab.sim)?;
    Ok(ok(serde_json::json!({
        "particles": sent.particles,
        "contacts": sent.contacts,
        "step": lab.sim.step,
    })))
}

/// Runs one job on the lab (if any).
fn run_job(
    stage: &mut Stage,
    node: &Node<Svc>,
    run: &str,
    lab: &mut Option<Lab>,
    job: Job,
    job_id: u64,
) -> Result<Outcome> {
    match job {
        Job::LoadCheckpoint { path } => {
            let mut new: Lab = checkpoint::load(&path, LAB_CHECKPOINT)?;
            use_threads(&mut new, &stage.parallel, stage.pin_threads)?;
            stage.adopt(&mut new)?;
            let detail = serde_json::json!({
                "path": path,
                "step": new.sim.step,
                "digest": checkpoint::digest(&new.sim),
                "control_period": new.control_period,
            });
            *lab = Some(new);
            Ok(ok(detail))
        }
        Job::SetFriction { mu } => {
            let Some(l) = lab.as_mut() else {
                return Ok(rejected(
                    "set_friction: no lab loaded (send a load_checkpoint job first)".to_string(),
                ));
            };
            l.sim.law.set_friction(mu)?;
            Ok(ok(serde_json::json!({ "mu": mu, "step": l.sim.step })))
        }
        Job::RunStage {
            targets,
            periods,
            stop_stress_ratio,
        } => {
            let Some(l) = lab.as_mut() else {
                return Ok(rejected(
                    "run_stage: no lab loaded (send a load_checkpoint job first)".to_string(),
                ));
            };
            l.targets = dem_bus::jobs::targets(&targets);
            let start = std::time::Instant::now();
            let end = stage.run(l, periods, None, stop_stress_ratio)?;
            let stress = l.stress()?;
            Ok(Outcome {
                status: JobStatus::Ok,
                detail: serde_json::json!({
                    "step": l.sim.step,
                    "digest": checkpoint::digest(&l.sim),
                    "periods": end.done,
                    "interrupted": end.interrupted,
                    "stop_stress_ratio_reached": end.ratio_reached,
                    "stress": stress,
                    "seconds": start.elapsed().as_secs_f64(),
                })
                .to_string(),
                exit: end.interrupted,
            })
        }
        Job::WriteCheckpoint { path } => {
            let Some(l) = lab.as_ref() else {
                return Ok(rejected(
                    "write_checkpoint: no lab loaded (send a load_checkpoint job first)"
                        .to_string(),
                ));
            };
            checkpoint::save(&path, l, LAB_CHECKPOINT)?;
            Ok(ok(serde_json::json!({
                "path": path,
                "step": l.sim.step,
                "digest": checkpoint::digest(&l.sim),
            })))
        }
        Job::PublishSnapshot => {
            let Some(l) = lab.as_ref() else {
                return Ok(rejected(
                    "publish_snapshot: no lab loaded (send a load_checkpoint job first)"
                        .to_string(),
                ));
            };
            publish_snapshot(stage, node, run, l)
        }
        Job::Shutdown => Ok(Outcome {
            status: JobStatus::Ok,
            detail: serde_json::json!({ "shutdown": true }).to_string(),
            exit: true,
        }),
        Job::Prepare { spec, checkpoint } => {
            let mut new = spec.initial_lab()?;
            stage.adopt(&mut new)?;
            let budget = spec.max_steps;
            let mut ctl = LinkCtl::new(stage, &new, job_id, "prepare", budget);
            let (new, report) = dem_sim::programme::prepare_with(new, &mut ctl, &spec, |_, _| {})?;
            checkpoint::save(&checkpoint, &new, LAB_CHECKPOINT)?;
            let mut detail = serde_json::to_value(report)?;
            detail["step"] = new.sim.step.into();
            detail["digest"] = checkpoint::digest(&new.sim).into();
            *lab = Some(new);
            Ok(ok(detail))
        }
        Job::Biaxial {
            spec,
            fork_ratios,
            forks,
            curve,
            checkpoint,
        } => {
            let Some(l) = lab.as_mut() else {
                return Ok(no_lab("biaxial"));
            };
            let mut ctl = LinkCtl::new(stage, l, job_id, "biaxial", u64::MAX);
            let (samples, reached) = l.biaxial_with(
                &mut ctl,
                &spec,
                |_| {},
                &fork_ratios,
                |k, fork| checkpoint::save(&forks[k], fork, LAB_CHECKPOINT),
            )?;
            checkpoint::save(&curve, &samples, dem_bus::jobs::CURVE_KIND)?;
            checkpoint::save(&checkpoint, l, LAB_CHECKPOINT)?;
            let peak = samples
                .iter()
                .map(|s| s.stress[1] / s.stress[0])
                .fold(f64::NEG_INFINITY, f64::max);
            let missing: Vec<f64> = fork_ratios[reached.len()..].to_vec();
            Ok(ok(serde_json::json!({
                "step": l.sim.step,
                "digest": checkpoint::digest(&l.sim),
                "forks": reached.iter().map(|(k, s)| serde_json::json!({
                    "index": k, "step": s.step, "ratio": s.stress[1] / s.stress[0],
                })).collect::<Vec<_>>(),
                "not_reached": missing,
                "peak_ratio": peak,
                "samples": samples.len(),
            })))
        }
        Job::HoldPoint {
            criteria,
            max_steps,
            check_every,
            result,
            checkpoint,
            network,
        } => {
            let Some(l) = lab.as_mut() else {
                return Ok(no_lab("hold_point"));
            };
            let mut ctl = LinkCtl::new(stage, l, job_id, "hold_point", max_steps);
            let outcome =
                l.hold_investigation_point(&mut ctl, &criteria, max_steps, check_every)?;
            checkpoint::save(&result, &outcome, dem_bus::jobs::HOLD_KIND)?;
            checkpoint::save(&checkpoint, l, LAB_CHECKPOINT)?;
            dem_bus::snapshot::write_network(&network, &l.sim)?;
            // subscribers (a recorder, a live viewer) see the network on the snapshot topics;
            // with none, the records are not even built (the topics keep no history)
            if let Err(e) = snapshot_publishers(stage, node, run, l)
                .and_then(|p| p.publish_if_subscribed(&l.sim))
            {
                eprintln!("dem-sim: snapshot of the investigation point not published: {e:#}");
            }
            Ok(Outcome {
                status: if outcome.converged {
                    JobStatus::Ok
                } else {
                    JobStatus::NotConverged
                },
                detail: serde_json::json!({
                    "step": l.sim.step,
                    "digest": checkpoint::digest(&l.sim),
                    "steps": outcome.steps,
                    "converged": outcome.converged,
                    "creep": outcome.creep,
                    "equilibrium": outcome.equilibrium,
                })
                .to_string(),
                exit: false,
            })
        }
        Job::Probe { spec, result } => {
            let Some(l) = lab.as_mut() else {
                return Ok(no_lab("probe"));
            };
            let start_digest = checkpoint::digest(&l.sim);
            let started = std::time::Instant::now();
            let mut ctl = LinkCtl::new(stage, l, job_id, "probe", spec.max_steps);
            let outcome = l.probe_with(&mut ctl, &spec)?;
            let record = dem_bus::jobs::ProbeRecord {
                spec,
                outcome,
                start_digest,
                wall_seconds: started.elapsed().as_secs_f64(),
            };
            checkpoint::save(&result, &record, dem_bus::jobs::PROBE_KIND)?;
            let o = &record.outcome;
            Ok(Outcome {
                status: if o.converged {
                    JobStatus::Ok
                } else {
                    JobStatus::NotConverged
                },
                detail: serde_json::json!({
                    "step": l.sim.step,
                    "deps": o.deps,
                    "steps": o.steps,
                    "converged": o.converged,
                    "wall_seconds": record.wall_seconds,
                })
                .to_string(),
                exit: false,
            })
        }
    }
}

/// The serve mode: answer jobs on `/dem/<run>/jobs` until `shutdown` or a signal.
fn serve(args: &Args, node: &Node<Svc>, stage: &mut Stage, mut lab: Option<Lab>) -> Result<()> {
    let server = dem_bus::jobs::service(node, &args.run)?
        .server_builder()
        .create()
        .context("creating the job server")?;
    let answered = dem_bus::jobs::answered(node, &args.run)?
        .notifier_builder()
        .create()
        .context("creating the job answer notifier")?;
    eprintln!("dem-sim: serving jobs on /dem/{}/jobs", args.run);
    loop {
        if stage.stop.load(Ordering::Relaxed) {
            eprintln!("dem-sim: stopped by signal");
            return Ok(());
        }
        let active = match server.receive() {
            Ok(Some(a)) => a,
            Ok(None) => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            Err(e) => {
                eprintln!("dem-sim: receiving a job: {e}");
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
        };
        let request = *active.payload();
        let outcome = match Job::from_request(&request) {
            Err(e) => rejected(e.to_string()),
            Ok(job) => {
                stage.current_job = Some(request.job_id);
                let result = run_job(stage, node, &args.run, &mut lab, job, request.job_id);
                stage.current_job = None;
                match result {
                    Ok(o) => o,
                    Err(e) => Outcome {
                        status: JobStatus::Failed,
                        detail: format!("{e:#}"),
                        exit: false,
                    },
                }
            }
        };
        let header = match lab.as_ref() {
            Some(l) => Header::now(l.sim.step, l.sim.time),
            None => Header::now(0, 0.0),
        };
        let result = dem_bus::jobs::result(request.job_id, header, outcome.status, &outcome.detail);
        if let Err(e) = active.send_copy(result) {
            eprintln!("dem-sim: answering job {}: {e}", request.job_id);
        }
        drop(active);
        // wake the client (best effort: it also looks every dem_bus::jobs::ANSWER_CHECK)
        if let Err(e) = answered.notify() {
            eprintln!(
                "dem-sim: notifying the answer of job {}: {e}",
                request.job_id
            );
        }
        if outcome.exit {
            return Ok(());
        }
    }
}
