//! The iceoryx2 graph of the machine: nodes (alive or dead), the services under `/dem/` and
//! the clean-up of the stale resources that dead nodes leave behind.

use std::collections::{BTreeMap, BTreeSet};

use anyhow::{Result, anyhow};
use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::prelude::*;
use iceoryx2::service::static_config::message_type_details::TypeVariant;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as Pattern;

use dem_bus::ports::Svc;

/// One iceoryx2 node as `Node::list` reports it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NodeInfo {
    /// Unique id (hex).
    pub id: String,
    /// Node name (empty if the node has none or its details are unreadable).
    pub name: String,
    /// Process id of the owner process.
    pub pid: Option<i32>,
    /// `alive`, `dead`, `inaccessible` or `undefined`.
    pub state: &'static str,
    /// Executable of the owner process.
    pub executable: String,
    /// The runs (`/dem/<run>/...`) whose services the node is registered at.
    pub runs: Vec<String>,
}

fn details_of(view: &impl NodeView) -> (String, Option<i32>, String) {
    match view.details() {
        Some(d) => (
            d.name().as_str().to_string(),
            Some(d.process_id().value()),
            d.executable().to_string(),
        ),
        None => (String::new(), None, String::new()),
    }
}

/// Every node of the machine, with the runs whose services it is registered at.
pub fn list_nodes() -> Result<Vec<NodeInfo>> {
    let runs = runs_by_node()?;
    let mut out = Vec::new();
    Node::<Svc>::list(Config::global_config(), |state| {
        let id = state.node_id().to_string();
        let (state, (name, pid, executable)) = match &state {
            NodeState::Alive(v) => ("alive", details_of(v)),
            NodeState::Dead(v) => ("dead", details_of(v)),
            NodeState::Inaccessible(_) => ("inaccessible", (String::new(), None, String::new())),
            NodeState::Undefined(_) => ("undefined", (String::new(), None, String::new())),
        };
        out.push(NodeInfo {
            runs: runs
                .get(&id)
                .map(|r| r.iter().cloned().collect())
                .unwrap_or_default(),
            id,
            name,
            pid,
            state,
            executable,
        });
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("listing the iceoryx2 nodes: {e:?}"))?;
    out.sort_by(|a, b| (&a.name, a.pid, &a.id).cmp(&(&b.name, b.pid, &b.id)));
    Ok(out)
}

/// The result of a sweep of dead nodes.
#[derive(Debug, Default, Clone)]
pub struct Sweep {
    /// Dead nodes whose resources were removed: (name, pid).
    pub cleaned: Vec<(String, Option<i32>)>,
    /// Dead nodes that could not be cleaned (name, pid, why).
    pub failed: Vec<(String, Option<i32>, String)>,
}

/// Removes the stale resources of every dead node (a process killed without clean-up leaves
/// its node, ports and service registrations behind; survivors do not notice by themselves).
/// A node another process is cleaning up right now is skipped.
pub fn sweep_dead_nodes() -> Result<Sweep> {
    let mut dead = Vec::new();
    Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("listing the iceoryx2 nodes: {e:?}"))?;
    let mut sweep = Sweep::default();
    for view in dead {
        let (name, pid, _) = details_of(&view);
        match view.try_remove_stale_resources() {
            Ok(()) => sweep.cleaned.push((name, pid)),
            Err(
                NodeCleanupFailure::ResourcesAlreadyCleanedUp
                | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
            ) => {}
            Err(e) => sweep.failed.push((name, pid, format!("{e:?}"))),
        }
    }
    Ok(sweep)
}

/// Messaging pattern of a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    PublishSubscribe,
    Event,
    RequestResponse,
    Blackboard,
    Other,
}

/// One service as `Service::list` reports it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ServiceInfo {
    /// Service name, `/dem/<run>/<topic>`.
    pub name: String,
    /// Its messaging pattern.
    pub kind: Kind,
    /// Payload type name (publish-subscribe), with `[]` for a slice.
    pub payload: String,
    /// User header type name (`()` if none).
    pub user_header: String,
    /// Ids of the nodes registered at the service.
    pub nodes: Vec<String>,
}

impl ServiceInfo {
    /// The run of a `/dem/<run>/...` service.
    pub fn run(&self) -> Option<&str> {
        run_of(&self.name)
    }
}

/// The run of a `/dem/<run>/...` name.
pub fn run_of(name: &str) -> Option<&str> {
    name.strip_prefix("/dem/")?.split('/').next()
}

/// Every service whose name starts with `prefix`, sorted by name.
pub fn list_services(prefix: &str) -> Result<Vec<ServiceInfo>> {
    let mut out = Vec::new();
    <Svc as Service>::list(Config::global_config(), |details| {
        let cfg = &details.static_details;
        let name = cfg.name().as_str().to_string();
        if !name.starts_with(prefix) {
            return CallbackProgression::Continue;
        }
        let (kind, payload, user_header) = match cfg.messaging_pattern() {
            Pattern::PublishSubscribe(ps) => {
                let t = ps.message_type_details();
                let mut payload = t.payload.type_name().to_string();
                if t.payload.variant() == TypeVariant::Dynamic {
                    payload.push_str("[]");
                }
                (
                    Kind::PublishSubscribe,
                    payload,
                    t.user_header.type_name().to_string(),
                )
            }
            Pattern::Event(_) => (Kind::Event, String::new(), String::new()),
            Pattern::RequestResponse(_) => (Kind::RequestResponse, String::new(), String::new()),
            Pattern::Blackboard(_) => (Kind::Blackboard, String::new(), String::new()),
            // a pattern of a later iceoryx2 release
            _ => (Kind::Other, String::new(), String::new()),
        };
        let nodes = details
            .dynamic_details
            .as_ref()
            .map(|d| d.nodes.iter().map(|n| n.node_id().to_string()).collect())
            .unwrap_or_default();
        out.push(ServiceInfo {
            name,
            kind,
            payload,
            user_header,
            nodes,
        });
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("listing the iceoryx2 services: {e:?}"))?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// Node id -> the runs whose services it is registered at.
fn runs_by_node() -> Result<BTreeMap<String, BTreeSet<String>>> {
    let mut map: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for s in list_services("/dem/")? {
        if let Some(run) = s.run() {
            for n in &s.nodes {
                map.entry(n.clone()).or_default().insert(run.to_string());
            }
        }
    }
    Ok(map)
}

/// Whether an alive node is owned by process `pid`.
pub fn has_alive_node_of(pid: i32) -> bool {
    let mut found = false;
    let _ = Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Alive(v) = &state
            && v.details().as_ref().map(|d| d.process_id().value()) == Some(pid)
        {
            found = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found
}

/// Whether an alive node is named `name`.
pub fn has_alive_node_named(name: &str) -> Result<bool> {
    Ok(list_nodes()?
        .iter()
        .any(|n| n.state == "alive" && n.name == name))
}

/// Quiet iceoryx2 logging unless asked for (`IOX2_LOG_LEVEL`).
pub fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}
