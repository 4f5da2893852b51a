//! The host link as the robot serves it: COBS + postcard + CRC-32 frames over an embedded-io
//! byte stream (the QEMU board's UART0, the native build's TCP port). It answers Hello,
//! commands (Ack or Nack with a reason), parameter, status, log and weights reads, obeys signed
//! ControlDrops, and streams StateDrops at the telemetry rate.
//!
//! The host-link watchdog is refreshed only by messages that passed the verifier with a valid
//! tag (a signed ControlDrop, or any signed Command: a signed GetStatus is the keep-alive).
//! Unsigned Heartbeats and queries are answered but do not count as the host being there:
//! anyone on the radio can send those, and must not keep a robot whose host is gone moving.
//!
//! Safety: a command refused for its signature (unsigned, bad tag, replayed) or for invalid
//! arguments of a state-changing command stops the wheels until the next valid signed command.
//! Frames that do not decode are counted and reported with `Error(LinkDecode)`: they carry no
//! sequence number a Nack could name.
//!
//! The port is split along its seams: this file holds the session (framing, Hello, the
//! dispatch of each frame), `commands` what each command does, `telemetry` the StateDrops, and
//! `conversion` the one translation between the wire's types and the application's.

mod commands;
mod conversion;
mod telemetry;

use critter_protocol::auth::{Key, Nonce, Verifier, NONCE_LEN};
use critter_protocol::link::{
    encode_frame, hello_verdict, EncodeError, FrameDecoder, LinkError, MAX_WIRE_FRAME,
    PROTOCOL_VERSION,
};
use critter_protocol::messages::{
    ErrorCode, ErrorReport, Frame, HelloAck, HelloVerdict, Message, Version,
};
use embedded_io::{Read, ReadReady, Write};

use crate::bank::LearnerBank;
use crate::robot::Robot;

/// The firmware's version, reported in HelloAck.
pub const FIRMWARE_VERSION: Version = Version {
    major: 0,
    minor: 1,
    patch: 0,
};

/// Counters of the host link.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HostCounters {
    pub frames_in: u32,
    pub frames_out: u32,
    /// Runs of undecodable input (each reported once).
    pub link_errors: u32,
    pub nacks: u32,
    /// State-changing commands refused for their signature or their arguments.
    pub invalid_commands: u32,
    /// Messages a robot does not serve (a StateDrop sent to it, say).
    pub unexpected: u32,
    pub state_drops: u32,
}

/// The robot's end of the host link.
pub struct HostPort {
    decoder: FrameDecoder,
    verifier: Verifier,
    tx_seq: u16,
    pub counters: HostCounters,
    reported_saturations: u64,
    reported_refusals: u32,
    /// A StateDrop every this many ticks (0: none); see [`Parameter::TelemetryRate`].
    telemetry_period_ticks: u16,
    ticks_since_drop: u32,
    last_drop_ms: u64,
}

impl HostPort {
    /// A host port that verifies signed control with `key`, in sessions whose robot nonces
    /// derive from `boot_nonce`: the board's entropy, different on every boot (see
    /// `critter_protocol::auth`).
    pub fn new(key: Key, boot_nonce: Nonce) -> Self {
        Self {
            decoder: FrameDecoder::new(),
            verifier: Verifier::new(key, boot_nonce),
            tx_seq: 0,
            counters: HostCounters::default(),
            reported_saturations: 0,
            reported_refusals: 0,
            telemetry_period_ticks: critter_protocol::link::DEFAULT_TELEMETRY_PERIOD_TICKS,
            ticks_since_drop: 0,
            last_drop_ms: 0,
        }
    }

    /// Ends the session (a new peer connected): it must send Hello.
    pub fn reset_session(&mut self) {
        self.verifier.end_session();
        self.decoder = FrameDecoder::new();
    }

    /// Takes the bytes that are ready (at most `budget`) and answers every complete frame.
    pub fn poll<IO: Read + ReadReady + Write, B: LearnerBank>(
        &mut self,
        io: &mut IO,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        budget: usize,
    ) -> Result<usize, IO::Error> {
        let mut taken = 0;
        let mut buf = [0u8; 64];
        while taken < budget && io.read_ready()? {
            let n = io.read(&mut buf)?;
            if n == 0 {
                break;
            }
            taken += n;
            for &byte in &buf[..n] {
                match self.decoder.push(byte) {
                    None => {}
                    Some(Ok(frame)) => {
                        self.counters.frames_in = self.counters.frames_in.wrapping_add(1);
                        if let Some(reply) = self.handle(frame, robot, now_ms) {
                            self.send(io, reply)?;
                        }
                    }
                    Some(Err(error)) => {
                        self.counters.link_errors = self.counters.link_errors.wrapping_add(1);
                        let _: LinkError = error;
                        let report = ErrorReport {
                            code: ErrorCode::LinkDecode,
                            detail: self.counters.link_errors,
                        };
                        self.send(io, Message::Error(report))?;
                    }
                }
            }
        }
        Ok(taken)
    }

    /// Sends one message in a frame with the next sequence number.
    pub fn send<IO: Write>(&mut self, io: &mut IO, message: Message) -> Result<(), IO::Error> {
        self.send_encoded(io, |seq, wire| encode_frame(&Frame { seq, message }, wire))
    }

    /// Sends the frame `encode` writes with the next sequence number.
    fn send_encoded<IO: Write>(
        &mut self,
        io: &mut IO,
        encode: impl FnOnce(u16, &mut [u8]) -> Result<usize, EncodeError>,
    ) -> Result<(), IO::Error> {
        let seq = self.tx_seq;
        self.tx_seq = self.tx_seq.wrapping_add(1);
        let mut wire = [0u8; MAX_WIRE_FRAME];
        // Every message type is bounded to fit MAX_WIRE_FRAME (a protocol test checks it), so
        // an encode error is a bug in a bound; the frame is dropped rather than sent broken.
        if let Ok(n) = encode(seq, &mut wire) {
            self.counters.frames_out = self.counters.frames_out.wrapping_add(1);
            io.write_all(&wire[..n])?;
            io.flush()?;
        }
        Ok(())
    }

    fn handle<B: LearnerBank>(
        &mut self,
        frame: Frame,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
    ) -> Option<Message> {
        let seq = frame.seq;
        match frame.message {
            Message::Hello(hello) => {
                let config_hash = robot.bank.config_hash();
                let verdict = hello_verdict(&hello, config_hash);
                // Every accepted Hello starts a fresh session; a refused one ends the old.
                let robot_nonce = if verdict == HelloVerdict::Accepted {
                    self.verifier.open_session(&hello.host_nonce)
                } else {
                    self.verifier.end_session();
                    [0; NONCE_LEN]
                };
                Some(Message::HelloAck(HelloAck {
                    protocol_version: PROTOCOL_VERSION,
                    firmware_version: FIRMWARE_VERSION,
                    config_hash,
                    verdict,
                    robot_nonce,
                }))
            }
            Message::Heartbeat(_) => None,
            Message::Command(signed) => Some(self.command(seq, signed, robot, now_ms)),
            Message::ControlDrop(signed) => self.control(seq, signed, robot, now_ms),
            other => {
                self.counters.unexpected = self.counters.unexpected.wrapping_add(1);
                Some(Message::Error(ErrorReport {
                    code: ErrorCode::Unexpected,
                    detail: other.id(),
                }))
            }
        }
    }
}
