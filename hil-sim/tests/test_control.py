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
    assert "finite number" in ask(b'{"op": "set_pose", "x": 1' + b"0" * 400 + b"}")["error"]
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
