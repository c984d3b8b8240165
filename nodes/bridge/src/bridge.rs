//! The bridge node: one iceoryx2 node and one ROS 2 node (`dem_bridge` in namespace
//! `/dem/<run>`), and for every configured topic a pump that moves messages one way.
//!
//! * `to_ros`: an iceoryx2 subscriber of `/dem/<run>/<name>` and a DDS writer of
//!   `rt/dem/<run>/<name>` (type `dem_msgs::msg::dds_::<Type>_`, CDR by the codec of
//!   `dem_msgs::wire`). Locally invalid messages are not forwarded.
//! * `from_ros`: a DDS reader and an iceoryx2 publisher. Every sample is decoded field by field
//!   ([`crate::decode`]) and validated by the type's `validate()` (what every local subscriber
//!   does) before it is published on shared memory; a refused sample is logged and reported as
//!   an [`Event`] of code [`CODE_BRIDGE_REJECTED`] on `/dem/<run>/events`, naming the field.
//!
//! The bridge only adds a subscriber or a publisher to services the nodes already have; it
//! changes nothing on the shared-memory path.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context as _, Result, anyhow};
use dem_msgs::{Event, Header, MsgError, Severity, wire};
use dem_ports::{self as ports, Svc};
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node as RosNode, NodeName, NodeOptions,
    Publisher as RosPublisher, QosProfile, Subscription,
    qos::{Durability, History, Reliability, WhenFull},
};
use serde::Serialize;

use crate::config::{self, Config, Direction, Topic};
use crate::decode::{Decoded, Fieldwise, Seed};
use crate::kinds::Kind;

/// Event code of a DDS sample the bridge refused (a node-specific code of `dem_msgs/Event`).
pub const CODE_BRIDGE_REJECTED: u32 = 32;

/// A zero-copy message the bridge carries.
pub trait Bridged: Copy + std::fmt::Debug + ZeroCopySend + 'static {
    /// Its CDR twin.
    type Wire: Serialize + std::fmt::Debug + 'static;
    const NAME: &'static str;
    fn to_wire(&self) -> Self::Wire;
    fn check(&self) -> Result<(), MsgError>;
}

macro_rules! bridged {
    ($($ty:ident),*) => {$(
        impl Bridged for dem_msgs::$ty {
            type Wire = wire::$ty;
            const NAME: &'static str = stringify!($ty);
            fn to_wire(&self) -> wire::$ty {
                self.into()
            }
            fn check(&self) -> Result<(), MsgError> {
                self.validate()
            }
        }
    )*};
}

bridged!(
    CellState,
    JobProgress,
    JobResult,
    Event,
    NodeState,
    ServoInput,
    ServoCommand,
    LifecycleCommand,
    SetpointCommand
);

/// Counters of one topic.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Stats {
    /// Messages read from the source side.
    pub received: u64,
    /// Messages written to the other side.
    pub forwarded: u64,
    /// Messages left out by the rate limit.
    pub rate_limited: u64,
    /// Messages refused (invalid; from ROS 2: malformed or out of range).
    pub rejected: u64,
    /// Writes that failed.
    pub write_errors: u64,
}

/// What the pumps share: the iceoryx2 node and the run's event publisher (created at the first
/// refusal, so a bridge that refuses nothing takes no publisher slot of `events`).
pub struct Shared {
    iox: Node<Svc>,
    run: String,
    events: Option<IoxPublisher<Svc, Event, ()>>,
}

impl Shared {
    /// Logs a refused sample and reports it on `/dem/<run>/events`.
    fn reject(&mut self, topic: &str, reason: &str) {
        let text = format!("dem_bridge refused a DDS sample on rt{topic}: {reason}");
        eprintln!("dem-bridge: {text}");
        if self.events.is_none() {
            match ports::pubsub::<Event>(&self.iox, &self.run, dem_msgs::topics::EVENTS)
                .and_then(|s| s.publisher_builder().create().map_err(Into::into))
            {
                Ok(p) => self.events = Some(p),
                Err(e) => {
                    eprintln!("dem-bridge: no event publisher, the refusal is only logged: {e:#}");
                    return;
                }
            }
        }
        if let (Some(p), Ok(mut e)) = (
            &self.events,
            Event::new(
                Header::now(0, 0.0),
                Severity::Warn,
                CODE_BRIDGE_REJECTED,
                "",
            ),
        ) {
            e.set_text_truncated(&text);
            if let Err(err) = p.send_copy(e) {
                eprintln!("dem-bridge: publishing the refusal event: {err:?}");
            }
        }
    }
}

/// One direction of one topic.
pub trait Pump {
    fn topic(&self) -> &Topic;
    fn pump(&mut self, now: Instant, shared: &mut Shared) -> Result<()>;
    fn stats(&self) -> &Stats;
}

fn qos(t: &Topic) -> QosProfile {
    let mut q = QosProfile::publisher_default();
    q.reliability = match t.reliability {
        config::Reliability::Reliable => Reliability::Reliable {
            when_full: WhenFull::DEFAULT,
        },
        config::Reliability::BestEffort => Reliability::BestEffort,
    };
    q.history = History::KeepLast { depth: t.depth };
    q.durability = match t.durability {
        config::Durability::Volatile => Durability::Volatile,
        config::Durability::TransientLocal => Durability::TransientLocal,
    };
    q
}

fn ros_topic(node: &mut RosNode, run: &str, t: &Topic) -> Result<ros2_client::dds::rustdds::Topic> {
    let full = t.ros_name(run);
    let name = Name::parse(&full).map_err(|e| anyhow!("ROS 2 name {full}: {e:?}"))?;
    node.create_topic(
        &name,
        MessageTypeName::new(dem_msgs::PACKAGE, t.kind.type_name()),
        &qos(t),
    )
    .map_err(|e| anyhow!("creating DDS topic rt{full}: {e:?}"))
}

/// Writes `m` to DDS, counting it as forwarded or as a write error (the first three logged).
fn write<W: Serialize + std::fmt::Debug>(
    publisher: &RosPublisher<W>,
    m: W,
    stats: &mut Stats,
    full: &str,
) {
    match publisher.publish(m) {
        Ok(()) => stats.forwarded += 1,
        Err(e) => {
            stats.write_errors += 1;
            if stats.write_errors <= 3 {
                eprintln!("dem-bridge: writing rt{full}: {e:?}");
            }
        }
    }
}

/// iceoryx2 -> DDS.
struct ToRos<T: Bridged> {
    topic: Topic,
    full: String,
    sub: IoxSubscriber<Svc, T, ()>,
    publisher: RosPublisher<T::Wire>,
    pending: Option<T>,
    last_sent: Option<Instant>,
    stats: Stats,
}

impl<T: Bridged> ToRos<T> {
    fn new(topic: &Topic, shared: &Shared, node: &mut RosNode) -> Result<Self> {
        let full = topic.ros_name(&shared.run);
        let sub = ports::pubsub::<T>(&shared.iox, &shared.run, &topic.name)?
            .subscriber_builder()
            .buffer_size(ports::BUFFER)
            .create()
            .with_context(|| format!("subscribing to {full}"))?;
        let t = ros_topic(node, &shared.run, topic)?;
        let publisher = node
            .create_publisher::<T::Wire>(&t, None)
            .map_err(|e| anyhow!("creating the DDS writer of rt{full}: {e:?}"))?;
        Ok(ToRos {
            topic: topic.clone(),
            full,
            sub,
            publisher,
            pending: None,
            last_sent: None,
            stats: Stats::default(),
        })
    }

    fn send(&mut self, m: &T, now: Instant) {
        write(&self.publisher, m.to_wire(), &mut self.stats, &self.full);
        self.last_sent = Some(now);
    }
}

impl<T: Bridged> Pump for ToRos<T> {
    fn topic(&self) -> &Topic {
        &self.topic
    }

    fn stats(&self) -> &Stats {
        &self.stats
    }

    fn pump(&mut self, now: Instant, _shared: &mut Shared) -> Result<()> {
        while let Some(sample) = self
            .sub
            .receive()
            .with_context(|| format!("receiving {}", self.full))?
        {
            let m = *sample;
            drop(sample);
            self.stats.received += 1;
            if let Err(e) = m.check() {
                self.stats.rejected += 1;
                if self.stats.rejected <= 3 {
                    eprintln!(
                        "dem-bridge: not forwarding an invalid message of {}: {e}",
                        self.full
                    );
                }
                continue;
            }
            match self.topic.min_interval {
                None => self.send(&m, now),
                Some(_) => {
                    if self.pending.replace(m).is_some() {
                        self.stats.rate_limited += 1;
                    }
                }
            }
        }
        if let (Some(interval), Some(m)) = (self.topic.min_interval, self.pending)
            && self
                .last_sent
                .is_none_or(|t| now.duration_since(t) >= interval)
        {
            self.pending = None;
            self.send(&m, now);
        }
        Ok(())
    }
}

/// DDS -> iceoryx2.
struct FromRos<T: Bridged> {
    topic: Topic,
    full: String,
    sub: Subscription<Decoded<T::Wire>>,
    publisher: IoxPublisher<Svc, T, ()>,
    last_sent: Option<Instant>,
    stats: Stats,
}

impl<T> FromRos<T>
where
    T: Bridged + TryFrom<T::Wire, Error = MsgError>,
    T::Wire: Fieldwise,
{
    fn new(topic: &Topic, shared: &Shared, node: &mut RosNode) -> Result<Self> {
        let full = topic.ros_name(&shared.run);
        let publisher = ports::pubsub::<T>(&shared.iox, &shared.run, &topic.name)?
            .publisher_builder()
            .create()
            .with_context(|| format!("creating a publisher of {full}"))?;
        let t = ros_topic(node, &shared.run, topic)?;
        let sub = node
            .create_subscription::<Decoded<T::Wire>>(&t, None)
            .map_err(|e| anyhow!("creating the DDS reader of rt{full}: {e:?}"))?;
        Ok(FromRos {
            topic: topic.clone(),
            full,
            sub,
            publisher,
            last_sent: None,
            stats: Stats::default(),
        })
    }
}

impl<T> Pump for FromRos<T>
where
    T: Bridged + TryFrom<T::Wire, Error = MsgError>,
    T::Wire: Fieldwise,
{
    fn topic(&self) -> &Topic {
        &self.topic
    }

    fn stats(&self) -> &Stats {
        &self.stats
    }

    fn pump(&mut self, now: Instant, shared: &mut Shared) -> Result<()> {
        loop {
            let decoded = match self.sub.take_seed(Seed::<T::Wire>::new()) {
                Ok(Some((d, _info))) => d,
                Ok(None) => break,
                Err(e) => {
                    self.stats.received += 1;
                    self.stats.rejected += 1;
                    shared.reject(&self.full, &format!("{} could not be read: {e:?}", T::NAME));
                    break;
                }
            };
            self.stats.received += 1;
            let checked = decoded
                .map_err(|r| format!("{}.{}: {}", T::NAME, r.field, r.detail))
                .and_then(|w| T::try_from(w).map_err(|e| e.to_string()));
            let m = match checked {
                Ok(m) => m,
                Err(reason) => {
                    self.stats.rejected += 1;
                    shared.reject(&self.full, &reason);
                    continue;
                }
            };
            if let (Some(interval), Some(last)) = (self.topic.min_interval, self.last_sent)
                && now.duration_since(last) < interval
            {
                self.stats.rate_limited += 1;
                continue;
            }
            match self.publisher.send_copy(m) {
                Ok(_) => self.stats.forwarded += 1,
                Err(e) => {
                    self.stats.write_errors += 1;
                    eprintln!("dem-bridge: publishing on {}: {e:?}", self.full);
                }
            }
            self.last_sent = Some(now);
        }
        Ok(())
    }
}

macro_rules! by_kind {
    ($kind:expr, $make:ident, $($args:expr),*) => {
        match $kind {
            Kind::CellState => $make::<dem_msgs::CellState>($($args),*),
            Kind::JobProgress => $make::<dem_msgs::JobProgress>($($args),*),
            Kind::JobResult => $make::<dem_msgs::JobResult>($($args),*),
            Kind::Event => $make::<dem_msgs::Event>($($args),*),
            Kind::NodeState => $make::<dem_msgs::NodeState>($($args),*),
            Kind::ServoInput => $make::<dem_msgs::ServoInput>($($args),*),
            Kind::ServoCommand => $make::<dem_msgs::ServoCommand>($($args),*),
            Kind::LifecycleCommand => $make::<dem_msgs::LifecycleCommand>($($args),*),
            Kind::SetpointCommand => $make::<dem_msgs::SetpointCommand>($($args),*),
            Kind::ParticleSnapshot => snapshot_to_ros($($args),*),
        }
    };
}

/// iceoryx2 -> DDS of the particle snapshot slices (`[ParticleRecord]` with a
/// `SnapshotHeader`), down-sampled ([`config::Sampling`]) and rate-limited: the newest valid
/// snapshot is kept, reduced to its sampled records, and sent when the interval allows.
struct SnapshotToRos {
    topic: Topic,
    full: String,
    sampling: config::Sampling,
    sub: IoxSubscriber<Svc, [dem_msgs::ParticleRecord], dem_msgs::SnapshotHeader>,
    publisher: RosPublisher<wire::ParticleSnapshot>,
    pending: Option<wire::ParticleSnapshot>,
    last_sent: Option<Instant>,
    stats: Stats,
}

impl SnapshotToRos {
    fn new(topic: &Topic, shared: &Shared, node: &mut RosNode) -> Result<Self> {
        let full = topic.ros_name(&shared.run);
        let sampling = topic
            .sampling
            .with_context(|| format!("{full}: a bulk topic without its down-sampling"))?;
        let sub = ports::slice_pubsub_for::<dem_msgs::ParticleRecord>(
            &shared.iox,
            &shared.run,
            &topic.name,
        )?
        .subscriber_builder()
        .create()
        .with_context(|| format!("subscribing to {full}"))?;
        let t = ros_topic(node, &shared.run, topic)?;
        let publisher = node
            .create_publisher::<wire::ParticleSnapshot>(&t, None)
            .map_err(|e| anyhow!("creating the DDS writer of rt{full}: {e:?}"))?;
        Ok(SnapshotToRos {
            topic: topic.clone(),
            full,
            sampling,
            sub,
            publisher,
            pending: None,
            last_sent: None,
            stats: Stats::default(),
        })
    }
}

/// The down-sampled DDS form of a particle snapshot: the header and cell as they are, the
/// records at [`config::Sampling::indices`].
pub fn down_sample(
    header: &dem_msgs::SnapshotHeader,
    records: &[dem_msgs::ParticleRecord],
    sampling: &config::Sampling,
) -> wire::ParticleSnapshot {
    wire::ParticleSnapshot {
        header: (&header.header).into(),
        cell_matrix: header.cell_matrix,
        particles: sampling
            .indices(records.len())
            .map(|i| (&records[i]).into())
            .collect(),
    }
}

impl Pump for SnapshotToRos {
    fn topic(&self) -> &Topic {
        &self.topic
    }

    fn stats(&self) -> &Stats {
        &self.stats
    }

    fn pump(&mut self, now: Instant, _shared: &mut Shared) -> Result<()> {
        while let Some(sample) = self
            .sub
            .receive()
            .with_context(|| format!("receiving {}", self.full))?
        {
            self.stats.received += 1;
            let header = *sample.user_header();
            let records = sample.payload();
            if let Err(e) = header.validate_particles(records) {
                self.stats.rejected += 1;
                if self.stats.rejected <= 3 {
                    eprintln!(
                        "dem-bridge: not forwarding an invalid snapshot of {}: {e}",
                        self.full
                    );
                }
                continue;
            }
            if self
                .pending
                .replace(down_sample(&header, records, &self.sampling))
                .is_some()
            {
                self.stats.rate_limited += 1;
            }
        }
        let interval = self.topic.min_interval.unwrap_or_default();
        if self
            .last_sent
            .is_none_or(|t| now.duration_since(t) >= interval)
            && let Some(m) = self.pending.take()
        {
            write(&self.publisher, m, &mut self.stats, &self.full);
            self.last_sent = Some(now);
        }
        Ok(())
    }
}

fn snapshot_to_ros(t: &Topic, s: &Shared, n: &mut RosNode) -> Result<Box<dyn Pump>> {
    Ok(Box::new(SnapshotToRos::new(t, s, n)?))
}

fn to_ros<T: Bridged>(t: &Topic, s: &Shared, n: &mut RosNode) -> Result<Box<dyn Pump>> {
    Ok(Box::new(ToRos::<T>::new(t, s, n)?))
}

fn from_ros_lifecycle(t: &Topic, s: &Shared, n: &mut RosNode) -> Result<Box<dyn Pump>> {
    Ok(Box::new(FromRos::<dem_msgs::LifecycleCommand>::new(
        t, s, n,
    )?))
}

fn from_ros_setpoint(t: &Topic, s: &Shared, n: &mut RosNode) -> Result<Box<dyn Pump>> {
    Ok(Box::new(FromRos::<dem_msgs::SetpointCommand>::new(
        t, s, n,
    )?))
}

/// A running bridge.
pub struct Bridge {
    pub config: Config,
    shared: Shared,
    pumps: Vec<Box<dyn Pump>>,
    // dropped last: the DDS entities above belong to it
    _node: RosNode,
    _context: Context,
}

impl Bridge {
    /// Opens both sides of every configured topic.
    pub fn new(config: Config) -> Result<Self> {
        let iox = ports::node(&format!("{}_{}", config.node_name, config.run))
            .or_else(|_| ports::node(&config.node_name))?;
        let shared = Shared {
            iox,
            run: config.run.clone(),
            events: None,
        };
        let context = Context::with_options(ContextOptions::new().domain_id(config.domain_id))
            .map_err(|e| {
                anyhow!(
                    "creating the DDS participant (domain {}): {e:?}",
                    config.domain_id
                )
            })?;
        let ns = format!("{}/{}", dem_msgs::NAMESPACE, config.run);
        let node_name = NodeName::new(&ns, &config.node_name)
            .map_err(|e| anyhow!("ROS 2 node name {ns}/{}: {e:?}", config.node_name))?;
        let mut node = context
            .new_node(
                node_name,
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(|e| anyhow!("creating the ROS 2 node: {e:?}"))?;
        let mut pumps = Vec::new();
        for t in &config.topics {
            let pump = match t.direction {
                Direction::ToRos => by_kind!(t.kind, to_ros, t, &shared, &mut node),
                Direction::FromRos => match t.kind {
                    Kind::LifecycleCommand => from_ros_lifecycle(t, &shared, &mut node),
                    Kind::SetpointCommand => from_ros_setpoint(t, &shared, &mut node),
                    other => Err(anyhow!("{}: from_ros is not supported", other.type_name())),
                },
            }
            .with_context(|| format!("topic `{}`", t.name))?;
            pumps.push(pump);
        }
        Ok(Bridge {
            config,
            shared,
            pumps,
            _node: node,
            _context: context,
        })
    }

    /// One pass over every topic.
    pub fn step(&mut self) -> Result<()> {
        let now = Instant::now();
        for p in &mut self.pumps {
            p.pump(now, &mut self.shared)?;
        }
        Ok(())
    }

    /// Pumps every `poll` until `stop` is set.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<()> {
        while !stop.load(Ordering::Relaxed) {
            self.step()?;
            std::thread::sleep(self.config.poll);
        }
        Ok(())
    }

    /// `(topic, direction, counters)` of every topic.
    pub fn stats(&self) -> Vec<(String, Direction, Stats)> {
        self.pumps
            .iter()
            .map(|p| {
                (
                    p.topic().name.clone(),
                    p.topic().direction,
                    p.stats().clone(),
                )
            })
            .collect()
    }

    /// One line per topic: what goes where.
    pub fn describe(&self) -> Vec<String> {
        let run = &self.config.run;
        self.pumps
            .iter()
            .map(|p| {
                let t = p.topic();
                let full = t.ros_name(run);
                let arrow = match t.direction {
                    Direction::ToRos => format!("{full} -> rt{full}"),
                    Direction::FromRos => format!("rt{full} -> {full}"),
                };
                let rate = t
                    .min_interval
                    .map(|i| format!(", at most {:.6} Hz", 1.0 / i.as_secs_f64()))
                    .unwrap_or_default();
                format!(
                    "{arrow} ({}, {:?}, depth {}, {:?}{rate})",
                    t.kind.dds_type_name(),
                    t.reliability,
                    t.depth,
                    t.durability
                )
            })
            .collect()
    }
}

/// Runs a bridge until SIGINT/SIGTERM; prints the counters at the end.
pub fn run_until_signalled(config: Config) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    let mut bridge = Bridge::new(config)?;
    eprintln!(
        "dem-bridge: ROS 2 node {}/{}/{} on DDS domain {}",
        dem_msgs::NAMESPACE,
        bridge.config.run,
        bridge.config.node_name,
        bridge.config.domain_id
    );
    for line in bridge.describe() {
        eprintln!("dem-bridge:   {line}");
    }
    eprintln!("dem-bridge: ready");
    let result = bridge.run(&stop);
    for (name, dir, s) in bridge.stats() {
        eprintln!(
            "dem-bridge: {name} {dir:?}: received {}, forwarded {}, rate-limited {}, refused {}, write errors {}",
            s.received, s.forwarded, s.rate_limited, s.rejected, s.write_errors
        );
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use dem_msgs::{ParticleRecord, RosMessage, SnapshotHeader, SnapshotKind};

    /// The down-sampled snapshot is what the sampling selects, and its CDR form (the one the
    /// DDS writer sends, by the codec the MCAP recorder uses) decodes back to the same records.
    #[test]
    fn a_down_sampled_snapshot_round_trips_through_cdr() {
        let n = 1000;
        let records: Vec<ParticleRecord> = (0..n)
            .map(|i| {
                let x = i as f64;
                ParticleRecord {
                    x,
                    y: -x / 3.0,
                    vx: 0.1 * x,
                    vy: 1e-9,
                    omega: -0.5,
                    radius: 0.5 + x / 4096.0,
                    mass: 1.0 + x,
                    fx: x.sin(),
                    fy: x.cos(),
                    torque: 1e-300 * x,
                }
            })
            .collect();
        let header = SnapshotHeader::new(
            Header {
                stamp_ns: 7,
                step: 1234,
                time: 0.1,
            },
            [30.0, 0.5, -0.5, 31.0],
            SnapshotKind::Particles,
            n as u32,
        );
        let sampling = config::Sampling {
            stride: 4,
            max_particles: Some(150),
        };
        let w = down_sample(&header, &records, &sampling);
        assert_eq!(w.particles.len(), 143);
        assert_eq!(w.header.step, 1234);
        assert_eq!(w.cell_matrix, header.cell_matrix);
        let owned = dem_msgs::ParticleSnapshot::try_from(w.clone()).unwrap();
        let bytes = owned.to_cdr();
        // the DDS writer serialises the wire form itself: the same bytes after the
        // encapsulation header
        let mut body = Vec::new();
        cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut body, &w).unwrap();
        assert_eq!(&bytes[4..4 + body.len()], &body[..]);
        let back = dem_msgs::ParticleSnapshot::from_cdr(&bytes).unwrap();
        assert_eq!(back, owned);
        assert_eq!(back.header.count, 143);
        for (j, r) in back.particles.iter().enumerate() {
            assert_eq!(*r, records[7 * j], "record {}", 7 * j);
        }
    }
}
