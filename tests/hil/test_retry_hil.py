"""A retried command against the native firmware: the retry of a request whose Ack was lost is
re-signed with a fresh counter (not refused as a replay) and answered with the same Ack,
without the command being applied a second time (protocol/src/messages.rs Request)."""

from __future__ import annotations

import time

import pytest

from critter_protocol.messages import Ack, Command, Mode, ModeKind, Request

pytestmark = pytest.mark.hil


def ack_of(robot, request_id: int, timeout: float = 2.0) -> Ack:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for frame in robot.client.poll():
            robot.on_frame(frame)
            m = frame.message
            if isinstance(m, Ack) and m.request_id == request_id:
                return m
    raise AssertionError(f"no Ack of request {request_id}")


def test_a_retry_of_an_applied_command_is_acked_again_and_not_reapplied(native_robot) -> None:
    robot, _ = native_robot
    client = robot.client
    refused_before = robot.status().refused_replayed
    learn = Request(id=50_000, command=Command.SetMode(mode=Mode.Learn()))
    client.send(client.signer.sign(learn))
    first = ack_of(robot, learn.id)
    assert robot.status().mode == ModeKind.Learning
    # The host did not see that Ack (say), and meanwhile another request stopped the robot.
    robot.command(Command.SetMode(mode=Mode.Idle()))
    assert robot.status().mode == ModeKind.Idle
    # The retry of request 50000: a fresh counter, the same id.
    seq = client.send(client.signer.sign(learn))
    again = ack_of(robot, learn.id)
    assert again.command_seq == seq and again.request_id == first.request_id
    status = robot.status()
    assert status.mode == ModeKind.Idle, "the retried command was applied a second time"
    assert status.refused_replayed == refused_before, "a legitimate retry was refused"
