//! critter's learner core: GQ(λ) and its relatives, in f64 and in fixed point.
//!
//! * [`numerics`]: the number systems ([`F64`] reference, [`Fixed`] for the robot), their
//!   formats, stochastic rounding and saturation counting.
//! * [`tile_coder`]: joint grid tilings + last action + bias (thesis §5.2.5–5.2.6).
//! * [`learner`]: GQ(λ) (thesis Figure 3.1), Greedy-GQ(λ) (§5.2.7), TD(λ) with importance
//!   sampling (Precup et al. 2001), off-policy TD(λ)/Q(λ); sparse bounded traces.
//! * [`sweep`]: many GQ(λ) settings over one shared stream at once (parameter studies).
//! * [`bank`]: N learners sharing one feature computation per decision, in static memory.
//! * [`horde`]: control and prediction demons on the thesis coder and its one-action twin.
//! * [`synthetic`]: a seeded stream shaped like the thesis robot experiment.
//!
//! No heap, no `alloc`; every step costs O(active features + trace length).
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]
// Index loops over actions and features read like the equations they implement.
#![allow(clippy::needless_range_loop)]

#[cfg(test)]
extern crate std;

pub mod bank;
pub mod features;
pub mod horde;
pub mod learner;
pub mod numerics;
pub mod sweep;
pub mod synthetic;
pub mod tile_coder;
pub mod trace;

pub use bank::{ArrayBank, Bank, BankLearnerConfig, BankSlot, RewardSource, ThesisBank};
pub use features::{FeatureView, StateFeatures};
pub use learner::{
    choose_among, tie_bits, ArrayStorage, Behaviour, BehaviourMode, Learner, LearnerConfig,
    LearnerCounters, LearnerKind, LearnerStorage, TargetPolicy, Transition,
};
pub use numerics::{Arith, BlockScale, Dither, Fixed, Numerics, Saturations, F64};
pub use sweep::{Sweep, SweepStep};
pub use tile_coder::{TileCoder, TileCoderConfig, TileInput};
pub use trace::{TraceEntry, TraceKind};

/// Number of raw sensors on the robot (thesis appendix A.1).
pub const SENSOR_COUNT: usize = 46;

/// Most actions a learner handles (the thesis robot has 3).
pub const MAX_ACTIONS: usize = 8;

/// A configuration the learner core refuses; each message names the fix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ConfigError {
    /// A parameter is outside its range.
    Parameter {
        /// Its name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The allowed range, in words.
        allowed: &'static str,
    },
    /// The storage holds fewer features than the layout needs.
    Storage {
        /// State-action features the layout needs.
        needed: usize,
        /// Features the storage holds.
        capacity: usize,
    },
    /// The number of actions is 0 or above [`MAX_ACTIONS`].
    Actions {
        /// The number given.
        n_actions: usize,
    },
    /// Fixed target probabilities do not sum to 1 or are negative.
    TargetPolicy,
    /// A tile coder input range is empty (max ≤ min) or the layout is too large.
    TileCoder {
        /// What is wrong.
        reason: &'static str,
    },
    /// Settings a [`sweep::Sweep`] cannot run together.
    Sweep {
        /// What is wrong.
        reason: &'static str,
    },
    /// A reward source has max ≤ min.
    RewardRange {
        /// Its sensor index.
        sensor: u16,
    },
    /// A horde layout names another number of demons than the board has slots for.
    Demons {
        /// "control" or "prediction".
        kind: &'static str,
        /// Demons the layout names.
        given: usize,
        /// Slots compiled into the board.
        slots: usize,
    },
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ConfigError::Parameter {
                name,
                value,
                allowed,
            } => {
                write!(
                    f,
                    "{name} = {value} is out of range; choose {name} in {allowed}"
                )
            }
            ConfigError::Storage { needed, capacity } => write!(
                f,
                "the layout needs {needed} state-action features but the storage holds \
                 {capacity}; use a larger storage or fewer features"
            ),
            ConfigError::Actions { n_actions } => write!(
                f,
                "{n_actions} actions given; use between 1 and {MAX_ACTIONS}"
            ),
            ConfigError::TargetPolicy => write!(
                f,
                "fixed target probabilities must be non-negative and sum to 1 over the actions"
            ),
            ConfigError::TileCoder { reason } => write!(f, "tile coder: {reason}"),
            ConfigError::Sweep { reason } => write!(f, "sweep: {reason}"),
            ConfigError::RewardRange { sensor } => write!(
                f,
                "reward sensor {sensor} has max <= min; recalibrate so that max > min"
            ),
            ConfigError::Demons { kind, given, slots } => write!(
                f,
                "the horde names {given} {kind} demons but the board has {slots} {kind} slots; \
                 name one demon per slot"
            ),
        }
    }
}

/// A step the learner core refuses (bad input from outside); each message names the fix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepError {
    /// A feature index is not below the number of state features.
    FeatureIndex {
        /// The index.
        index: u32,
        /// The number of state features.
        n_state_features: usize,
    },
    /// Feature indices and values differ in length.
    FeatureValueLength {
        /// Number of indices.
        indices: usize,
        /// Number of values.
        values: usize,
    },
    /// Feature indices are not strictly ascending.
    UnsortedFeatures {
        /// The first index out of order (or repeated).
        index: u32,
    },
    /// More active features than the feature vector holds.
    TooManyFeatures {
        /// Its capacity.
        capacity: usize,
    },
    /// The action is not below the number of actions.
    Action {
        /// The action.
        action: usize,
        /// The number of actions.
        n_actions: usize,
    },
    /// A behaviour probability outside (0, 1].
    BehaviourProbability {
        /// The value.
        prob: f64,
    },
    /// The sensor slice is shorter than a configured sensor index.
    SensorIndex {
        /// The sensor index.
        sensor: u16,
        /// The slice length.
        len: usize,
    },
    /// A bank step before `start` (or after a terminal transition).
    NotStarted,
    /// A learner index past the bank.
    Learner {
        /// The index.
        index: usize,
        /// The number of learners.
        learners: usize,
    },
}

impl core::fmt::Display for StepError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            StepError::FeatureIndex { index, n_state_features } => write!(
                f,
                "feature index {index} is not below the {n_state_features} state features; \
                 pass state-feature indices (the learner adds the action block itself)"
            ),
            StepError::FeatureValueLength { indices, values } => write!(
                f,
                "{indices} feature indices but {values} values; pass one value per index"
            ),
            StepError::UnsortedFeatures { index } => write!(
                f,
                "feature index {index} is out of order or repeated; pass each active feature \
                 once, in ascending order"
            ),
            StepError::TooManyFeatures { capacity } => write!(
                f,
                "more than {capacity} active features; use fewer tilings or a larger buffer"
            ),
            StepError::Action { action, n_actions } => {
                write!(f, "action {action} given; actions are 0..{n_actions}")
            }
            StepError::BehaviourProbability { prob } => write!(
                f,
                "behaviour probability {prob} is not in (0, 1]; pass b(s_t, a_t) of the action taken"
            ),
            StepError::SensorIndex { sensor, len } => write!(
                f,
                "sensor {sensor} is configured but only {len} sensors were passed; pass the full \
                 raw sensor vector"
            ),
            StepError::NotStarted => write!(
                f,
                "the bank has no current state; call start() first (and after a terminal step)"
            ),
            StepError::Learner { index, learners } => {
                write!(f, "learner {index} asked for; the bank has {learners}")
            }
        }
    }
}

impl core::error::Error for ConfigError {}
impl core::error::Error for StepError {}

#[cfg(test)]
mod tests {
    #[test]
    fn sensor_count_matches_appendix_a() {
        // 3 wheel speed + 3 motor temperature + 3 motor current + 1 gyro + 3 accel
        // + 3 magnetometer + 10 IR distance + 4 light + 8 IR beacon + 8 thermal.
        assert_eq!(super::SENSOR_COUNT, 3 + 3 + 3 + 1 + 3 + 3 + 10 + 4 + 8 + 8);
    }
}
