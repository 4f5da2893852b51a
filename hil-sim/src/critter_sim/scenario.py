"""Scenario files: the pen, the dock and its beacon, magnetic north, light and heat, noise, start.

A scenario is a TOML file (format in ``hil-sim/SCENARIOS.md``). Loading checks every field and
raises :class:`ScenarioError` naming the field, so a typo never turns into a silent default.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

WALLS = ("north", "south", "east", "west")


class ScenarioError(ValueError):
    """A scenario file is missing, unreadable or has a bad field; the message names the field."""

    def __init__(self, source: str, field_path: str | None, message: str) -> None:
        self.source = source
        self.field_path = field_path
        where = f"field '{field_path}'" if field_path else "file"
        super().__init__(f"scenario {source}: {where}: {message}")


@dataclass(frozen=True)
class Pen:
    width: float  # m, along world x (east)
    height: float  # m, along world y (north)


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    heading_deg: float  # counter-clockwise from world +x


@dataclass(frozen=True)
class Dock:
    x: float
    y: float
    facing_deg: float  # direction the beacon faces, counter-clockwise from world +x
    width: float
    depth: float
    beacon_period_s: float
    beacon_on_s: float
    beacon_clock_error: float  # relative error of the dock's clock, so pulses drift past ticks
    beacon_intensity: float  # raw counts at 1 m, straight on

    def box(self):
        """The dock as the solid box the physics and the IR rays meet (physics.Box)."""
        from critter_sim.physics import Box

        return Box(self.x, self.y, math.radians(self.facing_deg), self.width, self.depth)


@dataclass(frozen=True)
class MagneticDisturbance:
    x: float
    y: float
    strength: float  # raw counts at 1 m (a vertical dipole seen in the plane falls off as 1/r^3)
    direction_deg: float  # direction of its horizontal field


@dataclass(frozen=True)
class Magnetic:
    north_deg: float  # direction of magnetic north, counter-clockwise from world +x
    horizontal: float  # raw counts of the earth field's horizontal part
    vertical: float  # raw counts of its vertical part (MagZ)
    disturbances: tuple[MagneticDisturbance, ...]


@dataclass(frozen=True)
class Window:
    wall: str
    start: float  # m along the wall from its west or south end
    end: float
    brightness: float  # raw counts at 1 m, straight on


@dataclass(frozen=True)
class Lamp:
    x: float
    y: float
    brightness: float  # raw light counts at 1 m; shines in every direction


@dataclass(frozen=True)
class HeatSource:
    x: float
    y: float
    temperature_c: float
    radius: float  # m; a hot disc of this radius


@dataclass(frozen=True)
class Ambient:
    temperature_c: float
    light: float  # raw counts of diffuse light on every light sensor
    daylight_swing: float = 0.0  # the window's brightness swings by this fraction over a day
    daylight_period_s: float = 86_400.0


@dataclass(frozen=True)
class Noise:
    """Multipliers on the default noise of each sensor group (1 = the defaults, 0 = none)."""

    scale: float
    groups: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    name: str
    seed: int
    pen: Pen
    start: Pose
    dock: Dock
    magnetic: Magnetic
    window: Window
    heat: tuple[HeatSource, ...]
    ambient: Ambient
    noise: Noise
    source: str = "<built-in>"
    lamps: tuple[Lamp, ...] = ()

    def with_start(self, x: float, y: float, heading_deg: float) -> Scenario:
        """This scenario with another start; ValueError for a start that is not a finite
        number, or that leaves the body outside the walls or on the dock (as the loader's)."""
        from critter_sim.physics import BODY_RADIUS

        for name, v in (("x", x), ("y", y), ("heading_deg", heading_deg)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"start {name} = {v!r} is not a finite number")
        r = BODY_RADIUS
        if not (r <= x <= self.pen.width - r and r <= y <= self.pen.height - r):
            raise ValueError(
                f"start ({x:g}, {y:g}) puts the robot (radius {r} m) outside the "
                f"{self.pen.width:g} x {self.pen.height:g} m pen"
            )
        if self.dock.box().push_out(x, y, r):
            raise ValueError(f"start ({x:g}, {y:g}) overlaps the dock: choose another start")
        return replace(self, start=Pose(float(x), float(y), float(heading_deg)))

    @property
    def window_segment(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The window's two end points in world coordinates."""
        w, h, s, e = self.pen.width, self.pen.height, self.window.start, self.window.end
        return {
            "south": ((s, 0.0), (e, 0.0)),
            "north": ((s, h), (e, h)),
            "west": ((0.0, s), (0.0, e)),
            "east": ((w, s), (w, e)),
        }[self.window.wall]


# Bounds beyond any lab, so that every accepted scenario keeps the physics finite: a pen up to
# 100 m a side, fixtures within that distance, sources (magnets, lamps, the window, the beacon,
# ambient light) up to 10^6 raw counts at 1 m (the sensors saturate far below), and noise up to
# 1000 times appendix A's.
MAX_PEN_M = 100.0
MAX_COUNTS = 1.0e6
MAX_NOISE_SCALE = 1000.0

# Sensor groups that the [noise] table may scale, named as in appendix A.1.
NOISE_GROUPS = (
    "wheel_speed",
    "motor_temperature",
    "motor_current",
    "gyro",
    "accel",
    "magnetometer",
    "ir_distance",
    "light",
    "ir_beacon",
    "thermal",
)


# Room in front of the dock's face that must lie inside the pen (m): the robot's size, so that
# the beacon looks into the pen, not at a wall.
DOCK_CLEARANCE = 0.2

# Entries of each [[...]] array (heat sources, lamps, magnetic disturbances): each costs every
# tick, so thousands would slow the simulator below real time without saying why.
MAX_ENTRIES = 64
# A scenario file is a few kilobytes.
MAX_FILE_BYTES = 1 << 20


class _Table:
    """One TOML table being read; remembers which keys were used to reject unknown ones."""

    def __init__(self, source: str, path: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(source, path, f"expected a table, got {type(data).__name__}")
        self.source, self.path, self.data, self.used = source, path, data, set()

    def _where(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def _get(self, key: str, default: Any) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                message = "is required but missing"
                # Only a key that looks like it: the first unread key named a valid table
                # read later ('dock' for a missing 'pen').
                strays = sorted(set(self.data) - self.used - {key})
                close = difflib.get_close_matches(key, strays, n=1, cutoff=0.6)
                if close:
                    message += f" (is {close[0]!r} a misspelling of it?)"
                raise ScenarioError(self.source, self._where(key), message)
            return default
        return self.data[key]

    def number(self, key: str, default: Any = None, *, lo: float | None = None,
               hi: float | None = None, positive: bool = False) -> float:  # fmt: skip
        value = self._get(key, _REQUIRED if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(self.source, self._where(key), f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ScenarioError(self.source, self._where(key), f"must be finite, got {value}")
        if positive and value <= 0:
            raise ScenarioError(self.source, self._where(key), f"must be > 0, got {value:g}")
        if lo is not None and value < lo:
            raise ScenarioError(self.source, self._where(key), f"must be >= {lo:g}, got {value:g}")
        if hi is not None and value > hi:
            raise ScenarioError(self.source, self._where(key), f"must be <= {hi:g}, got {value:g}")
        return value

    def integer(self, key: str, default: Any = None) -> int:
        value = self._get(key, _REQUIRED if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(
                self.source, self._where(key), f"expected an integer, got {value!r}"
            )
        if not 0 <= value < 2**63:
            raise ScenarioError(self.source, self._where(key), f"must be in 0..2^63-1, got {value}")
        return value

    def string(self, key: str, default: Any = None, *, choices: tuple[str, ...] = ()) -> str:
        value = self._get(key, _REQUIRED if default is None else default)
        if not isinstance(value, str):
            raise ScenarioError(self.source, self._where(key), f"expected a string, got {value!r}")
        if choices and value not in choices:
            raise ScenarioError(
                self.source, self._where(key), f"must be one of {', '.join(choices)}; got {value!r}"
            )
        return value

    def table(self, key: str, *, required: bool = True) -> _Table:
        value = self._get(key, _REQUIRED if required else {})
        return _Table(self.source, self._where(key), value)

    def tables(self, key: str, at_most: int = MAX_ENTRIES) -> list[_Table]:
        value = self._get(key, [])
        if not isinstance(value, list):
            raise ScenarioError(
                self.source, self._where(key), "expected an array of tables ([[...]])"
            )
        if len(value) > at_most:
            raise ScenarioError(
                self.source, self._where(key), f"{len(value)} entries; at most {at_most}"
            )
        return [_Table(self.source, f"{self._where(key)}[{i}]", v) for i, v in enumerate(value)]

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used))
            raise ScenarioError(
                self.source, self._where(unknown[0]), f"unknown field; known fields here: {known}"
            )


_REQUIRED = object()


def scenario_from_data(source: str, data: dict[str, Any]) -> Scenario:
    """A scenario from already-parsed TOML data; ``source`` names it in error messages."""
    top = _Table(source, "", data)
    name = top.string("name", "unnamed")
    seed = top.integer("seed", 0)

    t = top.table("pen")
    pen = Pen(
        t.number("width", positive=True, hi=MAX_PEN_M),
        t.number("height", positive=True, hi=MAX_PEN_M),
    )
    t.done()
    if pen.width < 0.6 or pen.height < 0.6:
        raise ScenarioError(source, "pen", "the pen must be at least 0.6 m x 0.6 m for the robot")

    def inside(t: _Table, margin: float) -> tuple[float, float]:
        x = t.number("x", lo=margin, hi=pen.width - margin)
        y = t.number("y", lo=margin, hi=pen.height - margin)
        return x, y

    t = top.table("start")
    from critter_sim.physics import BODY_RADIUS

    sx, sy = inside(t, BODY_RADIUS)
    start = Pose(sx, sy, t.number("heading_deg", 0.0))
    t.done()

    t = top.table("dock")
    dx, dy = inside(t, 0.0)
    b = t.table("beacon", required=False)
    period = b.number("period_s", 0.5, positive=True)
    dock = Dock(
        dx,
        dy,
        t.number("facing_deg"),
        t.number("width", 0.30, positive=True, hi=min(pen.width, pen.height)),
        t.number("depth", 0.15, positive=True, hi=min(pen.width, pen.height)),
        period,
        b.number("on_s", 0.1, positive=True, hi=period),
        b.number("clock_error", 0.013, lo=-0.5, hi=0.5),
        b.number("intensity", 120.0, lo=0.0, hi=MAX_COUNTS),
    )
    b.done()
    t.done()
    # The beacon must look into the pen: a dock turned to face the wall it stands at lit the
    # wall, and its light still reached the pen.
    ahead = dock.depth / 2 + DOCK_CLEARANCE
    fx = dock.x + ahead * math.cos(math.radians(dock.facing_deg))
    fy = dock.y + ahead * math.sin(math.radians(dock.facing_deg))
    if not (0.0 < fx < pen.width and 0.0 < fy < pen.height):
        raise ScenarioError(
            source,
            "dock.facing_deg",
            f"the dock at ({dock.x:g}, {dock.y:g}) faces {dock.facing_deg:g}° into the wall "
            f"(its beacon must look into the pen: {DOCK_CLEARANCE:g} m in front of it is "
            "outside): turn it to face the pen",
        )
    if dock.box().push_out(start.x, start.y, BODY_RADIUS) is not None:
        raise ScenarioError(
            source,
            "start",
            f"the robot (a disc of radius {BODY_RADIUS} m) at ({start.x:g}, {start.y:g}) "
            "overlaps the dock: move the start or the dock",
        )

    t = top.table("magnetic")
    disturbances = []
    for d in t.tables("disturbance"):
        disturbances.append(
            MagneticDisturbance(
                d.number("x", lo=-MAX_PEN_M, hi=MAX_PEN_M),
                d.number("y", lo=-MAX_PEN_M, hi=MAX_PEN_M),
                d.number("strength", lo=-MAX_COUNTS, hi=MAX_COUNTS),
                d.number("direction_deg", 0.0),
            )
        )
        d.done()
    magnetic = Magnetic(
        t.number("north_deg"),
        t.number("horizontal", 400.0, positive=True, hi=MAX_COUNTS),
        t.number("vertical", -350.0, lo=-MAX_COUNTS, hi=MAX_COUNTS),
        tuple(disturbances),
    )
    t.done()

    t = top.table("window")
    wall = t.string("wall", choices=WALLS)
    length = pen.width if wall in ("north", "south") else pen.height
    ws = t.number("start", lo=0.0, hi=length)
    we = t.number("end", lo=0.0, hi=length)
    if we <= ws:
        raise ScenarioError(source, "window.end", f"must be greater than window.start ({ws:g})")
    window = Window(wall, ws, we, t.number("brightness", 500.0, lo=0.0, hi=MAX_COUNTS))
    t.done()

    heat = []
    for h in top.tables("heat"):
        # Inside the pen, as a lamp: the thermal sensors see no wall between them and a
        # source, so one behind a wall would be seen through it.
        hx, hy = inside(h, 0.0)
        heat.append(
            HeatSource(
                hx,
                hy,
                h.number("temperature_c", lo=-40.0, hi=400.0),
                h.number("radius", 0.15, positive=True, hi=MAX_PEN_M),
            )
        )
        h.done()

    lamps = []
    for lamp in top.tables("lamp"):
        x, y = inside(lamp, 0.0)
        lamps.append(Lamp(x, y, lamp.number("brightness", lo=0.0, hi=MAX_COUNTS)))
        lamp.done()

    t = top.table("ambient", required=False)
    ambient = Ambient(
        t.number("temperature_c", 20.5, lo=-20.0, hi=60.0),
        t.number("light", 80.0, lo=-MAX_COUNTS, hi=MAX_COUNTS),
        t.number("daylight_swing", 0.0, lo=0.0, hi=1.0),
        t.number("daylight_period_s", 86_400.0, lo=1.0),
    )
    t.done()

    t = top.table("noise", required=False)
    scale = t.number("scale", 1.0, lo=0.0, hi=MAX_NOISE_SCALE)
    groups = {g: t.number(g, 1.0, lo=0.0, hi=MAX_NOISE_SCALE) for g in NOISE_GROUPS if g in t.data}
    t.done()

    top.done()
    return Scenario(
        name, seed, pen, start, dock, magnetic, window, tuple(heat), ambient, Noise(scale, groups),
        source, tuple(lamps),
    )  # fmt: skip


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package."""
    root = resources.files("critter_sim") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path = "lab") -> Scenario:
    """Load a built-in scenario by name (``lab``) or a TOML file by path."""
    return parse_scenario(scenario_text(name_or_path), str(name_or_path))


def scenario_text(name_or_path: str | Path = "lab") -> str:
    """The TOML text of a built-in scenario or of a scenario file (what `load_scenario`
    parses). A built-in's bare name (``lab``, no directory and no ``.toml``) is the built-in
    even where a file or directory of that name is in the working directory (a demo's OUT
    named after its scenario, say); ``./lab`` names such a file."""
    text_source = str(name_or_path)
    path = Path(name_or_path)
    if isinstance(name_or_path, str) and text_source in builtin_names():
        return (resources.files("critter_sim") / "scenarios" / f"{text_source}.toml").read_text()
    if path.suffix != ".toml" and not path.exists():
        raise ScenarioError(
            text_source,
            None,
            f"no such file, and not a built-in scenario ({', '.join(builtin_names())})",
        )
    try:
        if path.exists() and not path.is_file():
            raise ScenarioError(text_source, None, "is not a regular file: give a .toml file")
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
        if len(raw) > MAX_FILE_BYTES:
            raise ScenarioError(
                text_source, None, f"is over {MAX_FILE_BYTES >> 20} MiB: not a scenario file"
            )
        return raw.decode("utf-8-sig")  # (a byte-order mark is taken, and dropped)
    except OSError as e:
        raise ScenarioError(text_source, None, f"cannot read it: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ScenarioError(text_source, None, "is not UTF-8 text") from None


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse scenario TOML text; ``source`` names it in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(source, None, f"not valid TOML: {e}") from None
    except RecursionError:
        raise ScenarioError(source, None, "not valid TOML: nested too deep") from None
    return scenario_from_data(source, data)
