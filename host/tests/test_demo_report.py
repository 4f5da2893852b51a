"""The demo's offline parts: the verdict rule, scores, the start headings, the report's text
and the command's refusals of bad sizes (no firmware needed)."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from typer.testing import CliRunner

from critter.cli import app
from critter.demo import report
from critter.demo.pipeline import Config, start_headings
from critter.errors import CritterError

SCHEMA = Path(__file__).resolve().parents[1] / "src" / "critter" / "schemas" / "demo_results.json"


def test_the_verdict_rule_on_the_last_50_decisions():
    assert report.verdict([1] * 100 + [0] * 50)["verdict"] == "rests"
    assert report.verdict([0] * 100 + [2] * 45 + [0] * 5)["verdict"] == "spins"
    flip = report.verdict([1, 2] * 25)
    assert flip["verdict"] == "oscillates" and flip["switches"] == 49
    # 80% STOP with corrections still rests; 70% does not.
    assert report.verdict([0] * 40 + [1] * 10)["verdict"] == "rests"
    assert report.verdict([0] * 35 + [1] * 15)["verdict"] == "oscillates"


def test_start_headings_are_evenly_spaced_from_a_seeded_offset():
    h = start_headings(1, 3)
    assert h == start_headings(1, 3) and h != start_headings(2, 3)
    gaps = sorted(((b - a) % 360.0) for a, b in zip(h, h[1:] + h[:1], strict=True))
    assert gaps == pytest.approx([120.0, 120.0, 120.0], abs=1e-3)


def _stat(m: float) -> dict:
    return {"mean": m, "ci95": [m - 0.01, m + 0.01]}


def _results(partial: bool = False) -> dict:
    ev = {"trial": 0, "heading_deg": 10.0, "steps": 3, "avg_reward": 0.5, "pair": 0,
          "reward_sum_robot": 1.5, "reward_logged_sum": 1.0, "final_reward": 0.5,
          "faulted_decisions": 0,
          "records": {"tick": [10, 20, 30], "action": [0, 0, 0], "flags": [4, 4, 4],
                      "reward_raw": [1, 2, 3]}}  # fmt: skip
    learner = {
        "learner": 0, "sensor": 1, "reward_sensor": "MagX",
        "checkpoints": [{"decisions": 0, "checkpoint": 0, "evaluations": [ev],
                         "avg_reward": _stat(0.3)},
                        {"decisions": 10, "checkpoint": 10, "evaluations": [ev],
                         "avg_reward": _stat(0.8)}],
        "oracle": {"mode": "rest", "target_heading_deg": 90.0, "evaluations": [0.9],
                   "avg_reward": _stat(0.9)},
        "random": {"evaluations": [0.4], "avg_reward": _stat(0.4)},
    }  # fmt: skip
    cfg = Config.quick_config().to_json()
    return {
        "format": "critter-demo-results", "version": 1, "partial": partial,
        "failed": {"phase": "trials", "reason": "interrupted"} if partial else None,
        "config": cfg,
        "facts": {"seed": 1, "scenario": "lab", "board": "native", "commit": "x",
                  "phases": {"learn": 1.0}, "ticks_per_second": {}, "ci_method": "m",
                  "bit_exact": None, "pairs": {}},
        "headings_deg": [10.0], "ranges": None, "learning": None,
        "learners": [learner], "random_runs": [],
    }  # fmt: skip


def test_score_is_learned_minus_random_over_oracle_minus_random(tmp_path):
    r = _results()
    report.analyse(r)
    lr = r["learners"][0]
    assert lr["score"] == pytest.approx((0.8 - 0.4) / (0.9 - 0.4))
    assert lr["beats_random"] is True and lr["verdict"] == "rests"
    assert r["summary"]["learners_at_bar"] == 1
    jsonschema.validate(r, json.loads(SCHEMA.read_text()))
    paths = report.write(r, tmp_path)
    md = paths["md"].read_text()
    assert "PARTIAL" not in md and "| **0.80** |" in md
    assert "<table>" in paths["html"].read_text()


def test_no_score_where_the_oracle_is_no_better_than_random(tmp_path):
    """With oracle and random level (a sensor nothing moves here), (learned − random) /
    (oracle − random) divided noise by noise: scores of 16 came out, and counted at the bar."""
    r = _results()
    lr = r["learners"][0]
    lr["oracle"]["avg_reward"] = {"mean": 0.405, "ci95": [0.39, 0.42]}
    report.analyse(r)
    assert lr["oracle_beats_random"] is False and lr["score"] is None
    assert r["summary"]["learners_at_bar"] == 0
    jsonschema.validate(r, json.loads(SCHEMA.read_text()))
    md = report.write(r, tmp_path)["md"].read_text()
    assert "n/a (oracle ≈ random)" in md


def test_heading_errors_are_measured_against_the_oracles_target_from_each_start():
    """On a plateau of its maximum the oracle rests where it starts, so its target differs
    from start to start; every evaluation was measured against the last start's target."""
    import copy

    r = _results()
    r["headings_deg"] = [10.0, 130.0]
    lr = r["learners"][0]
    first = lr["checkpoints"][-1]["evaluations"][0]
    second = copy.deepcopy(first)
    first.update(heading_deg=10.0, final_heading_deg=12.0)
    second.update(heading_deg=130.0, final_heading_deg=128.0)
    lr["checkpoints"][-1]["evaluations"] = [first, second]
    lr["oracle"].update(target_heading_deg=130.0, target_headings_deg=[10.0, 130.0])
    report.analyse(r)
    assert [e["heading_error_deg"] for e in (first, second)] == pytest.approx([2.0, 2.0])
    assert lr["heading_error_deg"] == pytest.approx(2.0)
    jsonschema.validate(r, json.loads(SCHEMA.read_text()))
    # The figures draw each start's target (they drew the last start's alone).
    assert report.oracle_targets(lr) == [10.0, 130.0]
    lr["oracle"]["target_headings_deg"] = [90.0, 90.0]
    assert report.oracle_targets(lr) == [90.0]
    del lr["oracle"]["target_headings_deg"]
    assert report.oracle_targets(lr) == [130.0]


def test_a_partial_report_says_so_and_where_it_stopped(tmp_path):
    r = _results(partial=True)
    md = report.write(r, tmp_path)["md"].read_text()
    assert "PARTIAL RESULTS" in md and "`trials`" in md
    # Stopped before any evaluation: said so, not "0 of 0 learners ... beats random: no".
    r = _results(partial=True)
    r["learners"] = []
    (tmp_path / "none").mkdir()
    md = report.write(r, tmp_path / "none")["md"].read_text()
    assert "No learner was evaluated before the run stopped." in md and "0 of 0" not in md
    # Or stopped in the trials before any set ended: the learners listed, none evaluated.
    r = _results(partial=True)
    r["learners"][0]["checkpoints"] = []
    (tmp_path / "none-yet").mkdir()
    md = report.write(r, tmp_path / "none-yet")["md"].read_text()
    assert "No learner was evaluated before the run stopped." in md and "0 of 1" not in md


def test_outside_text_in_the_report_is_shown_not_run(tmp_path):
    """A scenario path (or a failure's reason) with HTML in it went into report.html as
    markup, and a `|` split its table cell."""
    r = _results(partial=True)
    r["config"]["scenario"] = "/tmp/<img src=x onerror=alert(1)>|x.toml"
    r["failed"] = {"phase": "trials", "reason": "<script>alert(2)</script>"}
    paths = report.write(r, tmp_path)
    html = paths["html"].read_text()
    assert "<img src=x" not in html and "<script" not in html, html
    assert "&lt;img src=x onerror=alert(1)&gt;|x.toml" in html
    assert "&lt;script&gt;" in html


@pytest.mark.parametrize(
    ("kw", "fragment"),
    [
        ({"board": "arduino"}, "native or qemu"),
        ({"decisions": 100, "checkpoints": [0, 50]}, "must include the last"),
        ({"decisions": 100, "checkpoints": [0, 200]}, "from 0 to --decisions"),
        ({"scenario": "no-such-pen"}, r"not a built-in scenario \(dock-south, lab,"),
        ({"scenario": "/no/such/pen.toml"}, r"\(built-in scenarios: dock-south, lab,"),
    ],
)
def test_bad_sizes_are_refused_before_anything_starts(kw, fragment):
    with pytest.raises(CritterError, match=fragment):
        Config(**kw).check()


def test_the_command_refuses_bad_input_in_one_line_with_exit_2():
    result = CliRunner().invoke(app, ["demo", "--board", "arduino"])
    assert result.exit_code == 2
    assert result.output.strip().startswith("error:") and "native or qemu" in result.output
    result = CliRunner().invoke(app, ["demo", "--checkpoints", "1,x"])
    assert result.exit_code == 2 and "decision counts" in result.output


def _calibrated(scenario: str) -> list[tuple[int, int]]:
    from critter_sim.oracle import calibrate
    from critter_sim.simulator import Simulator

    return calibrate(Simulator(scenario, seed=1).copy())


def test_the_feature_ceiling_of_a_tile_input_is_its_own_best_and_blind_features_cap_it():
    from critter.demo.aliasing import feature_ceiling
    from critter_protocol.sensors import sensor_index
    from critter_sim.scenario import load_scenario

    ir2, ir7 = sensor_index("IrDistance2"), sensor_index("IrDistance7")
    mag, wheel = sensor_index("MagX"), sensor_index("WheelSpeed0")
    ranges = _calibrated("lab")
    start = load_scenario("lab").start
    seen = feature_ceiling("lab", 1, ranges, [ir2, ir7], start.x, start.y)
    # IrDistance2 is itself a tile input: its best heading has cells of its own.
    assert seen[ir2]["score"] > 0.9
    assert seen[ir2]["cell_best"] <= seen[ir2]["rest_best"] + 1e-9
    curve = seen[ir2]["curve"]
    assert len(curve["heading_deg"]) == len(curve["reward"]) == len(curve["cell_value"]) == 360
    # Tile inputs whose ranges no reading reaches code every heading alike (one cell): resting
    # anywhere is then worth the mean, and only spinning could beat it.
    blind = list(ranges)
    blind[mag] = blind[ir2] = blind[wheel] = (32000, 32767)
    capped = feature_ceiling("lab", 1, blind, [ir7], start.x, start.y)[ir7]
    assert capped["cell_best"] == pytest.approx(capped["mean"], abs=1e-3)
    top = capped["rest_best"]
    assert capped["score"] == pytest.approx(
        (max(capped["mean"], capped["spin"]) - capped["mean"])
        / (max(top, capped["spin"]) - capped["mean"]),
        abs=0.02,
    )
    assert capped["score"] < 0.3


def test_the_report_names_learners_whose_feature_ceiling_is_below_the_bar(tmp_path):
    results = _results()
    lr = results["learners"][0]
    lr["feature_ceiling"] = {
        "cell_best": 0.6, "rest_best": 0.95, "spin": 0.5, "mean": 0.45, "score": 0.31,
        "curve": {"heading_deg": [0.0, 180.0], "reward": [0.95, 0.1], "cell_value": [0.6, 0.3]},
    }  # fmt: skip
    jsonschema.validate(results, json.loads(SCHEMA.read_text()))
    report.write(results, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "Below the bar here: **MagX (0.31)**" in md and "0.31 ⚠" in md
    assert (tmp_path / "aliasing.png").stat().st_size > 0
    # A ceiling just under the bar is not rounded up to it.
    lr["feature_ceiling"]["score"] = 0.798
    report.write(results, tmp_path)
    assert "Below the bar here: **MagX (0.798)**" in (tmp_path / "report.md").read_text()


def test_the_fixed_point_reference_joins_the_results_and_the_report(tmp_path):
    """`critter reference OUT` adds each learner's fixed-point score to results.json (under
    the schema) and a section to the report (critter.studies.lspi.attach_to_demo)."""
    from critter.studies import lspi

    results = _results()
    report.analyse(results)
    row = {
        "learner": 0, "reward_sensor": "MagX", "gamma": 0.98, "lambda": 0.4,
        "iterations": 7, "converged": False, "changed": [10, 3, 1, 2, 1, 2, 1],
        "lspi": {"avg_reward": 0.85, "evaluations": [0.85], "score": 0.9},
        "robot": {"avg_reward": 0.79, "evaluations": [0.79], "score": 0.78},
    }  # fmt: skip
    result = {"transitions": 1234, "ridge": lspi.RIDGE, "rows": [row],
              "protocol": {"steps": 250, "orientations": 3, "seeds": [0, 1, 2],
                           "headings_deg": [10.0, 130.0, 250.0]}}  # fmt: skip
    paths = lspi.attach_to_demo(tmp_path, results, result)
    saved = json.loads((tmp_path / "results.json").read_text())
    jsonschema.validate(saved, json.loads(SCHEMA.read_text()))
    ref = saved["learners"][0]["reference"]
    assert (ref["score"], ref["robot_score"], ref["converged"]) == (0.9, 0.78, False)
    md = paths["md"].read_text()
    assert "## The exact fixed point on this run's features and data" in md
    assert "| 0 | MagX | 0.80 | 0.78 | 0.90 | 7 (policies cycle) |" in md
    assert "from 3 headings (the run's start headings: 10°, 130°, 250°)" in md
    assert "reaches the bar of 0.8 for **1 of 1** (MagX)" in md


def test_a_wrapped_ring_after_the_pulls_is_told_apart_from_a_lost_learning_log(tmp_path):
    r = _results()
    r["facts"]["pairs"] = {"pair0": {"seed": 0, "status": {"faults": ["log_overwritten"]}}}
    r["learning"] = {"log": {"records": 10, "bytes": 640, "overwritten_chunks": 0}}
    md = report.write(r, tmp_path)["md"].read_text()
    assert "0 chunks overwritten before the learning log was pulled" in md
    assert "log_overwritten (the ring wrapped during the trials, over records already pulled)" in md
    # Had the learning log lost chunks, the fault is shown as it is.
    r["learning"]["log"]["overwritten_chunks"] = 3
    md = report.write(r, tmp_path)["md"].read_text()
    assert "faults at the end (sticky) log_overwritten;" in md


def test_the_run_facts_count_safety_stops_inside_evaluations_and_name_idle_ones(tmp_path):
    r = _results()
    cps = r["learners"][0]["checkpoints"]
    cps[1]["evaluations"] = [dict(cps[1]["evaluations"][0], faulted_decisions=3)]
    n = sum(len(cp["evaluations"]) for lr in r["learners"] for cp in lr["checkpoints"])
    r["facts"]["pairs"] = {"pair0": {"seed": 0, "status": {"counters": {"link_timeout_stops": 4}}}}
    md = report.write(r, tmp_path)["md"].read_text()
    assert f"| safety stops during evaluations | 3 faulted decisions in 1 of {n} evaluations" in md
    assert "link_timeout_stops 4 (host-link silences over the timeout in any mode, Idle" in md


def test_a_heading_error_is_measured_only_against_a_resting_oracle():
    """results.json and the table agree: a spinning oracle has no heading to rest at, so no
    learner is given a heading error against where it stopped."""
    for mode, expect in (("rest", 30.0), ("spin-left", None)):
        r = _results()
        lr = r["learners"][0]
        lr["oracle"]["mode"] = mode
        lr["checkpoints"][-1]["evaluations"][0]["final_heading_deg"] = 120.0
        report.analyse(r)
        assert lr["heading_error_deg"] == expect
        ev = lr["checkpoints"][-1]["evaluations"][0]
        assert ev.get("heading_error_deg") == expect


def test_a_new_run_in_an_earlier_runs_out_replaces_only_the_demos_own_files(tmp_path):
    """An earlier run's results.json must not outlive a failed new one, nor its checkpoints,
    reference and run directories stay beside the new files; anything else in OUT is kept, and
    a run resumed from OUT itself keeps everything."""
    from critter.demo.pipeline import Config, Demo

    out = tmp_path / "demo-out"
    (out / "runs" / "20261224T000000Z-replay").mkdir(parents=True)
    for name in ("results.json", "report.md", "replay-5000.npz", "reference.png", "notes.txt"):
        (out / name).write_text("earlier")
    Demo(Config.quick_config(out=out, resume=str(out)))._clear_earlier_run()
    assert (out / "results.json").exists() and (out / "runs").exists()
    Demo(Config.quick_config(out=out))._clear_earlier_run()
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_resume_in_another_world_is_refused_and_the_run_keeps_the_world_it_read(
    tmp_path, monkeypatch
):
    """`--resume` compared the scenario by the string given: a file edited since (north
    turned) was taken, and the same file by another path refused. It compares the text now,
    by the hash results.json records, and every reader of a finished run takes the world
    saved in its OUT."""
    import hashlib

    from critter.demo.pipeline import SCENARIO_FILE, Demo
    from critter_sim.scenario import scenario_text

    monkeypatch.chdir(tmp_path)
    world = tmp_path / "world.toml"
    world.write_text(scenario_text("lab"))
    prev = tmp_path / "prev"
    first = Config.quick_config(scenario=str(world), out=prev)
    first.check()
    assert first.scenario_sha256 == hashlib.sha256(world.read_bytes()).hexdigest()
    demo = Demo(first)
    prev.mkdir()
    demo._save_scenario()
    assert (prev / SCENARIO_FILE).read_text() == world.read_text()
    assert demo.scenario == str((prev / SCENARIO_FILE).resolve())
    results = {"config": first.to_json(), "learning": {"decisions": 2000}, "ranges": [],
               "facts": {"bit_exact": {"identical": True}}}  # fmt: skip
    (prev / "results.json").write_text(json.dumps(results))
    for name in ("robot.npz", "log.parquet", "ranges.toml"):
        (prev / name).write_bytes(b"")
    # The same file by a relative path is the same world.
    Config.quick_config(scenario="world.toml", resume=str(prev), out=tmp_path / "a").check()
    # An edited file is another world, refused with the saved one named.
    world.write_text(world.read_text().replace("north_deg = 90", "north_deg = 270"))
    with pytest.raises(CritterError, match=r"not the world the resumed run learned in .*"
                       r"give --scenario .*prev/scenario\.toml"):  # fmt: skip
        Config.quick_config(scenario=str(world), resume=str(prev), out=tmp_path / "b").check()
    Config.quick_config(
        scenario=str(prev / SCENARIO_FILE), resume=str(prev), out=tmp_path / "c"
    ).check()
    # A new run into that OUT from its own saved world: the earlier run's files go first,
    # scenario.toml among them, and the world is written back from the text read at the check
    # (it was read again after the removal, and the run ended as "a critter bug").
    saved = (prev / SCENARIO_FILE).read_text()
    again = Config.quick_config(scenario=str(prev / SCENARIO_FILE), out=prev)
    again.check()
    rerun = Demo(again)
    rerun._clear_earlier_run()
    assert not (prev / SCENARIO_FILE).exists()
    rerun._save_scenario()
    assert (prev / SCENARIO_FILE).read_text() == saved
