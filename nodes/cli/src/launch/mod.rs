//! `dem launch`: starts the nodes of a launch file as separate processes, in dependency order,
//! streams their output under `[name] ` prefixes, supervises them and stops them cleanly.
//!
//! * A node that exits 0 is done. A node that fails (non-zero status or a signal) is restarted
//!   if its policy is `on-failure` and it has restarts left; otherwise the launch stops every
//!   node and exits non-zero, naming the node and its status.
//! * A `required` node that exits 0 ends the launch: the other nodes are stopped, exit 0.
//! * SIGINT/SIGTERM/SIGHUP: every running node gets SIGTERM (its whole process group), in
//!   reverse start order, each given its share of the grace period (`grace_s`, default 5 s)
//!   before the next is signalled; whatever still runs at the end of the grace period gets
//!   SIGKILL. A second signal kills at once. Exit status 130.
//! * Stale iceoryx2 resources of dead nodes are swept at start and whenever a node died by a
//!   signal (it could not clean up), so a restarted node opens its services again.
//! * Children are in their own process groups (a terminal's Ctrl-C reaches only `dem launch`)
//!   and get SIGTERM from the kernel if `dem launch` itself dies: no orphans.

pub mod file;

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::ExitStatus;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};

use crate::graph;
use crate::proc::{self, Output, Running};
use file::{NodePlan, Plan, Ready, Restart};

const POLL: Duration = Duration::from_millis(20);

fn say(msg: impl std::fmt::Display) {
    eprintln!("[launch] {msg}");
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    NotStarted,
    Running,
    /// Failed; restarted at this instant.
    RestartAt(Instant),
    Done,
    Failed,
    Stopped,
}

struct Slot {
    plan: NodePlan,
    proc: Option<Running>,
    state: State,
    restarts: u32,
    started: Instant,
}

/// Why the launch ends.
enum Outcome {
    AllDone,
    RequiredDone(String),
    Failed(String),
    Interrupted,
}

fn sweep(why: &str) {
    match graph::sweep_dead_nodes() {
        Ok(s) => {
            for (name, pid) in &s.cleaned {
                say(format!(
                    "{why}: removed the stale iceoryx2 resources of dead node `{name}` (pid {})",
                    pid.map_or_else(|| "?".to_string(), |p| p.to_string())
                ));
            }
            for (name, pid, e) in &s.failed {
                say(format!(
                    "{why}: could not clean dead node `{name}` (pid {}): {e}",
                    pid.map_or_else(|| "?".to_string(), |p| p.to_string())
                ));
            }
        }
        Err(e) => say(format!("{why}: sweeping dead iceoryx2 nodes failed: {e:#}")),
    }
}

struct Supervisor {
    slots: Vec<Slot>,
    /// Start order of the slots (first start), for the reverse-order stop.
    order: Vec<usize>,
    pumps: Vec<JoinHandle<()>>,
    signals: Arc<AtomicUsize>,
}

impl Supervisor {
    fn start(&mut self, i: usize) -> Result<()> {
        let slot = &mut self.slots[i];
        let p = &slot.plan;
        let running = proc::spawn(
            &p.program,
            &p.args,
            &p.env,
            Output::Prefixed(&p.name),
            false,
        )
        .map_err(|e| anyhow::anyhow!("node `{}` (line {}): {e:#}", p.name, p.line))?;
        say(format!(
            "started `{}` (pid {}): {} {}",
            p.name,
            running.pid,
            p.program.display(),
            p.args.join(" ")
        ));
        slot.proc = Some(running);
        slot.state = State::Running;
        slot.started = Instant::now();
        if !self.order.contains(&i) {
            self.order.push(i);
        }
        Ok(())
    }

    /// Reaps a child that exited: its pumps are kept for the end, its process group killed
    /// (nothing it started may outlive it).
    fn reap(&mut self, i: usize) -> Option<ExitStatus> {
        let slot = &mut self.slots[i];
        let running = slot.proc.as_mut()?;
        match running.child.try_wait() {
            Ok(Some(status)) => {
                let pid = running.pid;
                proc::signal_group(pid, libc::SIGKILL);
                if let Some(r) = slot.proc.take() {
                    self.pumps.extend(r.pumps);
                }
                Some(status)
            }
            Ok(None) => None,
            Err(e) => {
                say(format!("waiting for `{}` failed: {e}", slot.plan.name));
                None
            }
        }
    }

    /// Handles exits and due restarts; `Some` when the launch must end.
    fn poll(&mut self) -> Result<Option<Outcome>> {
        for i in 0..self.slots.len() {
            if let State::RestartAt(at) = self.slots[i].state {
                if Instant::now() >= at {
                    self.slots[i].restarts += 1;
                    let s = &self.slots[i];
                    say(format!(
                        "restarting `{}` (restart {} of {})",
                        s.plan.name, s.restarts, s.plan.max_restarts
                    ));
                    if let Err(e) = self.start(i) {
                        self.slots[i].state = State::Failed;
                        return Ok(Some(Outcome::Failed(format!("{e:#}"))));
                    }
                }
                continue;
            }
            let Some(status) = self.reap(i) else {
                continue;
            };
            let slot = &mut self.slots[i];
            let name = slot.plan.name.clone();
            if status.success() {
                slot.state = State::Done;
                say(format!("`{name}` finished ({})", proc::describe(&status)));
                if slot.plan.required {
                    return Ok(Some(Outcome::RequiredDone(name)));
                }
                continue;
            }
            let what = proc::describe(&status);
            if status.signal().is_some() {
                sweep(&format!("`{name}` {what}"));
            }
            let slot = &mut self.slots[i];
            if slot.plan.restart == Restart::OnFailure && slot.restarts < slot.plan.max_restarts {
                let backoff = Duration::from_millis(250 << slot.restarts.min(4));
                say(format!(
                    "`{name}` failed ({what}); restart in {:.2} s",
                    backoff.as_secs_f64()
                ));
                slot.state = State::RestartAt(Instant::now() + backoff);
                continue;
            }
            slot.state = State::Failed;
            let restarts = match slot.plan.restart {
                Restart::OnFailure => format!(" after {} restarts", slot.restarts),
                Restart::Never => String::new(),
            };
            return Ok(Some(Outcome::Failed(format!(
                "node `{name}` failed: {what}{restarts}"
            ))));
        }
        Ok(None)
    }

    /// Whether node `d` is ready for the nodes after it.
    fn ready(&self, d: usize) -> bool {
        let s = &self.slots[d];
        match s.state {
            State::Done => true,
            State::Running => match s.plan.ready {
                Ready::Started => true,
                Ready::Iceoryx2 => s
                    .proc
                    .as_ref()
                    .is_some_and(|p| graph::has_alive_node_of(p.pid)),
            },
            _ => false,
        }
    }

    fn interrupted(&self) -> bool {
        self.signals.load(Ordering::SeqCst) > 0
    }

    /// Waits for the dependencies of node `i`, supervising what runs meanwhile.
    fn wait_for_deps(&mut self, i: usize) -> Result<Option<Outcome>> {
        let deps: Vec<usize> = self.slots[i]
            .plan
            .after
            .iter()
            .filter_map(|a| self.slots.iter().position(|s| &s.plan.name == a))
            .collect();
        let mut warned = vec![false; deps.len()];
        loop {
            if self.interrupted() {
                return Ok(Some(Outcome::Interrupted));
            }
            if let Some(o) = self.poll()? {
                return Ok(Some(o));
            }
            let mut all = true;
            for (k, &d) in deps.iter().enumerate() {
                if self.ready(d) || warned[k] {
                    continue;
                }
                let s = &self.slots[d];
                if s.state == State::Running && s.started.elapsed() >= s.plan.ready_timeout {
                    say(format!(
                        "`{}` has no iceoryx2 node after {:.1} s (ready_timeout_s); starting `{}` anyway",
                        s.plan.name,
                        s.plan.ready_timeout.as_secs_f64(),
                        self.slots[i].plan.name
                    ));
                    warned[k] = true;
                    continue;
                }
                all = false;
            }
            if all {
                return Ok(None);
            }
            std::thread::sleep(POLL);
        }
    }

    /// Stops every running node: SIGTERM in reverse start order, each with its share of the
    /// grace period, SIGKILL at its end (or at a second signal). Returns whether any node died
    /// by a signal (it could not clean its iceoryx2 resources).
    fn shutdown(&mut self, grace: Duration) -> bool {
        for s in &mut self.slots {
            if matches!(s.state, State::RestartAt(_) | State::NotStarted) {
                s.state = State::Stopped;
            }
        }
        let live: Vec<usize> = self
            .order
            .iter()
            .rev()
            .copied()
            .filter(|&i| self.slots[i].proc.is_some())
            .collect();
        if live.is_empty() {
            return false;
        }
        let signals_at_start = self.signals.load(Ordering::SeqCst);
        let start = Instant::now();
        let share = grace.div_f64(live.len() as f64);
        let mut urgent = false;
        let mut signalled = false;
        for (k, &i) in live.iter().enumerate() {
            if urgent {
                break;
            }
            if let Some(p) = &self.slots[i].proc {
                say(format!("stopping `{}` (SIGTERM)", self.slots[i].plan.name));
                proc::signal_group(p.pid, libc::SIGTERM);
            }
            let until = start + share.mul_f64((k + 1) as f64);
            while self.slots[i].proc.is_some() && Instant::now() < until {
                signalled |= self.collect_stopped();
                if self.signals.load(Ordering::SeqCst) > signals_at_start {
                    say("second signal: killing every node now");
                    urgent = true;
                    break;
                }
                std::thread::sleep(POLL);
            }
        }
        while !urgent && self.slots.iter().any(|s| s.proc.is_some()) && start.elapsed() < grace {
            signalled |= self.collect_stopped();
            urgent = self.signals.load(Ordering::SeqCst) > signals_at_start;
            std::thread::sleep(POLL);
        }
        signalled |= self.collect_stopped();
        for i in live {
            let slot = &mut self.slots[i];
            if let Some(mut r) = slot.proc.take() {
                say(format!(
                    "`{}` did not stop within the grace period ({:.1} s): SIGKILL",
                    slot.plan.name,
                    grace.as_secs_f64()
                ));
                proc::signal_group(r.pid, libc::SIGKILL);
                let _ = r.child.wait();
                slot.state = State::Stopped;
                self.pumps.extend(r.pumps);
                signalled = true;
            }
        }
        signalled
    }

    /// Reaps the nodes that stopped; true if one died by a signal.
    fn collect_stopped(&mut self) -> bool {
        let mut signalled = false;
        for i in 0..self.slots.len() {
            if let Some(status) = self.reap(i) {
                let s = &mut self.slots[i];
                s.state = State::Stopped;
                signalled |= status.signal().is_some();
                say(format!(
                    "`{}` stopped ({})",
                    s.plan.name,
                    proc::describe(&status)
                ));
            }
        }
        signalled
    }
}

/// Prints the plan (for `--dry-run`).
fn print_plan(plan: &Plan) {
    println!(
        "launch file {}: run `{}`, grace {:.1} s, {} nodes in start order:",
        plan.file.display(),
        plan.run,
        plan.grace.as_secs_f64(),
        plan.nodes.len()
    );
    for n in &plan.nodes {
        println!(
            "  {} (line {}): {} {}{}{}",
            n.name,
            n.line,
            n.program.display(),
            n.args.join(" "),
            if n.after.is_empty() {
                String::new()
            } else {
                format!("  [after {}]", n.after.join(", "))
            },
            match n.restart {
                Restart::Never => String::new(),
                Restart::OnFailure => format!("  [restart on-failure, max {}]", n.max_restarts),
            }
        );
    }
}

/// `dem launch FILE [--set key=value]... [--dry-run]`: returns the process exit code.
pub fn launch(path: &Path, sets: &[String], dry_run: bool) -> Result<i32> {
    let plan = file::load(path, sets)?;
    if dry_run {
        print_plan(&plan);
        return Ok(0);
    }
    graph::quiet_logs();
    let signals = Arc::new(AtomicUsize::new(0));
    let counter = signals.clone();
    ctrlc::set_handler(move || {
        counter.fetch_add(1, Ordering::SeqCst);
    })
    .map_err(|e| anyhow::anyhow!("installing the SIGINT/SIGTERM handler: {e}"))?;
    say(format!(
        "run `{}` from {}: {} nodes",
        plan.run,
        plan.file.display(),
        plan.nodes.len()
    ));
    sweep("start");
    let mut sup = Supervisor {
        slots: plan
            .nodes
            .iter()
            .cloned()
            .map(|p| Slot {
                plan: p,
                proc: None,
                state: State::NotStarted,
                restarts: 0,
                started: Instant::now(),
            })
            .collect(),
        order: Vec::new(),
        pumps: Vec::new(),
        signals,
    };

    let mut outcome = None;
    for i in 0..sup.slots.len() {
        if let Some(o) = sup.wait_for_deps(i)? {
            outcome = Some(o);
            break;
        }
        if let Err(e) = sup.start(i) {
            sup.slots[i].state = State::Failed;
            outcome = Some(Outcome::Failed(format!("{e:#}")));
            break;
        }
    }
    let outcome = loop {
        if let Some(o) = outcome.take() {
            break o;
        }
        if sup.interrupted() {
            break Outcome::Interrupted;
        }
        if let Some(o) = sup.poll()? {
            break o;
        }
        if sup.slots.iter().all(|s| s.state == State::Done) {
            break Outcome::AllDone;
        }
        std::thread::sleep(POLL);
    };
    match &outcome {
        Outcome::AllDone => say("every node finished"),
        Outcome::RequiredDone(n) => {
            say(format!("required node `{n}` finished: stopping the others"))
        }
        Outcome::Failed(why) => say(format!("{why}: stopping every node")),
        Outcome::Interrupted => say("interrupted: stopping every node"),
    }
    if sup.shutdown(plan.grace) {
        sweep("after the stop");
    }
    // let the output copiers drain (they end with the pipes; a stray holder of a pipe must
    // not keep us here)
    let deadline = Instant::now() + Duration::from_secs(2);
    while sup.pumps.iter().any(|p| !p.is_finished()) && Instant::now() < deadline {
        std::thread::sleep(POLL);
    }
    match outcome {
        Outcome::AllDone | Outcome::RequiredDone(_) => Ok(0),
        Outcome::Interrupted => {
            say("all nodes stopped");
            Ok(130)
        }
        Outcome::Failed(why) => bail!("launch of run `{}` failed: {why}", plan.run),
    }
}
