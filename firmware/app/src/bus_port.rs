//! The robot bus as the application sees it: CAN frames of any embedded-can `Frame` type, from a
//! CAN controller (`embedded_can::nb::Can`) or from SLCAN text over an embedded-io byte stream
//! (the QEMU board's UART1 and the native build's TCP port), or over a stream whose received
//! bytes are parsed where they lie ([`ReadInPlace`]: the QEMU board's TCP socket).

use critter_protocol::bus::{BusFrame, CanFrame, WheelCommand, MOTOR_COUNT};
use critter_protocol::slcan::device::REPLY_MAX_LEN;
use critter_protocol::slcan::{
    encode_frame, frame_reply, DeviceEvent, Reply, SlcanDevice, SLCAN_MAX_FRAME_TEXT,
};
use embedded_can::{Frame, Id};
use embedded_io::{ErrorType, Read, ReadReady, Write};

use crate::bank::LearnerBank;
use crate::firmware::POLL_BUDGET_BYTES;
use crate::robot::{Robot, TickOutput};

/// The three WheelCommand frames answering a TickMarker (TickEcho = its sample counter).
pub fn wheel_command_frames<F: Frame>(out: &TickOutput) -> [Option<F>; MOTOR_COUNT] {
    core::array::from_fn(|m| {
        let cmd = WheelCommand::new(m as u8, out.wheels[m], out.flags, out.tick).ok()?;
        let can = BusFrame::WheelCommand(cmd).to_can();
        F::new(
            embedded_can::StandardId::new(can.raw_id() as u16)?,
            can.payload(),
        )
    })
}

/// Decodes one received CAN frame and hands it to the robot; a TickMarker yields the answer.
pub fn handle_frame<F: Frame, B: LearnerBank>(
    robot: &mut Robot<'_, B>,
    frame: &F,
    now_ms: u64,
) -> Option<TickOutput> {
    let decoded = match frame.id() {
        Id::Standard(id) if !frame.is_remote_frame() => BusFrame::decode(id.as_raw(), frame.data()),
        _ => {
            robot.on_bad_bus_frame();
            return None;
        }
    };
    match decoded {
        Ok(bus_frame) => robot.on_bus_frame(&bus_frame, now_ms),
        Err(_) => {
            robot.on_bad_bus_frame();
            None
        }
    }
}

/// Counters of the SLCAN link.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SlcanCounters {
    pub frames_in: u32,
    pub frames_out: u32,
    pub ticks_answered: u32,
}

/// Bytes of SLCAN output gathered before one write: the replies to the lines of one read,
/// with the WheelCommands answering a TickMarker among them, go out in one write. A lockstep
/// tick's output (20 replies and 3 WheelCommands, about 110 bytes) fits with
/// [`LINE_OUTPUT_MAX`] to spare, so that an in-place parse writes once per tick.
const TX_BYTES: usize = 256;

/// The most output one line can add: its reply and, for a TickMarker, the WheelCommands.
const LINE_OUTPUT_MAX: usize = REPLY_MAX_LEN + MOTOR_COUNT * SLCAN_MAX_FRAME_TEXT;
const _: () = assert!(LINE_OUTPUT_MAX <= TX_BYTES);

/// A byte stream that lends its received bytes where they lie (a TCP socket's receive
/// buffer), so that the SLCAN port parses them without copying them out first.
pub trait ReadInPlace: ErrorType {
    /// Calls `take` with received bytes that lie contiguous in the stream's buffer (not
    /// called while none are), and whether more bytes may come right after them in place:
    /// false when these are not all the bytes received (the rest lie elsewhere) or the peer
    /// has ended its stream. `take` returns how many it used, at most the bytes it was given;
    /// those are consumed, the rest stay for the next call. Returns the bytes consumed.
    fn read_in_place(
        &mut self,
        take: impl FnOnce(&[u8], bool) -> usize,
    ) -> Result<usize, Self::Error>;
}

/// The stream of a robot bus spoken as SLCAN text, as [`SlcanPort`] reads it: any embedded-io
/// stream, read into the port's own buffer, or a [`ReadInPlace`] stream wrapped in [`InPlace`],
/// parsed where its bytes lie.
pub trait SlcanStream: ErrorType + ReadReady + Write {
    /// One [`SlcanPort::poll`] of this stream (of at most [`POLL_BUDGET_BYTES`] of `budget`),
    /// or [`SlcanPort::poll_in_place`].
    fn poll_port<B: LearnerBank>(
        &mut self,
        port: &mut SlcanPort,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        budget: usize,
    ) -> Result<BusPoll, Self::Error>;
}

impl<T: Read + ReadReady + Write> SlcanStream for T {
    fn poll_port<B: LearnerBank>(
        &mut self,
        port: &mut SlcanPort,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        budget: usize,
    ) -> Result<BusPoll, Self::Error> {
        port.poll(self, robot, now_ms, budget.min(POLL_BUDGET_BYTES))
    }
}

/// A [`ReadInPlace`] stream, read by the SLCAN port where its bytes lie.
pub struct InPlace<'s, T>(pub &'s mut T);

impl<T: ErrorType> ErrorType for InPlace<'_, T> {
    type Error = T::Error;
}

impl<T: ReadReady> ReadReady for InPlace<'_, T> {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        self.0.read_ready()
    }
}

impl<T: Write> Write for InPlace<'_, T> {
    fn write(&mut self, data: &[u8]) -> Result<usize, Self::Error> {
        self.0.write(data)
    }

    fn flush(&mut self) -> Result<(), Self::Error> {
        self.0.flush()
    }
}

impl<T: ReadInPlace + ReadReady + Write> SlcanStream for InPlace<'_, T> {
    fn poll_port<B: LearnerBank>(
        &mut self,
        port: &mut SlcanPort,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        budget: usize,
    ) -> Result<BusPoll, Self::Error> {
        port.poll_in_place(self.0, robot, now_ms, budget)
    }
}

/// Room before a read's bytes for the start of a line the previous read cut: more than the
/// longest data-frame line, a multiple of the word size.
const CARRY_ROOM: usize = 32;
const _: () = assert!(CARRY_ROOM >= SLCAN_MAX_FRAME_TEXT && CARRY_ROOM.is_multiple_of(8));

/// The device side of SLCAN over a byte stream.
pub struct SlcanPort {
    device: SlcanDevice,
    pub counters: SlcanCounters,
    /// One read's bytes, parsed where they lie. Reads land at [`CARRY_ROOM`] (always at the
    /// same alignment, which keeps the copy into it fast); a short line cut by the end of a
    /// read is moved to just before that (`carry` bytes), so that the robot bus's lines are
    /// always parsed whole. A longer cut line goes to the device's line buffer.
    rx: [u8; CARRY_ROOM + POLL_BUDGET_BYTES],
    carry: usize,
    tx: [u8; TX_BYTES],
    tx_len: usize,
}

impl Default for SlcanPort {
    fn default() -> Self {
        Self::new()
    }
}

/// What one poll of the bus did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusPoll {
    /// Bytes taken from the stream.
    pub bytes: usize,
    /// The last TickMarker answered in this poll.
    pub tick: Option<TickOutput>,
    /// TickMarkers answered in this poll.
    pub ticks: u32,
}

impl SlcanPort {
    pub const fn new() -> Self {
        Self {
            device: SlcanDevice::new(),
            counters: SlcanCounters {
                frames_in: 0,
                frames_out: 0,
                ticks_answered: 0,
            },
            rx: [0; CARRY_ROOM + POLL_BUDGET_BYTES],
            carry: 0,
            tx: [0; TX_BYTES],
            tx_len: 0,
        }
    }

    pub fn is_open(&self) -> bool {
        self.device.is_open()
    }

    /// Takes whatever bytes are ready (at most `budget`), answers every SLCAN command and
    /// every TickMarker. Never blocks on input. The replies to one read's lines are written
    /// together at its end; a TickMarker's WheelCommands (after the replies before them) go
    /// out at once, flushed.
    pub fn poll<IO: Read + ReadReady + Write, B: LearnerBank>(
        &mut self,
        io: &mut IO,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        budget: usize,
    ) -> Result<BusPoll, IO::Error> {
        let mut result = BusPoll::default();
        while result.bytes < budget && io.read_ready()? {
            let want = (budget - result.bytes).min(self.rx.len() - CARRY_ROOM);
            let n = io.read(&mut self.rx[CARRY_ROOM..CARRY_ROOM + want])?;
            if n == 0 {
                break;
            }
            result.bytes += n;
            let end = CARRY_ROOM + n;
            let start = CARRY_ROOM - core::mem::take(&mut self.carry);
            let mut at = start;
            while at < end {
                // The bus's own lines (whole data frames on an open channel) skip the general
                // line machinery.
                if let Some((taken, frame)) = self.device.take_data_frame(&self.rx[at..end]) {
                    at += taken;
                    self.queue_bytes(io, frame_reply(frame.is_extended_id()))?;
                    self.on_frame(io, robot, &frame, now_ms, &mut result)?;
                    continue;
                }
                let rest = &self.rx[at..end];
                if at > start && rest.len() < SLCAN_MAX_FRAME_TEXT && !rest.contains(&b'\r') {
                    // A line cut by the end of a read that held lines before it: parsed whole
                    // after the next read. (A read that ends no line, as a UART's one byte,
                    // goes to the device's line buffer: carrying it would copy the line again
                    // for every byte.)
                    self.carry = end - at;
                    self.rx.copy_within(at..end, CARRY_ROOM - self.carry);
                    break;
                }
                let (taken, step) = self.device.push_bytes(rest);
                at += taken;
                let Some(step) = step else {
                    continue;
                };
                self.queue_reply(io, &step.reply)?;
                if step.error.is_some() {
                    robot.on_refused_bus_line();
                }
                if let DeviceEvent::Frame(frame) = step.event {
                    self.on_frame(io, robot, &frame, now_ms, &mut result)?;
                }
            }
            self.write_queued(io)?;
        }
        Ok(result)
    }

    /// A frame the device accepted: to the robot, and a TickMarker's answer out at once.
    fn on_frame<IO: Write, B: LearnerBank>(
        &mut self,
        io: &mut IO,
        robot: &mut Robot<'_, B>,
        frame: &CanFrame,
        now_ms: u64,
        result: &mut BusPoll,
    ) -> Result<(), IO::Error> {
        if self.tx_len + MOTOR_COUNT * SLCAN_MAX_FRAME_TEXT > TX_BYTES {
            self.write_queued(io)?;
        }
        if self.answer_frame(robot, frame, now_ms, result) {
            self.write_queued(io)?;
            io.flush()?;
        }
        Ok(())
    }

    /// A frame the device accepted, to the robot; a TickMarker's WheelCommands are queued
    /// (with room for them in the output). Returns whether it was a TickMarker answered.
    /// Kept out of line: tests/bench/qemu_profile.py counts the robot bus's frames by its
    /// entry.
    #[inline(never)]
    fn answer_frame<B: LearnerBank>(
        &mut self,
        robot: &mut Robot<'_, B>,
        frame: &CanFrame,
        now_ms: u64,
        result: &mut BusPoll,
    ) -> bool {
        self.counters.frames_in = self.counters.frames_in.wrapping_add(1);
        let Some(out) = handle_can_frame(robot, frame, now_ms) else {
            return false;
        };
        self.queue_wheel_commands(&out);
        result.ticks += 1;
        result.tick = Some(out);
        true
    }

    /// The robot bus's bytes parsed where the stream holds them ([`ReadInPlace`]), with the
    /// same answers as [`SlcanPort::poll`] gives for the same bytes. It takes at most `budget`
    /// bytes and returns once it answered a TickMarker, so that each tick's StateDrop is
    /// decided at that tick however many ticks the stream holds. A line cut by the end of the
    /// bytes at hand stays in the stream until the rest of it comes (or goes to the device's
    /// line buffer when the rest cannot come in place), and the output of the lines taken is
    /// written after each look at the stream, the WheelCommands of a TickMarker flushed.
    pub fn poll_in_place<IO: ReadInPlace + ReadReady + Write, B: LearnerBank>(
        &mut self,
        io: &mut IO,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        budget: usize,
    ) -> Result<BusPoll, IO::Error> {
        let mut result = BusPoll::default();
        while result.bytes < budget && io.read_ready()? {
            let room = budget - result.bytes;
            let taken = io.read_in_place(|bytes, more_follow| {
                // A line cut by the budget goes to the line buffer, as in `poll`.
                let more_follow = more_follow && bytes.len() <= room;
                let bytes = &bytes[..bytes.len().min(room)];
                self.take_lines(bytes, more_follow, robot, now_ms, &mut result)
            })?;
            result.bytes += taken;
            self.write_queued(io)?;
            if result.ticks > 0 {
                io.flush()?;
                break;
            }
            if taken == 0 {
                break;
            }
        }
        Ok(result)
    }

    /// Takes the lines at the start of `bytes`, queuing their output, until it answered a
    /// TickMarker, the output lacks room for another line's, or the bytes end; a short line
    /// cut by their end is left for later when `more_follow` (the rest comes right after it),
    /// else taken into the device's line buffer. Returns the bytes taken. Out of line: its
    /// loop is register-starved inside the firmware's pass.
    #[inline(never)]
    fn take_lines<B: LearnerBank>(
        &mut self,
        bytes: &[u8],
        more_follow: bool,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        result: &mut BusPoll,
    ) -> usize {
        let mut at = 0;
        while at < bytes.len() && result.ticks == 0 && self.tx_len + LINE_OUTPUT_MAX <= TX_BYTES {
            if let Some((taken, frame)) = self.device.take_data_frame(&bytes[at..]) {
                at += taken;
                self.push_output(frame_reply(frame.is_extended_id()));
                self.answer_frame(robot, &frame, now_ms, result);
                continue;
            }
            let rest = &bytes[at..];
            if more_follow && rest.len() < SLCAN_MAX_FRAME_TEXT && !rest.contains(&b'\r') {
                break;
            }
            let (taken, step) = self.device.push_bytes(rest);
            at += taken;
            let Some(step) = step else {
                continue;
            };
            let (reply, len) = step.reply.padded();
            self.push_output(&reply[..len]);
            if step.error.is_some() {
                robot.on_refused_bus_line();
            }
            if let DeviceEvent::Frame(frame) = step.event {
                self.answer_frame(robot, &frame, now_ms, result);
            }
        }
        at
    }

    /// Adds bytes to the output, which has room for them ([`LINE_OUTPUT_MAX`] per line).
    fn push_output(&mut self, bytes: &[u8]) {
        self.tx[self.tx_len..self.tx_len + bytes.len()].copy_from_slice(bytes);
        self.tx_len += bytes.len();
    }

    /// Adds a frame's two-byte reply to the output, writing what is queued first if it does
    /// not fit.
    fn queue_bytes<IO: Write>(&mut self, io: &mut IO, reply: &[u8; 2]) -> Result<(), IO::Error> {
        if self.tx_len + reply.len() > TX_BYTES {
            self.write_queued(io)?;
        }
        self.tx[self.tx_len..self.tx_len + reply.len()].copy_from_slice(reply);
        self.tx_len += reply.len();
        Ok(())
    }

    /// Adds a reply to the output, writing what is queued first if it does not fit.
    fn queue_reply<IO: Write>(&mut self, io: &mut IO, reply: &Reply) -> Result<(), IO::Error> {
        if self.tx_len + REPLY_MAX_LEN > TX_BYTES {
            self.write_queued(io)?;
        }
        let (bytes, len) = reply.padded();
        self.tx[self.tx_len..self.tx_len + REPLY_MAX_LEN].copy_from_slice(bytes);
        self.tx_len += len;
        Ok(())
    }

    fn write_queued<IO: Write>(&mut self, io: &mut IO) -> Result<(), IO::Error> {
        let len = core::mem::take(&mut self.tx_len);
        if len > 0 {
            io.write_all(&self.tx[..len])?;
        }
        Ok(())
    }

    /// The three WheelCommands, each encoded once straight into the output, which has room
    /// for them.
    fn queue_wheel_commands(&mut self, out: &TickOutput) {
        for (m, &wheel) in out.wheels.iter().enumerate() {
            let Ok(cmd) = WheelCommand::new(m as u8, wheel, out.flags, out.tick) else {
                continue;
            };
            let frame = BusFrame::WheelCommand(cmd).to_can();
            if let Ok(n) = encode_frame(&frame, &mut self.tx[self.tx_len..]) {
                self.tx_len += n;
                self.counters.frames_out = self.counters.frames_out.wrapping_add(1);
            }
        }
        self.counters.ticks_answered = self.counters.ticks_answered.wrapping_add(1);
    }
}

/// [`handle_frame`] for the SLCAN device's own frame type, read without the embedded-can
/// round trip.
fn handle_can_frame<B: LearnerBank>(
    robot: &mut Robot<'_, B>,
    frame: &CanFrame,
    now_ms: u64,
) -> Option<TickOutput> {
    match BusFrame::from_can(frame) {
        Ok(bus_frame) => robot.on_bus_frame(&bus_frame, now_ms),
        Err(_) => {
            robot.on_bad_bus_frame();
            None
        }
    }
}

/// The robot bus over a CAN controller driver (a real board's peripheral).
pub struct CanPort<C> {
    pub can: C,
    pub transmit_errors: u32,
}

impl<C: embedded_can::nb::Can> CanPort<C> {
    pub fn new(can: C) -> Self {
        Self {
            can,
            transmit_errors: 0,
        }
    }

    /// Takes every frame the controller holds and answers TickMarkers.
    pub fn poll<B: LearnerBank>(&mut self, robot: &mut Robot<'_, B>, now_ms: u64) -> BusPoll {
        let mut result = BusPoll::default();
        while let Ok(frame) = self.can.receive() {
            if let Some(out) = handle_frame(robot, &frame, now_ms) {
                for f in wheel_command_frames::<C::Frame>(&out).into_iter().flatten() {
                    if nb::block!(self.can.transmit(&f)).is_err() {
                        self.transmit_errors = self.transmit_errors.wrapping_add(1);
                    }
                }
                result.ticks += 1;
                result.tick = Some(out);
            }
        }
        result
    }
}
