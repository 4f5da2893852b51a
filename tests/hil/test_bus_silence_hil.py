"""A silent robot bus, injected on purpose by a scripted bus peer on the native build's bus
port: the firmware flags it on its own clock (`Fault.BUS_TIMEOUT`), pauses learning, keeps
its StateDrops going, and answers the first tick after the bus returns with a braked safety
stop. From a peer that marks its ticks as lockstep (`TICK_FLAG_LOCKSTEP`: it holds its world
while it is silent) the silence is flagged but stops nothing.
"""

from __future__ import annotations

import time

import can
import pytest

from critter_protocol import bus
from critter_protocol.messages import Command, Fault, Mode, ModeKind, Parameter

pytestmark = pytest.mark.hil

SENSORS = [0] * 46


class ScriptedBus:
    """The robot bus as SLCAN text: motor statuses, 16 sample frames and a TickMarker a tick."""

    def __init__(self, port: int, harness, tick_flags: int) -> None:
        self.sock = harness.connect(port)
        self.sock.settimeout(2.0)
        self.tick_flags = tick_flags
        self.tick = 0
        self.buf = b""
        self.sock.sendall(b"O\r")
        self._line()  # the open's acknowledgement

    def _line(self) -> bytes:
        while b"\r" not in self.buf and b"\x07" not in self.buf:
            chunk = self.sock.recv(4096)
            assert chunk, "the firmware closed the bus"
            self.buf += chunk
        cut = min(i for i in (self.buf.find(b"\r"), self.buf.find(b"\x07")) if i >= 0)
        line, self.buf = self.buf[:cut], self.buf[cut + 1 :]
        return line

    def send_tick(self) -> list[bus.WheelCommand]:
        """One tick; returns the three WheelCommands that answer it."""
        frames = [bus.encode(bus.MotorStatus(m, 0, 0, 0, 0, self.tick & 0xFF)) for m in range(3)]
        frames += bus.sample_messages(self.tick, SENSORS, self.tick_flags)
        text = b"".join(
            b"t%03X%d%s\r" % (f.arbitration_id, f.dlc, bytes(f.data).hex().upper().encode())
            for f in frames
        )
        self.sock.sendall(text)
        commands = []
        while len(commands) < 3:
            line = self._line()
            if line.startswith(b"t"):
                ident, dlc = int(line[1:4], 16), int(line[4:5])
                data = bytes.fromhex(line[5 : 5 + 2 * dlc].decode())
                message = can.Message(arbitration_id=ident, data=data, is_extended_id=False)
                frame = bus.decode(message)
                if isinstance(frame, bus.WheelCommand) and frame.tick_echo == self.tick:
                    commands.append(frame)
        self.tick += 1
        return commands


def run_ticks(robot, peer: ScriptedBus, n: int) -> list[list[bus.WheelCommand]]:
    out = []
    for _ in range(n):
        out.append(peer.send_tick())
        robot.heartbeat()
        time.sleep(0.01)
    return out


@pytest.fixture
def scripted(native_binary, harness):
    proc, host_port, bus_port = harness.start_native(native_binary)
    try:
        robot = harness.handshake(host_port, proc)
        yield robot, bus_port
    finally:
        harness.stop_process(proc)


def test_a_silent_bus_stops_learning_and_brakes_when_it_returns(scripted, harness):
    robot, bus_port = scripted
    # A silence of 1 s is the fault; the pauses of a loaded machine between the ticks below
    # (a heartbeat's round trip each) stay well under it. (At 200 ms, one CI run saw a tick
    # answered with a safety stop before the silence.)
    robot.command(Command.SetParameter(parameter=Parameter.BusSilence(ms=1000)))
    peer = ScriptedBus(bus_port, harness, tick_flags=0)
    robot.set_mode(Mode.Learn())
    first = run_ticks(robot, peer, 30)
    assert all(c.flags == 0 for tick in first for c in tick)
    robot.drops.clear()
    robot.pump(1.6)  # the bus is silent for 1.6 s
    status = robot.status()
    assert status.faults & Fault.BUS_TIMEOUT
    assert status.bus_silence_stops == 1
    assert status.mode == ModeKind.Stopped
    assert robot.drops and all(d.faults & Fault.BUS_TIMEOUT for d in robot.drops[-5:]), (
        "telemetry goes on while the bus is silent"
    )
    back = run_ticks(robot, peer, 20)
    assert all(c.flags == bus.WHEEL_FLAG_BRAKE | bus.WHEEL_FLAG_SAFETY_STOP for c in back[0])
    assert all(c.command == 0 for c in back[0])
    assert all(c.flags == 0 for tick in back[1:] for c in tick)
    status = robot.status()
    assert status.mode == ModeKind.Learning
    assert not status.faults & Fault.BUS_TIMEOUT


def test_a_lockstep_peer_that_pauses_is_flagged_and_not_stopped(scripted, harness):
    robot, bus_port = scripted
    peer = ScriptedBus(bus_port, harness, tick_flags=bus.TICK_FLAG_LOCKSTEP)
    robot.set_mode(Mode.Learn())
    run_ticks(robot, peer, 30)
    robot.pump(0.8)
    status = robot.status()
    assert status.faults & Fault.BUS_TIMEOUT
    assert status.bus_silence_stops == 0
    assert status.mode == ModeKind.Learning
    back = run_ticks(robot, peer, 5)
    assert all(c.flags == 0 for tick in back for c in tick)
