//! The one translation between the wire's types and the application's: refusals as Nacks,
//! modes, fault bits and learner parameters.

use critter_protocol::messages::Argument;
use critter_protocol::messages::{
    fault, Algorithm as WireAlgorithm, LearnerConfig as WireLearnerConfig, ModeKind, NackDetail,
    NackReason,
};

use crate::bank::{trace_from_wire, trace_to_wire, LearnerParams};
use crate::robot::{CommandError, Mode};
use crate::safety::{
    FAULT_BAD_COMMAND, FAULT_BUS_QUIET, FAULT_BUS_SILENCE, FAULT_HOST_SILENCE, FAULT_MOTOR_FLAGGED,
    FAULT_MOTOR_STATUS_MISSING, FAULT_SAMPLE_INCOMPLETE,
};
use critter_learn::LearnerKind;

/// A refusal as a Nack carries it: the reason, and which mode, argument or faults.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Refusal {
    pub(super) reason: NackReason,
    pub(super) detail: Option<NackDetail>,
}

impl Refusal {
    pub(super) const fn plain(reason: NackReason) -> Self {
        Self {
            reason,
            detail: None,
        }
    }

    pub(super) const fn argument(reason: NackReason, argument: Argument) -> Self {
        Self {
            reason,
            detail: Some(NackDetail::Argument(argument)),
        }
    }

    /// Whether the command was wrong in itself (the wheels stop if it changes state).
    pub(super) fn is_invalid(&self) -> bool {
        matches!(
            self.reason,
            NackReason::InvalidArgument | NackReason::OutOfBudget | NackReason::UnknownParameter
        )
    }
}

impl From<CommandError> for Refusal {
    fn from(e: CommandError) -> Self {
        match e {
            CommandError::Busy(mode) => Self {
                reason: NackReason::Busy,
                detail: Some(NackDetail::Mode(wire_mode(mode))),
            },
            CommandError::InvalidArgument(a) => Self::argument(NackReason::InvalidArgument, a),
            CommandError::OutOfBudget(a) => Self::argument(NackReason::OutOfBudget, a),
            CommandError::Faulted(flags) => Self {
                reason: NackReason::Faulted,
                detail: Some(NackDetail::Faults(wire_fault_bits(flags))),
            },
            CommandError::Unsupported => Self::plain(NackReason::UnknownParameter),
        }
    }
}

pub(super) fn wire_mode(mode: Mode) -> ModeKind {
    match mode {
        Mode::Idle => ModeKind::Idle,
        Mode::Calibrating => ModeKind::Calibrating,
        Mode::Learning => ModeKind::Learning,
        Mode::Evaluating => ModeKind::Evaluating,
    }
}

/// The [`fault`] bits of the active [`crate::safety`] flags.
pub(super) fn wire_fault_bits(active: u16) -> u8 {
    let mut bits = 0;
    if active & (FAULT_MOTOR_FLAGGED | FAULT_MOTOR_STATUS_MISSING) != 0 {
        bits |= fault::MOTOR;
    }
    if active & FAULT_HOST_SILENCE != 0 {
        bits |= fault::LINK_TIMEOUT;
    }
    if active & FAULT_BAD_COMMAND != 0 {
        bits |= fault::INVALID_COMMAND;
    }
    if active & FAULT_SAMPLE_INCOMPLETE != 0 {
        bits |= fault::SAMPLE_INCOMPLETE;
    }
    if active & (FAULT_BUS_SILENCE | FAULT_BUS_QUIET) != 0 {
        bits |= fault::BUS_TIMEOUT;
    }
    bits
}

/// The one conversion between the wire's learner configuration and the learner core's types.
pub(super) fn params_from_wire(c: &WireLearnerConfig) -> LearnerParams {
    LearnerParams {
        kind: match c.algorithm {
            WireAlgorithm::GreedyGq => LearnerKind::GreedyGq,
            WireAlgorithm::Gq => LearnerKind::Gq,
            WireAlgorithm::Td => LearnerKind::TdIs,
        },
        reward_sensor: c.reward_sensor,
        gamma: f64::from(c.gamma),
        lambda: f64::from(c.lambda),
        alpha_theta: f64::from(c.alpha_theta),
        alpha_w: f64::from(c.alpha_w),
        trace: trace_from_wire(c.trace),
    }
}

pub(super) fn params_to_wire(p: &LearnerParams) -> WireLearnerConfig {
    WireLearnerConfig {
        algorithm: match p.kind {
            LearnerKind::Gq => WireAlgorithm::Gq,
            LearnerKind::TdIs => WireAlgorithm::Td,
            // `LearnerParams::check` refuses the off-policy TD prediction kind: never stored.
            LearnerKind::GreedyGq | LearnerKind::OffPolicyTd => WireAlgorithm::GreedyGq,
        },
        reward_sensor: p.reward_sensor,
        gamma: p.gamma as f32,
        lambda: p.lambda as f32,
        alpha_theta: p.alpha_theta as f32,
        alpha_w: p.alpha_w as f32,
        trace: trace_to_wire(p.trace),
    }
}
