//! The committed golden vectors are exactly what the Rust side generates now, and they decode
//! back to the values they were made from.

use critter_protocol::link::decode_frame;
use critter_protocol::messages::Frame;

fn vectors_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("vectors")
}

#[test]
fn committed_vectors_match_a_fresh_generation() {
    for (name, text) in critter_protocol::vectors::generate() {
        let path = vectors_dir().join(name);
        let committed = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!("{}: {e}; run `cargo run -p critter-protocol --features std --bin protocol-vectors`", path.display())
        });
        assert!(
            committed == text,
            "{name} differs from a fresh generation: the wire format changed. If that is intended, \
             bump PROTOCOL_VERSION as needed and run `cargo run -p critter-protocol --features std --bin protocol-vectors`"
        );
    }
}

#[test]
fn committed_fuzz_seeds_match_a_fresh_generation() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds/link_decoder");
    for (name, bytes) in critter_protocol::vectors::fuzz_seeds() {
        let committed = std::fs::read(dir.join(&name)).unwrap_or_default();
        assert!(
            committed == bytes,
            "fuzz seed {name} is stale: run `cargo run -p critter-protocol --features std --bin protocol-vectors`"
        );
    }
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn vector_bytes_decode_to_their_json_in_rust() {
    let text = std::fs::read_to_string(vectors_dir().join("frames.json")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let frames = doc["frames"].as_array().unwrap();
    assert!(frames.len() >= 40);
    for v in frames {
        let expected: Frame = serde_json::from_value(v["frame"].clone()).unwrap();
        let decoded = decode_frame(&unhex(v["wire"].as_str().unwrap())).unwrap();
        assert_eq!(decoded, expected, "{}", v["name"]);
    }
}

#[test]
fn signing_vectors_verify_in_rust() {
    use critter_protocol::auth::{Key, Verifier};
    use critter_protocol::messages::Message;
    let text = std::fs::read_to_string(vectors_dir().join("signing.json")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let key = Key::parse(doc["key"].as_str().unwrap()).unwrap();
    let nonce = |name: &str| -> [u8; 16] { unhex(doc[name].as_str().unwrap()).try_into().unwrap() };
    // The vectors' session: the first after a boot with `boot_nonce`, opened by `host_nonce`.
    let mut verifier = Verifier::new(key, nonce("boot_nonce"));
    assert_eq!(
        verifier.open_session(&nonce("host_nonce")),
        nonce("robot_nonce")
    );
    let signed = doc["signed"].as_array().unwrap();
    assert_eq!(signed.len(), 5);
    for v in signed {
        let frame = decode_frame(&unhex(v["wire"].as_str().unwrap())).unwrap();
        match frame.message {
            Message::ControlDrop(c) => verifier.verify_control(&c).unwrap(),
            Message::Command(c) => verifier.verify_command(&c).unwrap(),
            other => panic!("{} is {other:?}", v["name"]),
        }
    }
    // Counters increase through the file, so the whole sequence verified once; again, each is a replay.
    for v in signed {
        let frame = decode_frame(&unhex(v["wire"].as_str().unwrap())).unwrap();
        let result = match frame.message {
            Message::ControlDrop(c) => verifier.verify_control(&c),
            Message::Command(c) => verifier.verify_command(&c),
            _ => unreachable!(),
        };
        assert!(matches!(
            result,
            Err(critter_protocol::auth::AuthError::Replayed { .. })
        ));
    }
    assert_eq!(verifier.refusals().replayed, 5);
}

#[test]
fn bad_input_vectors_give_their_typed_error_in_rust() {
    use critter_protocol::link::LinkError;
    let text = std::fs::read_to_string(vectors_dir().join("bad_input.json")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    for case in doc["cases"].as_array().unwrap() {
        let error = decode_frame(&unhex(case["wire"].as_str().unwrap())).unwrap_err();
        let kind = match error {
            LinkError::Garbage => "Garbage",
            LinkError::Truncated => "Truncated",
            LinkError::BadCrc { .. } => "BadCrc",
            LinkError::WrongVersion { .. } => "WrongVersion",
            LinkError::UnknownMessage { .. } => "UnknownMessage",
            LinkError::Oversized => "Oversized",
            LinkError::Malformed => "Malformed",
            LinkError::NonCanonical => "NonCanonical",
        };
        assert_eq!(kind, case["error"].as_str().unwrap(), "{}", case["name"]);
    }
}

#[test]
fn the_enum_schema_names_every_enum_of_the_messages_module() {
    // Every `pub enum` of messages.rs (all of them travel on the wire) is in the schema that
    // the Python enums are checked against, so a new enum cannot be forgotten there.
    let source = include_str!("../src/messages.rs");
    let mut declared: Vec<&str> = source
        .lines()
        .filter_map(|l| l.strip_prefix("pub enum "))
        .map(|rest| rest.split(|c: char| !c.is_alphanumeric()).next().unwrap())
        .collect();
    declared.sort_unstable();
    let mut schema: Vec<&str> = critter_protocol::schema::wire_enums()
        .into_iter()
        .map(|(name, _)| name)
        .collect();
    schema.sort_unstable();
    assert_eq!(schema, declared);
}

#[test]
fn every_nack_reason_error_code_and_hello_verdict_has_a_frame_vector() {
    let text = std::fs::read_to_string(vectors_dir().join("frames.json")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let names: Vec<&str> = doc["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["name"].as_str().unwrap())
        .collect();
    for (enum_name, prefix) in [
        ("NackReason", "nack"),
        ("ErrorCode", "error"),
        ("HelloVerdict", "hello_ack"),
    ] {
        let (_, variants) = critter_protocol::schema::wire_enums()
            .into_iter()
            .find(|(n, _)| *n == enum_name)
            .unwrap();
        for v in variants {
            let name = format!("every_variant/{prefix}_{v}");
            assert!(names.contains(&name.as_str()), "{name} missing");
        }
    }
}

#[test]
fn step_log_vectors_parse_in_rust() {
    use critter_protocol::step_log::{ChunkHeader, LogFormatError, Record};
    let text = std::fs::read_to_string(vectors_dir().join("step_log.json")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    for v in doc["chunks"].as_array().unwrap() {
        let slot = unhex(v["slot"].as_str().unwrap());
        let h = ChunkHeader::read(&slot).unwrap();
        assert_eq!(u64::from(h.seq), v["header"]["seq"].as_u64().unwrap());
        assert_eq!(u64::from(h.crc), v["header"]["crc"].as_u64().unwrap());
        for (i, r) in v["records"].as_array().unwrap().iter().enumerate() {
            let rec = Record::read(&slot, &h, i).unwrap();
            assert_eq!(u64::from(rec.tick), r["tick"].as_u64().unwrap());
            assert_eq!(u64::from(rec.flags), r["flags"].as_u64().unwrap());
            let sensors: Vec<i64> = rec.sensors.iter().map(|&x| i64::from(x)).collect();
            let expected: Vec<i64> = r["sensors"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_i64().unwrap())
                .collect();
            assert_eq!(sensors, expected);
        }
        assert_eq!(Record::read(&slot, &h, usize::from(h.records)), None);
    }
    for case in doc["bad"].as_array().unwrap() {
        let kind = match ChunkHeader::read(&unhex(case["bytes"].as_str().unwrap())) {
            Err(LogFormatError::Truncated) => "Truncated",
            Err(LogFormatError::WrongRecordLen { .. }) => "WrongRecordLen",
            Err(LogFormatError::TooManyRecords { .. }) => "TooManyRecords",
            Err(LogFormatError::BadCrc { .. }) => "BadCrc",
            Ok(_) => "accepted",
        };
        assert_eq!(kind, case["error"].as_str().unwrap(), "{}", case["name"]);
    }
}

#[test]
fn the_fault_bit_list_names_every_fault_constant() {
    let source = include_str!("../src/messages.rs");
    let module = source
        .split("pub mod fault {")
        .nth(1)
        .and_then(|rest| rest.split("\n}").next())
        .unwrap();
    let mut declared: Vec<&str> = module
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub const "))
        .map(|rest| rest.split(':').next().unwrap())
        .collect();
    declared.sort_unstable();
    let mut listed: Vec<&str> = critter_protocol::schema::fault_bits()
        .into_iter()
        .map(|(name, _)| name)
        .collect();
    listed.sort_unstable();
    assert_eq!(listed, declared);
}
