//! The one error type of the crate.

use std::fmt;

/// Everything that can be wrong with a message, a CDR payload or a name.
///
/// Field errors name the message type (`CellState`), the field path inside it (`header.time`,
/// `particles[12].radius`) and what is wrong, including the allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MsgError {
    /// A field holds a value outside its allowed range, or a CDR field failed to decode.
    #[error("{type_name}.{field}: {problem}")]
    Field {
        /// The message type, e.g. `CellState`.
        type_name: &'static str,
        /// The field path inside the message, e.g. `header.time` or `particles[3].mass`.
        field: String,
        /// What is wrong with it.
        problem: Problem,
    },
    /// A CDR payload is malformed as a whole (encapsulation header, trailing bytes).
    #[error("{type_name}: {problem}")]
    Payload {
        /// The message type the payload was decoded as.
        type_name: &'static str,
        /// What is wrong with it.
        problem: Problem,
    },
    /// A numeric code does not name a variant of an enumeration.
    #[error("{0}")]
    UnknownCode(UnknownCode),
    /// A run id or topic name is not a valid ROS 2 name.
    #[error("invalid {role} {token:?}: {reason}")]
    Name {
        /// What the name is used as: `run id`, `topic name` or `service name`.
        role: &'static str,
        /// The offending token (or the whole name when it is its length that fails).
        token: String,
        /// Which rule it breaks.
        reason: String,
    },
}

/// What is wrong with a field or a payload.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Problem {
    /// A float is NaN or infinite.
    #[error("{value} is not finite; allowed: {allowed}")]
    NotFinite {
        /// The value, formatted.
        value: String,
        /// The allowed range.
        allowed: String,
    },
    /// A value is outside its range.
    #[error("{value} is out of range; allowed: {allowed}")]
    OutOfRange {
        /// The value, formatted.
        value: String,
        /// The allowed range.
        allowed: String,
    },
    /// A code is not one of the enumeration's.
    #[error("{0}")]
    UnknownCode(UnknownCode),
    /// A string does not fit its fixed buffer.
    #[error("a string of {len} bytes does not fit; the limit is {limit} bytes of UTF-8")]
    TooLong {
        /// The length of the string, in bytes.
        len: usize,
        /// The capacity of the field, in bytes.
        limit: usize,
    },
    /// A string field holds bytes that are not UTF-8.
    #[error("not valid UTF-8: {0}")]
    InvalidUtf8(String),
    /// A string contains a NUL byte (CDR strings are NUL terminated, so they cannot carry one).
    #[error("contains a NUL byte at offset {0}; strings must not contain NUL")]
    Nul(usize),
    /// A NUL-padded string has non-zero bytes after its terminating NUL.
    #[error("non-zero byte after the terminating NUL at offset {0}; the padding must be zero")]
    DirtyPadding(usize),
    /// A reserved field is not zero.
    #[error("reserved bytes must be zero, found {0:?}")]
    ReservedNotZero(Vec<u8>),
    /// Two fields disagree.
    #[error("{0}")]
    Inconsistent(String),
    /// The CDR decoder failed on this field.
    #[error("CDR decoding failed: {0}")]
    Cdr(String),
    /// The 4-byte CDR encapsulation header is missing or not plain CDR.
    #[error("bad CDR encapsulation header {header:02x?}: {reason}")]
    Encapsulation {
        /// The header bytes found (fewer than 4 if the payload is shorter).
        header: Vec<u8>,
        /// Why it is refused.
        reason: &'static str,
    },
    /// Bytes are left after the message.
    #[error("{0} bytes left after the end of the message (at most 3 bytes of padding allowed)")]
    TrailingBytes(usize),
}

/// A numeric code that does not name a variant of an enumeration; the error of the enums'
/// `TryFrom` conversions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownCode {
    /// The enumeration, e.g. `JobKind`.
    pub enum_name: &'static str,
    /// The code received.
    pub code: u64,
    /// The allowed codes with their meaning, e.g. `1 = LoadCheckpoint, 2 = ForkCheckpoint`.
    pub allowed: &'static str,
}

impl fmt::Display for UnknownCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown {} code {}; allowed: {}",
            self.enum_name, self.code, self.allowed
        )
    }
}

impl std::error::Error for UnknownCode {}

impl MsgError {
    /// A field error of `type_name`.
    pub(crate) fn field(
        type_name: &'static str,
        field: impl Into<String>,
        problem: Problem,
    ) -> Self {
        MsgError::Field {
            type_name,
            field: field.into(),
            problem,
        }
    }

    /// Re-homes an error of a nested value: the type becomes `type_name` and `prefix` (e.g.
    /// `header` or `particles[3]`) is put in front of the field path.
    pub(crate) fn nested(self, type_name: &'static str, prefix: &str) -> Self {
        match self {
            MsgError::Field { field, problem, .. } => MsgError::Field {
                type_name,
                field: join_path(prefix, &field),
                problem,
            },
            MsgError::UnknownCode(code) => MsgError::Field {
                type_name,
                field: prefix.to_string(),
                problem: Problem::UnknownCode(code),
            },
            other => other,
        }
    }

    /// The field path of a field error (`None` for other errors).
    pub fn field_path(&self) -> Option<&str> {
        match self {
            MsgError::Field { field, .. } => Some(field),
            _ => None,
        }
    }

    /// The message type named by the error, if any.
    pub fn type_name(&self) -> Option<&'static str> {
        match self {
            MsgError::Field { type_name, .. } | MsgError::Payload { type_name, .. } => {
                Some(type_name)
            }
            _ => None,
        }
    }
}

/// `a` + `b` as a field path: `header` + `time` = `header.time`, `particles` + `[3].x` =
/// `particles[3].x`.
pub(crate) fn join_path(a: &str, b: &str) -> String {
    if a.is_empty() {
        b.to_string()
    } else if b.is_empty() {
        a.to_string()
    } else if b.starts_with('[') {
        format!("{a}{b}")
    } else {
        format!("{a}.{b}")
    }
}
