//! Ending a node with the process that started it: a supervisor (the orchestrator, `dem
//! launch`) that is killed outright cannot stop its children, so a child started with
//! `--exit-with-parent` watches its parent process id and raises its stop flag when the parent
//! is gone (the id changes when the process is re-parented). The node then stops at its next
//! boundary as on SIGTERM.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Starts a thread that sets `stop` once the parent process of this one has gone, checking
/// every 200 ms; `node` names the node in the message it prints.
pub fn stop_when_parent_exits(stop: Arc<AtomicBool>, node: &str) {
    let parent = std::os::unix::process::parent_id();
    let node = node.to_string();
    std::thread::spawn(move || {
        loop {
            std::thread::sleep(Duration::from_millis(200));
            if std::os::unix::process::parent_id() != parent {
                eprintln!("{node}: parent process {parent} has gone: stopping");
                stop.store(true, Ordering::Relaxed);
                return;
            }
        }
    });
}
