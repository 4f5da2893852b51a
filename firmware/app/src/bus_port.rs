//! The robot bus as the application sees it: CAN frames of any embedded-can `Frame` type, from a
//! CAN controller (`embedded_can::nb::Can`) or from SLCAN text over an embedded-io byte stream
//! (the QEMU board's UART1 and the native build's TCP port).

use critter_protocol::bus::{BusFrame, CanFrame, WheelCommand, MOTOR_COUNT};
use critter_protocol::slcan::{encode_frame, DeviceEvent, SlcanDevice, SLCAN_MAX_FRAME_TEXT};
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

/// The device side of SLCAN over a byte stream.
pub struct SlcanPort {
    device: SlcanDevice,
    pub counters: SlcanCounters,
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
        }
    }

    pub fn is_open(&self) -> bool {
        self.device.is_open()
    }

    /// Takes whatever bytes are ready (at most `budget`), answers every SLCAN command and
    /// every TickMarker. Never blocks on input.
    pub fn poll<IO: Read + ReadReady + Write, B: LearnerBank>(
        &mut self,
        io: &mut IO,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        budget: usize,
    ) -> Result<BusPoll, IO::Error> {
        let mut result = BusPoll::default();
        // One read per poll budget at the default budget: a line split between two reads is
        // copied into the device's line buffer, a whole one is parsed where it lies.
        let mut buf = [0u8; crate::firmware::POLL_BUDGET_BYTES];
        while result.bytes < budget && io.read_ready()? {
            let want = (budget - result.bytes).min(buf.len());
            let n = io.read(&mut buf[..want])?;
            if n == 0 {
                break;
            }
            result.bytes += n;
            let mut rest = &buf[..n];
            while !rest.is_empty() {
                let (taken, step) = self.device.push_bytes(rest);
                rest = &rest[taken..];
                let Some(step) = step else {
                    continue;
                };
                io.write_all(step.reply.as_bytes())?;
                if step.error.is_some() {
                    robot.on_refused_bus_line();
                }
                if let DeviceEvent::Frame(frame) = step.event {
                    self.counters.frames_in = self.counters.frames_in.wrapping_add(1);
                    if let Some(out) = handle_frame(robot, &frame, now_ms) {
                        self.send_wheel_commands(io, &out)?;
                        result.ticks += 1;
                        result.tick = Some(out);
                    }
                }
            }
        }
        Ok(result)
    }

    fn send_wheel_commands<IO: Write>(
        &mut self,
        io: &mut IO,
        out: &TickOutput,
    ) -> Result<(), IO::Error> {
        let mut text = [0u8; 3 * SLCAN_MAX_FRAME_TEXT];
        let mut len = 0;
        for frame in wheel_command_frames::<CanFrame>(out).iter().flatten() {
            if let Ok(n) = encode_frame(frame, &mut text[len..]) {
                len += n;
                self.counters.frames_out = self.counters.frames_out.wrapping_add(1);
            }
        }
        self.counters.ticks_answered = self.counters.ticks_answered.wrapping_add(1);
        io.write_all(&text[..len])?;
        io.flush()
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
