//! [`replay`]: publishes a recording back onto its iceoryx2 services.
//!
//! Every message of a fixed-size type is decoded from CDR into its zero-copy type and sent with
//! `send_copy` on the service `/dem/<run>/<topic>` opened through [`dem_ports::pubsub`], in
//! log-time order. Same service names, same QoS, same payload bytes: a subscriber cannot tell a
//! replay from the live run (that the bytes are the same is checked by the recorder, which
//! counts the samples it could not record canonically, and by the tests).
//!
//! A replay is a publisher like any other: a subscriber that reads slower than the replay
//! publishes loses the oldest samples beyond its buffer ([`dem_ports::BUFFER`]), as it
//! would live. [`Speed::Recorded`] keeps the recorded spacing. iceoryx2 discards the samples a
//! publisher leaves undelivered when it goes away, so the replay keeps its publishers for
//! [`ReplayOptions::linger`] after the last message.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use dem_msgs::{ContactRecord, ParticleRecord, SnapshotHeader};
use dem_ports::{self as ports, Svc};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::{AllocationStrategy, Node, ZeroCopySend};

use crate::kinds::{AnyMessage, FixedMessage, Kind, SliceKind};
use crate::reader::{McapReader, RecordedMessage, Recording, topic_matches};
use crate::with_fixed_kind;

/// Pace of a replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// As fast as possible.
    Fast,
    /// With the recorded spacing of the log times.
    Recorded,
    /// The recorded spacing divided by this factor (> 0; 2.0 is twice as fast).
    Scaled(f64),
}

/// What to replay, where and how fast.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOptions {
    /// Publish into this run instead of the recorded one.
    pub run: Option<String>,
    /// Pace.
    pub speed: Speed,
    /// Only these topics: names relative to the run (`cell_state`, `sim_0/cell_state`) or full
    /// (`/dem/run/cell_state`). `None`: every topic.
    pub topics: Option<Vec<String>>,
    /// Only messages with log time >= this (ns since the Unix epoch).
    pub start_ns: Option<u64>,
    /// Only messages with log time < this (ns since the Unix epoch).
    pub end_ns: Option<u64>,
    /// iceoryx2 node name.
    pub node_name: String,
    /// Keep the publishers this long after the last message, for the subscribers to take what
    /// is still in their buffers.
    pub linger: Duration,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            run: None,
            speed: Speed::Fast,
            topics: None,
            start_ns: None,
            end_ns: None,
            node_name: "replay".to_string(),
            linger: Duration::from_secs(1),
        }
    }
}

/// What a replay published, per full topic name of the file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReplayCounts {
    /// Messages published.
    pub published: BTreeMap<String, u64>,
    /// Messages selected but not publishable (unknown types, names outside `/dem/<run>/`).
    pub skipped: BTreeMap<String, u64>,
}

impl ReplayCounts {
    /// Messages published over all topics.
    pub fn total(&self) -> u64 {
        self.published.values().sum()
    }

    /// The one-line JSON form.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "published": self.published,
            "skipped": self.skipped,
            "total": self.total(),
        })
    }
}

/// `/dem/<run>/<rest>` split into run and rest.
fn split_topic(full: &str) -> Option<(&str, &str)> {
    let rest = full.strip_prefix(dem_msgs::NAMESPACE)?.strip_prefix('/')?;
    let (run, name) = rest.split_once('/')?;
    (!run.is_empty() && !name.is_empty()).then_some((run, name))
}

trait Sink {
    fn send(&self, m: &AnyMessage) -> Result<()>;
}

struct Pub<T: FixedMessage> {
    topic: String,
    publisher: Publisher<Svc, T, ()>,
}

impl<T: FixedMessage> Sink for Pub<T> {
    fn send(&self, m: &AnyMessage) -> Result<()> {
        let Some(v) = m.get::<T>() else {
            bail!(
                "{}: a {} message on a topic of type {}",
                self.topic,
                m.type_name(),
                T::TYPE_NAME
            );
        };
        self.publisher
            .send_copy(*v)
            .with_context(|| format!("publishing on {}", self.topic))?;
        Ok(())
    }
}

fn sink<T: FixedMessage>(node: &Node<Svc>, run: &str, name: &str) -> Result<Box<dyn Sink>> {
    let topic = dem_msgs::topic(run, name)?;
    let factory = ports::pubsub_for::<T>(node, run, name)?;
    let builder = if ports::is_results_topic(name) {
        ports::results_publisher(&factory)
    } else {
        factory.publisher_builder()
    };
    let publisher = builder
        .create()
        .with_context(|| format!("creating a publisher on {topic}"))?;
    Ok(Box::new(Pub::<T> { topic, publisher }))
}

/// The header and records of a snapshot message, if it is of the slice's type.
type Parts<T> = fn(&AnyMessage) -> Option<(SnapshotHeader, &[T])>;

struct SlicePub<T: std::fmt::Debug + Copy + ZeroCopySend + 'static> {
    topic: String,
    publisher: Publisher<Svc, [T], SnapshotHeader>,
    /// The header and records of a message of this topic's type.
    parts: Parts<T>,
}

impl<T: std::fmt::Debug + Copy + ZeroCopySend + 'static> Sink for SlicePub<T> {
    fn send(&self, m: &AnyMessage) -> Result<()> {
        let Some((header, records)) = (self.parts)(m) else {
            bail!(
                "{}: a {} message on a slice topic",
                self.topic,
                m.type_name()
            );
        };
        let mut sample = self
            .publisher
            .loan_slice_uninit(records.len())
            .with_context(|| format!("loaning a slice of {} on {}", records.len(), self.topic))?;
        *sample.user_header_mut() = header;
        sample
            .write_from_fn(|k| records[k])
            .send()
            .with_context(|| format!("publishing on {}", self.topic))?;
        Ok(())
    }
}

fn slice_sink<T: std::fmt::Debug + Copy + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    run: &str,
    name: &str,
    initial: usize,
    parts: Parts<T>,
) -> Result<Box<dyn Sink>> {
    let topic = dem_msgs::topic(run, name)?;
    let factory = ports::slice_pubsub_for::<T>(node, run, name)?;
    let builder = if ports::is_results_topic(name) {
        ports::results_publisher(&factory)
    } else {
        factory.publisher_builder()
    };
    let publisher = builder
        .initial_max_slice_len(initial.max(1))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .with_context(|| format!("creating a slice publisher on {topic}"))?;
    Ok(Box::new(SlicePub::<T> {
        topic,
        publisher,
        parts,
    }))
}

fn particle_parts(m: &AnyMessage) -> Option<(SnapshotHeader, &[ParticleRecord])> {
    match m {
        AnyMessage::ParticleSnapshot(s) => Some((s.header, &s.particles)),
        _ => None,
    }
}

fn contact_parts(m: &AnyMessage) -> Option<(SnapshotHeader, &[ContactRecord])> {
    match m {
        AnyMessage::ContactSnapshot(s) => Some((s.header, &s.contacts)),
        _ => None,
    }
}

impl ReplayOptions {
    fn selects(&self, m: &RecordedMessage) -> bool {
        if self.start_ns.is_some_and(|s| m.log_time < s)
            || self.end_ns.is_some_and(|e| m.log_time >= e)
        {
            return false;
        }
        match &self.topics {
            None => true,
            Some(list) => list.iter().any(|t| topic_matches(&m.topic, t)),
        }
    }
}

/// Reads `file` and replays it (see the module doc). Stops early, without error, when `stop`
/// is set.
pub fn replay(file: &Path, options: &ReplayOptions, stop: &AtomicBool) -> Result<ReplayCounts> {
    let recording = McapReader::open(file)?.read()?;
    if let Some(t) = &recording.truncation {
        eprintln!(
            "dem-replay: {}: truncated ({}); replaying the {} messages before offset {}",
            file.display(),
            t.reason,
            recording.messages.len(),
            t.offset
        );
    }
    replay_recording(&recording, options, stop)
}

/// Replays an already read recording.
pub fn replay_recording(
    recording: &Recording,
    options: &ReplayOptions,
    stop: &AtomicBool,
) -> Result<ReplayCounts> {
    if let Speed::Scaled(f) = options.speed
        && !(f.is_finite() && f > 0.0)
    {
        bail!("replay speed factor {f}: must be finite and > 0");
    }
    if let Some(run) = &options.run {
        dem_msgs::validate_token("run id", run)?;
    }
    let node = ports::node(&options.node_name)?;
    let mut counts = ReplayCounts::default();
    // publishers for every selected topic, opened before the first message
    let mut sinks: BTreeMap<&str, Box<dyn Sink>> = BTreeMap::new();
    let selected: Vec<&RecordedMessage> = recording
        .messages
        .iter()
        .filter(|m| options.selects(m))
        .collect();
    for m in &selected {
        let topic = &*m.topic;
        if sinks.contains_key(topic) || counts.skipped.contains_key(topic) {
            continue;
        }
        let kind = Kind::from_type_name(m.message.type_name());
        let slice = SliceKind::from_type_name(m.message.type_name());
        match (kind, slice, split_topic(topic)) {
            (Some(kind), _, Some((run, name))) => {
                let run = options.run.as_deref().unwrap_or(run);
                let s = with_fixed_kind!(kind, T => sink::<T>(&node, run, name))?;
                sinks.insert(topic, s);
            }
            (None, Some(slice), Some((run, name))) => {
                let run = options.run.as_deref().unwrap_or(run);
                // sized for the largest message of the topic
                let largest = selected
                    .iter()
                    .filter(|x| *x.topic == *topic)
                    .map(|x| match &x.message {
                        AnyMessage::ParticleSnapshot(s) => s.particles.len(),
                        AnyMessage::ContactSnapshot(s) => s.contacts.len(),
                        _ => 0,
                    })
                    .max()
                    .unwrap_or(1);
                let s = match slice {
                    SliceKind::Particles => slice_sink(&node, run, name, largest, particle_parts)?,
                    SliceKind::Contacts => slice_sink(&node, run, name, largest, contact_parts)?,
                };
                sinks.insert(topic, s);
            }
            _ => {
                counts.skipped.insert(topic.to_string(), 0);
            }
        }
    }
    let factor = match options.speed {
        Speed::Fast => None,
        Speed::Recorded => Some(1.0),
        Speed::Scaled(f) => Some(f),
    };
    let t0 = selected.first().map(|m| m.log_time).unwrap_or(0);
    let wall0 = Instant::now();
    for m in selected {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if let Some(f) = factor {
            let due = wall0 + Duration::from_secs_f64((m.log_time - t0) as f64 * 1e-9 / f);
            loop {
                let now = Instant::now();
                if now >= due || stop.load(Ordering::Relaxed) {
                    break;
                }
                std::thread::sleep((due - now).min(Duration::from_millis(50)));
            }
            if stop.load(Ordering::Relaxed) {
                break;
            }
        }
        match sinks.get(&*m.topic) {
            Some(s) => {
                s.send(&m.message)?;
                *counts.published.entry(m.topic.to_string()).or_default() += 1;
            }
            None => *counts.skipped.entry(m.topic.to_string()).or_default() += 1,
        }
    }
    let linger_until = Instant::now() + options.linger;
    while counts.total() > 0 && !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= linger_until {
            break;
        }
        std::thread::sleep((linger_until - now).min(Duration::from_millis(50)));
    }
    Ok(counts)
}
