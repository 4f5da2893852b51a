//! The variant names, in wire order, of every enum on the host link, read from the types
//! themselves: serde hands a deserializer an enum's name and its variant names in declaration
//! order (which is the order of the variant indices postcard writes), so a deserializer that
//! records them and stops is an exact reflection of the type. `protocol-vectors` writes the
//! result to `protocol/vectors/enums.json`, against which the Python enums are checked: a
//! reordered, renamed, added or removed variant on either side fails a test. The fault bits
//! (constants, which serde cannot see) are listed by [`fault_bits`], and a test checks that the
//! list names every constant of the `fault` module.

use serde::de::{self, DeserializeOwned, Deserializer, Visitor};

use crate::messages::*;

/// Why the capturing deserializer stopped (always: it only records).
#[derive(Debug)]
struct Stop;

impl core::fmt::Display for Stop {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("schema capture stops here")
    }
}

impl std::error::Error for Stop {}

impl de::Error for Stop {
    fn custom<T: core::fmt::Display>(_: T) -> Self {
        Stop
    }
}

type Captured = Option<(&'static str, &'static [&'static str])>;

struct Capture<'a>(&'a mut Captured);

impl<'de> Deserializer<'de> for Capture<'_> {
    type Error = Stop;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Stop> {
        Err(Stop)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        name: &'static str,
        variants: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, Stop> {
        *self.0 = Some((name, variants));
        Err(Stop)
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map struct identifier
        ignored_any
    }
}

/// The name of enum `T` and its variant names in wire order, or `None` if `T` is no enum.
pub fn variants_of<T: DeserializeOwned>() -> Option<(&'static str, &'static [&'static str])> {
    let mut captured = None;
    let _ = T::deserialize(Capture(&mut captured));
    captured
}

/// The [`crate::messages::fault`] bits by name: the flags StateDrop and Status carry.
pub fn fault_bits() -> Vec<(&'static str, u8)> {
    use crate::messages::fault;
    vec![
        ("MOTOR", fault::MOTOR),
        ("LINK_TIMEOUT", fault::LINK_TIMEOUT),
        ("INVALID_COMMAND", fault::INVALID_COMMAND),
        ("SAMPLE_INCOMPLETE", fault::SAMPLE_INCOMPLETE),
        ("BUS_TIMEOUT", fault::BUS_TIMEOUT),
        ("LEARNER_SATURATION", fault::LEARNER_SATURATION),
        ("AUTH_REFUSED", fault::AUTH_REFUSED),
        ("LOG_OVERWRITTEN", fault::LOG_OVERWRITTEN),
    ]
}

/// Every enum of [`crate::messages`], by name, with its variants in wire order.
pub fn wire_enums() -> Vec<(&'static str, &'static [&'static str])> {
    [
        variants_of::<ModeKind>(),
        variants_of::<ControlDrop>(),
        variants_of::<Mode>(),
        variants_of::<Algorithm>(),
        variants_of::<TraceKind>(),
        variants_of::<DemonRole>(),
        variants_of::<BehaviourPolicy>(),
        variants_of::<ParameterId>(),
        variants_of::<Parameter>(),
        variants_of::<WeightVector>(),
        variants_of::<Command>(),
        variants_of::<HelloVerdict>(),
        variants_of::<NackReason>(),
        variants_of::<NackDetail>(),
        variants_of::<Argument>(),
        variants_of::<ErrorCode>(),
        variants_of::<Message>(),
    ]
    .into_iter()
    .flatten()
    .collect()
}
