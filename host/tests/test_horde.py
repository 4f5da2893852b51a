"""Horde files and `critter replay --bank horde.toml`: every validation error, the thesis bank's
demons bit for bit inside a larger horde, the offline return by hand, and predictions that beat
the running-mean baseline on a simulated log."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from critter import horde as hordes
from critter.cli import app
from critter.errors import CritterError
from critter.experiment import firmware_rewards
from critter.horde import (
    BadValueError,
    DuplicateDemonError,
    HordeError,
    HordeFormatError,
    MissingKeyError,
    OutOfRangeError,
    UnknownKeyError,
    UnknownSensorError,
    f32,
    parse_horde,
    read_horde,
)
from critter.horde_replay import (
    TAIL,
    offline_return,
    replay_horde,
    running_mean_baseline,
    score,
    sensor_vector,
)
from critter.replay import replay
from critter_protocol.sensors import SENSOR_NAMES

EXAMPLE = Path(__file__).resolve().parents[1] / "hordes" / "horde.toml"
SCHEMAS = Path(__file__).resolve().parents[1] / "src" / "critter" / "schemas"
THESIS_SENSORS = ("WheelSpeed0", "MagX", "IrDistance0", "IrDistance2", "IrDistance7",
                  "IrDistance9", "IrBeacon0", "Thermal0")  # fmt: skip
HEAD = 'format = "critter-horde"\nversion = 1\n'


# ------------------------------------------------------------------ the file
def test_the_example_horde_is_the_issues_200_demons() -> None:
    h = read_horde(EXAMPLE)
    assert (len(h.control), len(h.prediction)) == (92, 108)
    assert {(d.sensor, d.goal) for d in h.control} == {
        (s, g) for s in range(46) for g in ("maximize", "minimize")
    }
    assert [SENSOR_NAMES[d.sensor] for d in h.control[:8]] == list(THESIS_SENSORS)
    thesis = h.control[0]
    assert (thesis.gamma, thesis.lam, thesis.alpha_theta, thesis.alpha_w) == (
        f32(0.98),
        f32(0.4),
        f32(0.1),
        f32(0.001),
    )
    assert len({d.sensor for d in h.prediction}) == 36
    assert sorted({d.gamma for d in h.prediction}) == [f32(0.8), f32(0.95), f32(0.99)]
    # One step size per time scale, α (1 − γλ) the same for all three to two digits.
    steps = {d.gamma: d.alpha_theta for d in h.prediction}
    assert steps == {f32(0.8): f32(0.1), f32(0.95): f32(0.052), f32(0.99): f32(0.039)}
    effective = [a / (1 - g * 0.9) for g, a in steps.items()]
    assert max(effective) / min(effective) < 1.01
    # Sensor-major, as the firmware's compiled-in horde (critter_app::horde::PREDICTION).
    assert [d.gamma for d in h.prediction[:3]] == [f32(0.8), f32(0.95), f32(0.99)]


def test_a_horde_file_written_back_shows_each_f32_as_its_shortest_decimal(tmp_path) -> None:
    """`bank show --toml` writes what the robot holds, f32 values, as a horde file: each is
    the shortest decimal that reads back as the same f32 (γ = 0.95, where the f64 repr wrote
    0.949999988079071), and the file reads back as the same horde."""
    horde = hordes.read_horde(EXAMPLE)
    text = hordes.horde_toml(horde)
    assert "gamma = 0.95\n" in text and "gamma = 0.99\n" in text, text[:800]
    assert "99999" not in text and "00000" not in text, text[:800]
    back = tmp_path / "back.toml"
    back.write_text(text)
    assert hordes.read_horde(back) == horde
    for x in (0.95, 1.0, 0.0, 1e-5, 0.1 / 457, 0.05 / 6065, 0.3, 2.0**-20):
        v = hordes.f32(x)
        assert hordes.f32(float(hordes.f32_text(v))) == v, x
    assert hordes.f32_text(hordes.f32(0.1 / 457)) == "0.00021881839"


def test_tables_expand_in_order_with_defaults() -> None:
    h = parse_horde(
        {
            "format": "critter-horde",
            "version": 1,
            "control": [{"sensor": 13, "goal": "minimize", "lambda": 0.2}],
            "prediction": [
                {
                    "sensors": ["Light0", "MagX"],
                    "gammas": [0.5, 0.9],
                    "algorithm": "gq",
                    "alpha_w": 0.01,
                }
            ],
        }
    )
    assert h.control[0].name == "minimize MagX" and h.control[0].lam == f32(0.2)
    assert h.control[0].gamma == f32(0.98)
    assert [d.name for d in h.prediction] == [
        "Light0 γ=0.5", "Light0 γ=0.9", "MagX γ=0.5", "MagX γ=0.9",
    ]  # fmt: skip
    assert h.prediction[0].alpha_w == f32(0.01) and h.prediction[0].lam == f32(0.9)
    # A step size per time scale, in the order of gammas, for every sensor of the table.
    h = parse_horde(
        {"format": "critter-horde", "version": 1,
         "prediction": [{"sensors": ["Light0", "MagX"], "gammas": [0.5, 0.9], "algorithm": "gq",
                         "alpha_theta": [0.2, 0.05], "alpha_w": [0.01, 0.002]}]}
    )  # fmt: skip
    assert [(d.gamma, d.alpha_theta, d.alpha_w) for d in h.prediction] == [
        (f32(0.5), f32(0.2), f32(0.01)), (f32(0.9), f32(0.05), f32(0.002)),
    ] * 2  # fmt: skip


@pytest.mark.parametrize(
    ("body", "error", "says"),
    [
        ('format = "critter-bank"\nversion = 1\n', HordeFormatError, 'format = "critter-horde"'),
        ('format = "critter-horde"\nversion = 2\n', HordeFormatError, "version-2 horde file"),
        ('format = "critter-horde"\n', HordeFormatError, "write version = 1"),
        ('format = "critter-horde"\nversion = "1"\n', HordeFormatError,
         "version must be the integer 1 (not '1')"),
        ('format = "critter-horde"\nversion = 1.0\n', HordeFormatError, "integer 1 (not 1.0)"),
        (HEAD + '[[control]]\nsensor = ["MagX"]\ngoal = "maximize"\n', BadValueError,
         "sensor takes one sensor, not the list ['MagX']: write sensors = ['MagX']"),
        (HEAD + "[[control]\n", HordeFormatError, "not valid TOML"),
        (HEAD + "learner = 1\n", UnknownKeyError, "unknown keys ['learner']"),
        (HEAD, MissingKeyError, "has no demons"),
        (HEAD + '[[control]]\nsensor = "MagX"\ngoal = "maximize"\ngamm = 0.9\n',
         UnknownKeyError, "did you mean 'gamma'"),
        (HEAD + '[[control]]\ngoal = "maximize"\n', MissingKeyError, "needs sensor"),
        (HEAD + '[[control]]\nsensor = "Magx"\ngoal = "maximize"\n', UnknownSensorError,
         "did you mean 'MagX'"),
        (HEAD + '[[control]]\nsensor = 46\ngoal = "maximize"\n', UnknownSensorError, "0..45"),
        (HEAD + '[[control]]\nsensor = "MagX"\n', MissingKeyError, "needs goal"),
        (HEAD + '[[control]]\nsensor = "MagX"\ngoal = "max"\n', BadValueError,
         "maximize, minimize"),
        (HEAD + '[[control]]\nsensor = "MagX"\ngoal = "maximize"\ngamma = 1.5\n',
         OutOfRangeError, "gamma = 1.5 is outside [0, 1]"),
        (HEAD + '[[control]]\nsensor = "MagX"\ngoal = "maximize"\nlambda = -0.1\n',
         OutOfRangeError, "lambda = -0.1 is outside"),
        (HEAD + '[[control]]\nsensor = "MagX"\ngoal = "maximize"\nalpha_w = "big"\n',
         BadValueError, "alpha_w must be a number"),
        (HEAD + '[[control]]\nsensor = "MagX"\nsensors = ["MagY"]\ngoal = "maximize"\n',
         BadValueError, "both sensor and sensors"),
        (HEAD + '[[control]]\nsensors = ["MagX", "Light0", "MagX"]\ngoal = "maximize"\n',
         DuplicateDemonError, "table 0's demon 2 (maximize MagX) is the same demon as "
         "[[control]] table 0's demon 0 (maximize MagX)"),
        (HEAD + '[[control]]\nsensors = "all"\ngoal = "minimize"\n'
         '[[control]]\nsensor = "Thermal3"\ngoal = "minimize"\n',
         DuplicateDemonError, "table 1 (minimize Thermal3) is the same demon as"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\n', MissingKeyError, "gammas = [0.8"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\ngamma = 1.0\n', OutOfRangeError,
         "gamma = 1.0 is outside [0, 1)"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\ngammas = [0.8, 0.8]\n', DuplicateDemonError,
         "MagX γ=0.8"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\ngammas = []\n', BadValueError, "a list"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\ngamma = 0.9\nalpha_w = 0.1\n', BadValueError,
         "alpha_w is for algorithm"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\ngamma = 0.9\nalgorithm = "lstd"\n',
         BadValueError, "td, gq"),
        (HEAD + "control = 3\n", BadValueError, "[[control]] tables"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\ngammas = [0.8, 0.99]\nalpha_theta = [0.1]\n',
         BadValueError, "lists 1 values for 2 time scales"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\ngammas = [0.8, 0.99]\n'
         'alpha_theta = [0.1, "x"]\n', BadValueError, "alpha_theta must be a number"),
        (HEAD + '[[prediction]]\nsensor = "MagX"\ngammas = [0.8, 0.99]\n'
         'alpha_theta = [0.1, 11]\n', OutOfRangeError, "alpha_theta = 11 is outside"),
    ],
)  # fmt: skip
def test_every_bad_value_is_a_typed_error_that_names_the_fix(tmp_path, body, error, says):
    path = tmp_path / "horde.toml"
    path.write_text(body)
    with pytest.raises(error, match=None) as caught:
        read_horde(path)
    assert says in str(caught.value) and str(path) in str(caught.value)
    assert isinstance(caught.value, HordeError)


def test_a_missing_file_and_a_bad_horde_on_the_command_line(tmp_path, sim_log) -> None:
    with pytest.raises(HordeError, match="does not exist"):
        read_horde(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text(HEAD + '[[prediction]]\nsensor = "MagX"\ngamma = 2\n')
    result = CliRunner().invoke(app, ["replay", "--bank", str(bad), str(sim_log[0])])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "gamma = 2 is outside [0, 1)" in result.output


# ------------------------------------------------------------------ the replay
@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    """A simulated log of the thesis's 8 learners, with their settings held as f32 (as a robot's
    log holds them), and its records and experiment."""
    from critter import logs
    from critter.studies.logstudy import simulated_log

    path = tmp_path_factory.mktemp("log") / "sim.parquet"
    simulated_log(path, decisions=500, calibration_seconds=0.5, reward_sensors=THESIS_SENSORS)
    records, experiment, epoch = logs.read_records(path)
    as_f32 = tuple(
        dataclasses.replace(s, gamma=f32(s.gamma), lam=f32(s.lam),
                            alpha_theta=f32(s.alpha_theta), alpha_w=f32(s.alpha_w))
        for s in experiment.learners
    )  # fmt: skip
    experiment = dataclasses.replace(experiment, learners=as_f32)
    logs.write(path, records, experiment, epoch=epoch, fmt="parquet")
    return path, records, experiment


@pytest.mark.parametrize("scalar", ["fixed", "f64"])
def test_the_thesis_demons_in_the_horde_learn_the_thesis_banks_weights(sim_log, scalar) -> None:
    _, records, experiment = sim_log
    bank, updates = replay(records, experiment, scalar=scalar)
    run = replay_horde(records, experiment, read_horde(EXAMPLE), scalar=scalar)
    assert run.updates == updates == len(records) - 1
    horde_bank = run.control_bank
    assert horde_bank.n_learners == 92
    for k in range(8):
        if scalar == "fixed":
            np.testing.assert_array_equal(horde_bank.theta_raw(k), bank.theta_raw(k))
            np.testing.assert_array_equal(horde_bank.w_raw(k), bank.w_raw(k))
        else:
            np.testing.assert_array_equal(horde_bank.theta(k), bank.theta(k))
            np.testing.assert_array_equal(horde_bank.w(k), bank.w(k))
        assert horde_bank.learner_digest(k) == bank.learner_digest(k)
    assert np.any(bank.theta_raw(0) != 0) if scalar == "fixed" else np.any(bank.theta(0) != 0)


def test_a_minimizing_demons_reward_is_one_minus_the_reading(sim_log) -> None:
    _, records, experiment = sim_log
    wide = sensor_vector(records, experiment)
    for s in range(46):
        lo, hi = experiment.range_of(s)
        up = firmware_rewards(wide[:, s], lo, hi)
        down = firmware_rewards(wide[:, 46 + s], lo, hi)
        # Each is floored to Q16 (critter.experiment.firmware_rewards), so the two sum to 1
        # less at most two Q16 units.
        assert np.all(np.abs(up + down - 1.0) <= 2 * 2.0**-16), SENSOR_NAMES[s]


def test_the_offline_return_by_hand() -> None:
    c = np.array([9.0, 0.0, 1.0, 0.0, 1.0, 1.0, 9.0, 5.0, 1.0, 1.0])
    # Records 0..5 one segment, 6 not learning (an evaluation), 7..9 another segment.
    learning = np.array([1, 1, 1, 1, 1, 1, 0, 1, 1, 1], bool)
    end = np.array([5, 5, 5, 5, 5, 5, -1, 9, 9, 9])
    g, scored = offline_return(c, 0.5, learning, end)
    # G_5 = 0 (the segment ends), G_4 = c_5 = 1, G_3 = c_4 + G_4/2 = 1.5, G_2 = 0 + 0.75,
    # G_1 = 1 + 0.375, G_0 = 0 + 0.6875; G_9 = 0, G_8 = 1, G_7 = 1 + 0.5.
    want = [0.6875, 1.375, 0.75, 1.5, 1.0, 0.0, np.nan, 1.5, 1.0, 0.0]
    np.testing.assert_array_equal(g, want)
    # 0.5^h ≤ 1% needs h ≥ 7 decisions left in the segment: none here.
    assert not scored.any() and TAIL == 0.01
    g, scored = offline_return(np.ones(12), 0.5, np.ones(12, bool), np.full(12, 11))
    assert scored.tolist() == [True] * 5 + [False] * 7
    np.testing.assert_allclose(g[0], 2 * (1 - 0.5**11))
    # The baseline: the running mean of c over learning records, times 1/(1 − γ).
    base = running_mean_baseline(c, 0.5, learning)
    np.testing.assert_allclose(base[:3], [18.0, 9.0, 20 / 3])
    np.testing.assert_allclose(base[6], base[5])  # an evaluation record adds nothing
    np.testing.assert_allclose(base[7], 2 * (12 + 5) / 7)  # 9+0+1+0+1+1, then 5


def test_predictions_of_a_tile_coded_sensor_beat_the_running_mean(sim_log) -> None:
    _, records, experiment = sim_log
    h = parse_horde(
        {"format": "critter-horde", "version": 1,
         "prediction": [{"sensors": ["IrDistance2", "MagX"], "gammas": [0.8]}]}
    )  # fmt: skip
    for scalar in ("fixed", "f64"):
        res = score(replay_horde(records, experiment, h, scalar=scalar), records, experiment)
        ir = next(p for p in res["prediction"] if p["sensor"] == "IrDistance2")
        # IrDistance2 is an input of the tile coder: its near future is in the features.
        assert ir["scored"] > 200
        assert ir["error_ratio"] < 0.75, (scalar, ir)
        assert ir["rmse"] < ir["constant_rmse"]


def test_replay_horde_on_the_command_line(sim_log, tmp_path) -> None:
    import jsonschema

    path, _, _ = sim_log
    small = tmp_path / "horde.toml"
    small.write_text(
        HEAD + '[[control]]\nsensors = ["MagX", "Light0"]\ngoal = "minimize"\n'
        '[[prediction]]\nsensors = ["IrDistance2", "Light0"]\ngammas = [0.8, 0.95]\n'
    )
    report = tmp_path / "report"
    result = CliRunner().invoke(
        app, ["replay", "--bank", str(small), str(path), "--report", str(report), "--json"],
        env={"CRITTER_RUNS": "off"},
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    rec = json.loads(result.stdout)
    jsonschema.validate(rec, json.loads((SCHEMAS / "replay.json").read_text()))
    assert [c["demon"] for c in rec["control"]] != [] and len(rec["prediction"]) == 4
    progress = [p["progress"] for p in rec["prediction"]]
    assert progress == sorted(progress, reverse=True)
    full = json.loads((report / "results.json").read_text())
    assert len(full["prediction"][0]["curve"]) == len(full["curve_edges"]) - 1
    assert (report / "curves.png").stat().st_size > 0 and (report / "control.png").is_file()
    # Human output: the tables by kind.
    result = CliRunner().invoke(
        app, ["replay", "--bank", str(small), str(path), "--report", str(report)],
        env={"CRITTER_RUNS": "off"},
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "prediction demons, by progress" in result.output
    assert "control demons, by progress" in result.output
    result = CliRunner().invoke(
        app, ["replay", "--bank", str(small), str(path), "--compare", "x.npz"],
        env={"CRITTER_RUNS": "off"},
    )  # fmt: skip
    assert result.exit_code == 2 and "leave them out" in result.output
    # A horde replay writes no weights file, so --out is refused, not ignored; and a bank's
    # replay writes no report.
    weights = tmp_path / "r.npz"
    result = CliRunner().invoke(
        app, ["replay", "--bank", str(small), str(path), "--out", str(weights)],
        env={"CRITTER_RUNS": "off"},
    )  # fmt: skip
    assert result.exit_code == 2 and "--out" in result.output, result.output
    assert not weights.exists()
    result = CliRunner().invoke(
        app, ["replay", str(path), "--report", str(tmp_path / "rep2")],
        env={"CRITTER_RUNS": "off"},
    )  # fmt: skip
    assert result.exit_code == 2 and "leave out --report" in result.output, result.output
    assert not (tmp_path / "rep2").exists()


def test_demons_of_sensors_the_log_lacks_are_skipped_and_named(sim_log) -> None:
    from critter.horde_replay import usable

    _, records, _ = sim_log
    partial = dataclasses.replace(records, logged=[0, 13, 18, 26])
    h, skipped = usable(read_horde(EXAMPLE), partial)
    assert {SENSOR_NAMES[d.sensor] for d in (*h.control, *h.prediction)} == {
        "WheelSpeed0", "MagX", "IrDistance2", "Light0",
    }  # fmt: skip
    assert "maximize Thermal0" in skipped and len(skipped) == 200 - len(h)
    with pytest.raises(CritterError, match="tile coder's inputs"):
        usable(read_horde(EXAMPLE), dataclasses.replace(records, logged=[26]))


def test_horde_module_documents_every_key() -> None:
    for key in hordes.CONTROL_KEYS | hordes.PREDICTION_KEYS:
        assert f"{key} =" in hordes.__doc__, key


def test_the_td_fixed_point_is_lstd_lambda_on_the_logs_transitions(sim_log) -> None:
    """`td_fixed_points` against an independent implementation, critter.studies.lspi.lstdq
    (lagged sums instead of a running trace) with one action block and ρ = 1; and, with
    replacing traces, against the equation itself, the trace built here step by step."""
    from critter.horde_replay import (
        FIXED_POINT_RIDGE,
        cumulant,
        prediction_transitions,
        td_fixed_points,
    )
    from critter.studies.lspi import Transitions, lstdq

    _, records, experiment = sim_log
    tr = prediction_transitions(records, experiment)
    n = len(tr.x)
    assert n > 400 and not tr.follows[0] and tr.follows[1:].mean() > 0.9
    c = np.stack(
        [cumulant(records, experiment, SENSOR_NAMES.index(s))[tr.record_next]
         for s in ("IrDistance2", "MagX")], axis=1,
    )  # fmt: skip
    zero = np.zeros(n, np.int64)
    one_block = Transitions(x=tr.x, a=zero, x_next=tr.x_next, sensors_next=None,
                            n_state=tr.n_features, n_actions=1, follows=tr.follows)  # fmt: skip
    for gamma, lam in ((0.8, 0.9), (0.95, 0.0), (0.99, 0.5)):
        theta = td_fixed_points(tr, c, gamma, lam, replacing=False)
        for s in range(2):
            ref = lstdq(one_block, c[:, s], gamma, zero, lam=lam, policy_now=zero)
            np.testing.assert_allclose(theta[:, s], ref, atol=1e-6 * np.abs(ref).max())
    gamma, lam = 0.95, 0.7
    theta = td_fixed_points(tr, c, gamma, lam, replacing=True)
    e = np.zeros(tr.n_features)
    residual = np.zeros((tr.n_features, 2))
    for t in range(n):
        e = e * gamma * lam if tr.follows[t] else np.zeros(tr.n_features)
        e[tr.x[t]] = 1.0
        delta = c[t] + gamma * theta[tr.x_next[t]].sum(axis=0) - theta[tr.x[t]].sum(axis=0)
        residual += np.outer(e, delta)
    np.testing.assert_allclose(residual, FIXED_POINT_RIDGE * theta, atol=1e-6)
    assert np.abs(theta).max() > 1.0  # not the trivial solution


def test_a_singular_fixed_point_system_takes_least_squares(monkeypatch) -> None:
    # One feature, one transition into itself at γ = 1: A = 1 − γ = 0, and without the ridge the
    # system is singular.
    from critter import horde_replay
    from critter.horde_replay import PredictionTransitions, td_fixed_points

    monkeypatch.setattr(horde_replay, "FIXED_POINT_RIDGE", 0.0)
    x = np.array([[0]])
    tr = PredictionTransitions(x=x, x_next=x, record_next=np.array([0]),
                               follows=np.array([False]), features=x, n_features=2)  # fmt: skip
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(np.zeros((1, 1)), np.ones((1, 1)))
    theta = td_fixed_points(tr, np.ones((1, 1)), 1.0, 0.0, replacing=False)
    assert np.isfinite(theta).all() and (theta == 0.0).all()


def test_the_hosts_trace_check_is_the_firmwares() -> None:
    """The bounds of firmware/app/src/horde_bank.rs's a_prediction_trace_bound_matches_the_slot:
    γ = 0.99, λ = 0.9 (as f32) keep an entry 117 steps, 6 features each: the 702 entries of a
    prediction slot exactly; λ = 0.91 does not fit accumulating (130 steps), does replacing
    (108)."""
    from critter.horde import f32, prediction_trace_steps

    assert prediction_trace_steps(f32(0.99), f32(0.9), "accumulating") == 117
    assert prediction_trace_steps(f32(0.99), f32(0.91), "accumulating") is None
    assert prediction_trace_steps(f32(0.99), f32(0.91), "replacing") == 108
    assert prediction_trace_steps(1.0, 1.0, "replacing") is None
    assert prediction_trace_steps(0.8, 0.0, "accumulating") == 2


def test_demons_read_while_learning_are_ordered_by_delta_not_by_read_order() -> None:
    """Every demon updates on every decision, so while the robot learns their step counts
    differ only by when each row was read: sorting by steps listed the demons in reverse read
    order. Counts within the read's skew tie, and the smallest recent |δ| leads."""
    from critter.bank_cli import group_demons, read_skew

    deltas = [0.5, 0.1, 0.3, 0.2, 0.4]
    rows = [
        {"learner": k, "group": "g", "steps": 32_000 + 40 * k, "recent_abs_delta": d}
        for k, d in enumerate(deltas)
    ]
    skew = read_skew(1_000, 1_000 + 10 * 160)
    assert skew == 161
    order = [m["learner"] for m in group_demons(rows, skew)[0]["members"]]
    assert order == [1, 3, 2, 4, 0]
    # Without the skew (the robot Idle, counts exact) most updates lead, as before.
    assert [m["learner"] for m in group_demons(rows)[0]["members"]] == [4, 3, 2, 1, 0]
    # A demon behind by more than the skew stays behind.
    rows[1]["steps"] = 31_000
    order = [m["learner"] for m in group_demons(rows, skew)[0]["members"]]
    assert order[-1] == 1 and order[:4] == [3, 2, 4, 0]


class HordeRobot:
    """The calls `set_robot_horde` makes of a horde firmware, with a Ctrl-C arriving as the
    `interrupt_at`-th demon is sent."""

    def __init__(self, horde, interrupt_at: int | None = None):
        self.shape = (len(horde.control), len(horde.prediction))
        self.demons = list(hordes.to_wire(horde))
        self.interrupt_at, self.sent = interrupt_at, 0

    def optional_parameter(self, pid):
        from types import SimpleNamespace

        if type(pid).__name__ == "HordeCapacity":
            return SimpleNamespace(control=92, prediction=108)
        return SimpleNamespace(control=self.shape[0], prediction=self.shape[1])

    def get_parameter(self, pid):
        from types import SimpleNamespace

        return SimpleNamespace(config=self.demons[pid.demon])

    def set_parameter(self, p):
        if type(p).__name__ == "HordeShape":
            # a new shape: the firmware's slots hold what they held (or nothing yet)
            n = p.control + p.prediction
            self.shape = (p.control, p.prediction)
            self.demons = (self.demons + [self.demons[0]] * n)[:n]
            return
        self.sent += 1
        if self.sent == self.interrupt_at:
            raise KeyboardInterrupt
        self.demons[p.demon] = p.config

    def keepalive(self):
        pass


def test_ctrl_c_while_a_horde_is_sent_puts_the_previous_one_back() -> None:
    """Ctrl-C in the middle of `bank set` left the robot a horde of new and old demons that
    no file describes (and duplicates a file would refuse). The previous horde goes back, and
    the interruption says so."""
    before = hordes.read_horde(EXAMPLE)
    small = hordes.parse_horde(
        {"format": hordes.HORDE_FORMAT, "version": hordes.HORDE_VERSION,
         "prediction": [{"sensors": ["MagX", "IrDistance2"], "gamma": 0.5}]}
    )  # fmt: skip
    robot = HordeRobot(small, interrupt_at=40)
    with pytest.raises(hordes.HordeInterrupted, match="previous horde is back"):
        hordes.set_robot_horde(robot, before)
    assert hordes.read_robot_horde(robot) == small
    # Uninterrupted, the new horde is what the robot holds.
    assert hordes.set_robot_horde(HordeRobot(small), before) == before
    # A second Ctrl-C while the previous horde goes back (to this process, as a terminal sends
    # it) waits until it is back: the restore is not cut in its turn.
    import os
    import signal

    class Impatient(HordeRobot):
        def set_parameter(self, p):
            super().set_parameter(p)
            if self.sent == 45:
                os.kill(os.getpid(), signal.SIGINT)

    robot = Impatient(small, interrupt_at=40)
    handler = signal.getsignal(signal.SIGINT)
    with pytest.raises(hordes.HordeInterrupted, match="previous horde is back"):
        hordes.set_robot_horde(robot, before)
    assert hordes.read_robot_horde(robot) == small
    assert signal.getsignal(signal.SIGINT) is handler  # put back


def test_the_trace_refusal_offers_the_replacing_trace_only_to_an_accumulating_one() -> None:
    """A replacing-trace prediction that outgrows its slot was told to use a replacing trace,
    which it had: only a lower γ or λ helps it."""
    robot_horde = hordes.read_horde(EXAMPLE)
    for trace, offered in (("replacing", False), ("accumulating", True)):
        big = hordes.parse_horde(
            {"format": hordes.HORDE_FORMAT, "version": hordes.HORDE_VERSION,
             "prediction": [{"sensor": "MagX", "gamma": 0.99, "lambda": 1.0, "trace": trace}]}
        )  # fmt: skip
        with pytest.raises(CritterError, match="lower its γ or λ") as e:
            hordes.set_robot_horde(HordeRobot(robot_horde), big)
        assert ('give it trace = "replacing"' in str(e.value)) is offered, e.value
