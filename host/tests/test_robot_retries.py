"""Retries on a link that loses frames, against an in-process stand-in for the robot that follows
the wire as the firmware does (firmware/app/src/host_port/commands.rs): every Hello opens a
session in critter_protocol's Verifier, state-changing requests are verified and their answers
remembered by request id, so a lost command or answer is sent again with the same request id,
re-signed with a fresh counter, and a state change is never applied twice."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from critter.errors import CritterError
from critter.robot import RETRIES, Robot
from critter_protocol.auth import COUNTER_MAX, Key, Verifier, nack_reason
from critter_protocol.errors import AuthError, FrameError
from critter_protocol.link import PROTOCOL_VERSION, FrameDecoder, encode_frame
from critter_protocol.messages import (
    SAFETY_TIMEOUT_MS_RANGE,
    Ack,
    Argument,
    Command,
    ErrorCode,
    ErrorReport,
    Fault,
    Frame,
    Hello,
    HelloAck,
    HelloVerdict,
    Mode,
    ModeKind,
    Nack,
    NackDetail,
    NackReason,
    Parameter,
    SignedCommand,
    Status,
    Version,
)

KEY = Key(bytes(range(32)))
BOOT_NONCE = bytes(range(100, 116))


class LossyRobot:
    """A robot stand-in as a Transport: it answers Hello, GetStatus, Get/SetParameter and
    SetMode, and loses the next command or answer of a kind when told to (as many times as
    the kind is listed)."""

    def __init__(self, *, busy: bool = False) -> None:
        self.decoder = FrameDecoder()
        self.verifier = Verifier(KEY, BOOT_NONCE)
        self.busy = busy  # another host holds the link: Error(LinkBusy) to every Hello
        self.out = bytearray()
        self.seq = 0
        self.mode = ModeKind.Idle
        self.faults = 0
        self.telemetry_period = 2
        self.safety_timeout_ms = 500
        self.applied = 0
        self.hellos = 0
        self.counters: list[int] = []
        self.request_ids: list[int] = []  # of every state-changing request that arrived
        self.lose_command: list[str] = []
        self.lose_answer: list[str] = []

    def reply(self, message) -> None:
        self.seq += 1
        self.out += encode_frame(Frame(seq=self.seq, message=message))

    def write(self, data: bytes) -> None:
        for frame in self.decoder.feed(data):
            if not isinstance(frame, FrameError):
                self.receive(frame)

    def receive(self, frame: Frame) -> None:
        m = frame.message
        if isinstance(m, Hello):
            if self.busy:
                self.reply(ErrorReport(code=ErrorCode.LinkBusy, detail=0))
                return
            self.hellos += 1
            robot_nonce = self.verifier.open_session(m.host_nonce)
            self.reply(HelloAck(PROTOCOL_VERSION, Version(0, 1, 0), 7,
                                HelloVerdict.Accepted, robot_nonce))  # fmt: skip
            return
        if not isinstance(m, SignedCommand):
            return
        request, kind = m.body, type(m.body.command).__name__
        if kind in self.lose_command:
            self.lose_command.remove(kind)
            return
        changes_state = request.command.requires_signature()
        try:
            self.verifier.verify_command(m)
        except AuthError as e:
            self.reply(Nack(frame.seq, request.id, nack_reason(e), None))
            return
        if m.tag is not None:
            self.counters.append(m.counter)
        answer = self.answer(frame.seq, request, changes_state)
        if kind in self.lose_answer:
            self.lose_answer.remove(kind)
            return
        self.reply(answer)

    def answer(self, seq: int, request, changes_state: bool):
        command = request.command
        if not changes_state:
            if isinstance(command, Command.GetStatus):
                return Status(self.mode, 0, self.faults, 1, 0, self.telemetry_period,
                              self.safety_timeout_ms, *[0] * 14)  # fmt: skip
            return Parameter.TelemetryRate(period_ticks=self.telemetry_period)
        self.request_ids.append(request.id)
        recalled = self.verifier.recall(request.id)
        if recalled is True:
            return Ack(seq, request.id)
        if recalled is not None:
            return Nack(seq, request.id, recalled, None)
        reason, detail = self.apply(command)
        self.verifier.remember(request.id, True if reason is None else reason)
        return Ack(seq, request.id) if reason is None else Nack(seq, request.id, reason, detail)

    def apply(self, command) -> tuple[NackReason | None, object]:
        if self.faults:
            return NackReason.Faulted, NackDetail.Faults(faults=self.faults)
        if isinstance(command, Command.SetMode):
            self.mode = ModeKind.Learning if isinstance(command.mode, Mode.Learn) else ModeKind.Idle
            self.applied += 1
            return None, None
        p = command.parameter
        if isinstance(p, Parameter.SafetyTimeout):
            lo, hi = SAFETY_TIMEOUT_MS_RANGE
            if not lo <= p.ms <= hi:
                return NackReason.InvalidArgument, NackDetail.Argument(Argument.SafetyTimeout)
            if self.mode != ModeKind.Idle:
                return NackReason.Busy, NackDetail.Mode(mode=self.mode)
            self.safety_timeout_ms = p.ms
        else:
            self.telemetry_period = p.period_ticks
        self.applied += 1
        return None, None

    def read(self, n: int) -> bytes:
        data, self.out = bytes(self.out[:n]), self.out[n:]
        return data


def robot_on(link: LossyRobot) -> Robot:
    return Robot(link, KEY, link="test", timeout=0.05)


def test_a_lost_answer_is_answered_again_not_applied_twice() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    link.lose_answer += ["SetParameter"] * 3
    robot.set_parameter(Parameter.TelemetryRate(period_ticks=5))
    # Four copies arrived, all with one request id and each under a new counter; the robot
    # applied the first and answered the last from memory.
    assert link.applied == 1 and link.telemetry_period == 5
    assert len(link.request_ids) == 4 and len(set(link.request_ids)) == 1
    assert link.counters == sorted(set(link.counters)) and link.verifier.refusals.replayed == 0
    assert robot.retries == 3


def test_a_lost_command_is_sent_again_with_a_fresh_counter() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    link.lose_command.append("SetParameter")
    robot.set_parameter(Parameter.TelemetryRate(period_ticks=9))
    assert link.applied == 1 and link.telemetry_period == 9
    # Every signed message the robot accepted had a counter above the last: none was refused.
    assert link.counters == sorted(set(link.counters)) and link.verifier.refusals.replayed == 0
    assert robot.retries == 1


def test_each_command_is_a_new_request_applied_once() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    robot.set_parameter(Parameter.TelemetryRate(period_ticks=3))
    link.lose_answer.append("SetMode")
    robot.set_mode(Mode.Idle())
    robot.set_parameter(Parameter.TelemetryRate(period_ticks=3))
    assert link.applied == 3
    assert len(set(link.request_ids)) == 3


def test_a_lost_query_answer_is_asked_again() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    link.lose_answer.append("GetStatus")
    assert robot.status().telemetry_period_ticks == 2
    assert robot.retries == 1


def test_a_state_change_never_answered_is_an_error_that_says_to_check() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    link.lose_answer += ["SetParameter"] * 20
    with pytest.raises(CritterError, match="check `critter status` before repeating it"):
        robot.set_parameter(Parameter.TelemetryRate(period_ticks=4))
    assert link.applied == 1


def test_a_spent_session_says_hello_again_and_carries_on() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    first = robot.hello_ack.robot_nonce
    assert robot.client.signer is not None
    robot.client.signer.counter = COUNTER_MAX
    robot.set_parameter(Parameter.TelemetryRate(period_ticks=6))
    assert link.hellos == 2 and robot.hello_ack.robot_nonce != first
    assert link.applied == 1 and link.telemetry_period == 6
    assert link.counters[-1] == 1, "the new session counts from 1"


def test_nack_details_name_the_fix() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    with pytest.raises(CritterError, match=r"SafetyTimeout\): safety_timeout must be 200\.\."):
        robot.set_parameter(Parameter.SafetyTimeout(ms=100))
    robot.set_mode(Mode.Learn())
    with pytest.raises(CritterError, match="in Learning; run `critter idle`"):
        robot.set_parameter(Parameter.SafetyTimeout(ms=300))
    link.faults = int(Fault.MOTOR | Fault.BUS_TIMEOUT)
    with pytest.raises(CritterError, match=r"faults active \(motor, bus_timeout\)"):
        robot.set_mode(Mode.Idle())
    assert robot.stats.nacks == 3 and link.safety_timeout_ms == 500


def test_a_second_host_connection_is_told_the_link_is_busy() -> None:
    with pytest.raises(CritterError, match="already has a host connection") as e:
        robot_on(LossyRobot(busy=True))
    assert "\n" not in str(e.value)


def test_after_a_cut_only_a_stop_is_repeated_in_the_new_session(monkeypatch) -> None:
    link = LossyRobot()
    # Reopening the link reaches the same robot: a new Hello, a new session.
    monkeypatch.setattr("critter.robot.open_transport", lambda settings: link)
    robot = Robot(link, KEY, link="test", timeout=0.02, settings=SimpleNamespace())
    robot.set_mode(Mode.Learn())
    every_attempt = 1 + RETRIES
    link.lose_answer += ["SetMode"] * every_attempt
    robot.set_mode(Mode.Idle())
    assert link.hellos == 2 and link.mode == ModeKind.Idle and robot.reconnects == 1
    link.lose_answer += ["SetParameter"] * every_attempt
    with pytest.raises(CritterError, match="check `critter status` before repeating it"):
        robot.set_parameter(Parameter.TelemetryRate(period_ticks=7))
    assert link.hellos == 2 and link.telemetry_period == 7
    # Learn once, Idle once in each session (harmless), the parameter once and never again.
    assert link.applied == 4
