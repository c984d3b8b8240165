//! Topic and service names: `/dem/<run_id>/<name>`, the same string on iceoryx2 and (as
//! `rt/dem/<run_id>/<name>`) on DDS, so the bridge maps them 1:1 and two campaigns with
//! different run ids never cross-talk.

use iceoryx2::prelude::ServiceName;

use crate::error::MsgError;

/// The namespace of every topic.
pub const NAMESPACE: &str = "/dem";

/// Longest topic name accepted: DDS limits topic names to 255 characters including the `rt/`
/// prefix that ROS 2 adds, and iceoryx2 service names to 255 bytes.
pub const MAX_TOPIC_LEN: usize = 252;

/// The topic names the nodes use, relative to `/dem/<run_id>/`.
pub mod topics {
    /// [`CellState`](crate::CellState), published by the sim after every control period.
    pub const CELL_STATE: &str = "cell_state";
    /// [`ServoInput`](crate::ServoInput), published by the sim at every control boundary.
    pub const SERVO_INPUT: &str = "servo_input";
    /// [`ServoCommand`](crate::ServoCommand), published by the servo.
    pub const SERVO_COMMAND: &str = "servo_command";
    /// Particle snapshots: `[ParticleRecord]` with a [`SnapshotHeader`](crate::SnapshotHeader).
    pub const PARTICLES: &str = "particles";
    /// Contact snapshots: `[ContactRecord]` with a [`SnapshotHeader`](crate::SnapshotHeader).
    pub const CONTACTS: &str = "contacts";
    /// [`JobRequest`](crate::JobRequest)s from the orchestrator.
    pub const JOB_REQUEST: &str = "job_request";
    /// [`JobProgress`](crate::JobProgress) of running jobs.
    pub const JOB_PROGRESS: &str = "job_progress";
    /// [`JobResult`](crate::JobResult)s of finished jobs.
    pub const JOB_RESULT: &str = "job_result";
    /// [`NodeState`](crate::NodeState) heartbeats.
    pub const NODE_STATE: &str = "node_state";
    /// [`Event`](crate::Event)s.
    pub const EVENTS: &str = "events";
    /// [`LifecycleCommand`](crate::LifecycleCommand)s to the servos of the run.
    pub const SERVO_LIFECYCLE: &str = "servo_lifecycle";
    /// [`SetpointCommand`](crate::SetpointCommand)s to the simulator of the run.
    pub const SETPOINT: &str = "setpoint";
}

/// Checks `token` is a ROS 2 name token: non-empty, ASCII letters, digits and underscores
/// only, not starting with a digit, no double underscore.
pub fn validate_token(role: &'static str, token: &str) -> Result<(), MsgError> {
    let fail = |reason: &str| MsgError::Name {
        role,
        token: token.to_string(),
        reason: reason.to_string(),
    };
    if token.is_empty() {
        return Err(fail("a name token must not be empty"));
    }
    if let Some(c) = token
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '_'))
    {
        return Err(fail(&format!(
            "character {c:?} is not allowed; only ASCII letters, digits and '_'"
        )));
    }
    if token.starts_with(|c: char| c.is_ascii_digit()) {
        return Err(fail("a name token must not start with a digit"));
    }
    if token.contains("__") {
        return Err(fail("a name token must not contain a double underscore"));
    }
    Ok(())
}

/// The topic `/dem/<run_id>/<name>`.
///
/// `run_id` must be one ROS 2 name token. `name` is a token too, or several joined by single
/// `/` (`sim_0/cell_state`) for per-node sub-namespaces. The error names the offending token.
pub fn topic(run_id: &str, name: &str) -> Result<String, MsgError> {
    validate_token("run id", run_id)?;
    for token in name.split('/') {
        validate_token("topic name", token)?;
    }
    let full = format!("{NAMESPACE}/{run_id}/{name}");
    if full.len() > MAX_TOPIC_LEN {
        return Err(MsgError::Name {
            role: "topic name",
            token: full.clone(),
            reason: format!(
                "{} characters; at most {MAX_TOPIC_LEN} are allowed",
                full.len()
            ),
        });
    }
    Ok(full)
}

/// The iceoryx2 service name of a topic: the same string as [`topic`].
pub fn service_name(run_id: &str, name: &str) -> Result<ServiceName, MsgError> {
    let full = topic(run_id, name)?;
    ServiceName::new(&full).map_err(|e| MsgError::Name {
        role: "service name",
        token: full.clone(),
        reason: format!("refused by iceoryx2: {e}"),
    })
}
