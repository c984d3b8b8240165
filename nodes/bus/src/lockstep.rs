//! The simulator and the servo in lock step over iceoryx2.
//!
//! Protocol, per control boundary `k` (the simulator's step number at the boundary):
//!
//! 1. the simulator publishes a [`ServoInput`] (stress, targets, period, a sequence number and
//!    the law state of the last command it applied) and wakes the servo;
//! 2. the servo answers with one [`ServoCommand`] for that step and sequence (strain rate, its
//!    new law state) and wakes the simulator;
//! 3. the simulator applies it for the whole period. It never steps without a command for the
//!    current boundary, and accepts exactly one per boundary: commands for other steps or
//!    sequences are stale and ignored.
//!
//! **Liveness.** While it waits, the simulator cleans dead nodes and counts the publishers of
//! the command service. With none it is *paused*: it publishes an `Event` (servo lost, with the
//! step) and re-publishes the pending input from time to time, so a servo that attaches later
//! receives it. The first command from a servo resumes the run (another `Event`).
//!
//! **Handover.** A servo that starts takes the law state of the input's handover fields when
//! the law there is of its own kind (a restarted servo continues exactly where the killed one
//! stopped) and starts fresh otherwise — the same rule as [`ServoLaw::take_over_from`]. A servo
//! answers only boundaries in `[from_step, until_step)`: a swap at step `N` is the old servo
//! with `until_step = N` and the new one with `from_step = N`; the step is recorded.
//!
//! Nothing in a command is recomputed on the simulator's side, so a trajectory over the bus is
//! bit-identical to one with the same law in the same process.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use dem_msgs::{Event, Header, ServoCommand, ServoInput, Severity};
use dem_servo::{Observation, ServoLaw, Targets};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::convert::{command_for, servo_input};
use crate::ports::{self, Svc};

/// Topic of the simulator's servo inputs.
pub const SERVO_INPUT: &str = "servo_input";
/// Topic of the servo's commands.
pub const SERVO_COMMAND: &str = dem_msgs::topics::SERVO_COMMAND;
/// Event topic of the run (servo lost / attached / swapped ...).
pub const EVENTS: &str = dem_msgs::topics::EVENTS;
const INPUT_READY: &str = "servo_input_ready";
const COMMAND_READY: &str = "servo_command_ready";

/// Waiting strategy and liveness timing of the lock step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockstepConfig {
    /// Busy-poll this long before blocking on the wake-up event (0: always block).
    pub spin: Duration,
    /// Longest single blocking wait.
    pub wait_slice: Duration,
    /// How often a waiting simulator checks that a servo exists and re-publishes its input.
    pub liveness_every: Duration,
    /// Give up (error) after waiting this long for a servo; `None`: wait for ever.
    pub max_pause: Option<Duration>,
}

impl Default for LockstepConfig {
    fn default() -> Self {
        LockstepConfig {
            spin: Duration::from_micros(50),
            wait_slice: Duration::from_millis(10),
            liveness_every: Duration::from_millis(100),
            max_pause: None,
        }
    }
}

/// Busy-polls `ready` for up to `spin`, then blocks on `listener` for at most `slice`
/// (a spin budget of `slice` or more never blocks).
fn wait_for(
    ready: impl Fn() -> bool,
    listener: &Listener<Svc>,
    spin: Duration,
    slice: Duration,
) -> Result<()> {
    // a spin budget of `slice` or more is pure busy polling, in slices, so that the
    // caller's liveness checks still run
    let start = Instant::now();
    while start.elapsed() < spin.min(slice) {
        if ready() {
            return Ok(());
        }
        std::hint::spin_loop();
    }
    if spin >= slice {
        return Ok(());
    }
    match ports::wait_at_most(listener, slice) {
        Ok(_) => Ok(()),
        // a signal interrupted the wait: the caller checks its stop flag
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(e).context("waiting for a wake-up"),
    }
}

/// A control-boundary event the simulator recorded.
#[derive(Debug, Clone, PartialEq)]
pub enum BoundaryEvent {
    /// The servo disappeared while the simulator waited at this step.
    ServoLost { step: u64 },
    /// A servo (of the named law) answered after a pause, at this step.
    ServoAttached { step: u64, law: String },
    /// The law answering changed at this step: another law, or another servo of the same law
    /// (a swap that changes its gains) taking over without a pause.
    LawChanged { step: u64, from: String, to: String },
}

/// The simulator's end of the lock step.
pub struct SimEnd {
    node: Node<Svc>,
    input_pub: Publisher<Svc, ServoInput, ()>,
    cmd_service: PubSubFactory<Svc, ServoCommand, ()>,
    cmd_sub: Subscriber<Svc, ServoCommand, ()>,
    input_ready: Notifier<Svc>,
    cmd_ready: Listener<Svc>,
    events: Publisher<Svc, Event, ()>,
    cfg: LockstepConfig,
    sequence: u64,
    handover: Option<(String, [f64; 3])>,
    /// The servo (its command publisher) whose command was applied last.
    last_servo: Option<iceoryx2::identifiers::UniquePublisherId>,
    /// Boundary events so far (also published on the event topic).
    pub log: Vec<BoundaryEvent>,
}

impl SimEnd {
    /// Opens the simulator's ports of run `run` as node `node_name`.
    pub fn new(run: &str, node_name: &str, cfg: LockstepConfig) -> Result<Self> {
        let node = ports::node(node_name)?;
        node.try_cleanup_dead_nodes();
        let input_service = ports::pubsub::<ServoInput>(&node, run, SERVO_INPUT)?;
        let cmd_service = ports::pubsub::<ServoCommand>(&node, run, SERVO_COMMAND)?;
        let event_service = ports::pubsub::<Event>(&node, run, EVENTS)?;
        let input_ready = ports::event(&node, run, INPUT_READY)?
            .notifier_builder()
            .create()?;
        let cmd_ready = ports::event(&node, run, COMMAND_READY)?
            .listener_builder()
            .create()?;
        Ok(SimEnd {
            input_pub: input_service.publisher_builder().create()?,
            cmd_sub: cmd_service
                .subscriber_builder()
                .buffer_size(ports::BUFFER)
                .create()?,
            events: event_service.publisher_builder().create()?,
            cmd_service,
            input_ready,
            cmd_ready,
            node,
            cfg,
            sequence: 0,
            handover: None,
            last_servo: None,
            log: Vec::new(),
        })
    }

    /// The law state to hand to the first servo (e.g. the in-process law of a checkpoint).
    pub fn set_handover(&mut self, law: &str, state: [f64; 3]) {
        self.handover = Some((law.to_string(), state));
    }

    /// The law and state of the last command applied.
    pub fn last_law(&self) -> Option<&(String, [f64; 3])> {
        self.handover.as_ref()
    }

    /// Number of servos (command publishers) attached now, after cleaning dead nodes.
    pub fn servos_attached(&self) -> usize {
        self.node.try_cleanup_dead_nodes();
        self.cmd_service.dynamic_config().number_of_publishers()
    }

    /// Publishes an event of the run on `/dem/<run>/events` (best effort).
    pub fn event(&mut self, severity: Severity, code: u32, step: u64, time: f64, text: &str) {
        // events are best effort: a full or vanished subscriber must not stop the run
        if let Ok(e) = Event::new(Header::now(step, time), severity, code, text) {
            let _ = self.events.send_copy(e);
        }
    }

    fn publish(&self, input: &ServoInput) -> Result<()> {
        self.input_pub
            .send_copy(*input)
            .context("publishing the servo input")?;
        self.input_ready.notify().context("waking the servo")?;
        Ok(())
    }

    /// One lock-step exchange: the strain rate for the period starting at `obs`.
    pub fn exchange(&mut self, targets: &Targets, obs: &Observation) -> Result<[f64; 3]> {
        self.sequence += 1;
        let handover = self.handover.as_ref().map(|(l, s)| (l.as_str(), *s));
        let input = servo_input(targets, obs, self.sequence, handover)?;
        self.publish(&input)?;
        let started = Instant::now();
        let mut last_check = Instant::now();
        let mut paused_since: Option<Instant> = None;
        loop {
            while let Some(sample) = self.cmd_sub.receive().context("receiving servo commands")? {
                let cmd = *sample;
                let servo = sample.header().publisher_id();
                drop(sample);
                if cmd.sequence != self.sequence || cmd.header.step != obs.step {
                    continue; // stale: an earlier boundary, or a duplicate
                }
                if let Err(e) = cmd.validate() {
                    let text = format!("refused servo command for step {}: {e}", obs.step);
                    self.event(
                        Severity::Error,
                        Event::CODE_GENERIC,
                        obs.step,
                        obs.time,
                        &text,
                    );
                    continue;
                }
                let law = cmd.law()?.to_string();
                if paused_since.is_some() {
                    let text = format!("servo `{law}` attached: resumed at step {}", obs.step);
                    self.event(
                        Severity::Info,
                        Event::CODE_SERVO_ATTACHED,
                        obs.step,
                        obs.time,
                        &text,
                    );
                    self.log.push(BoundaryEvent::ServoAttached {
                        step: obs.step,
                        law: law.clone(),
                    });
                }
                // a change of law, or another servo of the same law taking over without a pause
                // (a swap that changes only the gains); a servo that attaches after a pause
                // is a restart, logged above
                let replaced =
                    paused_since.is_none() && self.last_servo.is_some_and(|last| last != servo);
                if let Some((old, _)) = &self.handover
                    && (*old != law || replaced)
                {
                    let text = if *old == law {
                        format!(
                            "controller `{old}` replaced by another `{law}` servo at step {}",
                            obs.step
                        )
                    } else {
                        format!(
                            "controller `{old}` replaced by `{law}` at step {}",
                            obs.step
                        )
                    };
                    let old = old.clone();
                    self.event(
                        Severity::Info,
                        Event::CODE_SERVO_SWAPPED,
                        obs.step,
                        obs.time,
                        &text,
                    );
                    self.log.push(BoundaryEvent::LawChanged {
                        step: obs.step,
                        from: old,
                        to: law.clone(),
                    });
                }
                self.handover = Some((law, cmd.law_state));
                self.last_servo = Some(servo);
                return Ok(cmd.strain_rate);
            }
            wait_for(
                || self.cmd_sub.has_samples().unwrap_or(true),
                &self.cmd_ready,
                self.cfg.spin,
                self.cfg.wait_slice,
            )?;
            if last_check.elapsed() >= self.cfg.liveness_every {
                last_check = Instant::now();
                if self.servos_attached() == 0 && paused_since.is_none() {
                    paused_since = Some(Instant::now());
                    let text = format!(
                        "servo lost: paused at step {} (no step is taken until a servo attaches)",
                        obs.step
                    );
                    self.event(
                        Severity::Warn,
                        Event::CODE_SERVO_LOST,
                        obs.step,
                        obs.time,
                        &text,
                    );
                    self.log.push(BoundaryEvent::ServoLost { step: obs.step });
                }
                if let (Some(since), Some(max)) = (paused_since, self.cfg.max_pause)
                    && since.elapsed() > max
                {
                    bail!(
                        "no servo answered step {} for {:.1} s (max_pause {:.1} s)",
                        obs.step,
                        started.elapsed().as_secs_f64(),
                        max.as_secs_f64()
                    );
                }
                // a servo that attached after the input was sent has not seen it
                self.publish(&input)?;
            }
        }
    }
}

/// Why a servo stopped serving.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServoExit {
    /// It reached its `until_step` (a swap): it answered every boundary before it.
    UntilStep(u64),
    /// It was asked to stop.
    Stopped,
}

/// The servo's end of the lock step.
///
/// It also listens on `/dem/<run>/servo_lifecycle` for [`dem_msgs::LifecycleCommand`]s naming its node
/// (ROS 2 managed-node style transitions):
///
/// * `deactivate_at_step N`: from now on it answers no boundary at or after `N` (its
///   `until_step` becomes `N`) — the old servo's half of a runtime swap, whose new servo runs
///   with `from_step = N`. Refused, with an [`Event`] of code
///   [`dem_msgs::LifecycleCommand::EVENT_REFUSED`] stamped with the last boundary it answered, when it
///   has already answered boundary `N` or a later one;
/// * `shutdown`: it stops serving at once ([`ServoExit::Stopped`]).
///
/// Both are answered on `/dem/<run>/events` (code [`dem_msgs::LifecycleCommand::EVENT_ACCEPTED`] or
/// `EVENT_REFUSED`), with a text that starts `` `<node>`: lifecycle command <sequence> ``.
/// Commands are read before every input, so a deactivation that arrives before boundary `N`
/// is answered is always honoured.
pub struct ServoEnd {
    _node: Node<Svc>,
    node_name: String,
    lifecycle_sub: Subscriber<Svc, dem_msgs::LifecycleCommand, ()>,
    events: Option<Publisher<Svc, Event, ()>>,
    input_sub: Subscriber<Svc, ServoInput, ()>,
    cmd_pub: Publisher<Svc, ServoCommand, ()>,
    cmd_ready: Notifier<Svc>,
    input_ready: Listener<Svc>,
    law: ServoLaw,
    from_step: u64,
    until_step: Option<u64>,
    last: Option<ServoCommand>,
    cfg: LockstepConfig,
    /// Commands computed (not counting repeats).
    pub commands: u64,
    /// Whether the law took over a handed-over state when it started.
    pub took_over: Option<bool>,
}

impl ServoEnd {
    /// Opens the servo's ports of run `run` as node `node_name`, serving boundaries in
    /// `[from_step, until_step)` with `law`.
    pub fn new(
        run: &str,
        node_name: &str,
        law: ServoLaw,
        from_step: u64,
        until_step: Option<u64>,
        cfg: LockstepConfig,
    ) -> Result<Self> {
        let node = ports::node(node_name)?;
        node.try_cleanup_dead_nodes();
        let input_service = ports::pubsub::<ServoInput>(&node, run, SERVO_INPUT)?;
        let cmd_service = ports::pubsub::<ServoCommand>(&node, run, SERVO_COMMAND)?;
        let lifecycle = dem_msgs::topics::SERVO_LIFECYCLE;
        let lifecycle_sub = ports::pubsub::<dem_msgs::LifecycleCommand>(&node, run, lifecycle)?
            .subscriber_builder()
            .buffer_size(ports::BUFFER)
            .create()
            .with_context(|| format!("servo `{node_name}`: subscribing to {lifecycle}"))?;
        // answers to lifecycle commands are best effort: a servo serves even if the event
        // service has no publisher slot left
        let events = match ports::pubsub::<Event>(&node, run, EVENTS)
            .and_then(|s| s.publisher_builder().create().map_err(Into::into))
        {
            Ok(p) => Some(p),
            Err(e) => {
                eprintln!(
                    "dem-servo[{node_name}]: no event publisher, lifecycle answers are not sent: {e:#}"
                );
                None
            }
        };
        Ok(ServoEnd {
            node_name: node_name.to_string(),
            lifecycle_sub,
            events,
            input_sub: input_service
                .subscriber_builder()
                .buffer_size(ports::BUFFER)
                .create()?,
            cmd_pub: cmd_service.publisher_builder().create()?,
            cmd_ready: ports::event(&node, run, COMMAND_READY)?
                .notifier_builder()
                .create()?,
            input_ready: ports::event(&node, run, INPUT_READY)?
                .listener_builder()
                .create()?,
            _node: node,
            law,
            from_step,
            until_step,
            last: None,
            cfg,
            commands: 0,
            took_over: None,
        })
    }

    /// The law (with its current state).
    pub fn law(&self) -> &ServoLaw {
        &self.law
    }

    /// The boundary this servo stops before, if any.
    pub fn until_step(&self) -> Option<u64> {
        self.until_step
    }

    /// Publishes the answer to a lifecycle command (best effort).
    fn answer(&self, code: u32, step: u64, time: f64, text: &str) {
        eprintln!("dem-servo[{}]: {text}", self.node_name);
        let severity = if code == dem_msgs::LifecycleCommand::EVENT_ACCEPTED {
            Severity::Info
        } else {
            Severity::Warn
        };
        if let (Some(p), Ok(mut e)) = (
            &self.events,
            Event::new(Header::now(step, time), severity, code, ""),
        ) {
            e.set_text_truncated(text);
            let _ = p.send_copy(e);
        }
    }

    /// Applies the lifecycle commands received for this node; `Some` when it must stop now.
    fn lifecycle(&mut self) -> Result<Option<ServoExit>> {
        while let Some(sample) = self
            .lifecycle_sub
            .receive()
            .context("receiving lifecycle commands")?
        {
            let cmd = *sample;
            drop(sample);
            if let Err(e) = cmd.validate() {
                eprintln!(
                    "dem-servo[{}]: ignoring an invalid lifecycle command: {e}",
                    self.node_name
                );
                continue;
            }
            if cmd.node_name()? != self.node_name {
                continue;
            }
            let (step, time) = self
                .last
                .map_or((0, 0.0), |c| (c.header.step, c.header.time));
            let head = format!("`{}`: lifecycle command {}", self.node_name, cmd.sequence);
            match cmd.transition()? {
                dem_msgs::LifecycleTransition::DeactivateAtStep => {
                    let at = cmd.at_step;
                    if let Some(last) = &self.last
                        && last.header.step >= at
                    {
                        let text = format!(
                            "{head} refused: deactivate_at_step {at} is too late, boundary {} \
                             was already answered (the servo is at step {})",
                            last.header.step, last.header.step
                        );
                        self.answer(dem_msgs::LifecycleCommand::EVENT_REFUSED, step, time, &text);
                    } else {
                        self.until_step = Some(at);
                        let text = format!(
                            "{head} accepted: deactivate_at_step {at} (last answered step {step})"
                        );
                        self.answer(
                            dem_msgs::LifecycleCommand::EVENT_ACCEPTED,
                            step,
                            time,
                            &text,
                        );
                    }
                }
                dem_msgs::LifecycleTransition::Shutdown => {
                    let text = format!("{head} accepted: shutdown (last answered step {step})");
                    self.answer(
                        dem_msgs::LifecycleCommand::EVENT_ACCEPTED,
                        step,
                        time,
                        &text,
                    );
                    return Ok(Some(ServoExit::Stopped));
                }
            }
        }
        Ok(None)
    }

    fn send(&self, cmd: &ServoCommand) -> Result<()> {
        self.cmd_pub
            .send_copy(*cmd)
            .context("publishing the servo command")?;
        self.cmd_ready.notify().context("waking the simulator")?;
        Ok(())
    }

    /// Answers servo inputs until `until_step`, a lifecycle shutdown, or until `stop` is set.
    pub fn serve(&mut self, stop: &AtomicBool) -> Result<ServoExit> {
        loop {
            if let Some(exit) = self.lifecycle()? {
                return Ok(exit);
            }
            while let Some(sample) = self.input_sub.receive().context("receiving servo inputs")? {
                let input = *sample;
                drop(sample);
                // a lifecycle command sent before this boundary applies to it
                if let Some(exit) = self.lifecycle()? {
                    return Ok(exit);
                }
                if let Err(e) = input.validate() {
                    eprintln!("dem-servo: ignoring an invalid servo input: {e}");
                    continue;
                }
                let step = input.header.step;
                if step < self.from_step {
                    continue;
                }
                if let Some(until) = self.until_step
                    && step >= until
                {
                    return Ok(ServoExit::UntilStep(step));
                }
                if let Some(last) = &self.last {
                    if last.sequence == input.sequence && last.header.step == step {
                        let last = *last;
                        self.send(&last)?; // a repeat: the same answer, the law does not run twice
                        continue;
                    }
                    // an older boundary of the same simulator run is stale; a newer input at an
                    // earlier step is a rewind (the simulator loaded a checkpoint)
                    if step <= last.header.step && input.sequence <= last.sequence {
                        continue;
                    }
                }
                let cmd = answer_input(&mut self.law, &mut self.took_over, &input)?;
                self.send(&cmd)?;
                self.last = Some(cmd);
                self.commands += 1;
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(ServoExit::Stopped);
            }
            wait_for(
                || self.input_sub.has_samples().unwrap_or(true),
                &self.input_ready,
                self.cfg.spin,
                self.cfg.wait_slice,
            )?;
        }
    }
}

/// A servo's answer to one servo input: the handover rule, then the law.
///
/// The simulator echoes the state of the last command it applied: a law of the same kind
/// always continues from it (the identity in a continuous run; the checkpoint's state after a
/// rewind; the old servo's after a restart). A law of another kind starts fresh at its first
/// boundary. `took_over` records, at the first boundary, which of the two happened.
///
/// Both the servo process ([`ServoEnd`]) and the servo composed into the simulator's process
/// ([`crate::compose::ComposedServo`]) answer through this one function, so the two give
/// bit-identical commands by construction.
pub fn answer_input(
    law: &mut ServoLaw,
    took_over: &mut Option<bool>,
    input: &ServoInput,
) -> Result<ServoCommand> {
    let same_kind = input.handover_valid == 1 && input.handover_law()? == law.name();
    if same_kind {
        law.set_state(input.handover_state);
    } else if took_over.is_none() {
        law.reset();
    }
    if took_over.is_none() {
        *took_over = Some(same_kind);
    }
    command_for(law, input)
}
