"""Calibration, normalized rewards and oracle policies (thesis §5.2.8).

The oracle is the yardstick for learned policies: it knows the true state and the simulator,
and uses only the thesis's three actions (STOP, SPIN LEFT, SPIN RIGHT at speed 10, one action
per 100 ms decision). For a reward sensor it finds the best of three long-run behaviours:
come to rest at the heading where the sensor's expected normalized value is highest (a sweep
of the noise-free sensor model over headings), or keep spinning left, or right. To come to rest
it turns the short way and decides each step, by look-ahead on a copy of the body, whether
stopping now or one more step leaves it nearer the target once the inertia has run out.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES, sensor_index
from critter_sim.physics import Body
from critter_sim.scenario import Scenario, load_scenario
from critter_sim.simulator import Simulator

STOP, SPIN_LEFT, SPIN_RIGHT = 0, 1, 2
ACTIONS = ("STOP", "SPIN LEFT", "SPIN RIGHT")
SPIN_SPEED = 10  # §5.2.4
TICKS_PER_DECISION = 10  # 100 ms decisions, 10 ms ticks (§5.2.3)
EVALUATION_STEPS = 250  # §5.2.8
CALIBRATION_SECONDS = 5.0  # §5.2.8: each action for 5 s
# The eight sensors the thesis maximizes (§5.2.1).
THESIS_REWARD_SENSORS = ("WheelSpeed0", "MagX", "IrDistance0", "IrDistance2", "IrDistance7",
                         "IrDistance9", "IrBeacon0", "Thermal0")  # fmt: skip


def wheel_commands(action: int) -> tuple[int, int, int]:
    """Wheel commands of a thesis action; SPIN LEFT is counter-clockwise (positive)."""
    c = (0, SPIN_SPEED, -SPIN_SPEED)[action]
    return (c, c, c)


Ranges = list[tuple[int, int]]


def calibrate(sim: Simulator, seconds: float = CALIBRATION_SECONDS) -> Ranges:
    """The thesis calibration routine (§5.2.8): SPIN LEFT, STOP, then SPIN RIGHT, each for
    ``seconds``, recording every sensor's (min, max) raw reading. Advances ``sim``."""
    ticks = round(seconds / 0.01)
    lo = list(sim.reading())
    hi = list(lo)
    for action in (SPIN_LEFT, STOP, SPIN_RIGHT):
        cmd = wheel_commands(action)
        for _ in range(ticks):
            r = sim.step(cmd)
            for k in range(SENSOR_COUNT):
                v = r[k]
                if v < lo[k]:
                    lo[k] = v
                elif v > hi[k]:
                    hi[k] = v
    return list(zip(lo, hi, strict=True))


def normalized(value: float, lo: float, hi: float) -> float:
    """A reward: the sensor value scaled by its calibrated range into [0, 1] (§5.2.8)."""
    if hi <= lo:
        return 0.0
    return min(1.0, max(0.0, (value - lo) / (hi - lo)))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _body_copy(body: Body) -> Body:
    probe = copy.copy(body)
    probe.motors = [copy.copy(m) for m in body.motors]
    for m in probe.motors:
        m.pending = list(m.pending)
    return probe


_QUIET = [0.0] * 7  # noise-free physics for look-ahead (latency draws >= 0 pick 40 ms)


@dataclass
class OraclePolicy:
    """The oracle for one reward sensor; call :meth:`plan` once, then :meth:`act` per step."""

    sensor: int
    ranges: Ranges
    headings: int = 360  # sweep resolution
    horizon: int = 4  # look-ahead: steps of spinning before the stop to compare
    target: float = 0.0  # rad
    mode: str = "rest"  # rest, spin-left or spin-right
    values: dict[str, float] = field(default_factory=dict)

    def reward(self, raw: float) -> float:
        lo, hi = self.ranges[self.sensor]
        return normalized(raw, lo, hi)

    def plan(self, sim: Simulator) -> None:
        """Choose the behaviour with the highest long-run expected reward from here."""
        b = sim.body
        # Sweep the raw expected value: normalizing is monotonic but clips, and a clipped
        # plateau would hide where the maximum is.
        raw = [
            sim.expected_at(b.x, b.y, 2.0 * math.pi * i / self.headings)[self.sensor]
            for i in range(self.headings)
        ]
        best_raw = max(raw)
        self.target = self._rest_target(raw, best_raw, b.theta, sim)
        self.values = {"rest": self.reward(best_raw)}
        for mode, action in (("spin-left", SPIN_LEFT), ("spin-right", SPIN_RIGHT)):
            probe = _body_copy(b)
            total, count = 0.0, 0
            for t in range(600):
                self._advance(probe, sim.tick + t, action)
                if t >= 300:  # steady spinning, one revolution and more
                    total += self.reward(sim.node.expected_values(probe)[self.sensor])
                    count += 1
            self.values[mode] = total / count
        self.mode = max(self.values, key=self.values.get)

    def _rest_target(self, raw: list[float], best: float, theta: float, sim: Simulator) -> float:
        """Where to rest: the heading of the sweep's maximum. Where the maximum is a plateau
        (a sensor that saturates over a range of headings), a robot on it already stays (any
        turn costs reward on the way), and one off it turns to the middle of the widest run of
        it (the nearest of equal runs), not to the run's first heading, where the stop's
        overshoot and noise take it off the maximum again."""
        tol = 1e-9 * max(1.0, abs(best))
        if sim.expected_at(sim.body.x, sim.body.y, theta)[self.sensor] >= best - tol:
            return theta % (2.0 * math.pi)
        on = [v >= best - tol for v in raw]
        n = len(on)
        step = 2.0 * math.pi / n
        if all(on):
            return theta % (2.0 * math.pi)
        # Circular runs of headings at the maximum, from just after a heading off it.
        first_off = on.index(False)
        runs, start = [], None
        for j in range(1, n + 1):
            i = (first_off + j) % n
            if on[i] and start is None:
                start = j
            elif not on[i] and start is not None:
                runs.append((start, j - start))
                start = None
        widest = max(length for _, length in runs)

        def centre(run: tuple[int, int]) -> float:
            begin, length = run
            return ((first_off + begin) + (length - 1) / 2.0) * step % (2.0 * math.pi)

        candidates = [centre(r) for r in runs if r[1] == widest]
        return min(candidates, key=lambda c: abs(_wrap(c - theta)))

    @staticmethod
    def _advance(body: Body, tick: int, action: int) -> None:
        cmd = wheel_commands(action)
        for m in range(3):
            body.command(tick, m, cmd[m], 0, 4)
        body.advance(tick, _QUIET)

    def _rest_heading(self, body: Body, tick: int) -> float:
        """Heading where the body comes to rest if it stops now."""
        for t in range(80):
            self._advance(body, tick + t, STOP)
            if t > 8 and all(abs(m.speed) < 0.05 for m in body.motors):
                break
        return body.theta

    def act(self, sim: Simulator) -> int:
        if self.mode == "spin-left":
            return SPIN_LEFT
        if self.mode == "spin-right":
            return SPIN_RIGHT
        tick = sim.tick
        err_stop = _wrap(self.target - self._rest_heading(_body_copy(sim.body), tick))
        if abs(err_stop) < math.radians(2.0):
            return STOP
        action = SPIN_LEFT if err_stop > 0 else SPIN_RIGHT
        if abs(err_stop) > math.radians(60.0):
            return action  # far away: keep turning the short way
        # Spin k more steps then stop, for k = 1..horizon; go on if any beats stopping now.
        probe = _body_copy(sim.body)
        for k in range(1, self.horizon + 1):
            for t in range(TICKS_PER_DECISION):
                self._advance(probe, tick + (k - 1) * TICKS_PER_DECISION + t, action)
            rest = self._rest_heading(_body_copy(probe), tick + k * TICKS_PER_DECISION)
            if abs(_wrap(self.target - rest)) < abs(err_stop):
                return action
        return STOP


@dataclass
class RandomBehaviour:
    """The thesis behaviour policy (§5.2.2): uniform over the three actions, with a 50% bias
    to repeat the last action. A baseline for the oracle."""

    seed: int = 0
    last: int = STOP

    def __post_init__(self) -> None:
        import random

        self._rng = random.Random(self.seed)

    def plan(self, sim: Simulator) -> None:
        pass

    def act(self, sim: Simulator) -> int:
        if self._rng.random() >= 0.5:
            self.last = self._rng.randrange(3)
        return self.last


@dataclass
class OracleResult:
    sensor: str
    mode: str
    target_heading_deg: float
    average_reward: float  # over all steps and start headings
    per_start: list[float]
    start_headings_deg: list[float]
    ranges: tuple[int, int]
    # The resting heading chosen from each start (on a plateau of the maximum it depends on
    # the start); `target_heading_deg` is the last of them.
    target_headings_deg: list[float] = field(default_factory=list)


def oracle_evaluation(scenario: Scenario | str = "lab", sensor: str | int = "MagX",
                      seed: int | None = None, steps: int = EVALUATION_STEPS,
                      starts: int = 3,
                      trajectory: list | None = None,
                      baseline: bool = False, ranges: Ranges | None = None,
                      start_headings_deg: list[float] | None = None) -> OracleResult:  # fmt: skip
    """The §5.2.8 evaluation of the oracle: calibrate, then from each of ``starts`` headings
    (the scenario's start heading plus multiples of 360/starts degrees, at the start spot, at
    rest) run ``steps`` decisions and average the normalized reward of the reading after each.
    ``baseline=True`` runs the thesis's random behaviour instead of the oracle. ``ranges``
    (46 (min, max) pairs, e.g. the firmware's calibration) replaces the calibration run, and
    ``start_headings_deg`` the default start headings.
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    k = sensor_index(sensor) if isinstance(sensor, str) else sensor
    sim = Simulator(sc, seed)
    if ranges is None:
        ranges = calibrate(sim)
    elif len(ranges) != SENSOR_COUNT:
        raise ValueError(f"ranges must give (min, max) for all {SENSOR_COUNT} sensors")
    policy = OraclePolicy(k, list(ranges))
    actor = RandomBehaviour(sim.seed) if baseline else policy
    per_start, headings, targets = [], [], []
    s = sc.start
    if start_headings_deg is None:
        start_headings_deg = [s.heading_deg + 360.0 * i / starts for i in range(starts)]
    for heading in start_headings_deg:
        headings.append(heading)
        sim.set_pose(s.x, s.y, heading)
        policy.plan(sim)
        targets.append(math.degrees(policy.target))
        total = 0.0
        for _ in range(steps):
            cmd = wheel_commands(actor.act(sim))
            for _ in range(TICKS_PER_DECISION):
                r = sim.step(cmd)
            total += policy.reward(r[k])
            if trajectory is not None:
                b = sim.body
                trajectory.append((sim.tick, b.x, b.y, b.theta))
        per_start.append(total / steps)
    return OracleResult(
        sensor=SENSOR_NAMES[k],
        mode="random" if baseline else policy.mode,
        target_heading_deg=math.degrees(policy.target),
        average_reward=sum(per_start) / len(per_start),
        per_start=per_start,
        start_headings_deg=headings,
        ranges=ranges[k],
        target_headings_deg=targets,
    )
