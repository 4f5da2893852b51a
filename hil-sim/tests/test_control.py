"""The JSON-lines test-control side channel."""

import json
import socket
import time

import can
import pytest

from critter_protocol import bus as protocol_bus
from critter_sim.control import ControlServer
from critter_sim.robot_bus import BusRunner, RobotBusLayout
from critter_sim.simulator import Simulator

LAYOUT = RobotBusLayout()


class EchoFirmware(can.BusABC):
    """Answers each tick with STOP once any of its frames arrives (peeking at the simulator's
    tick, so that lost frames do not stall lockstep), and records frame ids."""

    def __init__(self, sim):
        super().__init__(channel="echo")
        self.sim, self.answered = sim, -1
        self.replies, self.ids = [], []

    def send(self, msg, timeout=None):
        self.ids.append(msg.arbitration_id)
        n = self.sim.tick
        if n != self.answered:
            self.answered = n
            for m in range(3):
                data = protocol_bus.pack(0x10 + m, 0, 0, n)
                self.replies.append(can.Message(arbitration_id=0x10 + m, data=data,
                                                is_extended_id=False))  # fmt: skip

    def _recv_internal(self, timeout):
        return (self.replies.pop(0) if self.replies else None), False


def wait_until(condition, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


@pytest.fixture
def channel():
    """A running lockstep world with its control server; yields (runner, bus, ask)."""
    sim = Simulator("lab", seed=1)
    bus = EchoFirmware(sim)
    runner = BusRunner(sim, bus)
    server = ControlServer(runner).start()
    runner.start(None)
    conn = socket.create_connection(("127.0.0.1", server.port), timeout=5)
    lines = conn.makefile("rwb")

    def ask(request):
        raw = request if isinstance(request, bytes) else json.dumps(request).encode()
        lines.write(raw + b"\n")
        lines.flush()
        return json.loads(lines.readline())

    ask.port = server.port
    try:
        yield runner, bus, ask
    finally:
        runner.stop()
        conn.close()
        server.close()
        bus.shutdown()


def test_control_channel_sets_pose_pauses_injects_faults_and_stops(channel):
    runner, bus, ask = channel
    assert ask({"op": "pause"})["ok"]
    t0 = ask({"op": "state"})["state"]["tick"]
    assert ask({"op": "state"})["state"]["tick"] == t0  # paused: no ticks
    assert ask({"op": "set_pose", "x": 1.0, "y": 1.0, "heading_deg": 180})["ok"]
    state = ask({"op": "state"})["state"]
    assert (state["x"], state["y"], round(state["heading_deg"])) == (1.0, 1.0, 180)
    assert ask({"op": "stick_sensor", "sensor": "MagX", "value": -7})["ok"]
    assert ask({"op": "silence_motor", "motor": 2})["ok"]
    assert ask({"op": "resume"})["ok"]
    wait_until(lambda: ask({"op": "state"})["state"]["tick"] >= t0 + 20)
    assert ask({"op": "reading"})["reading"][13] == -7
    assert ask({"op": "pause"})["ok"]
    bus.ids.clear()
    assert ask({"op": "resume"})["ok"]
    wait_until(lambda: len(bus.ids) >= 200)
    assert 0x22 not in bus.ids and 0x21 in bus.ids  # motor 2 is silent
    assert ask({"op": "stats"})["stats"]["frames_lost"] == 0
    assert ask({"op": "frame_faults", "loss_rate": 0.3})["ok"]
    wait_until(lambda: ask({"op": "stats"})["stats"]["frames_lost"] >= 50)
    assert ask({"op": "frame_faults", "loss_rate": 0.0})["ok"]
    # Errors are replies, not crashes.
    assert "unknown op" in ask({"op": "fly"})["error"]
    assert "not JSON" in ask(b"{nope")["error"]
    assert '"motor" must be 0, 1 or 2' in ask({"op": "silence_motor", "motor": 7})["error"]
    assert "MagZz" in ask({"op": "stick_sensor", "sensor": "MagZz"})["error"]
    assert "must be a number" in ask({"op": "set_pose", "x": "far"})["error"]
    # A NaN (Python's json writes and reads it) is refused, and the world is left as it was:
    # a NaN pose used to reach the sensor model and end the simulator.
    before = ask({"op": "state"})["state"]
    for key in ("x", "y", "heading_deg"):
        reply = ask(f'{{"op": "set_pose", "{key}": NaN}}'.encode())
        assert "must be a finite number" in reply["error"], reply
    # An integer too large for a float, JSON nested too deep, a bool for an index: replies.
    assert "401 digits" in ask(b'{"op": "set_pose", "x": 1' + b"0" * 400 + b"}")["error"]
    # A flag that is not a bool, a float for an index, bytes that are not UTF-8, a sensor
    # index out of range: replies naming what is expected, the world unchanged.
    silent = {"op": "silence_motor", "motor": 1, "silent": "false"}
    assert '"silent" must be true or false' in ask(silent)["error"]
    assert "must be 0, 1 or 2" in ask({"op": "silence_motor", "motor": 1.0})["error"]
    assert ask({"op": "state"})["state"]["motors"][1]["silent"] is False
    assert "not JSON: a request is UTF-8 text" in ask(b"\xff\xfe{}")["error"]
    assert "out of range" in ask({"op": "unstick_sensor", "sensor": 12345})["error"]
    assert "nested too deep" in ask(b"[" * 100_000 + b"]" * 100_000)["error"]
    assert "must be 0, 1 or 2" in ask({"op": "silence_motor", "motor": True})["error"]
    assert "sensor name" in ask({"op": "stick_sensor", "sensor": True})["error"]
    wait_until(lambda: ask({"op": "state"})["state"]["tick"] >= before["tick"] + 20)
    after = ask({"op": "state"})["state"]
    assert all(after[k] == after[k] for k in ("x", "y", "heading_deg"))  # no NaN
    assert ask({"op": "stop"})["ok"]
    stats = runner.join(5)
    assert stats.ticks > 20


def test_a_world_parked_at_a_tick_stays_parked_through_changes_until_resumed(channel):
    _runner, _bus, ask = channel
    assert ask({"op": "pause"})["ok"] and ask({"op": "state"})["parked"] is True
    t0 = ask({"op": "state"})["state"]["tick"]
    target = t0 + 50
    assert ask({"op": "pause_at", "tick": target})["ok"]
    assert ask({"op": "resume"})["ok"]
    wait_until(lambda: ask({"op": "reading"})["parked"])
    assert ask({"op": "reading"})["tick"] == target
    # A change to a parked world leaves it parked (it used to resume it).
    assert ask({"op": "set_pose", "heading_deg": 90})["ok"]
    assert ask({"op": "silence_motor", "motor": 1, "silent": False})["ok"]
    time.sleep(0.1)
    state = ask({"op": "state"})
    assert state["parked"] is True and state["state"]["tick"] == target
    assert round(state["state"]["heading_deg"]) == 90
    # A second pause of a parked world returns at once and changes nothing.
    assert ask({"op": "pause"})["tick"] == target
    assert ask({"op": "resume"})["ok"]
    wait_until(lambda: ask({"op": "state"})["state"]["tick"] > target + 10)
    assert ask({"op": "state"})["parked"] is False
    for bad in (-1, "soon", 2.5, True, None):
        assert '"tick" must be' in ask({"op": "pause_at", "tick": bad})["error"]


def test_an_endless_line_is_refused_and_a_client_gone_before_its_reply_is_dropped(channel):
    """A line with no newline is not buffered for ever: past MAX_LINE the client gets one
    error and is hung up on. A client that sends and resets its connection at once costs the
    server nothing but that connection; the channel keeps answering others."""
    import contextlib
    import struct

    from critter_sim.control import MAX_LINE

    _runner, _bus, ask = channel
    port = ask.port
    endless = socket.create_connection(("127.0.0.1", port), timeout=5)
    with endless:
        with contextlib.suppress(OSError):  # the server may hang up before it all went out
            endless.sendall(b"1" * (MAX_LINE + 4096))
        reply = endless.makefile("rb").readline()
    assert b"at most" in reply, reply
    for _ in range(5):
        gone = socket.create_connection(("127.0.0.1", port), timeout=5)
        gone.sendall(b'{"op": "set_pose", "x": 1.3}\n' * 50)
        gone.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        gone.close()
    assert ask({"op": "state"})["ok"]
