//! CDR (OMG XCDR1, "plain CDR") encoding of ROS 2 messages, as rmw_fastrtps, rmw_cyclonedds,
//! rmw_zenoh and rosbag2 carry them: a 4-byte encapsulation header (`00 01 00 00` CDR
//! little-endian, `00 00 00 00` CDR big-endian), then the fields in order, each primitive
//! aligned to its size (relative to the end of the header), strings as `u32` length including
//! the NUL terminator, then the bytes and the NUL, sequences as `u32` count then the elements,
//! fixed arrays as their elements only.
//!
//! The (de)serialisation itself is the `cdr` crate's. Before deserialising, [`decode`] walks the
//! payload with the type's field table ([`crate::description`]) and rejects any string or
//! sequence length that is larger than the bytes left: `cdr` 0.2.4 allocates (and zeroes) a
//! string or byte buffer of the announced length before it reads it (`Deserializer::read_vec`),
//! so a lying length would cost up to 4 GiB.
//!
//! Trailing bytes after the last field are accepted (ROS 2 middlewares may pad a payload to a
//! multiple of 4; rosbags and this encoder do not pad).

use serde::Serialize;

use crate::description::{BaseType, Container, Field, MessageDescription};
use crate::RosMessage;

/// The CDR little-endian encapsulation id (the one [`encode`] writes).
pub const CDR_LE: [u8; 2] = [0x00, 0x01];
/// The CDR big-endian encapsulation id.
pub const CDR_BE: [u8; 2] = [0x00, 0x00];

/// Why a payload could not be encoded or decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The encapsulation id is not CDR_LE or CDR_BE (e.g. XCDR2 or a parameter list).
    #[error("unsupported CDR encapsulation {got:02x?} (expected 00 01 CDR_LE or 00 00 CDR_BE)")]
    Encapsulation { got: [u8; 2] },
    /// The payload ends before the message does (this includes an empty payload or one shorter
    /// than the 4-byte header).
    #[error("CDR payload is truncated")]
    Truncated,
    /// A string or sequence announces more elements than the payload has bytes left.
    #[error("field {field}: length {len} is larger than the {remaining} bytes left")]
    LengthTooLarge { field: &'static str, len: u32, remaining: usize },
    /// The bytes are not a valid message of the type (bad bool, non-UTF-8 string, ...).
    #[error("invalid CDR payload: {0}")]
    Invalid(String),
    /// The message cannot be encoded (e.g. a sequence longer than `u32::MAX`).
    #[error("cannot encode message: {0}")]
    Encode(String),
}

/// Encodes a message as CDR little-endian with the `00 01 00 00` header.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, CdrError> {
    cdr::serialize::<_, _, cdr::CdrLe>(msg, cdr::Infinite).map_err(|e| CdrError::Encode(e.to_string()))
}

/// Decodes a CDR_LE or CDR_BE payload (header included) into a message, after checking every
/// length in it against the bytes left. Never panics; allocates at most about the payload's size.
pub fn decode<T: RosMessage>(bytes: &[u8]) -> Result<T, CdrError> {
    let header: [u8; 4] = bytes.get(..4).and_then(|h| h.try_into().ok()).ok_or(CdrError::Truncated)?;
    let big_endian = match [header[0], header[1]] {
        CDR_LE => false,
        CDR_BE => true,
        got => return Err(CdrError::Encapsulation { got }),
    };
    check_layout(T::description(), &bytes[4..], big_endian)?;
    cdr::deserialize::<T>(bytes).map_err(|e| match e {
        cdr::Error::Io(ref io) if io.kind() == std::io::ErrorKind::UnexpectedEof => CdrError::Truncated,
        other => CdrError::Invalid(other.to_string()),
    })
}

/// Walks `body` (the payload after the header) as a message of `desc`: every field must fit, and
/// every string and sequence length must be at most the bytes left.
pub fn check_layout(desc: &'static MessageDescription, body: &[u8], big_endian: bool) -> Result<(), CdrError> {
    let mut walker = Walker { body, pos: 0, big_endian };
    walker.message(desc)
}

struct Walker<'a> {
    body: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl Walker<'_> {
    fn remaining(&self) -> usize {
        self.body.len().saturating_sub(self.pos)
    }

    fn align(&mut self, n: usize) -> Result<(), CdrError> {
        let pad = (n - self.pos % n) % n;
        self.skip(pad)
    }

    fn skip(&mut self, n: usize) -> Result<(), CdrError> {
        if n > self.remaining() {
            return Err(CdrError::Truncated);
        }
        self.pos += n;
        Ok(())
    }

    fn length(&mut self, field: &'static str, element_size: usize) -> Result<usize, CdrError> {
        self.align(4)?;
        let b = self.body.get(self.pos..self.pos + 4).ok_or(CdrError::Truncated)?;
        let raw = [b[0], b[1], b[2], b[3]];
        let len = if self.big_endian { u32::from_be_bytes(raw) } else { u32::from_le_bytes(raw) };
        self.pos += 4;
        let remaining = self.remaining();
        if (len as usize).saturating_mul(element_size) > remaining {
            return Err(CdrError::LengthTooLarge { field, len, remaining });
        }
        Ok(len as usize)
    }

    fn message(&mut self, desc: &'static MessageDescription) -> Result<(), CdrError> {
        desc.fields.iter().try_for_each(|f| self.field(f))
    }

    fn field(&mut self, f: &Field) -> Result<(), CdrError> {
        let count = match f.container {
            Container::Single => 1,
            Container::Array(n) => usize::try_from(n).map_err(|_| CdrError::Truncated)?,
            Container::BoundedSequence(_) | Container::Sequence => {
                // Every element takes at least one byte (a message has at least one field).
                let min = f.base.primitive_size().unwrap_or(1);
                self.length(f.name, min)?
            }
        };
        match f.base.primitive_size() {
            Some(size) => {
                if count > 0 {
                    self.align(size)?;
                }
                self.skip(count.saturating_mul(size))
            }
            None => (0..count).try_for_each(|_| self.element(f)),
        }
    }

    fn element(&mut self, f: &Field) -> Result<(), CdrError> {
        match f.base {
            BaseType::Nested(d) => self.message(d),
            _ => {
                let len = self.length(f.name, 1)?;
                self.skip(len)
            }
        }
    }
}
