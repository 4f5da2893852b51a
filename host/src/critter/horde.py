"""Horde files: a bank of demons over the thesis tile coder, for `critter replay --bank`.

A horde (Sutton et al. 2011) is many demons learning in parallel from one stream of experience.
A horde file, versioned, lists them in tables; each table may name several sensors (and, for a
prediction, several time scales) and is expanded in order::

    format = "critter-horde"
    version = 1

    [[control]]                 # Greedy-GQ(λ) demons (thesis §5.2.7)
    sensors = ["MagX", "Light0"]  # names or indices 0..45, or "all"; or sensor = "MagX"
    goal = "maximize"           # maximize | minimize (reward 1 − normalized value)
    gamma = 0.98                # optional; these are the thesis values (§5.2.8)
    lambda = 0.4
    alpha_theta = 0.1           # divided by the 6 active features, as on the robot
    alpha_w = 0.001
    trace = "accumulating"      # accumulating | replacing

    [[prediction]]              # nexting (Modayil et al. 2014): on-policy predictions
    sensors = ["Light0"]
    gammas = [0.8, 0.95, 0.99]  # time scales in [0, 1); or gamma = 0.9
    lambda = 0.9                # optional, these are the defaults
    alpha_theta = 0.1           # or one per time scale: [0.1, 0.052, 0.039]
    algorithm = "td"            # td | gq (then alpha_w = ..., default 0.001, or a list)
    trace = "accumulating"

A control demon's reward is its sensor normalized by the calibrated range (§5.2.8), or one minus
it for `goal = "minimize"`. A prediction demon predicts the discounted sum of its sensor's
normalized value, G_t = Σ_k γ^k c_{t+1+k}, under the behaviour policy that made the log.

Why predictions use their own tile coder: the behaviour (§5.2.2) repeats the last action with
probability 1/2 + 1/6 and takes each other one with 1/6, so its probabilities depend on the
last action, while a learner's Fixed target policy is the same in every state. GQ(λ) with a
Fixed target over the thesis's state-action features would learn the value of that fixed
policy, off-policy, never the behaviour's. What is exact with the existing learner kinds is a
coder with the thesis's tilings over the same three inputs and ranges but one action block
(state features, critter.experiment.tile_coder(n_actions=1)), every step taken as action 0
with the Fixed target π = (1): then ρ_t = π(a_t) = 1 on every step, φ̄_{t+1} = φ(s_{t+1}), and
`td` (the firmware's TD(λ)-IS, kind td_is) is linear TD(λ) with accumulating or replacing
traces (Sutton 1988) exactly (its importance-sampling product stays 1), and `gq` is GTD(λ) on
policy. The prediction is θᵀφ(s_t). The one action block holds only action 0, so the last
action does not reach these features; the tilings and the bias do.

Parameters are held as f32, as the robot holds them, so a demon with the robot's settings
learns the robot's weights. Control demons round with the robot's stochastic-rounding seed for
their place (critter.experiment.ROUNDING_SEED + k, k counting control demons from 0):
the thesis bank's demons listed first, with the thesis settings, learn its weights bit for bit.
Prediction demons take the seeds after the control demons'.
"""

from __future__ import annotations

import contextlib
import difflib
import math
import signal
import threading
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from critter.errors import CritterError
from critter.params import TRACES, int_in
from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES

HORDE_FORMAT = "critter-horde"
HORDE_VERSION = 1
MAX_DEMONS = 4096
GOALS = ("maximize", "minimize")
PREDICTION_ALGORITHMS = ("td", "gq")
NEXTING_GAMMAS = (0.8, 0.95, 0.99)
# Thesis §5.2.8 (the robot's defaults) and the prediction defaults.
CONTROL_DEFAULTS = {
    "gamma": 0.98, "lambda": 0.4, "alpha_theta": 0.1, "alpha_w": 0.001, "trace": "accumulating",
}  # fmt: skip
PREDICTION_DEFAULTS = {
    "lambda": 0.9, "alpha_theta": 0.1, "alpha_w": 0.001, "algorithm": "td",
    "trace": "accumulating",
}  # fmt: skip
CONTROL_KEYS = {"sensor", "sensors", "goal", *CONTROL_DEFAULTS}
PREDICTION_KEYS = {"sensor", "sensors", "gamma", "gammas", *PREDICTION_DEFAULTS}


# ------------------------------------------------------------------ errors
class HordeError(CritterError):
    """A horde file that cannot be used; the message names the file, the table and the fix."""


class HordeFormatError(HordeError):
    """Not a horde file of the version this critter reads, or not TOML."""


class UnknownKeyError(HordeError):
    """A key the horde file does not have."""


class MissingKeyError(HordeError):
    """A required key (or table) is missing."""


class UnknownSensorError(HordeError):
    """A sensor that is not one of the 46."""


class OutOfRangeError(HordeError):
    """A number outside its range (γ, λ, a step size)."""


class BadValueError(HordeError):
    """A value of the wrong type or not one of the choices."""


class DuplicateDemonError(HordeError):
    """Two demons that are the same."""


# ------------------------------------------------------------------ demons
def f32(x: float) -> float:
    """x as the robot's f32 parameter holds it."""
    return float(np.float32(x))


@dataclass(frozen=True)
class ControlDemon:
    sensor: int
    goal: str  # maximize | minimize
    gamma: float
    lam: float
    alpha_theta: float
    alpha_w: float
    trace: str

    @property
    def name(self) -> str:
        return f"{self.goal} {SENSOR_NAMES[self.sensor]}"


@dataclass(frozen=True)
class PredictionDemon:
    sensor: int
    gamma: float
    lam: float
    alpha_theta: float
    alpha_w: float
    algorithm: str  # td | gq
    trace: str

    @property
    def name(self) -> str:
        return f"{SENSOR_NAMES[self.sensor]} γ={self.gamma:.3g}"


@dataclass(frozen=True)
class Horde:
    control: tuple[ControlDemon, ...]
    prediction: tuple[PredictionDemon, ...]

    def __len__(self) -> int:
        return len(self.control) + len(self.prediction)


# ------------------------------------------------------------------ reading
def read_horde(path: Path) -> Horde:
    """The horde file at `path`, every value checked; HordeError names the fix."""
    if path.is_dir():
        raise HordeError(f"horde file {path} is a directory: give the horde's .toml file")
    if not path.is_file():
        raise HordeError(f"horde file {path} does not exist: see `critter replay --help`")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError) as e:
        raise HordeFormatError(f"cannot read horde file {path}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise HordeFormatError(f"{path} is not valid TOML ({e}): fix the line it names") from None
    return parse_horde(doc, str(path))


def is_horde(path: Path) -> bool:
    """True if `path` declares format = "critter-horde" (any version), so that `--bank` can
    tell a horde from a bank file; False for anything else, which the bank reader then judges."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8-sig")).get("format") == HORDE_FORMAT
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def parse_horde(doc: dict, where: str = "the horde file") -> Horde:
    """A parsed TOML document as a Horde."""
    if doc.get("format") != HORDE_FORMAT:
        raise HordeFormatError(
            f'{where} is not a horde file: it must start with format = "{HORDE_FORMAT}" and '
            f"version = {HORDE_VERSION}"
        )
    version = doc.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        given = "it has none" if version is None else f"not {version!r}"
        raise HordeFormatError(
            f"{where}: version must be the integer {HORDE_VERSION} ({given}): write "
            f"version = {HORDE_VERSION}"
        )
    if version != HORDE_VERSION:
        raise HordeFormatError(
            f"{where} is a version-{version} horde file; this critter reads version "
            f"{HORDE_VERSION}: write version = {HORDE_VERSION} (and its keys, `critter replay "
            "--help`), or use the critter that wrote it"
        )
    unknown = sorted(set(doc) - {"format", "version", "control", "prediction"})
    if unknown:
        raise UnknownKeyError(
            f"{where} has unknown keys {unknown}: it takes format, version and [[control]] and "
            "[[prediction]] tables"
        )
    control: list[ControlDemon] = []
    prediction: list[PredictionDemon] = []
    seen: dict[object, str] = {}
    for kind in ("control", "prediction"):
        tables = doc.get(kind, [])
        if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
            raise BadValueError(f"{where}: {kind} must be [[{kind}]] tables")
        for i, t in enumerate(tables):
            place = f"{where}: [[{kind}]] table {i}"
            demons = _control(t, place) if kind == "control" else _prediction(t, place)
            for j, d in enumerate(demons):
                # a table of several sensors (or time scales) names the demon's place in it
                table = f"[[{kind}]] table {i}"
                label = (
                    f"{table}'s demon {j} ({d.name})" if len(demons) > 1 else f"{table} ({d.name})"
                )
                if d in seen:
                    raise DuplicateDemonError(
                        f"{where}: {label} is the same demon as {seen[d]}: remove one, or give it "
                        "other settings"
                    )
                seen[d] = label
            (control if kind == "control" else prediction).extend(demons)  # type: ignore[arg-type]
    if not control and not prediction:
        raise MissingKeyError(f"{where} has no demons: give a [[control]] or [[prediction]] table")
    if len(control) + len(prediction) > MAX_DEMONS:
        raise HordeError(
            f"{where} has {len(control) + len(prediction)} demons: at most {MAX_DEMONS}"
        )
    return Horde(tuple(control), tuple(prediction))


def _keys(t: dict, allowed: set[str], place: str) -> None:
    for key in sorted(set(t) - allowed):
        near = difflib.get_close_matches(key, sorted(allowed), n=1)
        hint = f"did you mean {near[0]!r}?" if near else f"use {', '.join(sorted(allowed))}"
        raise UnknownKeyError(f"{place} has an unknown key {key!r}: {hint}")


def _sensor(value: object, place: str) -> int:
    if int_in(value, 0, SENSOR_COUNT - 1):
        return value
    if isinstance(value, list):
        raise BadValueError(
            f"{place}: sensor takes one sensor, not the list {value!r}: write sensors = "
            f"{value!r} for a demon each"
        )
    if isinstance(value, str) and value in SENSOR_NAMES:
        return SENSOR_NAMES.index(value)
    same_letters = [n for n in SENSOR_NAMES if n.lower() == str(value).lower()]
    near = same_letters or difflib.get_close_matches(str(value), SENSOR_NAMES, n=1)
    hint = f"did you mean {near[0]!r}? " if near else ""
    raise UnknownSensorError(
        f"{place}: unknown sensor {value!r}: {hint}use a name ({', '.join(SENSOR_NAMES[:3])}, "
        f"..., MagX, IrDistance2, ...) or an index 0..{SENSOR_COUNT - 1}"
    )


def _sensors(t: dict, place: str) -> list[int]:
    if "sensor" in t and "sensors" in t:
        raise BadValueError(f"{place} has both sensor and sensors: give one")
    if "sensor" in t:
        return [_sensor(t["sensor"], place)]
    if "sensors" not in t:
        raise MissingKeyError(f'{place} needs sensor = "NAME" or sensors = ["NAME", ...]')
    given = t["sensors"]
    if given == "all":
        return list(range(SENSOR_COUNT))
    if not isinstance(given, list) or not given:
        raise BadValueError(f'{place}: sensors must be a list of sensor names, or "all"')
    return [_sensor(s, place) for s in given]


def _number(t: dict, key: str, defaults: dict, lo: float, hi: float, place: str, *,
            open_hi: bool = False) -> float:  # fmt: skip
    value = t.get(key, defaults.get(key))
    return _check_number(value, key, lo, hi, place, open_hi=open_hi)


def _check_number(value: object, key: str, lo: float, hi: float, place: str, *,
                  open_hi: bool = False) -> float:  # fmt: skip
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise BadValueError(f"{place}: {key} must be a number, not {value!r}")
    bound = f"[{lo:g}, {hi:g})" if open_hi else f"[{lo:g}, {hi:g}]"
    if not (lo <= value < hi if open_hi else lo <= value <= hi):
        raise OutOfRangeError(f"{place}: {key} = {value} is outside {bound}")
    # The robot takes f32: a value below an open bound must stay below it once rounded
    # (γ = 0.99999999 is 1.0 as an f32).
    if open_hi and not f32(value) < hi:
        raise OutOfRangeError(
            f"{place}: {key} = {value} rounds to {f32(value):g} as the robot's f32, outside "
            f"{bound}: give a value the f32 keeps below {hi:g} (at most {f32_below(hi)!r})"
        )
    return f32(value)


def f32_below(x: float) -> float:
    """The largest f32 below x."""
    import numpy as np

    return float(np.nextafter(np.float32(x), np.float32(-np.inf)))


def _choice(t: dict, key: str, defaults: dict, choices, place: str) -> str:
    value = t.get(key, defaults.get(key))
    if value not in choices:
        raise BadValueError(f"{place}: {key} = {value!r}: use one of {', '.join(choices)}")
    return str(value)


def _control(t: dict, place: str) -> list[ControlDemon]:
    _keys(t, CONTROL_KEYS, place)
    sensors = _sensors(t, place)
    if "goal" not in t:
        raise MissingKeyError(f'{place} needs goal = "maximize" or goal = "minimize"')
    d = CONTROL_DEFAULTS
    goal = _choice(t, "goal", d, GOALS, place)
    gamma = _number(t, "gamma", d, 0.0, 1.0, place)
    lam = _number(t, "lambda", d, 0.0, 1.0, place)
    alpha_theta = _number(t, "alpha_theta", d, 0.0, 10.0, place)
    alpha_w = _number(t, "alpha_w", d, 0.0, 10.0, place)
    trace = _choice(t, "trace", d, tuple(TRACES), place)
    return [ControlDemon(s, goal, gamma, lam, alpha_theta, alpha_w, trace) for s in sensors]


def _prediction(t: dict, place: str) -> list[PredictionDemon]:
    _keys(t, PREDICTION_KEYS, place)
    sensors = _sensors(t, place)
    if "gamma" in t and "gammas" in t:
        raise BadValueError(f"{place} has both gamma and gammas: give one")
    if "gamma" in t:
        raw_gammas = [t["gamma"]]
    elif "gammas" in t:
        raw_gammas = t["gammas"]
        if not isinstance(raw_gammas, list) or not raw_gammas:
            raise BadValueError(
                f"{place}: gammas must be a list of numbers, e.g. [0.8, 0.95, 0.99]"
            )
    else:
        raise MissingKeyError(
            f"{place} needs gamma = 0.9 or gammas = [0.8, 0.95, 0.99] (the time scales)"
        )
    # γ < 1: a return with γ = 1 has no bound on a log that goes on.
    gammas = [_check_number(g, "gamma", 0.0, 1.0, place, open_hi=True) for g in raw_gammas]
    d = PREDICTION_DEFAULTS
    lam = _number(t, "lambda", d, 0.0, 1.0, place)
    alpha_theta = _per_gamma(t, "alpha_theta", d, len(gammas), place)
    algorithm = _choice(t, "algorithm", d, PREDICTION_ALGORITHMS, place)
    if algorithm == "td" and "alpha_w" in t:
        raise BadValueError(f'{place}: alpha_w is for algorithm = "gq"; td has no w')
    alpha_w = (
        _per_gamma(t, "alpha_w", d, len(gammas), place)
        if algorithm == "gq"
        else [0.0] * len(gammas)
    )
    trace = _choice(t, "trace", d, tuple(TRACES), place)
    return [
        PredictionDemon(s, g, lam, alpha_theta[i], alpha_w[i], algorithm, trace)
        for s in sensors
        for i, g in enumerate(gammas)
    ]


def _per_gamma(t: dict, key: str, defaults: dict, n: int, place: str) -> list[float]:
    """A step size for every time scale of a prediction table: one number for all, or a list
    with one per entry of `gammas`, in its order."""
    value = t.get(key, defaults.get(key))
    if isinstance(value, list):
        if len(value) != n:
            raise BadValueError(
                f"{place}: {key} lists {len(value)} values for {n} time scales: give one "
                "number for all, or one value per entry of gammas, in its order"
            )
        return [_check_number(v, key, 0.0, 10.0, place) for v in value]
    return [_number(t, key, defaults, 0.0, 10.0, place)] * n


# ------------------------------------------------------------------ the robot's horde
def to_wire(horde: Horde) -> list:
    """The horde's demons as the robot takes them (Parameter.Demon's DemonConfig), in order:
    the control demons, then the prediction demons."""
    from critter_protocol.messages import DemonConfig, DemonRole, TraceKind

    traces = {"accumulating": TraceKind.Accumulating, "replacing": TraceKind.Replacing}
    out = []
    for c in horde.control:
        role = DemonRole.Maximize if c.goal == "maximize" else DemonRole.Minimize
        out.append(
            DemonConfig(role, c.sensor, c.gamma, c.lam, c.alpha_theta, c.alpha_w, traces[c.trace])
        )
    for p in horde.prediction:
        role = DemonRole.PredictTd if p.algorithm == "td" else DemonRole.PredictGq
        out.append(
            DemonConfig(role, p.sensor, p.gamma, p.lam, p.alpha_theta, p.alpha_w, traces[p.trace])
        )
    return out


def from_wire(configs: list) -> Horde:
    """The robot's demons (DemonConfigs in its order) as a Horde; values as the f32 it holds."""
    from critter_protocol.messages import DemonRole, TraceKind

    traces = {TraceKind.Accumulating: "accumulating", TraceKind.Replacing: "replacing"}
    control: list[ControlDemon] = []
    prediction: list[PredictionDemon] = []
    for c in configs:
        role = DemonRole(c.role)
        values = (f32(c.gamma), f32(c.lambda_), f32(c.alpha_theta), f32(c.alpha_w))
        trace = traces[TraceKind(c.trace)]
        if role in (DemonRole.Maximize, DemonRole.Minimize):
            goal = "maximize" if role == DemonRole.Maximize else "minimize"
            control.append(ControlDemon(int(c.sensor), goal, *values, trace))
        else:
            algorithm = "td" if role == DemonRole.PredictTd else "gq"
            prediction.append(PredictionDemon(int(c.sensor), *values, algorithm, trace))
    return Horde(tuple(control), tuple(prediction))


def horde_to_json(horde: Horde) -> dict:
    """The record a pulled log's experiment keeps of the robot's horde."""
    from dataclasses import asdict

    return {
        "control": [asdict(d) for d in horde.control],
        "prediction": [asdict(d) for d in horde.prediction],
    }


def horde_from_json(d: dict) -> Horde:
    try:
        return Horde(
            tuple(ControlDemon(**c) for c in d["control"]),
            tuple(PredictionDemon(**p) for p in d["prediction"]),
        )
    except (KeyError, TypeError) as e:
        raise HordeError(
            f"the file's horde record is incomplete ({e!r}): pull the log again"
        ) from None


def f32_text(x: float) -> str:
    """The shortest decimal that reads back as the same f32 (0.95, not 0.949999988079071):
    how a horde file shows an f32 parameter. The f64 repr is the fallback, should the decimal
    not read back through f64 to the same f32."""
    text = str(np.float32(x))
    if not math.isfinite(x) or f32(float(text)) != f32(x):
        return repr(x)
    return text


def horde_toml(horde: Horde) -> str:
    """The horde as a horde file, one table per demon (what `critter bank show --toml` writes,
    and what `critter bank set` reads back)."""
    lines = [f'format = "{HORDE_FORMAT}"', f"version = {HORDE_VERSION}", ""]
    for c in horde.control:
        lines += [
            "[[control]]",
            f'sensor = "{SENSOR_NAMES[c.sensor]}"',
            f'goal = "{c.goal}"',
            f"gamma = {f32_text(c.gamma)}",
            f"lambda = {f32_text(c.lam)}",
            f"alpha_theta = {f32_text(c.alpha_theta)}",
            f"alpha_w = {f32_text(c.alpha_w)}",
            f'trace = "{c.trace}"',
            "",
        ]
    for p in horde.prediction:
        lines += [
            "[[prediction]]",
            f'sensor = "{SENSOR_NAMES[p.sensor]}"',
            f"gamma = {f32_text(p.gamma)}",
            f"lambda = {f32_text(p.lam)}",
            f"alpha_theta = {f32_text(p.alpha_theta)}",
            *([f"alpha_w = {f32_text(p.alpha_w)}"] if p.algorithm == "gq" else []),
            f'algorithm = "{p.algorithm}"',
            f'trace = "{p.trace}"',
            "",
        ]
    return "\n".join(lines)


def read_robot_horde(robot) -> Horde | None:
    """The robot's horde, demon by demon, or None if its firmware has the fixed thesis bank."""
    from critter_protocol.messages import ParameterId

    shape = robot.optional_parameter(ParameterId.HordeShape())
    if shape is None:
        return None
    configs = []
    for k in range(shape.control + shape.prediction):
        configs.append(robot.get_parameter(ParameterId.Demon(demon=k)).config)
        if k % 32 == 31:
            robot.keepalive()
    return from_wire(configs)


# A prediction slot's trace entries and the features a step adds to it, and the learner's
# trace threshold (critter_learn::horde::PREDICTION_TRACE_CAPACITY, the firmware's
# horde_bank::ACTIVE and critter_learn::learner::DEFAULT_TRACE_THRESHOLD).
PREDICTION_TRACE_CAPACITY = 702
PREDICTION_ACTIVE = 6
TRACE_THRESHOLD = 1.0 / 65536.0


def prediction_trace_steps(gamma: float, lam: float, trace: str) -> int | None:
    """The robot's check of a prediction demon's trace (horde_bank::trace_steps and
    check_demon, from the f32 values it holds): the steps a trace entry stays at or above the
    threshold, or None when the entries that many steps add would not fit its slot."""
    gl = gamma * lam
    if gl >= 1.0:
        return None
    x = 1.0 / (1.0 - gl) if trace == "accumulating" else 1.0
    steps = 1
    while x >= TRACE_THRESHOLD:
        x *= gl
        steps += 1
        if steps > PREDICTION_TRACE_CAPACITY:
            return None
    return steps if steps * PREDICTION_ACTIVE <= PREDICTION_TRACE_CAPACITY else None


def set_robot_horde(robot, horde: Horde, progress=None) -> Horde:
    """Configures the robot's horde (Idle only; a new experiment) and reads it back; returns
    what the robot holds. HordeError if the firmware has no horde or its pool is too small."""
    from critter_protocol.messages import ParameterId

    cap = robot.optional_parameter(ParameterId.HordeCapacity())
    if cap is None:
        raise HordeError(
            "this firmware has the fixed thesis bank, not a horde: run a horde firmware "
            '(critter-native --horde, or the critter-qemu-horde image; README, "A horde on '
            'board")'
        )
    n_c, n_p = len(horde.control), len(horde.prediction)
    if n_c > cap.control or n_p > cap.prediction:
        raise HordeError(
            f"the horde has {n_c} control and {n_p} prediction demons; the board's pool holds "
            f"{cap.control} and {cap.prediction}: leave demons out of the horde file"
        )
    for p in horde.prediction:
        if prediction_trace_steps(f32(p.gamma), f32(p.lam), p.trace) is None:
            # Refused here, before anything is sent: the robot refuses it too, but only once
            # its shape is set, and its previous horde then comes back as a new experiment.
            raise HordeError(
                f"prediction {p.name} (λ={p.lam:.3g}, {p.trace} trace) would keep more trace "
                f"entries alive than a prediction slot's {PREDICTION_TRACE_CAPACITY} "
                f"({PREDICTION_ACTIVE} features a step): lower its γ or λ (γ = 0.99 with "
                "λ = 0.9 fills a slot)"
                + ("" if p.trace == "replacing" else ', or give it trace = "replacing"')
            )
    before = read_robot_horde(robot)
    wire = to_wire(horde)
    names = [d.name for d in (*horde.control, *horde.prediction)]
    try:
        send_horde(robot, n_c, n_p, wire, progress)
    except KeyboardInterrupt:
        # Half sent, the robot's horde matches no file (its first demons new, the rest old
        # or defaults): the previous one goes back, with Ctrl-C held off until it is.
        if before is None:
            raise
        try:
            with _ctrl_c_held():
                send_horde(robot, len(before.control), len(before.prediction), to_wire(before))
        except CritterError as e:
            raise HordeError(
                f"interrupted while the horde was sent, and its previous horde could not be put "
                f"back ({e}): the robot's horde is half set; set the bank again"
            ) from None
        raise HordeInterrupted(
            "interrupted while the horde was sent: the robot's previous horde is back (a new "
            "experiment: its weights are zero); set the bank again"
        ) from None
    except CritterError as e:
        # The robot checks each demon as it comes (a prediction whose trace would outgrow its
        # slot, say): put its previous horde back, so that a refused file changes no demon.
        k = getattr(e, "demon", None)
        if before is not None:
            with _ctrl_c_held() as pressed:
                send_horde(robot, len(before.control), len(before.prediction), to_wire(before))
            if pressed:
                raise HordeInterrupted(
                    f"interrupted; the robot had refused "
                    f"{'demon ' + str(k) if k is not None else 'the horde'} ({e}): its previous "
                    "horde is back (a new experiment: its weights are zero)"
                ) from None
        which = f"demon {k} ({names[k]})" if k is not None else "the horde"
        raise HordeError(
            f"the robot refused {which}: {e}; its previous horde is back (a new experiment: "
            "its weights are zero). Change that demon in the file and set the bank again"
        ) from None
    held = read_robot_horde(robot)
    if held != horde:
        raise HordeError(
            "the robot holds another horde than the one sent (a demon changed on the way?): "
            "run `critter bank set` again"
        )
    return held


class HordeInterrupted(KeyboardInterrupt):
    """Ctrl-C while a horde was sent; the robot's previous horde was put back."""


@contextlib.contextmanager
def _ctrl_c_held():
    """Ctrl-C held off until the block ends: SIGINT's handler only records a press (yielded,
    a list that is not empty once one came), then the old handler is back. A signal mask
    would not do: the kernel hands a terminal's SIGINT to any thread that does not block it
    (numpy's BLAS threads), and Python then raises in the main thread all the same. Only the
    main thread may set handlers; elsewhere the block runs as it is."""
    pressed: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield pressed
        return
    old = signal.signal(signal.SIGINT, lambda signum, frame: pressed.append(signum))
    try:
        yield pressed
    finally:
        signal.signal(signal.SIGINT, old)


def send_horde(robot, n_control: int, n_prediction: int, wire, progress=None) -> None:
    """The shape, then every demon; a CritterError from demon k carries `demon = k`."""
    from critter_protocol.messages import Parameter

    robot.set_parameter(Parameter.HordeShape(control=n_control, prediction=n_prediction))
    for k, config in enumerate(wire):
        try:
            robot.set_parameter(Parameter.Demon(demon=k, config=config))
        except CritterError as e:
            e.demon = k
            raise
        if progress is not None:
            progress(k + 1, len(wire))
