"""How far the spinning robot wanders under the thesis behaviour (§5.2.2): the body's
displacement from its start after 100,000 decisions (2.8 hours of robot time), per seed and
scenario. The position is never reset; critter_sim.drift and hil-sim/README.md explain the
mechanism, and hil-sim/tests/test_drift.py tests a derived bound at 5,000 decisions.
"""

from __future__ import annotations

import math
import sys
import time

from critter_sim.drift import thesis_drift
from critter_sim.scenario import parse_scenario

DECISIONS = 100_000

# The minimal scenario of hil-sim/SCENARIOS.md: a 2 m x 2 m pen, the robot 0.4 m from a wall.
SMALL_PEN = """
name = "small-pen"
[pen]
width = 2.0
height = 2.0
[start]
x = 1.0
y = 0.4
[dock]
x = 1.0
y = 1.85
facing_deg = 270
[magnetic]
north_deg = 90
[window]
wall = "east"
start = 0.5
end = 1.5
"""

RUNS = [
    ("lab", "lab", 1, None),
    ("lab", "lab", 2, None),
    ("lab", "lab", 3, None),
    ("lab, pen centre", "lab", 4, (1.5, 1.3, 0.0)),
    ("small-pen", parse_scenario(SMALL_PEN, "small-pen"), 5, None),
]


def main() -> None:
    decisions = int(sys.argv[1]) if len(sys.argv) > 1 else DECISIONS
    print(f"thesis behaviour, {decisions:,} decisions (wheel speed 10, 100 ms decisions)")
    print(f"{'scenario':<18}{'seed':>5}{'gains (1 + x)':>26}{'end from start':>16}"
          f"{'max from start':>16}{'turned':>10}{'wall ticks':>12}{'wall s':>8}")  # fmt: skip
    ends = []
    for label, scenario, seed, start in RUNS:
        t_0 = time.perf_counter()
        r = thesis_drift(scenario, seed=seed, decisions=decisions, start=start)
        wall = time.perf_counter() - t_0
        ends.append(r.displacement_m)
        gains = " ".join(f"{g - 1:+.4f}" for g in r.gains)
        turned = sum(abs(t) for t in r.segment_turns_rad) / (2 * math.pi)
        print(f"{label:<18}{seed:>5}{gains:>26}{r.displacement_m * 100:>13.1f} cm"
              f"{r.max_displacement_m * 100:>13.1f} cm{turned:>6.0f} rev{r.wall_contact_ticks:>12}"
              f"{wall:>8.0f}")  # fmt: skip
    rms = math.sqrt(sum(d * d for d in ends) / len(ends))
    print(f"(rms over the {len(ends)} runs: {rms * 100:.1f} cm; the robot's body radius is 19 cm)")


if __name__ == "__main__":
    main()
