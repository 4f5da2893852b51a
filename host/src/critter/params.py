"""Every robot parameter by name, with its unit and range, checked before the robot is touched.

Names (K is a learner index, SENSOR a sensor name such as MagX or its index 0..45):

| name | value | unit / range |
|---|---|---|
| learner.K.algorithm | gq, greedy_gq, td | |
| learner.K.reward_sensor | SENSOR | the raw sensor normalized by its calibrated range |
| learner.K.gamma | number | discount γ in [0, 1] |
| learner.K.lambda | number | trace decay λ in [0, 1] |
| learner.K.alpha_theta | number | step size α_θ ≥ 0, divided by the 6 active features |
| learner.K.alpha_w | number | second step size α_w ≥ 0, divided the same way |
| learner.K.trace | accumulating, replacing | |
| behaviour | uniform:BIAS or fixed:ACTION | repeat bias in [0, 1]; action index |
| telemetry_period | integer | ticks (10 ms) between StateDrops, 1..65535 |
| safety_timeout | integer | ms of host-link silence before the wheels stop, 200..10000 |
| bus_silence | integer | ms without a bus tick before the robot stops, 50..10000 |
| range.SENSOR | MIN,MAX | raw i16 range, MIN ≤ MAX |

safety_timeout and bus_silence are accepted only in Idle. A change of a learner parameter or a
range starts a new experiment on the robot (zero weights, new log epoch) and is accepted only in
Idle.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from critter.errors import CritterError
from critter_protocol.messages import (
    BUS_SILENCE_MS_RANGE,
    SAFETY_TIMEOUT_MS_RANGE,
    Algorithm,
    BehaviourPolicy,
    Parameter,
    ParameterId,
    TraceKind,
)
from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES

Q15_ONE = 1 << 15
ALGORITHMS = {"gq": Algorithm.Gq, "greedy_gq": Algorithm.GreedyGq, "td": Algorithm.Td}
TRACES = {"accumulating": TraceKind.Accumulating, "replacing": TraceKind.Replacing}
LEARNER_FIELDS = {
    # name: (LearnerConfig field, unit)
    "algorithm": ("algorithm", "gq | greedy_gq | td"),
    "reward_sensor": ("reward_sensor", "sensor name or index 0..45"),
    "gamma": ("gamma", "discount γ in [0, 1]"),
    "lambda": ("lambda_", "trace decay λ in [0, 1]"),
    "alpha_theta": ("alpha_theta", "step size α_θ ≥ 0 (the robot divides it by 6 active features)"),
    "alpha_w": ("alpha_w", "step size α_w ≥ 0 (divided the same way)"),
    "trace": ("trace", "accumulating | replacing"),
}
GLOBAL_NAMES = {
    "behaviour": "uniform:BIAS (repeat bias in [0, 1]) or fixed:ACTION",
    "telemetry_period": "ticks (10 ms) between StateDrops, 1..65535",
    "safety_timeout": "ms of host-link silence before the wheels stop, "
    f"{SAFETY_TIMEOUT_MS_RANGE[0]}..{SAFETY_TIMEOUT_MS_RANGE[1]} (Idle only)",
    "bus_silence": "ms without a bus tick before the robot stops, "
    f"{BUS_SILENCE_MS_RANGE[0]}..{BUS_SILENCE_MS_RANGE[1]} (Idle only)",
}


def int_in(value: object, lo: int, hi: int) -> bool:
    """Whether `value` is an integer (not a bool, not a float) in lo..hi, both included: the
    check of an index or a count read from a file."""
    return isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi


def sensor_of(text: str) -> int:
    """A sensor by name (MagX) or index (13)."""
    if text.isascii() and text.isdigit():
        i = int(text)
        if i < SENSOR_COUNT:
            return i
    elif text in SENSOR_NAMES:
        return SENSOR_NAMES.index(text)
    raise CritterError(
        f"unknown sensor {text!r}: use a name ({', '.join(SENSOR_NAMES[:3])}, ..., MagX, "
        f"IrDistance2, ...) or an index 0..{SENSOR_COUNT - 1}"
    )


@dataclass(frozen=True)
class Name:
    """A parsed parameter name."""

    kind: str  # "learner", "range" or a GLOBAL_NAMES key
    learner: int = 0
    field: str = ""
    sensor: int = 0

    def __str__(self) -> str:
        if self.kind == "learner":
            return f"learner.{self.learner}.{self.field}"
        if self.kind == "range":
            return f"range.{SENSOR_NAMES[self.sensor]}"
        return self.kind

    @property
    def id(self) -> Any:
        if self.kind == "learner":
            return ParameterId.Learner(learner=self.learner)
        if self.kind == "range":
            return ParameterId.CalibrationRange(sensor=self.sensor)
        return {
            "behaviour": ParameterId.BehaviourPolicy(),
            "telemetry_period": ParameterId.TelemetryRate(),
            "safety_timeout": ParameterId.SafetyTimeout(),
            "bus_silence": ParameterId.BusSilence(),
        }[self.kind]


def parse_name(text: str, learners: int | None = None) -> Name:
    parts = text.split(".")
    if parts[0] == "learner" and len(parts) == 3:
        if not parts[1].isdigit() or (learners is not None and int(parts[1]) >= learners):
            bound = f"0..{learners - 1}" if learners else "a whole number from 0"
            raise CritterError(
                f"{text}: the learner index must be {bound}, for example learner.0.gamma"
            )
        if parts[2] not in LEARNER_FIELDS:
            raise CritterError(
                f"{text}: a learner has {', '.join(LEARNER_FIELDS)}; see `critter params --help`"
            )
        return Name("learner", learner=int(parts[1]), field=parts[2])
    if parts[0] == "range" and len(parts) == 2:
        return Name("range", sensor=sensor_of(parts[1]))
    if len(parts) == 1 and text in GLOBAL_NAMES:
        return Name(text)
    raise CritterError(
        f"unknown parameter {text!r}: use learner.K.FIELD, range.SENSOR, behaviour, "
        "telemetry_period, safety_timeout or bus_silence (`critter params --help` lists them)"
    )


def all_names(learners: int) -> list[Name]:
    names = [Name("learner", learner=k, field=f) for k in range(learners) for f in LEARNER_FIELDS]
    names += [Name(n) for n in GLOBAL_NAMES]
    names += [Name("range", sensor=s) for s in range(SENSOR_COUNT)]
    return names


def value_of(name: Name, parameter: Any) -> Any:
    """The JSON-able value of `name` in a Parameter the robot returned."""
    if name.kind == "learner":
        v = getattr(parameter.config, LEARNER_FIELDS[name.field][0])
        if name.field == "algorithm":
            return {a: n for n, a in ALGORITHMS.items()}[Algorithm(v)]
        if name.field == "trace":
            return {t: n for n, t in TRACES.items()}[TraceKind(v)]
        if name.field == "reward_sensor":
            return SENSOR_NAMES[v]
        # Stored as f32: show the shortest decimal that is that f32 (0.98, not 0.98000001907).
        return float(str(np.float32(v)))
    if name.kind == "range":
        return [parameter.min, parameter.max]
    if name.kind == "behaviour":
        policy = parameter.policy
        if isinstance(policy, BehaviourPolicy.Fixed):
            return f"fixed:{policy.action}"
        return f"uniform:{policy.repeat_bias_q15 / Q15_ONE:g}"
    if name.kind == "telemetry_period":
        return parameter.period_ticks
    return parameter.ms


def _number(name: Name, text: str, lo: float, hi: float) -> float:
    try:
        x = float(text)
    except ValueError:
        raise CritterError(f"{name}: {text!r} is not a number") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise CritterError(f"{name}: {text} is outside [{lo:g}, {hi:g}]")
    return x


def _integer(name: Name, text: str, lo: int, hi: int) -> int:
    try:
        x = int(text)
    except ValueError:
        raise CritterError(f"{name}: {text!r} is not an integer") from None
    if not lo <= x <= hi:
        raise CritterError(f"{name}: {x} is outside {lo}..{hi}")
    return x


def learner_value(name: Name, text: str) -> Any:
    """The value of a learner field from its text, checked (no robot needed)."""
    f = name.field
    if f == "algorithm":
        if text not in ALGORITHMS:
            raise CritterError(f"{name}: use one of {', '.join(ALGORITHMS)}")
        return ALGORITHMS[text]
    if f == "trace":
        if text not in TRACES:
            raise CritterError(f"{name}: use one of {', '.join(TRACES)}")
        return TRACES[text]
    if f == "reward_sensor":
        return sensor_of(text)
    if f in ("gamma", "lambda"):
        return _number(name, text, 0.0, 1.0)
    return _number(name, text, 0.0, 1e6)


def new_parameter(name: Name, text: str, current: Any | None) -> Any:
    """The Parameter that sets `name` to `text` (`current` is the learner's Parameter)."""
    if name.kind == "learner":
        assert current is not None
        value = learner_value(name, text)
        config = dataclasses.replace(current.config, **{LEARNER_FIELDS[name.field][0]: value})
        return Parameter.Learner(learner=name.learner, config=config)
    if name.kind == "range":
        lo_hi = text.split(",")
        if len(lo_hi) != 2:
            raise CritterError(f"{name}: give MIN,MAX, for example {name}=-120,340")
        lo = _integer(name, lo_hi[0], -32768, 32767)
        hi = _integer(name, lo_hi[1], -32768, 32767)
        if lo > hi:
            raise CritterError(f"{name}: MIN {lo} is above MAX {hi}")
        return Parameter.CalibrationRange(sensor=name.sensor, min=lo, max=hi)
    if name.kind == "behaviour":
        kind, _, arg = text.partition(":")
        if kind == "uniform":
            bias = _number(name, arg, 0.0, 1.0)
            return Parameter.BehaviourPolicy(
                policy=BehaviourPolicy.UniformRandom(repeat_bias_q15=round(bias * Q15_ONE))
            )
        if kind == "fixed":
            return Parameter.BehaviourPolicy(
                policy=BehaviourPolicy.Fixed(action=_integer(name, arg, 0, 254))
            )
        raise CritterError(f"{name}: give uniform:BIAS (0..1) or fixed:ACTION")
    if name.kind == "telemetry_period":
        return Parameter.TelemetryRate(period_ticks=_integer(name, text, 1, 65535))
    if name.kind == "bus_silence":
        return Parameter.BusSilence(ms=_integer(name, text, *BUS_SILENCE_MS_RANGE))
    return Parameter.SafetyTimeout(ms=_integer(name, text, *SAFETY_TIMEOUT_MS_RANGE))
