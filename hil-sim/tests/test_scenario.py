"""Scenario files: the built-in lab loads; a bad file gets a message naming the field."""

import math

import pytest
from typer.testing import CliRunner

from critter_sim.cli import app
from critter_sim.scenario import ScenarioError, builtin_names, load_scenario, parse_scenario

LAB = load_scenario("lab")


def _lab_text():
    from importlib import resources

    return (resources.files("critter_sim") / "scenarios" / "lab.toml").read_text()


def test_builtin_lab_resembles_the_thesis_lab():
    assert "lab" in builtin_names()
    s = LAB
    # The robot is near a wall: within 0.3 m of the body's edge.
    gaps = (s.start.x, s.start.y, s.pen.width - s.start.x, s.pen.height - s.start.y)
    assert min(gaps) - 0.19 < 0.3
    assert s.dock.beacon_period_s == 0.5
    assert s.heat and s.window.end > s.window.start


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("width = 3.0", 'width = "wide"', "pen.width"),
        ("width = 3.0", "width = -3.0", "pen.width"),
        ("width = 3.0", "widht = 3.0", "pen.width"),  # and the message names 'widht'
        ("[noise]", "[noise]\nlight = 2.0\nmagentometer = 1.0", "noise.magentometer"),
        ("heading_deg = 90", "", None),  # optional: fine
        ("x = 1.3", "x = 9.0", "start.x"),
        ('wall = "west"', 'wall = "up"', "window.wall"),
        ("end = 2.0", "end = 0.1", "window.end"),
        ("period_s = 0.5", "period_s = 0", "dock.beacon.period_s"),
        ("temperature_c = 45.0", "temperature_c = true", "heat[0].temperature_c"),
        ("seed = 1", "seed = -1", "seed"),
        ("scale = 1.0", "scale = -1.0", "noise.scale"),
        # The robot would start on the dock (centre (2.4, 2.45)): the body could not be there.
        ("x = 1.3\ny = 0.45", "x = 2.4\ny = 2.2", "start"),
    ],
)
def test_a_bad_field_is_named(old, new, field):
    text = _lab_text()
    assert old in text
    bad = text.replace(old, new, 1)
    if field is None:
        parse_scenario(bad)
        return
    with pytest.raises(ScenarioError) as e:
        parse_scenario(bad, "bad.toml")
    assert e.value.field_path == field
    assert f"'{field}'" in str(e.value) and "bad.toml" in str(e.value)


def test_a_missing_table_and_bad_toml_are_reported():
    text = _lab_text()
    start = text.index("[pen]")
    end = text.index("[start]")
    with pytest.raises(ScenarioError, match="field 'pen': is required"):
        parse_scenario(text[:start] + text[end:])
    with pytest.raises(ScenarioError, match="not valid TOML"):
        parse_scenario("[pen\nwidth = 1")


def test_the_cli_names_the_field_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(_lab_text().replace("height = 2.6", "height = [1]"))
    result = CliRunner().invoke(app, ["render", "--scenario", str(bad), "--out",
                                      str(tmp_path / "x.png")])  # fmt: skip
    assert result.exit_code == 2
    assert "field 'pen.height'" in result.output
    assert "Traceback" not in result.output and result.exception.__class__ is SystemExit
    missing = CliRunner().invoke(app, ["render", "--scenario", "nowhere"])
    assert missing.exit_code == 2 and "not a built-in scenario" in missing.output


def test_values_past_the_physical_bounds_are_refused_before_they_reach_the_physics():
    """Each of these used to load and then end the simulator in its sensor model (an infinite
    reading, a math domain error) or in its constructor."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "SCENARIOS.md").read_text()
    base = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    for extra, field in [
        ("[[lamp]]\nx = 1.0\ny = 0.5\nbrightness = 1e307", "lamp[0].brightness"),
        ("[noise]\nscale = 1e308", "noise.scale"),
        (
            "[ambient]\ndaylight_swing = 0.5\ndaylight_period_s = 5e-324",
            "ambient.daylight_period_s",
        ),
    ]:
        with pytest.raises(ScenarioError) as e:
            parse_scenario(base + "\n" + extra + "\n", "bounds.toml")
        assert e.value.field_path == field, str(e.value)
    with pytest.raises(ScenarioError, match="nested too deep"):
        parse_scenario(base + "\na = " + "[" * 5000 + "]" * 5000 + "\n", "deep.toml")
    # At the bounds the physics stays finite: readings are int16 and the pose inside the pen.
    from critter_sim.simulator import Simulator

    strong = base + "\n[[lamp]]\nx = 1.0\ny = 0.5\nbrightness = 1e6\n[noise]\nscale = 1000\n"
    sim = Simulator(parse_scenario(strong, "strong.toml"), seed=0)
    for t in range(200):
        reading = sim.step((25, -25, 25) if t % 40 < 20 else (-25, 25, -25))
        assert all(-32768 <= v <= 32767 for v in reading)
    assert math.isfinite(sim.body.x) and math.isfinite(sim.body.theta)


def test_the_minimal_file_in_scenarios_md_loads_and_runs():
    from pathlib import Path

    from critter_sim.simulator import Simulator

    doc = (Path(__file__).resolve().parents[1] / "SCENARIOS.md").read_text()
    text = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    scenario = parse_scenario(text, "SCENARIOS.md")
    assert scenario.heat == () and scenario.dock.beacon_period_s == 0.5
    sim = Simulator(scenario, seed=0)
    assert len(sim.step((10, 10, 10))) == 46


# ---------------------------------------------------------------- the demo's extra scenarios
def _oracle_target(scenario: str, sensor: str) -> float:
    from critter_sim.oracle import oracle_evaluation

    return oracle_evaluation(scenario, sensor, seed=3, steps=5, starts=1).target_heading_deg


def _bearing_deg(x0: float, y0: float, x1: float, y1: float) -> float:
    return math.degrees(math.atan2(y1 - y0, x1 - x0)) % 360.0


def _angle_between(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_the_extra_builtin_scenarios_load_and_differ_from_the_lab_as_named():
    names = set(builtin_names())
    assert {"lab", "lab-north-east", "pen-large", "dock-south"} <= names
    north = load_scenario("lab-north-east")
    assert _angle_between(north.magnetic.north_deg, LAB.magnetic.north_deg) == 90.0
    large = load_scenario("pen-large")
    assert (large.pen.width, large.pen.height) == pytest.approx(
        (1.5 * LAB.pen.width, 1.5 * LAB.pen.height)
    )
    # 0.3 m between the body (radius 0.19 m) and the west wall, not the lab's south wall
    assert large.start.x - 0.19 == pytest.approx(0.3)
    south = load_scenario("dock-south")
    assert south.dock.y < south.pen.height / 2 < LAB.dock.y


def test_the_oracle_follows_magnetic_north_and_the_dock():
    """The physics, not the files' numbers: MagX is largest facing magnetic north, so turning
    north by 90° turns the oracle's resting heading with it; the beacon is brightest facing the
    dock, wherever the dock is."""
    lab, turned = _oracle_target("lab", "MagX"), _oracle_target("lab-north-east", "MagX")
    assert _angle_between(lab, LAB.magnetic.north_deg) < 15.0
    assert _angle_between(turned, load_scenario("lab-north-east").magnetic.north_deg) < 15.0
    for name in ("lab", "dock-south"):
        sc = load_scenario(name)
        to_dock = _bearing_deg(sc.start.x, sc.start.y, sc.dock.x, sc.dock.y)
        assert _angle_between(_oracle_target(name, "IrBeacon0"), to_dock) < 30.0, name


def test_files_that_are_no_scenario_and_too_many_entries_are_refused(tmp_path):
    import os
    from importlib import resources

    from critter_sim.scenario import MAX_ENTRIES

    lab = (resources.files("critter_sim") / "scenarios" / "lab.toml").read_text()
    # A byte-order mark, as some editors write, is taken.
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + lab.encode())
    assert load_scenario(bom).name == "lab"
    # A device or a pipe is refused before it is read (/dev/zero never ends, a FIFO blocks).
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    for path in (fifo, "/dev/zero"):
        with pytest.raises(ScenarioError, match="not a regular file"):
            load_scenario(path)
    big = tmp_path / "big.toml"
    big.write_text(lab + "# " + "x" * (1 << 20) + "\n")
    with pytest.raises(ScenarioError, match="over 1 MiB"):
        load_scenario(big)
    # Each [[...]] array has at most MAX_ENTRIES entries: each costs every tick.
    heat = "[[heat]]\nx = 1.0\ny = 1.0\ntemperature_c = 40\nradius = 1\n"
    lamp = "[[lamp]]\nx = 1.0\ny = 1.0\nbrightness = 10\n"
    magnet = "[[magnetic.disturbance]]\nx = 1.0\ny = 1.0\nstrength = 5\ndirection_deg = 0\n"
    for entry, field in ((heat, "heat"), (lamp, "lamp"), (magnet, "magnetic.disturbance")):
        many = tmp_path / "many.toml"
        many.write_text(lab + "\n" + entry * (MAX_ENTRIES + 1))
        with pytest.raises(ScenarioError, match=rf"'{field}'.*at most {MAX_ENTRIES}"):
            load_scenario(many)


def test_a_builtin_name_is_the_builtin_whatever_the_working_directory_holds(tmp_path, monkeypatch):
    """A demo's OUT named after its scenario (`OUT=dock-south`) is a directory `dock-south`
    in the working directory: the simulator started there read it as the scenario file and
    failed. The bare name is the built-in; `./name` is the file."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "dock-south").mkdir()
    (tmp_path / "lab").write_text("not toml [")
    assert load_scenario("dock-south").name == "dock-south"
    assert load_scenario("lab").name == "lab"
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario("./lab")
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario("./dock-south")


def test_a_misspelling_hint_names_only_a_key_that_looks_like_the_missing_one():
    lab = _lab_text()
    with pytest.raises(ScenarioError, match=r"'pen': is required but missing \(is 'pne' a"):
        parse_scenario(lab.replace("[pen]", "[pne]"))
    # A missing table with no look-alike gets no hint (it named 'dock', a table read later).
    without = lab[: lab.index("[pen]")] + lab[lab.index("[start]") :]
    with pytest.raises(ScenarioError) as e:
        parse_scenario(without)
    assert "field 'pen': is required but missing" in str(e.value)
    assert "misspelling" not in str(e.value), e.value


def test_a_heat_source_behind_a_wall_is_refused():
    """The thermal sensors model no wall between them and a source: a heater 0.4 m behind the
    west wall read 29.6 °C facing it (20.5 °C elsewhere), seen through the wall. Heat sources
    must be inside the pen, as lamps are."""
    lab = _lab_text()
    for x, y in (("-0.4", "1.0"), ("1.0", "2.7"), ("3.5", "1.0")):
        with pytest.raises(ScenarioError) as e:
            parse_scenario(lab + f"\n[[heat]]\nx = {x}\ny = {y}\ntemperature_c = 60.0\n")
        assert e.value.field_path in ("heat[2].x", "heat[2].y"), str(e.value)
    inside = parse_scenario(lab + "\n[[heat]]\nx = 1.0\ny = 1.0\ntemperature_c = 60.0\n")
    assert len(inside.heat) == 3


def test_a_dock_facing_the_wall_it_stands_at_is_refused():
    """A dock turned to face its own wall was taken, and its beacon, shining at the wall,
    still reached the pen at 30%."""
    lab = _lab_text()
    assert "facing_deg = 270" in lab  # on the north wall, facing south into the pen
    with pytest.raises(ScenarioError) as e:
        parse_scenario(lab.replace("facing_deg = 270", "facing_deg = 90", 1))
    assert e.value.field_path == "dock.facing_deg" and "turn it to face the pen" in str(e.value)
    # Along the wall, or out into the pen, it stands.
    for facing in (0, 180, 250):
        parse_scenario(lab.replace("facing_deg = 270", f"facing_deg = {facing}", 1))
