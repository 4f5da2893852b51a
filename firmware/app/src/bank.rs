//! What the application needs from a learner bank. The robot's bank is critter-learn's
//! fixed-point Greedy-GQ(λ) `ThesisBank` (see `thesis_bank`); the unit tests of the application
//! use a double that records the calls.

use crate::calibration::SensorRanges;
use critter_learn::{LearnerKind, TraceKind};
use critter_protocol::messages::{Argument, DemonConfig, TraceKind as WireTrace};
use critter_protocol::sensors::SENSOR_COUNT;

/// Most actions an action set may have: the learner core's limit. A bank's state-action
/// features have blocks for [`LearnerBank::actions`] of them (3 for the thesis bank).
pub use critter_learn::MAX_ACTIONS;

/// Why a bank refused a configuration: the argument that was wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BankError {
    /// This argument is out of range (γ, λ outside [0, 1], a negative step size, a sensor
    /// index past 45, a learner index past the bank's), or, as `LearnerConfig`, the learner
    /// core refused a configuration whose parameters are each in range.
    Invalid(Argument),
    /// This argument asks for more than the board's pool holds (a horde's shape).
    OutOfBudget(Argument),
    /// This bank has no horde to configure (the fixed thesis bank).
    Unsupported,
}

/// A trace kind as the wire carries it, as the learner core's.
pub(crate) fn trace_from_wire(t: WireTrace) -> TraceKind {
    match t {
        WireTrace::Accumulating => TraceKind::Accumulating,
        WireTrace::Replacing => TraceKind::Replacing,
    }
}

/// The learner core's trace kind as the wire carries it.
pub(crate) fn trace_to_wire(t: TraceKind) -> WireTrace {
    match t {
        TraceKind::Accumulating => WireTrace::Accumulating,
        TraceKind::Replacing => WireTrace::Replacing,
    }
}

/// One learner's parameters as the host sets them. Step sizes are given before the division
/// by the number of active features, which the bank applies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearnerParams {
    /// The learner core's algorithm, always with the greedy target policy (the robot learns
    /// control): Greedy-GQ(λ) takes the behaviour probability in ρ as 1 (§5.2.7), GQ(λ) and
    /// TD(λ)-IS use the true one.
    pub kind: LearnerKind,
    pub reward_sensor: u8,
    pub gamma: f64,
    pub lambda: f64,
    pub alpha_theta: f64,
    pub alpha_w: f64,
    pub trace: TraceKind,
}

impl LearnerParams {
    /// The thesis's learner (§5.2.7) on `reward_sensor`: Greedy-GQ(λ), γ = 0.98, λ = 0.4,
    /// α_θ = 0.1, α_w = 0.001, accumulating traces.
    ///
    /// The values are the f32 nearest to the thesis's, as the host link carries parameters in
    /// f32: a host that reads them back and replays the log gets the very same numbers.
    pub const fn thesis(reward_sensor: u8) -> Self {
        Self {
            kind: LearnerKind::GreedyGq,
            reward_sensor,
            gamma: 0.98_f32 as f64,
            lambda: 0.4_f32 as f64,
            alpha_theta: 0.1_f32 as f64,
            alpha_w: 0.001_f32 as f64,
            trace: TraceKind::Accumulating,
        }
    }

    /// The first parameter out of its range, if any.
    pub fn check(&self) -> Result<(), Argument> {
        let unit = |x: f64| (0.0..=1.0).contains(&x);
        let step = |x: f64| (0.0..=critter_protocol::messages::MAX_STEP_SIZE).contains(&x);
        if self.kind == LearnerKind::OffPolicyTd {
            // A prediction learner: the robot's bank learns control (a greedy target).
            Err(Argument::LearnerConfig)
        } else if usize::from(self.reward_sensor) >= SENSOR_COUNT {
            Err(Argument::RewardSensor)
        } else if !unit(self.gamma) {
            Err(Argument::Gamma)
        } else if !unit(self.lambda) {
            Err(Argument::Lambda)
        } else if !step(self.alpha_theta) {
            Err(Argument::AlphaTheta)
        } else if !step(self.alpha_w) {
            Err(Argument::AlphaW)
        } else {
            Ok(())
        }
    }
}

/// The per-decision interface of a learner bank (a Horde: rewards first, then every learner,
/// over one shared feature vector; RLPark's three phases).
pub trait LearnerBank {
    /// Learners in the bank.
    fn learners(&self) -> usize;

    /// Actions the bank's state-action features have a block for; an action set must have
    /// exactly this many.
    fn actions(&self) -> usize;

    /// The sensors the bank reads (tile-coder inputs and reward sensors), in the order the
    /// step log stores them. A replay needs exactly these.
    fn logged_sensors(&self) -> &[u8];

    /// Sets the calibrated ranges (reward normalization and tile bounds). This starts a new
    /// experiment: weights and traces are zeroed.
    fn apply_ranges(&mut self, ranges: &SensorRanges) -> Result<(), BankError>;

    /// Episode start at `x_t` = (sensors, last action `a_prev`): traces cleared, `x_t` kept.
    fn start_episode(&mut self, sensors: &[i16; SENSOR_COUNT], a_prev: u8);

    /// One transition: the action `a_t`, taken at the kept `x_t` with behaviour probability
    /// `mu_q15`, led to `x_tp1` = (sensors, `a_t` as the last action); every learner updates
    /// with its reward `r_tp1` read from the same sensors. `x_tp1` is kept for the next call.
    fn learn(&mut self, a_t: u8, mu_q15: u16, sensors: &[i16; SENSOR_COUNT]);

    /// Keeps `x_t` = (sensors, `a_prev`) without learning (evaluation).
    fn observe(&mut self, sensors: &[i16; SENSOR_COUNT], a_prev: u8);

    /// A greedy action of learner `k` at the kept `x_t`; tied actions split evenly (thesis
    /// §3.2), chosen by the 32 uniform bits `tie_bits` (`critter_learn::tie_bits`).
    fn greedy_action(&self, k: usize, tie_bits: u32) -> u8;

    /// Learner `k`'s reward for these sensors, normalized to [0, 1] as Q16 (65536 = 1.0).
    fn reward_q16(&self, k: usize, sensors: &[i16; SENSOR_COUNT]) -> u32;

    /// Weights are addressed as one i32 array per learner: theta then w.
    fn weights_len(&self) -> usize;

    /// Learner `k`'s weights (θ then w), where learners differ in size (a horde's prediction
    /// demons have fewer features than its control demons).
    fn learner_weights_len(&self, _k: usize) -> usize {
        self.weights_len()
    }

    /// Copies learner `k`'s weights from `offset` into `out`; returns how many were copied.
    fn read_weights(&self, k: usize, offset: usize, out: &mut [i32]) -> usize;

    /// Writes learner `k`'s weights at `offset` from `values`; returns how many were written.
    fn write_weights(&mut self, k: usize, offset: usize, values: &[i32]) -> usize;

    /// Learner `k`'s counters, kept current as the bank learns: cheap enough for every
    /// StateDrop.
    fn status(&self, k: usize) -> LearnerHealth;

    /// Saturations summed over every learner, kept current by `learn` (no pass over the
    /// weights): the StateDrop's saturation bit compares it with the last report.
    fn saturations(&self) -> u64;

    /// CRC-32 of learner `k`'s weights (θ then w as little-endian i32), so a host can compare
    /// with a replay without pulling them. A pass over every weight: computed only when a host
    /// asks (GetLearnerStatus), never per telemetry drop.
    fn weights_crc(&self, k: usize) -> u32;

    /// Zeroes every weight and trace, keeping the configuration.
    fn reset(&mut self);

    /// Learner `k`'s parameters.
    fn learner_params(&self, k: usize) -> Option<LearnerParams>;

    /// New parameters for learner `k`: a new experiment, so every weight is zeroed.
    fn set_learner_params(&mut self, k: usize, params: LearnerParams) -> Result<(), BankError>;

    /// A hash of everything that shapes what the bank learns (parameters, reward and tile
    /// sensors, seeds, layout), for Hello.
    fn config_hash(&self) -> u32;

    /// Whether learner `k` has a policy to evaluate (a control demon; a prediction demon
    /// has none).
    fn controls(&self, k: usize) -> bool {
        k < self.learners()
    }

    /// A horde's control and prediction demons now, or `None` for a fixed bank.
    fn horde_shape(&self) -> Option<(usize, usize)> {
        None
    }

    /// The most control and prediction demons the board's pool holds, or `None`.
    fn horde_capacity(&self) -> Option<(usize, usize)> {
        None
    }

    /// A new make-up of the horde: a new experiment, every weight zeroed.
    fn set_horde_shape(&mut self, _control: usize, _prediction: usize) -> Result<(), BankError> {
        Err(BankError::Unsupported)
    }

    /// Demon `k`'s configuration, or `None` (no such demon, or a fixed bank).
    fn demon(&self, _k: usize) -> Option<DemonConfig> {
        None
    }

    /// A new configuration of demon `k`: a new experiment, every weight zeroed.
    fn set_demon(&mut self, _k: usize, _config: DemonConfig) -> Result<(), BankError> {
        Err(BankError::Unsupported)
    }
}

/// A learner's counters, reported in LearnerStatus (with [`LearnerBank::weights_crc`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LearnerHealth {
    pub updates: u64,
    pub saturations: u64,
    pub trace_len: u32,
    pub trace_evictions: u32,
    /// Running mean of |δ_t| over about the last 64 updates, Q16 (65536 = 1.0).
    pub recent_abs_delta_q16: u32,
    /// Steps the bank refused (a feature or parameter error; counted, never a panic).
    pub step_errors: u32,
}
