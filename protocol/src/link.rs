//! Host-link framing: `0x00 ‖ COBS(version ‖ postcard(frame) ‖ CRC-32) ‖ 0x00`.
//!
//! - `version` is one byte, [`PROTOCOL_VERSION`], so a peer speaking another version fails
//!   loudly with [`LinkError::WrongVersion`] instead of misreading fields.
//! - The CRC is CRC-32/ISO-HDLC (the one of zlib.crc32) over version and postcard bytes,
//!   appended little-endian.
//! - COBS (Cheshire & Baker 1999) leaves 0x00 only as the delimiter. Each frame also starts
//!   with a delimiter, so line noise before a frame ends at that 0x00 instead of corrupting the
//!   frame; the decoder ignores empty frames. It costs one byte per frame.
//!
//! [`FrameDecoder`] takes bytes in any chunking, resyncs at the next 0x00 and reports each run
//! of bad input between two good frames once (the first error in it), never panicking.

use crate::messages::{Frame, Message, StateDrop, MESSAGE_KINDS};
use crc::{Crc, CRC_32_ISO_HDLC};

/// The protocol version; bump it on any change of the wire format.
pub const PROTOCOL_VERSION: u8 = 2;
/// Largest `version ‖ postcard(frame) ‖ CRC` any message produces (checked by a test that
/// encodes the largest value of every message).
pub const MAX_PAYLOAD: usize = 220;
/// Largest COBS-encoded payload, without delimiters.
pub const MAX_ENCODED: usize = MAX_PAYLOAD + MAX_PAYLOAD.div_ceil(254);
/// Largest frame on the wire, both delimiters included. Size transmit buffers with this.
pub const MAX_WIRE_FRAME: usize = MAX_ENCODED + 2;
/// Largest framed StateDrop (all fields at their widest), checked by a test.
pub const STATE_DROP_MAX_WIRE: usize = 120;

/// The CRC of the host link and of log chunks.
pub const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// The radio link's default speed.
pub const DEFAULT_LINK_BAUD: u32 = 115_200;
/// UART bits per byte (start, 8 data, stop).
pub const BITS_PER_BYTE: u32 = 10;
/// Samples (ticks) per second.
pub const TICKS_PER_SECOND: u32 = 100;
/// Fraction of the link kept free for commands, answers and bursts, percent.
pub const TELEMETRY_HEADROOM_PERCENT: u32 = 25;

/// The smallest period in ticks at which StateDrops of `frame_len` bytes leave
/// `headroom_percent` of a `baud` link free.
pub const fn telemetry_period_for(baud: u32, headroom_percent: u32, frame_len: u32) -> u16 {
    let budget_bits = baud as u64 * (100 - headroom_percent) as u64 / 100;
    let bits_per_tick = frame_len as u64 * BITS_PER_BYTE as u64 * TICKS_PER_SECOND as u64;
    // period = ceil(bits_per_tick / budget_bits)
    let period = bits_per_tick.div_ceil(budget_bits);
    if period == 0 {
        1
    } else {
        period as u16
    }
}

/// Default ticks between StateDrops: the fastest rate that leaves 25% of a 115200-baud link
/// free with worst-case drops (2 ticks = 50 Hz = 6000 bytes/s of the link's 11520).
pub const DEFAULT_TELEMETRY_PERIOD_TICKS: u16 = telemetry_period_for(
    DEFAULT_LINK_BAUD,
    TELEMETRY_HEADROOM_PERCENT,
    STATE_DROP_MAX_WIRE as u32,
);

/// Why a frame could not be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EncodeError {
    /// The output buffer is too small; [`MAX_WIRE_FRAME`] bytes always suffice.
    BufferTooSmall,
    /// The message serializes to more than [`MAX_PAYLOAD`] bytes (a bound in `messages` is too
    /// large for the frame budget).
    TooLarge,
}

impl core::fmt::Display for EncodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            EncodeError::BufferTooSmall => write!(
                f,
                "output buffer too small; use MAX_WIRE_FRAME ({MAX_WIRE_FRAME}) bytes"
            ),
            EncodeError::TooLarge => {
                write!(f, "message larger than MAX_PAYLOAD ({MAX_PAYLOAD}) bytes")
            }
        }
    }
}

/// Encode a frame onto the wire into `out`; returns the bytes written.
pub fn encode_frame(frame: &Frame, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut payload = [0u8; MAX_PAYLOAD];
    payload[0] = PROTOCOL_VERSION;
    let body_len = postcard::to_slice(frame, &mut payload[1..MAX_PAYLOAD - 4])
        .map_err(|_| EncodeError::TooLarge)?
        .len();
    seal_frame(&mut payload, 1 + body_len, out)
}

/// [`encode_frame`] of `Frame { seq, message: Message::StateDrop(*drop) }`, the telemetry
/// of every period, byte for byte (a test checks it against postcard's for any drop): the
/// fields are written straight into the payload as postcard lays them out (varints for the
/// sequence number, the message id, tick, time and mode; the sensors' 92 little-endian bytes
/// and the other bytes as they are) rather than through serde, byte by byte.
pub fn encode_state_drop(seq: u16, drop: &StateDrop, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut payload = [0u8; MAX_PAYLOAD];
    payload[0] = PROTOCOL_VERSION;
    let mut at = put_varint(&mut payload, 1, u32::from(seq));
    // The message id is its variant's index, as postcard writes an enum's.
    at = put_varint(&mut payload, at, Message::StateDrop(*drop).id());
    at = put_varint(&mut payload, at, drop.tick);
    at = put_varint(&mut payload, at, drop.time_ms);
    for (pair, sensor) in payload[at..].chunks_exact_mut(2).zip(&drop.sensors.0) {
        pair.copy_from_slice(&sensor.to_le_bytes());
    }
    at += 2 * drop.sensors.0.len();
    let [w0, w1, w2] = drop.wheel_commands.map(|w| w as u8);
    let tail = [w0, w1, w2, drop.action, drop.mode as u8, drop.faults];
    payload[at..at + tail.len()].copy_from_slice(&tail);
    seal_frame(&mut payload, at + tail.len(), out)
}

/// postcard's varint of `value` (LEB128: 7 bits a byte, low bits first) at `at` of `buf`;
/// returns where it ends. `buf` has room for the 5 bytes of the largest.
fn put_varint(buf: &mut [u8; MAX_PAYLOAD], mut at: usize, mut value: u32) -> usize {
    while value >= 0x80 {
        buf[at] = value as u8 | 0x80;
        value >>= 7;
        at += 1;
    }
    buf[at] = value as u8;
    at + 1
}

/// The CRC of the first `len` bytes of `payload` (version and postcard bytes) appended, the
/// whole COBS-encoded between two delimiters into `out`; returns the bytes written.
fn seal_frame(
    payload: &mut [u8; MAX_PAYLOAD],
    len: usize,
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let crc = CRC32.checksum(&payload[..len]);
    payload[len..len + 4].copy_from_slice(&crc.to_le_bytes());
    let payload = &payload[..len + 4];
    // The leading delimiter, the encoding, the closing delimiter: a payload of fewer than 254
    // bytes (every one, MAX_PAYLOAD) is a single COBS pass with one code byte more than it.
    let n = payload.len() + 3;
    let Some(out) = out.get_mut(..n) else {
        return Err(EncodeError::BufferTooSmall);
    };
    cobs_short(payload, out);
    Ok(n)
}

/// COBS of a payload shorter than 254 bytes between two delimiters, into `out` (at least three
/// bytes longer than it): each zero becomes the distance to the next zero or to the end, the
/// first of them in the code byte before the payload. No run reaches 254 bytes, so there is no
/// block to split. The same bytes as the cobs crate's streaming encoder (a test checks every
/// length), in fewer instructions: 120 fewer a StateDrop on the M4 (tests/bench/firmware_cpu.py).
fn cobs_short(payload: &[u8], out: &mut [u8]) {
    const _: () = assert!(MAX_PAYLOAD < 254);
    let end = payload.len() + 2;
    let out = &mut out[..end + 1];
    out[0] = 0;
    let mut code_at = 1;
    for (i, &byte) in payload.iter().enumerate() {
        let at = i + 2;
        if byte == 0 {
            out[code_at] = (at - code_at) as u8;
            code_at = at;
        } else {
            out[at] = byte;
        }
    }
    out[code_at] = (end - code_at) as u8;
    out[end] = 0;
}

/// Encode a frame into a fixed array, with its length.
pub fn encode_frame_array(frame: &Frame) -> Result<([u8; MAX_WIRE_FRAME], usize), EncodeError> {
    let mut out = [0u8; MAX_WIRE_FRAME];
    let n = encode_frame(frame, &mut out)?;
    Ok((out, n))
}

/// Why bytes between two delimiters are not a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkError {
    /// Not valid COBS: line noise, or the two ends use different framings.
    Garbage,
    /// Too short to hold version and CRC: the frame was cut off.
    Truncated,
    /// The CRC does not match: bits were corrupted on the way.
    BadCrc {
        /// CRC carried by the frame.
        received: u32,
        /// CRC of the bytes received.
        computed: u32,
    },
    /// The version byte is not [`PROTOCOL_VERSION`]: update the host or the firmware.
    WrongVersion {
        /// The version received.
        received: u8,
    },
    /// A message id this version does not know: the peer is newer; update this side.
    UnknownMessage {
        /// The id received.
        id: u32,
    },
    /// More than [`MAX_ENCODED`] bytes without a delimiter: noise, or a peer with larger
    /// frames than this version allows.
    Oversized,
    /// The CRC matched but the contents do not decode (a field out of its bounds, or bytes
    /// left over): the peer encodes this message differently; check both use one version.
    Malformed,
    /// The contents decode but are not in their one canonical encoding (a varint with more
    /// bytes than its value needs, such as `80 00` for 0): every frame has exactly one
    /// encoding, so this is a peer whose encoder is not postcard's.
    NonCanonical,
}

impl core::fmt::Display for LinkError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            LinkError::Garbage => f.write_str("bytes between delimiters are not COBS: line noise or a different framing"),
            LinkError::Truncated => f.write_str("frame too short: it was cut off"),
            LinkError::BadCrc { received, computed } => {
                write!(f, "frame CRC {received:#010x} does not match its bytes ({computed:#010x}): corrupted on the link")
            }
            LinkError::WrongVersion { received } => write!(
                f,
                "frame is protocol version {received}, this side speaks {PROTOCOL_VERSION}: update host or firmware so they match"
            ),
            LinkError::UnknownMessage { id } => {
                write!(f, "unknown message id {id} (this version knows 0..{MESSAGE_KINDS}): the peer is newer")
            }
            LinkError::Oversized => write!(f, "more than {MAX_ENCODED} bytes without a frame delimiter"),
            LinkError::Malformed => f.write_str("frame passed its CRC but does not decode: the peer encodes this message differently"),
            LinkError::NonCanonical => f.write_str("frame is not in its canonical encoding (a varint longer than its value needs): encode varints in their shortest form, as postcard does"),
        }
    }
}

/// Decode one COBS-encoded payload (the bytes between two delimiters, in place).
pub fn decode_payload(encoded: &mut [u8]) -> Result<Frame, LinkError> {
    if encoded.is_empty() {
        return Err(LinkError::Truncated);
    }
    let n = cobs::decode_in_place(encoded).map_err(|_| LinkError::Garbage)?;
    let payload = &encoded[..n];
    if payload.len() < 5 {
        return Err(LinkError::Truncated);
    }
    let (body, crc_bytes) = payload.split_at(payload.len() - 4);
    let received = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
    let computed = CRC32.checksum(body);
    if received != computed {
        return Err(LinkError::BadCrc { received, computed });
    }
    if body[0] != PROTOCOL_VERSION {
        return Err(LinkError::WrongVersion { received: body[0] });
    }
    let postcard_bytes = &body[1..];
    // Peek at the message id (after the seq varint) to tell an unknown message from a
    // malformed one.
    let (_, rest) = postcard::take_from_bytes::<u16>(postcard_bytes).map_err(postcard_error)?;
    let (id, _) = postcard::take_from_bytes::<u32>(rest).map_err(postcard_error)?;
    if id >= MESSAGE_KINDS {
        return Err(LinkError::UnknownMessage { id });
    }
    let frame = match postcard::take_from_bytes::<Frame>(postcard_bytes) {
        Ok((frame, [])) => frame,
        Ok(_) => return Err(LinkError::Malformed),
        Err(e) => return Err(postcard_error(e)),
    };
    // postcard's decoder accepts over-long varints (`80 00` for 0), so one frame would have
    // several encodings; only the one postcard itself writes is accepted.
    let mut canonical = [0u8; MAX_PAYLOAD];
    match postcard::to_slice(&frame, &mut canonical) {
        Ok(bytes) if bytes == postcard_bytes => Ok(frame),
        _ => Err(LinkError::NonCanonical),
    }
}

fn postcard_error(e: postcard::Error) -> LinkError {
    match e {
        postcard::Error::DeserializeUnexpectedEnd => LinkError::Truncated,
        _ => LinkError::Malformed,
    }
}

/// Decode one wire frame (with or without its delimiters).
pub fn decode_frame(wire: &[u8]) -> Result<Frame, LinkError> {
    let inner = wire.strip_prefix(&[0]).unwrap_or(wire);
    let inner = inner.strip_suffix(&[0]).unwrap_or(inner);
    if inner.len() > MAX_ENCODED {
        return Err(LinkError::Oversized);
    }
    if inner.contains(&0) {
        return Err(LinkError::Garbage);
    }
    let mut buf = [0u8; MAX_ENCODED];
    buf[..inner.len()].copy_from_slice(inner);
    decode_payload(&mut buf[..inner.len()])
}

/// Counts kept by a [`FrameDecoder`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Frames decoded.
    pub frames: u32,
    /// Runs of bad input reported (one per run between good frames).
    pub errors: u32,
    /// Bad delimited chunks, including those inside a run already reported.
    pub bad_chunks: u32,
    /// Bytes that were not part of a good frame (delimiters excluded).
    pub discarded_bytes: u32,
}

/// The streaming host-link decoder: feed it bytes in any chunking. Fixed size, no heap.
#[derive(Clone, Debug)]
pub struct FrameDecoder {
    buf: [u8; MAX_ENCODED],
    len: usize,
    overflowed: bool,
    /// True from a reported error until the next good frame: later bad chunks belong to the
    /// same run of garbage and are counted, not reported again.
    in_bad_run: bool,
    stats: DecoderStats,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// An empty decoder.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_ENCODED],
            len: 0,
            overflowed: false,
            in_bad_run: false,
            stats: DecoderStats {
                frames: 0,
                errors: 0,
                bad_chunks: 0,
                discarded_bytes: 0,
            },
        }
    }

    /// What the decoder has seen.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Take one byte; `Some` when it completed a frame or the first error of a bad run.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, LinkError>> {
        if byte != 0 {
            if self.len < MAX_ENCODED {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflowed = true;
                self.stats.discarded_bytes = self.stats.discarded_bytes.wrapping_add(1);
            }
            return None;
        }
        let len = core::mem::take(&mut self.len);
        let overflowed = core::mem::take(&mut self.overflowed);
        if len == 0 && !overflowed {
            return None;
        }
        let result = if overflowed {
            Err(LinkError::Oversized)
        } else {
            decode_payload(&mut self.buf[..len])
        };
        match result {
            Ok(frame) => {
                self.in_bad_run = false;
                self.stats.frames = self.stats.frames.wrapping_add(1);
                Some(Ok(frame))
            }
            Err(error) => {
                self.stats.bad_chunks = self.stats.bad_chunks.wrapping_add(1);
                self.stats.discarded_bytes = self.stats.discarded_bytes.wrapping_add(len as u32);
                if core::mem::replace(&mut self.in_bad_run, true) {
                    None
                } else {
                    self.stats.errors = self.stats.errors.wrapping_add(1);
                    Some(Err(error))
                }
            }
        }
    }

    /// End of input: bytes still waiting for a delimiter are reported as a truncated frame
    /// (unless they continue a bad run already reported). The decoder is then empty.
    pub fn finish(&mut self) -> Option<LinkError> {
        let pending = core::mem::take(&mut self.len) > 0 || core::mem::take(&mut self.overflowed);
        let was_bad = core::mem::take(&mut self.in_bad_run);
        if pending && !was_bad {
            self.stats.errors = self.stats.errors.wrapping_add(1);
            Some(LinkError::Truncated)
        } else {
            None
        }
    }
}

/// The robot's verdict on a Hello, given its own configuration hash.
pub fn hello_verdict(
    hello: &crate::messages::Hello,
    config_hash: u32,
) -> crate::messages::HelloVerdict {
    use crate::messages::HelloVerdict;
    if hello.protocol_version != PROTOCOL_VERSION {
        HelloVerdict::ProtocolMismatch
    } else if hello.expected_config_hash.is_some_and(|h| h != config_hash) {
        HelloVerdict::ConfigMismatch
    } else {
        HelloVerdict::Accepted
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `seal_frame` for every payload length a frame can have, with zeros nowhere, everywhere
    /// and scattered: a delimiter, the payload and its CRC in COBS, a delimiter, exactly as
    /// long as the encoding needs (one byte less is refused, not written past), decoding back.
    #[test]
    fn sealed_frames_are_delimited_cobs_of_payload_and_crc_and_decode_back() {
        let mut state = 0x2545_f491_u32;
        for len in 0..=MAX_PAYLOAD - 4 {
            for pattern in 0..4 {
                let mut payload = [0u8; MAX_PAYLOAD];
                for b in payload[..len].iter_mut() {
                    state ^= state << 13;
                    state ^= state >> 17;
                    state ^= state << 5;
                    *b = match pattern {
                        0 => (state % 255) as u8 + 1,
                        1 => 0,
                        2 => (state % 4) as u8,
                        _ => state as u8,
                    };
                }
                let mut out = [0u8; MAX_WIRE_FRAME];
                let n = seal_frame(&mut payload, len, &mut out).unwrap();
                let mut reference = [0u8; MAX_WIRE_FRAME];
                let m = cobs::encode(&payload[..len + 4], &mut reference[1..]);
                assert_eq!(n, m + 2, "length {len}, pattern {pattern}");
                assert_eq!(
                    out[..n - 1],
                    reference[..n - 1],
                    "length {len}, pattern {pattern}"
                );
                assert_eq!((out[0], out[n - 1]), (0, 0));
                let mut back = [0u8; MAX_WIRE_FRAME];
                let k = cobs::decode(&out[1..n - 1], &mut back).unwrap();
                assert_eq!(back[..k], payload[..len + 4]);
                // One byte short of the frame is refused, not written past.
                let mut short = [0u8; MAX_WIRE_FRAME];
                assert_eq!(
                    seal_frame(&mut payload, len, &mut short[..n - 1]),
                    Err(EncodeError::BufferTooSmall)
                );
            }
        }
    }
}
