"""How far the spinning robot wanders: the body's displacement under the thesis behaviour.

The thesis restricts the robot to spinning so that "it will stay in relatively the same
location" (§5.2.2). In the simulator the three wheels get one packet per tick (one latency), and
each closed-loop controller holds its wheel within a bounded position error of the same
reference model, so what moves the body is that bounded error (the gain lag and the ripple) as
the body turns. :func:`thesis_drift` measures it; hil-sim/README.md reports the figures and
the test in tests/test_drift.py derives a bound for them. The position is never reset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from critter_sim.oracle import TICKS_PER_DECISION, RandomBehaviour, wheel_commands
from critter_sim.scenario import Scenario, load_scenario
from critter_sim.simulator import Simulator


@dataclass(frozen=True)
class DriftResult:
    """The body's displacement from its start after ``decisions`` thesis-behaviour decisions."""

    scenario: str
    seed: int
    decisions: int
    displacement_m: float  # |position at the end - start position|
    displacement: complex  # the same as a vector, x + i y (m)
    max_displacement_m: float  # the largest |position - start| at any decision
    segment_turns_rad: tuple[float, ...]  # heading change of each run of one action
    wall_contact_ticks: int  # ticks the body touched a wall (0: drift is the controllers')
    # sum over ticks of s_t (e^{i theta_tp1} - e^{i theta_t}), s_t the controllers' reference
    # speed (command units): a wheel lag proportional to speed, fixed in the body frame (the
    # gain lag), moves the body by this complex number times that lag's body offset.
    lag_sweep: complex
    gains: tuple[float, float, float]


def thesis_drift(scenario: Scenario | str = "lab", seed: int = 1, decisions: int = 100_000,
                 start: tuple[float, float, float] | None = None) -> DriftResult:  # fmt: skip
    """Run the thesis behaviour (uniform over STOP/LEFT/RIGHT, 50% repeat, wheel speed 10,
    100 ms decisions; §5.2.2) for ``decisions`` decisions from the scenario's start (or
    ``start`` = (x, y, heading_deg)) and measure how far the body ends from where it began."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if start is not None:
        scenario = scenario.with_start(*start)
    sim = Simulator(scenario, seed=seed)
    behaviour = RandomBehaviour(seed)
    body = sim.body
    x_0, y_0 = body.x, body.y
    theta_prev = body.theta
    turns: list[float] = []
    segment_turn = 0.0
    action_prev = None
    max_d = 0.0
    contact = 0
    sweep = 0j
    heading_prev = complex(math.cos(theta_prev), math.sin(theta_prev))
    reference = body.motors[0]
    for _ in range(decisions):
        action = behaviour.act(sim)
        if action != action_prev and action_prev is not None:
            turns.append(segment_turn)
            segment_turn = 0.0
        action_prev = action
        commands = wheel_commands(action)
        for _ in range(TICKS_PER_DECISION):
            s_t = reference.model
            sim.step(commands)
            theta = body.theta
            heading = complex(math.cos(theta), math.sin(theta))
            sweep += s_t * (heading - heading_prev)
            heading_prev = heading
            segment_turn += (theta - theta_prev + math.pi) % (2.0 * math.pi) - math.pi
            theta_prev = theta
            contact += body.in_contact
        max_d = max(max_d, math.hypot(body.x - x_0, body.y - y_0))
    turns.append(segment_turn)
    return DriftResult(
        scenario=scenario.name,
        seed=seed,
        decisions=decisions,
        displacement_m=math.hypot(body.x - x_0, body.y - y_0),
        displacement=complex(body.x - x_0, body.y - y_0),
        max_displacement_m=max_d,
        segment_turns_rad=tuple(turns),
        wall_contact_ticks=contact,
        lag_sweep=sweep,
        gains=tuple(m.gain for m in body.motors),  # type: ignore[arg-type]
    )
