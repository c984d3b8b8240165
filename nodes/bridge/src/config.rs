//! The bridge's TOML configuration: which topics of a run cross, in which direction, at which
//! rate and with which DDS quality of service. Unknown fields are refused and every error
//! names the field (`topic[2].reliability: ...`).

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use serde::Deserialize;

use crate::kinds::Kind;

/// Default DDS history depth (the ROS 2 default profile's).
pub const DEFAULT_DEPTH: usize = 10;

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    /// Run id (a ROS 2 name token); `--run` overrides it.
    pub run: Option<String>,
    /// ROS 2 node name (default `dem_bridge`); the namespace is always `/dem/<run>`.
    pub node_name: Option<String>,
    /// DDS domain id (default: `ROS_DOMAIN_ID`, else 0).
    pub domain_id: Option<u16>,
    /// How often the bridge polls both sides, in milliseconds (default 2, 0.1 to 100).
    pub poll_ms: Option<f64>,
    /// The bridged topics.
    #[serde(default)]
    pub topic: Vec<TopicConfig>,
}

/// One bridged topic.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicConfig {
    /// Name relative to the run: `cell_state` is `/dem/<run>/cell_state` on iceoryx2 and
    /// `rt/dem/<run>/cell_state` on DDS.
    pub name: String,
    /// `dem_msgs` type (`CellState`, or `dem_msgs/msg/CellState`); default: the type the nodes
    /// publish on that name.
    #[serde(rename = "type")]
    pub type_name: Option<String>,
    /// `to_ros` (iceoryx2 -> DDS) or `from_ros` (DDS -> iceoryx2).
    pub direction: Direction,
    /// At most this many messages per second (> 0); default: every message. Towards ROS the
    /// newest message is kept and sent when the interval allows; from ROS the excess is dropped.
    pub rate_hz: Option<f64>,
    /// `reliable` (default) or `best_effort`.
    pub reliability: Option<Reliability>,
    /// History depth, 1 to 10000 (default 10).
    pub depth: Option<usize>,
    /// `volatile` (default) or `transient_local`.
    pub durability: Option<Durability>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    ToRos,
    FromRos,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    Reliable,
    BestEffort,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Durability {
    Volatile,
    TransientLocal,
}

/// A checked configuration.
#[derive(Debug, Clone)]
pub struct Config {
    pub run: String,
    pub node_name: String,
    pub domain_id: u16,
    pub poll: Duration,
    pub topics: Vec<Topic>,
}

/// A checked topic.
#[derive(Debug, Clone)]
pub struct Topic {
    pub name: String,
    pub kind: Kind,
    pub direction: Direction,
    pub min_interval: Option<Duration>,
    pub reliability: Reliability,
    pub depth: usize,
    pub durability: Durability,
}

impl Topic {
    /// `/dem/<run>/<name>`: the iceoryx2 service and the ROS 2 topic name.
    pub fn ros_name(&self, run: &str) -> String {
        format!("{}/{run}/{}", dem_msgs::NAMESPACE, self.name)
    }
}

/// Reads and checks a configuration file; `run` (from `--run`) overrides the file's.
pub fn load(path: &Path, run: Option<&str>) -> Result<Config> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse(&text, run).with_context(|| format!("{}", path.display()))
}

/// Parses and checks a configuration.
pub fn parse(text: &str, run: Option<&str>) -> Result<Config> {
    let file: FileConfig = toml::from_str(text).map_err(|e| anyhow!("{e}"))?;
    check(file, run)
}

fn check(file: FileConfig, run_arg: Option<&str>) -> Result<Config> {
    let run = match (run_arg, &file.run) {
        (Some(r), _) => r.to_string(),
        (None, Some(r)) => r.clone(),
        (None, None) => bail!("run: missing (give `run = \"...\"` in the file or --run)"),
    };
    dem_msgs::validate_token("run", &run).map_err(|e| anyhow!("run: {e}"))?;
    let node_name = file.node_name.unwrap_or_else(|| "dem_bridge".to_string());
    dem_msgs::validate_token("node", &node_name).map_err(|e| anyhow!("node_name: {e}"))?;
    let domain_id = match file.domain_id {
        Some(d) => d,
        None => match std::env::var("ROS_DOMAIN_ID") {
            Ok(v) if !v.trim().is_empty() => v
                .trim()
                .parse()
                .map_err(|_| anyhow!("ROS_DOMAIN_ID = {v:?}: not a domain id (0..=232)"))?,
            _ => 0,
        },
    };
    if domain_id > 232 {
        bail!("domain_id: {domain_id} is out of range; allowed 0..=232");
    }
    let poll_ms = file.poll_ms.unwrap_or(2.0);
    if !(poll_ms.is_finite() && (0.1..=100.0).contains(&poll_ms)) {
        bail!("poll_ms: {poll_ms} is out of range; allowed 0.1 to 100");
    }
    if file.topic.is_empty() {
        bail!("topic: no [[topic]] given; the bridge would do nothing");
    }
    let mut topics: Vec<Topic> = Vec::new();
    for (k, t) in file.topic.into_iter().enumerate() {
        let at = format!("topic[{k}] `{}`", t.name);
        check_name(&t.name).map_err(|e| anyhow!("{at}.name: {e}"))?;
        if let Some(other) = topics.iter().find(|o| o.name == t.name) {
            bail!(
                "{at}.name: `{}` is bridged already ({:?}); one direction per topic, so that \
                 nothing echoes back",
                t.name,
                other.direction
            );
        }
        let kind = match &t.type_name {
            Some(ty) => Kind::by_type(ty).ok_or_else(|| {
                anyhow!(
                    "{at}.type: unknown type `{ty}`; the bridged types are: {}",
                    Kind::names()
                )
            })?,
            None => Kind::by_topic(&t.name).ok_or_else(|| {
                anyhow!(
                    "{at}.type: missing, and `{}` is not a topic the nodes publish; give one \
                     of: {}",
                    t.name,
                    Kind::names()
                )
            })?,
        };
        if t.direction == Direction::FromRos && !kind.from_ros() {
            bail!(
                "{at}.direction: `from_ros` is not allowed for {}; commands from ROS 2 are: {} \
                 (the lock-step messages stay on shared memory)",
                kind.type_name(),
                Kind::from_ros_names()
            );
        }
        let min_interval = match t.rate_hz {
            None => None,
            Some(r) if r.is_finite() && r > 0.0 && r <= 1e6 => {
                Some(Duration::from_secs_f64(1.0 / r))
            }
            Some(r) => bail!("{at}.rate_hz: {r} is out of range; allowed > 0 and <= 1e6"),
        };
        let depth = t.depth.unwrap_or(DEFAULT_DEPTH);
        if !(1..=10_000).contains(&depth) {
            bail!("{at}.depth: {depth} is out of range; allowed 1 to 10000");
        }
        topics.push(Topic {
            name: t.name,
            kind,
            direction: t.direction,
            min_interval,
            reliability: t.reliability.unwrap_or(Reliability::Reliable),
            depth,
            durability: t.durability.unwrap_or(Durability::Volatile),
        });
    }
    Ok(Config {
        run,
        node_name,
        domain_id,
        poll: Duration::from_secs_f64(poll_ms / 1000.0),
        topics,
    })
}

/// A topic name relative to the run: name tokens separated by `/`.
fn check_name(name: &str) -> Result<()> {
    if name.is_empty() {
        bail!("must not be empty");
    }
    for token in name.split('/') {
        dem_msgs::validate_token("topic", token).map_err(|e| anyhow!("{e}"))?;
    }
    if name.len() + 16 > dem_msgs::MAX_TOPIC_LEN {
        bail!("`{name}` is too long");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        format!("{:#}", parse(text, None).unwrap_err())
    }

    #[test]
    fn a_full_config_parses() {
        let c = parse(
            r#"
            run = "demo"
            poll_ms = 1
            [[topic]]
            name = "cell_state"
            direction = "to_ros"
            rate_hz = 20
            reliability = "best_effort"
            depth = 5
            [[topic]]
            name = "servo_lifecycle"
            direction = "from_ros"
            "#,
            None,
        )
        .unwrap();
        assert_eq!(c.run, "demo");
        assert_eq!(c.node_name, "dem_bridge");
        assert_eq!(c.topics.len(), 2);
        assert_eq!(c.topics[0].kind, Kind::CellState);
        assert_eq!(c.topics[0].min_interval, Some(Duration::from_millis(50)));
        assert_eq!(c.topics[0].reliability, Reliability::BestEffort);
        assert_eq!(c.topics[1].kind, Kind::LifecycleCommand);
        assert_eq!(c.topics[1].depth, DEFAULT_DEPTH);
        assert_eq!(c.topics[0].ros_name("demo"), "/dem/demo/cell_state");
    }

    #[test]
    fn errors_name_the_field() {
        let e =
            err("run = \"r\"\n[[topic]]\nname = \"cell_state\"\ndirection = \"to_ros\"\nqos = 1\n");
        assert!(e.contains("qos"), "{e}");
        let e = err("run = \"r\"\n[[topic]]\nname = \"cell_state\"\ndirection = \"sideways\"\n");
        assert!(e.contains("direction") || e.contains("sideways"), "{e}");
        let e = err(
            "run = \"r\"\n[[topic]]\nname = \"cell_state\"\ndirection = \"to_ros\"\nrate_hz = -1\n",
        );
        assert!(e.contains("topic[0] `cell_state`.rate_hz"), "{e}");
        let e = err(
            "run = \"r\"\n[[topic]]\nname = \"cell_state\"\ndirection = \"to_ros\"\ndepth = 0\n",
        );
        assert!(e.contains("topic[0] `cell_state`.depth"), "{e}");
        let e = err("run = \"r\"\n[[topic]]\nname = \"cell_state\"\ndirection = \"from_ros\"\n");
        assert!(
            e.contains(".direction") && e.contains("LifecycleCommand"),
            "{e}"
        );
        let e = err("run = \"r\"\n[[topic]]\nname = \"mystery\"\ndirection = \"to_ros\"\n");
        assert!(e.contains("topic[0] `mystery`.type"), "{e}");
        let e =
            err("run = \"r\"\n[[topic]]\nname = \"x\"\ntype = \"Nope\"\ndirection = \"to_ros\"\n");
        assert!(e.contains(".type: unknown type `Nope`"), "{e}");
        let e =
            err("run = \"bad-run\"\n[[topic]]\nname = \"cell_state\"\ndirection = \"to_ros\"\n");
        assert!(e.starts_with("run:"), "{e}");
        let e = err("[[topic]]\nname = \"cell_state\"\ndirection = \"to_ros\"\n");
        assert!(e.starts_with("run: missing"), "{e}");
        let e = err(
            "run = \"r\"\n[[topic]]\nname = \"a//b\"\ntype = \"Event\"\ndirection = \"to_ros\"\n",
        );
        assert!(e.contains(".name"), "{e}");
        let e = err(
            "run = \"r\"\n[[topic]]\nname = \"events\"\ndirection = \"to_ros\"\n\
             [[topic]]\nname = \"events\"\ndirection = \"to_ros\"\n",
        );
        assert!(e.contains("topic[1] `events`.name"), "{e}");
        let e = err(
            "run = \"r\"\nverbose = true\n[[topic]]\nname = \"events\"\ndirection = \"to_ros\"\n",
        );
        assert!(e.contains("verbose"), "{e}");
    }
}
