"""`critter trial --orient spin`: turning the robot to a start heading with its own sensors.

The thesis' state (§5.2.6) tells headings apart by MagX (a compass mirrored across north/south)
and IrDistance2 (on the robot's side: high facing the wall, low facing the pen), so this pair is
what the robot steers by; no simulator channel and no absolute pose are used.

A heading is measured in degrees from magnetic north as the robot senses it (the peak of MagX),
in the direction the robot turns with positive wheel commands (the action set's SPIN LEFT).

1. Survey, once: from rest, spin at the action set's speed for about three turns, reading the
   pair from telemetry. The turn's period is the lag of MagX's strongest autocorrelation; one
   period from the MagX peak is the map from heading to (MagX, IrDistance2), both scaled by
   their spread in the survey.
2. Turn to heading h: spin; once at speed, the robot's heading is where the last sixth of a turn
   of readings best matches the map (least squares over every cyclic offset); stop that far
   before h which the robot coasts after a stop. At rest the heading is the map's nearest point
   to the averaged readings, looked for in the turn's direction from where it stopped. The
   coast is measured in the survey and corrected from each miss; up to ATTEMPTS tries reach h
   within TOLERANCE_DEG.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from critter.errors import CritterError
from critter_protocol.messages import StateDrop
from critter_protocol.sensors import SENSOR_NAMES

MAGX = SENSOR_NAMES.index("MagX")
IR2 = SENSOR_NAMES.index("IrDistance2")
# The action set's spin (firmware ActionSet::spin(10)): a little under 3 s a turn.
SPIN_WHEELS = (10, 10, 10)
STOP_WHEELS = (0, 0, 0)
SPIN_UP_TICKS = 100
SURVEY_TICKS = 1000
# Shortest and longest turn the survey looks for (ticks of 10 ms).
MIN_PERIOD_TICKS = 80
WINDOW_FRACTION = 1 / 6
SETTLE_TICKS = 150
REST_DROPS = 10
ATTEMPTS = 4
TOLERANCE_DEG = 15.0
# Wall-clock guard for one spin: telemetry whose tick does not advance for this long (a stopped
# simulator or robot bus), or a spin that never gets there.
STALL_S = 15.0
SPIN_TIMEOUT_S = 300.0
# The fastest world (robot ticks a wall second; a robot runs 100) the stops, which close through
# the host, are made for: in a lockstep world many times faster, the host's latency turns into
# so many ticks of spin that a stop can land past half a turn, where the resting heading is
# mistaken for its mirror image.
MAX_TICKS_PER_S = 250.0


@dataclass
class Reached:
    """Where the robot came to rest for a requested heading."""

    heading_deg: float
    error_deg: float
    attempts: int
    magx: int
    ir2: int

    def to_json(self) -> dict:
        return {
            "reached_deg": self.heading_deg,
            "error_deg": self.error_deg,
            "attempts": self.attempts,
            "MagX": self.magx,
            "IrDistance2": self.ir2,
        }


def cyclic(d: float, period: float) -> float:
    """`d` wrapped into [-period/2, period/2)."""
    return (d + period / 2) % period - period / 2


class Spinner:
    """Start headings for a robot that can only spin, found with MagX and IrDistance2."""

    def __init__(self, robot) -> None:
        self.robot = robot
        self.samples: list[tuple[int, int, int]] = []
        self.period = 0
        self.table = np.zeros((0, 2))
        self.scale = np.ones(2)
        self.center = np.zeros(2)
        self.coast = 0.0  # ticks of heading the robot turns on after a stop
        # Times the robot's tick went back (a reboot, or a new simulator world): the readings
        # before it are dropped, since they describe another run.
        self.restarts = 0

    # ------------------------------------------------------------ telemetry
    def _on_drop(self, d: StateDrop) -> None:
        if self.samples and d.tick < self.samples[-1][0]:
            self.samples.clear()
            self.restarts += 1
        self.samples.append((d.tick, d.sensors[MAGX], d.sensors[IR2]))

    def _drive(self, wheels, until, what: str, restartable: bool = False) -> None:
        """Drive `wheels` (resent every half second, the link kept alive) until `until()`.
        Unless `restartable`, a robot whose tick goes back meanwhile ends it with an error."""
        restarts = self.restarts
        deadline = time.monotonic() + SPIN_TIMEOUT_S
        last_sent = 0.0
        last_tick, moved = (self.samples[-1][0] if self.samples else -1), time.monotonic()
        begin, first_tick, t0 = len(self.samples), last_tick, time.monotonic()
        while not until():
            now = time.monotonic()
            if now - last_sent > 0.5:
                self.robot.drive(wheels)
                last_sent = now
            tick = self.samples[-1][0] if self.samples else -1
            if tick != last_tick:
                last_tick, moved = tick, now
            if self.restarts != restarts and not restartable:
                self.robot.drive(STOP_WHEELS)
                raise CritterError(
                    f"--orient spin: the robot's tick went back during {what} (the robot "
                    "restarted, or the simulator started a new world): run the trial again"
                )
            if now > deadline or now - moved > STALL_S:
                self.robot.drive(STOP_WHEELS)
                raise CritterError(
                    f"--orient spin: {what} did not finish (robot tick {first_tick} to {tick}, "
                    f"{len(self.samples) - begin} readings in {now - t0:.0f} s"
                    f"{', not advancing' if now - moved > STALL_S else ''}); is the robot bus "
                    "(or simulator) running and the robot free to turn?"
                )
            self.robot.pump(0.02)

    def _ticks_since(self, tick: int) -> int:
        return self.samples[-1][0] - tick if self.samples else -1

    def _grid(self, rows: list[tuple[int, int, int]]) -> np.ndarray:
        """Readings on a grid of every tick (telemetry comes every few ticks), scaled."""
        a = np.asarray(rows, dtype=np.float64)
        ticks = np.arange(a[0, 0], a[-1, 0] + 1)
        x = np.stack([np.interp(ticks, a[:, 0], a[:, 1]), np.interp(ticks, a[:, 0], a[:, 2])], 1)
        return (x - self.center) / self.scale

    def _settle(self) -> np.ndarray:
        """Stop, wait for rest, and return the scaled mean of the last readings."""
        self.robot.drive(STOP_WHEELS)
        start, restarts = len(self.samples), self.restarts

        def rested() -> bool:
            # Counted from the first reading after the stop (there may be none before it), or
            # from the first reading after the tick went back.
            new = self.samples[start:] if self.restarts == restarts else self.samples
            return len(new) >= REST_DROPS and new[-1][0] - new[0][0] >= SETTLE_TICKS

        self._drive(
            STOP_WHEELS,
            rested,
            "coming to rest",
            restartable=True,
        )
        rest = np.asarray(self.samples[-REST_DROPS:], dtype=np.float64)[:, 1:].mean(axis=0)
        return (rest - self.center) / self.scale

    # ------------------------------------------------------------ survey
    def survey(self) -> None:
        self.robot.drop_listeners.append(self._on_drop)
        self.robot.pump(0.1)
        if not self.samples:
            self.robot.pump(1.0)
        if not self.samples:
            raise CritterError("--orient spin needs the robot's telemetry: none arrived")
        self._settle()
        start = self.samples[-1][0]
        begin = len(self.samples)
        t0 = time.monotonic()
        self._drive(
            SPIN_WHEELS,
            lambda: self._ticks_since(start) >= SPIN_UP_TICKS + SURVEY_TICKS,
            "the survey spin",
        )
        rate = self._ticks_since(start) / max(time.monotonic() - t0, 1e-3)
        if rate > MAX_TICKS_PER_S:
            self._settle()
            raise CritterError(
                f"--orient spin: the robot's world runs {rate:,.0f} ticks a second, "
                f"{rate / 100:.0f}x real time (a lockstep simulator), and the stops close "
                "through the host, whose latency that multiplies: run the simulator with "
                "--realtime, or use --orient sim"
            )
        rows = [s for s in self.samples[begin:] if s[0] >= start + SPIN_UP_TICKS]
        raw = np.asarray(rows, dtype=np.float64)[:, 1:]
        self.center = raw.mean(axis=0)
        self.scale = np.maximum(raw.std(axis=0), 1.0)
        x = self._grid(rows)
        m = x[:, 0] - x[:, 0].mean()
        n = len(m)
        lags = np.arange(MIN_PERIOD_TICKS, n // 2)
        if len(lags) == 0:
            raise CritterError("--orient spin: the survey spin was too short to find a turn")
        corr = np.array([np.dot(m[: n - k], m[k:]) / (n - k) for k in lags])
        self.period = int(lags[int(np.argmax(corr))])
        if corr.max() <= 0.3 * np.dot(m, m) / n:
            raise CritterError(
                "--orient spin: MagX does not repeat as the robot turns (a stuck sensor or a "
                "robot that does not spin); use --orient manual"
            )
        north = int(np.argmax(m[: self.period]))
        self.table = x[north : north + self.period]
        # The coast after a stop: where the robot rests, looked for ahead of where it stopped.
        stopped_at = self._track()
        if stopped_at is None:
            raise CritterError("--orient spin: the survey's telemetry has gaps; try again")
        rest = self._settle()
        self.coast = self._ahead(rest, stopped_at) - stopped_at
        self.coast %= self.period

    def _track(self) -> float | None:
        """The current heading in ticks from north, from the last readings while spinning
        (None until they span the window)."""
        w = max(int(self.period * WINDOW_FRACTION), 4)
        last = self.samples[-1][0]
        i = len(self.samples) - 1
        while i > 0 and self.samples[i][0] > last - w + 1:
            i -= 1
        x = self._grid(self.samples[i:])
        if len(x) < w:
            return None
        x = x[-w:]
        p = self.period
        idx = (np.arange(p)[:, None] + np.arange(-w + 1, 1)[None, :]) % p  # offset o ends at o
        cost = ((self.table[idx] - x[None, :, :]) ** 2).sum(axis=(1, 2))
        return float(np.argmin(cost))

    def _ahead(self, rest: np.ndarray, from_tick: float) -> float:
        """The map's nearest point to `rest`, searched up to half a turn ahead of `from_tick`."""
        p = self.period
        k = (int(np.rint(from_tick)) + np.arange(p // 2)) % p
        d = ((self.table[k] - rest[None, :]) ** 2).sum(axis=1)
        return float(int(np.rint(from_tick)) + int(np.argmin(d)))

    def heading_of(self, ticks: float) -> float:
        return 360.0 * (ticks % self.period) / self.period

    # ------------------------------------------------------------ turning
    def orient(self, heading_deg: float) -> Reached:
        """Turn to `heading_deg` (from magnetic north, in the spin's direction) and rest."""
        p = self.period
        target = (heading_deg % 360.0) / 360.0 * p
        w = max(int(p * WINDOW_FRACTION), 4)
        for attempt in range(1, ATTEMPTS + 1):
            start = self.samples[-1][0]
            stop_at = (target - self.coast) % p

            def there(start: int = start, stop_at: float = stop_at) -> bool:
                if self._ticks_since(start) < SPIN_UP_TICKS + w:
                    return False
                at = self._track()
                return at is not None and abs(cyclic(at - stop_at, p)) <= 2.0

            self._drive(SPIN_WHEELS, there, f"turning to heading {heading_deg:g}°")
            stopped_at = self._track()
            assert stopped_at is not None  # `there` saw the window full
            rest = self._settle()
            at = self._ahead(rest, stopped_at)
            miss = cyclic(at - target, p)
            if abs(miss) / p * 360.0 <= TOLERANCE_DEG or attempt == ATTEMPTS:
                raw = np.asarray(self.samples[-REST_DROPS:])[:, 1:].mean(axis=0)
                return Reached(
                    heading_deg=self.heading_of(at),
                    error_deg=miss / p * 360.0,
                    attempts=attempt,
                    magx=int(np.rint(raw[0])),
                    ir2=int(np.rint(raw[1])),
                )
            self.coast = (self.coast + miss) % p
        raise AssertionError("unreachable: the last attempt returns")

    def close(self) -> None:
        if self._on_drop in self.robot.drop_listeners:
            self.robot.drop_listeners.remove(self._on_drop)
