//! [`Recorder`]: subscribes to the topics of a run over iceoryx2 and writes every sample to an
//! MCAP file: the fixed-size topics, and the snapshot slices (topics ending in `particles` or
//! `contacts`) as `ParticleSnapshot` / `ContactSnapshot` messages. The results topics of a
//! campaign (`dem_ports::is_results_topic`) are opened with their loss-free quality of service:
//! their publishers wait for the recorder instead of overwriting.
//!
//! **Waiting.** The topics have no wake-up events (only the lock step has), so the recorder
//! polls: it drains every subscriber with `receive()`, then sleeps until the next pass, at a
//! fixed interval ([`Recorder::interval`]) that follows from the subscriber buffers and the
//! rates to record without loss. A subscriber of a topic with safe overflow holds `b` samples
//! and the oldest is overwritten when it is full, so a topic published at `r` Hz must be
//! drained every `b / r` seconds; the recorder drains every `b / (2 r)` seconds, half that, so
//! that a pass which wakes late by as much again still loses nothing. `r` is
//! [`RecorderConfig::max_rate_hz`] (40 kHz) for the fixed-size topics, whose subscribers take
//! the most the service allows ([`dem_ports::max_buffer`]: 1024 `CellState`s, 12.8 ms
//! between passes; about 900 `Event`s, so 11.4 ms for a worker's recorder), and [`RecorderConfig::max_slice_rate_hz`] (4 kHz) for the snapshot slices
//! (8 slices: 1 ms). The loss-free results topics set no bound (their publishers wait for
//! the recorder); [`RecorderConfig::poll_max`] (20 ms) caps the interval, and with it that
//! wait and the reaction to `stop`. The guarantee holds from the first sample after a quiet
//! spell as well as while samples flow. A worker's recorder wakes about 90 times a second,
//! busy or idle (it woke 1000 to 5000 times a second with 8-sample buffers and a 0.2-1 ms
//! sleep, which cost 2-5 % of a core on this machine, almost all of it in the wake-ups).
//!
//! Every received sample is validated (`dem_msgs` `validate`) before it is written: a sample
//! that fails is counted as invalid and not written (its CDR form would not be faithful).

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use dem_msgs::{
    ContactRecord, ContactSnapshot, ParticleRecord, ParticleSnapshot, RosMessage, SnapshotHeader,
    wall_clock_ns,
};
use dem_ports::{self as ports, Svc};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::Node;
use iceoryx2::service::port_factory::PortFactory as _;

use crate::kinds::{FixedMessage, Kind, SliceKind, is_canonical};
use crate::with_fixed_kind;
use crate::writer::{McapWriter, WriteStats};

/// What and how to record.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderConfig {
    /// Run id: the services are `/dem/<run>/<topic>`.
    pub run: String,
    /// Topics relative to the run; each one's type follows from its last segment
    /// ([`Kind::for_topic`]).
    pub topics: Vec<String>,
    /// Highest publication rate of one fixed-size topic that is recorded without loss, Hz
    /// (1..=1e6; default 40 000). The interval between passes follows from it and the
    /// subscriber buffers (module doc).
    pub max_rate_hz: f64,
    /// The same for the snapshot slice topics (`particles`, `contacts`) with safe overflow, Hz
    /// (1..=1e6; default 4000): their buffers hold only [`dem_ports::BUFFER`] slices.
    pub max_slice_rate_hz: f64,
    /// Longest sleep between passes (100 µs..=1 s; default 20 ms): bounds the wait of a
    /// loss-free publisher for a full recorder and the reaction to `stop`.
    pub poll_max: Duration,
    /// Close the open chunk and flush the file this often (bounds what a kill loses).
    pub flush_every: Duration,
    /// iceoryx2 node name.
    pub node_name: String,
}

impl RecorderConfig {
    /// Records the default topics ([`crate::DEFAULT_TOPICS`]) of `run`.
    pub fn new(run: &str) -> Self {
        RecorderConfig {
            run: run.to_string(),
            topics: crate::DEFAULT_TOPICS
                .iter()
                .map(|t| t.to_string())
                .collect(),
            max_rate_hz: DEFAULT_MAX_RATE_HZ,
            max_slice_rate_hz: DEFAULT_MAX_SLICE_RATE_HZ,
            poll_max: DEFAULT_POLL_MAX,
            flush_every: Duration::from_secs(1),
            node_name: "recorder".to_string(),
        }
    }

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [
            ("max_rate_hz", self.max_rate_hz),
            ("max_slice_rate_hz", self.max_slice_rate_hz),
        ] {
            if !(v.is_finite() && (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&v)) {
                bail!("recorder {field} = {v} Hz: must be within {MIN_RATE_HZ}..={MAX_RATE_HZ} Hz");
            }
        }
        if !(MIN_POLL_MAX..=MAX_POLL_MAX).contains(&self.poll_max) {
            bail!(
                "recorder poll_max = {} µs: must be within {}..={} µs",
                self.poll_max.as_micros(),
                MIN_POLL_MAX.as_micros(),
                MAX_POLL_MAX.as_micros()
            );
        }
        Ok(())
    }
}

/// Default [`RecorderConfig::max_rate_hz`], Hz.
pub const DEFAULT_MAX_RATE_HZ: f64 = 40_000.0;
/// Default [`RecorderConfig::max_slice_rate_hz`], Hz.
pub const DEFAULT_MAX_SLICE_RATE_HZ: f64 = 4_000.0;
/// Default [`RecorderConfig::poll_max`].
pub const DEFAULT_POLL_MAX: Duration = Duration::from_millis(20);
/// Lowest rate accepted for [`RecorderConfig::max_rate_hz`] and `max_slice_rate_hz`, Hz.
pub const MIN_RATE_HZ: f64 = 1.0;
/// Highest rate accepted for [`RecorderConfig::max_rate_hz`] and `max_slice_rate_hz`, Hz.
pub const MAX_RATE_HZ: f64 = 1.0e6;
/// Shortest [`RecorderConfig::poll_max`].
pub const MIN_POLL_MAX: Duration = Duration::from_micros(100);
/// Longest [`RecorderConfig::poll_max`].
pub const MAX_POLL_MAX: Duration = Duration::from_secs(1);

/// The time within which a subscriber of `buffer` samples must be drained so that a topic
/// published at `rate_hz` loses nothing, with the factor 2 of headroom of the module doc.
fn drain_within(buffer: usize, rate_hz: f64) -> Duration {
    Duration::from_secs_f64(buffer as f64 / (2.0 * rate_hz))
}

/// Counts of one topic.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TopicCounts {
    /// Samples received and written.
    pub written: u64,
    /// Samples refused by `validate()` (not written).
    pub invalid: u64,
    /// Written samples whose bytes a replay will not reproduce exactly (see
    /// [`crate::is_canonical`]).
    pub non_canonical: u64,
}

/// What a recorder recorded, per topic relative to the run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordSummary {
    /// Per topic.
    pub topics: BTreeMap<String, TopicCounts>,
}

impl RecordSummary {
    /// Samples written over all topics.
    pub fn written(&self) -> u64 {
        self.topics.values().map(|t| t.written).sum()
    }

    /// The one-line JSON form: `{"messages": {topic: n}, "total": n, "invalid": {...}, ...}`.
    pub fn to_json(&self) -> serde_json::Value {
        let per = |f: fn(&TopicCounts) -> u64| {
            self.topics
                .iter()
                .map(|(k, v)| (k.clone(), serde_json::Value::from(f(v))))
                .collect::<serde_json::Map<_, _>>()
        };
        serde_json::json!({
            "messages": per(|c| c.written),
            "total": self.written(),
            "invalid": per(|c| c.invalid),
            "non_canonical": per(|c| c.non_canonical),
        })
    }
}

trait Port<W: Write + Seek> {
    fn name(&self) -> &str;
    fn counts(&self) -> &TopicCounts;
    /// Writes every pending sample, at most [`MAX_PER_PASS`]; returns how many were received.
    fn drain(&mut self, writer: &mut McapWriter<W>) -> Result<usize>;
    /// How soon after a pass the next one must come for this topic to lose nothing at its
    /// highest rate; `None` for a loss-free topic (its publisher waits).
    fn drain_within(&self) -> Option<Duration>;
}

struct SubPort<T: FixedMessage> {
    name: String,
    topic: String,
    sub: Subscriber<Svc, T, ()>,
    counts: TopicCounts,
    warned: bool,
    drain_within: Option<Duration>,
}

/// Most samples taken from one subscriber in one pass (keeps the other topics served); a pass
/// that takes this many from a subscriber is followed by another one at once.
const MAX_PER_PASS: usize = 1024;
// a full buffer is drained in one pass
const _: () = assert!(MAX_PER_PASS >= ports::MAX_BUFFER && MAX_PER_PASS >= ports::BUFFER);

impl<T: FixedMessage, W: Write + Seek> Port<W> for SubPort<T> {
    fn name(&self) -> &str {
        &self.name
    }

    fn counts(&self) -> &TopicCounts {
        &self.counts
    }

    fn drain_within(&self) -> Option<Duration> {
        self.drain_within
    }

    fn drain(&mut self, writer: &mut McapWriter<W>) -> Result<usize> {
        let mut n = 0;
        while n < MAX_PER_PASS {
            let Some(sample) = self
                .sub
                .receive()
                .with_context(|| format!("receiving from {}", self.topic))?
            else {
                break;
            };
            let msg: T = *sample;
            drop(sample);
            n += 1;
            if let Err(e) = msg.check() {
                self.counts.invalid += 1;
                if !self.warned {
                    self.warned = true;
                    eprintln!(
                        "dem-recorder: {}: not recording an invalid {} ({e}); further ones are \
                         only counted",
                        self.topic,
                        T::TYPE_NAME
                    );
                }
                continue;
            }
            if !is_canonical(&msg) {
                self.counts.non_canonical += 1;
            }
            writer.write_stamped(&self.topic, &msg, wall_clock_ns())?;
            self.counts.written += 1;
        }
        Ok(n)
    }
}

/// The drain bound of a subscriber of `buffer` samples on a service with or without safe
/// overflow, for a topic of at most `rate_hz`.
fn bound(safe_overflow: bool, buffer: usize, rate_hz: f64) -> Option<Duration> {
    safe_overflow.then(|| drain_within(buffer, rate_hz))
}

fn sub_port<T: FixedMessage, W: Write + Seek>(
    node: &Node<Svc>,
    cfg: &RecorderConfig,
    name: &str,
    writer: &mut McapWriter<W>,
) -> Result<Box<dyn Port<W>>> {
    let topic = dem_msgs::topic(&cfg.run, name)?;
    let service = ports::pubsub_for::<T>(node, &cfg.run, name)?;
    // no buffer_size: the most the service allows (dem_ports::max_buffer)
    let sub = service
        .subscriber_builder()
        .create()
        .with_context(|| format!("subscribing to {topic}"))?;
    let drain_within = bound(
        service.static_config().has_safe_overflow(),
        sub.buffer_size(),
        cfg.max_rate_hz,
    );
    writer.add_topic::<T>(&topic)?;
    Ok(Box::new(SubPort::<T> {
        name: name.to_string(),
        topic,
        sub,
        counts: TopicCounts::default(),
        warned: false,
        drain_within,
    }))
}

/// A snapshot message built from a received slice.
trait SliceMessage: RosMessage + Sized + 'static {
    type Record: std::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend + 'static;
    fn build(header: SnapshotHeader, records: &[Self::Record]) -> Self;
    fn check(&self) -> Result<(), dem_msgs::MsgError>;
    fn stamp_ns(&self) -> u64;
}

impl SliceMessage for ParticleSnapshot {
    type Record = ParticleRecord;
    fn build(header: SnapshotHeader, records: &[ParticleRecord]) -> Self {
        ParticleSnapshot {
            header,
            particles: records.to_vec(),
        }
    }
    fn check(&self) -> Result<(), dem_msgs::MsgError> {
        self.validate()
    }
    fn stamp_ns(&self) -> u64 {
        self.header.header.stamp_ns
    }
}

impl SliceMessage for ContactSnapshot {
    type Record = ContactRecord;
    fn build(header: SnapshotHeader, records: &[ContactRecord]) -> Self {
        ContactSnapshot {
            header,
            contacts: records.to_vec(),
        }
    }
    fn check(&self) -> Result<(), dem_msgs::MsgError> {
        self.validate()
    }
    fn stamp_ns(&self) -> u64 {
        self.header.header.stamp_ns
    }
}

struct SlicePort<M: SliceMessage> {
    name: String,
    topic: String,
    sub: Subscriber<Svc, [M::Record], SnapshotHeader>,
    counts: TopicCounts,
    warned: bool,
    drain_within: Option<Duration>,
}

impl<M: SliceMessage, W: Write + Seek> Port<W> for SlicePort<M> {
    fn name(&self) -> &str {
        &self.name
    }

    fn counts(&self) -> &TopicCounts {
        &self.counts
    }

    fn drain_within(&self) -> Option<Duration> {
        self.drain_within
    }

    fn drain(&mut self, writer: &mut McapWriter<W>) -> Result<usize> {
        let mut n = 0;
        while n < MAX_PER_PASS {
            let Some(sample) = self
                .sub
                .receive()
                .with_context(|| format!("receiving from {}", self.topic))?
            else {
                break;
            };
            let msg = M::build(*sample.user_header(), sample.payload());
            drop(sample);
            n += 1;
            if let Err(e) = msg.check() {
                self.counts.invalid += 1;
                if !self.warned {
                    self.warned = true;
                    eprintln!(
                        "dem-recorder: {}: not recording an invalid {} ({e}); further ones are \
                         only counted",
                        self.topic,
                        M::TYPE_NAME
                    );
                }
                continue;
            }
            let t = match msg.stamp_ns() {
                0 => wall_clock_ns(),
                s => s,
            };
            writer.write(&self.topic, &msg, t, t)?;
            self.counts.written += 1;
        }
        Ok(n)
    }
}

fn slice_port<M: SliceMessage, W: Write + Seek>(
    node: &Node<Svc>,
    cfg: &RecorderConfig,
    name: &str,
    writer: &mut McapWriter<W>,
) -> Result<Box<dyn Port<W>>> {
    let topic = dem_msgs::topic(&cfg.run, name)?;
    let service = ports::slice_pubsub_for::<M::Record>(node, &cfg.run, name)?;
    let sub = service
        .subscriber_builder()
        .create()
        .with_context(|| format!("subscribing to {topic}"))?;
    let drain_within = bound(
        service.static_config().has_safe_overflow(),
        sub.buffer_size(),
        cfg.max_slice_rate_hz,
    );
    writer.add_topic::<M>(&topic)?;
    Ok(Box::new(SlicePort::<M> {
        name: name.to_string(),
        topic,
        sub,
        counts: TopicCounts::default(),
        warned: false,
        drain_within,
    }))
}

/// Records the topics of one run into one MCAP writer. Not `Send` (iceoryx2 ports): create
/// it on the thread that runs it.
pub struct Recorder<W: Write + Seek> {
    _node: Node<Svc>,
    ports: Vec<Box<dyn Port<W>>>,
    writer: McapWriter<W>,
    cfg: RecorderConfig,
    interval: Duration,
}

impl<W: Write + Seek> Recorder<W> {
    /// Opens a subscriber per topic (creating the services that do not exist yet, with the
    /// QoS of [`dem_ports`]) and declares the topics' channels in `writer`. Samples
    /// published from now on are recorded.
    pub fn new(cfg: RecorderConfig, mut writer: McapWriter<W>) -> Result<Self> {
        cfg.validate()?;
        if cfg.topics.is_empty() {
            bail!("no topic to record");
        }
        let node = ports::node(&cfg.node_name)?;
        let mut list: Vec<Box<dyn Port<W>>> = Vec::new();
        for name in &cfg.topics {
            if list.iter().any(|p| p.name() == name) {
                continue;
            }
            match SliceKind::for_topic(name) {
                Some(SliceKind::Particles) => {
                    list.push(slice_port::<ParticleSnapshot, W>(
                        &node,
                        &cfg,
                        name,
                        &mut writer,
                    )?);
                    continue;
                }
                Some(SliceKind::Contacts) => {
                    list.push(slice_port::<ContactSnapshot, W>(
                        &node,
                        &cfg,
                        name,
                        &mut writer,
                    )?);
                    continue;
                }
                None => {}
            }
            let kind = Kind::for_topic(name).with_context(|| {
                format!(
                    "topic `{name}`: unknown type; the last segment must be one of {}, {}, \
                     particles or contacts",
                    Kind::ALL
                        .iter()
                        .map(|k| k.topic())
                        .collect::<Vec<_>>()
                        .join(", "),
                    ports::RESULTS_TOPIC
                )
            })?;
            let port =
                with_fixed_kind!(kind, T => sub_port::<T, W>(&node, &cfg, name, &mut writer))?;
            list.push(port);
        }
        writer.flush()?;
        let interval = list
            .iter()
            .filter_map(|p| p.drain_within())
            .fold(cfg.poll_max, Duration::min);
        Ok(Recorder {
            _node: node,
            ports: list,
            writer,
            cfg,
            interval,
        })
    }

    /// The time from the start of one pass to the start of the next while nothing is
    /// pending: the shortest drain bound of the subscribers (module doc), at most
    /// [`RecorderConfig::poll_max`].
    pub fn interval(&self) -> Duration {
        self.interval
    }

    /// One pass over every subscriber; returns the samples received.
    pub fn poll_once(&mut self) -> Result<usize> {
        Ok(self.pass()?.0)
    }

    /// One pass; returns the samples received and whether a subscriber gave
    /// [`MAX_PER_PASS`] (it may hold more).
    fn pass(&mut self) -> Result<(usize, bool)> {
        let (mut n, mut full) = (0, false);
        for p in &mut self.ports {
            let k = p.drain(&mut self.writer)?;
            n += k;
            full |= k >= MAX_PER_PASS;
        }
        Ok((n, full))
    }

    /// Records until `stop` is set (polling as the module doc says, flushing every
    /// `flush_every`), then takes what is still pending. Call [`finish`](Self::finish) after.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<()> {
        self.run_with(stop, |_| Ok(()))
    }

    /// Like [`run`](Self::run), calling `on_flush` with the writer's counts after every
    /// periodic flush (then everything counted is on disk).
    pub fn run_with(
        &mut self,
        stop: &AtomicBool,
        mut on_flush: impl FnMut(&WriteStats) -> Result<()>,
    ) -> Result<()> {
        let mut last_flush = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            let start = Instant::now();
            let (_, full) = self.pass()?;
            if last_flush.elapsed() >= self.cfg.flush_every {
                self.writer.flush()?;
                on_flush(&self.writer.stats())?;
                last_flush = Instant::now();
            }
            // the interval runs from the start of the pass: the time spent writing counts
            if let Some(rest) = self.interval.checked_sub(start.elapsed())
                && !full
            {
                std::thread::sleep(rest);
            }
        }
        while self.poll_once()? > 0 {}
        Ok(())
    }

    /// The counts so far.
    pub fn summary(&self) -> RecordSummary {
        RecordSummary {
            topics: self
                .ports
                .iter()
                .map(|p| (p.name().to_string(), p.counts().clone()))
                .collect(),
        }
    }

    /// The writer (to flush it, or read its stats).
    pub fn writer_mut(&mut self) -> &mut McapWriter<W> {
        &mut self.writer
    }

    /// Finishes the file (summary, indexes) and returns the counts.
    pub fn finish(self) -> Result<RecordSummary> {
        let summary = self.summary();
        self.writer.finish()?;
        Ok(summary)
    }
}
