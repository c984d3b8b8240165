//! `dem servo swap` and `dem servo lifecycle`: the runtime controller swap with ROS 2
//! managed-node semantics.
//!
//! A swap at control boundary `N` is two halves: a new `dem-servo --from-step N` is started,
//! and the old servo is sent `deactivate_at_step N` on `/dem/<run>/servo_lifecycle`. The old
//! servo answers every boundary before `N` and none after; the new one answers `N` and every
//! later one, so exactly one servo answers each boundary and no step is lost. The simulator's
//! lock step records the law change at `N` (`LawChanged` in its summary, an `Event` of code
//! `CODE_SERVO_SWAPPED`). A swap to the same law with other gains (`--law pi --modulus ...`)
//! is how gains change while running: it is recorded the same way (the simulator sees another
//! servo's commands from `N` on, without a pause).
//!
//! The new law's initial state: a law of the **same kind** (same registry name) takes over the
//! state the simulator hands over (the old law's last `law_state`, e.g. the PI integral), so
//! the control continues smoothly; a law of a **different kind** starts fresh (reset). Either
//! way the swap is reproducible: an in-process run doing the same swap at the same step gives
//! the same trajectory.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use dem_bus::ports::{self, Svc};
use dem_msgs::{
    Event, Header, LifecycleCommand, LifecycleTransition, ServoInput, SetpointCommand, topics,
};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::graph;
use crate::proc::{self, Output};

/// What the command line gives `dem servo swap`.
#[derive(Debug, Clone, clap::Args)]
pub struct SwapArgs {
    /// Run id of the simulation.
    #[arg(long)]
    pub run: String,
    /// Law of the new servo (registry name: pi, parrinello_rahman).
    #[arg(long)]
    pub law: String,
    /// iceoryx2 node name of the servo to replace.
    #[arg(long)]
    pub old: String,
    /// Control boundary (engine step) of the swap; default: the next boundary at least
    /// --margin-s of wall time (and 20 periods) ahead of the latest servo_input.
    #[arg(long)]
    pub at_step: Option<u64>,
    /// Modulus the new law's gains are tuned with (force/length).
    #[arg(long)]
    pub modulus: f64,
    /// Closed-loop time constant of the new law (time unit of the scene).
    #[arg(long)]
    pub relax_time: f64,
    /// Rate cap of the new law's stress-controlled components (1/time).
    #[arg(long)]
    pub max_rate: Option<f64>,
    /// iceoryx2 node name of the new servo; default `<law>_from_<step>`.
    #[arg(long)]
    pub node_name: Option<String>,
    /// Wall-time margin of an automatic --at-step, seconds.
    #[arg(long, default_value_t = 1.0)]
    pub margin_s: f64,
    /// How long to wait for servo inputs, the new servo and the old servo's answer, seconds.
    #[arg(long, default_value_t = 10.0)]
    pub timeout_s: f64,
    /// Leave the new servo running in the background and return (its output goes to --log).
    #[arg(long)]
    pub detach: bool,
    /// Log file of a detached servo (default: discarded).
    #[arg(long)]
    pub log: Option<PathBuf>,
}

/// What the command line gives `dem servo lifecycle`.
#[derive(Debug, Clone, clap::Args)]
pub struct LifecycleArgs {
    /// Run id of the simulation.
    #[arg(long)]
    pub run: String,
    /// iceoryx2 node name of the target servo.
    #[arg(long)]
    pub node: String,
    /// Transition: deactivate_at_step (needs --at-step) or shutdown.
    #[arg(long, value_parser = ["deactivate_at_step", "shutdown"])]
    pub transition: String,
    /// The boundary of a deactivation.
    #[arg(long)]
    pub at_step: Option<u64>,
    /// How long to wait for the answer, seconds.
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
}

/// What the command line gives `dem servo setpoint`.
#[derive(Debug, clap::Args)]
pub struct SetpointArgs {
    /// Run id of the simulation.
    #[arg(long)]
    pub run: String,
    /// New targets `mode:value` for 11, 22, 12; mode `stress` (force/length) or `rate`
    /// (strain rate, 1/time), compression positive. E.g. `stress:1.1,rate:1e-4,stress:0`.
    #[arg(long)]
    pub targets: String,
    /// The control boundary (engine step) from which they hold; default: the next one.
    #[arg(long)]
    pub at_step: Option<u64>,
    /// How long to wait for the simulator's answer, seconds (a set-point for a later
    /// boundary is answered when that boundary comes).
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
}

/// `dem servo setpoint`: sends one `SetpointCommand` and waits for the simulator's answer
/// (applied at a step, or refused with the reason).
pub fn setpoint(a: &SetpointArgs) -> Result<()> {
    dem_msgs::validate_token("run id", &a.run).map_err(|e| anyhow!("--run {}: {e}", a.run))?;
    let targets = dem_bus::convert::parse_targets(&a.targets).context("--targets")?;
    let timeout = secs(a.timeout_s, "--timeout-s")?;
    let stop = stop_flag()?;
    graph::quiet_logs();
    let node = ports::node("dem_servo_setpoint")?;
    let events = ports::pubsub::<Event>(&node, &a.run, topics::EVENTS)?
        .subscriber_builder()
        .buffer_size(ports::BUFFER)
        .create()
        .map_err(|e| anyhow!("subscribing to the events of run `{}`: {e:?}", a.run))?;
    let service = ports::pubsub::<SetpointCommand>(&node, &a.run, topics::SETPOINT)?;
    if service.dynamic_config().number_of_subscribers() == 0 {
        bail!(
            "no simulator of run `{}` listens on {}",
            a.run,
            dem_msgs::topic(&a.run, topics::SETPOINT)?
        );
    }
    let publisher = service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow!("publishing on setpoint of run `{}`: {e:?}", a.run))?;
    let (modes, values) = dem_bus::convert::targets_to_wire(&targets);
    let seq = sequence();
    let cmd = SetpointCommand::new(
        Header::now(0, 0.0),
        modes,
        values,
        a.at_step.unwrap_or(0),
        seq,
    );
    cmd.validate().map_err(|e| anyhow!("--targets: {e}"))?;
    // sent once: a repeat would be a second change
    publisher
        .send_copy(cmd)
        .map_err(|e| anyhow!("sending the set-point: {e:?}"))?;
    let head = format!("setpoint {seq} ");
    let start = Instant::now();
    loop {
        while let Some(sample) = events
            .receive()
            .map_err(|e| anyhow!("receiving events: {e:?}"))?
        {
            let e = *sample;
            drop(sample);
            let Ok(text) = e.text() else { continue };
            if !text.starts_with(&head) {
                continue;
            }
            if e.code == SetpointCommand::EVENT_APPLIED {
                println!("{text}");
                return Ok(());
            }
            if e.code == SetpointCommand::EVENT_REFUSED {
                bail!("{text}");
            }
        }
        if start.elapsed() >= timeout {
            bail!(
                "the simulator of run `{}` did not answer set-point {seq} within {:.1} s (it \
                 reads set-points only at the control boundaries of a running stage)",
                a.run,
                timeout.as_secs_f64()
            );
        }
        if stop.load(Ordering::Relaxed) {
            bail!("interrupted while waiting for the simulator's answer");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn secs(s: f64, what: &str) -> Result<Duration> {
    if s.is_finite() && s >= 0.0 {
        Ok(Duration::from_secs_f64(s))
    } else {
        bail!("{what} = {s}: allowed: finite and >= 0")
    }
}

/// What the servo inputs of a run show.
#[derive(Debug, Clone, Copy)]
struct Observed {
    step: u64,
    time: f64,
    /// Steps per control period, from two consecutive inputs.
    period: Option<u64>,
    /// Control boundaries per second of wall time.
    rate: Option<f64>,
}

/// Watches the servo inputs of the run for `span` after the first one (waiting up to
/// `timeout` for it).
fn observe(
    sub: &Subscriber<Svc, ServoInput, ()>,
    span: Duration,
    timeout: Duration,
) -> Result<Option<Observed>> {
    let start = Instant::now();
    let mut first: Option<ServoInput> = None;
    let mut last: Option<ServoInput> = None;
    let mut period = None;
    let mut first_at = None;
    loop {
        while let Some(sample) = sub
            .receive()
            .map_err(|e| anyhow!("receiving servo inputs: {e:?}"))?
        {
            let m = *sample;
            drop(sample);
            if m.validate().is_err() {
                continue;
            }
            if let Some(l) = &last {
                if m.sequence == l.sequence {
                    continue; // re-published while paused
                }
                if m.sequence == l.sequence + 1 && m.header.step > l.header.step {
                    period = Some(m.header.step - l.header.step);
                }
            }
            if first.is_none() {
                first = Some(m);
                first_at = Some(Instant::now());
            }
            last = Some(m);
        }
        let enough = first_at.is_some_and(|t| t.elapsed() >= span) && period.is_some();
        if enough || start.elapsed() >= timeout.max(span) {
            break;
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    let (Some(f), Some(l)) = (first, last) else {
        return Ok(None);
    };
    let dt = l.header.stamp_ns.saturating_sub(f.header.stamp_ns) as f64 * 1e-9;
    let rate = (dt > 0.0 && l.sequence > f.sequence).then(|| (l.sequence - f.sequence) as f64 / dt);
    Ok(Some(Observed {
        step: l.header.step,
        time: l.header.time,
        period,
        rate,
    }))
}

/// The answer of a servo to a lifecycle command.
struct Answer {
    accepted: bool,
    step: u64,
    text: String,
}

/// Sends `cmd` (again every 250 ms) until the target answers on the event topic.
fn send_lifecycle(
    node: &Node<Svc>,
    run: &str,
    cmd: &LifecycleCommand,
    timeout: Duration,
    stop: &AtomicBool,
) -> Result<Answer> {
    let target = cmd.node_name()?.to_string();
    let events = ports::pubsub::<Event>(node, run, topics::EVENTS)?
        .subscriber_builder()
        .buffer_size(ports::BUFFER)
        .create()
        .map_err(|e| anyhow!("subscribing to the events of run `{run}`: {e:?}"))?;
    let service = ports::pubsub::<LifecycleCommand>(node, run, topics::SERVO_LIFECYCLE)?;
    if service.dynamic_config().number_of_subscribers() == 0 {
        bail!(
            "no servo of run `{run}` listens on {} (is `{target}` running?)",
            dem_msgs::topic(run, topics::SERVO_LIFECYCLE)?
        );
    }
    let publisher = service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow!("publishing on servo_lifecycle of run `{run}`: {e:?}"))?;
    let head = format!("`{target}`: lifecycle command {} ", cmd.sequence);
    let start = Instant::now();
    let mut sent_at: Option<Instant> = None;
    loop {
        if sent_at.is_none_or(|t| t.elapsed() >= Duration::from_millis(250)) {
            publisher
                .send_copy(*cmd)
                .map_err(|e| anyhow!("sending the lifecycle command: {e:?}"))?;
            sent_at = Some(Instant::now());
        }
        while let Some(sample) = events
            .receive()
            .map_err(|e| anyhow!("receiving events: {e:?}"))?
        {
            let e = *sample;
            drop(sample);
            let Ok(text) = e.text() else { continue };
            if !text.starts_with(&head) {
                continue;
            }
            if e.code == LifecycleCommand::EVENT_ACCEPTED
                || e.code == LifecycleCommand::EVENT_REFUSED
            {
                return Ok(Answer {
                    accepted: e.code == LifecycleCommand::EVENT_ACCEPTED,
                    step: e.header.step,
                    text: text.to_string(),
                });
            }
        }
        if start.elapsed() >= timeout {
            bail!(
                "`{target}` did not answer the lifecycle command within {:.1} s",
                timeout.as_secs_f64()
            );
        }
        if stop.load(Ordering::Relaxed) {
            bail!("interrupted while waiting for `{target}` to answer");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .map_err(|e| anyhow!("installing the SIGINT/SIGTERM handler: {e}"))?;
    Ok(stop)
}

fn sequence() -> u64 {
    // unique enough between senders: the wall clock, then the pid
    dem_msgs::wall_clock_ns() ^ u64::from(std::process::id())
}

/// `dem servo lifecycle`: sends one transition and prints the answer; an error if refused.
pub fn lifecycle(a: &LifecycleArgs) -> Result<()> {
    dem_msgs::validate_token("run id", &a.run).map_err(|e| anyhow!("--run {}: {e}", a.run))?;
    let (transition, at) = match (a.transition.as_str(), a.at_step) {
        ("deactivate_at_step", Some(n)) => (LifecycleTransition::DeactivateAtStep, n),
        ("deactivate_at_step", None) => bail!("--transition deactivate_at_step needs --at-step"),
        ("shutdown", None) => (LifecycleTransition::Shutdown, 0),
        ("shutdown", Some(_)) => bail!("--transition shutdown takes no --at-step"),
        (other, _) => bail!("--transition {other}: allowed deactivate_at_step, shutdown"),
    };
    let stop = stop_flag()?;
    graph::quiet_logs();
    let node = ports::node("dem_servo_lifecycle")?;
    let cmd = LifecycleCommand::new(Header::now(0, 0.0), &a.node, transition, at, sequence())
        .map_err(|e| anyhow!("--node {}: {e}", a.node))?;
    let answer = send_lifecycle(
        &node,
        &a.run,
        &cmd,
        secs(a.timeout_s, "--timeout-s")?,
        &stop,
    )?;
    if answer.accepted {
        println!("{}", answer.text);
        Ok(())
    } else {
        bail!("{} (step {})", answer.text, answer.step)
    }
}

/// `dem servo swap`: returns the exit code (the new servo's, in the foreground).
pub fn swap(a: &SwapArgs) -> Result<i32> {
    dem_msgs::validate_token("run id", &a.run).map_err(|e| anyhow!("--run {}: {e}", a.run))?;
    dem_msgs::validate_token("node name", &a.old).map_err(|e| anyhow!("--old {}: {e}", a.old))?;
    if !(a.margin_s.is_finite() && a.margin_s >= 0.0) {
        bail!("--margin-s = {}: allowed: finite and >= 0", a.margin_s);
    }
    let timeout = secs(a.timeout_s, "--timeout-s")?;
    let stop = stop_flag()?;
    graph::quiet_logs();
    let program = proc::resolve_exec("dem-servo", std::path::Path::new("."))
        .map_err(|e| anyhow!("dem-servo {e}"))?;
    if !graph::has_alive_node_named(&a.old)? {
        bail!(
            "no alive iceoryx2 node is named `{}` (see dem node list --run {})",
            a.old,
            a.run
        );
    }
    let node = ports::node("dem_servo_swap")?;
    let inputs = ports::pubsub::<ServoInput>(&node, &a.run, topics::SERVO_INPUT)?
        .subscriber_builder()
        .buffer_size(ports::BUFFER)
        .create()
        .map_err(|e| anyhow!("subscribing to the servo inputs of run `{}`: {e:?}", a.run))?;
    let span = Duration::from_millis(300);
    let seen = observe(&inputs, span, timeout)?;
    let at = match (a.at_step, seen) {
        (Some(n), Some(o)) => {
            if n <= o.step {
                bail!(
                    "--at-step {n} is not ahead of the simulator: its latest servo_input is for \
                     step {}",
                    o.step
                );
            }
            if let Some(p) = o.period
                && (n - o.step) % p != 0
            {
                eprintln!(
                    "dem servo swap: step {n} is not a control boundary (boundaries are {} + k*{p}); \
                     the swap happens at the first boundary after it",
                    o.step
                );
            }
            n
        }
        (Some(n), None) => {
            eprintln!(
                "dem servo swap: no servo_input of run `{}` seen within {:.1} s; swapping at \
                 step {n} unchecked",
                a.run,
                timeout.as_secs_f64()
            );
            n
        }
        (None, Some(o)) => {
            let p = o.period.with_context(|| {
                format!(
                    "run `{}`: could not measure the control period (no two consecutive servo \
                     inputs within {:.1} s; is the simulator paused?); give --at-step",
                    a.run,
                    timeout.as_secs_f64()
                )
            })?;
            let by_time = o.rate.map_or(0.0, |r| (a.margin_s * r).ceil());
            let k = (by_time as u64).max(20);
            let n = o.step + k * p;
            eprintln!(
                "dem servo swap: simulator at step {} (period {p} steps, {:.0} boundaries/s): \
                 swapping at step {n}",
                o.step,
                o.rate.unwrap_or(0.0)
            );
            n
        }
        (None, None) => bail!(
            "no servo_input of run `{}` within {:.1} s: is the simulator running? (or give \
             --at-step)",
            a.run,
            timeout.as_secs_f64()
        ),
    };
    drop(inputs);
    let new_name = a
        .node_name
        .clone()
        .unwrap_or_else(|| format!("{}_from_{at}", a.law));
    dem_msgs::validate_token("node name", &new_name)
        .map_err(|e| anyhow!("--node-name {new_name}: {e}"))?;

    let mut args: Vec<String> = [
        "--run",
        &a.run,
        "--law",
        &a.law,
        "--modulus",
        &a.modulus.to_string(),
        "--relax-time",
        &a.relax_time.to_string(),
        "--from-step",
        &at.to_string(),
        "--node-name",
        &new_name,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if let Some(r) = a.max_rate {
        args.extend(["--max-rate".to_string(), r.to_string()]);
    }
    let devnull = PathBuf::from("/dev/null");
    let output = if a.detach {
        Output::File(a.log.as_deref().unwrap_or(&devnull))
    } else {
        Output::Prefixed(&new_name)
    };
    let mut new = proc::spawn(&program, &args, &[], output, a.detach)?;
    eprintln!(
        "dem servo swap: started `{new_name}` (pid {}): {} {}",
        new.pid,
        program.display(),
        args.join(" ")
    );
    let stop_new = |new: &mut proc::Running| {
        proc::signal_group(new.pid, libc::SIGTERM);
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = new.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        proc::signal_group(new.pid, libc::SIGKILL);
        let _ = new.child.wait();
    };
    // the new servo must be attached before the old one lets go (not needed for correctness:
    // the simulator would wait, paused, at the boundary)
    let t = Instant::now();
    while !graph::has_alive_node_of(new.pid) {
        if let Ok(Some(status)) = new.child.try_wait() {
            bail!(
                "the new servo `{new_name}` exited early: {}",
                proc::describe(&status)
            );
        }
        if t.elapsed() >= timeout || stop.load(Ordering::Relaxed) {
            stop_new(&mut new);
            bail!(
                "the new servo `{new_name}` did not attach within {:.1} s",
                timeout.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let step_known = seen.map_or(0, |o| o.step);
    let time_known = seen.map_or(0.0, |o| o.time);
    let cmd = LifecycleCommand::new(
        Header::now(step_known, time_known),
        &a.old,
        LifecycleTransition::DeactivateAtStep,
        at,
        sequence(),
    )?;
    let answer = match send_lifecycle(&node, &a.run, &cmd, timeout, &stop) {
        Ok(answer) => answer,
        Err(e) => {
            stop_new(&mut new);
            return Err(e.context(format!("swap of run `{}` at step {at} abandoned", a.run)));
        }
    };
    if !answer.accepted {
        stop_new(&mut new);
        bail!(
            "swap of run `{}` at step {at} refused: {} (the old servo is at step {}); the new \
             servo was stopped",
            a.run,
            answer.text,
            answer.step
        );
    }
    println!(
        "dem servo swap: scheduled at step {at}: `{}` deactivates, `{new_name}` (law {}, pid {}) \
         takes over",
        a.old, a.law, new.pid
    );
    if a.detach {
        return Ok(0);
    }
    // foreground: supervise the new servo like `ros2 run`
    loop {
        if let Ok(Some(status)) = new.child.try_wait() {
            let deadline = Instant::now() + Duration::from_secs(2);
            while new.pumps.iter().any(|p| !p.is_finished()) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            eprintln!(
                "dem servo swap: `{new_name}` ended ({})",
                proc::describe(&status)
            );
            return Ok(status.code().unwrap_or(1));
        }
        if stop.load(Ordering::Relaxed) {
            stop_new(&mut new);
            eprintln!("dem servo swap: `{new_name}` stopped");
            return Ok(0);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
