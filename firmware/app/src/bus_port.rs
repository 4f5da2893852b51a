//! The robot bus as the application sees it: CAN frames of any embedded-can `Frame` type, from a
//! CAN controller (`embedded_can::nb::Can`) or from SLCAN text over an embedded-io byte stream
//! (the QEMU board's UART1 and the native build's TCP port).

use critter_protocol::bus::{BusFrame, CanFrame, WheelCommand, MOTOR_COUNT};
use critter_protocol::slcan::device::REPLY_MAX_LEN;
use critter_protocol::slcan::{
    encode_frame, frame_reply, DeviceEvent, Reply, SlcanDevice, SLCAN_MAX_FRAME_TEXT,
};
use embedded_can::{Frame, Id};
use embedded_io::{Read, ReadReady, Write};

use crate::bank::LearnerBank;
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
/// with the WheelCommands answering a TickMarker among them, go out in one write.
const TX_BYTES: usize = 128;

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
    rx: [u8; CARRY_ROOM + crate::firmware::POLL_BUDGET_BYTES],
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
            rx: [0; CARRY_ROOM + crate::firmware::POLL_BUDGET_BYTES],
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
        self.counters.frames_in = self.counters.frames_in.wrapping_add(1);
        if let Some(out) = handle_can_frame(robot, frame, now_ms) {
            self.send_wheel_commands(io, &out)?;
            result.ticks += 1;
            result.tick = Some(out);
        }
        Ok(())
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

    /// The three WheelCommands, each encoded once straight into the output, which is then
    /// written and flushed.
    fn send_wheel_commands<IO: Write>(
        &mut self,
        io: &mut IO,
        out: &TickOutput,
    ) -> Result<(), IO::Error> {
        if self.tx_len + MOTOR_COUNT * SLCAN_MAX_FRAME_TEXT > TX_BYTES {
            self.write_queued(io)?;
        }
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
        self.write_queued(io)?;
        io.flush()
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
