"""Replay across a reboot (the robot restarted, a new session): signed frames recorded from the
link before the restart, a SetMode(Learn) and the signed keep-alives after it, are refused
after it on every board, because every boot draws a new nonce and every Hello starts a new
session whose key the recorded tags were not made with (protocol/src/auth.rs)."""

from __future__ import annotations

import time

import pytest

from critter_protocol.auth import Key
from critter_protocol.client import LinkClient, SocketTransport
from critter_protocol.link import FrameDecoder
from critter_protocol.messages import (
    Command,
    HelloAck,
    HelloVerdict,
    Mode,
    ModeKind,
    Nack,
    NackReason,
)

pytestmark = pytest.mark.hil

KEEP_ALIVES = 30


def boot(board, native_binary, request, harness):
    if board == "native":
        proc, host_port, bus_port = harness.start_native(native_binary)
    else:
        proc, host_port, bus_port = harness.start_qemu(request.getfixturevalue("qemu_image"))
    sim = harness.start_sim(bus_port)
    return proc, sim, host_port


def answers_to(sock, wire: list[bytes], expected: int, timeout: float = 5.0) -> list:
    """Send recorded frames as they were written and collect the robot's answers."""
    decoder = FrameDecoder()
    got = []
    for w in wire:
        sock.sendall(w)
    sock.settimeout(0.05)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(got) < expected:
        try:
            data = sock.recv(4096)
        except TimeoutError:
            continue
        got += [f.message for f in decoder.feed(data) if hasattr(f, "message")]
        got = [m for m in got if isinstance(m, HelloAck | Nack)]
    return got


@pytest.mark.parametrize("board", ["native", "qemu"])
def test_signed_frames_recorded_before_a_restart_are_refused_after_it(
    board, native_binary, request, harness
) -> None:
    proc, sim, host_port = boot(board, native_binary, request, harness)
    try:
        robot = harness.handshake(host_port, proc, timeout=5.0, record=True)
        first_nonce = robot.client.hello_ack.robot_nonce
        robot.client.command(Command.SetMode(mode=Mode.Learn()))
        for _ in range(KEEP_ALIVES):
            robot.client.command(Command.GetStatus(), sign=True)
        status = robot.client.command(Command.GetStatus())
        assert status.mode == ModeKind.Learning, "the recorded session was obeyed"
        recorded = list(robot.client.transport.written)
    finally:
        harness.stop_process(sim)
        harness.stop_process(proc)
    # recorded: the Hello, the SetMode(Learn), the keep-alives, the unsigned GetStatus.
    assert len(recorded) == 3 + KEEP_ALIVES

    proc, sim, host_port = boot(board, native_binary, request, harness)
    try:
        sock = harness.connect(host_port)
        signed = recorded[1 : 2 + KEEP_ALIVES]
        got = answers_to(sock, [recorded[0], *signed], expected=1 + len(signed))
        ack, nacks = got[0], got[1:]
        # The replayed Hello is answered (anyone may say Hello) with a new robot nonce ...
        assert isinstance(ack, HelloAck) and ack.verdict == HelloVerdict.Accepted
        assert ack.robot_nonce != first_nonce
        # ... and every recorded signed frame is refused: none verifies in the new session.
        assert [n.reason for n in nacks] == [NackReason.BadTag] * len(signed)
        client = LinkClient(SocketTransport(sock), Key.from_file(harness.key_file), timeout=5.0)
        client.hello()
        status = client.command(Command.GetStatus())
        assert status.mode != ModeKind.Learning
        assert status.refused_bad_tag == len(signed)
        sock.close()
    finally:
        harness.stop_process(sim)
        harness.stop_process(proc)
