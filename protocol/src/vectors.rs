//! The golden vectors in `protocol/vectors/`: what the Rust side encodes, as JSON, for the
//! Python side (and this crate's tests) to check in both directions. `protocol-vectors`
//! writes them; `tests/vectors.rs` regenerates them and fails on any difference.

use crate::auth::{sign, tag, Key, SessionKey, Verifier, NONCE_LEN};
use crate::bus::{BusFrame, MotorStatus, SensorSample, TickMarker, WheelCommand, WHEEL_FLAG_BRAKE};
use crate::link::{decode_frame, encode_frame_array, LinkError, CRC32, PROTOCOL_VERSION};
use crate::messages::*;
use crate::{schema, slcan, specimen, step_log};
use serde_json::{json, Value};

/// The key of the signing vectors. A test key, published here: never provision a robot with it.
pub const TEST_KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn wire_hex(frame: &Frame) -> String {
    let (buf, n) = encode_frame_array(frame).expect("specimens fit a frame");
    hex(&buf[..n])
}

fn postcard_hex<T: serde::Serialize>(value: &T) -> String {
    hex(&postcard::to_allocvec(value).expect("specimens serialize"))
}

/// The variants of unit enum `T`, each as a value (built from the schema's names, so a new
/// variant gets its vector without a list to extend).
fn every_variant<T: serde::de::DeserializeOwned>() -> Vec<(&'static str, T)> {
    let (_, names) = schema::variants_of::<T>().expect("an enum");
    names
        .iter()
        .map(|&n| (n, serde_json::from_value(json!(n)).expect("a unit variant")))
        .collect()
}

/// A frame for every variant of the enums that answers carry: NackReason, ErrorCode and
/// HelloVerdict.
fn every_answer_variant() -> Vec<(String, Frame)> {
    let mut out = Vec::new();
    for (i, (name, reason)) in every_variant::<NackReason>().into_iter().enumerate() {
        let message = Message::Nack(Nack {
            command_seq: 300 + i as u16,
            request_id: 300 + i as u32,
            reason,
            detail: None,
        });
        out.push((format!("nack_{name}"), message));
    }
    for (i, (name, code)) in every_variant::<ErrorCode>().into_iter().enumerate() {
        let message = Message::Error(ErrorReport {
            code,
            detail: i as u32,
        });
        out.push((format!("error_{name}"), message));
    }
    for (name, verdict) in every_variant::<HelloVerdict>() {
        let message = Message::HelloAck(HelloAck {
            protocol_version: PROTOCOL_VERSION,
            firmware_version: Version::default(),
            config_hash: 7,
            verdict,
            robot_nonce: [9; NONCE_LEN],
        });
        out.push((format!("hello_ack_{name}"), message));
    }
    out.into_iter()
        .enumerate()
        .map(|(i, (name, message))| {
            (
                format!("every_variant/{name}"),
                Frame {
                    seq: 400 + i as u16,
                    message,
                },
            )
        })
        .collect()
}

/// The wire enums' variant names in wire order (see [`crate::schema`]).
fn enums() -> Value {
    let map: serde_json::Map<String, Value> = schema::wire_enums()
        .into_iter()
        .map(|(name, variants)| (name.to_string(), json!(variants)))
        .collect();
    let faults: serde_json::Map<String, Value> = schema::fault_bits()
        .into_iter()
        .map(|(name, bit)| (name.to_string(), json!(bit)))
        .collect();
    json!({ "protocol_version": PROTOCOL_VERSION, "enums": map, "fault_bits": faults })
}

fn frames() -> Value {
    let every = every_answer_variant();
    let entries: Vec<Value> = specimen::typical()
        .iter()
        .map(|(name, frame)| (format!("typical/{name}"), frame))
        .chain(
            specimen::largest()
                .iter()
                .map(|(name, frame)| (format!("largest/{name}"), frame)),
        )
        .chain(every.iter().map(|(name, frame)| (name.clone(), frame)))
        .map(|(name, frame)| {
            json!({
                "name": name,
                "message_id": frame.message.id(),
                "frame": serde_json::to_value(frame).expect("frames are JSON"),
                "postcard": postcard_hex(frame),
                "wire": wire_hex(frame),
            })
        })
        .collect();
    json!({ "protocol_version": PROTOCOL_VERSION, "frames": entries })
}

fn signing() -> Value {
    let key = Key::parse(TEST_KEY_HEX).expect("test key parses");
    let host_nonce: [u8; NONCE_LEN] = core::array::from_fn(|i| 0x10 + i as u8);
    // The robot nonce of the first session of a robot booted with this nonce.
    let boot_nonce: [u8; NONCE_LEN] = core::array::from_fn(|i| 0xF0 - i as u8);
    let robot_nonce = Verifier::new(key.clone(), boot_nonce).open_session(&host_nonce);
    let session = SessionKey::derive(&key, &host_nonce, &robot_nonce);
    let mut entries = Vec::new();
    let controls = [
        ("wheels", ControlDrop::Wheels([21, -21, 0])),
        ("action", ControlDrop::Action(2)),
    ];
    for (i, (name, body)) in controls.iter().enumerate() {
        let counter = 1 + i as u64;
        let signed = sign(&session, counter, *body).expect("small bodies sign");
        let frame = Frame {
            seq: 100 + i as u16,
            message: Message::ControlDrop(signed),
        };
        entries.push(json!({
            "name": format!("control_drop_{name}"),
            "counter": counter,
            "body_postcard": postcard_hex(body),
            "tag": hex(&signed.tag.expect("signed")),
            "frame": serde_json::to_value(&frame).expect("JSON"),
            "wire": wire_hex(&frame),
        }));
    }
    let commands = [
        (
            "set_mode_evaluate",
            Command::SetMode(Mode::Evaluate {
                learner: 2,
                steps: 250,
            }),
        ),
        (
            "set_telemetry_rate",
            Command::SetParameter(Parameter::TelemetryRate { period_ticks: 5 }),
        ),
        (
            "set_learner",
            Command::SetParameter(Parameter::Learner {
                learner: 1,
                config: LearnerConfig {
                    algorithm: Algorithm::GreedyGq,
                    reward_sensor: 38,
                    gamma: 0.9,
                    lambda: 0.4,
                    alpha_theta: 0.025,
                    alpha_w: 0.0001,
                    trace: TraceKind::Replacing,
                },
            }),
        ),
    ];
    for (i, (name, command)) in commands.into_iter().enumerate() {
        // Large counters and ids exercise the full varints.
        let counter = (1u64 << (20 * i + 10)) + 7;
        let body = Request {
            id: (1u32 << (10 * i + 3)) + 1,
            command,
        };
        let t = tag(&session, counter, &body).expect("small bodies sign");
        let body_postcard = postcard_hex(&body);
        let frame = Frame {
            seq: 200 + i as u16,
            message: Message::Command(Signed {
                counter,
                body,
                tag: Some(t),
            }),
        };
        entries.push(json!({
            "name": format!("command_{name}"),
            "counter": counter,
            "body_postcard": body_postcard,
            "tag": hex(&t),
            "frame": serde_json::to_value(&frame).expect("JSON"),
            "wire": wire_hex(&frame),
        }));
    }
    json!({
        "key": TEST_KEY_HEX,
        "boot_nonce": hex(&boot_nonce),
        "host_nonce": hex(&host_nonce),
        "robot_nonce": hex(&robot_nonce),
        "session_key": hex(session.as_bytes()),
        "tag_len": TAG_LEN,
        "construction": "session_key = HMAC-SHA256(key, \"critter session v1\" || host_nonce || robot_nonce); tag = HMAC-SHA256(session_key, counter as 8 little-endian bytes || postcard(body))[..16]",
        "signed": entries,
    })
}

fn bus_fields(frame: &BusFrame) -> Value {
    match frame {
        BusFrame::WheelCommand(w) => {
            json!({"kind": "WheelCommand", "motor": w.motor, "command": w.command, "flags": w.flags, "tick_echo": w.tick_echo})
        }
        BusFrame::MotorStatus(m) => {
            json!({"kind": "MotorStatus", "motor": m.motor, "speed": m.speed, "current": m.current, "temperature": m.temperature, "faults": m.faults, "counter": m.counter})
        }
        BusFrame::SensorSample(s) => {
            json!({"kind": "SensorSample", "frame": s.frame, "counter": s.counter, "values": s.values[..s.sensor_count()].to_vec()})
        }
        BusFrame::TickMarker(t) => {
            json!({"kind": "TickMarker", "sample_counter": t.sample_counter, "frame_count": t.frame_count, "flags": t.flags})
        }
    }
}

fn can() -> Value {
    let sensors = specimen::typical_sensors().0;
    let mut frames = vec![
        BusFrame::WheelCommand(WheelCommand {
            motor: 0,
            command: 21,
            flags: 0,
            tick_echo: 123_456,
        }),
        BusFrame::WheelCommand(WheelCommand {
            motor: 2,
            command: -25,
            flags: WHEEL_FLAG_BRAKE,
            tick_echo: u32::MAX,
        }),
        BusFrame::MotorStatus(MotorStatus {
            motor: 1,
            speed: -1234,
            current: 987,
            temperature: 14600,
            faults: 1,
            counter: 200,
        }),
    ];
    for k in 0..16 {
        frames.push(BusFrame::SensorSample(
            SensorSample::from_sample(k, 123_456, &sensors).expect("k < 16"),
        ));
    }
    frames.push(BusFrame::TickMarker(TickMarker {
        sample_counter: 123_456,
        frame_count: 16,
        flags: 0,
    }));
    let entries: Vec<Value> = frames
        .iter()
        .map(|frame| {
            let (data, len) = frame.to_bytes();
            let mut text = [0u8; slcan::SLCAN_MAX_FRAME_TEXT];
            let n = slcan::encode_frame(&frame.to_can(), &mut text).expect("fits");
            json!({
                "id": frame.id(),
                "data": hex(&data[..len]),
                "fields": bus_fields(frame),
                "slcan": String::from_utf8_lossy(&text[..n]),
            })
        })
        .collect();
    json!({ "frames": entries, "slcan_session": slcan_session() })
}

/// What python-can 4.6's `slcan` interface sends for `can.Bus(interface="slcan",
/// bitrate=500000, sleep_after_open=0)`, one `send` of a WheelCommand and `shutdown()`; what
/// [`slcan::SlcanDevice`] answers; and device output (frames) python-can must parse. The Python
/// tests check python-can really sends `host` and parses `device_frames`.
fn slcan_session() -> Value {
    let wheel = BusFrame::WheelCommand(WheelCommand {
        motor: 1,
        command: -21,
        flags: 0,
        tick_echo: 77,
    })
    .to_can();
    let mut text = [0u8; slcan::SLCAN_MAX_FRAME_TEXT];
    let n = slcan::encode_frame(&wheel, &mut text).expect("fits");
    let mut host = b"C\rS6\r\rO\rO\r".to_vec();
    host.extend_from_slice(&text[..n]);
    host.extend_from_slice(b"C\r");
    let mut device = slcan::SlcanDevice::new();
    let mut replies = Vec::new();
    let mut events = Vec::new();
    for &b in &host {
        if let Some(step) = device.push(b) {
            replies.extend_from_slice(step.reply.as_bytes());
            events.push(format!("{:?}", step.event));
            assert!(
                step.error.is_none(),
                "python-can's session is refused: {:?}",
                step.error
            );
        }
    }
    let marker = BusFrame::TickMarker(TickMarker {
        sample_counter: 77,
        frame_count: 16,
        flags: 0,
    })
    .to_can();
    let status = BusFrame::MotorStatus(MotorStatus {
        motor: 0,
        speed: 300,
        current: 40,
        temperature: 14700,
        faults: 0,
        counter: 3,
    })
    .to_can();
    let mut device_frames = Vec::new();
    let mut expected = Vec::new();
    for frame in [marker, status] {
        let n = slcan::encode_frame(&frame, &mut text).expect("fits");
        device_frames.extend_from_slice(&text[..n]);
        expected.push(json!({"id": frame.raw_id(), "data": hex(frame.payload())}));
    }
    json!({
        "host": String::from_utf8_lossy(&host),
        "device_replies": String::from_utf8_lossy(&replies),
        "device_events": events,
        "device_frames": String::from_utf8_lossy(&device_frames),
        "device_frames_expected": expected,
    })
}

fn bad_input() -> Value {
    let hb = Frame {
        seq: 5,
        message: Message::Heartbeat(Heartbeat { uptime_ms: 9 }),
    };
    let body = postcard::to_allocvec(&hb).expect("serializes");
    let raw = |version: u8, postcard_bytes: &[u8], flip_crc: bool| {
        let mut payload = vec![version];
        payload.extend_from_slice(postcard_bytes);
        let crc = CRC32.checksum(&payload) ^ u32::from(flip_crc);
        payload.extend_from_slice(&crc.to_le_bytes());
        let mut out = vec![0];
        out.extend(cobs::encode_vec(&payload));
        out.push(0);
        hex(&out)
    };
    let mut long = body.clone();
    long.push(0);
    let cases = vec![
        json!({"name": "bad_crc", "wire": raw(PROTOCOL_VERSION, &body, true), "error": "BadCrc"}),
        json!({"name": "wrong_version", "wire": raw(PROTOCOL_VERSION + 1, &body, false), "error": "WrongVersion"}),
        json!({"name": "unknown_message", "wire": raw(PROTOCOL_VERSION, &[5, MESSAGE_KINDS as u8, 0], false), "error": "UnknownMessage"}),
        json!({"name": "fields_end_early", "wire": raw(PROTOCOL_VERSION, &[5, 13], false), "error": "Truncated"}),
        json!({"name": "too_short", "wire": "0003010200", "error": "Truncated"}),
        json!({"name": "trailing_byte", "wire": raw(PROTOCOL_VERSION, &long, false), "error": "Malformed"}),
        json!({"name": "bad_enum_variant", "wire": raw(PROTOCOL_VERSION, &[5, 6, 1, 0, 99], false), "error": "Malformed"}),
        json!({"name": "not_cobs", "wire": "0005010200", "error": "Garbage"}),
        json!({"name": "delimiters_only", "wire": "0000", "error": "Truncated"}),
        json!({"name": "one_code_byte", "wire": "0001", "error": "Truncated"}),
        json!({"name": "seq_overflow", "wire": raw(PROTOCOL_VERSION, &[0xFF, 0xFF, 0x7F, 13, 9], false), "error": "Malformed"}),
        json!({"name": "id_overflow", "wire": raw(PROTOCOL_VERSION, &[5, 0xFF, 0xFF, 0xFF, 0xFF, 0x7F], false), "error": "Malformed"}),
        // Over-long varints: the seq (`80 00` for 0 and `85 00` for 5), the message id, and a
        // u32 field (Heartbeat.uptime_ms 9 as `89 80 00`); each decodes in postcard, each is
        // refused.
        json!({"name": "noncanonical_seq_zero", "wire": raw(PROTOCOL_VERSION, &[0x80, 0x00, 13, 9], false), "error": "NonCanonical"}),
        json!({"name": "noncanonical_seq", "wire": raw(PROTOCOL_VERSION, &[0x85, 0x00, 13, 9], false), "error": "NonCanonical"}),
        json!({"name": "noncanonical_message_id", "wire": raw(PROTOCOL_VERSION, &[5, 0x8D, 0x00, 9], false), "error": "NonCanonical"}),
        json!({"name": "noncanonical_field", "wire": raw(PROTOCOL_VERSION, &[5, 13, 0x89, 0x80, 0x00], false), "error": "NonCanonical"}),
        // A sequence length is a u32 on every target (postcard would read a usize: 10 varint
        // bytes on a 64-bit host, 5 on the firmware): a 6-byte length (LogList.logs, 0 in six
        // bytes; WeightsChunk.values) and the length 2³² are malformed on both.
        json!({"name": "wide_sequence_length", "wire": raw(PROTOCOL_VERSION, &[1, 10, 0x80, 0x80, 0x80, 0x80, 0x80, 0x00], false), "error": "Malformed"}),
        json!({"name": "wide_weights_length", "wire": raw(PROTOCOL_VERSION, &[1, 12, 0, 0, 0, 0, 0x80, 0x80, 0x80, 0x80, 0x80, 0x00], false), "error": "Malformed"}),
        json!({"name": "sequence_length_2_32", "wire": raw(PROTOCOL_VERSION, &[1, 10, 0x80, 0x80, 0x80, 0x80, 0x10], false), "error": "Malformed"}),
    ];
    json!({ "cases": cases, "mutations": mutations() })
}

fn error_kind(e: &LinkError) -> &'static str {
    match e {
        LinkError::Garbage => "Garbage",
        LinkError::Truncated => "Truncated",
        LinkError::BadCrc { .. } => "BadCrc",
        LinkError::WrongVersion { .. } => "WrongVersion",
        LinkError::UnknownMessage { .. } => "UnknownMessage",
        LinkError::Oversized => "Oversized",
        LinkError::Malformed => "Malformed",
        LinkError::NonCanonical => "NonCanonical",
    }
}

/// Specimen payloads with random bytes changed, cut or appended, and a valid CRC added: the
/// Rust decoder's verdict on each, for the Python decoder to agree with (a differential test of
/// everything behind the CRC).
fn mutations() -> Vec<Value> {
    let specimens: Vec<Frame> = specimen::typical()
        .into_iter()
        .chain(specimen::largest())
        .map(|(_, f)| f)
        .collect();
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut next = move |n: usize| {
        // xorshift64* (Vigna 2016): deterministic, so the file regenerates identically.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        (state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 33) as usize % n.max(1)
    };
    let mut out = Vec::new();
    for _ in 0..400 {
        let frame = &specimens[next(specimens.len())];
        let mut payload = vec![PROTOCOL_VERSION];
        payload.extend(postcard::to_allocvec(frame).expect("serializes"));
        for _ in 0..1 + next(3) {
            let at = 1 + next(payload.len() - 1);
            payload[at] = match next(4) {
                0 => 0xFF,
                1 => 0x80,
                2 => payload[at] ^ (1 << next(8)),
                _ => next(256) as u8,
            };
        }
        match next(4) {
            0 => payload.truncate(2.max(payload.len().saturating_sub(next(6)))),
            1 => payload.push(next(256) as u8),
            _ => {}
        }
        let crc = CRC32.checksum(&payload);
        payload.extend_from_slice(&crc.to_le_bytes());
        let mut wire = vec![0];
        wire.extend(cobs::encode_vec(&payload));
        wire.push(0);
        let verdict = match decode_frame(&wire) {
            Ok(frame) => json!({"result": "ok", "reencoded": wire_hex(&frame)}),
            Err(e) => json!({"result": error_kind(&e)}),
        };
        let mut entry = json!({"wire": hex(&wire)});
        entry
            .as_object_mut()
            .expect("object")
            .extend(verdict.as_object().expect("object").clone());
        out.push(entry);
    }
    out
}

fn step_log_record_json(r: &step_log::Record) -> Value {
    json!({"tick": r.tick, "action": r.action, "flags": r.flags, "mu_q15": r.mu_q15, "sensors": r.sensors.to_vec()})
}

fn step_log_header_json(h: &step_log::ChunkHeader) -> Value {
    json!({"seq": h.seq, "epoch": h.epoch, "records": h.records, "first_decision": h.first_decision, "crc": h.crc})
}

/// Chunks of the step-log format (a partly filled and a full one, with sensors at their
/// extremes), and chunks each reader must refuse with the same typed error.
fn step_log_vectors() -> Value {
    use step_log::{flag, seal, ChunkHeader, Record, CHUNK_BYTES, RECORDS_PER_CHUNK};
    let record = |i: usize| Record {
        tick: 9 + 10 * i as u32,
        action: (i % 3) as u8,
        flags: [
            flag::EPISODE_START,
            flag::LEARNED,
            flag::EVALUATING,
            flag::FAULTED,
        ][i % 4]
            | (((i + 2) % 3) as u8) << flag::LAST_ACTION_SHIFT,
        mu_q15: [21845, 5461, 10922, 32768][i % 4],
        sensors: core::array::from_fn(|s| match (i + s) % 5 {
            0 => i16::MIN,
            1 => i16::MAX,
            2 => -(s as i16) * 7,
            3 => 15000 + s as i16,
            _ => (i * s) as i16,
        }),
    };
    let mut chunks = Vec::new();
    let mut first = 0;
    for (seq, n) in [(0u32, 3usize), (1, RECORDS_PER_CHUNK)] {
        let mut slot = [0u8; CHUNK_BYTES];
        let records: Vec<Record> = (0..n).map(|i| record(first + i)).collect();
        for (i, r) in records.iter().enumerate() {
            r.write(&mut slot, i);
        }
        let header = seal(
            &mut slot,
            ChunkHeader {
                seq,
                epoch: 7,
                records: n as u8,
                first_decision: first as u32,
                crc: 0,
            },
        );
        chunks.push(json!({
            "slot": hex(&slot),
            "header": step_log_header_json(&header),
            "records": records.iter().map(step_log_record_json).collect::<Vec<_>>(),
        }));
        first += n;
    }
    let good = |i: usize| -> Vec<u8> {
        let text = chunks[i]["slot"].as_str().expect("hex").to_string();
        (0..text.len())
            .step_by(2)
            .map(|k| u8::from_str_radix(&text[k..k + 2], 16).expect("hex"))
            .collect()
    };
    let mut bad_crc = good(0);
    bad_crc[step_log::CHUNK_HEADER_BYTES + 20] ^= 0x01;
    let mut wrong_len = good(0);
    wrong_len[6] = 24;
    let mut too_many = good(0);
    too_many[7] = RECORDS_PER_CHUNK as u8 + 1;
    let truncated = good(1)[..step_log::CHUNK_HEADER_BYTES + 2 * step_log::RECORD_BYTES].to_vec();
    let mut bad = Vec::new();
    for (name, bytes) in [
        ("flipped_sensor_bit", bad_crc),
        ("record_len_of_another_format", wrong_len),
        ("more_records_than_fit", too_many),
        ("cut_off", truncated),
    ] {
        let error = match ChunkHeader::read(&bytes) {
            Err(step_log::LogFormatError::Truncated) => "Truncated",
            Err(step_log::LogFormatError::WrongRecordLen { .. }) => "WrongRecordLen",
            Err(step_log::LogFormatError::TooManyRecords { .. }) => "TooManyRecords",
            Err(step_log::LogFormatError::BadCrc { .. }) => "BadCrc",
            Ok(_) => "accepted",
        };
        bad.push(json!({"name": name, "bytes": hex(&bytes), "error": error}));
    }
    json!({
        "chunk_bytes": CHUNK_BYTES,
        "chunk_header_bytes": step_log::CHUNK_HEADER_BYTES,
        "record_bytes": step_log::RECORD_BYTES,
        "records_per_chunk": RECORDS_PER_CHUNK,
        "flags": {"LEARNED": flag::LEARNED, "EPISODE_START": flag::EPISODE_START, "EVALUATING": flag::EVALUATING, "FAULTED": flag::FAULTED, "last_action_shift": flag::LAST_ACTION_SHIFT},
        "chunks": chunks,
        "bad": bad,
    })
}

/// The seeds of the host-link fuzz target (`protocol/fuzz/seeds/link_decoder`): every
/// typical and largest specimen as wire bytes, and a stream of frames with noise between them.
/// `protocol-vectors` writes them, so they follow every change of the wire format.
pub fn fuzz_seeds() -> Vec<(String, Vec<u8>)> {
    let wire = |f: &Frame| {
        let (buf, n) = encode_frame_array(f).expect("specimens fit a frame");
        buf[..n].to_vec()
    };
    let mut seeds: Vec<(String, Vec<u8>)> = specimen::typical()
        .iter()
        .map(|(name, f)| (format!("typical_{name}.bin"), wire(f)))
        .chain(
            specimen::largest()
                .iter()
                .map(|(name, f)| (format!("largest_{name}.bin"), wire(f))),
        )
        .collect();
    let mut stream = vec![0x13, 0x37];
    for (i, (_, f)) in specimen::typical().iter().take(6).enumerate() {
        stream.extend(wire(f));
        stream.extend([0x80, 0xFF, i as u8, 0x00]);
    }
    seeds.push(("stream_with_noise.bin".to_string(), stream));
    seeds
}

/// Every vector file: (file name, contents).
pub fn generate() -> Vec<(&'static str, String)> {
    let pretty = |v: Value| serde_json::to_string_pretty(&v).expect("JSON") + "\n";
    vec![
        ("frames.json", pretty(frames())),
        ("signing.json", pretty(signing())),
        ("can.json", pretty(can())),
        ("bad_input.json", pretty(bad_input())),
        ("enums.json", pretty(enums())),
        ("step_log.json", pretty(step_log_vectors())),
    ]
}
