"""A top view of a scenario and a trajectory as a PNG (matplotlib, Agg backend)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle, FancyArrow, Polygon, Rectangle

from critter_sim.physics import BODY_RADIUS
from critter_sim.scenario import Scenario
from critter_sim.sensors import IR_DISTANCE_ANGLES, RING_RADIUS


def render_top_view(
    scenario: Scenario,
    out: Path,
    trajectory: list[tuple[int, float, float, float]] | None = None,
    title: str | None = None,
) -> None:
    """Draw the pen, dock and beacon, window, heat sources, north, the start pose and the
    robot's path with headings; write a PNG to ``out``."""
    sc = scenario
    w, h = sc.pen.width, sc.pen.height
    fig, ax = plt.subplots(figsize=(8.4, 6.2 * h / w + 1.0), dpi=130)
    ax.add_patch(Rectangle((0, 0), w, h, facecolor="#f6f3ea", edgecolor="#333", lw=3))
    # Window.
    (x0, y0), (x1, y1) = sc.window_segment
    ax.plot([x0, x1], [y0, y1], color="#3aa0ff", lw=8, solid_capstyle="butt", label="window")
    # Dock and its beacon's direction.
    d = sc.dock
    f = math.radians(d.facing_deg)
    c, s = math.cos(f), math.sin(f)
    corners = [
        (-d.depth / 2, -d.width / 2),
        (d.depth / 2, -d.width / 2),
        (d.depth / 2, d.width / 2),
        (-d.depth / 2, d.width / 2),
    ]
    ax.add_patch(
        Polygon(
            [(d.x + c * a - s * b, d.y + s * a + c * b) for a, b in corners],
            facecolor="#555",
            edgecolor="black",
            label="dock",
        )
    )
    for spread in (-35, 0, 35):
        g = f + math.radians(spread)
        ax.plot(
            [d.x, d.x + 0.45 * math.cos(g)],
            [d.y, d.y + 0.45 * math.sin(g)],
            color="#c0392b",
            lw=1,
            ls=":",
        )
    ax.annotate(
        "IR beacon (2 Hz)",
        (d.x, d.y),
        xytext=(0, -22),
        textcoords="offset points",
        ha="center",
        fontsize=8,
        color="#c0392b",
    )
    # Heat sources.
    for i, src in enumerate(sc.heat):
        ax.add_patch(
            Circle(
                (src.x, src.y),
                src.radius,
                facecolor="#ff8a3d",
                alpha=0.55,
                edgecolor="#d35400",
                label="heat source" if i == 0 else None,
            )
        )
        ax.annotate(
            f"{src.temperature_c:g} °C", (src.x, src.y), ha="center", va="center", fontsize=8
        )
    for i, lamp in enumerate(sc.lamps):
        ax.plot(
            lamp.x,
            lamp.y,
            marker="*",
            color="#f1c40f",
            mec="#b7950b",
            ms=16,
            label="lamp" if i == 0 else None,
        )
    # Magnetic disturbances and north.
    for i, q in enumerate(sc.magnetic.disturbances):
        ax.plot(
            q.x,
            q.y,
            marker="x",
            color="purple",
            ms=9,
            mew=2,
            label="magnetic disturbance" if i == 0 else None,
        )
    n = math.radians(sc.magnetic.north_deg)
    cx, cy = w - 0.22, 0.35  # bottom right, clear of the dock
    ax.add_patch(
        FancyArrow(
            cx,
            cy - 0.12 * math.sin(n),
            0.24 * math.cos(n),
            0.24 * math.sin(n),
            width=0.02,
            head_width=0.08,
            color="black",
        )
    )
    ax.annotate(
        "magnetic\nnorth", (cx - 0.1, cy), ha="right", va="center", fontsize=8, weight="bold"
    )
    # Start pose with the IR distance sensors' directions.
    st = sc.start
    th = math.radians(st.heading_deg)
    ax.add_patch(
        Circle(
            (st.x, st.y),
            BODY_RADIUS,
            facecolor="none",
            edgecolor="#2c7a2c",
            lw=2,
            ls="--",
            label="start",
        )
    )
    for i, a in enumerate(IR_DISTANCE_ANGLES):
        g = th + a
        px, py = st.x + RING_RADIUS * math.cos(g), st.y + RING_RADIUS * math.sin(g)
        ax.plot([px, px + 0.12 * math.cos(g)], [py, py + 0.12 * math.sin(g)], color="#2c7a2c", lw=1)
        if i in (0, 2, 7, 9):
            ax.annotate(
                f"IR{i}",
                (px + 0.2 * math.cos(g), py + 0.2 * math.sin(g)),
                fontsize=6,
                ha="center",
                va="center",
                color="#2c7a2c",
            )
    ax.arrow(st.x, st.y, 0.3 * math.cos(th), 0.3 * math.sin(th), width=0.012, color="#2c7a2c")
    # Trajectory with headings, coloured by time.
    if trajectory:
        xs = [r[1] for r in trajectory]
        ys = [r[2] for r in trajectory]
        ax.plot(xs, ys, color="#1f4e9c", lw=1.0, alpha=0.6, label="path")
        t0, t1 = trajectory[0][0], trajectory[-1][0]
        cmap = matplotlib.colormaps["viridis"]
        every = max(1, len(trajectory) // 60)
        for tick, x, y, theta in trajectory[::every]:
            colour = cmap((tick - t0) / max(1, t1 - t0))
            ax.arrow(
                x,
                y,
                0.28 * math.cos(theta),
                0.28 * math.sin(theta),
                width=0.004,
                head_width=0.035,
                length_includes_head=True,
                color=colour,
                alpha=0.8,
            )
        _, x, y, theta = trajectory[-1]
        ax.add_patch(
            Circle(
                (x, y),
                BODY_RADIUS,
                facecolor="#1f4e9c",
                alpha=0.12,
                edgecolor="#1f4e9c",
                label="end",
            )
        )
        ax.arrow(
            x,
            y,
            0.34 * math.cos(theta),
            0.34 * math.sin(theta),
            width=0.014,
            length_includes_head=True,
            color="#c0392b",
            label="final heading",
        )
        sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(t0 * 0.01, t1 * 0.01))
        fig.colorbar(sm, ax=ax, shrink=0.6, pad=0.02, label="heading at time (s)")
    ax.set_xlim(-0.1, w + 0.1)
    ax.set_ylim(-0.1, h + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    # A name is free text: a $ in it is a dollar sign, not the start of mathtext.
    ax.set_title(title or f"scenario {sc.name}: top view".replace("$", r"\$"))
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=4, fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def spin_response(scenario: Scenario, seeds: int = 20, ticks: int = 100, command: int = 10):
    """Figure A.4's measurement: averages over ``seeds`` runs of a spin command sent at tick 0
    from rest. Returns per-tick lists: set point (command at the controller), drive, wheel 0
    speed, wheel 0 current, and Light0 as read."""
    from critter_protocol.sensors import sensor_index
    from critter_sim.simulator import Simulator

    light = sensor_index("Light0")
    sums = [[0.0] * ticks for _ in range(5)]
    for seed in range(seeds):
        sim = Simulator(scenario, seed)
        for t in range(ticks):
            r = sim.step((command,) * 3)
            m = sim.true_state().motors[0]
            for row, v in zip(sums, (m.setpoint, m.drive, m.speed, r[6], r[light]), strict=True):
                row[t] += v / seeds
    return sums


def render_timing(scenario: Scenario, out: Path, seed: int = 0) -> None:
    """Figures A.4 and A.5 of the thesis, as this simulator reproduces them, in one PNG."""
    import random

    from critter_sim.simulator import Simulator

    fig, axes = plt.subplots(4, 1, figsize=(8, 10), dpi=110)
    setpoint, drive, speed, current, light = spin_response(scenario)
    ticks = range(1, len(speed) + 1)
    ax = axes[0]
    ax.plot(ticks, setpoint, label="command at the controller", drawstyle="steps-post")
    ax.plot(ticks, drive, label="controller drive")
    ax.plot(ticks, speed, label="wheel 0 speed")
    ax.plot(ticks, [c / 5 for c in current], label="wheel 0 current / 5", alpha=0.7)
    ax2 = ax.twinx()
    ax2.plot(ticks, light, color="grey", ls=":", label="Light0 (right axis)")
    ax2.set_ylabel("Light0 (raw)")
    reached = next((t for t, s in zip(ticks, speed, strict=True) if s >= 9.5), None)
    if reached:
        ax.axvline(reached, color="black", lw=0.8, ls="--")
        ax.annotate(
            f"speed reaches 95% at tick {reached}",
            (reached, 2),
            xytext=(4, 0),
            textcoords="offset points",
            fontsize=8,
        )
    ax.set_title("Figure A.4: spin command 10 sent at tick 0 from rest (mean of 20 runs)")
    ax.set_xlabel("ticks (10 ms) since the command was sent")
    ax.legend(loc="center right", fontsize=7)
    for ax, hold, label in zip(axes[1:], (1, 10, 50), ("10 ms", "100 ms", "500 ms"), strict=True):
        sim = Simulator(scenario, seed)
        rng = random.Random(seed)
        actions, speeds, action = [], [], 0
        for t in range(300):
            if t % hold == 0:
                action = rng.choice((0, -21, 21))
            sim.step((action,) * 3)
            actions.append(action)
            speeds.append(sim.true_state().motors[0].speed)
        ax.plot(actions, drawstyle="steps-post", lw=0.8, label="action (wheel command)")
        ax.plot(speeds, color="#c0392b", label="wheel 0 speed")
        ax.set_ylim(-24, 24)
        ax.set_title(f"Figure A.5: random actions from [0, -21, 21] every {label}")
        ax.set_xlabel("ticks (10 ms)")
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
