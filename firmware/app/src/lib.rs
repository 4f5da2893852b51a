//! critter's robot application, independent of any chip: the tick/decision loop, the modes
//! (Idle, Calibrating, Learning, Evaluating), the behaviour policy, the step log, safety, and
//! the host-link and robot-bus pumps over embedded-io byte streams.
//!
//! No heap: every buffer is a fixed array or memory the board lends (the step log's region).
#![no_std]
#![forbid(unsafe_code)]

pub mod bank;
pub mod behaviour;
pub mod bus_port;
pub mod calibration;
pub mod firmware;
pub mod horde;
pub mod horde_bank;
pub mod host_port;
pub mod robot;
pub mod safety;
pub mod step_log;
pub mod thesis_bank;

#[cfg(test)]
mod port_tests;
#[cfg(test)]
mod robot_tests;

/// The development signing key (firmware/app/dev-key.txt): public, for the simulator, QEMU
/// and tests. A board without a provisioned key uses it and says so.
pub const DEV_KEY_TEXT: &str = include_str!("../dev-key.txt");

/// Sensor ticks per learning decision: 10 ms sensing, 100 ms decisions (thesis §5.2.3).
pub const TICKS_PER_DECISION: u32 = 10;
