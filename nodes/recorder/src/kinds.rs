//! The message types the recorder knows: which topic carries which type, and the typed value
//! of a decoded message.
//!
//! A topic's type follows from its last path segment (`cell_state`, `sim_0/cell_state`, ...),
//! with the standard names of [`dem_msgs::topics`], plus `campaign_results` (the campaign's
//! result documents, a `JobResult`). Fixed-size types travel on iceoryx2 as one `T` per
//! sample; the particle and contact snapshots travel as slices with a `SnapshotHeader` user
//! header (topics ending in `particles` / `contacts`, [`SliceKind::for_topic`]) and are
//! recorded as `ParticleSnapshot` / `ContactSnapshot` messages. Both can be recorded and
//! replayed.

use std::fmt::Debug;

use dem_msgs::{
    CellState, ContactSnapshot, Event, JobProgress, JobRequest, JobResult, LifecycleCommand,
    MsgError, NodeState, ParticleSnapshot, RosMessage, ServoCommand, ServoInput, SetpointCommand,
    topics,
};
use iceoryx2::prelude::ZeroCopySend;

/// A fixed-size message: one `T` per iceoryx2 sample, recordable and replayable.
pub trait FixedMessage: RosMessage + ZeroCopySend + Copy + Debug + PartialEq + 'static {
    /// The kind of this type.
    const KIND: Kind;

    /// The message's own validation (`T::validate` of `dem_msgs`).
    fn check(&self) -> Result<(), MsgError>;

    /// Wall-clock publication time carried by the message, ns since the Unix epoch (0: none).
    fn stamp_ns(&self) -> u64;

    /// The typed value.
    fn into_any(self) -> AnyMessage;

    /// The value, if `m` is of this type.
    fn from_any(m: &AnyMessage) -> Option<&Self>;
}

/// A decoded message of any type the recorder knows.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyMessage {
    CellState(CellState),
    ServoInput(ServoInput),
    ServoCommand(ServoCommand),
    Event(Event),
    NodeState(NodeState),
    JobRequest(JobRequest),
    JobProgress(JobProgress),
    JobResult(JobResult),
    LifecycleCommand(LifecycleCommand),
    SetpointCommand(SetpointCommand),
    /// A particle snapshot (a `[ParticleRecord]` slice on iceoryx2).
    ParticleSnapshot(ParticleSnapshot),
    /// A contact snapshot (a `[ContactRecord]` slice on iceoryx2).
    ContactSnapshot(ContactSnapshot),
}

/// Calls `$body` with `$t` bound to the Rust type of the fixed-size kind `$kind`.
#[macro_export]
#[doc(hidden)]
macro_rules! with_fixed_kind {
    ($kind:expr, $t:ident => $body:expr) => {
        match $kind {
            $crate::Kind::CellState => {
                type $t = ::dem_msgs::CellState;
                $body
            }
            $crate::Kind::ServoInput => {
                type $t = ::dem_msgs::ServoInput;
                $body
            }
            $crate::Kind::ServoCommand => {
                type $t = ::dem_msgs::ServoCommand;
                $body
            }
            $crate::Kind::Event => {
                type $t = ::dem_msgs::Event;
                $body
            }
            $crate::Kind::NodeState => {
                type $t = ::dem_msgs::NodeState;
                $body
            }
            $crate::Kind::JobRequest => {
                type $t = ::dem_msgs::JobRequest;
                $body
            }
            $crate::Kind::JobProgress => {
                type $t = ::dem_msgs::JobProgress;
                $body
            }
            $crate::Kind::JobResult => {
                type $t = ::dem_msgs::JobResult;
                $body
            }
            $crate::Kind::LifecycleCommand => {
                type $t = ::dem_msgs::LifecycleCommand;
                $body
            }
            $crate::Kind::SetpointCommand => {
                type $t = ::dem_msgs::SetpointCommand;
                $body
            }
        }
    };
}

macro_rules! kinds {
    ($($kind:ident => $topic:expr, stamp: |$m:ident| $stamp:expr;)*) => {
        /// The fixed-size message types, each with its standard topic.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum Kind {
            $(
                #[doc = concat!("`dem_msgs/msg/", stringify!($kind), "`")]
                $kind,
            )*
        }

        impl Kind {
            /// Every fixed-size kind.
            pub const ALL: &'static [Kind] = &[$(Kind::$kind),*];

            /// The standard topic name (relative to `/dem/<run>/`).
            pub fn topic(self) -> &'static str {
                match self {
                    $(Kind::$kind => $topic,)*
                }
            }

            /// The ROS 2 type name, `dem_msgs/msg/X`.
            pub fn type_name(self) -> &'static str {
                match self {
                    $(Kind::$kind => <$kind as RosMessage>::TYPE_NAME,)*
                }
            }

            /// The kind of a ROS 2 type name (an MCAP schema name).
            pub fn from_type_name(name: &str) -> Option<Kind> {
                $(
                    if name == <$kind as RosMessage>::TYPE_NAME {
                        return Some(Kind::$kind);
                    }
                )*
                None
            }

            /// The kind of a topic name relative to the run (`cell_state`, `sim_0/cell_state`):
            /// its last segment must be a standard topic name (or `campaign_results`).
            pub fn for_topic(name: &str) -> Option<Kind> {
                let last = name.rsplit('/').next().unwrap_or(name);
                if last == dem_ports::RESULTS_TOPIC {
                    return Some(Kind::JobResult);
                }
                $(
                    if last == $topic {
                        return Some(Kind::$kind);
                    }
                )*
                None
            }
        }

        $(
            impl FixedMessage for $kind {
                const KIND: Kind = Kind::$kind;

                fn check(&self) -> Result<(), MsgError> {
                    self.validate()
                }

                fn stamp_ns(&self) -> u64 {
                    let $m = self;
                    $stamp
                }

                fn into_any(self) -> AnyMessage {
                    AnyMessage::$kind(self)
                }

                fn from_any(m: &AnyMessage) -> Option<&Self> {
                    match m {
                        AnyMessage::$kind(v) => Some(v),
                        _ => None,
                    }
                }
            }
        )*
    };
}

kinds! {
    CellState => topics::CELL_STATE, stamp: |m| m.header.stamp_ns;
    ServoInput => topics::SERVO_INPUT, stamp: |m| m.header.stamp_ns;
    ServoCommand => topics::SERVO_COMMAND, stamp: |m| m.header.stamp_ns;
    Event => topics::EVENTS, stamp: |m| m.header.stamp_ns;
    NodeState => topics::NODE_STATE, stamp: |m| m.stamp_ns;
    JobRequest => topics::JOB_REQUEST, stamp: |_m| 0;
    JobProgress => topics::JOB_PROGRESS, stamp: |m| m.header.stamp_ns;
    JobResult => topics::JOB_RESULT, stamp: |m| m.header.stamp_ns;
    LifecycleCommand => topics::SERVO_LIFECYCLE, stamp: |m| m.header.stamp_ns;
    SetpointCommand => topics::SETPOINT, stamp: |m| m.header.stamp_ns;
}

/// The slice (snapshot) message types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SliceKind {
    /// `[ParticleRecord]` slices, recorded as `dem_msgs/msg/ParticleSnapshot`.
    Particles,
    /// `[ContactRecord]` slices, recorded as `dem_msgs/msg/ContactSnapshot`.
    Contacts,
}

impl SliceKind {
    /// The kind of a topic relative to the run whose last segment is `particles` or
    /// `contacts` (`particles`, `points/particles`, `sim_0/contacts`).
    pub fn for_topic(name: &str) -> Option<SliceKind> {
        match name.rsplit('/').next().unwrap_or(name) {
            topics::PARTICLES => Some(SliceKind::Particles),
            topics::CONTACTS => Some(SliceKind::Contacts),
            _ => None,
        }
    }

    /// The kind of a ROS 2 type name (an MCAP schema name).
    pub fn from_type_name(name: &str) -> Option<SliceKind> {
        if name == ParticleSnapshot::TYPE_NAME {
            Some(SliceKind::Particles)
        } else if name == ContactSnapshot::TYPE_NAME {
            Some(SliceKind::Contacts)
        } else {
            None
        }
    }

    /// The ROS 2 type name of the recorded message.
    pub fn type_name(self) -> &'static str {
        match self {
            SliceKind::Particles => ParticleSnapshot::TYPE_NAME,
            SliceKind::Contacts => ContactSnapshot::TYPE_NAME,
        }
    }
}

/// The topics `dem-recorder` records by default: every fixed-size topic of the run except
/// `job_request`, whose service may become a request-response one (a recorder must not create
/// it as publish-subscribe first).
pub const DEFAULT_TOPICS: &[&str] = &[
    topics::CELL_STATE,
    topics::SERVO_INPUT,
    topics::SERVO_COMMAND,
    topics::EVENTS,
    topics::NODE_STATE,
    topics::JOB_PROGRESS,
    topics::JOB_RESULT,
    topics::SERVO_LIFECYCLE,
    topics::SETPOINT,
];

impl AnyMessage {
    /// The ROS 2 type name of the value.
    pub fn type_name(&self) -> &'static str {
        match self {
            AnyMessage::CellState(_) => CellState::TYPE_NAME,
            AnyMessage::ServoInput(_) => ServoInput::TYPE_NAME,
            AnyMessage::ServoCommand(_) => ServoCommand::TYPE_NAME,
            AnyMessage::Event(_) => Event::TYPE_NAME,
            AnyMessage::NodeState(_) => NodeState::TYPE_NAME,
            AnyMessage::JobRequest(_) => JobRequest::TYPE_NAME,
            AnyMessage::JobProgress(_) => JobProgress::TYPE_NAME,
            AnyMessage::JobResult(_) => JobResult::TYPE_NAME,
            AnyMessage::LifecycleCommand(_) => LifecycleCommand::TYPE_NAME,
            AnyMessage::SetpointCommand(_) => SetpointCommand::TYPE_NAME,
            AnyMessage::ParticleSnapshot(_) => ParticleSnapshot::TYPE_NAME,
            AnyMessage::ContactSnapshot(_) => ContactSnapshot::TYPE_NAME,
        }
    }

    /// The value as `T`, if it is one.
    pub fn get<T: FixedMessage>(&self) -> Option<&T> {
        T::from_any(self)
    }

    /// Decodes a CDR payload by ROS 2 type name (validating it). `Ok(None)` for a type the
    /// recorder does not know.
    pub fn from_cdr(type_name: &str, cdr: &[u8]) -> Result<Option<AnyMessage>, MsgError> {
        if let Some(kind) = Kind::from_type_name(type_name) {
            return with_fixed_kind!(kind, T => T::from_cdr(cdr).map(|m| Some(m.into_any())));
        }
        if type_name == ParticleSnapshot::TYPE_NAME {
            return ParticleSnapshot::from_cdr(cdr).map(|m| Some(AnyMessage::ParticleSnapshot(m)));
        }
        if type_name == ContactSnapshot::TYPE_NAME {
            return ContactSnapshot::from_cdr(cdr).map(|m| Some(AnyMessage::ContactSnapshot(m)));
        }
        Ok(None)
    }

    /// The CDR payload of the value.
    pub fn to_cdr(&self) -> Vec<u8> {
        match self {
            AnyMessage::CellState(m) => m.to_cdr(),
            AnyMessage::ServoInput(m) => m.to_cdr(),
            AnyMessage::ServoCommand(m) => m.to_cdr(),
            AnyMessage::Event(m) => m.to_cdr(),
            AnyMessage::NodeState(m) => m.to_cdr(),
            AnyMessage::JobRequest(m) => m.to_cdr(),
            AnyMessage::JobProgress(m) => m.to_cdr(),
            AnyMessage::JobResult(m) => m.to_cdr(),
            AnyMessage::LifecycleCommand(m) => m.to_cdr(),
            AnyMessage::SetpointCommand(m) => m.to_cdr(),
            AnyMessage::ParticleSnapshot(m) => m.to_cdr(),
            AnyMessage::ContactSnapshot(m) => m.to_cdr(),
        }
    }
}

/// The bytes of a fixed-size message as they lie on shared memory (the types are `repr(C)`
/// without padding, so every byte is defined).
pub fn payload_bytes<T: FixedMessage>(m: &T) -> &[u8] {
    // SAFETY: `T` is `repr(C)`, `Copy` and padding-free (dem_msgs asserts the sizes), so all
    // `size_of::<T>()` bytes behind the reference are initialised and live as long as `m`.
    unsafe { std::slice::from_raw_parts((m as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// Whether `m` survives CDR unchanged byte for byte (`from_cdr(to_cdr(m))` has the same bytes).
/// It does not when, e.g., a `ByteBuf` holds stray bytes past its length: the content is kept,
/// but a replay would publish the canonical bytes.
pub fn is_canonical<T: FixedMessage>(m: &T) -> bool {
    match T::from_cdr(&m.to_cdr()) {
        Ok(back) => payload_bytes(&back) == payload_bytes(m),
        Err(_) => false,
    }
}
