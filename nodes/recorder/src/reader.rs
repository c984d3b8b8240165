//! [`McapReader`]: MCAP files into typed messages, with recovery of truncated files.
//!
//! A finished file is read through its summary: the chunk indexes locate the chunks, the
//! summary's channels and schemas link the messages. A file without a usable summary (a
//! recorder that was killed, a copy cut short) is read linearly from the start, record by
//! record: every chunk that is complete (its CRC checks) yields its messages; reading stops at
//! the first incomplete record, and [`Recording::truncation`] says where and how many bytes
//! were lost.
//!
//! Errors never panic and name the file and the offset of the record (and, for a payload, the
//! topic and sequence number): a complete record that fails to parse, a chunk whose CRC does not
//! match, or a CDR payload that `dem_msgs` refuses (`from_cdr` validates).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, anyhow, bail};
use mcap::read::ChannelAccumulator;
use mcap::records::{MessageHeader, Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::kinds::{AnyMessage, FixedMessage};

/// Largest uncompressed chunk accepted (a corrupt header must not make the reader allocate
/// without bound).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// One message of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    /// Full topic name (`/dem/<run>/<name>`).
    pub topic: Arc<str>,
    /// Log time, ns since the Unix epoch.
    pub log_time: u64,
    /// Publish time, ns since the Unix epoch.
    pub publish_time: u64,
    /// Sequence number in its channel.
    pub sequence: u32,
    /// The decoded (and validated) message.
    pub message: AnyMessage,
}

/// How a recording was read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Through the summary section and its chunk indexes.
    Summary,
    /// Linearly from the start (no usable summary).
    Linear,
}

/// Where a file stops being readable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Truncation {
    /// Offset of the first byte not recovered (the start of the incomplete record).
    pub offset: u64,
    /// Bytes from `offset` to the end of the file, all lost.
    pub lost_bytes: u64,
    /// What was found there.
    pub reason: String,
}

/// Per-topic contents of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// Schema name (`dem_msgs/msg/X`), empty if the channel has no schema.
    pub type_name: String,
    /// Messages decoded.
    pub messages: u64,
    /// Messages of a type this crate does not know (not decoded, not in
    /// [`Recording::messages`]).
    pub unknown: u64,
}

/// Everything read from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The file.
    pub path: PathBuf,
    /// The messages, in log-time order (file order among equal times).
    pub messages: Vec<RecordedMessage>,
    /// Per full topic name: every channel of the file, even those without messages.
    pub topics: BTreeMap<String, TopicInfo>,
    /// Chunks read (all complete).
    pub chunks: usize,
    /// Summary or linear read.
    pub source: Source,
    /// Why the summary was not used (absent, or unreadable), for a linear read.
    pub summary_problem: Option<String>,
    /// For a linear read: where the data section stops being readable (none if it ends with
    /// its data-end record).
    pub truncation: Option<Truncation>,
}

impl Recording {
    /// Whether the file was finished: read through its summary, or linearly up to the end of
    /// its data section.
    pub fn is_complete(&self) -> bool {
        self.truncation.is_none()
    }

    /// Messages over all topics.
    pub fn message_count(&self) -> usize {
        self.messages.len()
    }

    /// The messages of type `T` on topics whose name is `topic` or ends with `/topic`, in
    /// log-time order.
    pub fn typed<'a, T: FixedMessage>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a T> {
        self.messages
            .iter()
            .filter(move |m| topic_matches(&m.topic, topic))
            .filter_map(|m| m.message.get::<T>())
    }
}

/// Whether a full topic name is `filter` or ends with `/filter`.
pub fn topic_matches(full: &str, filter: &str) -> bool {
    full == filter
        || (full.len() > filter.len()
            && full.ends_with(filter)
            && full.as_bytes()[full.len() - filter.len() - 1] == b'/')
}

/// Reads an MCAP file into typed messages (see the module doc).
pub struct McapReader {
    path: PathBuf,
    data: Vec<u8>,
}

/// What the message loop needs of a channel.
struct ChannelView {
    topic: Arc<str>,
    encoding: String,
    schema: Option<(String, String)>,
}

struct Collector {
    label: String,
    messages: Vec<RecordedMessage>,
    topics: BTreeMap<String, TopicInfo>,
    views: BTreeMap<u16, ChannelView>,
}

impl Collector {
    fn view(&mut self, channel: &mcap::Channel<'_>) -> &ChannelView {
        self.views.entry(channel.id).or_insert_with(|| {
            let schema = channel
                .schema
                .as_ref()
                .map(|s| (s.name.clone(), s.encoding.clone()));
            self.topics
                .entry(channel.topic.clone())
                .or_insert_with(|| TopicInfo {
                    type_name: schema.as_ref().map(|s| s.0.clone()).unwrap_or_default(),
                    messages: 0,
                    unknown: 0,
                });
            ChannelView {
                topic: Arc::from(channel.topic.as_str()),
                encoding: channel.message_encoding.clone(),
                schema,
            }
        })
    }

    /// Decodes one message into `out` (not yet committed to `self.messages`).
    fn decode(
        &mut self,
        channel: &mcap::Channel<'_>,
        header: &MessageHeader,
        data: &[u8],
        place: &str,
        out: &mut Vec<RecordedMessage>,
    ) -> Result<()> {
        let label = self.label.clone();
        let view = self.view(channel);
        let topic = view.topic.clone();
        let what = || {
            format!(
                "{label}: {place}: message {} of topic {topic} (log time {} ns)",
                header.sequence, header.log_time
            )
        };
        if view.encoding != "cdr" {
            bail!(
                "{}: message encoding `{}`, expected `cdr`",
                what(),
                view.encoding
            );
        }
        let decoded = match &view.schema {
            Some((name, encoding)) => {
                if encoding != "ros2msg" {
                    bail!(
                        "{}: schema encoding `{encoding}`, expected `ros2msg`",
                        what()
                    );
                }
                AnyMessage::from_cdr(name, data).with_context(what)?
            }
            None => None,
        };
        match decoded {
            Some(message) => out.push(RecordedMessage {
                topic,
                log_time: header.log_time,
                publish_time: header.publish_time,
                sequence: header.sequence,
                message,
            }),
            None => {
                if let Some(t) = self.topics.get_mut(&*topic) {
                    t.unknown += 1;
                }
            }
        }
        Ok(())
    }

    fn commit(&mut self, batch: Vec<RecordedMessage>) {
        for m in &batch {
            if let Some(t) = self.topics.get_mut(&*m.topic) {
                t.messages += 1;
            }
        }
        self.messages.extend(batch);
    }
}

fn record_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        _ => "unknown",
    }
}

/// Calls `f` for every record inside the chunk record `record` (opcode, length and body) that
/// starts at `offset`. The chunk's CRC is checked over the whole decompressed content before
/// the first record is handed out, and no record may be longer than the chunk itself, so a
/// corrupt chunk is an error, never a wild allocation.
fn read_chunk(
    label: &str,
    offset: u64,
    record: &[u8],
    mut f: impl FnMut(usize, Record<'_>) -> Result<()>,
) -> Result<()> {
    let place = || format!("{label}: chunk record at offset {offset}");
    let body = &record[9..];
    let header = match mcap::parse_record(op::CHUNK, body) {
        Ok(Record::Chunk { header, .. }) => header,
        Ok(_) => bail!("{}: not a chunk", place()),
        Err(e) => bail!("{}: {e}", place()),
    };
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        bail!(
            "{}: claims {} uncompressed bytes (limit {MAX_CHUNK_BYTES})",
            place(),
            header.uncompressed_size
        );
    }
    let limit = header
        .uncompressed_size
        .max(body.len() as u64)
        .min(MAX_CHUNK_BYTES) as usize;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_emit_chunks(false)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut input = record;
    let mut k = 0;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(input.len());
                reader.insert(n).copy_from_slice(&input[..n]);
                reader.notify_read(n);
                input = &input[n..];
            }
            Ok(LinearReadEvent::Record { data, opcode }) => {
                let r = mcap::parse_record(opcode, data).map_err(|e| {
                    anyhow!(
                        "{}: record {k} inside the chunk ({}): {e}",
                        place(),
                        record_name(opcode)
                    )
                })?;
                f(k, r)?;
                k += 1;
            }
            Err(e) => bail!("{}: {e}", place()),
        }
    }
    Ok(())
}

impl McapReader {
    /// Reads the whole file into memory.
    pub fn open(path: &Path) -> Result<Self> {
        let data =
            std::fs::read(path).with_context(|| format!("reading MCAP file {}", path.display()))?;
        Ok(McapReader {
            path: path.to_path_buf(),
            data,
        })
    }

    /// A reader over bytes already in memory; `path` names them in errors.
    pub fn from_bytes(path: impl Into<PathBuf>, data: Vec<u8>) -> Self {
        McapReader {
            path: path.into(),
            data,
        }
    }

    /// The file's bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.data
    }

    fn label(&self) -> String {
        self.path.display().to_string()
    }

    /// Reads every message: through the summary when the file has a usable one, else
    /// linearly, recovering what precedes a truncation.
    pub fn read(&self) -> Result<Recording> {
        let label = self.label();
        let len = self.data.len();
        if len < mcap::MAGIC.len() {
            bail!("{label}: {len} bytes, shorter than the 8-byte MCAP magic: not an MCAP file");
        }
        if &self.data[..mcap::MAGIC.len()] != mcap::MAGIC {
            bail!("{label}: bad magic at offset 0: not an MCAP file");
        }
        let summary_problem = match mcap::Summary::read(&self.data) {
            Ok(Some(summary)) => match self.read_with_summary(&summary) {
                Ok(recording) => return Ok(recording),
                Err(e) => Some(format!("the summary is unusable: {e:#}")),
            },
            Ok(None) => Some("the file has no summary section".to_string()),
            Err(e) => Some(format!("no readable summary ({e})")),
        };
        let mut recording = self.read_linear()?;
        recording.summary_problem = summary_problem;
        Ok(recording)
    }

    /// Reads linearly from the start, ignoring any summary.
    pub fn read_linear(&self) -> Result<Recording> {
        let label = self.label();
        let data = &self.data[..];
        let len = data.len() as u64;
        let mut c = Collector {
            label: label.clone(),
            messages: Vec::new(),
            topics: BTreeMap::new(),
            views: BTreeMap::new(),
        };
        let mut channels = ChannelAccumulator::default();
        let mut chunks = 0;
        let mut truncation = None;
        let mut offset = mcap::MAGIC.len() as u64;
        let mut first = true;
        loop {
            let remaining = len - offset;
            if remaining == 0 {
                truncation = Some(Truncation {
                    offset,
                    lost_bytes: 0,
                    reason: format!(
                        "the file ends at offset {offset}, between records, without a data-end \
                         record (the writer did not finish)"
                    ),
                });
                break;
            }
            if remaining < 9 {
                truncation = Some(Truncation {
                    offset,
                    lost_bytes: remaining,
                    reason: format!(
                        "incomplete record header at offset {offset} ({remaining} of 9 bytes)"
                    ),
                });
                break;
            }
            let at = offset as usize;
            let opcode = data[at];
            let mut len_bytes = [0u8; 8];
            len_bytes.copy_from_slice(&data[at + 1..at + 9]);
            let body_len = u64::from_le_bytes(len_bytes);
            let name = record_name(opcode);
            if first && opcode != op::HEADER {
                bail!(
                    "{label}: offset {offset}: the first record is a {name} record (opcode \
                     {opcode:#04x}), not a header: not an MCAP file"
                );
            }
            first = false;
            if body_len > remaining - 9 {
                let reason = if body_len == u64::MAX {
                    format!(
                        "{name} record at offset {offset} has a placeholder length (unfinished)"
                    )
                } else {
                    format!(
                        "{name} record at offset {offset} is incomplete: {body_len} bytes \
                         announced, {} present",
                        remaining - 9
                    )
                };
                truncation = Some(Truncation {
                    offset,
                    lost_bytes: remaining,
                    reason,
                });
                break;
            }
            let body = &data[at + 9..at + 9 + body_len as usize];
            let place = format!("{name} record at offset {offset}");
            match opcode {
                op::DATA_END => break,
                op::FOOTER => break,
                op::CHUNK => {
                    let mut batch = Vec::new();
                    let record = &data[at..at + 9 + body_len as usize];
                    read_chunk(&label, offset, record, |k, r| {
                        let place = format!("{place}, record {k} inside the chunk");
                        handle(&mut c, &mut channels, r, &place, &mut batch)
                    })?;
                    chunks += 1;
                    c.commit(batch);
                }
                op::SCHEMA | op::CHANNEL | op::MESSAGE => {
                    let record = mcap::parse_record(opcode, body)
                        .map_err(|e| anyhow!("{label}: {place}: {e}"))?;
                    let mut batch = Vec::new();
                    handle(&mut c, &mut channels, record, &place, &mut batch)?;
                    c.commit(batch);
                }
                _ => {}
            }
            offset += 9 + body_len;
        }
        c.messages.sort_by_key(|m| m.log_time);
        Ok(Recording {
            path: self.path.clone(),
            messages: c.messages,
            topics: c.topics,
            chunks,
            source: Source::Linear,
            summary_problem: None,
            truncation,
        })
    }

    fn read_with_summary(&self, summary: &mcap::Summary) -> Result<Recording> {
        let label = self.label();
        let data = &self.data[..];
        let mut c = Collector {
            label: label.clone(),
            messages: Vec::new(),
            topics: BTreeMap::new(),
            views: BTreeMap::new(),
        };
        let mut ids: Vec<u16> = summary.channels.keys().copied().collect();
        ids.sort_unstable();
        for id in ids {
            if let Some(ch) = summary.channels.get(&id) {
                c.view(ch);
            }
        }
        let mut indexes: Vec<_> = summary.chunk_indexes.iter().collect();
        indexes.sort_by_key(|i| i.chunk_start_offset);
        let expected = summary.stats.as_ref().map(|s| s.message_count);
        if indexes.is_empty() && expected.unwrap_or(0) > 0 {
            bail!("the summary indexes no chunk, but its statistics count messages");
        }
        let mut read = 0u64;
        for (k, index) in indexes.iter().enumerate() {
            let start = index.chunk_start_offset;
            let place = format!("chunk at offset {start} (chunk index {k})");
            let end = start
                .checked_add(index.chunk_length)
                .filter(|&e| e <= data.len() as u64)
                .ok_or_else(|| {
                    anyhow!(
                        "{label}: {place}: length {} runs past the end",
                        index.chunk_length
                    )
                })?;
            if index.chunk_length < 9 || start < mcap::MAGIC.len() as u64 {
                bail!("{label}: {place}: not a chunk record");
            }
            let rec = &data[start as usize..end as usize];
            let mut len_bytes = [0u8; 8];
            len_bytes.copy_from_slice(&rec[1..9]);
            if rec[0] != op::CHUNK || u64::from_le_bytes(len_bytes) != index.chunk_length - 9 {
                bail!("{label}: {place}: the index does not point at a chunk record");
            }
            let mut batch = Vec::new();
            read_chunk(&label, start, rec, |_, r| {
                if let Record::Message { header, data } = r {
                    let channel = summary.channels.get(&header.channel_id).ok_or_else(|| {
                        anyhow!(
                            "{label}: {place}: message {} refers to channel {}, which the \
                             summary does not list",
                            header.sequence,
                            header.channel_id
                        )
                    })?;
                    read += 1;
                    c.decode(channel, &header, &data, &place, &mut batch)?;
                }
                Ok(())
            })?;
            c.commit(batch);
        }
        if let Some(n) = expected
            && n != read
        {
            bail!("the statistics count {n} messages, the chunks hold {read}");
        }
        c.messages.sort_by_key(|m| m.log_time);
        Ok(Recording {
            path: self.path.clone(),
            messages: c.messages,
            topics: c.topics,
            chunks: indexes.len(),
            source: Source::Summary,
            summary_problem: None,
            truncation: None,
        })
    }
}

/// One record of the data section (top level or inside a chunk).
fn handle(
    c: &mut Collector,
    channels: &mut ChannelAccumulator<'static>,
    record: Record<'_>,
    place: &str,
    batch: &mut Vec<RecordedMessage>,
) -> Result<()> {
    let label = c.label.clone();
    match record {
        Record::Schema { header, data } => channels
            .add_schema_from_slice(header, &data)
            .map_err(|e| anyhow!("{label}: {place}: {e}")),
        Record::Channel(ch) => channels
            .add_channel(ch)
            .map_err(|e| anyhow!("{label}: {place}: {e}")),
        Record::Message { header, data } => {
            let channel = channels.get(header.channel_id).ok_or_else(|| {
                anyhow!(
                    "{label}: {place}: message {} refers to channel {}, which was not declared \
                     before it",
                    header.sequence,
                    header.channel_id
                )
            })?;
            c.decode(&channel, &header, &data, place, batch)
        }
        _ => Ok(()),
    }
}
