"""Bank files for `critter replay --bank bank.toml`: new demons learned offline from an old log.

The log holds every raw sensor and the behaviour's probabilities (thesis §5.4: off-policy data
serves any target), so a replay can learn demons the robot never ran: other reward sensors, γ,
λ, step sizes, algorithm or trace. The tile coding and the ranges stay the log's (they define
the features the log's states map to). A bank file, versioned::

    format = "critter-bank"
    version = 1

    [[learner]]                 # one table per demon, in learner order
    reward_sensor = "Light0"    # a sensor name or index 0..45
    gamma = 0.9                 # discount γ in [0, 1]
    lambda = 0.4                # trace decay λ in [0, 1]
    alpha_theta = 0.1           # step size α_θ (the robot divides it by the active features)
    alpha_w = 0.001             # step size α_w
    algorithm = "greedy_gq"     # gq | greedy_gq | td
    trace = "accumulating"      # accumulating | replacing

Every key but `reward_sensor` may be left out; it then takes the log's learner `base` (default
0) value, so `[[learner]]` + `reward_sensor = "Light0"` is the robot's demon for another sensor.
Learner k rounds with the robot's stochastic-rounding seed for place k (critter.experiment), so
a demon in the place of one of the log's learners, with its settings, learns its weights bit for
bit.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

from critter.errors import CritterError
from critter.experiment import Experiment
from critter.params import ALGORITHMS, TRACES, int_in, sensor_of

BANK_FORMAT = "critter-bank"
BANK_VERSION = 1
MAX_LEARNERS = 64
KEYS = {
    "base", "reward_sensor", "gamma", "lambda", "alpha_theta", "alpha_w", "algorithm", "trace",
}  # fmt: skip


def _number(path: Path, i: int, key: str, value, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise CritterError(f"{path}: learner {i}: {key} must be a number")
    if not lo <= value <= hi:
        raise CritterError(f"{path}: learner {i}: {key} = {value} is outside [{lo:g}, {hi:g}]")
    return float(value)


def read_bank(path: Path, experiment: Experiment) -> Experiment:
    """The log's experiment with its learners replaced by the bank file's demons."""
    if path.is_dir():
        raise CritterError(f"bank file {path} is a directory: give the bank's .toml file")
    if not path.is_file():
        raise CritterError(f"bank file {path} does not exist: see `critter replay --help`")
    try:
        # (utf-8-sig: a byte-order mark, as some editors write, is taken)
        doc = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CritterError(f"cannot read bank file {path}: {e}") from None
    if doc.get("format") != BANK_FORMAT or doc.get("version") != BANK_VERSION:
        raise CritterError(
            f"{path} is not a version-{BANK_VERSION} bank file: it must start with format = "
            f'"{BANK_FORMAT}" and version = {BANK_VERSION}'
        )
    if not experiment.learners:
        raise CritterError(
            f"the log was pulled from a horde firmware: give a horde file (format "
            f'"critter-horde") with --bank, not the bank file {path}'
        )
    unknown = sorted(set(doc) - {"format", "version", "learner"})
    if unknown:
        raise CritterError(f"{path} has unknown keys {unknown}: it takes [[learner]] tables")
    tables = doc.get("learner")
    if not isinstance(tables, list) or not tables:
        raise CritterError(f"{path} has no [[learner]] table: give at least one demon")
    if len(tables) > MAX_LEARNERS:
        raise CritterError(f"{path} has {len(tables)} learners: at most {MAX_LEARNERS}")
    learners = []
    for i, t in enumerate(tables):
        if not isinstance(t, dict):
            raise CritterError(f"{path}: learner {i} must be a [[learner]] table")
        bad = sorted(set(t) - KEYS)
        if bad:
            raise CritterError(f"{path}: learner {i} has unknown keys {bad}: use {sorted(KEYS)}")
        if "reward_sensor" not in t:
            raise CritterError(f"{path}: learner {i} needs reward_sensor (a sensor name)")
        base = t.get("base", 0)
        if not int_in(base, 0, len(experiment.learners) - 1):
            raise CritterError(
                f"{path}: learner {i}: base must be one of the log's learners "
                f"0..{len(experiment.learners) - 1}"
            )
        spec = experiment.learners[base]
        if not isinstance(t["reward_sensor"], str | int) or isinstance(t["reward_sensor"], bool):
            raise CritterError(
                f"{path}: learner {i}: reward_sensor = {t['reward_sensor']!r}: give a sensor "
                'name ("MagX") or index'
            )
        try:
            sensor = sensor_of(str(t["reward_sensor"]))
        except CritterError as e:
            raise CritterError(f"{path}: learner {i}: {e}") from None
        changes: dict = {"reward_sensor": sensor}
        for key, field, lo, hi in (
            ("gamma", "gamma", 0.0, 1.0),
            ("lambda", "lam", 0.0, 1.0),
            ("alpha_theta", "alpha_theta", 0.0, 10.0),
            ("alpha_w", "alpha_w", 0.0, 10.0),
        ):
            if key in t:
                changes[field] = _number(path, i, key, t[key], lo, hi)
        if "algorithm" in t:
            if not isinstance(t["algorithm"], str) or t["algorithm"] not in ALGORITHMS:
                raise CritterError(
                    f"{path}: learner {i}: algorithm must be one of {', '.join(ALGORITHMS)}"
                )
            changes["algorithm"] = t["algorithm"]
        if "trace" in t:
            if not isinstance(t["trace"], str) or t["trace"] not in TRACES:
                raise CritterError(f"{path}: learner {i}: trace must be one of {', '.join(TRACES)}")
            changes["trace"] = t["trace"]
        learners.append(dataclasses.replace(spec, **changes))
    return dataclasses.replace(experiment, learners=tuple(learners))
