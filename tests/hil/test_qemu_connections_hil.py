"""The QEMU board's UARTs have one peer each by construction: QEMU's `-serial tcp:...,server`
serves one client and leaves a second one waiting, unserved, until the first closes. A second
host is connected at the TCP level but hears nothing and disturbs nothing; once the first
host leaves, it is served.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from critter_protocol.auth import Key
from critter_protocol.client import LinkClient, SocketTransport
from critter_protocol.messages import Command, ModeKind

pytestmark = [pytest.mark.hil]

ROOT = Path(__file__).resolve().parents[2]


def test_a_second_host_waits_unserved_until_the_first_leaves(qemu_image, harness) -> None:
    host_port, bus_port = harness.free_port(), harness.free_port()
    qemu = subprocess.Popen(
        [
            str(ROOT / "firmware" / "boards" / "qemu" / "run-qemu.sh"),
            str(qemu_image),
            str(host_port),
            str(bus_port),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = harness.handshake(host_port, qemu, timeout=5.0)
        second = harness.connect(host_port)
        second.settimeout(1.0)
        with pytest.raises(TimeoutError):
            second.recv(64)
        assert first.status().mode == ModeKind.Idle, "the first host is served as before"
        first.client.transport.sock.close()
        time.sleep(0.3)
        key = Key.from_file(harness.key_file)
        client = LinkClient(SocketTransport(second), key, timeout=5.0)
        assert client.hello().verdict.name == "Accepted"
        assert client.command(Command.GetStatus(), sign=True).mode == ModeKind.Idle
    finally:
        harness.stop_process(qemu)
