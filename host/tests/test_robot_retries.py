"""Retries on a link that loses frames, against an in-process stand-in for the robot: a lost
command or answer is sent again, re-signed with a fresh counter, and a state change is never
applied twice."""

from __future__ import annotations

from critter.robot import Robot
from critter_protocol.auth import Key, Verifier
from critter_protocol.errors import AuthError, FrameError
from critter_protocol.link import PROTOCOL_VERSION, FrameDecoder, encode_frame
from critter_protocol.messages import (
    Ack,
    Command,
    Frame,
    Hello,
    HelloAck,
    HelloVerdict,
    ModeKind,
    Nack,
    Parameter,
    SignedCommand,
    Status,
    Version,
)

KEY = Key(bytes(range(32)))


class LossyRobot:
    """A robot stand-in as a Transport: it answers Hello, GetStatus, Get/SetParameter, and loses
    the next command or answer of a kind when told to."""

    def __init__(self) -> None:
        self.decoder = FrameDecoder()
        self.verifier = Verifier(KEY)
        self.out = bytearray()
        self.seq = 0
        self.telemetry_period = 2
        self.applied = 0
        self.counters: list[int] = []
        self.lose_command: set[str] = set()
        self.lose_answer: set[str] = set()

    def reply(self, message) -> None:
        self.seq += 1
        self.out += encode_frame(Frame(seq=self.seq, message=message))

    def write(self, data: bytes) -> None:
        for frame in self.decoder.feed(data):
            if isinstance(frame, FrameError):
                continue
            m = frame.message
            if isinstance(m, Hello):
                self.reply(HelloAck(PROTOCOL_VERSION, Version(0, 1, 0), 7,
                                    HelloVerdict.Accepted, self.verifier.last_counter))  # fmt: skip
                continue
            if not isinstance(m, SignedCommand):
                continue
            kind = type(m.body).__name__
            if kind in self.lose_command:
                self.lose_command.discard(kind)
                continue
            try:
                self.verifier.verify_command(m)
            except AuthError:
                self.reply(Nack(frame.seq, 2))
                continue
            if m.tag is not None:
                self.counters.append(m.counter)
            if isinstance(m.body, Command.GetStatus):
                answer = Status(ModeKind.Idle, 0, 0, 1, 0, self.telemetry_period, 500, *[0] * 10)
            elif isinstance(m.body, Command.GetParameter):
                answer = Parameter.TelemetryRate(period_ticks=self.telemetry_period)
            elif isinstance(m.body, Command.SetParameter):
                self.telemetry_period = m.body.parameter.period_ticks
                self.applied += 1
                answer = Ack(frame.seq)
            else:
                continue
            if kind in self.lose_answer:
                self.lose_answer.discard(kind)
                continue
            self.reply(answer)

    def read(self, n: int) -> bytes:
        data, self.out = bytes(self.out[:n]), self.out[n:]
        return data


def robot_on(link: LossyRobot) -> Robot:
    return Robot(link, KEY, link="test", timeout=0.05)


def test_a_lost_answer_is_not_applied_twice() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    link.lose_answer.add("SetParameter")
    robot.set_parameter(Parameter.TelemetryRate(period_ticks=5))
    # The robot applied it once; the host asked (GetParameter) instead of sending it again.
    assert link.applied == 1 and link.telemetry_period == 5
    assert robot.retries == 1


def test_a_lost_command_is_sent_again_with_a_fresh_counter() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    link.lose_command.add("SetParameter")
    robot.set_parameter(Parameter.TelemetryRate(period_ticks=9))
    assert link.applied == 1 and link.telemetry_period == 9
    # Every signed message the robot accepted had a counter above the last: none was refused.
    assert link.counters == sorted(set(link.counters)) and link.verifier.refusals.replayed == 0


def test_a_lost_query_answer_is_asked_again() -> None:
    link = LossyRobot()
    robot = robot_on(link)
    link.lose_answer.add("GetStatus")
    assert robot.status().telemetry_period_ticks == 2
    assert robot.retries == 1
