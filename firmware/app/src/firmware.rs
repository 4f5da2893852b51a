//! The whole application over two byte streams: the robot bus (SLCAN) and the host link. A
//! board calls [`Firmware::poll`] in its main loop with its streams and its clock.

use embedded_io::{Read, ReadReady, Write};

use crate::bank::LearnerBank;
use crate::bus_port::SlcanPort;
use crate::host_port::HostPort;
use crate::robot::Robot;

/// Bytes taken from each stream per poll, so neither starves the other.
pub const POLL_BUDGET_BYTES: usize = 256;

/// Which stream failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PortError<H, C> {
    Host(H),
    Bus(C),
}

/// The robot with its two ports.
pub struct Firmware<'a, B: LearnerBank> {
    pub robot: Robot<'a, B>,
    pub bus: SlcanPort,
    pub host: HostPort,
}

impl<'a, B: LearnerBank> Firmware<'a, B> {
    pub fn new(robot: Robot<'a, B>, host: HostPort) -> Self {
        Self {
            robot,
            bus: SlcanPort::new(),
            host,
        }
    }

    /// One pass: the checks on the robot's clock (a silent bus), robot-bus input (answering
    /// every TickMarker at once, as lockstep needs), a StateDrop for each tick the telemetry
    /// period calls for (or on the clock while the bus is silent), host-link input. Returns
    /// whether any byte moved.
    pub fn poll<H, C>(
        &mut self,
        host_io: &mut H,
        bus_io: &mut C,
        now_ms: u64,
    ) -> Result<bool, PortError<H::Error, C::Error>>
    where
        H: Read + ReadReady + Write,
        C: Read + ReadReady + Write,
    {
        self.robot.on_clock(now_ms);
        let bus = self
            .bus
            .poll(bus_io, &mut self.robot, now_ms, POLL_BUDGET_BYTES)
            .map_err(PortError::Bus)?;
        if bus.ticks > 0 {
            self.host
                .on_ticks(host_io, &self.robot, bus.ticks, now_ms)
                .map_err(PortError::Host)?;
        } else {
            self.host
                .on_idle(host_io, &self.robot, now_ms)
                .map_err(PortError::Host)?;
        }
        let host = self
            .host
            .poll(host_io, &mut self.robot, now_ms, POLL_BUDGET_BYTES)
            .map_err(PortError::Host)?;
        Ok(bus.bytes + host > 0)
    }
}
