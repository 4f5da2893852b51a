//! Host-link framing: round trips, size bounds, typed errors, chunking and resync after garbage.

use critter_protocol::link::*;
use critter_protocol::messages::*;
use critter_protocol::specimen;
use proptest::prelude::*;

fn wire(frame: &Frame) -> Vec<u8> {
    let (buf, n) = encode_frame_array(frame).unwrap();
    buf[..n].to_vec()
}

fn decode_all(decoder: &mut FrameDecoder, bytes: &[u8]) -> (Vec<Frame>, Vec<LinkError>) {
    let mut frames = Vec::new();
    let mut errors = Vec::new();
    for &b in bytes {
        match decoder.push(b) {
            Some(Ok(f)) => frames.push(f),
            Some(Err(e)) => errors.push(e),
            None => {}
        }
    }
    (frames, errors)
}

#[test]
fn every_specimen_round_trips() {
    for (name, frame) in specimen::typical().iter().chain(specimen::largest().iter()) {
        let bytes = wire(frame);
        assert_eq!(bytes[0], 0, "{name}");
        assert_eq!(*bytes.last().unwrap(), 0, "{name}");
        assert!(!bytes[1..bytes.len() - 1].contains(&0), "{name}");
        assert_eq!(decode_frame(&bytes).as_ref(), Ok(frame), "{name}");
    }
}

#[test]
fn every_message_kind_has_a_typical_and_a_largest_specimen() {
    let typical: std::collections::BTreeSet<u32> = specimen::typical()
        .iter()
        .map(|(_, f)| f.message.id())
        .collect();
    let largest: Vec<u32> = specimen::largest()
        .iter()
        .map(|(_, f)| f.message.id())
        .collect();
    assert_eq!(typical, (0..MESSAGE_KINDS).collect());
    assert_eq!(largest, (0..MESSAGE_KINDS).collect::<Vec<_>>());
}

#[test]
fn framed_sizes_stay_within_their_bounds() {
    for (name, frame) in specimen::largest() {
        let n = wire(&frame).len();
        assert!(n <= MAX_WIRE_FRAME, "{name}: {n} > {MAX_WIRE_FRAME}");
        if name == "state_drop" {
            // The bound: a StateDrop with all 46 sensors frames to at most 120 bytes.
            assert_eq!(n, STATE_DROP_MAX_WIRE);
        }
    }
    // The bound is tight: the largest command nearly fills MAX_PAYLOAD.
    let biggest = specimen::largest()
        .iter()
        .map(|(_, f)| wire(f).len())
        .max()
        .unwrap();
    assert!(
        biggest + 16 > MAX_WIRE_FRAME,
        "MAX_PAYLOAD is larger than needed: {biggest}"
    );
}

#[test]
fn default_telemetry_rate_leaves_a_quarter_of_the_link_free() {
    let period = u32::from(DEFAULT_TELEMETRY_PERIOD_TICKS);
    assert_eq!(period, 2);
    let bytes_per_second = STATE_DROP_MAX_WIRE as u32 * TICKS_PER_SECOND / period;
    let link_bytes_per_second = DEFAULT_LINK_BAUD / BITS_PER_BYTE;
    assert!(
        bytes_per_second * 4 <= link_bytes_per_second * 3,
        "{bytes_per_second} of {link_bytes_per_second}"
    );
    // And it is the fastest such rate: every tick would not fit.
    assert!(STATE_DROP_MAX_WIRE as u32 * TICKS_PER_SECOND * 4 > link_bytes_per_second * 3);
    // A slower link gets a longer period.
    assert_eq!(
        telemetry_period_for(57_600, 25, STATE_DROP_MAX_WIRE as u32),
        3
    );
}

/// Build a wire frame from raw payload bytes (version ‖ postcard ‖ CRC computed here).
fn raw_wire(version: u8, postcard_bytes: &[u8], corrupt_crc: bool) -> Vec<u8> {
    let mut payload = vec![version];
    payload.extend_from_slice(postcard_bytes);
    let mut crc = CRC32.checksum(&payload);
    if corrupt_crc {
        crc ^= 1;
    }
    payload.extend_from_slice(&crc.to_le_bytes());
    let mut out = vec![0];
    let mut encoded = [0u8; 512];
    let n = cobs::encode(&payload, &mut encoded);
    out.extend_from_slice(&encoded[..n]);
    out.push(0);
    out
}

#[test]
fn each_kind_of_bad_frame_has_its_typed_error() {
    let hb = Frame {
        seq: 5,
        message: Message::Heartbeat(Heartbeat { uptime_ms: 9 }),
    };
    let mut body_buf = [0u8; 64];
    let body = postcard::to_slice(&hb, &mut body_buf).unwrap().to_vec();
    assert_eq!(
        decode_frame(&raw_wire(PROTOCOL_VERSION, &body, false)),
        Ok(hb.clone())
    );
    let bad_crc = decode_frame(&raw_wire(PROTOCOL_VERSION, &body, true));
    assert!(
        matches!(bad_crc, Err(LinkError::BadCrc { .. })),
        "{bad_crc:?}"
    );
    assert_eq!(
        decode_frame(&raw_wire(PROTOCOL_VERSION + 1, &body, false)),
        Err(LinkError::WrongVersion {
            received: PROTOCOL_VERSION + 1
        })
    );
    // seq 5, message id 15 (one past the last).
    assert_eq!(
        decode_frame(&raw_wire(PROTOCOL_VERSION, &[5, 15, 0], false)),
        Err(LinkError::UnknownMessage { id: 15 })
    );
    assert_eq!(
        decode_frame(&raw_wire(PROTOCOL_VERSION, &[5, 200, 1], false)),
        Err(LinkError::UnknownMessage { id: 200 })
    );
    // Heartbeat cut after its id: the CRC is right but the fields end early.
    assert_eq!(
        decode_frame(&raw_wire(PROTOCOL_VERSION, &[5, 13], false)),
        Err(LinkError::Truncated)
    );
    // A trailing byte after a complete heartbeat.
    let mut long = body.clone();
    long.push(0);
    assert_eq!(
        decode_frame(&raw_wire(PROTOCOL_VERSION, &long, false)),
        Err(LinkError::Malformed)
    );
    // A LogChunk whose length prefix exceeds LOG_CHUNK_MAX.
    let mut oversized_chunk = vec![5, 11, 0, 0, 0, 129, 1];
    oversized_chunk.extend([0x55; 129]);
    oversized_chunk.extend([0, 0, 0, 0]);
    assert_eq!(
        decode_frame(&raw_wire(PROTOCOL_VERSION, &oversized_chunk, false)),
        Err(LinkError::Malformed)
    );
    // An invalid enum variant inside a message.
    assert_eq!(
        decode_frame(&raw_wire(PROTOCOL_VERSION, &[5, 6, 1, 0, 99], false)),
        Err(LinkError::Malformed)
    );
    assert_eq!(decode_frame(&[0, 3, 1, 2, 0]), Err(LinkError::Truncated));
    assert_eq!(decode_frame(&[0, 5, 1, 2, 0]), Err(LinkError::Garbage));
    assert_eq!(
        decode_frame(&vec![1u8; MAX_ENCODED + 1]),
        Err(LinkError::Oversized)
    );

    let mut decoder = FrameDecoder::new();
    let mut stream = vec![7u8; MAX_ENCODED + 50];
    stream.extend(wire(&hb));
    let (frames, errors) = decode_all(&mut decoder, &stream);
    assert_eq!(errors, vec![LinkError::Oversized]);
    assert_eq!(frames, vec![hb.clone()]);
    // A frame cut off by the end of input.
    let cut = wire(&hb);
    let (frames, errors) = decode_all(&mut decoder, &cut[..cut.len() - 3]);
    assert!(frames.is_empty() && errors.is_empty());
    assert_eq!(decoder.finish(), Some(LinkError::Truncated));
}

#[test]
fn wrong_hello_versions_get_a_clear_verdict() {
    let hello = Hello {
        protocol_version: 9,
        host_version: Version::default(),
        expected_config_hash: None,
        host_nonce: [0; 16],
    };
    assert_eq!(
        hello_verdict(&hello, 0x1234),
        HelloVerdict::ProtocolMismatch
    );
    let hello = Hello {
        protocol_version: PROTOCOL_VERSION,
        host_version: Version::default(),
        expected_config_hash: Some(1),
        host_nonce: [0; 16],
    };
    assert_eq!(hello_verdict(&hello, 0x1234), HelloVerdict::ConfigMismatch);
    let hello = Hello {
        expected_config_hash: Some(0x1234),
        ..hello
    };
    assert_eq!(hello_verdict(&hello, 0x1234), HelloVerdict::Accepted);
    let hello = Hello {
        expected_config_hash: None,
        ..hello
    };
    assert_eq!(hello_verdict(&hello, 0x1234), HelloVerdict::Accepted);
}

fn specimen_strategy() -> impl Strategy<Value = Frame> {
    let all: Vec<Frame> = specimen::typical()
        .into_iter()
        .chain(specimen::largest())
        .map(|(_, f)| f)
        .collect();
    (0..all.len(), any::<u16>()).prop_map(move |(i, seq)| Frame {
        seq,
        ..all[i].clone()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 10_000, failure_persistence: None, ..ProptestConfig::default() })]

    /// Random garbage (which may contain 0x00) between valid frames: every frame comes back,
    /// none is invented, and each garbage region is reported exactly once.
    #[test]
    fn garbage_between_frames_is_reported_once_and_never_loses_a_frame(
        items in prop::collection::vec((specimen_strategy(), prop::collection::vec(any::<u8>(), 0..40)), 1..6),
        chunk in 1usize..64,
    ) {
        let mut stream = Vec::new();
        let mut regions = 0;
        for (frame, garbage) in &items {
            if garbage.iter().any(|&b| b != 0) {
                regions += 1;
            }
            stream.extend_from_slice(garbage);
            stream.extend(wire(frame));
        }
        let mut decoder = FrameDecoder::new();
        let mut frames = Vec::new();
        let mut errors = 0;
        for piece in stream.chunks(chunk) {
            for &b in piece {
                match decoder.push(b) {
                    Some(Ok(f)) => frames.push(f),
                    Some(Err(_)) => errors += 1,
                    None => {}
                }
            }
        }
        prop_assert_eq!(decoder.finish(), None);
        let expected: Vec<Frame> = items.iter().map(|(f, _)| f.clone()).collect();
        prop_assert_eq!(frames, expected);
        prop_assert_eq!(errors, regions);
    }

    /// Every frame has one encoding: the seq or the message id written as a longer varint
    /// (the last byte given a continuation bit, then 0x00) decodes in postcard but is refused.
    #[test]
    fn a_longer_varint_than_needed_is_refused(frame in specimen_strategy(), which in 0usize..2) {
        // A u16 takes at most 3 varint bytes: keep seq below 2^14 so that its varint can grow.
        let frame = Frame { seq: frame.seq & 0x3FFF, ..frame };
        let body = postcard::to_allocvec(&frame).unwrap();
        let seq_len = postcard::to_allocvec(&frame.seq).unwrap().len();
        let id_len = postcard::to_allocvec(&frame.message.id()).unwrap().len();
        let end = if which == 0 { seq_len } else { seq_len + id_len };

        let mut long = body[..end].to_vec();
        long[end - 1] |= 0x80;
        long.push(0);
        long.extend_from_slice(&body[end..]);
        // postcard itself accepts it ...
        prop_assert!(postcard::from_bytes::<Frame>(&long).is_ok());
        // ... the link does not.
        let mut payload = vec![PROTOCOL_VERSION];
        payload.extend_from_slice(&long);
        payload.extend_from_slice(&CRC32.checksum(&payload).to_le_bytes());
        let mut encoded = cobs::encode_vec(&payload);
        prop_assert_eq!(decode_payload(&mut encoded), Err(LinkError::NonCanonical));
    }

    /// Arbitrary bytes never panic the decoder, and whatever it accepts re-encodes to bytes
    /// that decode and re-encode identically.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        let mut decoder = FrameDecoder::new();
        for &b in &bytes {
            if let Some(Ok(frame)) = decoder.push(b) {
                // Compared as bytes: an f32 field may be NaN, which equals nothing.
                let bytes = wire(&frame);
                prop_assert_eq!(wire(&decode_frame(&bytes).unwrap()), bytes);
            }
        }
        let _ = decoder.finish();
    }
}

#[test]
fn decoder_and_frame_sizes_fit_a_small_firmware_stack() {
    use core::mem::size_of;
    // The firmware keeps one decoder per link and a frame or two on its stack.
    let sizes = [
        ("Frame", size_of::<Frame>()),
        ("FrameDecoder", size_of::<FrameDecoder>()),
        (
            "SlcanDevice",
            size_of::<critter_protocol::slcan::SlcanDevice>(),
        ),
        (
            "SampleAssembler",
            size_of::<critter_protocol::assembler::SampleAssembler>(),
        ),
        ("Verifier", size_of::<critter_protocol::auth::Verifier>()),
    ];
    println!("{sizes:?}");
    assert!(size_of::<Frame>() <= 256, "{sizes:?}");
    assert!(size_of::<FrameDecoder>() <= MAX_ENCODED + 32, "{sizes:?}");
    assert!(sizes[2..4].iter().all(|(_, n)| *n <= 128), "{sizes:?}");
    // The verifier holds the key, the session key and the answers of the last requests.
    assert!(sizes[4].1 <= 256, "{sizes:?}");
}

proptest! {
    /// The StateDrop encoder writes what encode_frame writes for the same frame.
    #[test]
    fn state_drops_encode_as_every_frame_does(
        seq in any::<u16>(),
        tick in any::<u32>(),
        time_ms in any::<u32>(),
        sensors in prop::array::uniform32(any::<i16>()),
        more_sensors in prop::array::uniform14(any::<i16>()),
        wheel_commands in any::<[i8; 3]>(),
        action in any::<u8>(),
        mode in prop::sample::select(vec![
            ModeKind::Idle,
            ModeKind::Calibrating,
            ModeKind::Learning,
            ModeKind::Evaluating,
            ModeKind::Stopped,
        ]),
        faults in any::<u8>(),
    ) {
        let mut all = [0i16; 46];
        all[..32].copy_from_slice(&sensors);
        all[32..].copy_from_slice(&more_sensors);
        let drop = StateDrop {
            tick,
            time_ms,
            sensors: RawSensors(all),
            wheel_commands,
            action,
            mode,
            faults,
        };
        let frame = Frame { seq, message: Message::StateDrop(drop) };
        let mut expected = [0u8; MAX_WIRE_FRAME];
        let n = encode_frame(&frame, &mut expected).unwrap();
        let mut got = [0u8; MAX_WIRE_FRAME];
        prop_assert_eq!(encode_state_drop(seq, &drop, &mut got), Ok(n));
        prop_assert_eq!(&got[..n], &expected[..n]);
        prop_assert!(n <= STATE_DROP_MAX_WIRE);
    }
}
