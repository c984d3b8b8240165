//! rosbag2 folder layout: `metadata.yaml` beside the `.mcap` files of a bag folder, so that
//! `ros2 bag info DIR`, `rosbags.rosbag2.Reader(DIR)` and friends open the folder.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::reader::McapReader;
use crate::rosbag2::{BagFile, BagInfo, BagTopic};

/// The bag metadata of the `.mcap` files in `dir` (sorted by name), read back from the files
/// themselves (so a file a killed recorder left is described by what can be recovered of it).
pub fn bag_info(dir: &Path) -> Result<BagInfo> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("listing bag folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("bag folder {} holds no .mcap file", dir.display());
    }
    let mut info = BagInfo::default();
    for path in &files {
        let recording = McapReader::open(path)?.read()?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let start = recording.messages.iter().map(|m| m.log_time).min();
        let end = recording.messages.iter().map(|m| m.log_time).max();
        info.files.push(BagFile {
            path: name,
            starting_time_ns: start.unwrap_or(0),
            duration_ns: end.unwrap_or(0) - start.unwrap_or(0),
            message_count: recording
                .topics
                .values()
                .map(|t| t.messages + t.unknown)
                .sum(),
        });
        for (topic, t) in &recording.topics {
            match info.topics.iter_mut().find(|b| b.name == *topic) {
                Some(b) => b.message_count += t.messages + t.unknown,
                None => info.topics.push(BagTopic {
                    name: topic.clone(),
                    type_name: t.type_name.clone(),
                    message_count: t.messages + t.unknown,
                }),
            }
        }
    }
    Ok(info)
}

/// Writes `dir/metadata.yaml` (rosbag2 bag metadata, version 9) describing the `.mcap` files
/// in `dir`; returns its path. The file is written to a temporary name and renamed.
pub fn write_bag_metadata(dir: &Path) -> Result<PathBuf> {
    write_bag_info(dir, &bag_info(dir)?)
}

/// Writes `dir/metadata.yaml` from `info` (e.g. [`crate::WriteStats::bag_info`] of a writer
/// that just flushed, so the folder stays consistent while a recording runs); returns its path.
pub fn write_bag_info(dir: &Path, info: &BagInfo) -> Result<PathBuf> {
    let path = dir.join("metadata.yaml");
    let tmp = dir.join(".metadata.yaml.tmp");
    std::fs::write(&tmp, info.metadata_yaml())
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(path)
}
