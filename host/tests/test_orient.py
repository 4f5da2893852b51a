"""critter.orient's Spinner against a scripted robot: a tick that goes back (the robot rebooted,
or the simulator started a new world) must not leave it waiting on readings from before."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from critter.errors import CritterError
from critter.orient import (
    MAGX,
    REST_DROPS,
    SETTLE_TICKS,
    STOP_WHEELS,
    SURVEY_TICKS,
    Spinner,
)


class ScriptedRobot:
    """Telemetry from a list of ticks, one StateDrop per pump; drive() is recorded."""

    def __init__(self, ticks: list[int]) -> None:
        self.ticks = iter(ticks)
        self.drop_listeners: list = []
        self.driven: list[tuple[int, int, int]] = []

    def drive(self, wheels) -> None:
        self.driven.append(tuple(wheels))

    def pump(self, _seconds: float) -> None:
        tick = next(self.ticks)  # StopIteration: the spinner waited past the script
        sensors = [0] * 46
        sensors[MAGX] = 100
        for listener in self.drop_listeners:
            listener(SimpleNamespace(tick=tick, sensors=sensors))


def test_rest_is_counted_from_the_new_world_after_the_tick_went_back() -> None:
    # One stale reading from the world before (its bus silent, its tick frozen), then a new
    # world from tick 0, a drop every 2 ticks.
    robot = ScriptedRobot([71_879, *range(0, 4 * SETTLE_TICKS, 2)])
    spinner = Spinner(robot)
    robot.drop_listeners.append(spinner._on_drop)
    robot.pump(0.0)
    spinner._settle()
    assert spinner.restarts == 1
    assert spinner.samples[0][0] == 0
    new = spinner.samples
    assert len(new) >= REST_DROPS and new[-1][0] - new[0][0] == SETTLE_TICKS
    assert robot.driven[0] == STOP_WHEELS


def test_a_spin_whose_tick_goes_back_ends_with_an_error_that_says_so() -> None:
    robot = ScriptedRobot([500, 502, 504, 3, 5, 7, *range(9, 2000, 2)])
    spinner = Spinner(robot)
    robot.drop_listeners.append(spinner._on_drop)
    robot.pump(0.0)
    with pytest.raises(CritterError, match="tick went back during the survey spin"):
        spinner._drive((10, 10, 10), lambda: False, "the survey spin")
    assert robot.driven[-1] == STOP_WHEELS


def test_a_world_far_faster_than_real_time_is_refused_after_the_survey_spin() -> None:
    # A scripted world gives its ticks as fast as the spinner pumps: thousands of ticks a
    # wall second, the lockstep simulator's pace, where the host's stops land late.
    robot = ScriptedRobot(list(range(0, 20 * SURVEY_TICKS, 2)))
    spinner = Spinner(robot)
    with pytest.raises(CritterError, match=r"x real time .*--realtime, or use --orient sim"):
        spinner.survey()
    assert robot.driven[-1] == STOP_WHEELS


def test_a_world_in_real_time_passes_the_rate_check(monkeypatch) -> None:
    # The same script at 100 ticks a wall second (the clock advanced per pump) passes the rate
    # check and goes on to the period analysis, which this flat MagX fails with its own error.
    import critter.orient as orient

    clock = {"t": 0.0}
    monkeypatch.setattr(orient.time, "monotonic", lambda: clock["t"])
    robot = ScriptedRobot(list(range(0, 20 * SURVEY_TICKS, 2)))
    pump = robot.pump

    def paced(seconds: float) -> None:
        clock["t"] += 0.02  # 2 ticks each 20 ms
        pump(seconds)

    robot.pump = paced
    spinner = Spinner(robot)
    with pytest.raises(CritterError, match="MagX does not repeat"):
        spinner.survey()
