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
use crate::bus_port::{CanPort, SlcanPort};
use crate::calibration::SensorRanges;
use crate::robot::{Robot, RobotConfig};
use crate::step_log::CHUNK_BYTES;

struct NoLearners;

impl LearnerBank for NoLearners {
    fn learners(&self) -> usize {
        1
    }
    fn logged_sensors(&self) -> &[u8] {
        &[]
    }
    fn start_episode(&mut self, _: &[i16; SENSOR_COUNT], _: u8) {}
    fn learn(&mut self, _: u8, _: u16, _: &[i16; SENSOR_COUNT]) {}
    fn observe(&mut self, _: &[i16; SENSOR_COUNT], _: u8) {}
    fn greedy_action(&self, _: usize) -> u8 {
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
        Err(BankError::InvalidConfig)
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
}

impl embedded_io::ErrorType for StreamDouble {
    type Error = core::convert::Infallible;
}
impl embedded_io::Read for StreamDouble {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let n = buf.len().min(self.rx.len());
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
    assert!(port.counters.lines_refused >= 4, "{:?}", port.counters);
    assert_eq!(robot.counters().frames_rejected, 2);
    // Still answers the next tick.
    io.rx.extend(slcan_text(&tick_frames(7)));
    let poll = port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert_eq!(poll.tick.unwrap().tick, 7);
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

use critter_protocol::auth::{sign, Key};
use critter_protocol::link::{encode_frame as encode_link, FrameDecoder, MAX_WIRE_FRAME};
use critter_protocol::messages::{
    Command, ErrorCode, Frame, Hello, HelloVerdict, Message, Mode as WireMode, NackReason, Signed,
    Version,
};

use crate::host_port::HostPort;
use crate::robot::Mode;
use crate::safety::FAULT_BAD_COMMAND;

const KEY: Key = Key::from_bytes([7; 32]);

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
    })
}

#[test]
fn host_link_hello_signed_commands_and_refusals() {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = HostPort::new(KEY);
    let mut io = StreamDouble::default();
    let learn = Command::SetMode(WireMode::Learn);

    // Before Hello: refused, without a stop (nothing was wrong with the command).
    io.rx.extend(wire(
        1,
        Message::Command(Signed {
            counter: 0,
            body: Command::GetStatus,
            tag: None,
        }),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    match &answers(&mut io)[..] {
        [Message::Nack(n)] => assert_eq!((n.command_seq, n.reason), (1, NackReason::NoHello)),
        other => panic!("{other:?}"),
    }
    io.rx.extend(wire(2, hello()));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    match &answers(&mut io)[..] {
        [Message::HelloAck(a)] => assert_eq!(a.verdict, HelloVerdict::Accepted),
        other => panic!("{other:?}"),
    }

    // Unsigned state change: Nack Unsigned, and the wheels stop until a valid command.
    io.rx.extend(wire(
        3,
        Message::Command(Signed {
            counter: 1,
            body: learn.clone(),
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
    let forged = sign(&Key::from_bytes([9; 32]), 5, learn.clone()).unwrap();
    io.rx.extend(wire(4, Message::Command(forged)));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(matches!(&answers(&mut io)[..], [Message::Nack(n)] if n.reason == NackReason::BadTag));

    // Properly signed: Ack, Learning, the stop is lifted.
    io.rx.extend(wire(
        5,
        Message::Command(sign(&KEY, 5, learn.clone()).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(matches!(&answers(&mut io)[..], [Message::Ack(a)] if a.command_seq == 5));
    assert_eq!(robot.mode(), Mode::Learning);
    assert_eq!(robot.safety.flags() & FAULT_BAD_COMMAND, 0);

    // The same counter again: Replayed.
    io.rx
        .extend(wire(6, Message::Command(sign(&KEY, 5, learn).unwrap())));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert!(
        matches!(&answers(&mut io)[..], [Message::Nack(n)] if n.reason == NackReason::Replayed)
    );

    // Signed but invalid: Nack InvalidArgument, counted as an invalid command.
    let bad = Command::SetMode(WireMode::Evaluate {
        learner: 200,
        steps: 5,
    });
    io.rx
        .extend(wire(7, Message::Command(sign(&KEY, 6, bad).unwrap())));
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
    let mut port = HostPort::new(KEY);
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
fn two_seconds_with(keep_alive: impl Fn(u64) -> Message) -> (crate::robot::TickOutput, u32) {
    let mut mem = vec![0u8; 4 * CHUNK_BYTES];
    let mut robot = Robot::new(NoLearners, &mut mem, RobotConfig::default(), 0);
    let mut port = HostPort::new(KEY);
    let mut io = StreamDouble::default();
    io.rx.extend(wire(1, hello()));
    io.rx.extend(wire(
        2,
        Message::Command(sign(&KEY, 1, Command::SetMode(WireMode::Learn)).unwrap()),
    ));
    port.poll(&mut io, &mut robot, 0, usize::MAX).unwrap();
    assert_eq!(robot.mode(), Mode::Learning);
    let mut last = None;
    for tick in 0..200u32 {
        let now = u64::from(tick) * 10;
        if tick % 10 == 0 {
            io.rx.extend(wire(3 + tick as u16, keep_alive(now)));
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
    let (last, stops) = two_seconds_with(|now| {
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
    let (last, _) = two_seconds_with(|_| {
        Message::Command(Signed {
            counter: 0,
            body: Command::GetStatus,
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
    let (last, stops) =
        two_seconds_with(|now| Message::Command(sign(&KEY, 10 + now, Command::GetStatus).unwrap()));
    assert_eq!(last.flags, 0, "no stop");
    assert_eq!(stops, 0);
}
