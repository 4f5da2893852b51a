//! Tests of the robot-bus ports with test doubles for an SLCAN byte stream and a CAN controller.
extern crate std;

use std::collections::VecDeque;
use std::vec;
use std::vec::Vec;

use critter_protocol::bus::{
    BusFrame, CanFrame, MotorStatus, SensorSample, TickMarker, SAMPLE_FRAME_COUNT,
};
use critter_protocol::sensors::SENSOR_COUNT;
use critter_protocol::slcan::encode_frame;

use crate::bank::{BankError, LearnerBank, LearnerHealth, LearnerParams};
use crate::bus_port::{CanPort, ReadInPlace, SlcanPort};
use crate::calibration::SensorRanges;
use crate::robot::{Robot, RobotConfig};
use crate::step_log::CHUNK_BYTES;

struct NoLearners;

impl LearnerBank for NoLearners {
    fn learners(&self) -> usize {
        1
    }
    fn actions(&self) -> usize {
        3
    }
    fn logged_sensors(&self) -> &[u8] {
        &[]
    }
    fn start_episode(&mut self, _: &[i16; SENSOR_COUNT], _: u8) {}
    fn learn(&mut self, _: u8, _: u16, _: &[i16; SENSOR_COUNT]) {}
    fn observe(&mut self, _: &[i16; SENSOR_COUNT], _: u8) {}
    fn greedy_action(&self, _: usize, _: u32) -> u8 {
        1
    }
    fn reward_q16(&self, _: usize, _: &[i16; SENSOR_COUNT]) -> u32 {
        0
    }
    fn weights_len(&self) -> usize {
        0
    }
    fn read_weights(&self, _: usize, _: usize, _: &mut [i32]) -> usize {
        0
    }
    fn write_weights(&mut self, _: usize, _: usize, _: &[i32]) -> usize {
        0
    }
    fn status(&self, _: usize) -> LearnerHealth {
        LearnerHealth::default()
    }
    fn saturations(&self) -> u64 {
        0
    }
    fn weights_crc(&self, _: usize) -> u32 {
        0
    }
    fn apply_ranges(&mut self, _: &SensorRanges) -> Result<(), BankError> {
        Ok(())
    }
    fn reset(&mut self) {}
    fn learner_params(&self, _: usize) -> Option<LearnerParams> {
        None
    }
    fn set_learner_params(&mut self, _: usize, _: LearnerParams) -> Result<(), BankError> {
        Err(BankError::Invalid(
            critter_protocol::messages::Argument::LearnerConfig,
        ))
    }
    fn config_hash(&self) -> u32 {
        0
    }
}

/// A byte stream: what the peer sent, and what the device wrote back.
#[derive(Default)]
struct StreamDouble {
    rx: VecDeque<u8>,
    tx: Vec<u8>,
    /// Bytes one read gives at most (0: all there are), as a UART or a socket cuts a stream.
    max_read: usize,
}

impl embedded_io::ErrorType for StreamDouble {
    type Error = core::convert::Infallible;
}
impl embedded_io::Read for StreamDouble {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let mut n = buf.len().min(self.rx.len());
        if self.max_read > 0 {
            n = n.min(self.max_read);
        }
        for b in buf.iter_mut().take(n) {
            *b = self.rx.pop_front().unwrap();
        }
        Ok(n)
    }
}
impl embedded_io::ReadReady for StreamDouble {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(!self.rx.is_empty())
    }
}
impl embedded_io::Write for StreamDouble {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        self.tx.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A byte stream received into a ring buffer, as a TCP socket holds it: the peer's bytes
/// arrive into the ring as it has room, and are lent where they lie, up to its end.
struct RingDouble {
    ring: Vec<u8>,
    read_at: usize,
    len: usize,
    /// Bytes the peer sent that have not arrived in the ring yet.
    to_come: VecDeque<u8>,
    /// The peer has ended its stream.
    ended: bool,
    tx: Vec<u8>,
}

impl RingDouble {
    fn new(capacity: usize, text: &[u8]) -> Self {
        Self {
            ring: vec![0; capacity],
            read_at: 0,
            len: 0,
            to_come: text.iter().copied().collect(),
            ended: false,
            tx: Vec::new(),
        }
    }

    /// Up to `n` of the peer's bytes arrive (as many as the ring has room for).
    fn arrive(&mut self, n: usize) {
        let capacity = self.ring.len();
        for _ in 0..n.min(capacity - self.len) {
            let Some(byte) = self.to_come.pop_front() else {
                break;
            };
            self.ring[(self.read_at + self.len) % capacity] = byte;
            self.len += 1;
        }
        self.ended = self.to_come.is_empty();
    }
}

impl embedded_io::ErrorType for RingDouble {
    type Error = core::convert::Infallible;
}
impl ReadInPlace for RingDouble {
    fn read_in_place(
        &mut self,
        take: impl FnOnce(&[u8], bool) -> usize,
    ) -> Result<usize, Self::Error> {
        let contiguous = self.len.min(self.ring.len() - self.read_at);
        let bytes = &self.ring[self.read_at..self.read_at + contiguous];
        let n = take(bytes, !self.ended && contiguous == self.len);
        assert!(n <= contiguous);
        self.read_at = (self.read_at + n) % self.ring.len();
        self.len -= n;
        Ok(n)
    }
}
impl embedded_io::ReadReady for RingDouble {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(self.len > 0)
    }
}
impl embedded_io::Write for RingDouble {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        self.tx.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

fn tick_frames(tick: u32) -> Vec<CanFrame> {
    let sensors = [0i16; SENSOR_COUNT];
    let mut frames: Vec<CanFrame> = (0..3u8)
        .map(|motor| {
            BusFrame::MotorStatus(MotorStatus {
                motor,
                speed: 0,
                current: 0,
                temperature: 0,
                faults: 0,
                counter: tick as u8,
            })
            .to_can()
        })
        .collect();
    frames.extend((0..SAMPLE_FRAME_COUNT).map(|k| {
        BusFrame::SensorSample(SensorSample::from_sample(k as u8, tick, &sensors).unwrap()).to_can()
    }));
    frames.push(
        BusFrame::TickMarker(TickMarker {
            sample_counter: tick,
            frame_count: SAMPLE_FRAME_COUNT as u8,
            flags: 0,
        })
        .to_can(),
    );
    frames
}

fn slcan_text(frames: &[CanFrame]) -> Vec<u8> {
    let mut out = Vec::new();
    for f in frames {
        let mut buf = [0u8; 32];
        let n = encode_frame(f, &mut buf).unwrap();
        out.extend_from_slice(&buf[..n]);
    }
    out
}

#[test]
fn slcan_open_then_every_tick_marker_gets_three_wheel_commands() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = SlcanPort::new();
    let mut io = StreamDouble::default();
    // python-can's slcan open: bitrate, empty line, open twice.
    io.rx.extend(b"S6\r\rO\rO\r");
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(port.is_open());
    io.tx.clear();
    for tick in 0..3u32 {
        io.rx.extend(slcan_text(&tick_frames(tick)));
    }
    let poll = port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert_eq!(poll.tick.unwrap().tick, 2);
    let text = std::string::String::from_utf8(io.tx.clone()).unwrap();
    let lines: Vec<&str> = text.split('\r').filter(|l| l.starts_with('t')).collect();
    assert_eq!(lines.len(), 9, "{text:?}");
    // t010 6 <cmd 00> <flags 00> <tick LE>: for tick 2 the echo is 02000000.
    assert_eq!(
        &lines[6..],
        [
            "t0106000002000000",
            "t0116000002000000",
            "t0126000002000000"
        ]
    );
    assert_eq!(port.counters.ticks_answered, 3);
    // Each received t-frame was acknowledged with z\r.
    assert_eq!(text.matches("z\r").count(), 3 * 20);
}

#[test]
fn garbage_on_the_bus_stream_is_refused_and_counted() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = SlcanPort::new();
    let mut io = StreamDouble::default();
    io.rx.extend(b"O\rt7FF1zz\rQQQ\rt1234\r");
    io.rx.extend(vec![b'x'; 200]);
    io.rx.extend(b"\r");
    // An unknown id and a TickMarker of the wrong length decode to errors, counted.
    io.rx
        .extend(slcan_text(&[CanFrame::standard(0x555, &[1, 2]).unwrap()]));
    io.rx
        .extend(slcan_text(&[CanFrame::standard(0x110, &[1]).unwrap()]));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    // Refused lines: the unknown id 7FF with bad hex, "QQQ", a short frame, the overlong one.
    assert_eq!(robot.counters().lines_refused, 4, "{:?}", robot.counters());
    assert_eq!(robot.counters().frames_rejected, 2);
    // Still answers the next tick.
    io.rx.extend(slcan_text(&tick_frames(7)));
    let poll = port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert_eq!(poll.tick.unwrap().tick, 7);
}

#[test]
fn the_bus_stream_cut_anywhere_gives_the_same_answers() {
    // Opening, ticks, refused and over-long lines, line feeds, a remote frame, then more ticks:
    // read whole, and in reads of every size from 1 byte up (lines cut at every place).
    let mut text = b"S6\r\rO\r".to_vec();
    text.extend(slcan_text(&tick_frames(0)));
    text.extend(b"t7FF1zz\rQQQ\r\nt1234\rr1230\r");
    text.extend(vec![b'x'; 40]);
    text.extend(b"\r\n");
    text.extend(slcan_text(&tick_frames(1)));
    text.extend(slcan_text(&[CanFrame::standard(0x555, &[1, 2]).unwrap()]));
    text.extend(slcan_text(&tick_frames(2)));
    let run = |max_read: usize, budget: usize| {
        let mut mem = vec![0u8; 4 * CHUNK_BYTES];
        let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
        let mut port = SlcanPort::new();
        let mut io = StreamDouble {
            max_read,
            ..StreamDouble::default()
        };
        io.rx.extend(&text);
        let mut ticks = 0;
        while !io.rx.is_empty() {
            ticks += port.poll(&mut io, &mut robot, 0, budget).unwrap().ticks;
        }
        (io.tx, ticks, port.counters, robot.counters())
    };
    let whole = run(0, usize::MAX);
    assert_eq!(whole.1, 3);
    assert_eq!(whole.2.ticks_answered, 3);
    assert_eq!(whole.3.lines_refused, 4, "{:?}", whole.3);
    assert_eq!(whole.3.frames_rejected, 2, "{:?}", whole.3);
    for max_read in 1..=text.len() {
        assert_eq!(
            run(max_read, usize::MAX),
            whole,
            "reads of {max_read} bytes"
        );
    }
    for budget in [1, 7, 26, 27, 100, 256] {
        assert_eq!(run(0, budget), whole, "a budget of {budget} bytes");
    }
    // Parsed where they lie in a ring buffer: lines cut by the ring's end and by bytes yet to
    // come, at every place.
    let in_place = |capacity: usize, arrive: usize, budget: usize| {
        let mut mem = vec![0u8; 4 * CHUNK_BYTES];
        let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
        let mut port = SlcanPort::new();
        let mut io = RingDouble::new(capacity, &text);
        let mut ticks = 0;
        let mut polls = 0;
        while !io.to_come.is_empty() || io.len > 0 {
            io.arrive(arrive);
            let poll = port.poll_in_place(&mut io, &mut robot, 0, budget).unwrap();
            assert!(poll.ticks <= 1, "a poll answers one tick at most");
            ticks += poll.ticks;
            polls += 1;
            assert!(polls < 100 * text.len(), "no progress");
        }
        (io.tx, ticks, port.counters, robot.counters())
    };
    for capacity in [32, 33, 61, 100, 4096] {
        for arrive in 1..=text.len() {
            assert_eq!(
                in_place(capacity, arrive, usize::MAX),
                whole,
                "a ring of {capacity} bytes, {arrive} bytes arriving at a time"
            );
        }
    }
    for budget in [1, 7, 26, 27, 100, 256] {
        assert_eq!(
            in_place(4096, text.len(), budget),
            whole,
            "in place, a budget of {budget} bytes"
        );
    }
}

struct CanDouble {
    rx: VecDeque<CanFrame>,
    tx: Vec<CanFrame>,
}

impl embedded_can::nb::Can for CanDouble {
    type Frame = CanFrame;
    type Error = embedded_can::ErrorKind;
    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, Self::Error> {
        self.tx.push(*frame);
        Ok(None)
    }
    fn receive(&mut self) -> nb::Result<CanFrame, Self::Error> {
        self.rx.pop_front().ok_or(nb::Error::WouldBlock)
    }
}

#[test]
fn a_can_controller_driver_drives_the_same_loop() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = CanPort::new(CanDouble {
        rx: tick_frames(41).into_iter().collect(),
        tx: Vec::new(),
    });
    let poll = port.poll(&mut robot, 0);
    assert_eq!(poll.tick.unwrap().tick, 41);
    let ids: Vec<u32> = port.can.tx.iter().map(|f| f.raw_id()).collect();
    assert_eq!(ids, [0x10, 0x11, 0x12]);
    assert_eq!(&port.can.tx[0].payload()[2..6], &41u32.to_le_bytes());
}

// ---------------------------------------------------------------- host link

use critter_protocol::auth::{sign, Key, Nonce, SessionKey};
use critter_protocol::link::{encode_frame as encode_link, FrameDecoder, MAX_WIRE_FRAME};
use critter_protocol::messages::{
    Command, ErrorCode, Frame, Hello, HelloVerdict, Message, Mode as WireMode, NackReason, Request,
    Signed, Version,
};

/// A request with the host's id for it.
fn req(id: u32, command: Command) -> Request {
    Request { id, command }
}

use crate::host_port::HostPort;
use crate::robot::Mode;
use crate::safety::FAULT_BAD_COMMAND;

const KEY: Key = Key::from_bytes([7; 32]);
const BOOT_NONCE: Nonce = [3; 16];
const HOST_NONCE: Nonce = [0x42; 16];

fn wire(seq: u16, message: Message) -> Vec<u8> {
    let mut buf = [0u8; MAX_WIRE_FRAME];
    let n = encode_link(&Frame { seq, message }, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn answers(io: &mut StreamDouble) -> Vec<Message> {
    let mut decoder = FrameDecoder::new();
    let out = io
        .tx
        .iter()
        .filter_map(|b| decoder.push(*b))
        .map(|r| r.expect("the robot sends only good frames").message)
        .collect();
    io.tx.clear();
    out
}

fn hello() -> Message {
    Message::Hello(Hello {
        protocol_version: critter_protocol::link::PROTOCOL_VERSION,
        host_version: Version::default(),
        expected_config_hash: None,
        host_nonce: HOST_NONCE,
    })
}

/// Sends Hello and returns the session key of `key` for the HelloAck's robot nonce.
fn open_session<B: crate::bank::LearnerBank>(
    port: &mut HostPort,
    robot: &mut Robot<'_, B>,
    io: &mut StreamDouble,
    key: &Key,
) -> SessionKey {
    io.rx.extend(wire(0, hello()));
    port.poll(io, robot, 0, usize::MAX).unwrap();
    match &answers(io)[..] {
        [Message::HelloAck(a)] => {
            assert_eq!(a.verdict, HelloVerdict::Accepted);
            SessionKey::derive(key, &HOST_NONCE, &a.robot_nonce)
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn host_link_hello_signed_commands_and_refusals() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = HostPort::new(KEY, BOOT_NONCE);
    let mut io = StreamDouble::default();
    let learn = Command::SetMode(WireMode::Learn);

    // Before Hello: refused, without a stop (nothing was wrong with the command).
    io.rx.extend(wire(
        1,
        Message::Command(Signed {
            counter: 0,
            body: req(1, Command::GetStatus),
            tag: None,
        }),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    match &answers(&mut io)[..] {
        [Message::Nack(n)] => assert_eq!((n.command_seq, n.reason), (1, NackReason::NoHello)),
        other => panic!("{other:?}"),
    }
    let session = open_session(&mut port, &mut robot, &mut io, &KEY);

    // Unsigned state change: Nack Unsigned, and the wheels stop until a valid command.
    io.rx.extend(wire(
        3,
        Message::Command(Signed {
            counter: 1,
            body: req(2, learn.clone()),
            tag: None,
        }),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    match &answers(&mut io)[..] {
        [Message::Nack(n)] => assert_eq!(n.reason, NackReason::Unsigned),
        other => panic!("{other:?}"),
    }
    assert_ne!(robot.safety.flags() & FAULT_BAD_COMMAND, 0);
    assert_eq!(robot.mode(), Mode::Idle);

    // Signed with another key: BadTag.
    let other = SessionKey::derive(&Key::from_bytes([9; 32]), &HOST_NONCE, &[0; 16]);
    let forged = sign(&other, 5, req(3, learn.clone())).unwrap();
    io.rx.extend(wire(4, Message::Command(forged)));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(matches!(&answers(&mut io)[..], [Message::Nack(n)] if n.reason == NackReason::BadTag));

    // Properly signed: Ack, Learning, the stop is lifted.
    io.rx.extend(wire(
        5,
        Message::Command(sign(&session, 5, req(4, learn.clone())).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(matches!(&answers(&mut io)[..], [Message::Ack(a)] if a.command_seq == 5));
    assert_eq!(robot.mode(), Mode::Learning);
    assert_eq!(robot.safety.flags() & FAULT_BAD_COMMAND, 0);

    // The same counter again: Replayed.
    io.rx.extend(wire(
        6,
        Message::Command(sign(&session, 5, req(5, learn)).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(
        matches!(&answers(&mut io)[..], [Message::Nack(n)] if n.reason == NackReason::Replayed)
    );

    // Signed but invalid: Nack InvalidArgument, counted as an invalid command.
    let bad = Command::SetMode(WireMode::Evaluate {
        learner: 200,
        steps: 5,
    });
    io.rx.extend(wire(
        7,
        Message::Command(sign(&session, 6, req(6, bad)).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(matches!(
        &answers(&mut io)[..],
        [Message::Nack(n)] if n.reason == NackReason::InvalidArgument
    ));
    assert_eq!(port.counters.invalid_commands, 4);
    assert_eq!(port.counters.nacks, 5);
}

#[test]
fn undecodable_host_frames_are_reported_and_the_next_frame_is_served() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = HostPort::new(KEY, BOOT_NONCE);
    let mut io = StreamDouble::default();
    let mut corrupted = wire(1, hello());
    corrupted[5] ^= 0x20;
    io.rx.extend(corrupted);
    io.rx.extend(b"\x00garbage\x01\x02\x03\x00");
    io.rx.extend(std::iter::repeat_n(0x55u8, 600));
    io.rx.push_back(0);
    io.rx.extend(wire(2, hello()));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    let got = answers(&mut io);
    let reports = got
        .iter()
        .filter(|m| matches!(m, Message::Error(e) if e.code == ErrorCode::LinkDecode))
        .count();
    // One report per run of bad input: the three bad frames are one run here.
    assert_eq!(reports, 1, "{got:?}");
    assert!(matches!(got.last(), Some(Message::HelloAck(_))));
    assert_eq!(port.counters.link_errors, 1);
}

/// Runs 2 s of ticks (10 ms each) with a host message every 100 ms; returns the last answer.
fn two_seconds_with(
    keep_alive: impl Fn(&SessionKey, u64) -> Message,
) -> (crate::robot::TickOutput, u32) {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = HostPort::new(KEY, BOOT_NONCE);
    let mut io = StreamDouble::default();
    let session = open_session(&mut port, &mut robot, &mut io, &KEY);
    io.rx.extend(wire(
        2,
        Message::Command(sign(&session, 1, req(1, Command::SetMode(WireMode::Learn))).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert_eq!(robot.mode(), Mode::Learning);
    let mut last = None;
    for tick in 0..200u32 {
        let now = u64::from(tick) * 10;
        if tick % 10 == 0 {
            io.rx
                .extend(wire(3 + tick as u16, keep_alive(&session, now)));
            port.poll(&mut io, &mut robot, now, usize::MAX).unwrap();
        }
        for f in tick_frames(tick) {
            if let Some(out) = crate::bus_port::handle_frame(&mut robot, &f, now) {
                last = Some(out);
            }
        }
    }
    (last.unwrap(), robot.safety.counters.host_silence_stops)
}

#[test]
fn unsigned_heartbeats_do_not_keep_the_wheels_going() {
    let (last, stops) = two_seconds_with(|_, now| {
        Message::Heartbeat(critter_protocol::messages::Heartbeat {
            uptime_ms: now as u32,
        })
    });
    assert_ne!(
        last.flags & critter_protocol::bus::WHEEL_FLAG_SAFETY_STOP,
        0
    );
    assert_eq!(last.wheels, [0; 3]);
    assert_eq!(stops, 1);
    // Unsigned queries neither.
    let (last, _) = two_seconds_with(|_, _| {
        Message::Command(Signed {
            counter: 0,
            body: req(1, Command::GetStatus),
            tag: None,
        })
    });
    assert_ne!(
        last.flags & critter_protocol::bus::WHEEL_FLAG_SAFETY_STOP,
        0
    );
}

#[test]
fn a_signed_query_every_100_ms_keeps_the_host_link_alive() {
    let (last, stops) = two_seconds_with(|session, now| {
        Message::Command(sign(session, 10 + now, req(2, Command::GetStatus)).unwrap())
    });
    assert_eq!(last.flags, 0, "no stop");
    assert_eq!(stops, 0);
}

/// The host link's wire bytes a recording attacker keeps: a signed SetMode(Learn) and the
/// signed keep-alives after it, from one session of a robot booted with `boot_nonce`.
fn recorded_session(boot_nonce: Nonce) -> Vec<Vec<u8>> {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = HostPort::new(KEY, boot_nonce);
    let mut io = StreamDouble::default();
    let session = open_session(&mut port, &mut robot, &mut io, &KEY);
    let mut frames = vec![wire(
        1,
        Message::Command(sign(&session, 1, req(1, Command::SetMode(WireMode::Learn))).unwrap()),
    )];
    for counter in 2..32 {
        frames.push(wire(
            counter as u16,
            Message::Command(
                sign(&session, counter, req(counter as u32, Command::GetStatus)).unwrap(),
            ),
        ));
    }
    for f in &frames {
        io.rx.extend(f.iter().copied());
    }
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    // Recorded from a session the robot obeyed.
    assert_eq!(robot.mode(), Mode::Learning);
    frames
}

/// Replays `frames` behind a fresh Hello (the attacker's, with the recorded host nonce) and
/// returns the robot's mode and the Nack reasons.
fn replay_into(port: &mut HostPort, frames: &[Vec<u8>]) -> (Mode, Vec<NackReason>) {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut io = StreamDouble::default();
    io.rx.extend(wire(0, hello()));
    for f in frames {
        io.rx.extend(f.iter().copied());
    }
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    let nacks = answers(&mut io)
        .into_iter()
        .filter_map(|m| match m {
            Message::Nack(n) => Some(n.reason),
            _ => None,
        })
        .collect();
    (robot.mode(), nacks)
}

#[test]
fn signed_frames_recorded_before_a_reboot_are_refused_after_it() {
    let frames = recorded_session([1; 16]);
    // The same robot after a reboot: a new boot nonce.
    let mut rebooted = HostPort::new(KEY, [2; 16]);
    let (mode, nacks) = replay_into(&mut rebooted, &frames);
    assert_eq!(mode, Mode::Idle);
    assert_eq!(nacks, vec![NackReason::BadTag; frames.len()]);
}

#[test]
fn signed_frames_of_an_earlier_session_of_the_same_boot_are_refused() {
    let boot = [1; 16];
    let frames = recorded_session(boot);
    // The recorded session was this boot's first; the replay's Hello opens its second.
    let mut port = HostPort::new(KEY, boot);
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut io = StreamDouble::default();
    open_session(&mut port, &mut robot, &mut io, &KEY);
    let (mode, nacks) = replay_into(&mut port, &frames);
    assert_eq!(mode, Mode::Idle);
    assert_eq!(nacks, vec![NackReason::BadTag; frames.len()]);
}

#[test]
fn a_host_that_used_the_last_counter_gets_a_new_session_from_hello() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = HostPort::new(KEY, BOOT_NONCE);
    let mut io = StreamDouble::default();
    let session = open_session(&mut port, &mut robot, &mut io, &KEY);
    let learn = Command::SetMode(WireMode::Learn);
    io.rx.extend(wire(
        1,
        Message::Command(sign(&session, u64::MAX, req(1, learn.clone())).unwrap()),
    ));
    io.rx.extend(wire(
        2,
        Message::Command(sign(&session, u64::MAX, req(2, Command::GetStatus)).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    match &answers(&mut io)[..] {
        [Message::Ack(_), Message::Nack(n)] => assert_eq!(n.reason, NackReason::Replayed),
        other => panic!("{other:?}"),
    }
    // Nothing above 2^64-1 exists in this session; Hello opens one where 1 is accepted.
    let fresh = open_session(&mut port, &mut robot, &mut io, &KEY);
    assert_ne!(fresh, session);
    io.rx.extend(wire(
        3,
        Message::Command(sign(&fresh, 1, req(1, Command::SetMode(WireMode::Idle))).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(matches!(&answers(&mut io)[..], [Message::Ack(a)] if a.command_seq == 3));
    assert_eq!(robot.mode(), Mode::Idle);
}

#[test]
fn a_retried_command_is_answered_again_and_never_applied_twice() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = HostPort::new(KEY, BOOT_NONCE);
    let mut io = StreamDouble::default();
    let session = open_session(&mut port, &mut robot, &mut io, &KEY);
    let send = |port: &mut HostPort,
                robot: &mut Robot<'_, NoLearners>,
                io: &mut StreamDouble,
                seq,
                counter,
                r| {
        io.rx.extend(wire(
            seq,
            Message::Command(sign(&session, counter, r).unwrap()),
        ));
        port.poll(io, robot, 0, usize::MAX).unwrap();
        answers(io)
    };
    // Request 7 (Learn) is applied and acked ...
    let got = send(
        &mut port,
        &mut robot,
        &mut io,
        1,
        1,
        req(7, Command::SetMode(WireMode::Learn)),
    );
    assert!(matches!(&got[..], [Message::Ack(a)] if (a.command_seq, a.request_id) == (1, 7)));
    assert_eq!(robot.mode(), Mode::Learning);
    // ... the host stops the robot with request 8 ...
    let got = send(
        &mut port,
        &mut robot,
        &mut io,
        2,
        2,
        req(8, Command::SetMode(WireMode::Idle)),
    );
    assert!(matches!(&got[..], [Message::Ack(a)] if a.request_id == 8));
    assert_eq!(robot.mode(), Mode::Idle);
    // ... and a late retry of request 7 (its Ack was lost), re-signed with a fresh counter, is
    // not refused as a replay and not applied again: the same Ack, the robot stays Idle.
    let got = send(
        &mut port,
        &mut robot,
        &mut io,
        3,
        3,
        req(7, Command::SetMode(WireMode::Learn)),
    );
    assert!(matches!(&got[..], [Message::Ack(a)] if (a.command_seq, a.request_id) == (3, 7)));
    assert_eq!(robot.mode(), Mode::Idle);
    // A refused request is refused again on retry, with the same reason.
    let bad = Command::SetMode(WireMode::Evaluate {
        learner: 200,
        steps: 5,
    });
    let first = send(&mut port, &mut robot, &mut io, 4, 4, req(9, bad.clone()));
    let again = send(&mut port, &mut robot, &mut io, 5, 5, req(9, bad));
    for got in [first, again] {
        assert!(
            matches!(&got[..], [Message::Nack(n)] if n.request_id == 9 && n.reason == NackReason::InvalidArgument)
        );
    }
    // A new id is a new command: applied.
    let got = send(
        &mut port,
        &mut robot,
        &mut io,
        6,
        6,
        req(10, Command::SetMode(WireMode::Learn)),
    );
    assert!(matches!(&got[..], [Message::Ack(a)] if a.request_id == 10));
    assert_eq!(robot.mode(), Mode::Learning);
    // A new session forgets the ids: request 7 there is a new command.
    let fresh = open_session(&mut port, &mut robot, &mut io, &KEY);
    io.rx.extend(wire(
        7,
        Message::Command(sign(&fresh, 1, req(8, Command::SetMode(WireMode::Idle))).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(matches!(&answers(&mut io)[..], [Message::Ack(a)] if a.request_id == 8));
    assert_eq!(robot.mode(), Mode::Idle);
}

// ---------------------------------------------------------------- the whole firmware

use critter_protocol::messages::{fault, Argument, ModeKind, NackDetail, Parameter, ParameterId};

use crate::firmware::Firmware;

/// A firmware over NoLearners with a host that said Hello, and an open SLCAN channel.
struct Rig<'a> {
    fw: Firmware<'a, NoLearners>,
    host: StreamDouble,
    bus: StreamDouble,
    session: SessionKey,
    counter: u64,
    seq: u16,
}

impl<'a> Rig<'a> {
    fn new(mem: &'a mut [u8]) -> Self {
        let robot = Robot::new(NoLearners, mem, RobotConfig::default(), 0);
        let mut rig = Self {
            fw: Firmware::new(robot, HostPort::new(KEY, BOOT_NONCE)),
            host: StreamDouble::default(),
            bus: StreamDouble::default(),
            session: SessionKey::derive(&KEY, &HOST_NONCE, &[0; 16]),
            counter: 0,
            seq: 0,
        };
        rig.bus.rx.extend(b"O\r");
        rig.host.rx.extend(wire(0, hello()));
        rig.poll(0);
        let robot_nonce = answers(&mut rig.host)
            .into_iter()
            .find_map(|m| match m {
                Message::HelloAck(a) => Some(a.robot_nonce),
                _ => None,
            })
            .expect("a HelloAck");
        rig.session = SessionKey::derive(&KEY, &HOST_NONCE, &robot_nonce);
        rig.bus.tx.clear();
        rig
    }

    fn poll(&mut self, now_ms: u64) {
        while self.fw.poll(&mut self.host, &mut self.bus, now_ms).unwrap() {}
    }

    /// Sends a signed command at `now_ms`; returns every answer (drops included).
    fn command(&mut self, body: Command, now_ms: u64) -> Vec<Message> {
        self.counter += 1;
        self.seq += 1;
        let signed = sign(&self.session, self.counter, req(self.counter as u32, body)).unwrap();
        self.host
            .rx
            .extend(wire(self.seq, Message::Command(signed)));
        self.poll(now_ms);
        answers(&mut self.host)
    }

    fn reply(&mut self, body: Command, now_ms: u64) -> Message {
        self.command(body, now_ms)
            .into_iter()
            .find(|m| !matches!(m, Message::StateDrop(_)))
            .expect("an answer")
    }

    fn status(&mut self, now_ms: u64) -> critter_protocol::messages::Status {
        match self.reply(Command::GetStatus, now_ms) {
            Message::Status(s) => s,
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn nacks_name_the_argument_the_mode_and_the_faults() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut rig = Rig::new(&mut mem);
    let nack = |m: Message| match m {
        Message::Nack(n) => (n.reason, n.detail),
        other => panic!("{other:?}"),
    };
    let set = |p| Command::SetParameter(p);
    // SafetyTimeout 0 would disable the link-silence stop: refused, and the Nack says which.
    let zero = rig.reply(set(Parameter::SafetyTimeout { ms: 0 }), 0);
    assert_eq!(
        nack(zero),
        (
            NackReason::InvalidArgument,
            Some(NackDetail::Argument(Argument::SafetyTimeout))
        )
    );
    let huge = rig.reply(set(Parameter::BusSilence { ms: 60_000 }), 0);
    assert_eq!(
        nack(huge),
        (
            NackReason::InvalidArgument,
            Some(NackDetail::Argument(Argument::BusSilence))
        )
    );
    assert!(matches!(
        rig.reply(set(Parameter::SafetyTimeout { ms: 400 }), 0),
        Message::Ack(_)
    ));
    assert!(matches!(
        rig.reply(Command::GetParameter(ParameterId::SafetyTimeout), 0),
        Message::Parameter(Parameter::SafetyTimeout { ms: 400 })
    ));
    // Out of Idle: Busy, naming the mode.
    assert!(matches!(
        rig.reply(Command::SetMode(WireMode::Learn), 0),
        Message::Ack(_)
    ));
    let busy = rig.reply(set(Parameter::SafetyTimeout { ms: 500 }), 0);
    assert_eq!(
        nack(busy),
        (NackReason::Busy, Some(NackDetail::Mode(ModeKind::Learning)))
    );
    assert!(matches!(
        rig.reply(Command::GetParameter(ParameterId::SafetyTimeout), 0),
        Message::Parameter(Parameter::SafetyTimeout { ms: 400 })
    ));
    let bad_learner = rig.reply(
        Command::SetMode(WireMode::Evaluate {
            learner: 9,
            steps: 5,
        }),
        0,
    );
    assert_eq!(
        nack(bad_learner),
        (
            NackReason::InvalidArgument,
            Some(NackDetail::Argument(Argument::Learner))
        )
    );
    // Faulted: the Nack carries the active fault bits (here a bus silent for 1 s).
    assert!(matches!(
        rig.reply(Command::SetMode(WireMode::Idle), 0),
        Message::Ack(_)
    ));
    rig.bus.rx.extend(slcan_text(&tick_frames(0)));
    rig.poll(1000);
    let faulted = rig.reply(Command::SetMode(WireMode::Calibrate), 2000);
    assert_eq!(
        nack(faulted),
        (
            NackReason::Faulted,
            Some(NackDetail::Faults(fault::BUS_TIMEOUT))
        )
    );
}

#[test]
fn status_reports_rejected_bus_frames_and_refused_slcan_lines() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut rig = Rig::new(&mut mem);
    let before = rig.status(0);
    assert_eq!(
        (before.bus_frames_rejected, before.slcan_lines_refused),
        (0, 0)
    );
    // 30 frames with unknown ids, 20 of the wrong length, 5 lines that are not SLCAN.
    for i in 0..30u16 {
        rig.bus.rx.extend(slcan_text(&[
            CanFrame::standard(0x500 + i, &[1, 2]).unwrap()
        ]));
    }
    for _ in 0..20 {
        rig.bus.rx.extend(slcan_text(
            &[CanFrame::standard(0x110, &[1, 2, 3]).unwrap()],
        ));
    }
    rig.bus.rx.extend(b"Q\rt12\rxyz\rt0101\rt01\r");
    rig.poll(0);
    let after = rig.status(0);
    assert_eq!(after.bus_frames_rejected, 50);
    assert_eq!(after.slcan_lines_refused, 5);
    assert_eq!(after.bus_errors, 0, "no sample was incomplete");
    assert_eq!(after.bus_silence_ms, 500);
}

#[test]
fn state_drops_go_on_while_the_bus_is_silent_and_carry_the_fault() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut rig = Rig::new(&mut mem);
    let mut drops = Vec::new();
    for tick in 0..10u32 {
        let now = u64::from(tick) * 10;
        rig.bus.rx.extend(slcan_text(&tick_frames(tick)));
        rig.poll(now);
        drops.extend(answers(&mut rig.host));
    }
    assert_eq!(drops.len(), 5, "every second tick");
    // The bus goes quiet: nothing for 2 s of the robot's clock.
    let mut silent = Vec::new();
    for now in (100..2100).step_by(5) {
        rig.poll(now);
        silent.extend(answers(&mut rig.host).into_iter().filter_map(|m| match m {
            Message::StateDrop(d) => Some(d),
            _ => None,
        }));
    }
    // From 500 ms of silence on, a drop every 20 ms, each with the bus fault.
    assert!(silent.len() >= 70 && silent.len() <= 76, "{}", silent.len());
    assert!(silent.iter().all(|d| d.faults & fault::BUS_TIMEOUT != 0));
    assert_eq!(rig.status(2100).bus_silence_stops, 1);
}

#[test]
fn a_bus_never_heard_since_boot_is_flagged_but_stops_nothing() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut rig = Rig::new(&mut mem);
    let status = rig.status(2000);
    assert_ne!(status.faults & fault::BUS_TIMEOUT, 0);
    assert_eq!(status.bus_silence_stops, 0);
    assert_eq!(
        status.mode,
        ModeKind::Idle,
        "no stop: no wheel was ever commanded"
    );
    assert!(matches!(
        rig.reply(Command::SetMode(WireMode::Learn), 2000),
        Message::Ack(_)
    ));
}

#[test]
fn host_silence_is_seen_on_the_clock_without_ticks() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut rig = Rig::new(&mut mem);
    assert!(matches!(
        rig.reply(Command::SetMode(WireMode::Learn), 0),
        Message::Ack(_)
    ));
    // No bus and no host for 1.5 s: the 1 s host timeout is raised by the clock alone.
    for now in (0..1500).step_by(10) {
        rig.poll(now);
    }
    let safety = &rig.fw.robot.safety;
    assert_ne!(safety.flags() & crate::safety::FAULT_HOST_SILENCE, 0);
    assert_eq!(safety.counters.host_silence_stops, 1);
}

#[test]
fn the_firmware_over_a_can_controller_answers_as_over_slcan() {
    let mut slcan_mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut slcan = Rig::new(&mut slcan_mem);
    let mut can_mem = vec![0u8; 4 * CHUNK_BYTES];
    let robot = Robot::new(NoLearners, &mut can_mem, RobotConfig::default(), 0);
    let controller = CanDouble {
        rx: VecDeque::new(),
        tx: Vec::new(),
    };
    let mut can = Firmware::with_can(robot, HostPort::new(KEY, BOOT_NONCE), controller);
    let mut can_host = StreamDouble::default();
    can_host.rx.extend(wire(0, hello()));
    while can.poll_can(&mut can_host, 0).unwrap() {}
    can_host.tx.clear();
    let mut slcan_drops = Vec::new();
    let mut can_drops = Vec::new();
    for tick in 0..10u32 {
        let now = u64::from(tick) * 10;
        let frames = tick_frames(tick);
        slcan.bus.rx.extend(slcan_text(&frames));
        slcan.poll(now);
        slcan_drops.extend(answers(&mut slcan.host));
        can.bus.can.rx.extend(frames);
        while can.poll_can(&mut can_host, now).unwrap() {}
        can_drops.extend(answers(&mut can_host));
    }
    assert_eq!(can_drops.len(), 5, "every second tick");
    assert_eq!(can_drops, slcan_drops);
    let ids: Vec<u32> = can.bus.can.tx.iter().map(|f| f.raw_id()).collect();
    assert_eq!(ids.len(), 30, "three wheel commands per tick");
    assert!(ids.chunks(3).all(|c| c == [0x10, 0x11, 0x12]));
    assert_eq!(&can.bus.can.tx[27].payload()[2..6], &9u32.to_le_bytes());
    assert_eq!(can.bus.transmit_errors, 0);
}
