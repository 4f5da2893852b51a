"""The least-squares reference (critter.studies.lspi) against exact answers.

With one-hot (tabular) features, LSTD-Q on sampled transitions is the policy evaluation of the
empirical MDP (the counts' transition model and mean rewards), and LSPI is policy iteration on
it, so it must end at the empirical MDP's optimal action values, which value iteration gives
independently."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from critter.cli import app
from critter.studies import lspi


def tabular_transitions(n_states: int, n_actions: int, steps: int, seed: int):
    """A random MDP's trajectory under the uniform behaviour, as one-hot transitions, with a
    reward that depends on the next state."""
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.full(n_states, 0.3), size=(n_states, n_actions))
    reward_of_state = rng.uniform(0, 1, n_states)
    s = np.zeros(steps + 1, dtype=np.int64)
    a = rng.integers(0, n_actions, steps)
    for t in range(steps):
        s[t + 1] = rng.choice(n_states, p=p[s[t], a[t]])
    tr = lspi.Transitions(
        x=s[:-1, None],
        a=a,
        x_next=s[1:, None],
        sensors_next=np.zeros((steps, 1), np.int16),
        n_state=n_states,
        n_actions=n_actions,
    )
    return tr, reward_of_state[s[1:]]


def empirical_q_star(tr, reward, gamma, sweeps=5000):
    """Value iteration on the counts' model."""
    n_s, n_a = tr.n_state, tr.n_actions
    counts = np.zeros((n_s, n_a, n_s))
    r_sum = np.zeros((n_s, n_a))
    np.add.at(counts, (tr.x[:, 0], tr.a, tr.x_next[:, 0]), 1.0)
    np.add.at(r_sum, (tr.x[:, 0], tr.a), reward)
    n = counts.sum(axis=2)
    assert (n > 0).all(), "every pair must be visited for the comparison"
    p_hat = counts / n[:, :, None]
    r_hat = r_sum / n
    q = np.zeros((n_s, n_a))
    for _ in range(sweeps):
        q = r_hat + gamma * p_hat @ q.max(axis=1)
    return q


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_lspi_on_tabular_features_is_the_empirical_mdps_optimum(seed):
    tr, reward = tabular_transitions(n_states=12, n_actions=3, steps=20_000, seed=seed)
    gamma = 0.9
    res = lspi.lspi(tr, reward, gamma)
    assert res.converged and res.changed[-1] == 0
    q_star = empirical_q_star(tr, reward, gamma)
    q = res.theta.reshape(tr.n_actions, tr.n_state).T  # block a holds action a's features
    # The ridge (1e-3 against about 550 visits a pair) moves values by about 1e-5.
    np.testing.assert_allclose(q, q_star, atol=2e-3)
    gap = np.sort(q_star, axis=1)
    clear = gap[:, -1] - gap[:, -2] > 1e-2
    assert clear.sum() >= 6
    np.testing.assert_array_equal(q.argmax(axis=1)[clear], q_star.argmax(axis=1)[clear])


def test_lstdq_evaluates_a_fixed_policy_exactly():
    """LSTD-Q of one fixed policy = (I − γ P̂_π)⁻¹ R̂ on the empirical model."""
    tr, reward = tabular_transitions(n_states=8, n_actions=2, steps=10_000, seed=7)
    gamma = 0.8
    pi = np.arange(tr.n_state) % 2  # action of each state
    theta = lspi.lstdq(tr, reward, gamma, pi[tr.x_next[:, 0]])
    n_s, n_a = tr.n_state, tr.n_actions
    counts = np.zeros((n_s, n_a, n_s))
    np.add.at(counts, (tr.x[:, 0], tr.a, tr.x_next[:, 0]), 1.0)
    r_sum = np.zeros((n_s, n_a))
    np.add.at(r_sum, (tr.x[:, 0], tr.a), reward)
    p_hat = counts / counts.sum(axis=2, keepdims=True)
    r_hat = r_sum / counts.sum(axis=2)
    # Q(s,a) = R̂(s,a) + γ Σ P̂(s'|s,a) Q(s', π(s')), one linear system over the pairs.
    m = n_s * n_a
    a_mat = np.eye(m)
    for s in range(n_s):
        for a in range(n_a):
            for s2 in range(n_s):
                a_mat[s * n_a + a, s2 * n_a + pi[s2]] -= gamma * p_hat[s, a, s2]
    q = np.linalg.solve(a_mat, r_hat.reshape(-1)).reshape(n_s, n_a)
    np.testing.assert_allclose(theta.reshape(n_a, n_s).T, q, atol=1e-3)


def test_unvisited_features_keep_zero_weights():
    tr, reward = tabular_transitions(n_states=6, n_actions=3, steps=3000, seed=4)
    keep = tr.a != 2  # action 2 never taken: its block is never a sample's row
    tr2 = lspi.Transitions(
        tr.x[keep], tr.a[keep], tr.x_next[keep], tr.sensors_next[keep], tr.n_state, 3
    )
    res = lspi.lspi(tr2, reward[keep], 0.9)
    assert np.all(res.theta[2 * tr.n_state :] == 0.0)
    assert np.all(np.isfinite(res.theta))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A short simulated learning run's log and its replayed weights."""
    from critter.logs import read_records
    from critter.replay import replay, weights_of
    from critter.studies.logstudy import simulated_log

    d = tmp_path_factory.mktemp("lspi")
    log = simulated_log(d / "log.parquet", decisions=1500, calibration_seconds=0.5)
    records, experiment, _ = read_records(log)
    bank, _ = replay(records, experiment, scalar="f64")
    robot = d / "robot.npz"
    weights_of(bank, experiment, "f64", 1500).save(robot)
    return log, robot, bank, experiment, records


def test_linear_policies_act_as_the_replay_bank(short_run):
    """The reference's greedy rule on a bank's own weights picks the bank's greedy actions."""
    _, robot, bank, experiment, records = short_run
    from critter.weights import Weights

    theta = Weights.load(robot).theta_f64()
    pol = lspi.LinearPolicies(experiment, {k: theta[k] for k in range(len(experiment.learners))})
    checked = 0
    for i in range(0, len(records), 37):
        reading = records.sensors[i].astype(np.int64)
        last = int(records.last_action[i])
        for k in range(len(experiment.learners)):
            q = lspi.action_values(
                theta[k],
                np.asarray(pol.coder.encode(reading, last))[None, :],
                pol.n_state,
                pol.n_actions,
            )[0]
            if np.sort(q)[-1] - np.sort(q)[-2] < 1e-6:
                continue  # a tie: the bank splits it by its tie bits
            assert pol.greedy_action_at(k, reading, last) == bank.greedy_action_at(k, reading, last)
            checked += 1
    assert checked > 50


def test_reference_command_end_to_end(short_run, tmp_path):
    log, robot, _, _, _ = short_run
    out = tmp_path / "ref.json"
    png = tmp_path / "ref.png"
    result = CliRunner().invoke(
        app,
        [
            "reference",
            str(log),
            "--robot",
            str(robot),
            "--steps",
            "20",
            "--orientations",
            "1",
            "--seeds",
            "1",
            "--out",
            str(out),
            "--plot",
            str(png),
        ],
    )
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    import jsonschema

    schema = Path(lspi.__file__).parents[1] / "schemas" / "reference.json"
    jsonschema.validate(data, json.loads(schema.read_text()))
    assert data["transitions"] == 1499
    assert [r["reward_sensor"] for r in data["rows"]] == ["MagX", "IrDistance2"]
    for r in data["rows"]:
        assert 0.0 <= r["lspi"]["avg_reward"] <= 1.0 and len(r["lspi"]["evaluations"]) == 1
        assert 0.0 <= r["robot"]["avg_reward"] <= 1.0
        assert r["iterations"] >= 1
    assert png.stat().st_size > 1000


def test_reference_refuses_bad_input(short_run, tmp_path):
    log, _, _, _, _ = short_run
    runner = CliRunner()
    missing = runner.invoke(app, ["reference", str(tmp_path / "none.parquet")])
    assert missing.exit_code == 2 and "not a file" in missing.output
    bad = tmp_path / "results.json"
    bad.write_text("{}")
    wrong = runner.invoke(app, ["reference", str(log), "--levels", str(bad), "--seeds", "1"])
    assert wrong.exit_code == 2 and "not a demo results.json" in wrong.output
    zero = runner.invoke(app, ["reference", str(log), "--steps", "0"])
    assert zero.exit_code == 2 and "at least 1" in zero.output
    scen = runner.invoke(app, ["reference", str(log), "--scenario", "no-such-place"])
    assert scen.exit_code == 2 and "does not load" in scen.output
    lam = runner.invoke(app, ["reference", str(log), "--lambda", "1.5"])
    assert lam.exit_code == 2 and "outside [0, 1]" in lam.output
    empty = tmp_path / "not-a-demo"
    empty.mkdir()
    nodemo = runner.invoke(app, ["reference", str(empty)])
    assert nodemo.exit_code == 2 and "not a `make demo` OUT" in nodemo.output


def test_lstdq_lambda_solves_the_sampled_gq_equation():
    """θ of lstdq(λ) satisfies Σ_t e_t δ_t(θ) = ridge·θ, with e_t and δ_t built step by step
    as GQ(λ) builds them (e_t = φ_t + γλρ_t e_{t−1}, reset where a run of transitions breaks),
    on features that overlap (two active per state) so that traces mix."""
    rng = np.random.default_rng(11)
    n_s, n_a, steps, gamma, lam = 10, 3, 4000, 0.9, 0.7
    s = rng.integers(0, n_s, steps + 1)
    x_all = np.stack([s, (s + 3) % n_s], axis=1)
    x_all.sort(axis=1)
    a = rng.integers(0, n_a, steps)
    follows = np.ones(steps, bool)
    follows[0] = False
    follows[rng.choice(steps, 40, replace=False)] = False
    tr = lspi.Transitions(
        x=x_all[:-1],
        a=a,
        x_next=x_all[1:],
        sensors_next=np.zeros((steps, 1), np.int16),
        n_state=n_s,
        n_actions=n_a,
        follows=follows,
    )
    reward = rng.uniform(0, 1, steps)
    pi_next = rng.integers(0, n_a, steps)
    pi_now = np.where(rng.uniform(size=steps) < 0.5, a, rng.integers(0, n_a, steps))
    theta = lspi.lstdq(tr, reward, gamma, pi_next, lam, pi_now)

    def phi(xs, act):
        v = np.zeros(n_s * n_a)
        v[xs + act * n_s] = 1.0
        return v

    e = np.zeros(n_s * n_a)
    total = np.zeros(n_s * n_a)
    for t in range(steps):
        rho = 1.0 if a[t] == pi_now[t] else 0.0
        e = phi(tr.x[t], a[t]) + (gamma * lam * rho * e if follows[t] else 0.0)
        delta = (
            reward[t] + gamma * theta @ phi(tr.x_next[t], pi_next[t]) - theta @ phi(tr.x[t], a[t])
        )
        total += e * delta
    np.testing.assert_allclose(total, lspi.RIDGE * theta, atol=1e-7)
    assert np.abs(theta).max() > 1.0  # a real solution, not the zero vector


def test_reference_trials_start_from_the_demos_headings_when_scored_by_its_levels():
    """`critter reference OUT` scored its trials against the demo's random and oracle levels,
    measured from the demo's seeded start headings, but ran them from the scenario's start
    heading: on a start far from it the scores came out at −84. The trials take the demo's
    headings now."""
    from types import SimpleNamespace

    from critter.studies.logstudy import evaluate_bank
    from critter_protocol.sensors import SENSOR_NAMES
    from critter_sim.scenario import load_scenario

    magx = SENSOR_NAMES.index("MagX")
    experiment = SimpleNamespace(
        learners=[SimpleNamespace(reward_sensor=magx)], range_of=lambda s: (-400, 400)
    )
    resting = SimpleNamespace(greedy_action_at=lambda k, reading, last: 0)  # STOP
    start = load_scenario("lab").start.heading_deg
    default = evaluate_bank(resting, experiment, [0], "lab", 5, 1, 0)
    same = evaluate_bank(resting, experiment, [0], "lab", 5, 1, 0, [start])
    assert same[0, 0] == default[0, 0]
    north, south = evaluate_bank(resting, experiment, [0], "lab", 5, 2, 0, [90.0, 270.0])[0]
    assert north > 0.9 and south < 0.1, (north, south)


def test_reference_scored_by_given_levels_starts_from_their_runs_headings(short_run, monkeypatch):
    """`--levels OUT/results.json` on a log path scored against that run's levels but
    trialled from the scenario's heading; the run's start headings come with its levels."""
    from critter.studies import logstudy

    log, _, _, experiment, _ = short_run
    seen = []

    def evaluate(bank, exp, ks, scenario, steps, orientations, seed, headings_deg=None):
        seen.append(headings_deg)
        return np.full((len(ks), orientations), 0.5)

    monkeypatch.setattr(logstudy, "evaluate_bank", evaluate)
    levels = {
        "learners": [
            {"learner": k, "random": {"avg_reward": {"mean": 0.1}},
             "oracle": {"avg_reward": {"mean": 0.9}}}
            for k in range(len(experiment.learners))
        ],
        "headings_deg": [10.0, 130.0, 250.0],
    }  # fmt: skip
    out = lspi.reference(str(log), "lab", levels=levels, steps=5, orientations=3, seeds=(0,))
    assert seen == [[10.0, 130.0, 250.0]]
    assert out["protocol"]["headings_deg"] == [10.0, 130.0, 250.0]
    seen.clear()
    lspi.reference(str(log), "lab", steps=5, orientations=3, seeds=(0,))
    assert seen == [None]
