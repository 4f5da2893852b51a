"""The simulator on the robot bus: DBC layout, lockstep determinism, faults, real time,
a firmware-free loop on python-can's virtual bus and the slcan path over a real TCP socket."""

import random
import socket
import threading
import time
import uuid

import can
import cantools
import pytest

from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES
from critter_sim.robot_bus import (
    BusRunner,
    ReplyTimeoutError,
    RobotBusLayout,
    close_bus,
    dbc_path,
    open_bus,
)
from critter_sim.simulator import Simulator
from critter_sim.slcan_bus import BufferedSlcanBus, BusWriteAborted

DB = cantools.database.load_file(str(dbc_path()))
LAYOUT = RobotBusLayout()
ACTIONS = ((0, 0, 0), (10, 10, 10), (-10, -10, -10))  # STOP, SPIN LEFT, SPIN RIGHT


class ScriptedFirmware(can.BusABC):
    """An in-process bus whose far end answers every TickMarker with seeded random commands
    (the thesis behaviour) and records every frame the simulator sends."""

    def __init__(self, seed=0, decision_ticks=10, **kwargs):
        super().__init__(channel="scripted", **kwargs)
        self.rng = random.Random(seed)
        self.sent = []
        self.replies = []
        self.action = 0
        self.decision_ticks = decision_ticks

    def send(self, msg, timeout=None):
        self.sent.append((msg.arbitration_id, bytes(msg.data)))
        if msg.arbitration_id == 0x110:
            n = DB.decode_message(0x110, msg.data)["SampleCounter"]
            if n % self.decision_ticks == 0 and self.rng.random() >= 0.5:
                self.action = self.rng.randrange(3)
            for m in range(3):
                data = DB.get_message_by_name(f"WheelCommand{m}").encode(
                    {"Command": ACTIONS[self.action][m], "Flags": 0, "TickEcho": n}
                )
                self.replies.append(can.Message(arbitration_id=0x10 + m, data=data,
                                                is_extended_id=False))  # fmt: skip

    def _recv_internal(self, timeout):
        if self.replies:
            return self.replies.pop(0), False
        return None, False


class PeekingFirmware(ScriptedFirmware):
    """Answers each tick once, whatever frames arrive, by peeking at the simulator's tick, so
    that lost or corrupted TickMarkers do not stall lockstep while frame faults are measured."""

    def __init__(self, sim, **kwargs):
        super().__init__(**kwargs)
        self.sim, self.answered = sim, -1

    def send(self, msg, timeout=None):
        self.sent.append((msg.arbitration_id, bytes(msg.data)))
        n = self.sim.tick
        if n != self.answered:
            self.answered = n
            for m in range(3):
                data = DB.get_message_by_name(f"WheelCommand{m}").encode(
                    {"Command": 0, "Flags": 0, "TickEcho": n}
                )
                self.replies.append(can.Message(arbitration_id=0x10 + m, data=data,
                                                is_extended_id=False))  # fmt: skip


def _stream(sim_seed, fw_seed=0, ticks=600):
    bus = ScriptedFirmware(fw_seed)
    BusRunner(Simulator("lab", seed=sim_seed), bus).run(ticks)
    return bus.sent


def test_lockstep_is_deterministic_byte_for_byte():
    a, b = _stream(1), _stream(1)
    assert len(a) == 600 * 20
    assert a == b
    assert _stream(2) != a  # another seed, another stream
    assert _stream(1, fw_seed=5) != a  # other commands, another stream


class ReactiveFirmware(ScriptedFirmware):
    """Answers each TickMarker with commands that depend on the tick's readings (the low bits
    of the sample frames it carried), so an answer applied one tick early or late changes the
    readings that follow."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.digest = 0

    def send(self, msg, timeout=None):
        if msg.arbitration_id != 0x110:
            self.sent.append((msg.arbitration_id, bytes(msg.data)))
            self.digest = (self.digest * 31 + sum(msg.data)) & 0xFFFF
            return
        self.sent.append((msg.arbitration_id, bytes(msg.data)))
        n = DB.decode_message(0x110, msg.data)["SampleCounter"]
        if n % self.decision_ticks == 0:
            self.action = self.digest % 3
        self.digest = 0
        for m in range(3):
            data = DB.get_message_by_name(f"WheelCommand{m}").encode(
                {"Command": ACTIONS[self.action][m], "Flags": 0, "TickEcho": n}
            )
            self.replies.append(can.Message(arbitration_id=0x10 + m, data=data,
                                            is_extended_id=False))  # fmt: skip


def _pipelined_world(pipeline: int, ticks: int = 1200):
    """Every frame the firmware saw, the runner's counters and the true state at the end, of a
    lockstep run with a pose set mid-run (the runner parked between two ticks)."""
    sim = Simulator("lab", seed=3)
    bus = ReactiveFirmware()
    runner = BusRunner(sim, bus, pipeline=pipeline)
    runner.pause_at(ticks // 2)
    runner.start(ticks)
    deadline = time.monotonic() + 60
    while sim.tick < ticks // 2 or not runner._parked.is_set():
        assert time.monotonic() < deadline, "the runner never parked"
        time.sleep(0.01)
    assert sim.unanswered == 0  # parked with every published tick answered
    sim.set_pose(heading_deg=37.0)
    runner.resume()
    stats = runner.join(60)
    bus.shutdown()
    assert sim.tick == ticks and sim.unanswered == 0
    return bus.sent, stats.commands_received, stats.stale_commands, sim.true_state()


def test_pipelined_lockstep_is_the_strict_lockstep_frame_for_frame():
    """The simulator running up to two ticks ahead of the firmware's answers (answers needed
    only when the 10 ms they can reach are simulated) gives the very world of the strict
    lockstep: the same frames, reading for reading, and the same state, with commands that
    depend on the readings and a pose set mid-run."""
    strict = _pipelined_world(0)
    assert len({f for _, f in strict[0][::20]}) > 100  # the readings move
    assert strict[2] == 0
    for pipeline in (1, 2):
        assert _pipelined_world(pipeline) == strict, f"pipeline={pipeline}"


def test_a_simulator_refuses_to_advance_past_an_unanswered_tick():
    sim = Simulator("lab", seed=1)
    sim.advance()
    sim.advance()  # ticks 0 and 1 unanswered: the 10 ms from 1 cannot depend on tick 0
    with pytest.raises(RuntimeError, match="tick 0 is not answered"):
        sim.advance()
    sim.answer((10, 10, 10))
    sim.advance()
    assert sim.unanswered == 2
    with pytest.raises(ValueError, match="pipeline"):
        BusRunner(sim, ScriptedFirmware(), pipeline=3)


def test_each_tick_sends_status_samples_then_the_marker():
    sent = _stream(3, ticks=3)
    ids = [i for i, _ in sent]
    assert ids == [0x20, 0x21, 0x22, *range(0x100, 0x110), 0x110] * 3
    markers = [DB.decode_message(0x110, d) for i, d in sent if i == 0x110]
    assert [m["SampleCounter"] for m in markers] == [0, 1, 2]
    assert all(m["FrameCount"] == 16 for m in markers)


def test_faults_silent_motor_and_lost_frames():
    sim = Simulator("lab", seed=1)
    bus = ScriptedFirmware(0)
    runner = BusRunner(sim, bus)
    runner.run(10)
    sim.silence_motor(1)
    bus.sent.clear()
    runner.run(10)
    ids = [i for i, _ in bus.sent]
    assert 0x21 not in ids and ids.count(0x20) == 10
    assert sim.true_state().motors[1].silent
    lossy = PeekingFirmware(sim)
    runner = BusRunner(sim, lossy, loss_rate=0.5)
    runner.run(200)
    lost = runner.stats.frames_lost
    assert 0.4 < lost / (lost + len(lossy.sent)) < 0.6


def test_corrupted_frames_differ_by_one_bit():
    clean_sim = Simulator("lab", seed=4)
    clean_bus = PeekingFirmware(clean_sim)
    BusRunner(clean_sim, clean_bus).run(50)
    clean = clean_bus.sent
    sim = Simulator("lab", seed=4)
    bus = PeekingFirmware(sim)
    runner = BusRunner(sim, bus, corrupt_rate=0.1)
    runner.run(50)
    assert runner.stats.frames_corrupted > 20
    flipped = 0
    for (ia, da), (ib, db) in zip(clean, bus.sent, strict=True):
        assert ia == ib
        bits = sum(bin(x ^ y).count("1") for x, y in zip(da, db, strict=True))
        assert bits in (0, 1)
        flipped += bits
    assert flipped == runner.stats.frames_corrupted


def test_lockstep_names_the_silent_motor_on_timeout():
    bus = can.Bus(interface="virtual", channel=f"t-{uuid.uuid4()}")
    runner = BusRunner(Simulator("lab", seed=1), bus, reply_timeout=0.2)
    with pytest.raises(ReplyTimeoutError, match=r"motor\(s\) \[0, 1, 2\] with TickEcho 0"):
        runner.run(1)
    bus.shutdown()


def test_realtime_keeps_the_10ms_cadence_without_waiting():
    channel = f"rt-{uuid.uuid4()}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    fw_bus = can.Bus(interface="virtual", channel=channel)
    data = DB.get_message_by_name("WheelCommand0").encode(
        {"Command": 7, "Flags": 0, "TickEcho": 99}
    )
    fw_bus.send(can.Message(arbitration_id=0x10, data=data, is_extended_id=False))
    runner = BusRunner(Simulator("lab", seed=1), sim_bus, mode="realtime")
    start = time.perf_counter()
    stats = runner.run(30)
    # Never waits for the firmware, and never runs ahead of the wall clock.
    assert stats.ticks == 30 and time.perf_counter() - start >= 0.29
    assert runner.commands == [7, 0, 0]  # the latest command, whatever its echo
    markers = 0
    while (msg := fw_bus.recv(timeout=0)) is not None:
        markers += msg.arbitration_id == 0x110
    assert markers == 30
    sim_bus.shutdown()
    fw_bus.shutdown()


def _decode_tick(frames):
    values = [None] * SENSOR_COUNT
    for msg in frames:
        decoded = DB.decode_message(msg.arbitration_id, msg.data)
        for name, v in decoded.items():
            if name in SENSOR_NAMES:
                values[SENSOR_NAMES.index(name)] = v
    return values


@pytest.mark.slow
def test_firmware_free_loop_on_the_virtual_bus_for_10000_ticks():
    """A Python client drives the simulator with the thesis behaviour (uniform over three
    actions, 50% bias to repeat, 100 ms decisions) and gets all 46 sensors every tick."""
    channel = f"loop-{uuid.uuid4()}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    client_bus = can.Bus(interface="virtual", channel=channel)
    ticks = 10_000
    sim = Simulator("lab", seed=11)
    runner = BusRunner(sim, sim_bus)
    runner.start(ticks)
    rng = random.Random(11)
    action, complete, headings, wheel0 = 0, 0, set(), []
    frames = []
    while complete < ticks:
        msg = client_bus.recv(timeout=5.0)
        assert msg is not None, f"no frame after {complete} ticks"
        if 0x100 <= msg.arbitration_id < 0x110:
            frames.append(msg)
            continue
        if msg.arbitration_id != 0x110:
            continue
        marker = DB.decode_message(0x110, msg.data)
        n = marker["SampleCounter"]
        assert n == complete and marker["FrameCount"] == 16 and len(frames) == 16
        assert {DB.decode_message(f.arbitration_id, f.data)["SampleCounter"]
                for f in frames} == {n & 0xFF}  # fmt: skip
        values = _decode_tick(frames)
        assert None not in values
        wheel0.append((ACTIONS[action][0], values[0]))
        frames = []
        if n % 10 == 0:
            if rng.random() >= 0.5:
                action = rng.randrange(3)
            headings.add(round(sim.true_state().heading_deg / 30))
        for m in range(3):
            data = DB.get_message_by_name(f"WheelCommand{m}").encode(
                {"Command": ACTIONS[action][m], "Flags": 0, "TickEcho": n}
            )
            client_bus.send(can.Message(arbitration_id=0x10 + m, data=data,
                                        is_extended_id=False))  # fmt: skip
        complete += 1
    stats = runner.join(10)
    assert stats.ticks == ticks and stats.commands_received == 3 * ticks
    assert stats.stale_commands == 0
    assert len(headings) >= 10  # the random behaviour turned the robot all the way round
    assert max(v for _, v in wheel0) >= 9 and min(v for _, v in wheel0) <= -9
    sim_bus.shutdown()
    client_bus.shutdown()


class SlcanDeviceStub:
    """A minimal SLCAN device on a TCP port, standing in for the firmware's UART: it acks
    commands with \\r and answers every TickMarker with three WheelCommands."""

    def __init__(self, command=10, second_answer=None):
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.command = command
        # A second triple with the same TickEcho after the first (a misbehaving firmware).
        self.second_answer = second_answer
        self.lines, self.markers = [], []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        conn, _ = self.server.accept()
        buf = b""
        with conn:
            while True:
                chunk = conn.recv(4096)
                if not chunk:
                    return
                buf += chunk
                while b"\r" in buf:
                    line, buf = buf.split(b"\r", 1)
                    self._line(conn, line.decode())

    def _line(self, conn, line):
        self.lines.append(line)
        if not line.startswith("t"):
            conn.sendall(b"\r")  # O, C, S6 ...: acknowledged
            return
        can_id, dlc = int(line[1:4], 16), int(line[4])
        data = bytes.fromhex(line[5 : 5 + 2 * dlc])
        if can_id == 0x110:
            n = DB.decode_message(0x110, data)["SampleCounter"]
            self.markers.append(n)
            out = b""
            commands = [self.command] * 3
            if self.second_answer is not None:
                commands += [self.second_answer] * 3
            for i, command in enumerate(commands):
                payload = wheel_command(i % 3, command, n)
                out += f"t{0x10 + i % 3:03X}{len(payload)}{payload.hex().upper()}\r".encode()
            conn.sendall(out)  # one segment: the bus reads every frame of it at once


def wheel_command(motor, command, echo):
    return DB.get_message_by_name(f"WheelCommand{motor}").encode(
        {"Command": command, "Flags": 0, "TickEcho": echo}
    )


class AnsweringTwice(can.BusABC):
    """In-process, through ``recv`` one Message at a time: every TickMarker is answered with
    ``first`` for the three motors, then ``second`` with the same TickEcho."""

    def __init__(self, first, second):
        super().__init__(channel="twice")
        self.first, self.second, self.replies = first, second, []

    def send(self, msg, timeout=None):
        if msg.arbitration_id == 0x110:
            n = DB.decode_message(0x110, msg.data)["SampleCounter"]
            for command in (self.first, self.second):
                self.replies += [can.Message(arbitration_id=0x10 + m, is_extended_id=False,
                                             data=wheel_command(m, command, n))
                                 for m in range(3)]  # fmt: skip

    def _recv_internal(self, timeout):
        return (self.replies.pop(0) if self.replies else None), False


def test_frames_read_together_are_taken_one_by_one_as_from_recv():
    """The buffered bus hands the runner a whole read at once; the runner still takes a
    tick's first three WheelCommands and leaves the rest for the next tick (where a second
    answer to the old tick is stale), exactly as it does reading Messages one at a time."""
    ticks = 40
    stub = SlcanDeviceStub(command=10, second_answer=-10)
    bus = open_bus("slcan", f"socket://127.0.0.1:{stub.port}", connect_timeout=2.0)
    over_tcp = BusRunner(Simulator("lab", seed=3), bus)
    try:
        tcp_stats = over_tcp.run(ticks)
    finally:
        bus.shutdown()
    in_process = BusRunner(Simulator("lab", seed=3), AnsweringTwice(10, -10))
    stats = in_process.run(ticks)
    assert stats.stale_commands == 3 * (ticks - 1)  # the second answers, a tick late
    assert stats.commands_received == 6 * ticks - 3  # the last one is never read
    for name in ("commands_received", "stale_commands", "frames_sent", "other_frames"):
        assert getattr(tcp_stats, name) == getattr(stats, name), name
    assert over_tcp.commands == in_process.commands == [10, 10, 10]
    assert over_tcp.sim.true_state() == in_process.sim.true_state()


def test_slcan_over_a_real_tcp_socket():
    stub = SlcanDeviceStub(command=10)
    bus = open_bus("slcan", f"socket://127.0.0.1:{stub.port}", connect_timeout=2.0)
    sim = Simulator("lab", seed=1)
    try:
        stats = BusRunner(sim, bus).run(200)
    finally:
        bus.shutdown()
    assert stub.lines.count("O") >= 1
    assert stub.markers == list(range(200))
    assert stats.commands_received == 600 and stats.stale_commands == 0
    frames = [line for line in stub.lines if line.startswith("t")]
    assert len(frames) == 200 * 20
    # The stub's commands drove the wheels: spinning at 10 after 200 ticks.
    assert all(abs(m.speed - 10) < 1.5 for m in sim.true_state().motors)


def test_open_bus_reports_a_port_nobody_listens_on():
    from critter_sim.robot_bus import RobotBusError

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RobotBusError, match="start the firmware first"):
        open_bus("slcan", f"socket://127.0.0.1:{port}", connect_timeout=0.3)


def test_frames_match_critter_protocol_bus_byte_for_byte():
    """The simulator's frames (critter_protocol.bus's compiled fast path) are the bytes its
    checked cantools path encodes, and decode as the frames they mean."""
    from critter_protocol import bus as protocol_bus

    sim = Simulator("lab", seed=9)
    for _ in range(30):
        sim.step((10, 10, 10))
    n, readings = sim.tick, sim.reading()
    ours = LAYOUT.sample_frames(n, readings)
    theirs = protocol_bus.sample_messages(n, readings)
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in ours] == [
        (m.arbitration_id, bytes(m.data), m.is_extended_id) for m in theirs
    ]
    for m in range(3):
        s = sim.motor_status(m)
        frame = LAYOUT.motor_status_frame(m, s.speed, s.current, s.temperature, s.faults,
                                          s.counter)  # fmt: skip
        decoded = protocol_bus.decode(frame)
        assert decoded == protocol_bus.MotorStatus(m, s.speed, s.current, s.temperature,
                                                   s.faults, s.counter)  # fmt: skip
        command = protocol_bus.encode(protocol_bus.WheelCommand(m, -7, 1, 123456))
        assert LAYOUT.decode_wheel_command(command) == (m, -7, 1, 123456)


def test_a_peer_that_hangs_up_gives_a_typed_error():
    from critter_sim.robot_bus import RobotBusError

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def hang_up():
        conn, _ = server.accept()
        conn.recv(100)
        conn.close()

    threading.Thread(target=hang_up, daemon=True).start()
    bus = open_bus("slcan", f"socket://127.0.0.1:{port}", connect_timeout=2.0)
    try:
        with pytest.raises(RobotBusError, match="did the firmware stop"):
            BusRunner(Simulator("lab", seed=1), bus, reply_timeout=5.0).run(100)
    finally:
        close_bus(bus)
        server.close()


def test_realtime_counts_overruns_and_does_not_burst_to_catch_up():
    bus = can.Bus(interface="virtual", channel=f"ov-{uuid.uuid4()}")

    def slow(sim):
        if sim.tick % 10 == 5:
            time.sleep(0.035)  # a tick that takes three and a half periods

    runner = BusRunner(Simulator("lab", seed=1), bus, mode="realtime", on_tick=slow)
    start = time.perf_counter()
    stats = runner.run(40)
    # (a loaded machine may add a late tick of its own)
    assert 4 <= stats.overruns <= 8 and stats.max_lateness_s >= 0.02
    # After an overrun the clock restarts from now: 40 ticks take 40 periods plus the lost time.
    assert time.perf_counter() - start >= 0.40 + 4 * 0.025
    bus.shutdown()


def test_open_bus_retries_until_the_firmware_listens():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    holder = {}

    def listen_later():
        time.sleep(0.4)
        holder["server"] = socket.create_server(("127.0.0.1", port))
        holder["conn"], _ = holder["server"].accept()

    t = threading.Thread(target=listen_later, daemon=True)
    t.start()
    start = time.monotonic()
    bus = open_bus("slcan", f"socket://127.0.0.1:{port}", connect_timeout=5.0)
    assert time.monotonic() - start >= 0.4
    t.join(5)
    close_bus(bus)
    holder["conn"].close()
    holder["server"].close()


def test_realtime_over_slcan_takes_the_latest_commands():
    stub = SlcanDeviceStub(command=-10)
    bus = open_bus("slcan", f"socket://127.0.0.1:{stub.port}", connect_timeout=2.0)
    sim = Simulator("lab", seed=1)
    try:
        start = time.perf_counter()
        stats = BusRunner(sim, bus, mode="realtime").run(60)
        elapsed = time.perf_counter() - start
    finally:
        close_bus(bus)
    assert stats.ticks == 60 and elapsed >= 0.59
    assert stats.commands_received >= 150  # answers to (nearly) every marker
    assert all(m.setpoint == -10 for m in sim.true_state().motors)


class FallsSilentFirmware(ScriptedFirmware):
    """Answers every TickMarker with SPIN LEFT at once, except that the answers to tick
    ``silent_tick`` come only after ``delay_s`` of wall time."""

    def __init__(self, silent_tick, delay_s, **kwargs):
        super().__init__(**kwargs)
        self.silent_tick, self.delay_s, self.release = silent_tick, delay_s, None

    def send(self, msg, timeout=None):
        self.sent.append((msg.arbitration_id, bytes(msg.data)))
        if msg.arbitration_id != 0x110:
            return
        n = DB.decode_message(0x110, msg.data)["SampleCounter"]
        if n == self.silent_tick:
            self.release = time.monotonic() + self.delay_s
        for m in range(3):
            data = DB.get_message_by_name(f"WheelCommand{m}").encode(
                {"Command": 10, "Flags": 0, "TickEcho": n}
            )
            self.replies.append(can.Message(arbitration_id=0x10 + m, data=data,
                                            is_extended_id=False))  # fmt: skip

    def _recv_internal(self, timeout):
        if self.release is not None and time.monotonic() < self.release:
            time.sleep(min(timeout or 0.0, self.release - time.monotonic(), 0.01))
            return None, False
        return super()._recv_internal(timeout)


def test_lockstep_watchdog_stops_the_wheels_when_the_firmware_is_late():
    """Lockstep: the controllers' watchdog runs on the runner's wall clock while it waits.
    A firmware that answers within LOCKSTEP_WATCHDOG_S never trips it; one that is 0.2 s later
    than that has its wheels braked to a stop, and its next commands start them again."""
    from critter_sim.physics import LOCKSTEP_WATCHDOG_S

    prompt = ScriptedFirmware(0)
    runner = BusRunner(Simulator("lab", seed=1), prompt)
    assert runner.run(300).watchdog_stops == 0
    sim = Simulator("lab", seed=1)
    late = FallsSilentFirmware(silent_tick=200, delay_s=LOCKSTEP_WATCHDOG_S + 0.2)
    runner = BusRunner(sim, late)
    runner.run(200)
    assert all(abs(m.speed - 10) < 1.5 for m in sim.true_state().motors)  # spinning
    start = time.monotonic()
    runner.run(1)  # tick 200: the answer comes late, the watchdog trips first
    assert time.monotonic() - start >= LOCKSTEP_WATCHDOG_S + 0.2
    assert runner.stats.watchdog_stops == 3
    states = [sim.true_state()]
    runner.run(3)  # the late commands are still 3-4 ticks on their way
    states.append(sim.true_state())
    assert all(m.setpoint == 0 for m in states[0].motors)
    assert all(m.speed < s.speed for m, s in zip(states[1].motors, states[0].motors,
                                                 strict=True))  # fmt: skip
    runner.run(100)
    assert all(m.setpoint == 10 and abs(m.speed - 10) < 1.5 for m in sim.true_state().motors)
    assert runner.stats.watchdog_stops == 3


def test_realtime_watchdog_counts_simulated_ticks():
    """Real time: a controller that has had no WheelCommand for WATCHDOG_TICKS simulated
    ticks brakes its wheel to a stop; the one that still gets commands keeps turning."""
    from critter_sim.physics import WATCHDOG_TICKS

    channel = f"wd-{uuid.uuid4()}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    fw_bus = can.Bus(interface="virtual", channel=channel)
    sim = Simulator("lab", seed=1)
    # Motor 0 gets commands every tick (from on_tick); motors 1 and 2 only once, at the start.
    for m in range(3):
        data = DB.get_message_by_name(f"WheelCommand{m}").encode(
            {"Command": 10, "Flags": 0, "TickEcho": 0}
        )
        fw_bus.send(can.Message(arbitration_id=0x10 + m, data=data, is_extended_id=False))
    setpoints = []

    def keep_motor_0(s):
        setpoints.append([m.setpoint for m in s.true_state().motors])
        data = DB.get_message_by_name("WheelCommand0").encode(
            {"Command": 10, "Flags": 0, "TickEcho": s.tick}
        )
        fw_bus.send(can.Message(arbitration_id=0x10, data=data, is_extended_id=False))

    runner = BusRunner(sim, sim_bus, mode="realtime", on_tick=keep_motor_0)
    stats = runner.run(WATCHDOG_TICKS + 20)
    sim_bus.shutdown()
    fw_bus.shutdown()
    assert stats.watchdog_stops == 2
    assert setpoints[WATCHDOG_TICKS - 2] == [10, 10, 10]  # not before its time
    assert setpoints[-1] == [10, 0, 0]


def _peer_that_reads_nothing():
    """A TCP server whose one connection is never read (a stopped or paused firmware)."""
    server = socket.create_server(("127.0.0.1", 0))
    held = []
    threading.Thread(target=lambda: held.append(server.accept()), daemon=True).start()
    channel = f"socket://127.0.0.1:{server.getsockname()[1]}"
    return server, channel, held


def _fill(bus) -> None:
    """Queue more than loopback's socket buffers hold and write it: fails once they are full."""
    bus.send_text(b"t0106000000000000\r" * 4_000_000)  # 76 MB


def test_a_peer_that_stops_reading_fails_the_write_after_its_timeout():
    server, channel, _held = _peer_that_reads_nothing()
    bus = BufferedSlcanBus(channel, write_timeout=0.5)
    try:
        with pytest.raises(can.CanOperationError, match=r"took no bytes for 0\.5 s"):
            _fill(bus)
    finally:
        close_bus(bus)
        server.close()


def test_stop_gives_up_a_write_the_peer_does_not_take():
    """As SIGTERM does through the CLI: stop() from another thread ends a run whose write waits
    on the peer, long before the write's own timeout, as a stop and not as an error."""
    server, channel, _held = _peer_that_reads_nothing()
    bus = BufferedSlcanBus(channel, write_timeout=300.0)
    runner = BusRunner(Simulator("lab", seed=1), bus, "realtime")
    try:
        given_up = []

        def fill() -> None:
            try:
                _fill(bus)
            except BusWriteAborted as e:
                given_up.append(e)

        filling = threading.Thread(target=fill, daemon=True)
        # The filling write stalls and stays stalled; a stop then ends it and the run.
        thread = runner.start(None)
        filling.start()
        filling.join(3.0)
        assert filling.is_alive(), "the peer took everything: nothing stalled"
        runner.stop()
        thread.join(10)
        filling.join(10)
        assert not thread.is_alive() and not filling.is_alive(), "stop() left a write waiting"
        assert runner.error is None and len(given_up) == 1
    finally:
        close_bus(bus)
        server.close()


def test_malformed_lines_are_counted_and_named_in_the_lockstep_timeout():
    """A firmware that ends its SLCAN lines with CR LF: its commands never parse."""
    server = socket.create_server(("127.0.0.1", 0))

    def crlf_firmware():
        conn, _ = server.accept()
        with conn:
            pending = b""
            while data := conn.recv(65536):
                pending += data
                while b"\r" in pending:
                    line, pending = pending.split(b"\r", 1)
                    if line.startswith(b"t1106"):  # the TickMarker: answer for each motor
                        echo = bytes.fromhex(line[5:13].decode())
                        payload = (b"\x0a\x00" + echo).hex().upper().encode()
                        conn.sendall(b"".join(b"t%03X6%s\r\n" % (0x10 + m, payload)
                                              for m in range(3)))  # fmt: skip

    threading.Thread(target=crlf_firmware, daemon=True).start()
    bus = BufferedSlcanBus(f"socket://127.0.0.1:{server.getsockname()[1]}")
    runner = BusRunner(Simulator("lab", seed=1), bus, reply_timeout=1.0)
    try:
        with pytest.raises(ReplyTimeoutError, match=r"SLCAN lines that were no frame") as e:
            runner.run(50)
        assert "is the firmware running" not in str(e.value)
        assert runner.stats.bad_lines > 0 and runner.stats_now()["bad_lines"] > 0
    finally:
        close_bus(bus)
        server.close()


def test_stats_now_counts_a_run_in_progress():
    bus = can.Bus(interface="virtual", channel=f"sn-{uuid.uuid4()}")
    runner = BusRunner(Simulator("lab", seed=1), bus, "realtime")
    try:
        runner.start(None)
        time.sleep(0.5)
        now = runner.stats_now()
        assert now["ticks"] > 0 and now["wall_s"] > 0 and now["ticks_per_s"] > 0
        assert runner.stats.wall_s == 0.0  # the finished runs' figure until the run ends
    finally:
        runner.stop()
        runner.join()
        bus.shutdown()


@pytest.mark.parametrize(
    ("interface", "channel", "names"),
    [("nosuch", "x", "--bus nosuch"), ("slcan", "/", "serial device"),
     ("slcan", "garbage://x", "serial device")],
)  # fmt: skip
def test_a_bus_or_channel_no_retry_can_fix_is_refused_at_once(interface, channel, names):
    from critter_sim.robot_bus import RobotBusError

    started = time.monotonic()
    with pytest.raises(RobotBusError, match=names):
        open_bus(interface, channel, connect_timeout=30.0)
    assert time.monotonic() - started < 10
