//! What each command does: mode changes, parameters, status, log and weights reads,
//! ControlDrops, and the Nack that names what was wrong.

use critter_protocol::link::CRC32;
use critter_protocol::messages::Argument;
use critter_protocol::messages::{
    Ack, BehaviourPolicy as WireBehaviour, Command, ControlDrop, LearnerStatus, LogChunk, LogInfo,
    LogList, Message, Mode as WireMode, Nack, NackReason, Parameter, ParameterId, Request, Signed,
    Status, WeightVector, WeightsChunk, LOG_CHUNK_MAX, WEIGHTS_CHUNK_MAX,
};
use critter_protocol::sensors::SENSOR_COUNT;

use crate::bank::LearnerBank;
use crate::behaviour::PROB_ONE_Q15;
use crate::robot::{CommandError, Robot};
use crate::step_log::{LogReadError, CHUNK_BYTES};

use super::conversion::{params_from_wire, params_to_wire, Refusal};
use super::telemetry::mode_kind;
use super::HostPort;

impl HostPort {
    pub(super) fn nack<B: LearnerBank>(
        &mut self,
        robot: &mut Robot<'_, B>,
        (seq, request_id): (u16, u32),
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
            request_id,
            reason: refusal.reason,
            detail: refusal.detail,
        })
    }

    pub(super) fn control<B: LearnerBank>(
        &mut self,
        seq: u16,
        signed: Signed<ControlDrop>,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
    ) -> Option<Message> {
        if !self.verifier.in_session() {
            return Some(self.nack(robot, (seq, 0), Refusal::plain(NackReason::NoHello), false));
        }
        if let Err(e) = self.verifier.verify_control(&signed) {
            return Some(self.nack(robot, (seq, 0), Refusal::plain(e.into()), true));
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
                Some(self.nack(robot, (seq, 0), e.into(), stops))
            }
        }
    }

    pub(super) fn command<B: LearnerBank>(
        &mut self,
        seq: u16,
        signed: Signed<Request>,
        robot: &mut Robot<'_, B>,
        now_ms: u64,
    ) -> Message {
        let ids = (seq, signed.body.id);
        if !self.verifier.in_session() {
            return self.nack(robot, ids, Refusal::plain(NackReason::NoHello), false);
        }
        let changes_state = signed.body.command.requires_signature();
        if let Err(e) = self.verifier.verify_command(&signed) {
            return self.nack(robot, ids, Refusal::plain(e.into()), true);
        }
        if signed.tag.is_some() {
            // Passed the verifier with a valid tag: the host is there (a signed query such
            // as GetStatus is the keep-alive).
            robot.on_authenticated_frame(now_ms);
        }
        if changes_state {
            robot.on_valid_command();
        }
        let ack = Message::Ack(Ack {
            command_seq: seq,
            request_id: ids.1,
        });
        // A retry of a state-changing request decided before in this session: the same
        // answer again, the command not applied a second time.
        let recalled = self.verifier.recall(ids.1).filter(|_| changes_state);
        let result: Result<Message, Refusal> = match signed.body.command {
            // (the remembered answer, without applying the command again)
            _ if recalled.is_some() => recalled
                .unwrap_or(Ok(()))
                .map(|()| ack)
                .map_err(Refusal::plain),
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
                    WireMode::LearnFor { decisions } => robot.start_learning_for(decisions),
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
                let half = robot.bank.learner_weights_len(usize::from(chunk.learner)) / 2;
                let base = match chunk.vector {
                    WeightVector::Theta => 0,
                    WeightVector::W => half,
                };
                let end = (chunk.offset as usize).saturating_add(chunk.values.len());
                // `total` is the whole vector's length, as a read gives it: a writer that
                // thinks the learner has another size is refused before any weight changes.
                if end > half || chunk.total as usize != half {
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
        if changes_state && recalled.is_none() {
            self.verifier
                .remember(ids.1, result.as_ref().map(|_| ()).map_err(|r| r.reason));
        }
        match result {
            Ok(reply) => reply,
            Err(refusal) => {
                let stops = changes_state && refusal.is_invalid();
                self.nack(robot, ids, refusal, stops)
            }
        }
    }

    pub(super) fn set_parameter<B: LearnerBank>(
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
            Parameter::HordeShape {
                control,
                prediction,
            } => robot.set_horde_shape(usize::from(control), usize::from(prediction)),
            Parameter::Demon { demon, config } => robot.set_demon(usize::from(demon), config),
            // Read-only: the board's pool is compiled in.
            Parameter::HordeCapacity { .. } => Err(CommandError::Unsupported),
        }
    }

    pub(super) fn status<B: LearnerBank>(&mut self, robot: &Robot<'_, B>) -> Status {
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

impl HostPort {
    pub(super) fn get_parameter<B: LearnerBank>(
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
            ParameterId::HordeShape => match robot.bank.horde_shape() {
                Some((control, prediction)) => Ok(Parameter::HordeShape {
                    control: control as u8,
                    prediction: prediction as u8,
                }),
                None => Err(Refusal::plain(NackReason::UnknownParameter)),
            },
            ParameterId::HordeCapacity => match robot.bank.horde_capacity() {
                Some((control, prediction)) => Ok(Parameter::HordeCapacity {
                    control: control.min(255) as u8,
                    prediction: prediction.min(255) as u8,
                }),
                None => Err(Refusal::plain(NackReason::UnknownParameter)),
            },
            ParameterId::Demon(k) => {
                match (robot.bank.horde_shape(), robot.bank.demon(usize::from(k))) {
                    (None, _) => Err(Refusal::plain(NackReason::UnknownParameter)),
                    (Some(_), Some(config)) => Ok(Parameter::Demon { demon: k, config }),
                    (Some(_), None) => Err(Refusal::argument(
                        NackReason::InvalidArgument,
                        Argument::Demon,
                    )),
                }
            }
        }
    }
}

pub(super) fn read_log<B: LearnerBank>(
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

pub(super) fn read_weights<B: LearnerBank>(
    robot: &Robot<'_, B>,
    learner: u8,
    vector: WeightVector,
    offset: u32,
    len: u16,
) -> Result<Message, Refusal> {
    let k = usize::from(learner);
    let half = robot.bank.learner_weights_len(k) / 2;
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
