"""What defines one experiment on the robot: the bank's configuration and the sensor ranges.

Weights files, pulled logs and replays all carry this record, so a replay rebuilds exactly the
robot's bank. The tile coder and the rounding seeds are firmware constants that the wire does not
carry (firmware/app/src/thesis_bank.rs, `BankConfig::THESIS`); they are mirrored here, once.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from critter.errors import CritterError
from critter.params import ALGORITHMS, TRACES, int_in
from critter_protocol.messages import Algorithm, ParameterId, TraceKind
from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES

# BankConfig::THESIS: the tile-coded sensors in input order, bins, tilings, actions.
TILE_SENSORS = (SENSOR_NAMES.index("MagX"), SENSOR_NAMES.index("IrDistance2"), 0)
TILE_BINS = 8
TILE_TILINGS = 4
N_ACTIONS = 3
TRACE_CAPACITY = 128
# Learner k's stochastic-rounding generator is seeded with ROUNDING_SEED + k.
ROUNDING_SEED = 1


@dataclass(frozen=True)
class LearnerSpec:
    algorithm: str
    reward_sensor: int
    gamma: float
    lam: float
    alpha_theta: float
    alpha_w: float
    trace: str

    def __post_init__(self) -> None:
        # A record read from a file is checked as the robot checks a configuration, so that a
        # damaged file is refused where it is read, not deep inside a replay.
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm {self.algorithm!r} is not one of {sorted(ALGORITHMS)}")
        if self.trace not in TRACES:
            raise ValueError(f"trace {self.trace!r} is not one of {sorted(TRACES)}")
        if not int_in(self.reward_sensor, 0, SENSOR_COUNT - 1):
            raise ValueError(
                f"reward sensor {self.reward_sensor!r} is not in 0..{SENSOR_COUNT - 1}"
            )
        for name in ("gamma", "lam", "alpha_theta", "alpha_w"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"{name} = {v!r} is not a number")
        for name in ("gamma", "lam"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} = {getattr(self, name)!r} is outside [0, 1]")
        for name in ("alpha_theta", "alpha_w"):
            v = getattr(self, name)
            if not (0.0 <= v < float("inf")):
                raise ValueError(f"{name} = {v!r} is not a finite step size >= 0")


def _raw(value) -> int:
    """A raw sensor value of a calibrated range: an int16 integer."""
    if not int_in(value, -32768, 32767):
        raise ValueError(f"range bound {value!r} is not a raw sensor value (-32768..32767)")
    return value


@dataclass(frozen=True)
class Experiment:
    config_hash: int
    firmware_version: str
    learners: tuple[LearnerSpec, ...]
    # Raw calibrated [min, max] of every sensor, as the robot holds them.
    ranges: tuple[tuple[int, int], ...]
    # A firmware with a configurable horde (`critter bank set`): its demons, as
    # critter.horde.horde_to_json writes them; `learners` is then empty. None for the fixed
    # thesis bank.
    horde: dict | None = None

    def to_json(self) -> dict:
        d = asdict(self)
        d["learners"] = [asdict(s) for s in self.learners]
        d["ranges"] = [list(r) for r in self.ranges]
        if self.horde is None:
            del d["horde"]
        return d

    @classmethod
    def from_json(cls, d: dict) -> Experiment:
        try:
            ranges = tuple((_raw(lo), _raw(hi)) for lo, hi in d["ranges"])
            if len(ranges) != SENSOR_COUNT:
                raise ValueError(f"{len(ranges)} sensor ranges, not {SENSOR_COUNT}")
            learners = tuple(LearnerSpec(**s) for s in d["learners"])
            if not learners and d.get("horde") is None:
                raise ValueError("no learners and no horde")
            return cls(
                config_hash=int(d["config_hash"]),
                firmware_version=str(d["firmware_version"]),
                learners=learners,
                ranges=ranges,
                horde=d.get("horde"),
            )
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
            raise CritterError(
                f"the file's experiment record is incomplete ({e!r}): it was not written by "
                "this critter version; pull it again"
            ) from None

    def range_of(self, sensor: int) -> tuple[int, int]:
        """As the firmware's `range_of`: a range that never opened is one unit wide."""
        lo, hi = self.ranges[sensor]
        return lo, max(hi, lo + 1)

    def rewards(self, raw, sensor: int) -> np.ndarray:
        """The firmware's reward for each raw reading of `sensor`, bit for bit: see
        `firmware_rewards`."""
        lo, hi = self.range_of(sensor)
        return firmware_rewards(raw, lo, hi)


def firmware_rewards(raw, lo: int, hi: int) -> np.ndarray:
    """r = clamp((raw − lo) / (hi − lo), 0, 1) (§5.2.8) exactly as the firmware computes and sums
    it: (raw − lo) times 1/(hi − lo) rounded to 40 fraction bits, then floored to 16 (the Q16
    reward an evaluation adds up). Each differs from the exact quotient by less than 2⁻¹⁶, but
    always downwards, so sums of f64 quotients drift from the robot's by up to n·2⁻¹⁶."""
    span = hi - lo
    if span <= 0:
        raise ValueError(f"an empty range [{lo}, {hi}]")
    scale = ((1 << 80) + (span << 39)) // (span << 40)  # round(2⁴⁰ / span)
    x = np.asarray(raw, dtype=np.int64) - lo
    r = np.minimum(np.clip(x, 0, span) * scale, 1 << 40)
    r = np.where(x >= span, 1 << 40, r)
    return (r >> 24).astype(np.float64) / 65536.0


def read_experiment(robot) -> Experiment:
    """The robot's current experiment, parameter by parameter: its learners, or its horde's
    demons if its firmware has one (critter.horde.read_robot_horde)."""
    from critter.horde import horde_to_json, read_robot_horde

    horde = read_robot_horde(robot)
    if horde is not None:
        ranges = robot.ranges(range(SENSOR_COUNT))
        return Experiment(
            config_hash=robot.config_hash,
            firmware_version=robot.firmware_version,
            learners=(),
            ranges=tuple(ranges[s] for s in range(SENSOR_COUNT)),
            horde=horde_to_json(horde),
        )
    n = robot.status().learners
    learners = []
    for k in range(n):
        c = robot.get_parameter(ParameterId.Learner(learner=k)).config
        learners.append(
            LearnerSpec(
                algorithm={a: name for name, a in ALGORITHMS.items()}[Algorithm(c.algorithm)],
                reward_sensor=int(c.reward_sensor),
                gamma=float(np.float32(c.gamma)),
                lam=float(np.float32(c.lambda_)),
                alpha_theta=float(np.float32(c.alpha_theta)),
                alpha_w=float(np.float32(c.alpha_w)),
                trace={t: name for name, t in TRACES.items()}[TraceKind(c.trace)],
            )
        )
        robot.keepalive()
    ranges = robot.ranges(range(SENSOR_COUNT))
    return Experiment(
        config_hash=robot.config_hash,
        firmware_version=robot.firmware_version,
        learners=tuple(learners),
        ranges=tuple(ranges[s] for s in range(SENSOR_COUNT)),
    )


def tile_coder(experiment: Experiment, n_actions: int = N_ACTIONS):
    """critter_learn's TileCoder of the thesis layout over the experiment's ranges; `n_actions`
    = 1 gives the same tilings with one action block (state features only, for predictions)."""
    import critter_learn as cl

    return cl.TileCoder(
        inputs=[(s, *experiment.range_of(s)) for s in TILE_SENSORS],
        bins=TILE_BINS,
        tilings=TILE_TILINGS,
        n_actions=n_actions,
    )


# The firmware's Algorithm -> learner kind and behaviour handling (thesis_bank.rs).
LEARNER_KINDS = {"greedy_gq": ("greedy_gq", "one"), "gq": ("gq", "given"), "td": ("td_is", "given")}


def bank_learner(spec: LearnerSpec, reward: tuple[int, int, int], seed: int, active: int) -> dict:
    """One learner of a critter_learn Bank as the robot configures it: `reward` is (sensor
    index in the vector the bank is stepped with, min, max), `active` the tile coder's active
    features per state."""
    return dict(
        reward=reward,
        kind=LEARNER_KINDS[spec.algorithm][0],
        behaviour=LEARNER_KINDS[spec.algorithm][1],
        gamma=spec.gamma,
        lam=spec.lam,
        # The robot divides both step sizes by the active features (README, Bank).
        alpha_theta=spec.alpha_theta / active,
        alpha_w=spec.alpha_w / active,
        trace=spec.trace,
        seed=seed,
    )


def build_bank(experiment: Experiment, scalar: str = "fixed"):
    """critter_learn's Bank as the robot built it for `experiment`."""
    import critter_learn as cl

    tc = tile_coder(experiment)
    learners = [
        bank_learner(
            s,
            (s.reward_sensor, *experiment.range_of(s.reward_sensor)),
            ROUNDING_SEED + k,
            tc.active_per_state,
        )
        for k, s in enumerate(experiment.learners)
    ]
    return cl.Bank(tc, learners=learners, scalar=scalar, trace_capacity=TRACE_CAPACITY)
