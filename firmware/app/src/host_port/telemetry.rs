//! StateDrops: one per telemetry period of ticks, or on the robot's clock while the bus is
//! silent, each built from the robot's [`Snapshot`] alone.

use critter_protocol::link::encode_state_drop;
use critter_protocol::messages::{fault, ModeKind, RawSensors, StateDrop, NO_ACTION};
use embedded_io::Write;

use crate::bank::LearnerBank;
use crate::robot::{Robot, Snapshot};
use crate::safety::{FAULT_BUS_QUIET, FAULT_BUS_SILENCE, STOP_FLAGS};

use super::conversion::{wire_fault_bits, wire_mode};
use super::HostPort;

impl HostPort {
    /// Ticks between StateDrops (0: none).
    pub fn telemetry_period_ticks(&self) -> u16 {
        self.telemetry_period_ticks
    }

    /// `ticks` ticks were answered since the last call: a StateDrop of the robot's state now
    /// goes out when they complete a telemetry period (one drop, however many periods).
    /// Drops go only to a host whose Hello was accepted.
    pub fn on_ticks<IO: Write, B: LearnerBank>(
        &mut self,
        io: &mut IO,
        robot: &Robot<'_, B>,
        ticks: u32,
        now_ms: u64,
    ) -> Result<(), IO::Error> {
        let period = u32::from(self.telemetry_period_ticks);
        if period == 0 || ticks == 0 || !self.verifier.in_session() {
            return Ok(());
        }
        self.ticks_since_drop = self.ticks_since_drop.saturating_add(ticks);
        if self.ticks_since_drop >= period {
            self.ticks_since_drop %= period;
            self.send_state_drop(io, &robot.snapshot(), now_ms)?;
        }
        Ok(())
    }

    /// No tick arrived in this pass: while the robot bus is flagged silent, StateDrops go on
    /// at the telemetry period on the robot's clock (10 ms per tick), so the host sees the
    /// fault. Drops never change what the robot learns, so this keeps lockstep runs exact.
    pub fn on_idle<IO: Write, B: LearnerBank>(
        &mut self,
        io: &mut IO,
        robot: &Robot<'_, B>,
        now_ms: u64,
    ) -> Result<(), IO::Error> {
        let period = u64::from(self.telemetry_period_ticks);
        let silent = robot.safety.flags() & (FAULT_BUS_SILENCE | FAULT_BUS_QUIET) != 0;
        let due = now_ms.saturating_sub(self.last_drop_ms) >= 10 * period;
        if period == 0 || !silent || !due || !self.verifier.in_session() {
            return Ok(());
        }
        self.send_state_drop(io, &robot.snapshot(), now_ms)
    }

    /// The StateDrop of the robot's current tick.
    pub fn send_state_drop<IO: Write>(
        &mut self,
        io: &mut IO,
        now: &Snapshot,
        now_ms: u64,
    ) -> Result<(), IO::Error> {
        let drop = StateDrop {
            tick: now.tick,
            time_ms: now_ms as u32,
            sensors: RawSensors(now.sensors),
            wheel_commands: now.wheels,
            action: now.action.unwrap_or(NO_ACTION),
            mode: mode_kind(now),
            faults: self.fault_bits(now),
        };
        self.counters.state_drops = self.counters.state_drops.wrapping_add(1);
        self.last_drop_ms = now_ms;
        self.send_encoded(io, |seq, wire| encode_state_drop(seq, &drop, wire))
    }

    /// The [`fault`] bits now: active safety stops, plus saturations and refusals since the
    /// last report, the log losing data, and a silent robot bus.
    pub(super) fn fault_bits(&mut self, now: &Snapshot) -> u8 {
        let mut bits = wire_fault_bits(now.safety_flags);
        if now.saturations != self.reported_saturations {
            bits |= fault::LEARNER_SATURATION;
            self.reported_saturations = now.saturations;
        }
        let r = self.verifier.refusals();
        let refusals = r.unsigned.wrapping_add(r.bad_tag).wrapping_add(r.replayed);
        if refusals != self.reported_refusals {
            bits |= fault::AUTH_REFUSED;
            self.reported_refusals = refusals;
        }
        if now.log_overwritten_chunks > 0 {
            bits |= fault::LOG_OVERWRITTEN;
        }
        bits
    }
}

/// The mode the host sees: Stopped while braked by command or by a safety stop.
pub(super) fn mode_kind(now: &Snapshot) -> ModeKind {
    if now.stopped || now.safety_flags & STOP_FLAGS != 0 {
        return ModeKind::Stopped;
    }
    wire_mode(now.mode)
}
