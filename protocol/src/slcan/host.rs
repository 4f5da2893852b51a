//! The host side of SLCAN: parses what a device sends (the adapter driver's end).

use super::codec::{parse_frame, parse_hex, LineBuffer, LineEvent};
use super::{SlcanError, BELL, CR};
use crate::bus::CanFrame;

/// What a device line means to the host.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HostEvent {
    /// A frame received from the bus.
    Frame(CanFrame),
    /// `\r`: the last command succeeded.
    Ack,
    /// `z\r` / `Z\r`: the last frame was transmitted.
    TransmitAck,
    /// `Vhhss\r`: hardware and software version.
    Version {
        /// Hardware version.
        hardware: u8,
        /// Software version.
        software: u8,
    },
    /// `N....\r`: serial number (up to 8 characters).
    SerialNumber {
        /// The characters.
        text: [u8; 8],
        /// How many of them are used.
        len: u8,
    },
    /// `Fxx\r`: status flags.
    StatusFlags(u8),
}

/// The host side of SLCAN: parses what a device sends.
#[derive(Clone, Debug)]
pub struct SlcanHost {
    line: LineBuffer,
}

impl Default for SlcanHost {
    fn default() -> Self {
        Self::new()
    }
}

impl SlcanHost {
    /// An empty parser.
    pub const fn new() -> Self {
        Self {
            line: LineBuffer::new(),
        }
    }

    /// Take one byte from the device; `Some` when it completed a line (`\r`) or was the bell.
    pub fn push(&mut self, byte: u8) -> Option<Result<HostEvent, SlcanError>> {
        match byte {
            BELL => {
                self.line.clear();
                Some(Err(SlcanError::DeviceRefused))
            }
            CR => {
                let event = match self.line.finish() {
                    LineEvent::Overflowed => Err(SlcanError::LineTooLong),
                    LineEvent::Line(line) => parse_device_line(line),
                };
                self.line.clear();
                Some(event)
            }
            _ => {
                self.line.extend(core::slice::from_ref(&byte));
                None
            }
        }
    }
}

fn parse_device_line(line: &[u8]) -> Result<HostEvent, SlcanError> {
    let Some(&first) = line.first() else {
        return Ok(HostEvent::Ack);
    };
    let rest = &line[1..];
    match first {
        b'z' | b'Z' if rest.is_empty() => Ok(HostEvent::TransmitAck),
        b't' | b'T' | b'r' | b'R' => parse_frame(line).map(HostEvent::Frame),
        b'V' if rest.len() == 4 => {
            let digit = |d: u8| {
                if d.is_ascii_digit() {
                    Ok(d - b'0')
                } else {
                    Err(SlcanError::BadHex)
                }
            };
            Ok(HostEvent::Version {
                hardware: digit(rest[0])? * 10 + digit(rest[1])?,
                software: digit(rest[2])? * 10 + digit(rest[3])?,
            })
        }
        b'N' if rest.len() <= 8 => {
            let mut text = [0u8; 8];
            text[..rest.len()].copy_from_slice(rest);
            Ok(HostEvent::SerialNumber {
                text,
                len: rest.len() as u8,
            })
        }
        b'F' if rest.len() == 2 => Ok(HostEvent::StatusFlags(parse_hex(rest)? as u8)),
        command => Err(SlcanError::UnknownCommand { command }),
    }
}
