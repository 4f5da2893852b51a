//! Signed control: accepted once; a replay, a flipped bit, an unsigned message and a message of
//! another session are refused and counted; no signed sequence locks the host out. The
//! key-file format and its typed errors.

use critter_protocol::auth::*;
use critter_protocol::link::{decode_frame, encode_frame_array, CRC32, PROTOCOL_VERSION};
use critter_protocol::messages::*;
use proptest::prelude::*;

const KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

fn key() -> Key {
    Key::parse(KEY_HEX).unwrap()
}

const HOST_NONCE: Nonce = [0x11; NONCE_LEN];
const BOOT_NONCE: Nonce = [0x5E; NONCE_LEN];

/// A verifier with a session open for HOST_NONCE, and that session's key as the host derives it.
fn session() -> (Verifier, SessionKey) {
    let mut verifier = Verifier::new(key(), BOOT_NONCE);
    let robot_nonce = verifier.open_session(&HOST_NONCE);
    (
        verifier,
        SessionKey::derive(&key(), &HOST_NONCE, &robot_nonce),
    )
}

#[test]
fn a_signed_control_drop_is_accepted_once_and_its_replay_refused() {
    let mut verifier = Verifier::new(key(), BOOT_NONCE);
    let robot_nonce = verifier.open_session(&HOST_NONCE);
    let mut signer = Signer::new(&key(), &HOST_NONCE, &robot_nonce);
    let session = SessionKey::derive(&key(), &HOST_NONCE, &robot_nonce);
    let drop = signer.sign(ControlDrop::Wheels([21, -21, 0])).unwrap();
    assert_eq!(drop.counter, 1);
    assert_eq!(verifier.verify_control(&drop), Ok(()));
    assert_eq!(
        verifier.verify_control(&drop),
        Err(AuthError::Replayed {
            counter: 1,
            last: 1
        })
    );
    // An older counter, correctly signed, is a replay too.
    let old = sign(&session, 0, ControlDrop::Action(0)).unwrap();
    assert_eq!(
        verifier.verify_control(&old),
        Err(AuthError::Replayed {
            counter: 0,
            last: 1
        })
    );
    let next = signer.sign(ControlDrop::Action(2)).unwrap();
    assert_eq!(verifier.verify_control(&next), Ok(()));
    assert_eq!(verifier.last_counter(), Some(2));
    assert_eq!(
        verifier.refusals(),
        Refusals {
            unsigned: 0,
            bad_tag: 0,
            replayed: 2
        }
    );
}

#[test]
fn unsigned_and_wrongly_keyed_messages_are_refused() {
    let (mut verifier, _) = session();
    let unsigned = Signed {
        counter: 5,
        body: ControlDrop::Action(1),
        tag: None,
    };
    assert_eq!(verifier.verify_control(&unsigned), Err(AuthError::Unsigned));
    let other_key = Key::from_bytes([7; KEY_LEN]);
    let forged = sign(
        &SessionKey::derive(&other_key, &HOST_NONCE, &[0; NONCE_LEN]),
        6,
        ControlDrop::Action(1),
    )
    .unwrap();
    assert_eq!(verifier.verify_control(&forged), Err(AuthError::BadTag));
    // Neither refusal moved the counter floor.
    assert_eq!(verifier.last_counter(), None);
    assert_eq!(
        verifier.refusals(),
        Refusals {
            unsigned: 1,
            bad_tag: 1,
            replayed: 0
        }
    );
}

#[test]
fn commands_that_change_state_need_a_signature_and_queries_do_not() {
    let (mut verifier, session) = session();
    let query = Signed {
        counter: 0,
        body: Request {
            id: 1,
            command: Command::GetStatus,
        },
        tag: None,
    };
    assert_eq!(verifier.verify_command(&query), Ok(()));
    let set = Signed {
        counter: 1,
        body: Request {
            id: 2,
            command: Command::SetMode(Mode::Learn),
        },
        tag: None,
    };
    assert_eq!(verifier.verify_command(&set), Err(AuthError::Unsigned));
    let signed = sign(
        &session,
        1,
        Request {
            id: 3,
            command: Command::SetMode(Mode::Learn),
        },
    )
    .unwrap();
    assert_eq!(verifier.verify_command(&signed), Ok(()));
    assert_eq!(
        verifier.verify_command(&signed),
        Err(AuthError::Replayed {
            counter: 1,
            last: 1
        })
    );
    assert_eq!(NackReason::from(AuthError::Unsigned), NackReason::Unsigned);
    assert_eq!(
        NackReason::from(AuthError::Replayed {
            counter: 1,
            last: 1
        }),
        NackReason::Replayed
    );
    assert_eq!(NackReason::from(AuthError::BadTag), NackReason::BadTag);
}

/// Re-frame a payload after an attacker's edit, with a valid CRC (the CRC is no protection).
fn reframe(payload: &[u8]) -> Vec<u8> {
    let mut p = payload[..payload.len() - 4].to_vec();
    let crc = CRC32.checksum(&p);
    p.extend(crc.to_le_bytes());
    let mut out = vec![0u8; 300];
    let n = cobs::encode(&p, &mut out[1..]);
    out.truncate(n + 2);
    out[n + 1] = 0;
    out
}

#[test]
fn every_flipped_bit_of_a_signed_command_is_refused() {
    let body = Command::SetParameter(Parameter::CalibrationRange {
        sensor: 38,
        min: 14592,
        max: 15101,
    });
    let (verifier, session) = session();
    let frame = Frame {
        seq: 3,
        message: Message::Command(
            sign(
                &session,
                77,
                Request {
                    id: 501,
                    command: body,
                },
            )
            .unwrap(),
        ),
    };
    let (wire, n) = encode_frame_array(&frame).unwrap();
    let mut payload = [0u8; 300];
    let len = cobs::decode(&wire[1..n - 1], &mut payload).unwrap();
    let payload = &payload[..len];
    assert_eq!(payload[0], PROTOCOL_VERSION);
    let mut accepted = 0;
    // Every bit after version and seq (message id, counter, body, tag), CRC recomputed.
    for byte in 2..len - 4 {
        for bit in 0..8 {
            let mut edited = payload.to_vec();
            edited[byte] ^= 1 << bit;
            let Ok(decoded) = decode_frame(&reframe(&edited)) else {
                continue;
            };
            let mut verifier = verifier.clone();
            match decoded.message {
                Message::Command(c) => {
                    if verifier.verify_command(&c).is_ok() {
                        accepted += 1;
                    } else {
                        let r = verifier.refusals();
                        assert_eq!(r.unsigned + r.bad_tag + r.replayed, 1);
                    }
                }
                Message::ControlDrop(c) => assert!(verifier.verify_control(&c).is_err()),
                // A flipped message id can turn it into a message that carries no control.
                _ => {}
            }
        }
    }
    assert_eq!(accepted, 0);
    // The unedited frame verifies.
    let Message::Command(c) = decode_frame(&reframe(payload)).unwrap().message else {
        unreachable!()
    };
    assert_eq!(verifier.clone().verify_command(&c), Ok(()));
}

#[test]
fn tags_match_the_rfc_4231_hmac_construction() {
    // session_key = HMAC-SHA256(key, "critter session v1" ‖ host_nonce ‖ robot_nonce),
    // tag = HMAC-SHA256(session_key, counter_le ‖ postcard(body))[..16]; RFC 4231 test case 2
    // checks the HMAC primitive itself: key "Jefe", data "what do ya want for nothing?".
    use hmac::{Hmac, Mac};
    let mut mac = Hmac::<sha2::Sha256>::new_from_slice(b"Jefe").unwrap();
    mac.update(b"what do ya want for nothing?");
    let full = mac.finalize().into_bytes();
    assert_eq!(full[..4], [0x5b, 0xdc, 0xc1, 0x46]);
    let robot_nonce = [0x22; NONCE_LEN];
    let mut mac = Hmac::<sha2::Sha256>::new_from_slice(key().as_bytes()).unwrap();
    mac.update(b"critter session v1");
    mac.update(&HOST_NONCE);
    mac.update(&robot_nonce);
    let session_bytes = mac.finalize().into_bytes();
    let session = SessionKey::derive(&key(), &HOST_NONCE, &robot_nonce);
    assert_eq!(session.as_bytes()[..], session_bytes[..]);
    let mut mac = Hmac::<sha2::Sha256>::new_from_slice(&session_bytes).unwrap();
    mac.update(&9u64.to_le_bytes());
    mac.update(&[1, 7]); // postcard(ControlDrop::Action(7))
    assert_eq!(
        tag(&session, 9, &ControlDrop::Action(7)).unwrap()[..],
        mac.finalize().into_bytes()[..16]
    );
}

#[test]
fn key_files_parse_or_name_the_fix() {
    assert_eq!(
        Key::parse(&format!("# robot 1\n\n{KEY_HEX}\n")).unwrap(),
        key()
    );
    assert_eq!(Key::parse(&KEY_HEX.to_uppercase()).unwrap(), key());
    assert!(matches!(Key::parse("# nothing\n"), Err(KeyError::Missing)));
    assert!(matches!(
        Key::parse("abcd"),
        Err(KeyError::WrongLength { digits: 4 })
    ));
    assert!(matches!(
        Key::parse(&format!("{}zz", &KEY_HEX[..62])),
        Err(KeyError::NotHex { position: 62 })
    ));
    assert!(matches!(
        Key::parse(&format!("{KEY_HEX}\n{KEY_HEX}")),
        Err(KeyError::ExtraLine)
    ));
    // The cases the Python parser is held to as well (protocol/tests/test_auth.py).
    assert!(matches!(
        Key::parse(&format!("# comment\x0b{KEY_HEX}")),
        Err(KeyError::Missing)
    ));
    assert!(matches!(
        Key::parse(&format!("\x1c{KEY_HEX}")),
        Err(KeyError::NotHex { position: 0 })
    ));
    assert!(matches!(
        Key::parse(&format!("{KEY_HEX}\r{KEY_HEX}")),
        Err(KeyError::NotHex { position: 64 })
    ));
    let dir = std::env::temp_dir().join(format!("critter-key-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("robot.key");
    std::fs::write(&path, key().to_file_text()).unwrap();
    assert_eq!(Key::from_file(&path).unwrap(), key());
    let missing = Key::from_file(&dir.join("absent.key")).unwrap_err();
    assert!(matches!(missing, KeyError::Io(_)));
    assert!(missing.to_string().contains("cannot read the key file"));
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(format!("{:?}", key()), "Key(..)");
}

#[test]
fn every_session_has_its_own_key_and_a_message_of_another_session_is_refused() {
    let mut verifier = Verifier::new(key(), BOOT_NONCE);
    // No session yet: signed messages are refused.
    let stray = sign(
        &SessionKey::derive(&key(), &HOST_NONCE, &[0; NONCE_LEN]),
        1,
        ControlDrop::Action(0),
    )
    .unwrap();
    assert_eq!(verifier.verify_control(&stray), Err(AuthError::NoSession));
    let first = verifier.open_session(&HOST_NONCE);
    let old = SessionKey::derive(&key(), &HOST_NONCE, &first);
    let recorded = sign(
        &old,
        1,
        Request {
            id: 1,
            command: Command::SetMode(Mode::Learn),
        },
    )
    .unwrap();
    assert_eq!(verifier.verify_command(&recorded), Ok(()));
    // The same host nonce again (a replayed Hello) still gets a fresh robot nonce.
    let second = verifier.open_session(&HOST_NONCE);
    assert_ne!(first, second);
    assert_eq!(verifier.last_counter(), None);
    assert_eq!(verifier.verify_command(&recorded), Err(AuthError::BadTag));
    // A reboot (another boot nonce) gives other nonces for the same session numbers.
    let mut rebooted = Verifier::new(key(), [0x5F; NONCE_LEN]);
    assert_ne!(rebooted.open_session(&HOST_NONCE), first);
    assert_eq!(rebooted.verify_command(&recorded), Err(AuthError::BadTag));
    verifier.end_session();
    assert!(!verifier.in_session());
    assert_eq!(
        verifier.verify_command(&recorded),
        Err(AuthError::NoSession)
    );
}

#[test]
fn a_signer_at_the_last_counter_says_to_start_a_new_session() {
    let (mut verifier, _) = session();
    let robot_nonce = verifier.open_session(&HOST_NONCE);
    let mut signer = Signer::new(&key(), &HOST_NONCE, &robot_nonce);
    signer.skip_to(u64::MAX - 1);
    let last = signer.sign(ControlDrop::Action(1)).unwrap();
    assert_eq!(last.counter, u64::MAX);
    assert_eq!(verifier.verify_control(&last), Ok(()));
    assert_eq!(
        signer.sign(ControlDrop::Action(1)),
        Err(AuthError::SessionExhausted)
    );
    // The failed sign did not move the counter.
    assert_eq!(signer.counter(), u64::MAX);
}

/// One step of a host's history: a message signed in the current session with this counter, or
/// a Hello (a new session).
#[derive(Clone, Debug)]
enum Step {
    Signed(u64),
    Hello,
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        8 => any::<u64>().prop_map(Step::Signed),
        2 => prop_oneof![Just(u64::MAX), Just(u64::MAX - 1), Just(0u64), Just(1u64)]
            .prop_map(Step::Signed),
        1 => Just(Step::Hello),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2_000, failure_persistence: None, ..ProptestConfig::default() })]

    /// Item "no lockout": whatever validly signed messages (any counters, including 2^64-1) and
    /// Hellos came before, the host can always get a message accepted: the next counter of
    /// its session if there is one, else a Hello and counter 1 of the new session.
    #[test]
    fn no_sequence_of_signed_messages_locks_the_host_out(history in proptest::collection::vec(step(), 0..40)) {
        let mut verifier = Verifier::new(key(), BOOT_NONCE);
        let mut host_nonce = [0u8; NONCE_LEN];
        let mut session = None;
        for (i, s) in history.iter().enumerate() {
            match s {
                Step::Hello => {
                    host_nonce[..8].copy_from_slice(&(i as u64).to_le_bytes());
                    let robot_nonce = verifier.open_session(&host_nonce);
                    session = Some(SessionKey::derive(&key(), &host_nonce, &robot_nonce));
                }
                Step::Signed(counter) => {
                    if let Some(k) = &session {
                        let _ = verifier.verify_control(&sign(k, *counter, ControlDrop::Action(0)).unwrap());
                    }
                }
            }
        }
        // The host's way forward: continue the session, or open a new one when it is spent.
        let accepted = match (verifier.last_counter(), &session) {
            (Some(last), Some(k)) if last < u64::MAX => {
                verifier.verify_control(&sign(k, last + 1, ControlDrop::Action(0)).unwrap())
            }
            (None, Some(k)) => verifier.verify_control(&sign(k, 1, ControlDrop::Action(0)).unwrap()),
            _ => {
                host_nonce = [0xEE; NONCE_LEN];
                let robot_nonce = verifier.open_session(&host_nonce);
                let mut signer = Signer::new(&key(), &host_nonce, &robot_nonce);
                verifier.verify_control(&signer.sign(ControlDrop::Action(0)).unwrap())
            }
        };
        prop_assert_eq!(accepted, Ok(()));
        // And a fresh session always works, whatever the state of the old one.
        let robot_nonce = verifier.open_session(&[0xDD; NONCE_LEN]);
        let mut signer = Signer::new(&key(), &[0xDD; NONCE_LEN], &robot_nonce);
        prop_assert_eq!(verifier.verify_control(&signer.sign(ControlDrop::Action(0)).unwrap()), Ok(()));
    }
}
