//! ROS 2 messages as Rust types and their CDR encoding: the data layer the ROS 2 plan log
//! ([`crate::log::ros2`]) writes and the recording reader ([`crate::demos::recording`]) reads.
//! It depends on nothing else in the crate.

pub mod msgs;

use crate::error::{Error, Result};

/// The CDR encoding of a message: the XCDR1 little-endian encapsulation header `00 01 00 00`,
/// then the body, aligned relative to the body's start.
pub fn encode<T: serde::Serialize>(msg: &T) -> Result<Vec<u8>> {
    cdr::serialize::<_, _, cdr::CdrLe>(msg, cdr::Infinite)
        .map_err(|e| Error::Runtime(format!("CDR-encoding a message: {e}")))
}

/// Decodes a CDR message (either byte order, read from its encapsulation header).
pub fn decode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T> {
    cdr::deserialize::<T>(bytes).map_err(|e| Error::Runtime(format!("decoding a CDR message: {e}")))
}
