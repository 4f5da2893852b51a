//! The host-link messages (robot ⇄ host), serialized with postcard.
//!
//! Every type here is bounded: strings and vectors are heapless with the capacities below, so a
//! frame never exceeds [`crate::link::MAX_PAYLOAD`] and the firmware never allocates. The
//! variant order of every enum is part of the wire format (postcard writes the variant index):
//! append new variants at the end and bump [`crate::link::PROTOCOL_VERSION`] for any other change.

use crate::sensors::SENSOR_COUNT;
use serde::de::{self, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Bytes in one log chunk.
pub const LOG_CHUNK_MAX: usize = 128;
/// Weights (i32 fixed point) in one weights chunk.
pub const WEIGHTS_CHUNK_MAX: usize = 32;
/// Logs one LogList can describe.
pub const LOG_LIST_MAX: usize = 4;
/// Length of the truncated HMAC-SHA256 tag (128 bits, the truncation of RFC 4868).
pub const TAG_LEN: usize = 16;
/// `StateDrop::action` when no discrete action is running.
pub const NO_ACTION: u8 = 0xFF;
/// The range [`Parameter::SafetyTimeout`] accepts, ms: above the host tools' 100 ms
/// keep-alive period, and short enough that a lost host stops the robot within 10 s.
pub const SAFETY_TIMEOUT_MS_RANGE: core::ops::RangeInclusive<u16> = 200..=10_000;
/// The range [`Parameter::BusSilence`] accepts, ms: at least five 10 ms ticks, at most 10 s.
pub const BUS_SILENCE_MS_RANGE: core::ops::RangeInclusive<u16> = 50..=10_000;

/// Fault flag bits of [`StateDrop::faults`] and [`Status::faults`].
pub mod fault {
    /// A motor controller reports a fault (over temperature, controller; current limiting is
    /// not a fault).
    pub const MOTOR: u8 = 1 << 0;
    /// The host link was silent longer than the safety timeout; the wheels are stopped.
    pub const LINK_TIMEOUT: u8 = 1 << 1;
    /// An invalid wheel command was refused; the wheels are stopped.
    pub const INVALID_COMMAND: u8 = 1 << 2;
    /// A robot-bus sample was incomplete (missing or mismatched sample frames).
    pub const SAMPLE_INCOMPLETE: u8 = 1 << 3;
    /// The robot bus has been silent (no TickMarker) for longer than the bus-silence
    /// threshold ([`super::Parameter::BusSilence`]): learning pauses, and the first tick after
    /// the bus returns is answered with a braked stop.
    pub const BUS_TIMEOUT: u8 = 1 << 4;
    /// A learner saturated a fixed-point value since the last drop.
    pub const LEARNER_SATURATION: u8 = 1 << 5;
    /// A control message was refused (unsigned, tampered or replayed) since the last drop.
    pub const AUTH_REFUSED: u8 = 1 << 6;
    /// The step log overwrote chunks not yet pulled.
    pub const LOG_OVERWRITTEN: u8 = 1 << 7;
}

/// The 46 raw sensors in canonical order (see [`crate::sensors`]).
///
/// On the wire (postcard) they are 92 bytes of little-endian i16, fixed width: raw values such
/// as temperatures near 15000 would take three bytes each as varints, and the fixed width keeps
/// the framed StateDrop at most 120 bytes. Human-readable formats (the JSON golden vectors) see
/// a list of 46 integers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawSensors(pub [i16; SENSOR_COUNT]);

impl Default for RawSensors {
    fn default() -> Self {
        Self([0; SENSOR_COUNT])
    }
}

impl Serialize for RawSensors {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        if serializer.is_human_readable() {
            let mut t = serializer.serialize_tuple(SENSOR_COUNT)?;
            for v in &self.0 {
                t.serialize_element(v)?;
            }
            t.end()
        } else {
            let mut t = serializer.serialize_tuple(2 * SENSOR_COUNT)?;
            for v in &self.0 {
                let [lo, hi] = v.to_le_bytes();
                t.serialize_element(&lo)?;
                t.serialize_element(&hi)?;
            }
            t.end()
        }
    }
}

impl<'de> Deserialize<'de> for RawSensors {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct SensorVisitor {
            human: bool,
        }
        impl<'de> Visitor<'de> for SensorVisitor {
            type Value = RawSensors;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str("46 raw sensors")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<RawSensors, A::Error> {
                let mut out = [0i16; SENSOR_COUNT];
                for (i, v) in out.iter_mut().enumerate() {
                    if self.human {
                        *v = seq
                            .next_element()?
                            .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                    } else {
                        let lo: u8 = seq
                            .next_element()?
                            .ok_or_else(|| de::Error::invalid_length(2 * i, &self))?;
                        let hi: u8 = seq
                            .next_element()?
                            .ok_or_else(|| de::Error::invalid_length(2 * i + 1, &self))?;
                        *v = i16::from_le_bytes([lo, hi]);
                    }
                }
                Ok(RawSensors(out))
            }
        }
        let human = deserializer.is_human_readable();
        let len = if human {
            SENSOR_COUNT
        } else {
            2 * SENSOR_COUNT
        };
        deserializer.deserialize_tuple(len, SensorVisitor { human })
    }
}

/// A semantic version.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Version {
    /// Incompatible changes.
    pub major: u16,
    /// Compatible additions.
    pub minor: u16,
    /// Fixes.
    pub patch: u16,
}

/// The robot's mode as reported in drops and status.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum ModeKind {
    /// Wheels stopped, nothing learned.
    #[default]
    Idle,
    /// Running each action in turn and recording sensor ranges (thesis §5.2.8).
    Calibrating,
    /// The behaviour policy acts and every learner updates.
    Learning,
    /// One learner's greedy policy acts, learning off, for a set number of steps.
    Evaluating,
    /// Stopped by command or by the safety logic; wheels braked.
    Stopped,
}

/// What the robot streams every telemetry period: the Critterbot's StateDrop (thesis
/// appendix A), with a tick number, robot time and the robot's own state added.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct StateDrop {
    /// Sample counter of the tick (10 ms each).
    pub tick: u32,
    /// Robot time since boot in milliseconds.
    pub time_ms: u32,
    /// All 46 raw sensors.
    pub sensors: RawSensors,
    /// The wheel commands sent for this tick, motors 0..3.
    pub wheel_commands: [i8; 3],
    /// The discrete action running, or [`NO_ACTION`].
    pub action: u8,
    /// The robot's mode.
    pub mode: ModeKind,
    /// [`fault`] bits.
    pub faults: u8,
}

/// What the host asks the wheels to do: a ControlDrop. Always signed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlDrop {
    /// Speed commands for motors 0..3, each in [-25, 25].
    Wheels([i8; 3]),
    /// A discrete action of the robot's action set.
    Action(u8),
}

/// A message with its authentication: a truncated HMAC-SHA256 with the session key over
/// (`counter` as 8 little-endian bytes ‖ postcard(`body`)); see [`crate::auth`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Signed<T> {
    /// Strictly increasing within a session (from 1 after each Hello); a counter not above the
    /// last accepted one of the session is a replay.
    pub counter: u64,
    /// The message.
    pub body: T,
    /// The tag, or `None` for an unsigned message (refused where a signature is required).
    pub tag: Option<[u8; TAG_LEN]>,
}

/// A mode change.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// Stop the wheels, keep everything.
    Idle,
    /// Run the calibration routine (each action for 5 s, thesis §5.2.8).
    Calibrate,
    /// Learn online with the behaviour policy.
    Learn,
    /// Run learner `learner`'s greedy policy, learning off, for `steps` decisions.
    Evaluate {
        /// Learner index.
        learner: u8,
        /// Decision steps (100 ms each).
        steps: u32,
    },
    /// Brake now.
    Stop,
    /// Learn as `Learn` for exactly `decisions` learning updates, counted by the robot, then
    /// Idle with the wheels stopped (so runs on two boards compare bit for bit).
    LearnFor {
        /// Decisions that update the learners (an episode's first decision does not), at
        /// least 1.
        decisions: u32,
    },
}

/// A learning algorithm (thesis chapter 3 and 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Algorithm {
    /// GQ(λ), thesis Figure 3.1.
    Gq,
    /// Greedy-GQ(λ), thesis §5.2.7.
    GreedyGq,
    /// Off-policy TD(λ) with importance sampling (Precup et al. 2001).
    Td,
}

/// Eligibility trace kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TraceKind {
    /// e ← ρ γ λ e + φ.
    Accumulating,
    /// Active features set to 1.
    Replacing,
}

/// One learner's configuration. Step sizes and rates travel as f32; the firmware converts
/// them to its fixed-point formats.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnerConfig {
    /// Which algorithm.
    pub algorithm: Algorithm,
    /// The reward is this sensor, normalized by its calibrated range.
    pub reward_sensor: u8,
    /// Discount γ.
    pub gamma: f32,
    /// Trace decay λ.
    pub lambda: f32,
    /// Step size of the main weights, α_θ.
    pub alpha_theta: f32,
    /// Step size of the secondary weights, α_w (0 gives Expected Sarsa(λ)).
    pub alpha_w: f32,
    /// Trace kind.
    pub trace: TraceKind,
}

/// The behaviour policy while learning.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum BehaviourPolicy {
    /// Uniform random over the actions, repeating the last action with this extra probability
    /// in Q15 (16384 = the thesis's 50%).
    UniformRandom {
        /// Repeat bias, Q15.
        repeat_bias_q15: u16,
    },
    /// Always this action.
    Fixed {
        /// Action index.
        action: u8,
    },
}

/// Which parameter a GetParameter asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ParameterId {
    /// Learner k's configuration.
    Learner(u8),
    /// The behaviour policy.
    BehaviourPolicy,
    /// The telemetry rate of the link the request came on.
    TelemetryRate,
    /// The host-link safety timeout.
    SafetyTimeout,
    /// Sensor k's calibration range.
    CalibrationRange(u8),
    /// The robot-bus silence threshold.
    BusSilence,
    /// How many demons of each kind the robot's horde holds now ([`Parameter::HordeShape`]).
    HordeShape,
    /// Demon k of the horde (control demons first, then prediction demons).
    Demon(u8),
    /// The most demons of each kind the board's pool holds ([`Parameter::HordeCapacity`]).
    HordeCapacity,
}

/// A parameter value (SetParameter, and the answer to GetParameter).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Parameter {
    /// Learner `learner`'s configuration.
    Learner {
        /// Learner index.
        learner: u8,
        /// Its configuration.
        config: LearnerConfig,
    },
    /// The behaviour policy.
    BehaviourPolicy(BehaviourPolicy),
    /// A StateDrop every `period_ticks` ticks on the link this arrives on (0 = none); see
    /// [`crate::link::DEFAULT_TELEMETRY_PERIOD_TICKS`].
    TelemetryRate {
        /// Ticks (10 ms) between drops.
        period_ticks: u16,
    },
    /// Stop the wheels after this much host-link silence (no signed message). Accepted in
    /// Idle only, within [`SAFETY_TIMEOUT_MS_RANGE`] (0 would disable the stop: refused).
    SafetyTimeout {
        /// Milliseconds of the robot's clock.
        ms: u16,
    },
    /// Sensor `sensor`'s calibrated range, used to normalize tile-coder inputs and rewards.
    CalibrationRange {
        /// Sensor index.
        sensor: u8,
        /// Raw minimum.
        min: i16,
        /// Raw maximum.
        max: i16,
    },
    /// Flag the robot bus as silent, pause learning and brake on its return, after this long
    /// without a TickMarker on the robot's own clock. Accepted in Idle only, within
    /// [`BUS_SILENCE_MS_RANGE`]. A bus peer that runs in lockstep (it sets
    /// [`crate::bus::TICK_FLAG_LOCKSTEP`]) holds its world while it is silent: its silence is
    /// flagged but stops nothing, so a slow simulator cannot change what a lockstep run learns.
    BusSilence {
        /// Milliseconds of the robot's clock.
        ms: u16,
    },
    /// The horde's make-up: `control` control demons then `prediction` prediction demons
    /// (Idle only, within [`Parameter::HordeCapacity`]). A new experiment: every weight is
    /// zeroed and a log epoch starts; demons past the old counts take [`DemonConfig`]'s
    /// defaults until a [`Parameter::Demon`] sets them. Refused with `UnknownParameter` by a
    /// firmware built with the fixed thesis bank.
    HordeShape {
        /// Control demons (Greedy-GQ(λ) on the thesis tile coder).
        control: u8,
        /// Prediction demons (TD(λ) or GQ(λ) on its one-action twin).
        prediction: u8,
    },
    /// Demon `demon`'s configuration (Idle only): a new experiment, as `HordeShape`. Demons
    /// `0..control` take a control role, the rest a prediction role.
    Demon {
        /// Demon index.
        demon: u8,
        /// Its configuration.
        config: DemonConfig,
    },
    /// Read-only: the board's pool, the most demons of each kind a `HordeShape` may ask for.
    HordeCapacity {
        /// Control demon slots.
        control: u8,
        /// Prediction demon slots.
        prediction: u8,
    },
}

/// What a demon of the horde does with its sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DemonRole {
    /// Control: Greedy-GQ(λ) maximizing the normalized reading.
    Maximize,
    /// Control: Greedy-GQ(λ) minimizing it (reward 1 − the normalized reading).
    Minimize,
    /// Prediction by TD(λ): the discounted sum of the normalized reading under the behaviour.
    PredictTd,
    /// Prediction by GQ(λ) on policy (GTD(λ), secondary step size α_w).
    PredictGq,
}

/// One demon's configuration. Step sizes travel before the division by the 6 active features,
/// which the robot applies, as for [`LearnerConfig`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemonConfig {
    /// Its role.
    pub role: DemonRole,
    /// The sensor it maximizes, minimizes or predicts.
    pub sensor: u8,
    /// Discount γ (a prediction's time scale), in [0, 1] (a prediction's below 1).
    pub gamma: f32,
    /// Trace decay λ in [0, 1].
    pub lambda: f32,
    /// Step size α_θ.
    pub alpha_theta: f32,
    /// Step size α_w (unused by `PredictTd`).
    pub alpha_w: f32,
    /// Trace kind.
    pub trace: TraceKind,
}

/// Which weight vector of a learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum WeightVector {
    /// The main weights θ.
    Theta,
    /// The secondary weights w.
    W,
}

/// A run of one learner's weights, starting at index `offset`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct WeightsChunk {
    /// Learner index.
    pub learner: u8,
    /// Which vector.
    pub vector: WeightVector,
    /// Index of the first weight in this chunk.
    pub offset: u32,
    /// Length of the whole vector, so the reader knows when it is done.
    pub total: u32,
    /// Fixed-point weights.
    #[serde(with = "seq32")]
    pub values: heapless::Vec<i32, WEIGHTS_CHUNK_MAX>,
}

/// A host request. Those that change robot state ([`Command::requires_signature`]) must be
/// signed; the others may be.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// Change mode. Answered with Ack or Nack.
    SetMode(Mode),
    /// Set a parameter. Answered with Ack or Nack.
    SetParameter(Parameter),
    /// Read a parameter. Answered with Parameter or Nack.
    GetParameter(ParameterId),
    /// Answered with Status.
    GetStatus,
    /// Answered with LearnerStatus or Nack.
    GetLearnerStatus {
        /// Learner index.
        learner: u8,
    },
    /// Answered with LogList.
    ListLogs,
    /// Answered with LogChunk or Nack. Resumable: ask again for any offset not yet received.
    ReadLog {
        /// Log index from LogList.
        log: u8,
        /// Byte offset in the log.
        offset: u32,
        /// Bytes wanted (at most [`LOG_CHUNK_MAX`] come back).
        len: u16,
    },
    /// Answered with Weights or Nack.
    ReadWeights {
        /// Learner index.
        learner: u8,
        /// Which vector.
        vector: WeightVector,
        /// Index of the first weight.
        offset: u32,
        /// Weights wanted (at most [`WEIGHTS_CHUNK_MAX`] come back).
        len: u16,
    },
    /// Write weights learned offline. Answered with Ack or Nack.
    WriteWeights(WeightsChunk),
}

impl Command {
    /// True for commands that change robot state: they are refused unless signed.
    pub fn requires_signature(&self) -> bool {
        matches!(
            self,
            Command::SetMode(_) | Command::SetParameter(_) | Command::WriteWeights(_)
        )
    }
}

/// A command with the host's id for it, which the Ack or Nack echoes.
///
/// Retries: a host that gets no answer sends the same request again, with the **same id**,
/// re-signed under a fresh counter (so replay protection never refuses it). The robot
/// remembers the ids of the last [`REMEMBERED_REQUESTS`] state-changing requests it decided in
/// the session, and answers a repeated id with the same Ack or Nack without applying the
/// command again: a retried command is never applied twice. Ids are per session (a new Hello
/// forgets them); a host gives every new command a new id (counting up from 1, say). Queries
/// are answered afresh on every retry (asking twice changes nothing).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Request {
    /// The host's id for this command, echoed by its Ack or Nack.
    pub id: u32,
    /// The command.
    pub command: Command,
}

/// State-changing requests whose answers the robot remembers per session (see [`Request`]).
pub const REMEMBERED_REQUESTS: usize = 8;

/// Host → robot, first message on a link.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    /// The host's [`crate::link::PROTOCOL_VERSION`].
    pub protocol_version: u8,
    /// The host software version.
    pub host_version: Version,
    /// The configuration hash the host expects, or `None` to accept any.
    pub expected_config_hash: Option<u32>,
    /// A fresh random nonce of the host for the session this Hello starts (see
    /// [`crate::auth`]): never reuse one.
    pub host_nonce: [u8; crate::auth::NONCE_LEN],
}

/// The robot's verdict on a Hello.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum HelloVerdict {
    /// Versions and configuration match; commands will be served.
    Accepted,
    /// The host speaks another protocol version: update the host or the firmware so they match.
    ProtocolMismatch,
    /// The robot runs another configuration than the host expects: re-provision it or point the
    /// host at the right configuration.
    ConfigMismatch,
}

/// Robot → host, the answer to Hello.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HelloAck {
    /// The robot's protocol version.
    pub protocol_version: u8,
    /// The firmware version.
    pub firmware_version: Version,
    /// Hash of the robot's configuration (learners, actions, features).
    pub config_hash: u32,
    /// Accepted, or why not.
    pub verdict: HelloVerdict,
    /// The robot's nonce for the session this Hello started, fresh for every session of every
    /// boot; with [`Hello::host_nonce`] it gives the session key (see [`crate::auth`]). All
    /// zero when the verdict is not Accepted (no session).
    pub robot_nonce: [u8; crate::auth::NONCE_LEN],
}

/// Why a command was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum NackReason {
    /// The command changes state and carries no tag: sign it.
    Unsigned,
    /// The tag does not match the message: wrong key, or the message was altered.
    BadTag,
    /// The counter is not above the last accepted one of this session: a replay (a host keeps
    /// counting up, or sends Hello for a new session).
    Replayed,
    /// The command needs the robot idle first.
    Busy,
    /// An index, a count or a range is out of bounds.
    InvalidArgument,
    /// The request exceeds what the firmware was compiled for.
    OutOfBudget,
    /// The robot is in a fault state; clear the cause first.
    Faulted,
    /// The firmware does not know this parameter.
    UnknownParameter,
    /// No accepted Hello on this link yet: send Hello first.
    NoHello,
    /// The requested log range no longer exists (overwritten) or does not exist yet.
    LogUnavailable,
}

/// Positive answer to a state-changing command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ack {
    /// Frame sequence number of the command.
    pub command_seq: u16,
    /// [`Request::id`] of the command (the same for every retry of it).
    pub request_id: u32,
}

/// Refusal of a command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Nack {
    /// Frame sequence number of the command.
    pub command_seq: u16,
    /// [`Request::id`] of the command (the same for every retry of it).
    pub request_id: u32,
    /// Why.
    pub reason: NackReason,
    /// Which argument, mode or fault it was; `None` when the reason says it all (an
    /// authentication refusal, no Hello yet).
    pub detail: Option<NackDetail>,
}

/// What exactly a Nack refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum NackDetail {
    /// The robot is in this mode, which the command cannot run in (Busy: send
    /// `SetMode(Idle)` first; or the command needs another mode).
    Mode(ModeKind),
    /// This argument is out of range or names something that does not exist.
    Argument(Argument),
    /// These [`fault`] bits are active; clear their cause first.
    Faults(u8),
}

/// The largest step size (α_θ, α_w) a learner takes: far above any that learns (the thesis
/// used 0.1 and 0.001), and below where the fixed-point products α·γ saturate (2²³). The robot
/// refuses a larger one with [`Argument::AlphaTheta`] or [`Argument::AlphaW`]; the host tool
/// checks the same bound.
pub const MAX_STEP_SIZE: f64 = 1.0e6;

/// An argument of a command, as a Nack names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Argument {
    /// A learner index (at most the bank's learners).
    Learner,
    /// An evaluation's step count (at least 1).
    Steps,
    /// An action index (below the action set's size).
    Action,
    /// A wheel command (each in -25..=25).
    WheelCommand,
    /// A learner's reward sensor (a sensor index below 46).
    RewardSensor,
    /// γ (in [0, 1]).
    Gamma,
    /// λ (in [0, 1]).
    Lambda,
    /// α_θ (in [0, [`MAX_STEP_SIZE`]]).
    AlphaTheta,
    /// α_w (in [0, [`MAX_STEP_SIZE`]]).
    AlphaW,
    /// A learner configuration the bank cannot build (its parameters are each valid).
    LearnerConfig,
    /// A sensor index (below 46).
    Sensor,
    /// A calibration range (min above max, or one the bank refuses).
    CalibrationRange,
    /// The behaviour policy's repeat bias (at most 32768 = 1.0).
    RepeatBias,
    /// [`Parameter::SafetyTimeout`] (within [`SAFETY_TIMEOUT_MS_RANGE`]).
    SafetyTimeout,
    /// [`Parameter::BusSilence`] (within [`BUS_SILENCE_MS_RANGE`]).
    BusSilence,
    /// A log index (from LogList).
    Log,
    /// A log byte offset (from LogList's start..end).
    LogOffset,
    /// A weight offset and length (within the vector's total), or a written chunk whose total
    /// is not the vector's length.
    WeightsRange,
    /// A demon index (below the horde's control + prediction demons), or a role of the wrong
    /// kind for its place.
    Demon,
    /// A horde shape past the board's pool ([`Parameter::HordeCapacity`]).
    HordeShape,
    /// A prediction demon whose γλ keeps more trace entries alive than its slot holds.
    DemonTrace,
}

/// The robot's status (answer to GetStatus).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Status {
    /// Mode.
    pub mode: ModeKind,
    /// Current tick.
    pub tick: u32,
    /// [`fault`] bits.
    pub faults: u8,
    /// Learners in the bank.
    pub learners: u8,
    /// Evaluation steps left (0 when not evaluating).
    pub evaluation_steps_left: u32,
    /// Telemetry period of this link, ticks.
    pub telemetry_period_ticks: u16,
    /// Safety timeout, ms.
    pub safety_timeout_ms: u16,
    /// Control messages refused as unsigned.
    pub refused_unsigned: u32,
    /// Control messages refused for a bad tag.
    pub refused_bad_tag: u32,
    /// Control messages refused as replays.
    pub refused_replayed: u32,
    /// Host-link frames that failed to decode.
    pub link_errors: u32,
    /// Robot-bus samples that were incomplete.
    pub bus_errors: u32,
    /// Safety stops because the host link was silent past the safety timeout.
    pub link_timeout_stops: u32,
    /// Safety stops because a motor controller reported a fault.
    pub motor_fault_stops: u32,
    /// State-changing commands refused (invalid, or refused by authentication).
    pub invalid_commands: u32,
    /// Sum of the evaluated learner's normalized reward over the steps done of the running or
    /// last evaluation, Q16 (65536 = 1.0).
    pub evaluation_reward_sum_q16: u64,
    /// Steps done of the running or last evaluation.
    pub evaluation_steps_done: u32,
    /// Robot-bus frames refused: unknown ids, wrong lengths, remote or extended frames.
    pub bus_frames_rejected: u32,
    /// SLCAN lines refused (answered with the bell): malformed, unknown or out of order.
    pub slcan_lines_refused: u32,
    /// Times the robot bus went silent past the bus-silence threshold.
    pub bus_silence_stops: u32,
    /// The bus-silence threshold, ms ([`Parameter::BusSilence`]).
    pub bus_silence_ms: u16,
}

/// One learner's progress.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LearnerStatus {
    /// Learner index.
    pub learner: u8,
    /// Updates done.
    pub steps: u32,
    /// Recent mean of |δ_t|, Q16 (65536 = 1.0).
    pub recent_abs_delta_q16: u32,
    /// Fixed-point saturations counted so far.
    pub saturations: u32,
    /// Entries in the sparse trace.
    pub trace_len: u16,
    /// CRC-32 of the weights, to compare with an offline replay without pulling them.
    pub weights_crc: u32,
}

/// One log the robot holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogInfo {
    /// Log index for ReadLog.
    pub log: u8,
    /// Bumped when the log restarts; a reader resumes only within one epoch.
    pub epoch: u16,
    /// Oldest byte offset still held.
    pub start: u32,
    /// One past the newest byte.
    pub end: u32,
    /// Bytes per record.
    pub record_len: u8,
    /// Bytes lost because the ring filled before they were pulled.
    pub overwritten: u32,
}

/// The logs the robot holds (answer to ListLogs).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogList {
    /// The logs.
    #[serde(with = "seq32")]
    pub logs: heapless::Vec<LogInfo, LOG_LIST_MAX>,
}

/// Bytes of a log (answer to ReadLog).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogChunk {
    /// Log index.
    pub log: u8,
    /// Epoch of the log these bytes belong to.
    pub epoch: u16,
    /// Byte offset of `data[0]`.
    pub offset: u32,
    /// The bytes.
    #[serde(with = "seq32")]
    pub data: heapless::Vec<u8, LOG_CHUNK_MAX>,
    /// CRC-32 (ISO-HDLC, as zlib.crc32) of `data` as stored on the robot, so a pull verifies
    /// the stored bytes end to end.
    pub crc: u32,
}

/// Sent by either side when it has nothing else to say: liveness information only. It is
/// unsigned, so it does NOT refresh the robot's host-link safety timeout (anyone on the radio
/// could send it); only messages with a valid tag do: a signed ControlDrop or any signed Command
/// (a signed GetStatus is the keep-alive).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// Sender's time since start, ms.
    pub uptime_ms: u32,
}

/// Kinds of error a side reports unprompted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorCode {
    /// A host-link frame failed to decode; `detail` is the count so far.
    LinkDecode,
    /// The robot bus delivered an incomplete sample; `detail` is the tick.
    BusSample,
    /// The safety logic stopped the wheels; `detail` is the [`fault`] bits.
    SafetyStop,
    /// A message arrived that this side does not serve; `detail` is its message id.
    Unexpected,
    /// Another host is connected to this port and keeps it; this connection is closed after
    /// this report. Close the other host's connection first. `detail` is 0.
    LinkBusy,
}

/// An unprompted error report.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorReport {
    /// What.
    pub code: ErrorCode,
    /// Code-specific detail.
    pub detail: u32,
}

/// Every host-link message. The variant index is the message id on the wire.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// 0: telemetry, robot → host, not signed.
    StateDrop(StateDrop),
    /// 1: wheel commands or an action, host → robot, signed.
    ControlDrop(Signed<ControlDrop>),
    /// 2: host → robot.
    Hello(Hello),
    /// 3: robot → host.
    HelloAck(HelloAck),
    /// 4: host → robot; signed when [`Command::requires_signature`].
    Command(Signed<Request>),
    /// 5: robot → host.
    Ack(Ack),
    /// 6: robot → host.
    Nack(Nack),
    /// 7: robot → host.
    Status(Status),
    /// 8: robot → host, answer to GetParameter.
    Parameter(Parameter),
    /// 9: robot → host.
    LearnerStatus(LearnerStatus),
    /// 10: robot → host.
    LogList(LogList),
    /// 11: robot → host.
    LogChunk(LogChunk),
    /// 12: robot → host, answer to ReadWeights.
    Weights(WeightsChunk),
    /// 13: either way.
    Heartbeat(Heartbeat),
    /// 14: either way.
    Error(ErrorReport),
}

/// Number of message ids; an id at or above it is unknown.
pub const MESSAGE_KINDS: u32 = 15;

impl Message {
    /// The message id on the wire.
    pub fn id(&self) -> u32 {
        match self {
            Message::StateDrop(_) => 0,
            Message::ControlDrop(_) => 1,
            Message::Hello(_) => 2,
            Message::HelloAck(_) => 3,
            Message::Command(_) => 4,
            Message::Ack(_) => 5,
            Message::Nack(_) => 6,
            Message::Status(_) => 7,
            Message::Parameter(_) => 8,
            Message::LearnerStatus(_) => 9,
            Message::LogList(_) => 10,
            Message::LogChunk(_) => 11,
            Message::Weights(_) => 12,
            Message::Heartbeat(_) => 13,
            Message::Error(_) => 14,
        }
    }
}

/// A host-link frame: a sequence number and a message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Per-sender sequence number, wrapping; a gap shows lost frames.
    pub seq: u16,
    /// The message.
    pub message: Message,
}

/// A bounded sequence on the wire: a varint length then the elements, as postcard writes a
/// sequence, but with the length read as a u32 on every target. postcard reads a sequence
/// length as a usize (10 varint bytes on a 64-bit host, 5 on the 32-bit firmware), so an
/// over-wide length would be refused with one error on the host and another on the robot; as a
/// u32 it is malformed everywhere, as the Python decoder has it. Valid frames are the same
/// bytes either way; human-readable formats (JSON) keep serde's plain sequence.
mod seq32 {
    use super::*;
    use serde::ser::SerializeTuple;

    pub fn serialize<S: Serializer, T: Serialize, const N: usize>(
        v: &heapless::Vec<T, N>,
        serializer: S,
    ) -> Result<S::Ok, S::Error> {
        if serializer.is_human_readable() {
            return v.serialize(serializer);
        }
        let mut t = serializer.serialize_tuple(v.len() + 1)?;
        t.serialize_element(&(v.len() as u32))?;
        for x in v {
            t.serialize_element(x)?;
        }
        t.end()
    }

    pub fn deserialize<'de, D: Deserializer<'de>, T: Deserialize<'de>, const N: usize>(
        deserializer: D,
    ) -> Result<heapless::Vec<T, N>, D::Error> {
        if deserializer.is_human_readable() {
            return heapless::Vec::deserialize(deserializer);
        }
        struct Seq<T, const N: usize>(core::marker::PhantomData<T>);
        impl<'de, T: Deserialize<'de>, const N: usize> Visitor<'de> for Seq<T, N> {
            type Value = heapless::Vec<T, N>;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                write!(f, "a u32 length of at most {N}, then that many elements")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let len: u32 = seq
                    .next_element()?
                    .ok_or_else(|| de::Error::invalid_length(0, &self))?;
                let len = len as usize;
                let mut out = heapless::Vec::new();
                // As heapless reads a sequence: each element is read, then refused if it is
                // past the bound, so input that ends first is truncated, not malformed.
                for i in 0..len {
                    let x = seq
                        .next_element()?
                        .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                    if out.push(x).is_err() {
                        return Err(de::Error::invalid_length(len, &self));
                    }
                }
                Ok(out)
            }
        }
        // The length and at most N + 1 elements are read.
        deserializer.deserialize_tuple(N + 2, Seq::<T, N>(core::marker::PhantomData))
    }
}
