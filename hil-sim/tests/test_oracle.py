"""Calibration (§5.2.8) and the oracle policies that learned policies are measured against."""

import math

import pytest

from critter_protocol.sensors import sensor_index
from critter_sim.oracle import (
    SPIN_LEFT,
    SPIN_RIGHT,
    STOP,
    THESIS_REWARD_SENSORS,
    OraclePolicy,
    calibrate,
    normalized,
    oracle_evaluation,
    wheel_commands,
)
from critter_sim.simulator import Simulator


def test_normalized_reward_is_clipped_to_the_calibrated_range():
    assert normalized(5, 0, 10) == 0.5
    assert normalized(-3, 0, 10) == 0.0 and normalized(13, 0, 10) == 1.0
    assert normalized(4, 4, 4) == 0.0


def test_calibration_spins_more_than_a_revolution_each_way_and_records_ranges():
    sim = Simulator("lab", seed=1)
    turned = [0.0]
    prev = sim.true_state().theta
    original = sim.step

    def step(cmd, flags=(0, 0, 0)):
        nonlocal prev
        r = original(cmd, flags)
        th = sim.true_state().theta
        turned[-1] += (th - prev + math.pi) % (2 * math.pi) - math.pi
        prev = th
        if sim.tick % 500 == 0:
            turned.append(0.0)
        return r

    sim.step = step
    ranges = calibrate(sim)
    assert sim.tick == 1500
    left, _, right = turned[:3]
    assert left > 2 * math.pi and right < -2 * math.pi
    for name in THESIS_REWARD_SENSORS:
        lo, hi = ranges[sensor_index(name)]
        assert hi > lo, name
    lo, hi = ranges[sensor_index("WheelSpeed0")]
    assert lo <= -9 and hi >= 9  # spun both ways at the thesis speed


def test_oracle_turns_the_short_way_and_stops_on_target_despite_inertia():
    sim = Simulator("lab", seed=2)
    ranges = calibrate(sim)
    k = sensor_index("Thermal0")
    sim.set_pose(*(sim.scenario.start.x, sim.scenario.start.y), heading_deg=150)
    oracle = OraclePolicy(k, ranges)
    oracle.plan(sim)
    assert oracle.mode == "rest"
    actions = []
    for _ in range(80):
        a = oracle.act(sim)
        actions.append(a)
        for _ in range(10):
            sim.step(wheel_commands(a))
    # The computer is clockwise of 150 degrees: the short way is SPIN RIGHT.
    assert actions[0] == SPIN_RIGHT and SPIN_LEFT not in actions[:10]
    st = sim.true_state()
    error = (st.theta - oracle.target + math.pi) % (2 * math.pi) - math.pi
    assert abs(math.degrees(error)) < 6 and abs(st.omega) < 0.05
    assert actions[-10:] == [STOP] * 10  # it came to rest and stays


def test_oracle_for_wheel_velocity_keeps_spinning_forward():
    result = oracle_evaluation("lab", "WheelSpeed0", seed=1, steps=100)
    assert result.mode == "spin-left" and result.average_reward > 0.85


@pytest.mark.slow
def test_oracle_beats_the_random_behaviour_on_the_thesis_sensors():
    """The §5.2.8 evaluation (250 steps, 3 start headings) for the eight thesis sensors."""
    for name in THESIS_REWARD_SENSORS:
        oracle = oracle_evaluation("lab", name, seed=3)
        random_behaviour = oracle_evaluation("lab", name, seed=3, baseline=True)
        assert oracle.average_reward > random_behaviour.average_reward + 0.1, name
        if name != "IrBeacon0":  # the beacon is on a fifth of the time
            assert oracle.average_reward > 0.85, (name, oracle.average_reward)
        assert all(r > 0.8 * oracle.average_reward for r in oracle.per_start), name


def test_oracle_takes_given_ranges_and_start_headings():
    sim = Simulator("lab", seed=4)
    ranges = calibrate(sim)
    result = oracle_evaluation("lab", "MagX", seed=4, steps=40, ranges=ranges,
                               start_headings_deg=[0.0, 180.0])  # fmt: skip
    assert result.start_headings_deg == [0.0, 180.0] and len(result.per_start) == 2
    assert result.ranges == ranges[sensor_index("MagX")]
    with pytest.raises(ValueError, match="all 46 sensors"):
        oracle_evaluation("lab", "MagX", ranges=ranges[:3])


CORNER = """
name = "corner"
seed = 3
[pen]
width = 6.0
height = 5.0
[start]
x = 0.2
y = 0.2
heading_deg = 200
[dock]
x = 0.08
y = 2.5
facing_deg = 0
[magnetic]
north_deg = 217
[window]
wall = "east"
start = 1.0
end = 4.0
[noise]
scale = 0
"""


def test_on_a_flat_maximum_the_oracle_rests_where_it_is_or_at_the_plateaus_middle():
    """In a corner IR distance 0 saturates over a wide range of headings. The oracle turned
    to the first heading of that plateau (its edge), from a start already on it, and lost
    reward to the turn and to the edge; a learned policy then beat it."""
    from critter_sim.scenario import parse_scenario

    sim = Simulator(parse_scenario(CORNER, "corner.toml"), seed=0)
    k = sensor_index("IrDistance0")
    policy = OraclePolicy(k, list(calibrate(sim)))
    raw = [sim.expected_at(0.2, 0.2, 2.0 * math.pi * i / 360)[k] for i in range(360)]
    best = max(raw)
    at_max = [v >= best - 1e-9 * abs(best) for v in raw]
    # Two plateaus, facing either wall of the corner, with a dip facing into the corner.
    assert all(at_max[144:217]) and all(at_max[234:307]) and not any(at_max[217:234])
    assert not at_max[143] and not at_max[307]
    # On a plateau already: rest where it is.
    sim.set_pose(0.2, 0.2, 200.0)
    policy.plan(sim)
    assert policy.mode == "rest" and math.degrees(policy.target) == pytest.approx(200.0)
    # Off them: the middle of the nearer of the two (equally wide), not the first heading.
    for start, middle in ((104.0, 180.0), (340.0, 270.0)):
        sim.set_pose(0.2, 0.2, start)
        policy.plan(sim)
        assert math.degrees(policy.target) == pytest.approx(middle, abs=0.6), start
