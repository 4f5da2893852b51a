"""Bad frames and bad commands sent to a running native firmware never crash it: each bad
command gets a Nack with its reason, each undecodable frame an Error(LinkDecode) report, the
robot bus shrugs off garbage, and the counters in Status show all of it (issue 6)."""

from __future__ import annotations

import contextlib
import socket
import time

import pytest

from critter_protocol.auth import Key, SessionKey, sign, unsigned_command
from critter_protocol.bus import sample_messages
from critter_protocol.client import LinkClient, SocketTransport
from critter_protocol.errors import NackError
from critter_protocol.link import encode_frame
from critter_protocol.messages import (
    BehaviourPolicy,
    Command,
    ControlDrop,
    ErrorCode,
    ErrorReport,
    Frame,
    Heartbeat,
    HelloAck,
    Mode,
    ModeKind,
    Nack,
    NackReason,
    Parameter,
    Request,
    StateDrop,
)

pytestmark = pytest.mark.hil


def await_message(robot, predicate, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for frame in robot.client.poll():
            robot.on_frame(frame)
            if predicate(frame.message):
                return frame.message
    raise AssertionError("no such answer from the firmware")


def nack_of(robot, body):
    try:
        robot.command(body)
    except NackError as e:
        return e
    raise AssertionError(f"{body} was accepted")


def test_bad_frames_and_commands_get_nacks_and_are_counted(native_robot, harness) -> None:
    robot, sim = native_robot
    send_raw = robot.client.transport.write

    # --- frames that do not decode: each run of bad input gets one Error(LinkDecode).
    good = encode_frame(Frame(seq=900, message=Heartbeat(uptime_ms=1)))
    bad_crc = bytearray(good)
    bad_crc[4] ^= 0x10
    wrong_version = bytearray(good)
    wrong_version[2] ^= 0x01  # COBS keeps the first data byte (the version) near the start
    garbage = [
        b"\x00not a frame at all\x00",
        bytes(bad_crc),
        bytes(wrong_version),
        b"\x00" + bytes(range(1, 256)) * 2 + b"\x00",  # oversized
        b"\x00\x02\x01\x00",  # truncated: shorter than version + CRC
    ]
    errors_before = robot.status().link_errors
    for blob in garbage:
        send_raw(blob)
        # A good frame between the bad ones ends each bad run.
        robot.client.heartbeat(1)
        report = await_message(
            robot, lambda m: isinstance(m, ErrorReport) and m.code == ErrorCode.LinkDecode
        )
        assert report.detail >= 1
    status = robot.status()
    assert status.link_errors - errors_before == len(garbage)

    # --- commands refused for their signature.
    seq = robot.client.send(unsigned_command(Command.SetMode(mode=Mode.Learn())))
    nack = await_message(robot, lambda m: isinstance(m, Nack) and m.command_seq == seq)
    assert nack.reason == NackReason.Unsigned
    wrong = SessionKey(Key(b"\x55" * 32), bytes(16), robot.client.hello_ack.robot_nonce)
    counter = robot.client.signer.counter + 1
    forged = sign(wrong, counter, Request(id=901, command=Command.GetStatus()))
    forged_set = sign(wrong, counter, Request(id=902, command=Command.SetMode(mode=Mode.Learn())))
    seq = robot.client.send(forged_set)
    nack = await_message(robot, lambda m: isinstance(m, Nack) and m.command_seq == seq)
    assert nack.reason == NackReason.BadTag
    assert forged.tag != forged_set.tag
    # A replay: the last accepted counter again.
    robot.command(Command.SetMode(mode=Mode.Idle()))
    replay = sign(
        robot.client.signer.session_key,
        robot.client.signer.counter,
        Request(id=903, command=Command.SetMode(mode=Mode.Learn())),
    )
    seq = robot.client.send(replay)
    nack = await_message(robot, lambda m: isinstance(m, Nack) and m.command_seq == seq)
    assert nack.reason == NackReason.Replayed

    # --- commands refused for their arguments.
    reasons = {
        "evaluate learner 99": Command.SetMode(mode=Mode.Evaluate(learner=99, steps=10)),
        "evaluate 0 steps": Command.SetMode(mode=Mode.Evaluate(learner=0, steps=0)),
        "range of sensor 99": Command.SetParameter(
            parameter=Parameter.CalibrationRange(sensor=99, min=0, max=1)
        ),
        "inverted range": Command.SetParameter(
            parameter=Parameter.CalibrationRange(sensor=3, min=10, max=-10)
        ),
        "fixed action 7": Command.SetParameter(
            parameter=Parameter.BehaviourPolicy(policy=BehaviourPolicy.Fixed(action=7))
        ),
    }
    for what, body in reasons.items():
        e = nack_of(robot, body)
        assert e.reason == "InvalidArgument", what
    assert nack_of(robot, Command.GetLearnerStatus(learner=42)).reason == "InvalidArgument"
    assert nack_of(robot, Command.ReadLog(log=0, offset=1 << 30, len=16)).reason == (
        "LogUnavailable"
    )
    # Wheel commands past +-25 are refused and stop the wheels.
    seq = robot.client.drive(ControlDrop.Wheels(commands=(60, 0, 0)))
    nack = await_message(robot, lambda m: isinstance(m, Nack) and m.command_seq == seq)
    assert nack.reason == NackReason.InvalidArgument

    # --- a message the robot does not serve.
    robot.client.send(
        StateDrop(
            tick=0,
            time_ms=0,
            sensors=(0,) * 46,
            wheel_commands=(0, 0, 0),
            action=255,
            mode=ModeKind.Idle,
            faults=0,
        )
    )
    report = await_message(
        robot, lambda m: isinstance(m, ErrorReport) and m.code == ErrorCode.Unexpected
    )
    assert report.detail == 0  # StateDrop's message id

    # --- the counters show all of it, and the robot still works.
    s = robot.status()
    assert s.refused_unsigned >= 1 and s.refused_bad_tag >= 1 and s.refused_replayed >= 1
    assert s.invalid_commands >= 3 + len(reasons) + 1
    assert robot.alive() and sim.poll() is None
    robot.command(Command.SetMode(mode=Mode.Idle()))  # a valid signed command re-arms
    assert robot.status().faults & 0x04 == 0
    robot.wait_for(lambda st: st.tick > 100, 20, "the simulator's ticks")
    ticks = robot.status().tick
    robot.pump(0.3)
    assert robot.status().tick > ticks, "the robot keeps answering the simulator"


def test_commands_before_hello_are_refused(native_binary, harness) -> None:
    proc, host_port, _ = harness.start_native(native_binary)
    try:
        sock = harness.connect(host_port)
        client = LinkClient(SocketTransport(sock), Key.from_file(harness.key_file))
        with pytest.raises(NackError) as e:
            client.command(Command.GetStatus())
        assert e.value.reason == "NoHello"
        assert isinstance(client.hello(), HelloAck)
    finally:
        harness.stop_process(proc)


def test_garbage_on_the_robot_bus_is_refused_and_ticks_still_answered(
    native_binary, harness
) -> None:
    proc, _, bus_port = harness.start_native(native_binary)
    try:
        bus = harness.connect(bus_port)
        bus.settimeout(0.2)
        bus.sendall(b"S6\r\rO\r")
        garbage = [b"QQQ\r", b"t7FF1zz\r", b"t1234\r", b"x" * 300 + b"\r", b"T1FFFFFFF9" + b"\r"]
        for line in garbage:
            bus.sendall(line)
        # An unknown id and a TickMarker of the wrong length: valid SLCAN, bad robot-bus frames.
        bus.sendall(b"t5552ABCD\r" + b"t1101FF\r")
        replies = _read_for(bus, 0.3)
        assert replies.count(b"\x07") >= len(garbage), replies
        # Then a proper tick: three WheelCommands come back with TickEcho 77.
        text = b""
        for msg in sample_messages(77, [0] * 46):
            text += b"t%03X%d%s\r" % (msg.arbitration_id, msg.dlc, msg.data.hex().upper().encode())
        bus.sendall(text)
        replies = _read_for(bus, 0.5)
        echo = (77).to_bytes(4, "little").hex().upper().encode()
        for motor in range(3):
            assert b"t01%d6" % motor in replies and echo in replies, replies[-200:]
        assert proc.poll() is None
    finally:
        harness.stop_process(proc)


def _read_for(sock: socket.socket, seconds: float) -> bytes:
    out = b""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        with contextlib.suppress(TimeoutError):
            out += sock.recv(65536)
    return out
