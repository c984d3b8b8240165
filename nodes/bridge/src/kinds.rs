//! The `dem_msgs` types the bridge carries: the compact fixed-size messages, and on request
//! (`bulk = true` in the topic's configuration, down-sampled and rate-limited) the particle
//! snapshot. The contact slices stay on shared memory.

use dem_msgs::topics;

macro_rules! kinds {
    ($($kind:ident = $topic:expr, from_ros: $from:expr;)*) => {
        /// A bridged message type.
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum Kind { $($kind,)* }

        impl Kind {
            /// Every bridged type.
            pub const ALL: &'static [Kind] = &[$(Kind::$kind,)*];

            /// The short type name (`CellState`).
            pub const fn type_name(self) -> &'static str {
                match self { $(Kind::$kind => stringify!($kind),)* }
            }

            /// The topic (relative to the run) the nodes publish this type on.
            pub const fn default_topic(self) -> &'static str {
                match self { $(Kind::$kind => $topic,)* }
            }

            /// Whether ROS 2 peers may publish it into the run (commands only).
            pub const fn from_ros(self) -> bool {
                match self { $(Kind::$kind => $from,)* }
            }
        }
    };
}

kinds! {
    CellState = topics::CELL_STATE, from_ros: false;
    JobProgress = topics::JOB_PROGRESS, from_ros: false;
    JobResult = topics::JOB_RESULT, from_ros: false;
    Event = topics::EVENTS, from_ros: false;
    NodeState = topics::NODE_STATE, from_ros: false;
    ServoInput = topics::SERVO_INPUT, from_ros: false;
    ServoCommand = topics::SERVO_COMMAND, from_ros: false;
    LifecycleCommand = topics::SERVO_LIFECYCLE, from_ros: true;
    SetpointCommand = topics::SETPOINT, from_ros: true;
    ParticleSnapshot = topics::PARTICLES, from_ros: false;
}

impl Kind {
    /// By `CellState`, `dem_msgs/CellState` or `dem_msgs/msg/CellState`.
    pub fn by_type(name: &str) -> Option<Kind> {
        let short = name
            .strip_prefix("dem_msgs/msg/")
            .or_else(|| name.strip_prefix("dem_msgs/"))
            .unwrap_or(name);
        Kind::ALL.iter().copied().find(|k| k.type_name() == short)
    }

    /// The type the nodes publish on `topic`.
    pub fn by_topic(topic: &str) -> Option<Kind> {
        Kind::ALL
            .iter()
            .copied()
            .find(|k| k.default_topic() == topic)
    }

    /// `CellState, JobProgress, ...`.
    pub fn names() -> String {
        Kind::ALL
            .iter()
            .map(|k| k.type_name())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The types ROS 2 peers may publish into a run.
    pub fn from_ros_names() -> String {
        Kind::ALL
            .iter()
            .filter(|k| k.from_ros())
            .map(|k| k.type_name())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Whether it is a bulk array (a slice on shared memory), bridged only on request.
    pub const fn bulk(self) -> bool {
        matches!(self, Kind::ParticleSnapshot)
    }

    /// The DDS type name: `dem_msgs::msg::dds_::CellState_`.
    pub fn dds_type_name(self) -> String {
        format!("dem_msgs::msg::dds_::{}_", self.type_name())
    }
}
