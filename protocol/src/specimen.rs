//! One typical and one largest value of every host-link message: the golden vectors, the size
//! table, the benchmarks and the fuzzer's seeds are all made from these.

use crate::messages::*;
use crate::sensors::SENSOR_COUNT;

/// Number of specimens in [`typical`].
pub const TYPICAL_COUNT: usize = 47;
/// Number of specimens in [`largest`].
pub const LARGEST_COUNT: usize = MESSAGE_KINDS as usize;

fn vec_of<T: Clone, const N: usize>(items: &[T]) -> heapless::Vec<T, N> {
    let mut v = heapless::Vec::new();
    for item in items.iter().take(N) {
        // take(N) keeps this within capacity.
        let _ = v.push(item.clone());
    }
    v
}

/// Raw sensors as a Critterbot reports them: temperatures near 15000 (appendix A), small
/// signed accelerations, and so on. Deterministic.
pub fn typical_sensors() -> RawSensors {
    let mut s = [0i16; SENSOR_COUNT];
    for (i, v) in s.iter_mut().enumerate() {
        *v = match i {
            0..=2 => [-12, 0, 17][i],
            3..=5 => 14592 + 101 * i as i16,
            6..=8 => 220 + 3 * i as i16,
            9 => -345,
            10..=12 => [-40, 25, 1000][i - 10],
            13..=15 => [-2048, 512, -100][i - 13],
            16..=25 => 80 + 37 * (i as i16 - 16),
            26..=29 => 600 + 11 * (i as i16 - 26),
            30..=37 => 9 * (i as i16 - 30),
            _ => 15101 - 13 * (i as i16 - 38),
        };
    }
    RawSensors(s)
}

fn learner_config() -> LearnerConfig {
    LearnerConfig {
        algorithm: Algorithm::GreedyGq,
        reward_sensor: 16,
        gamma: 0.9,
        lambda: 0.4,
        alpha_theta: 0.1 / 4.0,
        alpha_w: 0.001,
        trace: TraceKind::Replacing,
    }
}

fn signed<T>(counter: u64, body: T, tag_byte: Option<u8>) -> Signed<T> {
    // Specimen tags are fixed bytes: the framing does not care whether they verify. The
    // signing vectors (tests and `protocol-vectors`) compute real tags with a test key.
    Signed {
        counter,
        body,
        tag: tag_byte.map(|b| [b; TAG_LEN]),
    }
}

fn request(counter: u64, command: Command, tag_byte: Option<u8>) -> Signed<Request> {
    // The id a host would give: one per command, here derived from the counter.
    let id = 7000 + counter as u32;
    signed(counter, Request { id, command }, tag_byte)
}

/// Typical values of every message kind and of most enum variants.
pub fn typical() -> [(&'static str, Frame); TYPICAL_COUNT] {
    let f = |seq: u16, message: Message| Frame { seq, message };
    [
        (
            "state_drop",
            f(
                1,
                Message::StateDrop(StateDrop {
                    tick: 123_456,
                    time_ms: 1_234_560,
                    sensors: typical_sensors(),
                    wheel_commands: [21, -21, 0],
                    action: 1,
                    mode: ModeKind::Learning,
                    faults: 0,
                }),
            ),
        ),
        (
            "control_drop_wheels",
            f(
                2,
                Message::ControlDrop(signed(7, ControlDrop::Wheels([-25, 0, 25]), Some(0xA5))),
            ),
        ),
        (
            "control_drop_action",
            f(
                3,
                Message::ControlDrop(signed(8, ControlDrop::Action(2), Some(0x5A))),
            ),
        ),
        (
            "hello",
            f(
                0,
                Message::Hello(Hello {
                    protocol_version: crate::link::PROTOCOL_VERSION,
                    host_version: Version {
                        major: 0,
                        minor: 1,
                        patch: 0,
                    },
                    expected_config_hash: Some(0xC0FF_EE11),
                    host_nonce: [0xA5; crate::auth::NONCE_LEN],
                }),
            ),
        ),
        (
            "hello_ack",
            f(
                0,
                Message::HelloAck(HelloAck {
                    protocol_version: crate::link::PROTOCOL_VERSION,
                    firmware_version: Version {
                        major: 0,
                        minor: 1,
                        patch: 3,
                    },
                    config_hash: 0xC0FF_EE11,
                    verdict: HelloVerdict::Accepted,
                    robot_nonce: *b"critter-robot-16",
                }),
            ),
        ),
        (
            "hello_ack_config_mismatch",
            f(
                0,
                Message::HelloAck(HelloAck {
                    protocol_version: crate::link::PROTOCOL_VERSION,
                    firmware_version: Version {
                        major: 0,
                        minor: 1,
                        patch: 3,
                    },
                    config_hash: 0x1234_5678,
                    verdict: HelloVerdict::ConfigMismatch,
                    robot_nonce: [0; crate::auth::NONCE_LEN],
                }),
            ),
        ),
        (
            "command_set_mode_learn",
            f(
                10,
                Message::Command(request(42, Command::SetMode(Mode::Learn), Some(1))),
            ),
        ),
        (
            "command_set_mode_evaluate",
            f(
                11,
                Message::Command(request(
                    43,
                    Command::SetMode(Mode::Evaluate {
                        learner: 3,
                        steps: 250,
                    }),
                    Some(2),
                )),
            ),
        ),
        (
            "command_set_mode_stop",
            f(
                12,
                Message::Command(request(44, Command::SetMode(Mode::Stop), Some(3))),
            ),
        ),
        (
            "command_set_learner",
            f(
                13,
                Message::Command(request(
                    45,
                    Command::SetParameter(Parameter::Learner {
                        learner: 2,
                        config: learner_config(),
                    }),
                    Some(4),
                )),
            ),
        ),
        (
            "command_set_behaviour",
            f(
                14,
                Message::Command(request(
                    46,
                    Command::SetParameter(Parameter::BehaviourPolicy(
                        BehaviourPolicy::UniformRandom {
                            repeat_bias_q15: 16384,
                        },
                    )),
                    Some(5),
                )),
            ),
        ),
        (
            "command_set_telemetry_rate",
            f(
                15,
                Message::Command(request(
                    47,
                    Command::SetParameter(Parameter::TelemetryRate { period_ticks: 2 }),
                    Some(6),
                )),
            ),
        ),
        (
            "command_set_safety_timeout",
            f(
                16,
                Message::Command(request(
                    48,
                    Command::SetParameter(Parameter::SafetyTimeout { ms: 500 }),
                    Some(7),
                )),
            ),
        ),
        (
            "command_set_calibration_range",
            f(
                17,
                Message::Command(request(
                    49,
                    Command::SetParameter(Parameter::CalibrationRange {
                        sensor: 38,
                        min: 14592,
                        max: 15101,
                    }),
                    Some(8),
                )),
            ),
        ),
        (
            "command_set_mode_idle",
            f(
                23,
                Message::Command(request(51, Command::SetMode(Mode::Idle), Some(10))),
            ),
        ),
        (
            "command_set_mode_calibrate",
            f(
                24,
                Message::Command(request(52, Command::SetMode(Mode::Calibrate), Some(11))),
            ),
        ),
        (
            "command_set_behaviour_fixed",
            f(
                25,
                Message::Command(request(
                    53,
                    Command::SetParameter(Parameter::BehaviourPolicy(BehaviourPolicy::Fixed {
                        action: 0,
                    })),
                    Some(12),
                )),
            ),
        ),
        (
            "command_get_learner_status",
            f(
                26,
                Message::Command(request(0, Command::GetLearnerStatus { learner: 7 }, None)),
            ),
        ),
        (
            "command_read_weights",
            f(
                27,
                Message::Command(request(
                    0,
                    Command::ReadWeights {
                        learner: 1,
                        vector: WeightVector::Theta,
                        offset: 2048,
                        len: 32,
                    },
                    None,
                )),
            ),
        ),
        (
            "command_get_parameter_telemetry",
            f(
                28,
                Message::Command(request(
                    0,
                    Command::GetParameter(ParameterId::TelemetryRate),
                    None,
                )),
            ),
        ),
        (
            "parameter_learner_gq",
            f(
                39,
                Message::Parameter(Parameter::Learner {
                    learner: 0,
                    config: LearnerConfig {
                        algorithm: Algorithm::Gq,
                        reward_sensor: 30,
                        gamma: 0.0,
                        lambda: 1.0,
                        alpha_theta: -0.5,
                        alpha_w: 1e-6,
                        trace: TraceKind::Accumulating,
                    },
                }),
            ),
        ),
        (
            "weights",
            f(
                40,
                Message::Weights(WeightsChunk {
                    learner: 0,
                    vector: WeightVector::Theta,
                    offset: 0,
                    total: 6156,
                    values: vec_of(&[3, -3, 300, -300, 70000, -70000]),
                }),
            ),
        ),
        (
            "command_get_parameter",
            f(
                18,
                Message::Command(request(
                    0,
                    Command::GetParameter(ParameterId::Learner(2)),
                    None,
                )),
            ),
        ),
        (
            "command_get_status",
            f(19, Message::Command(request(0, Command::GetStatus, None))),
        ),
        (
            "command_list_logs",
            f(20, Message::Command(request(0, Command::ListLogs, None))),
        ),
        (
            "command_read_log",
            f(
                21,
                Message::Command(request(
                    0,
                    Command::ReadLog {
                        log: 0,
                        offset: 4096,
                        len: 128,
                    },
                    None,
                )),
            ),
        ),
        (
            "command_write_weights",
            f(
                22,
                Message::Command(request(
                    50,
                    Command::WriteWeights(WeightsChunk {
                        learner: 1,
                        vector: WeightVector::W,
                        offset: 64,
                        total: 6156,
                        values: vec_of(&[0, 1, -1, 65536, -65536, i32::MAX, i32::MIN]),
                    }),
                    Some(9),
                )),
            ),
        ),
        (
            "ack",
            f(
                30,
                Message::Ack(Ack {
                    command_seq: 10,
                    request_id: 7042,
                }),
            ),
        ),
        (
            "nack_replayed",
            f(
                31,
                Message::Nack(Nack {
                    command_seq: 11,
                    request_id: 7043,
                    reason: NackReason::Replayed,
                    detail: None,
                }),
            ),
        ),
        (
            "nack_busy_learning",
            f(
                40,
                Message::Nack(Nack {
                    command_seq: 12,
                    request_id: 7044,
                    reason: NackReason::Busy,
                    detail: Some(NackDetail::Mode(ModeKind::Learning)),
                }),
            ),
        ),
        (
            "nack_invalid_safety_timeout",
            f(
                41,
                Message::Nack(Nack {
                    command_seq: 13,
                    request_id: 7045,
                    reason: NackReason::InvalidArgument,
                    detail: Some(NackDetail::Argument(Argument::SafetyTimeout)),
                }),
            ),
        ),
        (
            "nack_faulted",
            f(
                42,
                Message::Nack(Nack {
                    command_seq: 14,
                    request_id: 7046,
                    reason: NackReason::Faulted,
                    detail: Some(NackDetail::Faults(fault::LINK_TIMEOUT | fault::BUS_TIMEOUT)),
                }),
            ),
        ),
        (
            "command_set_bus_silence",
            f(
                43,
                Message::Command(signed(
                    9,
                    Request {
                        id: 7047,
                        command: Command::SetParameter(Parameter::BusSilence { ms: 250 }),
                    },
                    None,
                )),
            ),
        ),
        (
            "status",
            f(
                32,
                Message::Status(Status {
                    mode: ModeKind::Evaluating,
                    tick: 99_000,
                    faults: fault::LINK_TIMEOUT,
                    learners: 8,
                    evaluation_steps_left: 120,
                    telemetry_period_ticks: 2,
                    safety_timeout_ms: 500,
                    refused_unsigned: 1,
                    refused_bad_tag: 2,
                    refused_replayed: 3,
                    link_errors: 4,
                    bus_errors: 5,
                    link_timeout_stops: 6,
                    motor_fault_stops: 7,
                    invalid_commands: 8,
                    evaluation_reward_sum_q16: 130 * 65536 + 32768,
                    evaluation_steps_done: 130,
                    bus_frames_rejected: 2235,
                    slcan_lines_refused: 9,
                    bus_silence_stops: 1,
                    bus_silence_ms: 500,
                }),
            ),
        ),
        (
            "parameter_calibration_range",
            f(
                33,
                Message::Parameter(Parameter::CalibrationRange {
                    sensor: 13,
                    min: -2048,
                    max: 2047,
                }),
            ),
        ),
        (
            "learner_status",
            f(
                34,
                Message::LearnerStatus(LearnerStatus {
                    learner: 0,
                    steps: 36_000,
                    recent_abs_delta_q16: 3277,
                    saturations: 0,
                    trace_len: 48,
                    weights_crc: 0xDEAD_BEEF,
                }),
            ),
        ),
        (
            "log_list",
            f(
                35,
                Message::LogList(LogList {
                    logs: vec_of(&[LogInfo {
                        log: 0,
                        epoch: 1,
                        start: 0,
                        end: 123_904,
                        record_len: 32,
                        overwritten: 0,
                    }]),
                }),
            ),
        ),
        (
            "log_chunk",
            f(
                36,
                Message::LogChunk(LogChunk {
                    log: 0,
                    epoch: 1,
                    offset: 4096,
                    data: vec_of(&[0, 1, 2, 3, 0, 0, 255, 254]),
                    crc: crate::link::CRC32.checksum(&[0, 1, 2, 3, 0, 0, 255, 254]),
                }),
            ),
        ),
        (
            "heartbeat",
            f(37, Message::Heartbeat(Heartbeat { uptime_ms: 60_000 })),
        ),
        (
            "error",
            f(
                38,
                Message::Error(ErrorReport {
                    code: ErrorCode::BusSample,
                    detail: 77,
                }),
            ),
        ),
        (
            "error_link_busy",
            f(
                0,
                Message::Error(ErrorReport {
                    code: ErrorCode::LinkBusy,
                    detail: 0,
                }),
            ),
        ),
        (
            "command_set_mode_learn_for",
            f(
                48,
                Message::Command(request(
                    47,
                    Command::SetMode(Mode::LearnFor { decisions: 2_000 }),
                    Some(5),
                )),
            ),
        ),
        (
            "command_set_horde_shape",
            f(
                49,
                Message::Command(request(
                    48,
                    Command::SetParameter(Parameter::HordeShape {
                        control: 92,
                        prediction: 108,
                    }),
                    Some(6),
                )),
            ),
        ),
        (
            "command_set_demon",
            f(
                50,
                Message::Command(request(
                    49,
                    Command::SetParameter(Parameter::Demon {
                        demon: 150,
                        config: DemonConfig {
                            role: DemonRole::PredictTd,
                            sensor: 30,
                            gamma: 0.95,
                            lambda: 0.9,
                            alpha_theta: 0.1,
                            alpha_w: 0.0,
                            trace: TraceKind::Replacing,
                        },
                    }),
                    Some(7),
                )),
            ),
        ),
        (
            "command_get_demon",
            f(
                51,
                Message::Command(request(
                    50,
                    Command::GetParameter(ParameterId::Demon(3)),
                    None,
                )),
            ),
        ),
        (
            "parameter_horde_capacity",
            f(
                52,
                Message::Parameter(Parameter::HordeCapacity {
                    control: 92,
                    prediction: 108,
                }),
            ),
        ),
        (
            "parameter_demon_minimize",
            f(
                53,
                Message::Parameter(Parameter::Demon {
                    demon: 60,
                    config: DemonConfig {
                        role: DemonRole::Minimize,
                        sensor: 45,
                        gamma: 0.98,
                        lambda: 0.4,
                        alpha_theta: 0.1,
                        alpha_w: 0.001,
                        trace: TraceKind::Accumulating,
                    },
                }),
            ),
        ),
    ]
}

/// The largest value of every message kind (widest varints, full vectors): the bound on
/// frame sizes.
pub fn largest() -> [(&'static str, Frame); LARGEST_COUNT] {
    let f = |message: Message| Frame {
        seq: u16::MAX,
        message,
    };
    let tag = Some([0xFF; TAG_LEN]);
    let weights = WeightsChunk {
        learner: u8::MAX,
        vector: WeightVector::W,
        offset: u32::MAX,
        total: u32::MAX,
        values: vec_of(&[i32::MIN; WEIGHTS_CHUNK_MAX]),
    };
    let config = LearnerConfig {
        algorithm: Algorithm::Td,
        reward_sensor: u8::MAX,
        gamma: f32::MAX,
        lambda: f32::MAX,
        alpha_theta: f32::MAX,
        alpha_w: f32::MAX,
        trace: TraceKind::Replacing,
    };
    let log_info = LogInfo {
        log: u8::MAX,
        epoch: u16::MAX,
        start: u32::MAX,
        end: u32::MAX,
        record_len: u8::MAX,
        overwritten: u32::MAX,
    };
    [
        (
            "state_drop",
            f(Message::StateDrop(StateDrop {
                tick: u32::MAX,
                time_ms: u32::MAX,
                sensors: RawSensors([i16::MIN; SENSOR_COUNT]),
                wheel_commands: [i8::MIN; 3],
                action: u8::MAX,
                mode: ModeKind::Stopped,
                faults: u8::MAX,
            })),
        ),
        (
            "control_drop",
            f(Message::ControlDrop(Signed {
                counter: u64::MAX,
                body: ControlDrop::Wheels([i8::MIN; 3]),
                tag,
            })),
        ),
        (
            "hello",
            f(Message::Hello(Hello {
                protocol_version: u8::MAX,
                host_version: Version {
                    major: u16::MAX,
                    minor: u16::MAX,
                    patch: u16::MAX,
                },
                expected_config_hash: Some(u32::MAX),
                host_nonce: [u8::MAX; crate::auth::NONCE_LEN],
            })),
        ),
        (
            "hello_ack",
            f(Message::HelloAck(HelloAck {
                protocol_version: u8::MAX,
                firmware_version: Version {
                    major: u16::MAX,
                    minor: u16::MAX,
                    patch: u16::MAX,
                },
                config_hash: u32::MAX,
                verdict: HelloVerdict::ConfigMismatch,
                robot_nonce: [u8::MAX; crate::auth::NONCE_LEN],
            })),
        ),
        (
            "command",
            f(Message::Command(Signed {
                counter: u64::MAX,
                body: Request {
                    id: u32::MAX,
                    command: Command::WriteWeights(weights.clone()),
                },
                tag,
            })),
        ),
        (
            "ack",
            f(Message::Ack(Ack {
                command_seq: u16::MAX,
                request_id: u32::MAX,
            })),
        ),
        (
            "nack",
            f(Message::Nack(Nack {
                command_seq: u16::MAX,
                request_id: u32::MAX,
                reason: NackReason::LogUnavailable,
                detail: Some(NackDetail::Argument(Argument::WeightsRange)),
            })),
        ),
        (
            "status",
            f(Message::Status(Status {
                mode: ModeKind::Stopped,
                tick: u32::MAX,
                faults: u8::MAX,
                learners: u8::MAX,
                evaluation_steps_left: u32::MAX,
                telemetry_period_ticks: u16::MAX,
                safety_timeout_ms: u16::MAX,
                refused_unsigned: u32::MAX,
                refused_bad_tag: u32::MAX,
                refused_replayed: u32::MAX,
                link_errors: u32::MAX,
                bus_errors: u32::MAX,
                link_timeout_stops: u32::MAX,
                motor_fault_stops: u32::MAX,
                invalid_commands: u32::MAX,
                evaluation_reward_sum_q16: u64::MAX,
                evaluation_steps_done: u32::MAX,
                bus_frames_rejected: u32::MAX,
                slcan_lines_refused: u32::MAX,
                bus_silence_stops: u32::MAX,
                bus_silence_ms: u16::MAX,
            })),
        ),
        (
            "parameter",
            f(Message::Parameter(Parameter::Learner {
                learner: u8::MAX,
                config,
            })),
        ),
        (
            "learner_status",
            f(Message::LearnerStatus(LearnerStatus {
                learner: u8::MAX,
                steps: u32::MAX,
                recent_abs_delta_q16: u32::MAX,
                saturations: u32::MAX,
                trace_len: u16::MAX,
                weights_crc: u32::MAX,
            })),
        ),
        (
            "log_list",
            f(Message::LogList(LogList {
                logs: vec_of(&[log_info; LOG_LIST_MAX]),
            })),
        ),
        (
            "log_chunk",
            f(Message::LogChunk(LogChunk {
                log: u8::MAX,
                epoch: u16::MAX,
                offset: u32::MAX,
                data: vec_of(&[0xFF; LOG_CHUNK_MAX]),
                crc: u32::MAX,
            })),
        ),
        ("weights", f(Message::Weights(weights))),
        (
            "heartbeat",
            f(Message::Heartbeat(Heartbeat {
                uptime_ms: u32::MAX,
            })),
        ),
        (
            "error",
            f(Message::Error(ErrorReport {
                code: ErrorCode::Unexpected,
                detail: u32::MAX,
            })),
        ),
    ]
}
