//! critter's wire protocol: the one definition of every message on the host link and the robot bus.
//!
//! - Robot bus: [`bus`] (CAN frames of `protocol/critter.dbc`), [`assembler`] (16 sample frames
//!   and a TickMarker → one 46-sensor sample), [`slcan`] (the SLCAN text carrying them over a
//!   UART or a socket).
//! - Host link: [`messages`] (every message type), [`link`] (framing and the streaming
//!   decoder), [`auth`] (signed control), [`step_log`] (the chunk and record format of the
//!   robot's step log, read through `Command::ReadLog`).
//!
//! Everything is `no_std` without heap; the `std` feature adds the key-file loader and the
//! golden-vector and benchmark tools.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod assembler;
pub mod auth;
pub mod bus;
pub mod link;
pub mod messages;
#[cfg(feature = "std")]
pub mod schema;
pub mod sensors;
pub mod slcan;
pub mod specimen;
pub mod step_log;
#[cfg(feature = "std")]
pub mod vectors;
