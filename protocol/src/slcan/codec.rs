//! The SLCAN line format: host commands and CAN frames to and from text, and the bounded line
//! buffer both ends read into.

use super::{Bitrate, SlcanError, CR, SLCAN_MAX_LINE};
use crate::bus::CanFrame;

/// A parsed host → device command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlcanCommand {
    /// `O`: open the channel.
    Open,
    /// `L`: open listen-only.
    OpenListenOnly,
    /// `C`: close the channel.
    Close,
    /// `Sn`: select a standard bitrate.
    SetBitrate(Bitrate),
    /// `sXXYY`: SJA1000 bit-timing registers BTR0, BTR1.
    SetBitTiming {
        /// BTR0.
        btr0: u8,
        /// BTR1.
        btr1: u8,
    },
    /// An empty line (python-can sends one after `Sn` in place of a data bitrate).
    Empty,
    /// `t`, `T`, `r`, `R`: transmit a frame.
    Transmit(CanFrame),
    /// `V`: version query.
    Version,
    /// `N`: serial number query.
    SerialNumber,
    /// `F`: status flags query.
    StatusFlags,
}

/// A bounded line buffer that drops over-long lines.
#[derive(Clone, Debug)]
pub(super) struct LineBuffer {
    bytes: [u8; SLCAN_MAX_LINE],
    pub(super) len: usize,
    pub(super) overflowed: bool,
}

pub(super) enum LineEvent<'a> {
    Line(&'a [u8]),
    Overflowed,
}

impl LineBuffer {
    pub(super) const fn new() -> Self {
        Self {
            bytes: [0; SLCAN_MAX_LINE],
            len: 0,
            overflowed: false,
        }
    }

    pub(super) fn clear(&mut self) {
        self.len = 0;
        self.overflowed = false;
    }

    /// Append bytes that hold no terminator. A line feed before the line's first byte is
    /// dropped (terminals that send `\r\n`); bytes past [`SLCAN_MAX_LINE`] mark the line
    /// over-long.
    pub(super) fn extend(&mut self, bytes: &[u8]) {
        let mut bytes = bytes;
        if self.len == 0 {
            let start = bytes
                .iter()
                .position(|&byte| byte != b'\n')
                .unwrap_or(bytes.len());
            bytes = &bytes[start..];
        }
        let room = SLCAN_MAX_LINE - self.len;
        if bytes.len() > room {
            self.overflowed = true;
        }
        let n = bytes.len().min(room);
        for (slot, &byte) in self.bytes[self.len..self.len + n].iter_mut().zip(bytes) {
            *slot = byte;
        }
        self.len += n;
    }

    /// End the line; the caller must `clear()` after using it.
    pub(super) fn finish(&self) -> LineEvent<'_> {
        if self.overflowed {
            LineEvent::Overflowed
        } else {
            LineEvent::Line(&self.bytes[..self.len])
        }
    }
}

/// The value of every byte as a hex digit; `NOT_HEX` for the bytes that are none.
const HEX_VALUE: [u8; 256] = {
    let mut table = [NOT_HEX; 256];
    let mut d = 0;
    while d < 10 {
        table[b'0' as usize + d] = d as u8;
        d += 1;
    }
    let mut d = 0;
    while d < 6 {
        table[b'a' as usize + d] = 10 + d as u8;
        table[b'A' as usize + d] = 10 + d as u8;
        d += 1;
    }
    table
};
const NOT_HEX: u8 = 0xFF;

fn hex_value(digit: u8) -> Result<u8, SlcanError> {
    match HEX_VALUE[usize::from(digit)] {
        NOT_HEX => Err(SlcanError::BadHex),
        value => Ok(value),
    }
}

pub(super) fn parse_hex(digits: &[u8]) -> Result<u32, SlcanError> {
    digits
        .iter()
        .try_fold(0u32, |acc, &d| Ok((acc << 4) | u32::from(hex_value(d)?)))
}

/// Parse a `t`/`T`/`r`/`R` line (without `\r`) into a frame.
pub(super) fn parse_frame(line: &[u8]) -> Result<CanFrame, SlcanError> {
    let (extended, remote) = match line.first() {
        Some(b't') => (false, false),
        Some(b'T') => (true, false),
        Some(b'r') => (false, true),
        Some(b'R') => (true, true),
        Some(&command) => return Err(SlcanError::UnknownCommand { command }),
        None => return Err(SlcanError::WrongDataLength),
    };
    let id_digits = if extended { 8 } else { 3 };
    if line.len() < 2 + id_digits {
        return Err(SlcanError::WrongDataLength);
    }
    let id = parse_hex(&line[1..1 + id_digits])?;
    let dlc = match line[1 + id_digits] {
        d @ b'0'..=b'8' => d - b'0',
        _ => return Err(SlcanError::BadLength),
    };
    let data_digits = &line[2 + id_digits..];
    let frame = if remote {
        if !data_digits.is_empty() {
            return Err(SlcanError::WrongDataLength);
        }
        CanFrame::remote(id, extended, dlc)
    } else {
        if data_digits.len() != 2 * usize::from(dlc) {
            return Err(SlcanError::WrongDataLength);
        }
        let mut data = [0u8; 8];
        for (i, pair) in data_digits.chunks_exact(2).enumerate() {
            data[i] = (hex_value(pair[0])? << 4) | hex_value(pair[1])?;
        }
        CanFrame::data_frame(id, extended, data, dlc)
    };
    frame.ok_or(SlcanError::IdOutOfRange)
}

/// A whole data-frame line at the start of `bytes` (`t` or `T`, the id's and the data's hex
/// digits, then `\r`), as the robot bus sends it: the bytes it takes with its `\r`, and the
/// frame. Its header gives where the `\r` must be, so the line is not searched for it: none
/// of the bytes before it can be a `\r` in a valid line, so the line ends where
/// [`parse_command`] would end it and gives the same frame. `None` for anything else (other
/// commands, remote frames, a bad digit or length, a line without its `\r` yet, an id out of
/// range): those take the general path, which names the error.
// Out of line: inlined into the ports' loops it runs short of registers (about 300
// instructions a lockstep tick more on the QEMU board).
#[inline(never)]
pub(super) fn parse_data_frame_line(bytes: &[u8]) -> Option<(usize, CanFrame)> {
    let shape = DataLine::of(bytes)?;
    if *bytes.get(shape.len)? != CR {
        return None;
    }
    Some((shape.len + 1, shape.decode(bytes)?))
}

/// What a `t`/`T` line's first byte and length digit say: its id's width, its data length and
/// the length the line must have (without its `\r`).
struct DataLine {
    extended: bool,
    dlc: u8,
    len: usize,
}

impl DataLine {
    fn of(line: &[u8]) -> Option<Self> {
        let (extended, id_digits) = match line.first()? {
            b't' => (false, 3),
            b'T' => (true, 8),
            _ => return None,
        };
        let dlc = line.get(1 + id_digits)?.wrapping_sub(b'0');
        (dlc <= 8).then_some(Self {
            extended,
            dlc,
            len: 2 + id_digits + 2 * usize::from(dlc),
        })
    }

    /// The frame of the line at the start of `bytes` (at least `self.len` bytes long), decoded
    /// in one pass with one test for all its digits; `None` if a digit is not hex or the id is
    /// out of range.
    #[inline(always)]
    fn decode(&self, bytes: &[u8]) -> Option<CanFrame> {
        let line = bytes.get(..self.len)?;
        // A digit's value is at most 0xF, NOT_HEX_WIDE is bit 8: or-ing every digit's value
        // (and every pair's, its high digit shifted by 4) into `seen` leaves a bit above the
        // low byte set if any digit is not hex. The id's digits are read at fixed places, a
        // standard id's three without a loop.
        let (id, mut seen, data_digits) = if self.extended {
            let (digits, data_digits) = line.get(1..)?.split_at_checked(9)?;
            let mut id = 0u32;
            let mut seen = 0u32;
            for &digit in &digits[..8] {
                let value = hex_wide(digit);
                seen |= value;
                id = (id << 4) | value;
            }
            (id, seen, data_digits)
        } else {
            let [_, a, b, c, _, data_digits @ ..] = line else {
                return None;
            };
            let (a, b, c) = (hex_wide(*a), hex_wide(*b), hex_wide(*c));
            ((a << 8) | (b << 4) | c, a | b | c, data_digits)
        };
        let mut data = [0u8; 8];
        seen |= decode_data(data_digits, &mut data);
        if seen & !0xFF != 0 {
            return None;
        }
        // The bytes past the length are still clear.
        CanFrame::data_frame_cleared(id, self.extended, data, self.dlc)
    }
}

/// The bytes of a line's data digits (pairs, at most 8) into `data`; returns every pair's
/// value or-ed together (above the low byte if a digit is not hex). Out of line, so that its
/// loop has the registers to itself.
#[inline(never)]
fn decode_data(digits: &[u8], data: &mut [u8; 8]) -> u32 {
    let mut seen = 0;
    for (byte, pair) in data.iter_mut().zip(digits.chunks_exact(2)) {
        let value = (hex_wide(pair[0]) << 4) | hex_wide(pair[1]);
        seen |= value;
        *byte = value as u8;
    }
    seen
}

/// A digit's value from [`HEX_VALUE_WIDE`].
#[inline(always)]
fn hex_wide(digit: u8) -> u32 {
    u32::from(HEX_VALUE_WIDE[usize::from(digit)])
}

/// A valid `t`/`T` line (without its `\r`) decoded in one pass, with one test for all its
/// digits; `None` if it is not one ([`parse_frame`] then says why).
pub(super) fn decode_data_frame(line: &[u8]) -> Option<CanFrame> {
    let shape = DataLine::of(line)?;
    if shape.len != line.len() {
        return None;
    }
    shape.decode(line)
}

/// [`HEX_VALUE`] with `NOT_HEX_WIDE` (bit 8, clear of any digit's and any pair's value) for
/// the bytes that are not hex digits.
const HEX_VALUE_WIDE: [u16; 256] = {
    let mut table = [NOT_HEX_WIDE; 256];
    let mut b = 0;
    while b < 256 {
        if HEX_VALUE[b] != NOT_HEX {
            table[b] = HEX_VALUE[b] as u16;
        }
        b += 1;
    }
    table
};
const NOT_HEX_WIDE: u16 = 1 << 8;

/// Parse one host → device line (without its `\r`).
pub fn parse_command(line: &[u8]) -> Result<SlcanCommand, SlcanError> {
    let Some(&first) = line.first() else {
        return Ok(SlcanCommand::Empty);
    };
    let rest = &line[1..];
    let bare = |command: SlcanCommand| {
        if rest.is_empty() {
            Ok(command)
        } else {
            Err(SlcanError::WrongDataLength)
        }
    };
    match first {
        b'O' => bare(SlcanCommand::Open),
        b'L' => bare(SlcanCommand::OpenListenOnly),
        b'C' => bare(SlcanCommand::Close),
        b'V' => bare(SlcanCommand::Version),
        b'N' => bare(SlcanCommand::SerialNumber),
        b'F' => bare(SlcanCommand::StatusFlags),
        b'S' => match rest {
            [d @ b'0'..=b'9'] => Bitrate::from_code(d - b'0')
                .map(SlcanCommand::SetBitrate)
                .ok_or(SlcanError::BadBitrate),
            _ => Err(SlcanError::BadBitrate),
        },
        b's' => {
            if rest.len() != 4 {
                return Err(SlcanError::WrongDataLength);
            }
            let btr = parse_hex(rest)?;
            Ok(SlcanCommand::SetBitTiming {
                btr0: (btr >> 8) as u8,
                btr1: btr as u8,
            })
        }
        b't' | b'T' => decode_data_frame(line)
            .map_or_else(|| parse_frame(line), Ok)
            .map(SlcanCommand::Transmit),
        b'r' | b'R' => parse_frame(line).map(SlcanCommand::Transmit),
        b'd' | b'D' | b'b' | b'B' | b'Y' => Err(SlcanError::FdUnsupported),
        command => Err(SlcanError::UnknownCommand { command }),
    }
}

/// Write a frame as an SLCAN line (`t`/`T`/`r`/`R`, uppercase hex, ending in `\r`) into `out`;
/// returns the number of bytes written. The same text goes either way.
pub fn encode_frame(frame: &CanFrame, out: &mut [u8]) -> Result<usize, SlcanError> {
    const HEX: &[u8; 16] = b"0123456789ABCDEF";
    let id_digits = if frame.is_extended_id() { 8 } else { 3 };
    let data = frame.payload();
    let len = 1 + id_digits + 1 + 2 * data.len() + 1;
    let out = out.get_mut(..len).ok_or(SlcanError::BufferTooSmall)?;
    out[0] = match (frame.is_extended_id(), frame.is_remote()) {
        (false, false) => b't',
        (true, false) => b'T',
        (false, true) => b'r',
        (true, true) => b'R',
    };
    let id = frame.raw_id();
    if frame.is_extended_id() {
        for (i, digit) in out[1..9].iter_mut().enumerate() {
            *digit = HEX[((id >> (4 * (7 - i))) & 0xF) as usize];
        }
    } else {
        // The robot bus's ids: three digits at fixed places.
        out[1] = HEX[((id >> 8) & 0xF) as usize];
        out[2] = HEX[((id >> 4) & 0xF) as usize];
        out[3] = HEX[(id & 0xF) as usize];
    }
    out[1 + id_digits] = b'0' + frame.length_code();
    for (pair, &byte) in out[2 + id_digits..len - 1].chunks_exact_mut(2).zip(data) {
        pair.copy_from_slice(&HEX_DIGITS_OF[usize::from(byte)]);
    }
    out[len - 1] = CR;
    Ok(len)
}

/// Each byte's two uppercase hex digits, as [`encode_frame`] writes them.
const HEX_DIGITS_OF: [[u8; 2]; 256] = {
    const HEX: &[u8; 16] = b"0123456789ABCDEF";
    let mut table = [[0u8; 2]; 256];
    let mut b = 0;
    while b < 256 {
        table[b] = [HEX[b >> 4], HEX[b & 0xF]];
        b += 1;
    }
    table
};

/// Write a host → device command line (not a frame: use [`encode_frame`]) into `out`.
pub fn encode_command(command: &SlcanCommand, out: &mut [u8]) -> Result<usize, SlcanError> {
    let mut text = [0u8; 6];
    let n = match *command {
        SlcanCommand::Open => copy(&mut text, b"O"),
        SlcanCommand::OpenListenOnly => copy(&mut text, b"L"),
        SlcanCommand::Close => copy(&mut text, b"C"),
        SlcanCommand::Version => copy(&mut text, b"V"),
        SlcanCommand::SerialNumber => copy(&mut text, b"N"),
        SlcanCommand::StatusFlags => copy(&mut text, b"F"),
        SlcanCommand::Empty => 0,
        SlcanCommand::SetBitrate(rate) => copy(&mut text, &[b'S', b'0' + rate.code()]),
        SlcanCommand::SetBitTiming { btr0, btr1 } => {
            const HEX: &[u8; 16] = b"0123456789ABCDEF";
            copy(
                &mut text,
                &[
                    b's',
                    HEX[usize::from(btr0 >> 4)],
                    HEX[usize::from(btr0 & 0xF)],
                    HEX[usize::from(btr1 >> 4)],
                    HEX[usize::from(btr1 & 0xF)],
                ],
            )
        }
        SlcanCommand::Transmit(ref frame) => return encode_frame(frame, out),
    };
    let out = out.get_mut(..n + 1).ok_or(SlcanError::BufferTooSmall)?;
    out[..n].copy_from_slice(&text[..n]);
    out[n] = CR;
    Ok(n + 1)
}

fn copy(dst: &mut [u8; 6], src: &[u8]) -> usize {
    dst[..src.len()].copy_from_slice(src);
    src.len()
}
