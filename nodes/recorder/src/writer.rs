//! [`McapWriter`]: MCAP files with rosbag2 conventions.
//!
//! - header profile `ros2`;
//! - one schema per message type: name `dem_msgs/msg/X`, encoding `ros2msg`, data
//!   [`RosMessage::schema_text`];
//! - one channel per topic: the ROS 2 name `/dem/<run>/<topic>`, message encoding `cdr`,
//!   metadata `offered_qos_profiles` (rosbag2's YAML list: reliable, keep_last 10, volatile)
//!   and `topic_type_hash` (empty: no REP-2011 hash is computed);
//! - messages: log time = publish time = the wall-clock stamp of the message (`stamp_ns`; the
//!   receive time where a message carries none), a sequence number counted per channel from 0;
//! - a metadata record `rosbag2` with `serialized_metadata` (the bag metadata, version 9) at the
//!   start and again, with the counts, at [`McapWriter::finish`], as rosbag2 does: it tells
//!   rosbag2 that the QoS policies are written by name;
//! - chunked (zstd by default) with message indexes, chunk indexes, statistics and CRCs.
//!
//! **Crash safety.** Chunks are built in memory and written whole (`disable_seeking`): at any
//! moment the file is the header followed by complete records, except while a chunk is being
//! written. A recorder killed at any point leaves a file from which [`crate::McapReader`]
//! recovers every message of every complete chunk. [`McapWriter::flush`] closes the open chunk;
//! call it periodically to bound what a kill can lose.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use anyhow::{Context, Result, bail};
use dem_msgs::RosMessage;
use mcap::records::{MessageHeader, Metadata};

use crate::kinds::FixedMessage;
use crate::rosbag2::{BagInfo, BagTopic, QosProfile, offered_qos_profiles_yaml};

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// zstd (the MCAP and rosbag2 default).
    Zstd,
    /// lz4.
    Lz4,
    /// Uncompressed chunks.
    None,
}

/// How a [`McapWriter`] lays out its file.
#[derive(Debug, Clone, PartialEq)]
pub struct WriterOptions {
    /// Target uncompressed size of a chunk, bytes: a chunk is closed once it exceeds it (and by
    /// [`McapWriter::flush`]). Default: MCAP's 1 MiB.
    pub chunk_size: u64,
    /// Chunk compression. Default zstd.
    pub compression: Compression,
    /// zstd worker threads (0: compress on the writing thread). Default 0: a recorder should
    /// not compete with the simulator for cores.
    pub compression_threads: u32,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            chunk_size: mcap::WriteOptions::DEFAULT_CHUNK_SIZE,
            compression: Compression::Zstd,
            compression_threads: 0,
        }
    }
}

impl WriterOptions {
    fn mcap(&self) -> mcap::WriteOptions {
        let compression = match self.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("dem-recorder/", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .compression_threads(self.compression_threads)
            .chunk_size(Some(self.chunk_size))
            .use_chunks(true)
            // chunks are assembled in memory and written whole: no placeholder chunk headers
            // on disk, nothing to seek back to
            .disable_seeking(true)
    }
}

/// What was written to one topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicStats {
    /// Full topic name.
    pub topic: String,
    /// ROS 2 type name.
    pub type_name: &'static str,
    /// MCAP channel id.
    pub channel_id: u16,
    /// Messages written.
    pub messages: u64,
    /// Smallest and largest log time written, ns.
    pub log_time_range: Option<(u64, u64)>,
}

/// What a writer wrote.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct WriteStats {
    /// Per topic, by full topic name.
    pub topics: BTreeMap<String, TopicStats>,
}

impl WriteStats {
    /// Messages over all topics.
    pub fn messages(&self) -> u64 {
        self.topics.values().map(|t| t.messages).sum()
    }

    /// The bag metadata of a bag made of one file `path` with these counts.
    pub fn bag_info(&self, path: &str) -> BagInfo {
        let range = self
            .topics
            .values()
            .filter_map(|t| t.log_time_range)
            .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)));
        let (start, end) = range.unwrap_or((0, 0));
        BagInfo {
            topics: self
                .topics
                .values()
                .map(|t| BagTopic {
                    name: t.topic.clone(),
                    type_name: t.type_name.to_string(),
                    message_count: t.messages,
                })
                .collect(),
            files: vec![crate::rosbag2::BagFile {
                path: path.to_string(),
                starting_time_ns: start,
                duration_ns: end - start,
                message_count: self.messages(),
            }],
        }
    }
}

struct Channel {
    stats: TopicStats,
    next_sequence: u32,
}

/// Writes typed messages to an MCAP file with rosbag2 conventions (see the module doc).
pub struct McapWriter<W: Write + Seek = BufWriter<File>> {
    inner: mcap::Writer<W>,
    /// What the file is called in error messages.
    label: String,
    file_name: String,
    schemas: BTreeMap<&'static str, u16>,
    channels: BTreeMap<String, Channel>,
}

impl McapWriter<BufWriter<File>> {
    /// Creates (truncating) the file `path`.
    pub fn create(path: &Path, options: &WriterOptions) -> Result<Self> {
        let file =
            File::create(path).with_context(|| format!("creating MCAP file {}", path.display()))?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut w = Self::new(
            BufWriter::new(file),
            path.display().to_string(),
            name,
            options,
        )?;
        w.flush()?;
        Ok(w)
    }
}

impl<W: Write + Seek> McapWriter<W> {
    /// A writer on `out`. `label` names the output in error messages; `file_name` is the name
    /// recorded in the rosbag2 metadata (relative path in a bag folder).
    pub fn new(
        out: W,
        label: impl Into<String>,
        file_name: impl Into<String>,
        options: &WriterOptions,
    ) -> Result<Self> {
        let label = label.into();
        let inner = mcap::Writer::with_options(out, options.mcap())
            .with_context(|| format!("writing the MCAP header to {label}"))?;
        let mut w = McapWriter {
            inner,
            label,
            file_name: file_name.into(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
        };
        w.write_bag_record()?;
        Ok(w)
    }

    /// The output's name in error messages.
    pub fn label(&self) -> &str {
        &self.label
    }

    fn write_bag_record(&mut self) -> Result<()> {
        let body = self.stats().bag_info(&self.file_name).body_yaml(0);
        let metadata = Metadata {
            name: "rosbag2".to_string(),
            metadata: BTreeMap::from([("serialized_metadata".to_string(), body)]),
        };
        self.inner
            .write_metadata(&metadata)
            .with_context(|| format!("writing the rosbag2 metadata record to {}", self.label))
    }

    /// Declares `topic` (a full name, `/dem/<run>/<name>`) with message type `T`: writes its
    /// schema (once per type) and channel. Declaring a topic again with the same type is a
    /// no-op; with another type it is an error.
    pub fn add_topic<T: RosMessage>(&mut self, topic: &str) -> Result<u16> {
        if let Some(c) = self.channels.get(topic) {
            if c.stats.type_name != T::TYPE_NAME {
                bail!(
                    "{}: topic {topic} is already declared with type {}, not {}",
                    self.label,
                    c.stats.type_name,
                    T::TYPE_NAME
                );
            }
            return Ok(c.stats.channel_id);
        }
        let schema_id = match self.schemas.get(T::TYPE_NAME) {
            Some(&id) => id,
            None => {
                let id = self
                    .inner
                    .add_schema(T::TYPE_NAME, "ros2msg", T::schema_text().as_bytes())
                    .with_context(|| {
                        format!("{}: writing the schema of {}", self.label, T::TYPE_NAME)
                    })?;
                self.schemas.insert(T::TYPE_NAME, id);
                id
            }
        };
        let metadata = BTreeMap::from([
            (
                "offered_qos_profiles".to_string(),
                offered_qos_profiles_yaml(&QosProfile::default()),
            ),
            ("topic_type_hash".to_string(), String::new()),
        ]);
        let channel_id = self
            .inner
            .add_channel(schema_id, topic, "cdr", &metadata)
            .with_context(|| format!("{}: writing the channel of topic {topic}", self.label))?;
        self.channels.insert(
            topic.to_string(),
            Channel {
                stats: TopicStats {
                    topic: topic.to_string(),
                    type_name: T::TYPE_NAME,
                    channel_id,
                    messages: 0,
                    log_time_range: None,
                },
                next_sequence: 0,
            },
        );
        Ok(channel_id)
    }

    /// Writes `msg` on `topic` (declared on first use) with explicit times, ns since the Unix
    /// epoch.
    pub fn write<T: RosMessage>(
        &mut self,
        topic: &str,
        msg: &T,
        log_time: u64,
        publish_time: u64,
    ) -> Result<()> {
        self.add_topic::<T>(topic)?;
        let data = msg.to_cdr();
        self.write_cdr(topic, &data, log_time, publish_time)
    }

    /// Writes a fixed-size message stamped by its own wall clock: log time = publish time =
    /// `stamp_ns`, or `receive_ns` if the message carries no stamp (0).
    pub fn write_stamped<T: FixedMessage>(
        &mut self,
        topic: &str,
        msg: &T,
        receive_ns: u64,
    ) -> Result<()> {
        let t = match msg.stamp_ns() {
            0 => receive_ns,
            s => s,
        };
        self.write(topic, msg, t, t)
    }

    /// Writes an already encoded CDR payload on a declared topic.
    pub fn write_cdr(
        &mut self,
        topic: &str,
        cdr: &[u8],
        log_time: u64,
        publish_time: u64,
    ) -> Result<()> {
        let Some(c) = self.channels.get_mut(topic) else {
            bail!("{}: topic {topic} was not declared", self.label);
        };
        let header = MessageHeader {
            channel_id: c.stats.channel_id,
            sequence: c.next_sequence,
            log_time,
            publish_time,
        };
        self.inner
            .write_to_known_channel(&header, cdr)
            .with_context(|| {
                format!(
                    "{}: writing message {} of topic {topic}",
                    self.label, header.sequence
                )
            })?;
        c.next_sequence = c.next_sequence.wrapping_add(1);
        c.stats.messages += 1;
        c.stats.log_time_range = Some(match c.stats.log_time_range {
            None => (log_time, log_time),
            Some((a, b)) => (a.min(log_time), b.max(log_time)),
        });
        Ok(())
    }

    /// Closes the open chunk (with its message index) and flushes the output: everything
    /// written so far survives a kill of the process.
    pub fn flush(&mut self) -> Result<()> {
        self.inner
            .flush()
            .with_context(|| format!("flushing {}", self.label))
    }

    /// What was written so far.
    pub fn stats(&self) -> WriteStats {
        WriteStats {
            topics: self
                .channels
                .iter()
                .map(|(k, c)| (k.clone(), c.stats.clone()))
                .collect(),
        }
    }

    /// Finishes the file (last chunk, rosbag2 metadata record, summary with schemas, channels,
    /// statistics and indexes, footer) and flushes it.
    pub fn finish(self) -> Result<WriteStats> {
        self.finish_into_inner().map(|(stats, _)| stats)
    }

    /// Like [`finish`](Self::finish), handing back the output.
    pub fn finish_into_inner(mut self) -> Result<(WriteStats, W)> {
        self.write_bag_record()?;
        self.inner
            .finish()
            .with_context(|| format!("finishing {} (summary and footer)", self.label))?;
        let stats = self.stats();
        let label = std::mem::take(&mut self.label);
        let mut out = self.inner.into_inner();
        out.flush().with_context(|| format!("flushing {label}"))?;
        Ok((stats, out))
    }
}
