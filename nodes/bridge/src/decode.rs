//! Decoding DDS samples field by field, so that a malformed sample (too short, too long, a
//! string that is not UTF-8) is refused with the name of the field where decoding failed,
//! before the type's `validate()` checks the values (NaN, unknown codes, ranges).
//!
//! CDR has no framing: a struct is its fields in turn, and `cdr-encoding` deserialises a
//! struct as a sequence. The seed below reads the fields one by one as sequence elements with
//! the very deserializer ros2-client hands it (the byte order of the sample's encapsulation),
//! then probes for trailing bytes.

use std::fmt;
use std::marker::PhantomData;

use dem_msgs::wire;
use serde::de::{DeserializeSeed, Deserializer, SeqAccess, Visitor};

/// Why a sample was refused while decoding: the field and what went wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejected {
    pub field: String,
    pub detail: String,
}

/// The outcome of decoding one sample.
pub type Decoded<W> = Result<W, Rejected>;

/// Bytes tolerated after the last field (CDR padding to a multiple of 4).
pub const MAX_TRAILING: usize = 3;

/// A wire struct decodable field by field.
pub trait Fieldwise: Sized + 'static {
    /// Number of top-level fields.
    const FIELDS: usize;
    /// Reads the fields in order, naming the one that fails.
    fn visit<'de, A: SeqAccess<'de>>(seq: &mut A) -> Result<Self, Rejected>;
}

macro_rules! fieldwise {
    ($($ty:ident { $($field:ident: $fty:ty),* $(,)? })*) => {$(
        impl Fieldwise for wire::$ty {
            const FIELDS: usize = [$(stringify!($field)),*].len();
            fn visit<'de, A: SeqAccess<'de>>(seq: &mut A) -> Result<Self, Rejected> {
                Ok(wire::$ty {
                    $($field: match seq.next_element::<$fty>() {
                        Ok(Some(v)) => v,
                        Ok(None) => {
                            return Err(Rejected {
                                field: stringify!($field).to_string(),
                                detail: "missing".to_string(),
                            })
                        }
                        Err(e) => {
                            return Err(Rejected {
                                field: stringify!($field).to_string(),
                                detail: format!("cannot be decoded: {e}"),
                            })
                        }
                    },)*
                })
            }
        }
    )*};
}

fieldwise! {
    LifecycleCommand {
        header: wire::Header,
        node_name: String,
        transition: u8,
        at_step: u64,
        sequence: u64,
    }
    SetpointCommand {
        header: wire::Header,
        targets: [f64; 3],
        at_step: u64,
        sequence: u64,
        modes: [u8; 3],
    }
}

/// The `DeserializeSeed` given to `Subscription::take_seed`.
pub struct Seed<W>(PhantomData<fn() -> W>);

impl<W> Seed<W> {
    pub fn new() -> Self {
        Seed(PhantomData)
    }
}

impl<W> Default for Seed<W> {
    fn default() -> Self {
        Self::new()
    }
}

impl<W> Clone for Seed<W> {
    fn clone(&self) -> Self {
        Seed(PhantomData)
    }
}

impl<'de, W: Fieldwise> DeserializeSeed<'de> for Seed<W> {
    type Value = Decoded<W>;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Self::Value, D::Error> {
        // room for the fields and for MAX_TRAILING + 1 probing bytes
        deserializer.deserialize_tuple(W::FIELDS + MAX_TRAILING + 1, FieldVisitor::<W>(PhantomData))
    }
}

struct FieldVisitor<W>(PhantomData<fn() -> W>);

impl<'de, W: Fieldwise> Visitor<'de> for FieldVisitor<W> {
    type Value = Decoded<W>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("the fields of a dem_msgs message")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let value = match W::visit(&mut seq) {
            Ok(v) => v,
            Err(r) => return Ok(Err(r)),
        };
        let mut trailing = 0;
        while trailing <= MAX_TRAILING {
            match seq.next_element::<u8>() {
                Ok(Some(_)) => trailing += 1,
                _ => break,
            }
        }
        if trailing > MAX_TRAILING {
            return Ok(Err(Rejected {
                field: "(end)".to_string(),
                detail: format!(
                    "more than {MAX_TRAILING} bytes after the last field: the sample is longer \
                     than the type (a different definition under the same type name?)"
                ),
            }));
        }
        Ok(Ok(value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use byteorder::LittleEndian;
    use dem_msgs::RosMessage;

    fn decode(body: &[u8]) -> Decoded<wire::LifecycleCommand> {
        let mut de = cdr_encoding::CdrDeserializer::<LittleEndian>::new(body);
        Seed::<wire::LifecycleCommand>::new()
            .deserialize(&mut de)
            .expect("the seed never fails")
    }

    fn sample() -> dem_msgs::LifecycleCommand {
        dem_msgs::LifecycleCommand::new(
            dem_msgs::Header::now(10, 0.5),
            "servo",
            dem_msgs::LifecycleTransition::DeactivateAtStep,
            400,
            7,
        )
        .unwrap()
    }

    #[test]
    fn a_good_sample_decodes_and_a_short_or_long_one_names_the_field() {
        let m = sample();
        let cdr = m.to_cdr();
        let body = &cdr[4..];
        let w = decode(body).unwrap();
        assert_eq!(w, wire::LifecycleCommand::from(&m));
        let short = decode(&body[..body.len() - 4]).unwrap_err();
        assert_eq!(short.field, "sequence", "{short:?}");
        let mut long = body.to_vec();
        long.extend_from_slice(&[0; 8]);
        let long = decode(&long).unwrap_err();
        assert_eq!(long.field, "(end)", "{long:?}");
        let mut padded = body.to_vec();
        padded.extend_from_slice(&[0; 3]);
        assert!(decode(&padded).is_ok());
        // a string that is not UTF-8
        let mut bad = body.to_vec();
        bad[24 + 4] = 0xff;
        let bad = decode(&bad).unwrap_err();
        assert_eq!(bad.field, "node_name", "{bad:?}");
    }
}
