"""`critter study LOG --grid alpha_theta=… lambda=…`: the §5.2.8 parameter search, offline.

Every grid point rebuilds the robot's bank from the log's experiment record with the grid's
values in place of every learner's own, replays the whole log through ``critter_learn``
(critter.replay, the robot's decision loop) and evaluates each learner's greedy policy in the
simulator, as ``critter trial`` does on the robot (§5.2.8): learning off, ``steps`` decisions
from each of ``orientations`` start headings, the average normalized reward of the reading after
each decision. One Dask task per grid point, on the same runner and cache as the chapter 4/6
experiments. Only logs of the simulator can be evaluated offline (the simulator is the world).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from critter.cli_common import PLOT_SUFFIXES, check_output, command, make_output_dir
from critter.errors import CritterError
from critter.runner import DEFAULT_CACHE, Runner, Task, config_digest, rich_progress
from critter.studies.cli import (
    CacheOption,
    JsonOption,
    ProcessesOption,
    ScalarOption,
    SchedulerOption,
    WorkersOption,
    _fail,
    _scalar,
    check_scenario,
)

PARAMETERS = {
    # grid name: (LearnerSpec field, lowest, highest)
    "alpha_theta": ("alpha_theta", 0.0, 10.0),
    "alpha_w": ("alpha_w", 0.0, 10.0),
    "lambda": ("lam", 0.0, 1.0),
    "gamma": ("gamma", 0.0, 1.0),
}
TASK_VERSION = 1


def parse_grid(items: list[str]) -> dict[str, list[float]]:
    """``["alpha_theta=0.1,0.25", "lambda=0.2,0.4"]`` (or one string of space-separated
    items) as {name: values}; a typed error names the fix."""
    grid: dict[str, list[float]] = {}
    for item in (part for text in items for part in text.split()):
        name, sep, values = item.partition("=")
        if not sep or name not in PARAMETERS:
            raise CritterError(
                f"--grid {item!r}: give NAME=v1,v2,... with NAME one of {', '.join(PARAMETERS)}"
            )
        try:
            vals = [float(v) for v in values.split(",") if v != ""]
        except ValueError:
            raise CritterError(f"--grid {item!r}: the values must be numbers") from None
        _, lo, hi = PARAMETERS[name]
        bad = [v for v in vals if not (lo <= v <= hi)]
        if not vals or bad:
            raise CritterError(
                f"--grid {item!r}: every {name} must lie in [{lo:g}, {hi:g}]"
                + (f" ({bad[0]:g} does not)" if bad else "; give at least one value")
            )
        if name in grid:
            raise CritterError(f"--grid names {name} twice; give its values once")
        grid[name] = vals
    if not grid:
        raise CritterError("--grid is empty; give e.g. --grid alpha_theta=0.1,0.25 lambda=0.2,0.4")
    return grid


def grid_points(grid: dict[str, list[float]]) -> list[dict[str, float]]:
    names = list(grid)
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*grid.values())]


def point_name(point: dict[str, float]) -> str:
    return "_".join(f"{k}={v:g}" for k, v in point.items())


def with_point(experiment, point: dict[str, float]):
    learners = tuple(
        dataclasses.replace(s, **{PARAMETERS[k][0]: v for k, v in point.items()})
        for s in experiment.learners
    )
    return dataclasses.replace(experiment, learners=learners)


def evaluate_bank(
    bank,
    experiment,
    learners: list[int],
    scenario: str,
    steps: int,
    orientations: int,
    seed: int,
    headings_deg: list[float] | None = None,
) -> np.ndarray:
    """Average normalized reward [learner, start] of each learner's greedy policy in the
    simulator (§5.2.8), learning off; the bank's state is left as it is. The starts are
    `headings_deg` (a demo's, so that its yardsticks apply), else the scenario's start heading
    and multiples of 360/orientations degrees from it."""
    from critter_sim.oracle import TICKS_PER_DECISION, normalized, wheel_commands
    from critter_sim.scenario import load_scenario
    from critter_sim.simulator import Simulator

    sc = load_scenario(scenario)
    out = np.zeros((len(learners), orientations))
    for i, k in enumerate(learners):
        sensor = experiment.learners[k].reward_sensor
        lo, hi = experiment.range_of(sensor)
        sim = Simulator(sc, seed)
        for j in range(orientations):
            heading = (
                headings_deg[j % len(headings_deg)]
                if headings_deg
                else sc.start.heading_deg + 360.0 * j / orientations
            )
            sim.set_pose(sc.start.x, sc.start.y, heading)
            reading = sim.reading()
            last, total = 0, 0.0
            for _ in range(steps):
                a = bank.greedy_action_at(k, reading, last)
                cmd = wheel_commands(int(a))
                for _ in range(TICKS_PER_DECISION):
                    reading = sim.step(cmd)
                total += normalized(reading[sensor], lo, hi)
                last = int(a)
            out[i, j] = total / steps
    return out


def study_point(
    log: str,
    point: dict[str, float],
    learners: list[int],
    scalar: str,
    scenario: str,
    steps: int,
    orientations: int,
    seed: int,
) -> dict:
    """One Dask task: replay the log at one grid point and evaluate the chosen learners."""
    from critter.logs import read_records
    from critter.replay import replay

    records, experiment, _ = read_records(log)
    exp = with_point(experiment, point)
    bank, updates = replay(records, exp, scalar=scalar)
    reward = evaluate_bank(bank, exp, learners, scenario, steps, orientations, seed)
    return {"reward": reward, "updates": np.int64(updates)}


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def run_study(
    log: Path,
    grid: dict[str, list[float]],
    runner: Runner,
    *,
    learners: list[int] | None = None,
    scalar: str = "f64",
    scenario: str = "lab",
    steps: int = 250,
    orientations: int = 3,
    seed: int = 0,
) -> dict:
    from critter.logs import read_records
    from critter.replay import decisions

    records, experiment, _ = read_records(log)
    if not any(not d.start for d in decisions(records)):
        raise CritterError(f"{log} holds no learned transition: pull a log of a learning run")
    if experiment.horde is not None or not experiment.learners:
        raise CritterError(
            f"{log} was pulled from a horde firmware: a study replays a thesis bank's learners; "
            "`critter replay LOG --bank horde.toml` learns and scores a horde's demons"
        )
    n = len(experiment.learners)
    chosen = list(range(n)) if learners is None else learners
    bad = [k for k in chosen if not 0 <= k < n]
    if bad:
        raise CritterError(f"--learner {bad[0]}: the log's bank has learners 0..{n - 1}")
    points = grid_points(grid)
    tasks = [
        Task(
            "study",
            point_name(p),
            seed,
            study_point,
            dict(
                log=str(log.resolve()),
                point=p,
                learners=chosen,
                scalar=scalar,
                scenario=scenario,
                steps=steps,
                orientations=orientations,
                seed=seed,
            ),
        )
        for p in points
    ]
    digest = config_digest(
        {
            "log": file_digest(log),
            "learners": chosen,
            "scalar": scalar,
            "scenario": scenario,
            "steps": steps,
            "orientations": orientations,
            "task": TASK_VERSION,
        }
    )
    results, stats = runner.run(tasks, digest)
    rows = []
    for p, t in zip(points, tasks, strict=True):
        r = results[t.key]["reward"]
        for i, k in enumerate(chosen):
            per = r[i]
            # One evaluation has no standard error: null in the JSON (NaN is not JSON).
            se = float(per.std(ddof=1) / np.sqrt(per.size)) if per.size > 1 else None
            rows.append(
                {
                    **p,
                    "learner": k,
                    "reward_sensor": experiment.learners[k].reward_sensor,
                    "average_reward": float(per.mean()),
                    "se": se,
                    "per_start": [float(x) for x in per],
                }
            )
    best = best_points(rows, grid, chosen)
    return {
        "log": str(log),
        "grid": grid,
        "scalar": scalar,
        "scenario": scenario,
        "steps": steps,
        "orientations": orientations,
        "decisions": len(records),
        "rows": rows,
        "best": best,
        "stats": stats.to_json(),
    }


def best_points(rows: list[dict], grid: dict, chosen: list[int]) -> dict[int, dict]:
    """Per learner, the grid point of the highest average reward (the first of equals), and
    `tie`: whether every point of a grid of more than one came out the same, so that no point
    is best (a policy the grid does not change)."""
    best = {}
    for k in chosen:
        mine = [r for r in rows if r["learner"] == k]
        b = max(mine, key=lambda r: r["average_reward"])
        tie = len(mine) > 1 and all(r["average_reward"] == b["average_reward"] for r in mine)
        best[k] = {name: b[name] for name in grid} | {
            "average_reward": b["average_reward"],
            "tie": tie,
        }
    return best


def plot(result: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = result["grid"]
    first = next(iter(grid))
    others = [k for k in grid if k != first]
    learners = sorted({r["learner"] for r in result["rows"]})
    fig, axes = plt.subplots(1, len(learners), figsize=(3.2 * len(learners), 3), squeeze=False)
    for ax, k in zip(axes[0], learners, strict=True):
        mine = [r for r in result["rows"] if r["learner"] == k]
        series: dict[str, list] = {}
        for r in mine:
            label = ", ".join(f"{o}={r[o]:g}" for o in others) or "all"
            series.setdefault(label, []).append(r)
        for label, rs in series.items():
            rs.sort(key=lambda r: r[first])
            ax.errorbar(
                [r[first] for r in rs],
                [r["average_reward"] for r in rs],
                yerr=[0.0 if r["se"] is None else r["se"] for r in rs],
                marker="o",
                capsize=2,
                label=label,
            )
        ax.set(xlabel=first, ylabel="average normalized reward", title=f"learner {k}")
        ax.legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def simulated_log(
    path: Path,
    decisions: int,
    scenario: str = "lab",
    seed: int = 0,
    reward_sensors: tuple[str, ...] = ("MagX", "IrDistance2"),
    calibration_seconds: float = 5.0,
) -> Path:
    """A step log of the thesis behaviour (§5.2.2) in the simulator, without firmware: the
    calibration's ranges, Greedy-GQ(λ) learners with the thesis's parameters, one record per
    decision as the robot logs it. For trying `critter study` (and its tests)."""
    from critter.experiment import Experiment, LearnerSpec
    from critter.logs import write
    from critter.steplog import MU_ONE_Q15, Flag, Records
    from critter_protocol.sensors import SENSOR_COUNT, sensor_index
    from critter_protocol.step_log import LAST_ACTION_SHIFT
    from critter_sim.oracle import TICKS_PER_DECISION, RandomBehaviour, calibrate, wheel_commands
    from critter_sim.simulator import Simulator

    sim = Simulator(scenario, seed)
    ranges = calibrate(sim, calibration_seconds)
    behaviour = RandomBehaviour(seed)
    sensors = np.zeros((decisions, SENSOR_COUNT), np.int16)
    action = np.zeros(decisions, np.uint8)
    flags = np.zeros(decisions, np.uint8)
    mu = np.zeros(decisions, np.uint16)
    reading, last = sim.reading(), 0
    for i in range(decisions):
        prev = behaviour.last
        a = behaviour.act(sim)
        # P(a) under "repeat the last action with 1/2, else uniform": 1/2 + 1/6 or 1/6.
        p = 0.5 + 0.5 / 3 if a == prev else 0.5 / 3
        sensors[i] = np.clip(reading, -32768, 32767)
        action[i], mu[i] = a, round(p * MU_ONE_Q15)
        kind = Flag.EPISODE_START if i == 0 else Flag.LEARNED
        flags[i] = int(kind) | (last << LAST_ACTION_SHIFT)
        cmd = wheel_commands(a)
        for _ in range(TICKS_PER_DECISION):
            reading = sim.step(cmd)
        last = a
    records = Records(
        tick=np.arange(decisions, dtype=np.uint32) * TICKS_PER_DECISION,
        decision=np.arange(decisions, dtype=np.uint32),
        action=action,
        flags=flags,
        mu_q15=mu,
        sensors=sensors,
        logged=list(range(SENSOR_COUNT)),
    )
    learners = tuple(
        LearnerSpec(
            algorithm="greedy_gq",
            reward_sensor=sensor_index(s),
            gamma=0.98,
            lam=0.4,
            alpha_theta=0.1,
            alpha_w=0.001,
            trace="accumulating",
        )
        for s in reward_sensors
    )
    experiment = Experiment(
        config_hash=0,
        firmware_version="critter-sim (no firmware)",
        learners=learners,
        ranges=tuple((int(lo), int(hi)) for lo, hi in ranges),
    )
    write(path, records, experiment, epoch=0, fmt="csv" if path.suffix == ".csv" else "parquet")
    return path


def register(app: typer.Typer) -> None:

    @app.command("study")
    @command
    def study(
        log: Annotated[
            Path, typer.Argument(help="A step log (critter logs pull) of the simulator.")
        ],
        grid: Annotated[
            list[str],
            typer.Option(
                help="NAME=v1,v2,... (repeat, or space-separate): alpha_theta, alpha_w, lambda, "
                "gamma. Every grid point gives every learner these values."
            ),
        ],
        learner: Annotated[
            list[int] | None, typer.Option(help="Learners to evaluate (repeat). Default: all.")
        ] = None,
        scalar: ScalarOption = "f64",
        scenario: Annotated[
            str, typer.Option(help="The simulator scenario the log ran in.")
        ] = "lab",
        steps: Annotated[int, typer.Option(help="Decisions per evaluation (§5.2.8: 250).")] = 250,
        orientations: Annotated[int, typer.Option(help="Start headings per learner.")] = 3,
        seed: Annotated[int, typer.Option(help="Simulator seed of the evaluations.")] = 0,
        plot_path: Annotated[
            Path | None, typer.Option("--plot", help="Write a PNG of the results.")
        ] = None,
        scheduler: SchedulerOption = None,
        workers: WorkersOption = None,
        processes: ProcessesOption = True,
        cache_dir: CacheOption = DEFAULT_CACHE,
        as_json: JsonOption = False,
    ) -> None:
        """The §5.2.8 parameter search offline on one trajectory: every grid point replayed from
        the log through the learner core, then evaluated in the simulator (greedy, learning
        off), as a results table and a plot. Runs on Dask like `critter experiment`."""
        from rich.console import Console
        from rich.table import Table

        try:
            if steps < 1 or orientations < 1:
                raise CritterError("--steps and --orientations must be at least 1")
            g = parse_grid(grid)
            check_scenario(scenario)
            if seed < 0:
                raise CritterError(f"--seed {seed}: simulator seeds are at least 0")
            check_output(plot_path, "--plot", PLOT_SUFFIXES)
            make_output_dir(Path(cache_dir), "--cache-dir")
            update, bar = rich_progress("study grid points")
            with bar, Runner(cache_dir, scheduler, workers, processes, update) as runner:
                result = run_study(
                    log,
                    g,
                    runner,
                    learners=learner,
                    scalar=_scalar(scalar),
                    scenario=scenario,
                    steps=steps,
                    orientations=orientations,
                    seed=seed,
                )
            if plot_path is not None:
                result["plot"] = str(plot(result, plot_path))
        except CritterError as e:
            raise _fail(str(e)) from None
        if as_json:
            typer.echo(json.dumps(result))
            return
        table = Table(title=f"critter study {log} ({result['decisions']} decisions, {scalar})")
        for name in [*g, "learner", "average reward", "± se"]:
            table.add_column(name)
        for r in result["rows"]:
            table.add_row(
                *[f"{r[k]:g}" for k in g],
                str(r["learner"]),
                f"{r['average_reward']:.4f}",
                "—" if r["se"] is None else f"{r['se']:.4f}",
            )
        Console().print(table)
        for k, b in result["best"].items():
            if b["tie"]:
                typer.echo(
                    f"learner {k}: the same at every grid point ({b['average_reward']:.4f}): "
                    "no point is best"
                )
                continue
            typer.echo(
                f"learner {k}: best "
                + ", ".join(f"{n}={b[n]:g}" for n in g)
                + f" ({b['average_reward']:.4f})"
            )
