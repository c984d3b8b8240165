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
    /// `true`: the explicit opt-in that a bulk array (`ParticleSnapshot`) needs to cross; it
    /// also needs `rate_hz` (at most [`MAX_BULK_RATE_HZ`]) and `stride` or `max_particles`.
    pub bulk: Option<bool>,
    /// Bulk topics: send every `stride`-th particle (records 0, stride, 2 stride, ...), 1 to
    /// [`MAX_STRIDE`].
    pub stride: Option<usize>,
    /// Bulk topics: send at most this many particles, 1 to [`MAX_BULK_PARTICLES`]; the stride
    /// grows (to `ceil(n / max_particles)`) when `stride` alone would send more.
    pub max_particles: Option<usize>,
}

/// Highest `rate_hz` of a bulk topic.
pub const MAX_BULK_RATE_HZ: f64 = 10.0;
/// Highest `stride` of a bulk topic.
pub const MAX_STRIDE: usize = 1_000_000;
/// Highest `max_particles` of a bulk topic (80 bytes each on the wire).
pub const MAX_BULK_PARTICLES: usize = 100_000;

/// How a bulk topic is down-sampled: records `0, s, 2s, ...` with
/// `s = max(stride, ceil(n / max_particles))`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sampling {
    /// Every `stride`-th record (>= 1).
    pub stride: usize,
    /// At most this many records (>= 1), if given.
    pub max_particles: Option<usize>,
}

impl Sampling {
    /// The stride used for `n` records.
    pub fn stride_for(&self, n: usize) -> usize {
        let by_max = self.max_particles.map_or(1, |m| n.div_ceil(m.max(1)));
        self.stride.max(by_max).max(1)
    }

    /// The indices of the records sent out of `n`.
    pub fn indices(&self, n: usize) -> impl Iterator<Item = usize> {
        (0..n).step_by(self.stride_for(n))
    }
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
    /// The down-sampling of a bulk topic (`None` for the compact messages).
    pub sampling: Option<Sampling>,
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
        let sampling = check_bulk(&at, kind, &t)?;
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
            sampling,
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

/// The bulk settings of topic `t` (`at` names it in errors): required and checked for a bulk
/// type, refused for the others.
fn check_bulk(at: &str, kind: Kind, t: &TopicConfig) -> Result<Option<Sampling>> {
    if !kind.bulk() {
        for (field, given) in [
            ("bulk", t.bulk.is_some()),
            ("stride", t.stride.is_some()),
            ("max_particles", t.max_particles.is_some()),
        ] {
            if given {
                bail!(
                    "{at}.{field}: only for a bulk topic (ParticleSnapshot); {} is a compact \
                     message",
                    kind.type_name()
                );
            }
        }
        return Ok(None);
    }
    if t.bulk != Some(true) {
        bail!(
            "{at}.bulk: {} is a bulk array (80 bytes a particle, every particle of the \
             specimen); it crosses only on request: set `bulk = true`, with `rate_hz` (> 0 and \
             <= {MAX_BULK_RATE_HZ}) and `stride` (1 to {MAX_STRIDE}) or `max_particles` (1 to \
             {MAX_BULK_PARTICLES})",
            kind.type_name()
        );
    }
    match t.rate_hz {
        Some(r) if r.is_finite() && r > 0.0 && r <= MAX_BULK_RATE_HZ => {}
        Some(r) => bail!(
            "{at}.rate_hz: {r} is out of range for a bulk topic; allowed > 0 and <= {MAX_BULK_RATE_HZ}"
        ),
        None => bail!(
            "{at}.rate_hz: missing; a bulk topic needs a rate limit, > 0 and <= {MAX_BULK_RATE_HZ}"
        ),
    }
    if let Some(s) = t.stride
        && !(1..=MAX_STRIDE).contains(&s)
    {
        bail!("{at}.stride: {s} is out of range; allowed 1 to {MAX_STRIDE}");
    }
    if let Some(m) = t.max_particles
        && !(1..=MAX_BULK_PARTICLES).contains(&m)
    {
        bail!("{at}.max_particles: {m} is out of range; allowed 1 to {MAX_BULK_PARTICLES}");
    }
    if t.stride.is_none() && t.max_particles.is_none() {
        bail!(
            "{at}.stride: missing; a bulk topic is down-sampled by `stride` (1 to {MAX_STRIDE}, \
             1 sends every particle) and/or `max_particles` (1 to {MAX_BULK_PARTICLES})"
        );
    }
    Ok(Some(Sampling {
        stride: t.stride.unwrap_or(1),
        max_particles: t.max_particles,
    }))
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

    fn particles(extra: &str) -> String {
        format!("run = \"r\"\n[[topic]]\nname = \"particles\"\ndirection = \"to_ros\"\n{extra}")
    }

    #[test]
    fn a_bulk_topic_needs_the_opt_in_a_rate_and_a_down_sampling() {
        let c = parse(
            &particles("bulk = true\nrate_hz = 2\nmax_particles = 500\n"),
            None,
        )
        .unwrap();
        assert_eq!(c.topics[0].kind, Kind::ParticleSnapshot);
        let s = c.topics[0].sampling.unwrap();
        assert_eq!(
            s,
            Sampling {
                stride: 1,
                max_particles: Some(500)
            }
        );
        let e = err(&particles("rate_hz = 2\nstride = 4\n"));
        assert!(
            e.contains("topic[0] `particles`.bulk") && e.contains("bulk = true"),
            "{e}"
        );
        let e = err(&particles("bulk = false\nrate_hz = 2\nstride = 4\n"));
        assert!(e.contains("`particles`.bulk"), "{e}");
        let e = err(&particles("bulk = true\nstride = 4\n"));
        assert!(
            e.contains("`particles`.rate_hz: missing") && e.contains("<= 10"),
            "{e}"
        );
        let e = err(&particles("bulk = true\nrate_hz = 50\nstride = 4\n"));
        assert!(
            e.contains("`particles`.rate_hz: 50") && e.contains("<= 10"),
            "{e}"
        );
        let e = err(&particles("bulk = true\nrate_hz = 2\n"));
        assert!(e.contains("`particles`.stride: missing"), "{e}");
        let e = err(&particles("bulk = true\nrate_hz = 2\nstride = 0\n"));
        assert!(
            e.contains("`particles`.stride: 0") && e.contains("1 to 1000000"),
            "{e}"
        );
        let e = err(&particles("bulk = true\nrate_hz = 2\nmax_particles = 0\n"));
        assert!(
            e.contains("`particles`.max_particles: 0") && e.contains("1 to 100000"),
            "{e}"
        );
        let e = err(&particles(
            "bulk = true\nrate_hz = 2\nmax_particles = 100001\n",
        ));
        assert!(e.contains("`particles`.max_particles: 100001"), "{e}");
        let e = err(
            "run = \"r\"\n[[topic]]\nname = \"cell_state\"\ndirection = \"to_ros\"\nstride = 2\n",
        );
        assert!(
            e.contains("`cell_state`.stride: only for a bulk topic"),
            "{e}"
        );
        let e = err(
            "run = \"r\"\n[[topic]]\nname = \"particles\"\ndirection = \"from_ros\"\nbulk = true\n",
        );
        assert!(e.contains(".direction"), "{e}");
    }

    #[test]
    fn down_sampling_takes_every_stride_th_record_and_caps_the_count() {
        let s = Sampling {
            stride: 4,
            max_particles: None,
        };
        assert_eq!(s.indices(10).collect::<Vec<_>>(), [0, 4, 8]);
        // max_particles raises the stride: ceil(1000 / 150) = 7 > 4
        let s = Sampling {
            stride: 4,
            max_particles: Some(150),
        };
        assert_eq!(s.stride_for(1000), 7);
        let idx: Vec<usize> = s.indices(1000).collect();
        assert_eq!(idx.len(), 143);
        assert_eq!(idx[1], 7);
        assert!(idx.len() <= 150);
        // the stride wins when it sends fewer
        let s = Sampling {
            stride: 10,
            max_particles: Some(500),
        };
        assert_eq!(s.indices(1000).count(), 100);
        let s = Sampling {
            stride: 1,
            max_particles: Some(3),
        };
        assert_eq!(s.indices(7).collect::<Vec<_>>(), [0, 3, 6]);
        assert_eq!(s.indices(0).count(), 0);
    }
}
