"""The simulator on the robot bus: it is the three motor controllers and the sensor node.

The frame layout is ``protocol/critter.dbc`` as ``critter_protocol.bus`` compiles it (ids, flag
bits and the struct layouts of its fast path; cantools through ``sample_messages`` would cost
~150 us a tick, more than the whole tick budget of 100 us). A test checks the bytes against
the checked cantools path. Frames go through any ``can.BusABC``: ``slcan``
(:class:`critter_sim.slcan_bus.BufferedSlcanBus`, a tick's frames in one write) on
``socket://127.0.0.1:PORT`` to reach firmware in QEMU or the native build, or python-can's
``virtual`` bus in-process.

Time model (ARCHITECTURE.md): for tick n the simulator sends MotorStatus 0..2, SensorSample
0..15 (SampleCounter = n & 0xFF) and a TickMarker (SampleCounter = n, FrameCount = 16). In
LOCKSTEP the 10 ms from tick n + 2 are simulated only once WheelCommand 0, 1 and 2 with
TickEcho == n have come and been applied: the commands answering tick n reach the controllers
3 or 4 ticks later (``simulator.ANSWER_LAG``), so ticks n + 1 and n + 2 do not depend on them,
and the firmware decides while the simulator runs ahead. ``pipeline`` (default 2) is how many
ticks go out in one write; the simulator waits for an answer only when the next 10 ms need it.
``pipeline=0`` is the strict lockstep: the answers of tick n before tick n + 1 goes out. Both
apply every answer at the same tick, so a run is the same world, reading for reading, however
it is pipelined (a test checks it). In REAL TIME it runs on a 10 ms wall clock, uses the latest
commands it has and never waits; a tick that starts late is counted as an overrun.

Each emulated motor controller has a command watchdog: with no WheelCommand for a while it brakes
its wheel to a stop by itself, until the next command. In real time the silence is counted in
simulated ticks (``physics.WATCHDOG_S``, 0.5 s); in lockstep (where simulated time waits for the
firmware) it is the runner's wall-clock wait for the tick's commands
(``physics.LOCKSTEP_WATCHDOG_S``, 2 s, as QEMU can take hundreds of ms for one tick), so a
firmware that is slow but alive never trips it and lockstep runs stay deterministic.
"""

from __future__ import annotations

import collections
import contextlib
import math
import operator
import random
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import can

from critter_protocol import bus as protocol_bus
from critter_sim.physics import COMMAND_LIMIT, DT, LOCKSTEP_WATCHDOG_S, WATCHDOG_TICKS
from critter_sim.simulator import ANSWER_LAG, Simulator
from critter_sim.slcan_bus import (
    BufferedSlcanBus,
    BusWriteAborted,
    FrameTextEncoder,
    RawFrame,
    SerialChannelError,
)

SAMPLE_FRAMES = protocol_bus.SAMPLE_FRAME_COUNT


class RobotBusError(RuntimeError):
    """The robot bus could not be used as asked; the message says what to do."""


class ReplyTimeoutError(RobotBusError):
    """In lockstep, the firmware did not answer a TickMarker in time."""


def dbc_path() -> Path:
    """Where ``protocol/critter.dbc`` is (as critter_protocol.bus found it)."""
    return protocol_bus.DBC_PATH


class RobotBusLayout:
    """The robot-bus frames as the simulator sends and reads them, over the layouts that
    ``critter_protocol.bus`` compiles from the DBC (one compiled definition)."""

    STATUS_SIGNALS = ("Speed", "Current", "Temperature", "Faults", "Counter")
    COMMAND_SIGNALS = ("Command", "Flags", "TickEcho")

    def __init__(self) -> None:
        layouts = protocol_bus.LAYOUTS
        self.wheel_command_ids = {protocol_bus.WHEEL_COMMAND_BASE + m: m for m in range(3)}
        self._command = {}
        for frame_id, m in self.wheel_command_ids.items():
            layout, names = layouts[frame_id]
            if names != self.COMMAND_SIGNALS:
                raise RobotBusError(f"WheelCommand{m} has signals {names}; expected "
                                    f"{self.COMMAND_SIGNALS} (critter.dbc changed?)")  # fmt: skip
            self._command[frame_id] = layout
        self._status = []
        for m in range(3):
            frame_id = protocol_bus.MOTOR_STATUS_BASE + m
            layout, names = layouts[frame_id]
            if names != self.STATUS_SIGNALS:
                raise RobotBusError(f"MotorStatus{m} has signals {names}; expected "
                                    f"{self.STATUS_SIGNALS} (critter.dbc changed?)")  # fmt: skip
            self._status.append((frame_id, layout))

    def motor_status_payload(self, motor: int, speed: int, current: int, temperature: int,
                             faults: int, counter: int) -> tuple[int, bytes]:  # fmt: skip
        """(id, data) of MotorStatus ``motor``."""
        frame_id, layout = self._status[motor]
        return frame_id, layout.pack(speed, current, temperature, faults, counter)

    def motor_status_frame(self, motor: int, speed: int, current: int, temperature: int,
                           faults: int, counter: int) -> can.Message:  # fmt: skip
        frame_id, data = self.motor_status_payload(motor, speed, current, temperature, faults,
                                                   counter)  # fmt: skip
        return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)

    def sample_frames(self, tick: int, readings: list[int], flags: int = 0) -> list[can.Message]:
        """The 16 SensorSample frames and the TickMarker of sample ``tick``."""
        return [
            can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
            for frame_id, data in protocol_bus.sample_payloads(tick & 0xFFFFFFFF, readings, flags)
        ]

    def decode_wheel_command(self, msg: can.Message) -> tuple[int, int, int, int] | None:
        """(motor, command, flags, tick_echo) of a WheelCommand frame, or None if the frame is
        not one (another id, an extended id, a remote or error frame, or too short)."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        return self.decode_wheel_payload(msg.arbitration_id, bytes(msg.data))

    def decode_raw_wheel_command(self, frame: RawFrame) -> tuple[int, int, int, int] | None:
        """As ``decode_wheel_command``, for a frame of ``BufferedSlcanBus.recv_frames``."""
        frame_id, extended, remote, _, data = frame
        if extended or remote:
            return None
        return self.decode_wheel_payload(frame_id, data)

    def decode_wheel_payload(self, frame_id: int, data: bytes) -> tuple[int, int, int, int] | None:
        """(motor, command, flags, tick_echo) of the data of a standard-id data frame, or None
        if it is no WheelCommand (another id, or too short)."""
        layout = self._command.get(frame_id)
        if layout is None or len(data) < layout.size:
            return None
        command, flags, echo = layout.unpack(data[: layout.size])
        return self.wheel_command_ids[frame_id], command, flags, echo


@dataclass
class RunStats:
    """What a :class:`BusRunner` did; ``as_dict()`` for JSON."""

    mode: str
    ticks: int = 0
    frames_sent: int = 0
    frames_lost: int = 0  # dropped by the injected loss rate
    frames_corrupted: int = 0
    commands_received: int = 0
    stale_commands: int = 0  # WheelCommands whose TickEcho was not the tick being waited on
    invalid_commands: int = 0  # out of -25..25; the controllers clamp them
    other_frames: int = 0
    overruns: int = 0  # real time: ticks that started more than one period late
    watchdog_stops: int = 0  # controllers that stopped their wheel for want of commands
    bad_lines: int = 0  # SLCAN lines received that were no frame (malformed, over-long)
    max_lateness_s: float = 0.0
    wall_s: float = 0.0

    def as_dict(self) -> dict:
        d = asdict(self)
        d["ticks_per_s"] = self.ticks / self.wall_s if self.wall_s > 0 else 0.0
        return d


class BusRunner:
    """Runs a :class:`Simulator` on a robot bus, in lockstep or in real time.

    ``run(ticks)`` blocks; ``start(ticks)`` runs it in a thread (``stop()``, ``join()``).
    Between ticks, ``with runner.paused(): sim.set_pose(...)`` changes the simulator safely.
    """

    def __init__(self, sim: Simulator, bus: can.BusABC, mode: str = "lockstep", *,
                 reply_timeout: float = 5.0, loss_rate: float = 0.0,
                 corrupt_rate: float = 0.0, fault_seed: int | None = None,
                 on_tick: Callable[[Simulator], None] | None = None,
                 layout: RobotBusLayout | None = None,
                 pipeline: int = ANSWER_LAG) -> None:  # fmt: skip
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', not {mode!r}")
        if not 0 <= pipeline <= ANSWER_LAG:
            raise ValueError(f"pipeline must be 0 (strict lockstep) to {ANSWER_LAG} ticks per "
                             f"write, not {pipeline}")  # fmt: skip
        if isinstance(reply_timeout, bool) or not reply_timeout > 0 or reply_timeout == math.inf:
            raise ValueError(f"reply_timeout must be a positive number of seconds, not "
                             f"{reply_timeout!r}")  # fmt: skip
        self.pipeline = pipeline
        # Lockstep: ticks published and not answered yet (oldest first), and how many of them
        # are queued in the bus and not written yet.
        self._outstanding: collections.deque[int] = collections.deque()
        self._queued_ticks = 0
        self.sim, self.bus, self.mode = sim, bus, mode
        self.reply_timeout = reply_timeout
        self.layout = layout or RobotBusLayout()
        self.set_frame_faults(loss_rate, corrupt_rate)
        self._fault_rng = random.Random(sim.seed ^ 0x5EED if fault_seed is None else fault_seed)
        self.on_tick = on_tick
        self.stats = RunStats(mode)
        self.commands = [0, 0, 0]
        self.flags = [0, 0, 0]
        self._stop = threading.Event()
        self._run_gate = threading.Event()
        self._run_gate.set()
        self._parked = threading.Event()
        self._running = threading.Event()
        self._pause_at: int | None = None
        self._thread: threading.Thread | None = None
        self._run_started: float | None = None
        self.error: BaseException | None = None
        self._pending: dict[int, tuple[int, int]] = {}
        # The buffered SLCAN bus takes (id, data) as is; other buses get can.Message objects.
        self._transmit = (
            bus.send_standard if isinstance(bus, BufferedSlcanBus) else self._send_message
        )
        self._transmit_all = (
            bus.send_standard_frames if isinstance(bus, BufferedSlcanBus) else self._send_messages
        )
        # Queued ticks leave in one write once `pipeline` of them are queued (strict: each at
        # once), so the firmware decides while the simulator advances; a wait for an answer
        # writes what is queued first.
        self._flush = bus.send_pending if isinstance(bus, BufferedSlcanBus) else _nothing
        # The buffered bus also takes a tick's SLCAN text encoded in one pass (per set of
        # motors that send their status).
        self._send_text = bus.send_text if isinstance(bus, BufferedSlcanBus) else None
        self._encoders: dict[tuple[bool, bool, bool], FrameTextEncoder] = {}
        # Received frames not yet looked at, oldest first: the buffered bus hands over all it
        # has at once (tuples, no Message each), the loop takes them one by one as from recv.
        self._unread: collections.deque[Any] = collections.deque()
        if isinstance(bus, BufferedSlcanBus):
            self._receive, self._decode = bus.recv_frames, self.layout.decode_raw_wheel_command
            # What has arrived, without writing the queued ticks first or waiting.
            self._receive_ready = bus.recv_ready
        else:
            self._receive, self._decode = self._recv_message, self.layout.decode_wheel_command
            self._receive_ready = _no_frames
        # Per controller: the simulated tick of its last WheelCommand (real-time watchdog)
        # and whether its watchdog has stopped it since.
        self._command_tick = [sim.tick] * 3
        self._watchdog_tripped = [False, False, False]

    # ------------------------------------------------------------ control
    def set_frame_faults(self, loss_rate: float = 0.0, corrupt_rate: float = 0.0) -> None:
        """Lose or corrupt (one flipped bit) each outgoing frame with these probabilities."""
        for name, rate in (("loss_rate", loss_rate), ("corrupt_rate", corrupt_rate)):
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"{name} must be a probability in 0..1, got {rate}")
        self.loss_rate, self.corrupt_rate = loss_rate, corrupt_rate

    def stats_now(self) -> dict:
        """The statistics as ``stats.as_dict()``, with a run in progress counted up to now."""
        d = self.stats.as_dict()
        started = self._run_started
        if started is not None:
            d["wall_s"] = self.stats.wall_s + time.perf_counter() - started
            d["ticks_per_s"] = d["ticks"] / d["wall_s"] if d["wall_s"] > 0 else 0.0
            d["bad_lines"] = self._bad_lines()
        return d

    def _bad_lines(self) -> int:
        return int(getattr(self.bus, "bad_lines", 0))

    def stop(self) -> None:
        self._stop.set()
        self._run_gate.set()
        # A write waiting on a peer that reads nothing gives up too.
        abort = getattr(self.bus, "abort_writes", None)
        if abort is not None:
            abort()

    @contextlib.contextmanager
    def paused(self) -> Iterator[Simulator]:
        """Hold the runner between two ticks while the block runs; yields the simulator. A
        runner parked already (by `pause` or `pause_at`) stays parked after the block."""
        paused_here = self.pause()
        try:
            yield self.sim
        finally:
            if paused_here:
                self.resume()

    @property
    def parked(self) -> bool:
        """Held between two ticks (by `pause` or `pause_at`) until `resume`."""
        return not self._run_gate.is_set() and self._parked.is_set()

    def pause(self) -> bool:
        """Stop advancing after the current tick (returns once the runner is parked); False
        when it was parked already."""
        if self.parked:
            return False
        self._parked.clear()
        self._run_gate.clear()
        # Wait until the loop parks between two ticks (or is not running at all).
        while self._running.is_set() and not self._parked.wait(0.05):
            pass
        return True

    def resume(self) -> None:
        self._run_gate.set()

    def pause_at(self, tick: int) -> None:
        """Park between two ticks once the simulator reaches ``tick`` (before publishing it),
        so that a test can hold the world at a tick of its choosing however fast the run is."""
        self._pause_at = tick

    def start(self, ticks: int | None = None) -> threading.Thread:
        self._thread = threading.Thread(target=self._run_catching, args=(ticks,), daemon=True)
        self._thread.start()
        return self._thread

    def join(self, timeout: float | None = None) -> RunStats:
        if self._thread is not None:
            self._thread.join(timeout)
        if self.error is not None:
            raise self.error
        return self.stats

    def _run_catching(self, ticks: int | None) -> None:
        try:
            self.run(ticks)
        except BaseException as e:  # reported by join()
            self.error = e

    # ------------------------------------------------------------ the loop
    def run(self, ticks: int | None = None) -> RunStats:
        """Run ``ticks`` ticks (None: until ``stop()``); returns the statistics."""
        start = self._run_started = time.perf_counter()
        done = 0
        period = DT
        deadline = start
        self._running.set()
        try:
            while (ticks is None or done < ticks) and not self._stop.is_set():
                if self._pause_at is not None and self.sim.tick >= self._pause_at:
                    self._pause_at = None
                    self._run_gate.clear()
                if not self._run_gate.is_set():
                    # Parked between two ticks with every published tick answered, as in the
                    # strict lockstep: a pose set now meets the same world.
                    self._answer_all()
                    self._parked.set()
                    self._run_gate.wait()
                    self._parked.clear()
                    deadline = time.perf_counter()
                    if self._stop.is_set():
                        break
                n = self.sim.tick
                self._publish(n)
                if self.mode == "lockstep":
                    self._lockstep(n)
                else:
                    self._flush()
                    self._drain()
                    self._step()
                done += 1
                self.stats.ticks += 1
                if self.on_tick is not None:
                    self.on_tick(self.sim)
                if self.mode == "realtime":
                    deadline += period
                    self._wait_until(deadline)
                    late = time.perf_counter() - deadline
                    if late > period:
                        self.stats.overruns += 1
                        self.stats.max_lateness_s = max(self.stats.max_lateness_s, late)
                        deadline = time.perf_counter()  # no burst to catch up
            self._answer_all()
        except BusWriteAborted:
            pass  # stop() gave up a write the peer did not take: stopped
        except (can.CanError, OSError) as e:
            raise RobotBusError(
                f"the robot bus failed at tick {self.sim.tick}: {e}; did the firmware stop or "
                "close the connection?"
            ) from e
        finally:
            self._running.clear()
            self._parked.set()
            self.stats.wall_s += time.perf_counter() - start
            self.stats.bad_lines = self._bad_lines()
            self._run_started = None
        return self.stats

    def _send(self, frame_id: int, data: bytes) -> None:
        if self.loss_rate and self._fault_rng.random() < self.loss_rate:
            self.stats.frames_lost += 1
            return
        if self.corrupt_rate and self._fault_rng.random() < self.corrupt_rate:
            flipped = bytearray(data)
            bit = self._fault_rng.randrange(8 * len(flipped))
            flipped[bit // 8] ^= 1 << (bit % 8)
            data = bytes(flipped)
            self.stats.frames_corrupted += 1
        self._transmit(frame_id, data)
        self.stats.frames_sent += 1

    def _send_message(self, frame_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def _send_messages(self, frames: list[tuple[int, bytes]]) -> None:
        for frame_id, data in frames:
            self._send_message(frame_id, data)

    def _tick_encoder(self, silent: tuple[bool, bool, bool]) -> FrameTextEncoder:
        layouts = protocol_bus.LAYOUTS
        ids = [protocol_bus.MOTOR_STATUS_BASE + m for m in range(3) if not silent[m]]
        ids += [frame_id for frame_id, _, _, _ in protocol_bus.SAMPLE_PACKS]
        ids.append(protocol_bus.TICK_MARKER_ID)
        encoder = self._encoders[silent] = FrameTextEncoder([(i, layouts[i][0]) for i in ids])
        return encoder

    def _publish(self, n: int) -> None:
        if self._send_text is not None and not (self.loss_rate or self.corrupt_rate):
            self._publish_text(n)
            return
        sim, layout = self.sim, self.layout
        frames = []
        for m in range(3):
            if sim.body.motors[m].silent:
                continue
            s = sim.motor_status(m)
            frames.append(layout.motor_status_payload(m, s.speed, min(s.current, 0xFFFF),
                                                      min(s.temperature, 0xFFFF), s.faults,
                                                      s.counter))  # fmt: skip
        # In lockstep the world waits for the firmware: the TickMarker says so, and the firmware
        # then never takes this runner's pauses for a dead bus under a moving robot.
        flags = protocol_bus.TICK_FLAG_LOCKSTEP if self.mode == "lockstep" else 0
        frames += protocol_bus.sample_payloads(n & 0xFFFFFFFF, sim.reading(), flags)
        if self.loss_rate or self.corrupt_rate:
            for frame_id, data in frames:
                self._send(frame_id, data)
        else:
            self._transmit_all(frames)
            self.stats.frames_sent += len(frames)

    def _publish_text(self, n: int) -> None:
        """``_publish`` on the buffered bus: the same frames, as one SLCAN text."""
        sim = self.sim
        silent = tuple(m.silent for m in sim.body.motors)
        encoder = self._encoders.get(silent) or self._tick_encoder(silent)  # type: ignore[arg-type]
        values: list[int] = []
        for m in range(3):
            if not silent[m]:
                s = sim.motor_status(m)
                values += (s.speed, min(s.current, 0xFFFF), min(s.temperature, 0xFFFF),
                           s.faults, s.counter)  # fmt: skip
        readings = sim.reading()
        readings.append(n & 0xFF)  # the SampleCounter each sample frame starts with
        values += _SAMPLE_ORDER(readings)
        flags = protocol_bus.TICK_FLAG_LOCKSTEP if self.mode == "lockstep" else 0
        values += (n & 0xFFFFFFFF, SAMPLE_FRAMES, flags)
        try:
            text = encoder.encode(values)
        except struct.error as e:
            raise protocol_bus.BusError(f"cannot pack tick {n}'s frames: {e}") from None
        self._send_text(text)
        self.stats.frames_sent += encoder.frames

    def _lockstep(self, n: int) -> None:
        """Tick ``n`` is queued: write it (with the ticks queued before it) once ``pipeline``
        ticks are queued, take the answers the 10 ms from ``n`` need, simulate them."""
        self._outstanding.append(n)
        self._queued_ticks += 1
        if self.pipeline == 0:
            # Strict: the firmware decides while the simulator advances, then its answer.
            self._write_queued()
            self.sim.advance()
            self._answer_oldest()
            return
        if self._queued_ticks >= self.pipeline:
            self._write_queued()
        outstanding = self._outstanding
        while outstanding and outstanding[0] <= n - ANSWER_LAG:
            self._answer_oldest()
        self.sim.advance()

    def _write_queued(self) -> None:
        self._flush()
        self._queued_ticks = 0

    def _answer_oldest(self) -> None:
        """Wait for the answers of the oldest published tick and apply them."""
        n = self._outstanding.popleft()
        self._await_commands(n)
        self.sim.answer(self.commands, self.flags)

    def _answer_all(self) -> None:
        """Every published tick answered (before parking and at the end of a run)."""
        while self._outstanding and not self._stop.is_set():
            self._answer_oldest()
        self._write_queued()

    def _recv_message(self, timeout: float) -> list[can.Message]:
        msg = self.bus.recv(timeout=timeout)
        return [] if msg is None else [msg]

    def _next_frame(self, timeout: float) -> Any:
        """The oldest received frame not yet looked at, waiting up to ``timeout``; or None."""
        if not self._unread:
            # What has come already first: the queued ticks then wait for their batch.
            self._unread.extend(self._receive_ready())
            if not self._unread:
                self._queued_ticks = 0  # the bus writes them before it waits
                self._unread.extend(self._receive(timeout))
                if not self._unread:
                    return None
        return self._unread.popleft()

    def _accept(self, frame: Any, waiting_for: int | None) -> None:
        decoded = self._decode(frame)
        if decoded is None:
            self.stats.other_frames += 1
            return
        motor, command, flags, echo = decoded
        self.stats.commands_received += 1
        if waiting_for is not None and echo != (waiting_for & 0xFFFFFFFF):
            self.stats.stale_commands += 1
            return
        if not -COMMAND_LIMIT <= command <= COMMAND_LIMIT:
            self.stats.invalid_commands += 1
            command = max(-COMMAND_LIMIT, min(COMMAND_LIMIT, command))
        self._pending[motor] = (command, flags)
        self._command_tick[motor] = self.sim.tick
        self._watchdog_tripped[motor] = False

    def _watchdog_stop(self, motor: int) -> None:
        if not self._watchdog_tripped[motor]:
            self._watchdog_tripped[motor] = True
            self.sim.watchdog_stop(motor)
            self.commands[motor], self.flags[motor] = 0, 0
            self.stats.watchdog_stops += 1

    def _await_commands(self, n: int) -> None:
        self._pending = {}
        waiting_since = time.monotonic()
        give_up = waiting_since + self.reply_timeout
        watchdog = waiting_since + LOCKSTEP_WATCHDOG_S
        while len(self._pending) < 3:
            if self._stop.is_set():
                return
            now = time.monotonic()
            if now >= watchdog:
                for m in set(range(3)) - set(self._pending):
                    self._watchdog_stop(m)
            remaining = give_up - now
            if remaining <= 0:
                missing = sorted(set(range(3)) - set(self._pending))
                bad = self._bad_lines()
                why = (
                    f"; {bad} SLCAN lines that were no frame came instead (a frame is one "
                    "line, ended by a lone \\r): check what the firmware writes to the bus"
                    if bad
                    else "; is the firmware running and answering every TickMarker? (raise "
                    "--reply-timeout for slow targets)"
                )
                raise ReplyTimeoutError(
                    f"lockstep: no WheelCommand for motor(s) {missing} with TickEcho {n} within "
                    f"{self.reply_timeout:g} s" + why
                )
            wait = min(remaining, 0.1, watchdog - now) if now < watchdog else min(remaining, 0.1)
            frame = self._next_frame(wait)
            if frame is not None:
                self._accept(frame, n)
        for m, (command, flags) in self._pending.items():
            self.commands[m], self.flags[m] = command, flags

    def _drain(self) -> None:
        self._pending = {}
        while (frame := self._next_frame(0.0)) is not None:
            self._accept(frame, None)
        for m, (command, flags) in self._pending.items():
            self.commands[m], self.flags[m] = command, flags

    def _wait_until(self, deadline: float) -> None:
        # Keep taking commands while waiting for the next tick.
        while (remaining := deadline - time.perf_counter()) > 0:
            frame = self._next_frame(remaining)
            if frame is not None:
                self._pending = {}
                self._accept(frame, None)
                for m, (command, flags) in self._pending.items():
                    self.commands[m], self.flags[m] = command, flags

    def _step(self) -> None:
        """Real time: the watchdog on simulated ticks, then the tick with the latest commands."""
        for m in range(3):
            if self.sim.tick - self._command_tick[m] >= WATCHDOG_TICKS:
                self._watchdog_stop(m)
        self.sim.step(self.commands, self.flags)


# The sample frames' signal values from the 46 readings followed by the SampleCounter, in
# frame order (each frame: the counter, then its sensors).
_SAMPLE_ORDER = operator.itemgetter(*[
    i for _, _, a, b in protocol_bus.SAMPLE_PACKS
    for i in (protocol_bus.SENSOR_COUNT, *range(a, min(b, protocol_bus.SENSOR_COUNT)))
])  # fmt: skip


def _nothing() -> None:
    pass


def _no_frames() -> list:
    return []


def close_bus(bus: can.BusABC) -> None:
    """Shut a bus down; a peer that already hung up is not an error here."""
    with contextlib.suppress(can.CanError, OSError):
        bus.shutdown()


def open_bus(interface: str, channel: str, connect_timeout: float = 10.0) -> can.BusABC:
    """Open the robot bus, retrying the connection until ``connect_timeout`` (the firmware is
    the TCP server and may still be starting)."""
    if not 0 <= connect_timeout < math.inf:  # (NaN too)
        raise RobotBusError(f"connect_timeout must be 0 or more seconds, not {connect_timeout}")
    give_up = time.monotonic() + connect_timeout
    while True:
        try:
            if interface == "slcan":
                return BufferedSlcanBus(channel)
            return can.Bus(interface=interface, channel=channel)
        except can.CanInterfaceNotImplementedError as e:
            raise RobotBusError(
                f"--bus {interface}: {e}; use slcan, virtual or another python-can interface "
                "installed here"
            ) from None
        except SerialChannelError as e:  # a serial device that does not open: no retry helps
            raise RobotBusError(
                f"cannot open the robot bus {interface} {channel}: {e}; give --channel a serial "
                "device (/dev/ttyUSB0) or socket://HOST:PORT"
            ) from None
        except ValueError as e:  # the channel itself is wrong: no retry makes it right
            if interface == "slcan":
                raise RobotBusError(f"cannot open the robot bus {interface}: {e}") from None
            if time.monotonic() >= give_up:
                raise RobotBusError(
                    f"cannot open the robot bus {interface} {channel}: {e}"
                ) from None
            time.sleep(0.1)
        except (can.CanError, OSError) as e:
            if time.monotonic() >= give_up:
                raise RobotBusError(
                    f"cannot open the robot bus {interface} {channel}: {e}; start the firmware "
                    "first (it is the TCP server) or raise --connect-timeout"
                ) from None
            time.sleep(0.1)
