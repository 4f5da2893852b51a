//! The host link as the robot serves it: COBS + postcard + CRC-32 frames over an embedded-io
//! byte stream (the QEMU board's UART0, the native build's TCP port). It answers Hello,
//! commands (Ack or Nack with a reason), parameter, status, log and weights reads, obeys signed
//! ControlDrops, and streams StateDrops at the telemetry rate.
//!
//! The host-link watchdog is refreshed only by messages that passed the verifier with a valid
//! tag (a signed ControlDrop, or any signed Command: a signed GetStatus is the keep-alive).
//! Unsigned Heartbeats and queries are answered but do not count as the host being there:
//! anyone on the radio can send those, and must not keep a robot whose host is gone moving.
//!
//! Safety: a command refused for its signature (unsigned, bad tag, replayed) or for invalid
//! arguments of a state-changing command stops the wheels until the next valid signed command.
//! Frames that do not decode are counted and reported with `Error(LinkDecode)`: they carry no
//! sequence number a Nack could name.

use critter_protocol::auth::{Key, Verifier};
use critter_protocol::link::{
    encode_frame, hello_verdict, FrameDecoder, LinkError, CRC32, MAX_WIRE_FRAME, PROTOCOL_VERSION,
};
use critter_protocol::messages::Argument;
use critter_protocol::messages::{
    fault, Ack, Algorithm as WireAlgorithm, BehaviourPolicy as WireBehaviour, Command, ControlDrop,
    ErrorCode, ErrorReport, Frame, HelloAck, HelloVerdict, LearnerConfig as WireLearnerConfig,
    LearnerStatus, LogChunk, LogInfo, LogList, Message, Mode as WireMode, ModeKind, Nack,
    NackDetail, NackReason, Parameter, ParameterId, RawSensors, Signed, StateDrop, Status,
    TraceKind as WireTrace, Version, WeightVector, WeightsChunk, LOG_CHUNK_MAX, NO_ACTION,
    WEIGHTS_CHUNK_MAX,
};
use critter_protocol::sensors::SENSOR_COUNT;
use embedded_io::{Read, ReadReady, Write};

use crate::bank::{LearnerBank, LearnerParams};
use crate::behaviour::PROB_ONE_Q15;
use crate::robot::{CommandError, Mode, Robot, Snapshot};
use crate::safety::{
    FAULT_BAD_COMMAND, FAULT_BUS_QUIET, FAULT_BUS_SILENCE, FAULT_HOST_SILENCE, FAULT_MOTOR_FLAGGED,
    FAULT_MOTOR_STATUS_MISSING, FAULT_SAMPLE_INCOMPLETE, STOP_FLAGS,
};
use crate::step_log::{LogReadError, CHUNK_BYTES};
use critter_learn::{LearnerKind, TraceKind};

/// The firmware's version, reported in HelloAck.
pub const FIRMWARE_VERSION: Version = Version {
    major: 0,
    minor: 1,
    patch: 0,
};

/// Counters of the host link.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HostCounters {
    pub frames_in: u32,
    pub frames_out: u32,
    /// Runs of undecodable input (each reported once).
    pub link_errors: u32,
    pub nacks: u32,
    /// State-changing commands refused for their signature or their arguments.
    pub invalid_commands: u32,
    /// Messages a robot does not serve (a StateDrop sent to it, say).
    pub unexpected: u32,
    pub state_drops: u32,
}

/// The robot's end of the host link.
pub struct HostPort {
    decoder: FrameDecoder,
    verifier: Verifier,
    tx_seq: u16,
    hello_accepted: bool,
    pub counters: HostCounters,
    reported_saturations: u64,
    reported_refusals: u32,
    /// A StateDrop every this many ticks (0: none); see [`Parameter::TelemetryRate`].
    telemetry_period_ticks: u16,
    ticks_since_drop: u32,
    last_drop_ms: u64,
}

/// A refusal as a Nack carries it: the reason, and which mode, argument or faults.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Refusal {
    reason: NackReason,
    detail: Option<NackDetail>,
}

impl Refusal {
    const fn plain(reason: NackReason) -> Self {
        Self {
            reason,
            detail: None,
        }
    }

    const fn argument(reason: NackReason, argument: Argument) -> Self {
        Self {
            reason,
            detail: Some(NackDetail::Argument(argument)),
        }
    }

    /// Whether the command was wrong in itself (the wheels stop if it changes state).
    fn is_invalid(&self) -> bool {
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
        }
    }
}

fn wire_mode(mode: Mode) -> ModeKind {
    match mode {
        Mode::Idle => ModeKind::Idle,
        Mode::Calibrating => ModeKind::Calibrating,
        Mode::Learning => ModeKind::Learning,
        Mode::Evaluating => ModeKind::Evaluating,
    }
}

/// The [`fault`] bits of the active [`crate::safety`] flags.
fn wire_fault_bits(active: u16) -> u8 {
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
fn params_from_wire(c: &WireLearnerConfig) -> LearnerParams {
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
        trace: match c.trace {
            WireTrace::Accumulating => TraceKind::Accumulating,
            WireTrace::Replacing => TraceKind::Replacing,
        },
    }
}

fn params_to_wire(p: &LearnerParams) -> WireLearnerConfig {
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
        trace: match p.trace {
            TraceKind::Replacing => WireTrace::Replacing,
            TraceKind::Accumulating => WireTrace::Accumulating,
        },
    }
}

impl HostPort {
    /// A host port that verifies signed control with `key`.
    pub fn new(key: Key) -> Self {
        Self {
            decoder: FrameDecoder::new(),
            verifier: Verifier::new(key),
            tx_seq: 0,
            hello_accepted: false,
            counters: HostCounters::default(),
            reported_saturations: 0,
            reported_refusals: 0,
            telemetry_period_ticks: critter_protocol::link::DEFAULT_TELEMETRY_PERIOD_TICKS,
            ticks_since_drop: 0,
            last_drop_ms: 0,
        }
    }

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
        if period == 0 || ticks == 0 || !self.hello_accepted {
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
        if period == 0 || !silent || !due || !self.hello_accepted {
            return Ok(());
        }
        self.send_state_drop(io, &robot.snapshot(), now_ms)
    }

    /// Forgets the Hello (a new peer connected).
    pub fn reset_session(&mut self) {
        self.hello_accepted = false;
        self.decoder = FrameDecoder::new();
    }

    /// Takes the bytes that are ready (at most `budget`) and answers every complete frame.
    pub fn poll<IO: Read + ReadReady + Write, B: LearnerBank>(
        &mut self,
        io: &mut IO,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
        budget: usize,
    ) -> Result<usize, IO::Error> {
        let mut taken = 0;
        let mut buf = [0u8; 64];
        while taken < budget && io.read_ready()? {
            let n = io.read(&mut buf)?;
            if n == 0 {
                break;
            }
            taken += n;
            for &byte in &buf[..n] {
                match self.decoder.push(byte) {
                    None => {}
                    Some(Ok(frame)) => {
                        self.counters.frames_in = self.counters.frames_in.wrapping_add(1);
                        if let Some(reply) = self.handle(frame, robot, now_ms) {
                            self.send(io, reply)?;
                        }
                    }
                    Some(Err(error)) => {
                        self.counters.link_errors = self.counters.link_errors.wrapping_add(1);
                        let _: LinkError = error;
                        let report = ErrorReport {
                            code: ErrorCode::LinkDecode,
                            detail: self.counters.link_errors,
                        };
                        self.send(io, Message::Error(report))?;
                    }
                }
            }
        }
        Ok(taken)
    }

    /// Sends one message in a frame with the next sequence number.
    pub fn send<IO: Write>(&mut self, io: &mut IO, message: Message) -> Result<(), IO::Error> {
        let frame = Frame {
            seq: self.tx_seq,
            message,
        };
        self.tx_seq = self.tx_seq.wrapping_add(1);
        let mut wire = [0u8; MAX_WIRE_FRAME];
        // Every message type is bounded to fit MAX_WIRE_FRAME (a protocol test checks it), so
        // an encode error is a bug in a bound; the frame is dropped rather than sent broken.
        if let Ok(n) = encode_frame(&frame, &mut wire) {
            self.counters.frames_out = self.counters.frames_out.wrapping_add(1);
            io.write_all(&wire[..n])?;
            io.flush()?;
        }
        Ok(())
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
        self.send(io, Message::StateDrop(drop))
    }

    /// The [`fault`] bits now: active safety stops, plus saturations and refusals since the
    /// last report, the log losing data, and a silent robot bus.
    fn fault_bits(&mut self, now: &Snapshot) -> u8 {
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

    fn nack<B: LearnerBank>(
        &mut self,
        robot: &mut Robot<'_, B>,
        seq: u16,
        refusal: Refusal,
        stops: bool,
    ) -> Message {
        self.counters.nacks = self.counters.nacks.wrapping_add(1);
        if stops {
            self.counters.invalid_commands = self.counters.invalid_commands.wrapping_add(1);
            robot.on_bad_command();
        }
        Message::Nack(Nack {
            command_seq: seq,
            reason: refusal.reason,
            detail: refusal.detail,
        })
    }

    fn handle<B: LearnerBank>(
        &mut self,
        frame: Frame,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
    ) -> Option<Message> {
        let seq = frame.seq;
        match frame.message {
            Message::Hello(hello) => {
                let config_hash = robot.bank.config_hash();
                let verdict = hello_verdict(&hello, config_hash);
                self.hello_accepted = verdict == HelloVerdict::Accepted;
                Some(Message::HelloAck(HelloAck {
                    protocol_version: PROTOCOL_VERSION,
                    firmware_version: FIRMWARE_VERSION,
                    config_hash,
                    verdict,
                    last_counter: self.verifier.last_counter(),
                }))
            }
            Message::Heartbeat(_) => None,
            Message::Command(signed) => Some(self.command(seq, signed, robot, now_ms)),
            Message::ControlDrop(signed) => self.control(seq, signed, robot, now_ms),
            other => {
                self.counters.unexpected = self.counters.unexpected.wrapping_add(1);
                Some(Message::Error(ErrorReport {
                    code: ErrorCode::Unexpected,
                    detail: other.id(),
                }))
            }
        }
    }

    fn control<B: LearnerBank>(
        &mut self,
        seq: u16,
        signed: Signed<ControlDrop>,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
    ) -> Option<Message> {
        if !self.hello_accepted {
            return Some(self.nack(robot, seq, Refusal::plain(NackReason::NoHello), false));
        }
        if let Err(e) = self.verifier.verify_control(&signed) {
            return Some(self.nack(robot, seq, Refusal::plain(e.into()), true));
        }
        robot.on_valid_command();
        robot.on_authenticated_frame(now_ms);
        let result = match signed.body {
            ControlDrop::Wheels(w) => robot.control_wheels(w),
            ControlDrop::Action(a) => robot.control_action(a),
        };
        match result {
            // Drops stream at up to 100 Hz: only refusals are answered.
            Ok(()) => None,
            Err(e) => {
                let stops = matches!(e, CommandError::InvalidArgument(_));
                Some(self.nack(robot, seq, e.into(), stops))
            }
        }
    }

    fn command<B: LearnerBank>(
        &mut self,
        seq: u16,
        signed: Signed<Command>,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
    ) -> Message {
        if !self.hello_accepted {
            return self.nack(robot, seq, Refusal::plain(NackReason::NoHello), false);
        }
        let changes_state = signed.body.requires_signature();
        if let Err(e) = self.verifier.verify_command(&signed) {
            return self.nack(robot, seq, Refusal::plain(e.into()), true);
        }
        if signed.tag.is_some() {
            // Passed the verifier with a valid tag: the host is there (a signed query such
            // as GetStatus is the keep-alive).
            robot.on_authenticated_frame(now_ms);
        }
        if changes_state {
            robot.on_valid_command();
        }
        let ack = Message::Ack(Ack { command_seq: seq });
        let result: Result<Message, Refusal> = match signed.body {
            Command::SetMode(mode) => {
                let r = match mode {
                    WireMode::Idle => {
                        robot.idle();
                        Ok(())
                    }
                    WireMode::Stop => {
                        robot.stop();
                        Ok(())
                    }
                    WireMode::Calibrate => robot.start_calibration(),
                    WireMode::Learn => robot.start_learning(),
                    WireMode::Evaluate { learner, steps } => {
                        robot.start_evaluation(usize::from(learner), steps)
                    }
                };
                r.map(|()| ack).map_err(Refusal::from)
            }
            Command::SetParameter(p) => self
                .set_parameter(robot, p)
                .map(|()| ack)
                .map_err(Refusal::from),
            Command::GetParameter(id) => self.get_parameter(robot, id).map(Message::Parameter),
            Command::GetStatus => Ok(Message::Status(self.status(robot))),
            Command::GetLearnerStatus { learner } => {
                let k = usize::from(learner);
                if k >= robot.bank.learners() {
                    Err(Refusal::argument(
                        NackReason::InvalidArgument,
                        Argument::Learner,
                    ))
                } else {
                    let h = robot.bank.status(k);
                    Ok(Message::LearnerStatus(LearnerStatus {
                        learner,
                        steps: h.updates.min(u64::from(u32::MAX)) as u32,
                        recent_abs_delta_q16: h.recent_abs_delta_q16,
                        saturations: h.saturations.min(u64::from(u32::MAX)) as u32,
                        trace_len: h.trace_len.min(u32::from(u16::MAX)) as u16,
                        weights_crc: robot.bank.weights_crc(k),
                    }))
                }
            }
            Command::ListLogs => {
                let info = robot.log.info();
                let mut logs = heapless::Vec::new();
                let _ = logs.push(LogInfo {
                    log: 0,
                    epoch: info.epoch,
                    start: info.first_seq * CHUNK_BYTES as u32,
                    end: info.next_seq * CHUNK_BYTES as u32,
                    record_len: info.record_len,
                    overwritten: info.overwritten_chunks.saturating_mul(CHUNK_BYTES as u32),
                });
                Ok(Message::LogList(LogList { logs }))
            }
            Command::ReadLog { log, offset, len } => read_log(robot, log, offset, len),
            Command::ReadWeights {
                learner,
                vector,
                offset,
                len,
            } => read_weights(robot, learner, vector, offset, len),
            Command::WriteWeights(chunk) => {
                let half = robot.bank.weights_len() / 2;
                let base = match chunk.vector {
                    WeightVector::Theta => 0,
                    WeightVector::W => half,
                };
                let end = (chunk.offset as usize).saturating_add(chunk.values.len());
                if end > half {
                    Err(Refusal::argument(
                        NackReason::InvalidArgument,
                        Argument::WeightsRange,
                    ))
                } else {
                    robot
                        .write_weights(
                            usize::from(chunk.learner),
                            base + chunk.offset as usize,
                            &chunk.values,
                        )
                        .map(|()| ack)
                        .map_err(Refusal::from)
                }
            }
        };
        match result {
            Ok(reply) => reply,
            Err(refusal) => {
                let stops = changes_state && refusal.is_invalid();
                self.nack(robot, seq, refusal, stops)
            }
        }
    }

    fn set_parameter<B: LearnerBank>(
        &mut self,
        robot: &mut Robot<'_, B>,
        p: Parameter,
    ) -> Result<(), CommandError> {
        match p {
            Parameter::Learner { learner, config } => {
                robot.set_learner_params(usize::from(learner), params_from_wire(&config))
            }
            Parameter::BehaviourPolicy(WireBehaviour::UniformRandom { repeat_bias_q15 }) => {
                let seed = robot.config().seed;
                robot.set_behaviour(seed, u32::from(repeat_bias_q15))?;
                robot.set_fixed_behaviour(None)
            }
            Parameter::BehaviourPolicy(WireBehaviour::Fixed { action }) => {
                robot.set_fixed_behaviour(Some(action))
            }
            Parameter::TelemetryRate { period_ticks } => {
                // Any mode: it changes only what the host hears.
                self.telemetry_period_ticks = period_ticks;
                self.ticks_since_drop = 0;
                Ok(())
            }
            Parameter::SafetyTimeout { ms } => robot.set_host_timeout(ms),
            Parameter::BusSilence { ms } => robot.set_bus_silence(ms),
            Parameter::CalibrationRange { sensor, min, max } => {
                if usize::from(sensor) >= SENSOR_COUNT {
                    return Err(CommandError::InvalidArgument(Argument::Sensor));
                }
                if min > max {
                    return Err(CommandError::InvalidArgument(Argument::CalibrationRange));
                }
                let mut ranges = *robot.ranges();
                ranges.min[usize::from(sensor)] = min;
                ranges.max[usize::from(sensor)] = max;
                robot.set_ranges(ranges)
            }
        }
    }

    fn status<B: LearnerBank>(&mut self, robot: &Robot<'_, B>) -> Status {
        let r = self.verifier.refusals();
        let c = robot.config();
        let now = robot.snapshot();
        Status {
            mode: mode_kind(&now),
            tick: robot.last_tick(),
            faults: self.fault_bits(&now),
            learners: robot.bank.learners() as u8,
            evaluation_steps_left: robot
                .evaluation()
                .filter(|e| !e.finished)
                .map(|e| e.steps - e.steps_done)
                .unwrap_or(0),
            telemetry_period_ticks: self.telemetry_period_ticks,
            safety_timeout_ms: c.safety.host_timeout_ms.min(u32::from(u16::MAX)) as u16,
            refused_unsigned: r.unsigned,
            refused_bad_tag: r.bad_tag,
            refused_replayed: r.replayed,
            link_errors: self.counters.link_errors,
            bus_errors: robot.counters().assembly_errors,
            link_timeout_stops: robot.safety.counters.host_silence_stops,
            motor_fault_stops: robot
                .safety
                .counters
                .motor_fault_stops
                .saturating_add(robot.safety.counters.motor_status_missing_stops),
            invalid_commands: self.counters.invalid_commands,
            evaluation_reward_sum_q16: robot.evaluation().map_or(0, |e| e.reward_sum_q16),
            evaluation_steps_done: robot.evaluation().map_or(0, |e| e.steps_done),
            bus_frames_rejected: robot.counters().frames_rejected,
            slcan_lines_refused: robot.counters().lines_refused,
            bus_silence_stops: robot.safety.counters.bus_silence_stops,
            bus_silence_ms: c.safety.bus_silence_ms.min(u32::from(u16::MAX)) as u16,
        }
    }
}

/// The mode the host sees: Stopped while braked by command or by a safety stop.
fn mode_kind(now: &Snapshot) -> ModeKind {
    if now.stopped || now.safety_flags & STOP_FLAGS != 0 {
        return ModeKind::Stopped;
    }
    wire_mode(now.mode)
}

impl HostPort {
    fn get_parameter<B: LearnerBank>(
        &self,
        robot: &Robot<'_, B>,
        id: ParameterId,
    ) -> Result<Parameter, Refusal> {
        let c = robot.config();
        match id {
            ParameterId::Learner(k) => robot
                .bank
                .learner_params(usize::from(k))
                .map(|p| Parameter::Learner {
                    learner: k,
                    config: params_to_wire(&p),
                })
                .ok_or(Refusal::argument(
                    NackReason::InvalidArgument,
                    Argument::Learner,
                )),
            ParameterId::BehaviourPolicy => {
                Ok(Parameter::BehaviourPolicy(match robot.fixed_behaviour() {
                    Some(action) => WireBehaviour::Fixed { action },
                    None => WireBehaviour::UniformRandom {
                        repeat_bias_q15: c.repeat_bias_q15.min(PROB_ONE_Q15) as u16,
                    },
                }))
            }
            ParameterId::TelemetryRate => Ok(Parameter::TelemetryRate {
                period_ticks: self.telemetry_period_ticks,
            }),
            ParameterId::BusSilence => Ok(Parameter::BusSilence {
                ms: c.safety.bus_silence_ms.min(u32::from(u16::MAX)) as u16,
            }),
            ParameterId::SafetyTimeout => Ok(Parameter::SafetyTimeout {
                ms: c.safety.host_timeout_ms.min(u32::from(u16::MAX)) as u16,
            }),
            ParameterId::CalibrationRange(s) if usize::from(s) < SENSOR_COUNT => {
                let r = robot.ranges();
                Ok(Parameter::CalibrationRange {
                    sensor: s,
                    min: r.min[usize::from(s)],
                    max: r.max[usize::from(s)],
                })
            }
            ParameterId::CalibrationRange(_) => Err(Refusal::argument(
                NackReason::InvalidArgument,
                Argument::Sensor,
            )),
        }
    }
}

fn read_log<B: LearnerBank>(
    robot: &mut Robot<'_, B>,
    log: u8,
    offset: u32,
    len: u16,
) -> Result<Message, Refusal> {
    if log != 0 {
        return Err(Refusal::argument(
            NackReason::InvalidArgument,
            Argument::Log,
        ));
    }
    let epoch = robot.log.epoch();
    let mut data = [0u8; LOG_CHUNK_MAX];
    let want = usize::from(len).clamp(1, LOG_CHUNK_MAX);
    let n = robot
        .log
        .read_bytes(offset, &mut data[..want])
        .map_err(|e| match e {
            LogReadError::Overwritten | LogReadError::NotYetWritten | LogReadError::Corrupt => {
                Refusal::argument(NackReason::LogUnavailable, Argument::LogOffset)
            }
        })?;
    let bytes = heapless::Vec::from_slice(&data[..n])
        .map_err(|_| Refusal::plain(NackReason::OutOfBudget))?;
    Ok(Message::LogChunk(LogChunk {
        log,
        epoch,
        offset,
        crc: CRC32.checksum(&data[..n]),
        data: bytes,
    }))
}

fn read_weights<B: LearnerBank>(
    robot: &Robot<'_, B>,
    learner: u8,
    vector: WeightVector,
    offset: u32,
    len: u16,
) -> Result<Message, Refusal> {
    let k = usize::from(learner);
    let half = robot.bank.weights_len() / 2;
    if k >= robot.bank.learners() {
        return Err(Refusal::argument(
            NackReason::InvalidArgument,
            Argument::Learner,
        ));
    }
    if offset as usize >= half {
        return Err(Refusal::argument(
            NackReason::InvalidArgument,
            Argument::WeightsRange,
        ));
    }
    let base = match vector {
        WeightVector::Theta => 0,
        WeightVector::W => half,
    };
    let want = usize::from(len)
        .clamp(1, WEIGHTS_CHUNK_MAX)
        .min(half - offset as usize);
    let mut values = [0i32; WEIGHTS_CHUNK_MAX];
    let n = robot
        .bank
        .read_weights(k, base + offset as usize, &mut values[..want]);
    Ok(Message::Weights(WeightsChunk {
        learner,
        vector,
        offset,
        total: half as u32,
        values: heapless::Vec::from_slice(&values[..n])
            .map_err(|_| Refusal::plain(NackReason::OutOfBudget))?,
    }))
}
