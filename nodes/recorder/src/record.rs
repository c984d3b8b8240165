//! [`Recorder`]: subscribes to the topics of a run over iceoryx2 and writes every sample to an
//! MCAP file: the fixed-size topics, and the snapshot slices (topics ending in `particles` or
//! `contacts`) as `ParticleSnapshot` / `ContactSnapshot` messages. The results topics of a
//! campaign (`dem_ports::is_results_topic`) are opened with their loss-free quality of service:
//! their publishers wait for the recorder instead of overwriting.
//!
//! **Waiting.** The topics have no wake-up events (only the lock step has), so the recorder
//! polls: it drains every subscriber with `receive()` and, when a pass found nothing, sleeps.
//! The sleep starts at [`RecorderConfig::poll`] (200 µs) after a pass that received samples
//! and doubles after each empty pass up to [`RecorderConfig::poll_max`] (1 ms). A subscriber
//! buffers [`dem_ports::BUFFER`] samples and the oldest is overwritten when it is full, so
//! the sleep bounds the rate recorded without loss: 8 samples per topic per sleep, i.e. 40 kHz
//! per topic while samples flow, 8 kHz for the first burst after a quiet spell. Idle, the
//! recorder wakes 1000 times a second (about 3 % of one core here for the default topics).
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
    /// Sleep after an empty pass that follows a pass with samples.
    pub poll: Duration,
    /// Longest sleep: each further empty pass doubles the sleep up to this.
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
            poll: Duration::from_micros(200),
            poll_max: Duration::from_millis(1),
            flush_every: Duration::from_secs(1),
            node_name: "recorder".to_string(),
        }
    }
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
    /// Writes every pending sample; returns how many were received.
    fn drain(&mut self, writer: &mut McapWriter<W>) -> Result<usize>;
}

struct SubPort<T: FixedMessage> {
    name: String,
    topic: String,
    sub: Subscriber<Svc, T, ()>,
    counts: TopicCounts,
    warned: bool,
}

/// Most samples taken from one subscriber in one pass (keeps the other topics served).
const MAX_PER_PASS: usize = 1024;

impl<T: FixedMessage, W: Write + Seek> Port<W> for SubPort<T> {
    fn name(&self) -> &str {
        &self.name
    }

    fn counts(&self) -> &TopicCounts {
        &self.counts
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

fn sub_port<T: FixedMessage, W: Write + Seek>(
    node: &Node<Svc>,
    run: &str,
    name: &str,
    writer: &mut McapWriter<W>,
) -> Result<Box<dyn Port<W>>> {
    let topic = dem_msgs::topic(run, name)?;
    let service = ports::pubsub_for::<T>(node, run, name)?;
    let sub = service
        .subscriber_builder()
        .create()
        .with_context(|| format!("subscribing to {topic}"))?;
    writer.add_topic::<T>(&topic)?;
    Ok(Box::new(SubPort::<T> {
        name: name.to_string(),
        topic,
        sub,
        counts: TopicCounts::default(),
        warned: false,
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
}

impl<M: SliceMessage, W: Write + Seek> Port<W> for SlicePort<M> {
    fn name(&self) -> &str {
        &self.name
    }

    fn counts(&self) -> &TopicCounts {
        &self.counts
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
    run: &str,
    name: &str,
    writer: &mut McapWriter<W>,
) -> Result<Box<dyn Port<W>>> {
    let topic = dem_msgs::topic(run, name)?;
    let service = ports::slice_pubsub_for::<M::Record>(node, run, name)?;
    let sub = service
        .subscriber_builder()
        .create()
        .with_context(|| format!("subscribing to {topic}"))?;
    writer.add_topic::<M>(&topic)?;
    Ok(Box::new(SlicePort::<M> {
        name: name.to_string(),
        topic,
        sub,
        counts: TopicCounts::default(),
        warned: false,
    }))
}

/// Records the topics of one run into one MCAP writer. Not `Send` (iceoryx2 ports): create
/// it on the thread that runs it.
pub struct Recorder<W: Write + Seek> {
    _node: Node<Svc>,
    ports: Vec<Box<dyn Port<W>>>,
    writer: McapWriter<W>,
    cfg: RecorderConfig,
}

impl<W: Write + Seek> Recorder<W> {
    /// Opens a subscriber per topic (creating the services that do not exist yet, with the
    /// QoS of [`dem_ports`]) and declares the topics' channels in `writer`. Samples
    /// published from now on are recorded.
    pub fn new(cfg: RecorderConfig, mut writer: McapWriter<W>) -> Result<Self> {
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
                        &cfg.run,
                        name,
                        &mut writer,
                    )?);
                    continue;
                }
                Some(SliceKind::Contacts) => {
                    list.push(slice_port::<ContactSnapshot, W>(
                        &node,
                        &cfg.run,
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
                with_fixed_kind!(kind, T => sub_port::<T, W>(&node, &cfg.run, name, &mut writer))?;
            list.push(port);
        }
        writer.flush()?;
        Ok(Recorder {
            _node: node,
            ports: list,
            writer,
            cfg,
        })
    }

    /// One pass over every subscriber; returns the samples received.
    pub fn poll_once(&mut self) -> Result<usize> {
        let mut n = 0;
        for p in &mut self.ports {
            n += p.drain(&mut self.writer)?;
        }
        Ok(n)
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
        let max = self.cfg.poll_max.max(self.cfg.poll);
        let mut sleep = self.cfg.poll;
        while !stop.load(Ordering::Relaxed) {
            let n = self.poll_once()?;
            if last_flush.elapsed() >= self.cfg.flush_every {
                self.writer.flush()?;
                on_flush(&self.writer.stats())?;
                last_flush = Instant::now();
            }
            if n == 0 {
                std::thread::sleep(sleep);
                sleep = (sleep * 2).min(max);
            } else {
                sleep = self.cfg.poll;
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
