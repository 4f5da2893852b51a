"""Input from outside never crashes the simulator: scenario files and robot-bus frames."""

import tomllib
from importlib import resources

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from critter_sim.robot_bus import BusRunner, RobotBusLayout
from critter_sim.scenario import ScenarioError, scenario_from_data
from critter_sim.simulator import Simulator

LAB = tomllib.loads((resources.files("critter_sim") / "scenarios" / "lab.toml").read_text())

values = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**20), 10**20),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
    st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(),
                                                         max_size=2),
)  # fmt: skip


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))
    yield prefix


PATHS = [p for p in _paths(LAB) if p]


def _replaced(path, value):
    import copy

    data = copy.deepcopy(LAB)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is None:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(PATHS), values)
def test_any_mutated_scenario_loads_or_names_a_field(path, value):
    try:
        scenario = scenario_from_data("fuzz.toml", _replaced(path, value))
    except ScenarioError as e:
        assert str(e).startswith("scenario fuzz.toml:")
        return
    Simulator(scenario, seed=0).step((5, 5, 5))


class Silent(can.BusABC):
    def __init__(self):
        super().__init__(channel="silent")

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return None, False


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans(), st.booleans())
def test_any_frame_from_the_firmware_is_taken_or_counted(can_id, data, extended, remote):
    bus = Silent()
    runner = BusRunner(SIM, bus, layout=LAYOUT)
    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=extended,
                      is_remote_frame=remote)  # fmt: skip
    runner._accept(msg, waiting_for=0)
    s = runner.stats
    assert s.other_frames + s.commands_received == 1
    for command, _flags in runner._pending.values():
        assert -25 <= command <= 25
    bus.shutdown()


SIM = Simulator("lab", seed=0)
LAYOUT = RobotBusLayout()


def test_the_api_refuses_bad_arguments_at_once_with_a_value_error():
    """Arguments a script passes to the simulator's API are checked where they come in, not
    found wrong ticks later (a flag string failed at the command's tick, leaving a tick
    unanswered) or never (NaN timeouts waited for ever)."""
    import math

    import pytest

    from critter_sim.drift import thesis_drift
    from critter_sim.robot_bus import RobotBusError, open_bus

    sim = Simulator("lab", seed=1)
    for flags in (("brake", 0, 0), (1.5, 0, 0), (None, 0, 0), (2**70, 0, 0), (-1, 0, 0)):
        with pytest.raises(ValueError, match="flags are bytes"):
            sim.step((10, 10, 10), flags=flags)
    sim.step((10, 10, 10))  # the refused steps left nothing behind
    for motor in (-1, 3, 1.0, True):
        with pytest.raises(ValueError, match="motors are 0, 1, 2"):
            sim.motor_status(motor)
        with pytest.raises(ValueError, match="motors are 0, 1, 2"):
            sim.silence_motor(motor)
        with pytest.raises(ValueError, match="motors are 0, 1, 2"):
            sim.watchdog_stop(motor)
    with pytest.raises(ValueError, match="True or False"):
        sim.silence_motor(1, "false")
    with pytest.raises(ValueError, match="out of range"):
        sim.unstick_sensor(12345)
    for start, says in (((math.nan, 1.0, 0.0), "finite"), ((1.0, 1.0, math.inf), "finite"),
                        ((-3.0, 1.0, 0.0), "outside"), ((2.4, 2.3, 0.0), "dock")):  # fmt: skip
        with pytest.raises(ValueError, match=says):
            thesis_drift("lab", decisions=1, start=start)
    bus = can.Bus(interface="virtual", channel="api-arguments")
    try:
        for timeout in (math.nan, -1.0, 0.0, math.inf):
            with pytest.raises(ValueError, match="reply_timeout"):
                BusRunner(Simulator("lab", seed=1), bus, reply_timeout=timeout)
    finally:
        bus.shutdown()
    for timeout in (math.nan, -1.0, math.inf):
        with pytest.raises(RobotBusError, match="connect_timeout"):
            open_bus("slcan", "socket://127.0.0.1:1", connect_timeout=timeout)
