//! rosbag2 conventions: the offered QoS profile of the channels and the bag metadata
//! (`metadata.yaml`, version 9, as rosbag2 Jazzy writes it).
//!
//! The YAML is emitted by hand for these fixed structures: strings are written as
//! double-quoted JSON strings, which are valid YAML scalars.

use std::fmt::Write as _;

/// rosbag2 bag metadata version written (Jazzy: QoS policies as names, `type_description_hash`,
/// `ros_distro`).
pub const BAG_METADATA_VERSION: u32 = 9;

/// `ros_distro` written into the bag metadata: the ROS 2 distribution whose conventions
/// the files follow.
pub const ROS_DISTRO: &str = "jazzy";

/// The infinite duration of rmw (`RMW_DURATION_INFINITE`): `i64::MAX` ns as (sec, nsec).
const INFINITE: (u64, u64) = (9_223_372_036, 854_775_807);

/// The QoS profile every channel offers: reliable, keep_last with depth 10, volatile;
/// deadline, lifespan and liveliness lease infinite, automatic liveliness.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QosProfile {
    /// Depth of the keep_last history.
    pub depth: u32,
}

impl Default for QosProfile {
    fn default() -> Self {
        QosProfile { depth: 10 }
    }
}

impl QosProfile {
    /// The profile as one YAML mapping (without the leading `- `), each line indented by
    /// `indent` spaces except the first.
    fn mapping(&self, indent: usize) -> String {
        let pad = " ".repeat(indent);
        let dur = |name: &str| {
            format!(
                "{name}:\n{pad}  sec: {}\n{pad}  nsec: {}",
                INFINITE.0, INFINITE.1
            )
        };
        [
            "history: keep_last".to_string(),
            format!("depth: {}", self.depth),
            "reliability: reliable".to_string(),
            "durability: volatile".to_string(),
            dur("deadline"),
            dur("lifespan"),
            "liveliness: automatic".to_string(),
            dur("liveliness_lease_duration"),
            "avoid_ros_namespace_conventions: false".to_string(),
        ]
        .join(&format!("\n{pad}"))
    }
}

/// The `offered_qos_profiles` channel metadata: a YAML list of one profile, as rosbag2's
/// `serialize_rclcpp_qos_vector` (yaml-cpp `Dump`, no trailing newline) writes it.
pub fn offered_qos_profiles_yaml(profile: &QosProfile) -> String {
    format!("- {}", profile.mapping(2))
}

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagTopic {
    /// Full topic name, `/dem/<run>/<name>`.
    pub name: String,
    /// ROS 2 type, `dem_msgs/msg/X`.
    pub type_name: String,
    /// Messages of the topic.
    pub message_count: u64,
}

/// One storage file of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagFile {
    /// Path relative to the bag folder.
    pub path: String,
    /// Log time of the first message, ns since the Unix epoch (0 if none).
    pub starting_time_ns: u64,
    /// Last minus first log time, ns.
    pub duration_ns: u64,
    /// Messages in the file.
    pub message_count: u64,
}

/// What `metadata.yaml` says about a bag.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct BagInfo {
    /// Topics, in the order to list them.
    pub topics: Vec<BagTopic>,
    /// Storage files, in order.
    pub files: Vec<BagFile>,
}

fn q(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

impl BagInfo {
    /// First log time over the files (0 if there is no message).
    pub fn starting_time_ns(&self) -> u64 {
        self.files
            .iter()
            .filter(|f| f.message_count > 0)
            .map(|f| f.starting_time_ns)
            .min()
            .unwrap_or(0)
    }

    /// Last minus first log time over the files.
    pub fn duration_ns(&self) -> u64 {
        let end = self
            .files
            .iter()
            .filter(|f| f.message_count > 0)
            .map(|f| f.starting_time_ns.saturating_add(f.duration_ns))
            .max()
            .unwrap_or(0);
        end.saturating_sub(self.starting_time_ns())
    }

    /// Messages over the files.
    pub fn message_count(&self) -> u64 {
        self.files.iter().map(|f| f.message_count).sum()
    }

    /// The body of `rosbag2_bagfile_information` (version 9), every line indented by `indent`
    /// spaces. This is also what rosbag2 stores as `serialized_metadata` in the MCAP metadata
    /// record named `rosbag2`.
    pub fn body_yaml(&self, indent: usize) -> String {
        let p = " ".repeat(indent);
        let mut y = String::new();
        // writing into a String cannot fail
        let _ = writeln!(y, "{p}version: {BAG_METADATA_VERSION}");
        let _ = writeln!(y, "{p}storage_identifier: mcap");
        let _ = writeln!(y, "{p}duration:\n{p}  nanoseconds: {}", self.duration_ns());
        let _ = writeln!(
            y,
            "{p}starting_time:\n{p}  nanoseconds_since_epoch: {}",
            self.starting_time_ns()
        );
        let _ = writeln!(y, "{p}message_count: {}", self.message_count());
        if self.topics.is_empty() {
            let _ = writeln!(y, "{p}topics_with_message_count: []");
        } else {
            let _ = writeln!(y, "{p}topics_with_message_count:");
            for t in &self.topics {
                let qos = QosProfile::default().mapping(indent + 10);
                let _ = writeln!(y, "{p}  - topic_metadata:");
                let _ = writeln!(y, "{p}      name: {}", q(&t.name));
                let _ = writeln!(y, "{p}      type: {}", q(&t.type_name));
                let _ = writeln!(y, "{p}      serialization_format: cdr");
                let _ = writeln!(y, "{p}      offered_qos_profiles:\n{p}        - {qos}");
                let _ = writeln!(y, "{p}      type_description_hash: \"\"");
                let _ = writeln!(y, "{p}    message_count: {}", t.message_count);
            }
        }
        let _ = writeln!(y, "{p}compression_format: \"\"");
        let _ = writeln!(y, "{p}compression_mode: \"\"");
        if self.files.is_empty() {
            let _ = writeln!(y, "{p}relative_file_paths: []");
            let _ = writeln!(y, "{p}files: []");
        } else {
            let _ = writeln!(y, "{p}relative_file_paths:");
            for f in &self.files {
                let _ = writeln!(y, "{p}  - {}", q(&f.path));
            }
            let _ = writeln!(y, "{p}files:");
            for f in &self.files {
                let _ = writeln!(y, "{p}  - path: {}", q(&f.path));
                let _ = writeln!(
                    y,
                    "{p}    starting_time:\n{p}      nanoseconds_since_epoch: {}",
                    f.starting_time_ns
                );
                let _ = writeln!(
                    y,
                    "{p}    duration:\n{p}      nanoseconds: {}",
                    f.duration_ns
                );
                let _ = writeln!(y, "{p}    message_count: {}", f.message_count);
            }
        }
        let _ = writeln!(y, "{p}custom_data: ~");
        let _ = writeln!(y, "{p}ros_distro: {ROS_DISTRO}");
        y
    }

    /// The whole `metadata.yaml`.
    pub fn metadata_yaml(&self) -> String {
        format!("rosbag2_bagfile_information:\n{}", self.body_yaml(2))
    }
}
