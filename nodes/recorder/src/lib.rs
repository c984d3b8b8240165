//! `dem-recorder`: MCAP recording and replay of the DEM node system.
//!
//! * [`McapWriter`]: MCAP files with rosbag2 conventions (profile `ros2`, `ros2msg` schemas,
//!   CDR payloads, QoS metadata), chunked so that a killed recorder leaves a readable file;
//! * [`McapReader`]: files into typed, validated messages, through the summary or, for a
//!   truncated file, linearly up to the last complete chunk;
//! * [`Recorder`]: the topics of a run (fixed-size messages and snapshot slices), from
//!   iceoryx2 into a writer;
//! * [`replay`]: a file back onto the iceoryx2 services, byte for byte;
//! * [`write_bag_metadata`]: rosbag2's `metadata.yaml` for a bag folder.
//!
//! The binaries `dem-recorder` and `dem-replay` are thin shells over these.

mod bag;
mod kinds;
mod reader;
mod record;
mod replay;
pub mod rosbag2;
mod writer;

pub use bag::{bag_info, write_bag_info, write_bag_metadata};
pub use kinds::{
    AnyMessage, DEFAULT_TOPICS, FixedMessage, Kind, SliceKind, is_canonical, payload_bytes,
};
pub use reader::{
    MAX_CHUNK_BYTES, McapReader, RecordedMessage, Recording, Source, TopicInfo, Truncation,
    topic_matches,
};
pub use record::{
    DEFAULT_MAX_RATE_HZ, DEFAULT_MAX_SLICE_RATE_HZ, DEFAULT_POLL_MAX, MAX_POLL_MAX, MAX_RATE_HZ,
    MIN_POLL_MAX, MIN_RATE_HZ, RecordSummary, Recorder, RecorderConfig, TopicCounts,
};
pub use replay::{ReplayCounts, ReplayOptions, Speed, replay, replay_recording};
pub use writer::{Compression, McapWriter, TopicStats, WriteStats, WriterOptions};
