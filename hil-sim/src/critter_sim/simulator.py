"""The simulated robot: physics, the 46 sensors, noise, delays and injected faults.

``Simulator.step(wheel_commands)`` is one 10 ms tick. Everything random comes from generators
seeded by the scenario's seed (or the one given), so the same seed and the same commands give
the same readings, number for number.
"""

from __future__ import annotations

import collections
import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES, sensor_index
from critter_sim.physics import COMMAND_LIMIT, DT, LATENCY_TICKS, Body
from critter_sim.scenario import Scenario, load_scenario
from critter_sim.sensors import MAX_DELAY, SensorNode

_BLOCK = 512  # ticks of random numbers drawn at once (numpy per draw would dominate a tick)
_PHYSICS_DRAWS = 5  # 3 ripple, 1 gyro drift, 1 latency choice (one packet per tick)


@dataclass(frozen=True)
class MotorState:
    """True state of one motor controller (speeds and set points in command units)."""

    setpoint: float  # the command that has reached the controller (after the latency)
    drive: float  # the controller's shaped reference
    speed: float
    current: float
    temperature_c: float
    faults: int
    silent: bool


@dataclass(frozen=True)
class TrueState:
    """The simulator's ground truth at one tick."""

    tick: int
    time_s: float
    x: float  # m, east
    y: float  # m, north
    theta: float  # rad, counter-clockwise from world +x, in (-pi, pi]
    vx: float  # m/s, world frame
    vy: float
    omega: float  # rad/s, counter-clockwise positive
    in_contact: bool  # touching a wall
    motors: tuple[MotorState, MotorState, MotorState]

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.theta)


@dataclass(frozen=True)
class MotorStatus:
    """What motor controller m reports on the robot bus (MotorStatus frame)."""

    speed: int
    current: int
    temperature: int
    faults: int
    counter: int


def _check_commands(wheel_commands: Sequence[int], flags: Sequence[int]) -> None:
    if len(wheel_commands) != 3 or len(flags) != 3:
        raise ValueError("give exactly three wheel commands and three flag bytes")
    for m, c in enumerate(wheel_commands):
        if not isinstance(c, int) or not -COMMAND_LIMIT <= c <= COMMAND_LIMIT:
            raise ValueError(
                f"wheel command {m} is {c!r}; commands are integers in "
                f"-{COMMAND_LIMIT}..{COMMAND_LIMIT} (Critterbot units)"
            )
    for m, f in enumerate(flags):
        if isinstance(f, bool) or not isinstance(f, int) or not 0 <= f <= 0xFF:
            raise ValueError(f"flags {m} is {f!r}; flags are bytes, integers in 0..255")


def _sensor(sensor: int | str) -> int:
    """A sensor's index from its name or index; ValueError for an index out of range (or a
    bool, a float)."""
    k = sensor_index(sensor) if isinstance(sensor, str) else sensor
    if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < SENSOR_COUNT:
        raise ValueError(f"sensor index {k!r} is out of range 0..{SENSOR_COUNT - 1}")
    return k


def _motor(motor: object) -> int:
    """A motor index, 0, 1 or 2; ValueError for anything else (1.0 and True too)."""
    if isinstance(motor, bool) or not isinstance(motor, int) or motor not in (0, 1, 2):
        raise ValueError(f"motor {motor!r} does not exist; motors are 0, 1, 2")
    return motor


ANSWER_LAG = min(LATENCY_TICKS) - 1
"""How many ticks the wheel commands answering a tick may come after it: the commands answering
tick n reach the controllers at tick n + 3 at the earliest, so the 10 ms from n + 1 and from
n + 2 do not depend on them. ``Simulator.advance`` from tick t needs every tick up to t - 2
answered; a lockstep runner may publish two ticks ahead of the firmware's answers."""

# A command answering tick n may be queued after the 10 ms from n are simulated (advance, then
# answer) only because no command takes effect on the next tick.
assert ANSWER_LAG >= 1


class Simulator:
    """A Critterbot-like robot in a scenario's pen.

    >>> sim = Simulator("lab", seed=1)
    >>> sample = sim.step((10, 10, 10))   # spin left at the thesis speed for 10 ms
    >>> len(sample)
    46
    """

    def __init__(self, scenario: Scenario | str = "lab", seed: int | None = None) -> None:
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        children = np.random.SeedSequence(self.seed).spawn(3)
        self._physics_rng = np.random.default_rng(children[0])
        self._sensor_rng = np.random.default_rng(children[1])
        gain_rng = np.random.default_rng(children[2])
        # Each motor turns a little differently per unit of controller output (about 1.5%);
        # the closed-loop controller corrects it (physics.Body.advance).
        gains = tuple(float(g) for g in 1.0 + 0.015 * gain_rng.standard_normal(3))
        self.body = Body(scenario.pen.width, scenario.pen.height, gains,
                         scenario.ambient.temperature_c, scenario.dock.box())  # fmt: skip
        for m in self.body.motors:
            m.temperature_c = scenario.ambient.temperature_c + 1.5
        self.node = SensorNode(scenario)
        self.tick = 0
        self.stuck: dict[int, int] = {}
        self.invalid_commands = 0
        self._status_counter = [0, 0, 0]
        self._physics_block: list[list[float]] = []
        self._sensor_block: list[list[float]] = []
        self._block_pos = _BLOCK
        # (tick, latency draw) of each advance whose answer has not come yet, oldest first.
        self._unanswered: collections.deque[tuple[int, int]] = collections.deque()
        s = scenario.start
        self.body.set_pose(s.x, s.y, math.radians(s.heading_deg))
        self._reset_history()

    # ------------------------------------------------------------ the tick
    def step(self, wheel_commands: Sequence[int], flags: Sequence[int] = (0, 0, 0)) -> list[int]:
        """Apply the wheel commands answering the current tick, simulate 10 ms, return the
        46 raw readings of the new tick (canonical order)."""
        _check_commands(wheel_commands, flags)
        reading = self.advance()
        self.answer(wheel_commands, flags)
        return reading

    def advance(self) -> list[int]:
        """Simulate the 10 ms from the current tick and return the 46 readings of the new one,
        before the wheel commands answering the tick are known: they reach the controllers
        3 or 4 ticks later, so these 10 ms do not depend on them. Give them with
        :meth:`answer`, in tick order, at most :data:`ANSWER_LAG` ticks later (before the
        advance from tick n + 2 for tick n); ``step`` is the two in one. The same answers give
        the same world whenever they come within that lag."""
        waiting = self._unanswered
        if waiting and waiting[0][0] <= self.tick - ANSWER_LAG:
            raise RuntimeError(
                f"tick {waiting[0][0]} is not answered yet and its commands may take effect "
                f"in the 10 ms from tick {self.tick}: give answer() for it first"
            )
        if self._block_pos >= _BLOCK:
            self._refill()
        i = self._block_pos
        self._block_pos = i + 1
        noise = self._physics_block[i]
        body = self.body
        tick = self.tick
        # The three commands leave in one packet: one latency for all three (A.2).
        waiting.append((tick, LATENCY_TICKS[0] if noise[4] < 0.0 else LATENCY_TICKS[1]))
        body.advance(tick, noise)
        node = self.node
        node.gyro_drift = 0.998 * node.gyro_drift + 0.8 * noise[3]
        self.tick = tick = tick + 1
        values = node.true_values(body, tick)
        hist = self._history
        hist[tick % (MAX_DELAY + 1)] = values
        self._reading = self._observe(self._sensor_block[i])
        return self._reading

    def answer(self, wheel_commands: Sequence[int], flags: Sequence[int] = (0, 0, 0)) -> None:
        """Queue the wheel commands answering the oldest tick an :meth:`advance` started from
        and no answer has come for yet; they take effect after that tick's latency draw
        (3 or 4 ticks)."""
        _check_commands(wheel_commands, flags)
        if not self._unanswered:
            raise RuntimeError("every advanced tick is answered already: advance() first")
        tick, latency = self._unanswered.popleft()
        body = self.body
        for m in range(3):
            body.command(tick, m, wheel_commands[m], flags[m], latency)

    def _observe(self, z: list[float]) -> list[int]:
        node = self.node
        hist = self._history
        n = self.tick
        slots = MAX_DELAY + 1
        delayed = []
        for start, stop, d in node.delay_runs:
            delayed += hist[(n - d) % slots][start:stop]
        # Chained comparisons instead of min/max calls: this line runs 46 times a tick.
        out = [
            r if lo <= (r := round(v + sd * e)) <= hi else (lo if r < lo else hi)
            for v, sd, e, lo, hi in zip(
                delayed, node.noise_sd, z, node.lows, node.highs, strict=True
            )
        ]
        for k, value in self.stuck.items():
            out[k] = value
        return out

    def _refill(self) -> None:
        self._physics_block = self._physics_rng.standard_normal((_BLOCK, _PHYSICS_DRAWS)).tolist()
        self._sensor_block = self._sensor_rng.standard_normal((_BLOCK, SENSOR_COUNT)).tolist()
        self._block_pos = 0

    def _reset_history(self) -> None:
        self.node.thermal_state = None
        values = self.node.true_values(self.body, self.tick)
        self._history = [values] * (MAX_DELAY + 1)
        if self._block_pos >= _BLOCK:
            self._refill()
        self._reading = self._observe(self._sensor_block[self._block_pos])

    # ------------------------------------------------------------ reading the robot
    @property
    def unanswered(self) -> int:
        """Ticks advanced from whose wheel commands have not come yet (0 after ``step``)."""
        return len(self._unanswered)

    def reading(self) -> list[int]:
        """The 46 raw readings of the current tick (a copy)."""
        return list(self._reading)

    def motor_status(self, motor: int) -> MotorStatus:
        """The MotorStatus that controller ``motor`` reports for the current tick."""
        motor = _motor(motor)
        m = self.body.motors[motor]
        r = self._reading
        self._status_counter[motor] = (self._status_counter[motor] + 1) & 0xFF
        return MotorStatus(
            speed=r[motor],
            current=max(0, r[6 + motor]),
            temperature=max(0, r[3 + motor]),
            faults=m.faults,
            counter=self._status_counter[motor],
        )

    def true_state(self) -> TrueState:
        b = self.body
        motors = tuple(
            MotorState(m.setpoint, m.drive, m.speed, m.current, m.temperature_c, m.faults,
                       m.silent)
            for m in b.motors
        )  # fmt: skip
        return TrueState(
            self.tick, self.tick * DT, b.x, b.y, b.theta, b.vx, b.vy, b.omega, b.in_contact,
            motors,  # type: ignore[arg-type]
        )  # fmt: skip

    def expected_values(self) -> list[float]:
        """Noise-free sensor values for the body as it is now, averaged over beacon pulses."""
        return self.node.expected_values(self.body)

    def expected_at(self, x: float, y: float, heading: float) -> list[float]:
        """Noise-free sensor values with the robot at rest at a pose (heading in rad)."""
        probe = copy.copy(self.body)
        probe.motors = [copy.copy(m) for m in self.body.motors]
        for m in probe.motors:
            m.speed = m.current = 0.0
        probe.x, probe.y, probe.theta = x, y, heading
        probe.vx = probe.vy = probe.omega = probe.ax_body = probe.ay_body = 0.0
        return self.node.expected_values(probe)

    # ------------------------------------------------------------ test control
    def set_pose(self, x: float | None = None, y: float | None = None,
                 heading_deg: float | None = None, at_rest: bool = True) -> None:  # fmt: skip
        """Move the robot (clamped inside the pen and outside the dock); ``at_rest`` also
        stops the motors and clears queued commands. Sensor history restarts from the new
        pose. ValueError, the world unchanged, for a coordinate that is not a finite number."""
        for name, v in (("x", x), ("y", y), ("heading_deg", heading_deg)):
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} = {v} is not a finite number")
        b = self.body
        b.set_pose(
            b.x if x is None else x,
            b.y if y is None else y,
            b.theta if heading_deg is None else math.radians(heading_deg),
            at_rest,
        )
        self._reset_history()

    def stick_sensor(self, sensor: int | str, value: int | None = None) -> None:
        """Make a sensor report a constant: ``value``, or its current reading."""
        k = _sensor(sensor)
        v = self._reading[k] if value is None else int(value)
        if not -32768 <= v <= 32767:
            raise ValueError(f"stuck value {v} does not fit the int16 sensor signal")
        self.stuck[k] = v
        self._reading[k] = v

    def unstick_sensor(self, sensor: int | str) -> None:
        self.stuck.pop(_sensor(sensor), None)

    def watchdog_stop(self, motor: int) -> None:
        """Controller ``motor``'s command watchdog expired (no WheelCommand for a while; see
        ``physics.WATCHDOG_S``): it brakes its wheel to a stop by itself until a new command
        arrives. The bus runner calls this; see robot_bus.BusRunner."""
        self.body.watchdog_stop(_motor(motor))

    def silence_motor(self, motor: int, silent: bool = True) -> None:
        """A controller fault: motor ``motor`` stops sending status frames and coasts to rest."""
        if not isinstance(silent, bool):
            raise ValueError(f"silent must be True or False, not {silent!r}")
        self.body.motors[_motor(motor)].silent = silent

    def copy(self) -> Simulator:
        """An independent copy (same state, same future random numbers) for look-ahead."""
        return copy.deepcopy(self)

    @staticmethod
    def sensor_names() -> tuple[str, ...]:
        return SENSOR_NAMES
