"""The Python bindings run the firmware's learner code: bit-identical weights, typed errors.

"Same as firmware" is checked against `critter_learn.thesis_bank_digest`, which runs the
firmware's own `ThesisBank` type (fixed point, const-generic static arrays, configured in place)
natively; the bindings' `Bank` and `Learner` use heap storage around the same update code.
"""

import numpy as np
import pytest

import critter_learn as cl

THESIS_STEPS = 114_000


def thesis_bank(config: dict, scalar: str = "fixed") -> cl.Bank:
    coder = cl.TileCoder(
        config["tile_inputs"],
        bins=config["bins"],
        tilings=config["tilings"],
        n_actions=config["n_actions"],
    )
    return cl.Bank(coder, config["learners"], scalar=scalar)


def test_batch_replay_of_thesis_stream_is_bit_identical_to_the_firmware_bank():
    stream = cl.synthetic_thesis_stream(THESIS_STEPS, seed=1)
    bank = thesis_bank(cl.synthetic_thesis_config(seed=2026))
    bank.run(stream["sensors"], stream["actions"], stream["behaviour"])

    digest, learner_digests, saturations = cl.thesis_bank_digest(
        THESIS_STEPS, stream_seed=1, bank_seed=2026
    )
    assert [bank.learner_digest(k) for k in range(8)] == learner_digests
    assert bank.digest() == digest
    assert bank.saturations == saturations
    # The weights moved: a digest of untouched weights would also agree.
    untouched = thesis_bank(cl.synthetic_thesis_config(seed=2026))
    assert untouched.digest() != digest
    assert np.abs(bank.theta(0)).max() > 1.0


def test_step_api_equals_batch_api_and_the_firmware_bank():
    steps = 5_000
    stream = cl.synthetic_thesis_stream(steps, seed=3)
    config = cl.synthetic_thesis_config(seed=7)
    batch = thesis_bank(config)
    batch.run(stream["sensors"], stream["actions"], stream["behaviour"])
    stepped = thesis_bank(config)
    stepped.start(stream["sensors"][0], 0)
    for t in range(steps):
        stepped.step(stream["sensors"][t + 1], int(stream["actions"][t]), stream["behaviour"][t])
    assert stepped.digest() == batch.digest()
    assert batch.digest() == cl.thesis_bank_digest(steps, stream_seed=3, bank_seed=7)[0]
    for k in range(8):
        assert np.array_equal(stepped.theta_raw(k), batch.theta_raw(k))
    assert stepped.greedy_action(0) == batch.greedy_action(0)
    assert np.array_equal(stepped.q(0), batch.q(0))


def test_rounding_seed_changes_fixed_weights_but_not_f64():
    steps = 3_000
    stream = cl.synthetic_thesis_stream(steps, seed=1)

    def run(seed: int, scalar: str) -> cl.Bank:
        bank = thesis_bank(cl.synthetic_thesis_config(seed=seed), scalar=scalar)
        bank.run(stream["sensors"], stream["actions"], stream["behaviour"])
        return bank

    assert run(1, "fixed").digest() != run(2, "fixed").digest()
    assert run(1, "f64").digest() == run(2, "f64").digest()
    fixed, reference = run(1, "fixed"), run(1, "f64")
    assert np.abs(fixed.theta(0) - reference.theta(0)).max() < 1e-3


def random_walk_batch(steps: int, seed: int):
    """Transitions of the 5-state random walk (thesis §4.2) under B50, tabular features."""
    rng = np.random.default_rng(seed)
    x_t, a_t, r, x_tp1, terminal = [], [], [], [], []
    s = 2
    for _ in range(steps):
        a = int(rng.integers(2))
        s2 = s + (1 if a == 1 else -1)
        done = s2 < 0 or s2 > 4
        x_t.append([s])
        a_t.append(a)
        r.append(1.0 if s2 > 4 else 0.0)
        x_tp1.append([min(max(s2, 0), 4)])
        terminal.append(done)
        s = 2 if done else s2
    return (
        np.array(x_t),
        np.array(a_t),
        np.array(r),
        np.array(x_tp1),
        np.array(terminal),
        np.full(steps, 0.5),
    )


@pytest.mark.parametrize("scalar", ["f64", "fixed"])
def test_learner_batch_equals_step_at_a_time(scalar):
    x_t, a_t, r, x_tp1, terminal, b = random_walk_batch(2_000, seed=4)

    def make() -> cl.Learner:
        learner = cl.Learner(
            5, 2, "gq", gamma=1.0, lam=0.5, alpha_theta=0.1, alpha_w=0.01,
            target=[0.5, 0.5], scalar=scalar,
        )  # fmt: skip
        learner.set_theta(np.full(10, 0.5))
        return learner

    batch = make()
    deltas, thetas = batch.run(x_t, a_t, r, x_tp1, terminal, b, record_every=1)
    stepped = make()
    stepped_deltas = [
        stepped.step(x_t[t], int(a_t[t]), r[t], x_tp1[t], bool(terminal[t]), b[t])
        for t in range(len(a_t))
    ]
    assert np.array_equal(deltas, stepped_deltas)
    assert stepped.digest() == batch.digest()
    assert thetas.shape == (2_000, 10)
    assert np.array_equal(thetas[-1], batch.theta)
    again = make()
    _, picked = again.run(x_t, a_t, r, x_tp1, terminal, b, record_at=[9, 999, 1999])
    assert np.array_equal(picked, thetas[[9, 999, 1999]])
    # B50-T50 values are the right-exit probabilities 1/6 .. 5/6 for both actions' blocks.
    exact = np.array([0, 1, 2, 3, 4, 2, 3, 4, 5, 6]) / 6.0
    assert np.abs(batch.theta - exact).max() < 0.15


def test_valued_features_and_record_every():
    # Baird-like valued features: the values reach the learner.
    x = np.array([[0, 6]] * 4)
    values = np.array([[2.0, 1.0]] * 4)
    learner = cl.Learner(7, 1, "off_policy_td", gamma=0.0, lam=0.0, alpha_theta=0.1,
                         target=[1.0])  # fmt: skip
    deltas, thetas = learner.run(
        x, np.zeros(4, int), np.ones(4), x, x_t_values=values, x_tp1_values=values,
        record_every=2,
    )  # fmt: skip
    assert thetas.shape == (2, 7)
    # First step: δ = 1, θ += 0.1·δ·φ → θ0 = 0.2, θ6 = 0.1.
    assert deltas[0] == 1.0
    assert learner.q([0, 6], values=[2.0, 1.0])[0] == pytest.approx(
        2 * learner.theta[0] + learner.theta[6]
    )


def test_bad_inputs_are_value_errors_that_name_the_fix():
    learner = cl.Learner(4, 2, "greedy_gq", gamma=0.9, lam=0.5, alpha_theta=0.1, scalar="fixed")
    with pytest.raises(ValueError, match="not below the 4 state features"):
        learner.step([0, 9], 0, 0.0, [1])
    with pytest.raises(ValueError, match=r"actions are 0\.\.2"):
        learner.step([0], 5, 0.0, [1])
    with pytest.raises(ValueError, match=r"not in \(0, 1\]"):
        learner.step([0], 0, 0.0, [1], b_t=0.0)
    with pytest.raises(ValueError, match="one per transition"):
        learner.run(np.zeros((3, 1), int), np.zeros(2, int), np.zeros(3), np.zeros((3, 1), int))
    with pytest.raises(ValueError, match="scalar"):
        cl.Learner(4, 2, gamma=0.9, lam=0.5, alpha_theta=0.1, scalar="float")
    with pytest.raises(ValueError, match="gamma"):
        cl.Learner(4, 2, gamma=1.5, lam=0.5, alpha_theta=0.1)
    with pytest.raises(ValueError, match="sum to 1"):
        cl.Learner(4, 2, gamma=0.9, lam=0.5, alpha_theta=0.1, target=[0.3, 0.3])
    with pytest.raises(ValueError, match="theta has 3 entries; the learner has 8"):
        learner.set_theta(np.zeros(3))
    with pytest.raises(ValueError, match=r"theta values exceed the fixed-point range \(±128\)"):
        learner.set_theta(np.full(8, 500.0))
    with pytest.raises(ValueError, match=r"w values exceed the fixed-point range \(±8\)"):
        learner.set_w(np.full(8, 50.0))
    with pytest.raises(ValueError, match="max <= min"):
        cl.TileCoder([(0, 5, 5)])
    bank = thesis_bank(cl.synthetic_thesis_config())
    with pytest.raises(ValueError, match="start"):
        bank.step(np.zeros(11, int), 0)
    with pytest.raises(ValueError, match="full raw sensor vector"):
        bank.start(np.zeros(2, int))
    assert learner.saturations == {"theta": 0, "w": 0, "trace": 0, "wide": 0}


def test_sizes_and_values_from_python_are_checked_before_use():
    # A bad parameter is named before any storage is taken, however large the storage asked.
    with pytest.raises(ValueError, match="gamma"):
        cl.Learner(10, 3, gamma=2.0, lam=0.5, alpha_theta=0.1, trace_capacity=2**40)
    # A storage that cannot be allocated is a MemoryError, the interpreter still running.
    for capacity in (2**40, 2**62):
        with pytest.raises(MemoryError, match="trace_capacity"):
            cl.Learner(10, 3, gamma=0.9, lam=0.5, alpha_theta=0.1, trace_capacity=capacity)
    with pytest.raises(ValueError, match="more than 2³² − 1"):
        cl.Learner(2**32, 2, gamma=0.9, lam=0.5, alpha_theta=0.1)
    with pytest.raises(ValueError, match="at least one state feature"):
        cl.Learner(0, 2, gamma=0.9, lam=0.5, alpha_theta=0.1)
    coder = cl.TileCoder([(0, 0, 100)], bins=4, tilings=2, n_actions=3)
    with pytest.raises(ValueError, match="gamma"):
        cl.Bank(
            coder,
            [{"reward": (0, 0, 100), "gamma": 3.0, "lam": 0.4, "alpha_theta": 0.1}],
            trace_capacity=2**40,
        )
    with pytest.raises(ValueError, match='unknown key "trace_treshold"'):
        cl.Bank(
            coder,
            [
                {
                    "reward": (0, 0, 100),
                    "gamma": 0.9,
                    "lam": 0.4,
                    "alpha_theta": 0.1,
                    "trace_treshold": 0.01,
                }
            ],
        )

    learner = cl.Learner(10, 1, gamma=0.9, lam=0.5, alpha_theta=0.1)
    before = learner.theta.copy()
    for kwargs, fragment in [
        ({"x_t_values": [1.0]}, "x_t_values has 1 entries for 3 feature indices"),
        ({"x_t_values": [1.0, 1.0, 1.0, 1.0]}, "x_t_values has 4 entries"),
        ({"x_tp1_values": [1.0, float("inf")]}, "x_tp1_values holds inf"),
        ({"r_tp1": float("nan")}, r"r_tp1\[0\] = NaN"),
        ({"x_t": [0, 1.7, 2]}, "not a whole number"),
    ]:
        args = {"x_t": [0, 1, 2], "a_t": 0, "r_tp1": 0.5, "x_tp1": [3, 4]} | kwargs
        with pytest.raises(ValueError, match=fragment):
            learner.step(**args)
    np.testing.assert_array_equal(learner.theta, before)
    learner.step([0, 1.0, 2], 0, 0.5, [3, 4])  # a float that is a whole number is an index

    x = np.array([[0, 1], [1, 2], [2, 3]])
    with pytest.raises(ValueError, match="record_at holds step 5, past the batch's 3"):
        learner.run(x, [0, 0, 0], [1.0, 1.0, 1.0], x, record_at=[1, 5])
    # One row of θ per entry of record_at, a repeated step included.
    _, thetas = learner.run(x, [0, 0, 0], [1.0, 1.0, 1.0], x, record_at=[1, 1, 2])
    assert thetas.shape == (3, 10)
    np.testing.assert_array_equal(thetas[0], thetas[1])


def test_module_constants():
    assert cl.SENSOR_COUNT == 46
    assert cl.__version__
    assert cl.FORMATS["theta"] == (7, 24)
    assert cl.THESIS_BANK_BYTES <= 512 * 1024


def chi_square(counts) -> float:
    counts = np.asarray(counts, dtype=float)
    expected = counts.sum() / len(counts)
    return float(((counts - expected) ** 2 / expected).sum())


def test_greedy_ties_split_uniformly_and_reproducibly():
    # At θ = 0 every action ties (thesis §3.2: ties share evenly); 3,000 choices with a fixed
    # seed stay within χ² < 13.82 (the 0.1% quantile, 2 degrees of freedom).
    stream = cl.synthetic_thesis_stream(1, seed=1)
    bank = thesis_bank(cl.synthetic_thesis_config(seed=2026))
    bank.start(stream["sensors"][0], 0)
    choices = [bank.greedy_action(0) for _ in range(3000)]
    counts = np.bincount(choices, minlength=3)
    assert chi_square(counts) < 13.82, counts
    again = thesis_bank(cl.synthetic_thesis_config(seed=2026))
    again.start(stream["sensors"][0], 0)
    assert [again.greedy_action(0) for _ in range(3000)] == choices, "reruns agree"
    # Explicit bits: the firmware's evaluation choice at a tick.
    bits = cl.tie_bits(0x00C0FFEE, 0, 1230)
    assert bank.greedy_action(0, tie_bits=bits) == bank.greedy_action(0, tie_bits=bits)
    assert {bank.greedy_action(0, tie_bits=b) for b in (0, 2**31, 2**32 - 1)} == {0, 1, 2}
    # A single Learner at θ = 0, and an untied choice that no bits change.
    lr = cl.Learner(4, 3, "greedy_gq", gamma=0.9, lam=0.0, alpha_theta=0.1, seed=5, scalar="fixed")
    own_bits = np.bincount([lr.greedy_action([0, 2]) for _ in range(3000)], minlength=3)
    assert chi_square(own_bits) < 13.82, own_bits
    theta = np.zeros(12)
    theta[4 + 2] = 0.5  # action 1, feature 2
    lr.set_theta(theta)
    assert {lr.greedy_action([0, 2], tie_bits=b) for b in (0, 12345, 2**32 - 1)} == {1}
    assert {lr.greedy_action([0, 2]) for _ in range(100)} == {1}


def run_rows(bank: cl.Bank, stream: dict, start: int, stop: int) -> None:
    """Starts an episode at row `start` and learns on rows start+1..stop."""
    bank.start(stream["sensors"][start], int(stream["actions"][start - 1]) if start else 0)
    for t in range(start, stop):
        bank.step(stream["sensors"][t + 1], int(stream["actions"][t]), stream["behaviour"][t])


@pytest.mark.parametrize("scalar", ["fixed", "f64"])
def test_bank_weights_round_trip_and_a_reload_continues_like_never_stopping(scalar):
    stream = cl.synthetic_thesis_stream(3000, seed=4)
    config = cl.synthetic_thesis_config(seed=11)
    # Never stopping: 2,000 steps, an episode start at row 2,000, 1,000 more.
    whole = thesis_bank(config, scalar)
    run_rows(whole, stream, 0, 2000)
    checkpoint = [
        (whole.theta(k), whole.w(k), whole.rounding_state(k)) for k in range(whole.n_learners)
    ]
    run_rows(whole, stream, 2000, 3000)
    # Reloaded: a fresh bank takes the checkpoint at row 2,000 and learns the same 1,000 steps.
    reloaded = thesis_bank(config, scalar)
    for k, (theta, w, state) in enumerate(checkpoint):
        reloaded.set_theta(k, theta)
        reloaded.set_w(k, w)
        reloaded.set_rounding_state(k, state)
        assert np.array_equal(reloaded.theta(k), theta) and np.array_equal(reloaded.w(k), w)
    run_rows(reloaded, stream, 2000, 3000)
    assert reloaded.digest() == whole.digest()
    assert np.abs(whole.w(0)).max() > 0
    if scalar == "fixed":
        for k in range(whole.n_learners):
            assert np.array_equal(reloaded.w_raw(k), whole.w_raw(k))
        # Without the rounding state the weights are the same in distribution, not in bits.
        other = thesis_bank(config, scalar)
        for k, (theta, w, _) in enumerate(checkpoint):
            other.set_theta(k, theta)
            other.set_w(k, w)
        run_rows(other, stream, 2000, 3000)
        assert other.digest() != whole.digest()
        assert np.abs(other.theta(0) - whole.theta(0)).max() < 1e-3


def test_bank_weight_writes_refuse_bad_input_and_change_nothing():
    bank = thesis_bank(cl.synthetic_thesis_config(seed=2026))
    n = cl.THESIS_FEATURES
    before = bank.digest()
    bad = [
        (bank.set_theta, 0, np.zeros(n - 1), "entries"),
        (bank.set_w, 0, np.zeros(n + 1), "entries"),
        (bank.set_theta, 0, np.full(n, np.nan), "finite"),
        (bank.set_w, 0, np.full(n, np.inf), "finite"),
        (bank.set_theta, 0, np.full(n, 200.0), "±128"),
        (bank.set_w, 0, np.full(n, 9.0), "±8"),
        (bank.set_theta, 8, np.zeros(n), "no learner 8"),
    ]
    for setter, k, values, message in bad:
        with pytest.raises(ValueError, match=message):
            setter(k, values)
    with pytest.raises(ValueError, match="rounding_state"):
        bank.set_rounding_state(0, (0, 0, 0, 0))
    assert bank.digest() == before
    with pytest.raises(ValueError, match="only for scalar"):
        thesis_bank(cl.synthetic_thesis_config(seed=2026), "f64").w_raw(0)


def test_evaluation_at_a_state_leaves_the_learning_bank_undisturbed():
    stream = cl.synthetic_thesis_stream(2000, seed=2)
    config = cl.synthetic_thesis_config(seed=3)
    plain = thesis_bank(config)
    plain.run(stream["sensors"], stream["actions"], stream["behaviour"])
    probed = thesis_bank(config)
    probed.start(stream["sensors"][0], 0)
    for t in range(2000):
        probed.step(stream["sensors"][t + 1], int(stream["actions"][t]), stream["behaviour"][t])
        if t % 100 == 50:
            digest = probed.digest()
            s = stream["sensors"][t // 2]
            q = probed.q_at(3, s, last_action=1)
            a = probed.greedy_action_at(3, s, last_action=1)
            assert q[a] == q.max()
            assert probed.digest() == digest
    # Traces were not cut: learning went on exactly as without the evaluations.
    assert probed.digest() == plain.digest()
    assert np.array_equal(probed.q(3), plain.q(3))
    # q_at at the bank's own current state equals q.
    assert np.array_equal(
        probed.q_at(3, stream["sensors"][2000], int(stream["actions"][1999])), probed.q(3)
    )
