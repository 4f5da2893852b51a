//! The whole application over its two ports: the robot bus and the host link. A board calls
//! [`Firmware::poll`] in its main loop with its streams and its clock when the robot bus is
//! SLCAN text over a byte stream (QEMU, native), or [`Firmware::poll_can`] with its host stream
//! when the bus is a CAN controller of its own ([`CanPort`], a real board).

use embedded_io::{Read, ReadReady, Write};

use crate::bank::LearnerBank;
use crate::bus_port::{BusPoll, CanPort, SlcanPort, SlcanStream};
use crate::host_port::HostPort;
use crate::robot::Robot;

/// Bytes taken from each stream per poll, so neither starves the other.
pub const POLL_BUDGET_BYTES: usize = 256;

/// Bytes of the robot bus taken in one pass, in polls while they find bytes (each up to a
/// TickMarker where the bytes are read in place, else of at most [`POLL_BUDGET_BYTES`]):
/// every tick the simulator sent in one write (two by default, about 920 bytes) is answered
/// in the pass, so that their answers leave together.
pub const BUS_BYTES_PER_PASS: usize = 2048;

/// Which stream failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PortError<H, C> {
    Host(H),
    Bus(C),
}

/// The robot with its two ports; `P` is the robot bus's port, SLCAN text unless a board has a
/// CAN controller.
pub struct Firmware<'a, B: LearnerBank, P = SlcanPort> {
    pub robot: Robot<'a, B>,
    pub bus: P,
    pub host: HostPort,
}

impl<'a, B: LearnerBank> Firmware<'a, B, SlcanPort> {
    pub fn new(robot: Robot<'a, B>, host: HostPort) -> Self {
        Self {
            robot,
            bus: SlcanPort::new(),
            host,
        }
    }

    /// One pass: the checks on the robot's clock (a silent bus), robot-bus input (answering
    /// every TickMarker at once, as lockstep needs) with a StateDrop for each tick the
    /// telemetry period calls for (or on the clock while the bus is silent), host-link input.
    /// The bus is polled again while it finds bytes, up to [`BUS_BYTES_PER_PASS`]. Returns
    /// whether any byte moved.
    pub fn poll<H, C>(
        &mut self,
        host_io: &mut H,
        bus_io: &mut C,
        now_ms: u64,
    ) -> Result<bool, PortError<H::Error, C::Error>>
    where
        H: Read + ReadReady + Write,
        C: SlcanStream,
    {
        self.robot.on_clock(now_ms);
        let mut bus = BusPoll::default();
        while bus.bytes < BUS_BYTES_PER_PASS {
            let budget = BUS_BYTES_PER_PASS - bus.bytes;
            let step = bus_io
                .poll_port(&mut self.bus, &mut self.robot, now_ms, budget)
                .map_err(PortError::Bus)?;
            if step.ticks > 0 {
                self.host
                    .on_ticks(host_io, &self.robot, step.ticks, now_ms)
                    .map_err(PortError::Host)?;
                bus.ticks += step.ticks;
                bus.tick = step.tick;
            }
            bus.bytes += step.bytes;
            if step.bytes == 0 {
                break;
            }
        }
        let host = self
            .serve_host_input(host_io, bus.ticks, now_ms)
            .map_err(PortError::Host)?;
        Ok(bus.bytes + host > 0)
    }
}

impl<'a, B: LearnerBank, C: embedded_can::nb::Can> Firmware<'a, B, CanPort<C>> {
    /// The robot with its bus on the CAN controller `can`.
    pub fn with_can(robot: Robot<'a, B>, host: HostPort, can: C) -> Self {
        Self {
            robot,
            bus: CanPort::new(can),
            host,
        }
    }

    /// The same pass as [`Firmware::poll`], with the robot bus read from the CAN controller:
    /// every frame it holds is taken and every TickMarker answered. Returns whether a tick
    /// was answered or a host-link byte moved.
    pub fn poll_can<H>(&mut self, host_io: &mut H, now_ms: u64) -> Result<bool, H::Error>
    where
        H: Read + ReadReady + Write,
    {
        self.robot.on_clock(now_ms);
        let bus = self.bus.poll(&mut self.robot, now_ms);
        if bus.ticks > 0 {
            self.host
                .on_ticks(host_io, &self.robot, bus.ticks, now_ms)?;
        }
        let host = self.serve_host_input(host_io, bus.ticks, now_ms)?;
        Ok(bus.ticks > 0 || host > 0)
    }
}

impl<B: LearnerBank, P> Firmware<'_, B, P> {
    /// The host link's share of a pass after the bus's and the StateDrops of the ticks it
    /// answered: the idle telemetry if the bus answered no tick, then host-link input.
    /// Returns the bytes taken from the host stream.
    fn serve_host_input<H>(
        &mut self,
        host_io: &mut H,
        bus_ticks: u32,
        now_ms: u64,
    ) -> Result<usize, H::Error>
    where
        H: Read + ReadReady + Write,
    {
        if bus_ticks == 0 {
            self.host.on_idle(host_io, &self.robot, now_ms)?;
        }
        self.host
            .poll(host_io, &mut self.robot, now_ms, POLL_BUDGET_BYTES)
    }
}
