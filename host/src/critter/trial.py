"""`critter trial`: the §5.2.8 evaluation of learned greedy policies on the robot.

For each learner (and each weights checkpoint): learning off, the learner's greedy policy for
`--steps` decisions from each of `--orientations` start headings, `--trials` times. Each
evaluation's average normalized reward is the robot's own sum (Status, Q16) over its steps; its
average return is the mean over the evaluation's steps t of G_t = Σ_{j≥t} γ^{j−t} r_{j+1}
(truncated at the evaluation's end, γ the learner's), from the per-step rewards in the step log.
Both come with a 95% percentile-bootstrap confidence interval of the mean over evaluations
(10,000 resamples, fixed seed).
"""

from __future__ import annotations

import enum
import json
import math
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from critter.cli_common import (
    PLOT_SUFFIXES,
    BaudOption,
    JsonOption,
    KeyOption,
    LinkOption,
    check_output,
    command,
    connect,
    emit,
    motion_signals,
)
from critter.commands import (
    check_same_experiment,
    leave_idle,
    progress_bar,
    pull_weights,
    push_weights,
)
from critter.errors import CritterError
from critter.experiment import Experiment, read_experiment
from critter.orient import Spinner
from critter.params import sensor_of
from critter.robot import Robot
from critter.steplog import Flag, parse_chunks
from critter.weights import Weights
from critter_protocol.messages import Mode, ModeKind
from critter_protocol.sensors import SENSOR_NAMES

Q16 = 65536.0
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
CI_METHOD = (
    f"percentile bootstrap of the mean, {BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}"
)
# Ticks to wait for the wheels to come to rest before a new start heading is set.
SETTLE_TICKS = 100


class Orient(enum.StrEnum):
    sim = "sim"
    spin = "spin"
    manual = "manual"


def bootstrap_ci(values: list[float]) -> list[float]:
    x = np.asarray(values, dtype=np.float64)
    if len(x) < 2:
        return [float(x.mean()), float(x.mean())] if len(x) else [float("nan")] * 2
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = x[rng.integers(0, len(x), size=(BOOTSTRAP_RESAMPLES, len(x)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return [float(lo), float(hi)]


def summary(values: list[float | None]) -> dict | None:
    if not values or any(v is None for v in values):
        return None
    return {"mean": float(np.mean(values)), "ci95": bootstrap_ci(values)}


def average_return(rewards: np.ndarray, gamma: float) -> float:
    """Mean over t of the truncated discounted return G_t = Σ_{j≥t} γ^{j−t} r_{j+1}."""
    g, total = 0.0, 0.0
    for r in rewards[::-1]:
        g = float(r) + gamma * g
        total += g
    return total / len(rewards)


# Seconds the simulator's control channel has to answer its first request.
CONTROL_HELLO_S = 3.0


class SimControl:
    """The simulator's test-control channel: one JSON request per line (critter_sim.control)."""

    def __init__(self, address: str) -> None:
        fix = "start critter-sim with --control-port PORT and pass --sim-control HOST:PORT"
        host, _, port = address.removeprefix("tcp://").rpartition(":")
        if not (port.isascii() and port.isdigit() and 0 < int(port) < 65536):
            raise CritterError(f"--sim-control {address!r} is not HOST:PORT: {fix}")
        try:
            self.sock = socket.create_connection((host or "127.0.0.1", int(port)), 3.0)
        except OSError as e:
            raise CritterError(
                f"cannot reach the simulator's control channel at {address}: {e}; {fix}"
            ) from None
        self.file = self.sock.makefile("rw")
        # Something else on that port (the robot's own host link, say) answers no JSON line,
        # and would keep the connection it was given.
        try:
            self.sock.settimeout(CONTROL_HELLO_S)
            self(op="stats")
            self.sock.settimeout(None)
        except CritterError:
            self.close()
            raise CritterError(
                f"{address} does not answer as the simulator's control channel: {fix}"
            ) from None

    def __call__(self, **request) -> dict:
        try:
            self.file.write(json.dumps(request) + "\n")
            self.file.flush()
            reply = json.loads(self.file.readline() or "{}")
        except (OSError, ValueError) as e:
            raise CritterError(f"the simulator's control channel failed: {e}") from None
        if not reply.get("ok"):
            raise CritterError(f"the simulator refused {request}: {reply.get('error', reply)}")
        return reply

    def close(self) -> None:
        self.sock.close()


@dataclass(frozen=True)
class Evaluated:
    """What an evaluation of a learner scores: its reward sensor, maximized or minimized, and
    its γ (for the average return)."""

    sensor: int
    gamma: float
    minimize: bool = False

    @property
    def name(self) -> str:
        return ("minimize " if self.minimize else "") + SENSOR_NAMES[self.sensor]


def evaluated_learners(experiment: Experiment) -> list[Evaluated | None]:
    """Per learner index, what its evaluation scores; None for a horde's prediction demons,
    which have no policy to evaluate."""
    if experiment.horde is None:
        return [Evaluated(s.reward_sensor, s.gamma) for s in experiment.learners]
    from critter.horde import horde_from_json

    horde = horde_from_json(experiment.horde)
    control = [Evaluated(c.sensor, c.gamma, c.goal == "minimize") for c in horde.control]
    return [*control, *([None] * len(horde.prediction))]


def wait_ticks(robot: Robot, ticks: int) -> None:
    start = robot.status().tick
    robot.wait_for(lambda s: s.tick >= start + ticks, 30.0, f"{ticks} ticks",
                   hint=lambda d: d.tick >= start + ticks)  # fmt: skip


def evaluation_rewards(
    robot: Robot,
    log_from: int,
    experiment: Experiment,
    learner: int,
    steps: int,
    reward_sum: float,
) -> np.ndarray | None:
    """r_1..r_n of the evaluation just run: the logged states 1..n−1 give r_1..r_{n−1}; the final
    state is not logged, so r_n is the robot's sum minus the logged ones."""
    info = robot.list_logs().logs[0]
    if info.start > log_from:
        return None
    data = bytearray()
    offset = log_from
    while offset < info.end:
        chunk = robot.read_log(0, offset, min(128, info.end - offset))
        data += bytes(chunk.data)
        offset += len(chunk.data)
        robot.keepalive()
    records = parse_chunks(bytes(data))
    evaluated = np.flatnonzero(records.flags & Flag.EVALUATING)
    if len(evaluated) != steps:
        raise CritterError(
            f"the step log holds {len(evaluated)} records of an evaluation of {steps} steps: "
            "something else drove the robot meanwhile; run the trial again"
        )
    target = evaluated_learners(experiment)[learner]
    if target is None:
        raise CritterError(f"learner {learner} is a prediction demon: it has no policy")
    sensor = target.sensor
    # The firmware's own Q16 rewards, so that the sum is the robot's to the bit (f64 quotients
    # would drift from it by up to 2⁻¹⁶ a step); r_n is then one Q16 reward in [0, 1]. A
    # minimizing demon's reward is the normalized mirrored reading lo + hi − raw.
    raw = records.sensors[evaluated[1:], sensor].astype(np.int64)
    if target.minimize:
        lo, hi = experiment.range_of(sensor)
        raw = lo + hi - raw
    logged = experiment.rewards(raw, sensor)
    last = reward_sum - logged.sum()
    if not -1e-9 <= last <= 1 + 1e-9:
        raise CritterError(
            f"the step log's rewards do not add up to the robot's sum ({reward_sum:.4f}): the "
            "log and the evaluation disagree; run the trial again"
        )
    return np.append(logged, last)


def run_trials(
    robot: Robot,
    learners: list[int],
    checkpoints: list[Path | None],
    steps: int,
    orientations: int,
    trials: int,
    orient: Orient,
    headings: list[float],
    sim: SimControl | None,
    quiet: bool,
    restore: bool = True,
) -> list[dict]:
    experiment = read_experiment(robot)
    results = []
    total = len(checkpoints) * len(learners) * trials * orientations
    # Checkpoints are pushed in turn; the robot's own weights go back when the trials end, so
    # that a later `learn` goes on from what its step log replays to.
    # (A horde's demons have no weights file: its checkpoints are refused below.)
    pushes = restore and experiment.horde is None and any(p is not None for p in checkpoints)
    own = pull_weights(robot)[0] if pushes else None
    spinner = None
    try:
        if orient == Orient.spin:
            spinner = Spinner(robot)
            spinner.survey()
        return _run_trials(
            robot, experiment, results, total, learners, checkpoints, steps, orientations,
            trials, orient, headings, sim, spinner, quiet,
        )  # fmt: skip
    finally:
        if spinner is not None:
            spinner.close()
        if own is not None:
            _restore_weights(robot, own, experiment)


def _restore_weights(robot: Robot, own: Weights, experiment: Experiment) -> None:
    """The robot's own weights back after a trial of checkpoints; if the link fails, they are
    saved, and the one line says how to push them."""
    try:
        robot.stop_to_idle()
        push_weights(robot, own, experiment, Path("the robot's own weights"))
    except CritterError as e:
        keep = Path(f"robot-weights-{int(time.time())}.npz")
        own.save(keep)
        typer.echo(
            f"could not put the robot's own weights back after the trials ({e}): they are in "
            f"{keep}; `critter weights push {keep}` puts them back",
            err=True,
        )


def _run_trials(
    robot, experiment, results, total, learners, checkpoints, steps, orientations, trials,
    orient, headings, sim, spinner, quiet,
) -> list[dict]:  # fmt: skip
    targets = evaluated_learners(experiment)
    # Every checkpoint is read and checked before the first is pushed: a bad last file must not
    # cost the evaluations of the ones before it.
    loaded = {}
    for path in checkpoints:
        if path is not None:
            loaded[path] = Weights.load(path)
            check_same_experiment(loaded[path], experiment, path)
    with progress_bar(quiet) as bar:
        task = bar.add_task("evaluations", total=total)
        for path in checkpoints:
            decisions = robot.learner_status(0).steps
            if path is not None:
                weights = loaded[path]
                push_weights(robot, weights, experiment, path)
                decisions = int(weights.source.get("decisions", 0))
            for k in learners:
                evaluations = []
                for t in range(trials):
                    for heading in headings[:orientations]:
                        wait_ticks(robot, SETTLE_TICKS)
                        start = None
                        if orient == Orient.spin:
                            assert spinner is not None
                            start = spinner.orient(heading).to_json()
                        elif orient == Orient.sim:
                            assert sim is not None
                            sim(op="set_pose", heading_deg=heading)
                            wait_ticks(robot, 10)
                        elif orient == Orient.manual:
                            console = Console(stderr=True)
                            try:
                                console.input(
                                    f"turn the robot to heading {heading:g}° and press Enter "
                                )
                            except EOFError:
                                raise CritterError(
                                    "--orient manual waits for Enter at each heading, and "
                                    "there is no input: run it at a terminal, or use "
                                    "--orient sim (a simulator) or --orient spin"
                                ) from None
                        log_from = robot.list_logs().logs[0].end
                        robot.set_mode(Mode.Evaluate(learner=k, steps=steps))
                        s = robot.wait_for(
                            lambda s: s.mode == ModeKind.Idle,
                            steps / 2 + 60,
                            "the evaluation to finish",
                            poll_s=0.1,
                            hint=lambda d: d.mode == ModeKind.Idle,
                        )
                        reward_sum = s.evaluation_reward_sum_q16 / Q16
                        done = max(s.evaluation_steps_done, 1)
                        rewards = evaluation_rewards(
                            robot, log_from, experiment, k, s.evaluation_steps_done, reward_sum
                        )
                        gamma = targets[k].gamma
                        evaluations.append(
                            {
                                "trial": t,
                                "heading_deg": heading,
                                "steps": s.evaluation_steps_done,
                                "avg_reward": reward_sum / done,
                                "avg_return": None
                                if rewards is None
                                else average_return(rewards, gamma),
                                "start": start,
                            }
                        )
                        bar.advance(task)
                results.append(
                    {
                        "learner": k,
                        "reward_sensor": targets[k].name,
                        "checkpoint": None if path is None else str(path),
                        "decisions": decisions,
                        "evaluations": evaluations,
                        "avg_reward": summary([e["avg_reward"] for e in evaluations]),
                        "avg_return": summary([e["avg_return"] for e in evaluations]),
                    }
                )
    return results


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    learners = sorted({r["learner"] for r in results})
    fig, axes = plt.subplots(1, len(learners), figsize=(3.2 * len(learners), 3), squeeze=False)
    for ax, k in zip(axes[0], learners, strict=True):
        rows = sorted((r for r in results if r["learner"] == k), key=lambda r: r["decisions"])
        x = [r["decisions"] for r in rows]
        y = [r["avg_reward"]["mean"] for r in rows]
        err = np.array(
            [
                [m - r["avg_reward"]["ci95"][0], r["avg_reward"]["ci95"][1] - m]
                for r, m in zip(rows, y, strict=True)
            ]
        ).T
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3)
        ax.set_title(rows[0]["reward_sensor"])
        ax.set_xlabel("decisions learned")
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("average normalized reward")
    fig.suptitle("Learning curves (95% bootstrap CI), as thesis Figure 5.3")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def register(app: typer.Typer) -> None:
    @app.command()
    @command
    def trial(
        learner: Annotated[
            list[str],
            typer.Option(
                help="Learner index, its reward sensor (MagX: the learners that maximize it) or "
                "a control demon's name (maximize MagX, minimize MagX); repeat for several."
            ),
        ],
        steps: Annotated[
            int,
            typer.Option(help="Decisions per evaluation (250 = 25 s).", min=1, max=2**32 - 1),
        ] = 250,
        orientations: Annotated[int, typer.Option(help="Start headings per trial.", min=1)] = 3,
        trials: Annotated[int, typer.Option(help="Trials (groups of orientations).", min=1)] = 10,
        orient: Annotated[
            Orient,
            typer.Option(
                help="sim: set the pose through the simulator's control channel; spin: turn to "
                "each heading (degrees from magnetic north as MagX shows it) with the robot's "
                "own MagX and IrDistance2 (critter.orient); manual: wait for Enter."
            ),
        ] = Orient.manual,
        headings: Annotated[
            str | None,
            typer.Option(
                help="Start headings in degrees, e.g. 0,120,240 (default: evenly spaced)."
            ),
        ] = None,
        sim_control: Annotated[
            str | None,
            typer.Option(help="The simulator's control channel HOST:PORT (--orient sim)."),
        ] = None,
        weights: Annotated[
            list[Path] | None,
            typer.Option(
                help="Weights checkpoints to evaluate in turn (default: the robot's current "
                "weights)."
            ),
        ] = None,
        restore: Annotated[
            bool,
            typer.Option(
                "--restore/--no-restore",
                help="After --weights checkpoints, put the robot's own weights back (default), "
                "or leave the last checkpoint on it (a robot that learns no more).",
            ),
        ] = True,
        plot_path: Annotated[
            Path | None, typer.Option("--plot", help="Write a learning-curve PNG.")
        ] = None,
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """The §5.2.8 evaluation: average normalized reward and average return of each learner's
        greedy policy, with 95% confidence intervals (percentile bootstrap)."""
        if orient == Orient.sim and not sim_control:
            raise CritterError(
                "--orient sim needs --sim-control HOST:PORT (critter-sim --control-port)"
            )
        if headings is None:
            heads = [360.0 * i / orientations for i in range(orientations)]
        else:
            try:
                heads = [float(h) for h in headings.split(",")]
                if not all(math.isfinite(h) for h in heads):
                    raise ValueError("not finite")
            except ValueError:
                raise CritterError(
                    f"--headings {headings!r}: give degrees like 0,120,240"
                ) from None
            if len(heads) < orientations:
                raise CritterError(
                    f"--headings gives {len(heads)} headings for --orientations {orientations}"
                )
        for w in weights or []:
            if not w.is_file():
                raise CritterError(
                    f"weights checkpoint {w} does not exist: `critter weights pull` or "
                    "`critter replay` makes one"
                )
        check_output(plot_path, "--plot", PLOT_SUFFIXES)
        checkpoints: list[Path | None] = list(weights) if weights else [None]
        motion_signals()
        sim = SimControl(sim_control) if orient == Orient.sim else None
        try:
            with connect(link, key, baud) as robot:
                n = robot.status().learners
                targets = evaluated_learners(read_experiment(robot))
                picked = []
                for name in learner:
                    number = name.strip().lstrip("+-")
                    if number.isascii() and number.isdecimal():
                        if not name.strip().isdecimal() or int(name) >= n:
                            raise CritterError(
                                f"--learner {name}: the robot has learners 0..{n - 1}"
                            )
                        picked.append(int(name))
                    else:
                        # A sensor (its maximizing learners), or a demon's name as `critter
                        # bank show` prints it: "maximize MagX", "minimize MagX".
                        goal, _, sensor = name.strip().rpartition(" ")
                        if goal not in ("", "maximize", "minimize"):
                            raise CritterError(
                                f"--learner {name!r}: give an index, a sensor (MagX) or a "
                                "control demon's name (maximize MagX, minimize MagX)"
                            )
                        minimize = goal == "minimize"
                        s = sensor_of(sensor)
                        ks = [
                            k
                            for k, t in enumerate(targets)
                            if t is not None and t.sensor == s and t.minimize == minimize
                        ]
                        if not ks:
                            raise CritterError(
                                f"--learner {name}: no learner "
                                f"{'minimizes' if minimize else 'maximizes'} {sensor}"
                            )
                        picked += ks
                for k in picked:
                    if targets[k] is None:
                        raise CritterError(
                            f"--learner {k}: it is a prediction demon of the robot's horde, "
                            "with no policy to evaluate; `critter bank show` lists the control "
                            "demons"
                        )
                robot.stop_to_idle()
                try:
                    results = run_trials(
                        robot,
                        picked,
                        checkpoints,
                        steps,
                        orientations,
                        trials,
                        orient,
                        heads,
                        sim,
                        as_json,
                        restore,
                    )
                except KeyboardInterrupt:
                    leave_idle(robot)
        finally:
            if sim is not None:
                sim.close()
        if plot_path is not None:
            plot(results, plot_path)
        rec = {
            "ci_method": CI_METHOD,
            "steps": steps,
            "orientations": orientations,
            "trials": trials,
            "orient": orient.value,
            "headings_deg": heads[:orientations],
            "plot": None if plot_path is None else str(plot_path),
            "results": results,
        }
        emit(as_json, rec, lambda: print_trials(rec))


def print_trials(rec: dict) -> None:
    t = Table(
        title=f"trial: {rec['trials']} × {rec['orientations']} evaluations of "
        f"{rec['steps']} steps; 95% CI: {rec['ci_method']}"
    )
    for c in ("learner", "reward", "decisions", "avg reward", "95% CI", "avg return", "95% CI"):
        t.add_column(c, justify="right")

    def fmt(s: dict | None) -> tuple[str, str]:
        if s is None:
            return "n/a", ""
        return f"{s['mean']:.3f}", f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]"

    for r in rec["results"]:
        t.add_row(
            str(r["learner"]),
            r["reward_sensor"],
            str(r["decisions"]),
            *fmt(r["avg_reward"]),
            *fmt(r["avg_return"]),
        )
    Console().print(t)
    if rec["plot"]:
        typer.echo(f"wrote {rec['plot']}")
