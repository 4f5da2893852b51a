"""`critter mdp` through typer's CliRunner: answers, JSON shape and bad input."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from critter.cli import app
from critter.mdp import state_action_distribution, td_fixed_point
from critter.mdp.domains import gridworld

runner = CliRunner()


def run_json(*args):
    result = runner.invoke(app, ["mdp", *args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_distribution_of_b80_is_the_thesis_table():
    out = run_json("distribution", "--domain", "randomwalk", "--behaviour", "0.8")
    assert out["states"] == ["A", "B", "C", "D", "E"]
    assert out["behaviour"] == {"LEFT": 0.2, "RIGHT": 0.8}
    assert np.round(out["distribution"]["LEFT"], 4).tolist() == [
        0.0032, 0.0159, 0.0667, 0.0635, 0.0508
    ]  # fmt: skip
    assert np.round(out["distribution"]["RIGHT"], 4).tolist() == [
        0.0127, 0.0635, 0.2667, 0.2540, 0.2032
    ]  # fmt: skip


def test_distribution_accepts_both_probabilities_for_two_actions():
    one = run_json("distribution", "--domain", "randomwalk", "--behaviour", "0.8")
    two = run_json("distribution", "--domain", "randomwalk", "--behaviour", "0.2,0.8")
    assert one["behaviour"] == two["behaviour"]
    for action in ("LEFT", "RIGHT"):
        np.testing.assert_allclose(one["distribution"][action], two["distribution"][action])


def test_fixed_point_gridworld_json_is_per_action_then_per_feature():
    out = run_json(
        "fixed-point", "--domain", "gridworld", "--behaviour", "0.10,0.40,0.25,0.25",
        "--target", "0.40,0.10,0.25,0.25", "--lambda", "0.5",
    )  # fmt: skip
    assert list(out["theta"]) == ["DOWN", "UP", "LEFT", "RIGHT"]
    assert all(len(v) == 13 for v in out["theta"].values())
    mdp = gridworld()
    b, pi = mdp.policy([0.1, 0.4, 0.25, 0.25]), mdp.policy([0.4, 0.1, 0.25, 0.25])
    expected = td_fixed_point(mdp, pi, state_action_distribution(mdp, b), 0.5).theta
    np.testing.assert_allclose(np.concatenate(list(out["theta"].values())), expected)
    assert out["theta"]["DOWN"][12] < 0 < out["theta"]["DOWN"][0]
    assert (out["rank"], out["n_features"], out["unique"]) == (44, 52, False)


def test_fixed_point_under_the_target_distribution_flips_the_sign():
    out = run_json("fixed-point", "--domain", "gridworld", "--distribution", "target")
    assert out["theta"]["DOWN"][12] > 0 > out["theta"]["DOWN"][0]
    assert out["distribution"] == "target"


def test_fixed_point_text_prints_one_line_per_action():
    result = runner.invoke(app, ["mdp", "fixed-point", "--domain", "randomwalk"])
    assert result.exit_code == 0
    lines = result.stdout.splitlines()
    left = next(line for line in lines if line.startswith("LEFT"))
    np.testing.assert_allclose([float(v) for v in left.split()[1:]], np.arange(5) / 6, atol=1e-4)


def test_help_explains_units():
    result = runner.invoke(app, ["mdp", "fixed-point", "--help"])
    assert result.exit_code == 0
    text = " ".join(result.stdout.split())
    assert "reward units" in text
    assert "DOWN,UP,LEFT,RIGHT" in text
    result = runner.invoke(app, ["mdp", "distribution", "--help"])
    assert "fraction of all time steps" in " ".join(result.stdout.split())


@pytest.mark.parametrize(
    ("args", "fix"),
    [
        (["fixed-point", "--behaviour", "0.1,0.4,0.25,0.3"], "sum to 1"),
        (["fixed-point", "--behaviour", "0.5,0.5"], "give 4"),
        (["fixed-point", "--target", "0.4,0.1,x,0.25"], "not a list of numbers"),
        (["fixed-point", "--lambda", "1.5"], "between 0 and 1"),
        (["fixed-point", "--lambda", "-0.1"], "between 0 and 1"),
        (["distribution", "--domain", "randomwalk", "--behaviour", "1.2"], "in [0, 1]"),
        (["fixed-point", "--domain", "randomwalk", "--behaviour", "1.0"], "not unique"),
        # the figures' and the settling study's options, checked before the runs
        (["figure-4-2", "--out", "f.txt"], "ending in .png"),
        (["figure-4-2", "--steps", "5"], "at least 10"),
        (["figure-4-2", "--seed", "-1"], "--seed -1"),
        (["figure-6-3", "--alpha", "-1"], "--alpha -1: give a finite step size"),
        (["figure-6-3", "--eta", "nan"], "--eta nan"),
        (["figure-6-3", "--seed", "-1"], "--seed -1"),
        (["settle-episodes", "--episodes", "500"], "fewer than one --window"),
        (["settle-episodes", "--tolerance", "0"], "--tolerance 0"),
        (["settle-episodes", "--alpha", "inf"], "--alpha inf"),
    ],
)
def test_bad_input_exits_2_with_an_error_naming_the_fix(args, fix):
    result = runner.invoke(app, ["mdp", *args])
    assert result.exit_code == 2
    assert fix in " ".join(result.output.split())
    assert "Traceback" not in result.output
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit)


def test_unknown_domain_lists_the_known_ones():
    result = runner.invoke(app, ["mdp", "distribution", "--domain", "cliff"])
    assert result.exit_code == 2
    out = " ".join(result.output.split())
    assert "'randomwalk'" in out and "'gridworld'" in out and "'baird'" in out


def test_figure_4_2_writes_a_png_and_reports_every_lambda(tmp_path):
    out = tmp_path / "fig42.png"
    report = run_json("figure-4-2", "--runs", "4", "--steps", "400", "--out", str(out))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [row["lambda"] for row in report["curves"]] == [0.0, 0.25, 0.5, 0.75, 0.9]
    assert all(row["thesis_convergence_steps"] for row in report["curves"])
    assert all(row["saturations"] == 0 for row in report["curves"])


def test_figure_6_3_reports_weights_against_both_fixed_points(tmp_path):
    out = tmp_path / "fig63.png"
    report = run_json("figure-6-3", "--episodes", "300", "--scalar", "fixed", "--out", str(out))
    assert out.read_bytes()[:4] == b"\x89PNG"
    left = report["weights"]["leftmost DOWN"]
    assert left["theta_star_behaviour"] == pytest.approx(0.2130, abs=1e-4)
    assert left["theta_star_target"] == pytest.approx(-0.3436, abs=1e-4)
    assert report["steps"] > 300


def test_settle_episodes_measures_gq_against_its_own_fixed_point():
    report = run_json("settle-episodes", "--algorithm", "gq", "--episodes", "1000",
                      "--window", "250", "--tolerance", "0.5")  # fmt: skip
    assert report["fixed_point_distribution"] == "behaviour"
    # With a loose tolerance every window is inside: settled from the start.
    assert all(f["settled_after_episodes"] == 0 for f in report["features"].values())


@pytest.mark.parametrize(
    "args",
    [
        ["figure-4-2", "--runs", "0"],
        ["figure-6-3", "--episodes", "0"],
        ["figure-6-3", "--lambda", "2"],
        ["settle-episodes", "--window", "0"],
    ],
)
def test_experiment_commands_refuse_bad_counts(args):
    result = runner.invoke(app, ["mdp", *args])
    assert result.exit_code == 2
    assert "error:" in result.output and "Traceback" not in result.output
