//! Ending a node with the process that started it: a supervisor (the orchestrator, `dem
//! launch`) that is killed outright cannot stop its children, so a child started with
//! `--exit-with-parent` watches its parent process id and raises its stop flag when the parent
//! is gone (the id changes when the process is re-parented). The node then stops at its next
//! boundary as on SIGTERM.
//!
//! A supervisor killed while its child is still starting may be gone before the child reads
//! its parent's id; the child would then watch its new parent (init or a subreaper) for ever.
//! So a supervisor also names itself in the child's environment ([`PARENT_PID_ENV`], set by
//! [`name_this_process_as_parent`]): a child whose parent is not the one named there stops at
//! once.

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Environment variable in which a supervisor gives a child its own process id (decimal).
pub const PARENT_PID_ENV: &str = "DEM_PARENT_PID";

/// How often the parent is looked at.
const CHECK_EVERY: Duration = Duration::from_millis(200);

/// Sets [`PARENT_PID_ENV`] on `cmd` to this process's id, for a child started with
/// `--exit-with-parent` (any value inherited from further up is replaced).
pub fn name_this_process_as_parent(cmd: &mut Command) -> &mut Command {
    cmd.env(PARENT_PID_ENV, std::process::id().to_string())
}

/// The parent this process was started by: the one [`PARENT_PID_ENV`] names if it is set (and
/// a process id), else the current parent.
pub fn expected_parent() -> u32 {
    std::env::var(PARENT_PID_ENV)
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(std::os::unix::process::parent_id)
}

/// Starts a thread that sets `stop` once the parent process of this one has gone
/// ([`expected_parent`]), looking at once and then every 200 ms; `node` names the node in the
/// message it prints.
pub fn stop_when_parent_exits(stop: Arc<AtomicBool>, node: &str) {
    stop_when_parent_is_not(expected_parent(), stop, node);
}

/// Starts a thread that sets `stop` as soon as the parent process of this one is not
/// `parent`, looking at once and then every 200 ms; `node` names the node in the message.
pub fn stop_when_parent_is_not(parent: u32, stop: Arc<AtomicBool>, node: &str) {
    let node = node.to_string();
    std::thread::spawn(move || {
        loop {
            let now = std::os::unix::process::parent_id();
            if now != parent {
                eprintln!(
                    "{node}: parent process {parent} has gone (the parent is now {now}): stopping"
                );
                stop.store(true, Ordering::Relaxed);
                return;
            }
            std::thread::sleep(CHECK_EVERY);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn raised_within(stop: &AtomicBool, limit: Duration) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            if stop.load(Ordering::Relaxed) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }

    #[test]
    fn a_parent_gone_before_the_watch_began_stops_the_node_at_once() {
        // the parent named by the supervisor is not this process's parent: it has gone
        let real = std::os::unix::process::parent_id();
        let stop = Arc::new(AtomicBool::new(false));
        stop_when_parent_is_not(real.wrapping_add(1), stop.clone(), "test");
        assert!(raised_within(&stop, Duration::from_millis(150)));
    }

    #[test]
    fn the_real_parent_keeps_the_node_running() {
        let stop = Arc::new(AtomicBool::new(false));
        stop_when_parent_is_not(std::os::unix::process::parent_id(), stop.clone(), "test");
        assert!(!raised_within(&stop, Duration::from_millis(500)));
    }

    #[test]
    fn a_supervisor_names_itself_in_the_child_environment() {
        let mut cmd = Command::new("true");
        name_this_process_as_parent(&mut cmd);
        let value = cmd
            .get_envs()
            .find(|(k, _)| *k == PARENT_PID_ENV)
            .and_then(|(_, v)| v)
            .map(|v| v.to_string_lossy().into_owned());
        assert_eq!(value, Some(std::process::id().to_string()));
    }
}
