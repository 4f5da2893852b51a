"""The least-squares reference of a learning run: LSPI on the log's own transitions.

Greedy-GQ(λ) (thesis §5.2.7) seeks the greedy policy's action values that solve the projected
Bellman optimality equation over the behaviour's state-action distribution. At λ = 0 that
fixed point is what least-squares policy iteration (LSPI, Lagoudakis & Parr 2003) computes in
closed form from the same samples: LSTD-Q evaluates the current greedy policy π,

    A θ = b,   A = Σ_t φ(x_t, a_t) (φ(x_t, a_t) − γ φ(x_{t+1}, π(x_{t+1})))ᵀ,
               b = Σ_t φ(x_t, a_t) r_{t+1},

and the policy is made greedy in the new θ, until no next state's greedy action changes. The
features are the robot's: the thesis tile coder over the logged readings, one block of state
features per action, as the firmware codes them; the rewards are the firmware's normalized
readings. So for one run the reference answers a single question: with these features and this
experience, does the greedy policy of the exact fixed point reach the bar? If it does, a
learner that falls short of it was held back by its own course (step sizes, the λ-return, the
finite run), not by what it sees; if it does not, the shortfall comes from the features and the
data, and no learner on them would do better by much.

`A` is singular where a feature was never visited: those features keep θ = 0 (as the robot's
start), and a ridge of `RIDGE` (against visit counts in the hundreds to thousands) keeps the
rest well posed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from critter.errors import CritterError
from critter.studies.cli import JsonOption, _fail

RIDGE = 1e-3
MAX_ITERATIONS = 30


@dataclass
class Transitions:
    """The learned transitions of a log, as state-feature indices and actions."""

    x: np.ndarray  # [T, k] active state features of x_t
    a: np.ndarray  # [T] action taken at x_t
    x_next: np.ndarray  # [T, k] active state features of x_{t+1}
    sensors_next: np.ndarray  # [T, 46] raw readings of x_{t+1} (the rewards' source)
    n_state: int  # state features per action block
    n_actions: int


def transitions(records, experiment) -> Transitions:
    """Every learned transition of the log (episode starts begin, evaluations and faults end
    the runs of transitions, as in the robot's replay)."""
    from critter.experiment import tile_coder
    from critter.replay import decisions

    coder = tile_coder(experiment)
    start_of = []
    end_of = []
    prev = -1
    for d in decisions(records):
        if not d.start:
            start_of.append(prev)
            end_of.append(d.i)
        prev = d.i
    if not end_of:
        raise CritterError("the log holds no learned transition: pull a log of a learning run")
    start = np.asarray(start_of)
    end = np.asarray(end_of)
    last = records.last_action.astype(np.uint8)
    phi = np.asarray(coder.encode_batch(records.sensors.astype(np.int64), last), dtype=np.int64)
    return Transitions(
        x=phi[start],
        a=records.action[start].astype(np.int64),
        x_next=phi[end],
        sensors_next=records.sensors[end],
        n_state=int(coder.n_state_features),
        n_actions=int(coder.n_actions),
    )


def action_values(theta: np.ndarray, x: np.ndarray, n_state: int, n_actions: int) -> np.ndarray:
    """Q(x, a) = θᵀφ(x, a) for each row of state features x [T, k] -> [T, n_actions]."""
    return np.stack([theta[x + a * n_state].sum(axis=1) for a in range(n_actions)], axis=1)


def lstdq(tr: Transitions, reward: np.ndarray, gamma: float, policy_next: np.ndarray) -> np.ndarray:
    """θ of LSTD-Q for the policy that takes `policy_next[t]` at x_{t+1}.

    Only the visited state-action features (those of some (x_t, a_t)) have rows with samples;
    the others keep θ = 0 under the ridge, so the system is solved densely over the visited
    ones alone (about 3,000 on a 100,000-decision run of the thesis coder)."""
    n = tr.n_state * tr.n_actions
    k = tr.x.shape[1]
    sa = tr.x + (tr.a * tr.n_state)[:, None]  # [T, k]
    sa_next = tr.x_next + (policy_next * tr.n_state)[:, None]
    visited = np.unique(sa)
    m = len(visited)
    compact = np.full(n, -1, dtype=np.int64)
    compact[visited] = np.arange(m)
    row = compact[sa]  # [T, k], all >= 0
    col_next = compact[sa_next]  # -1 where unvisited: its θ is 0, so the term drops
    a_flat = np.zeros(m * m)
    # + φ_t φ_tᵀ
    np.add.at(a_flat, (row[:, :, None] * m + row[:, None, :]).reshape(-1), 1.0)
    # − γ φ_t φ'ᵀ over the visited next features
    pair = row[:, :, None] * m + col_next[:, None, :]
    keep = np.broadcast_to(col_next[:, None, :] >= 0, pair.shape)
    np.add.at(a_flat, pair[keep], -gamma)
    a_mat = a_flat.reshape(m, m) + RIDGE * np.eye(m)
    b = np.bincount(row.reshape(-1), weights=np.repeat(reward, k), minlength=m)
    theta = np.zeros(n)
    theta[visited] = np.linalg.solve(a_mat, b)
    return theta


@dataclass
class LspiResult:
    theta: np.ndarray
    iterations: int
    converged: bool
    changed: list[int]  # greedy actions that changed at each iteration's next states


def lspi(tr: Transitions, reward: np.ndarray, gamma: float) -> LspiResult:
    """Policy iteration from the all-zero weights' greedy policy (action 0 everywhere, the
    robot's tie rule aside) until the greedy actions at the sampled next states repeat; a
    policy that cycles ends at `MAX_ITERATIONS` with `converged` false."""
    policy = np.zeros(len(reward), dtype=np.int64)
    changed: list[int] = []
    theta = np.zeros(tr.n_state * tr.n_actions)
    seen: set[bytes] = set()
    for it in range(1, MAX_ITERATIONS + 1):
        theta = lstdq(tr, reward, gamma, policy)
        new = np.argmax(action_values(theta, tr.x_next, tr.n_state, tr.n_actions), axis=1)
        changed.append(int(np.count_nonzero(new != policy)))
        if changed[-1] == 0:
            return LspiResult(theta, it, True, changed)
        key = new.astype(np.uint8).tobytes()
        if key in seen:  # a cycle of policies: keep the last one evaluated
            return LspiResult(theta, it, False, changed)
        seen.add(key)
        policy = new
    return LspiResult(theta, MAX_ITERATIONS, False, changed)


class LinearPolicies:
    """Greedy policies of given weights on the thesis coder, with the replay bank's
    `greedy_action_at` (so `logstudy.evaluate_bank` evaluates them)."""

    def __init__(self, experiment, thetas: dict[int, np.ndarray]):
        from critter.experiment import tile_coder

        self.coder = tile_coder(experiment)
        self.thetas = thetas
        self.n_state = int(self.coder.n_state_features)
        self.n_actions = int(self.coder.n_actions)

    def greedy_action_at(self, k: int, reading, last: int) -> int:
        x = np.asarray(self.coder.encode(np.asarray(reading, np.int64), int(last)))
        q = action_values(self.thetas[k], x[None, :], self.n_state, self.n_actions)[0]
        return int(np.argmax(q))


def reference(
    log: str,
    scenario: str,
    *,
    robot: str | None = None,
    levels: str | None = None,
    steps: int = 250,
    orientations: int = 3,
    seeds: tuple[int, ...] = (0, 1, 2),
    progress=None,
) -> dict:
    """LSPI on the log, each learner's reference policy evaluated in the simulator by the
    offline trial protocol (`logstudy.evaluate_bank`: learning off, `steps` decisions from each
    of `orientations` headings, once per simulator seed), beside the robot's weights under the
    same protocol when `robot` (a weights file) is given. With `levels`, a demo's results.json,
    each reward is also scored against that run's random and oracle levels."""
    from critter.experiment import SENSOR_NAMES
    from critter.logs import read_records
    from critter.studies.logstudy import evaluate_bank
    from critter.weights import Weights

    records, experiment, _ = read_records(log)
    tr = transitions(records, experiment)
    ks = list(range(len(experiment.learners)))
    fits: dict[int, LspiResult] = {}
    for k in ks:
        spec = experiment.learners[k]
        r = np.asarray(
            experiment.rewards(tr.sensors_next[:, spec.reward_sensor], spec.reward_sensor), float
        )
        fits[k] = lspi(tr, r, spec.gamma)
        if progress is not None:
            progress("fit", k + 1, len(ks))
    policies = {"lspi": {k: f.theta for k, f in fits.items()}}
    if robot is not None:
        w = Weights.load(robot)
        if w.theta.shape[0] != len(ks) or w.experiment.ranges != experiment.ranges:
            raise CritterError(
                f"{robot} holds weights of another experiment than {log}: give the weights "
                "pulled with this log (critter weights pull) or the demo's robot.npz"
            )
        theta = w.theta_f64()
        policies["robot"] = {k: theta[k] for k in ks}
    rewards: dict[str, np.ndarray] = {}
    for name, thetas in policies.items():
        pol = LinearPolicies(experiment, thetas)
        runs = []
        for i, s in enumerate(seeds):
            runs.append(evaluate_bank(pol, experiment, ks, scenario, steps, orientations, s))
            if progress is not None:
                progress(name, i + 1, len(seeds))
        rewards[name] = np.concatenate(runs, axis=1)  # [learner, evaluation]
    level = _levels(levels, experiment) if levels else None
    rows = []
    for k in ks:
        row = {
            "learner": k,
            "reward_sensor": SENSOR_NAMES[experiment.learners[k].reward_sensor],
            "iterations": fits[k].iterations,
            "converged": fits[k].converged,
            "changed": fits[k].changed,
        }
        for name, r in rewards.items():
            row[name] = {"avg_reward": float(r[k].mean()), "evaluations": r[k].tolist()}
            if level is not None:
                lo, hi = level[k]
                row[name]["score"] = float((r[k].mean() - lo) / (hi - lo)) if hi > lo else None
        if level is not None:
            row["random"], row["oracle"] = level[k]
        rows.append(row)
    return {
        "log": str(log),
        "scenario": scenario,
        "transitions": len(tr.a),
        "protocol": {"steps": steps, "orientations": orientations, "seeds": list(seeds)},
        "ridge": RIDGE,
        "rows": rows,
    }


def _levels(path: str, experiment) -> dict[int, tuple[float, float]]:
    """(random, oracle) mean rewards per learner from a demo's results.json."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        out = {
            int(entry["learner"]): (
                float(entry["random"]["avg_reward"]["mean"]),
                float(entry["oracle"]["avg_reward"]["mean"]),
            )
            for entry in data["learners"]
        }
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CritterError(
            f"--levels {path}: not a demo results.json ({e!r}); give OUT/results.json of "
            "`make demo`"
        ) from None
    if sorted(out) != list(range(len(experiment.learners))):
        raise CritterError(
            f"--levels {path} has learners {sorted(out)}, the log has "
            f"{len(experiment.learners)}: give the results.json of the run that wrote the log"
        )
    return out


def plot(result: dict, path) -> str:
    """Average reward per learner: the reference policy, the robot's, and the run's levels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    names = [r["reward_sensor"] for r in rows]
    x = np.arange(len(rows))
    series = [
        ("random", "#bbbbbb"),
        ("robot", "#1f77b4"),
        ("lspi", "#ff7f0e"),
        ("oracle", "#2ca02c"),
    ]
    present = [(s, c) for s, c in series if s in rows[0]]
    width = 0.8 / len(present)
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(rows)), 3.6))
    for j, (s, c) in enumerate(present):
        vals = [r[s]["avg_reward"] if isinstance(r[s], dict) else r[s] for r in rows]
        label = {"lspi": "LSPI reference", "robot": "robot's weights"}.get(s, s)
        ax.bar(x + (j - (len(present) - 1) / 2) * width, vals, width, color=c, label=label)
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("average normalized reward")
    ax.set_ylim(0, 1)
    ax.set_title(f"{result['scenario']}: {result['transitions']:,} logged transitions")
    ax.legend(fontsize=8, ncol=len(present), loc="upper center", bbox_to_anchor=(0.5, -0.35))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def register(app) -> None:
    """Adds `critter reference` to the host tool."""

    @app.command("reference")
    def reference_command(
        log: Annotated[
            Path, typer.Argument(help="A step log of the simulator (critter logs pull).")
        ],
        scenario: Annotated[
            str, typer.Option(help="The simulator scenario the log ran in.")
        ] = "lab",
        robot: Annotated[
            Path | None,
            typer.Option(help="The robot's weights at the log's end (the demo's robot.npz)."),
        ] = None,
        levels: Annotated[
            Path | None,
            typer.Option(help="A demo's results.json: score against its random and oracle."),
        ] = None,
        steps: Annotated[int, typer.Option(help="Decisions per evaluation (§5.2.8: 250).")] = 250,
        orientations: Annotated[int, typer.Option(help="Start headings per seed.")] = 3,
        seeds: Annotated[int, typer.Option(help="Simulator seeds 0..N-1 of the evaluations.")] = 3,
        plot_path: Annotated[
            Path | None, typer.Option("--plot", help="Write a PNG of the results.")
        ] = None,
        out: Annotated[Path | None, typer.Option(help="Write the results as JSON here.")] = None,
        as_json: JsonOption = False,
    ) -> None:
        """The least-squares reference of a learning run: LSPI (the exact Greedy-GQ(0) fixed
        point on the robot's features and the log's transitions) per learner, its greedy
        policy evaluated in the simulator beside the robot's weights. Says whether a learner
        that misses the bar was held back by its features and data or by its own course."""
        from rich.console import Console
        from rich.progress import Progress
        from rich.table import Table

        try:
            if steps < 1 or orientations < 1 or seeds < 1:
                raise CritterError("--steps, --orientations and --seeds must be at least 1")
            if not log.is_file():
                raise CritterError(f"{log} is not a file: give a pulled step log")
            from critter_sim.scenario import load_scenario

            try:
                load_scenario(scenario)
            except (OSError, ValueError, KeyError) as e:
                raise CritterError(f"--scenario {scenario!r} does not load ({e})") from None
            with Progress(transient=True, disable=as_json) as bar:
                tasks: dict[str, int] = {}

                def progress(name: str, done: int, total: int) -> None:
                    if name not in tasks:
                        label = {"fit": "LSPI fits", "lspi": "reference trials"}.get(
                            name, f"{name} trials"
                        )
                        tasks[name] = bar.add_task(label, total=total)
                    bar.update(tasks[name], completed=done)

                result = reference(
                    str(log),
                    scenario,
                    robot=str(robot) if robot else None,
                    levels=str(levels) if levels else None,
                    steps=steps,
                    orientations=orientations,
                    seeds=tuple(range(seeds)),
                    progress=progress,
                )
            if plot_path is not None:
                result["plot"] = plot(result, plot_path)
            if out is not None:
                out.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
        except CritterError as e:
            raise _fail(str(e)) from None
        if as_json:
            typer.echo(json.dumps(result))
            return
        scored = levels is not None
        table = Table(title=f"critter reference {log} ({result['transitions']:,} transitions)")
        for name in ["learner", "reward", "LSPI iterations", "LSPI reward"]:
            table.add_column(name)
        if robot is not None:
            table.add_column("robot's reward")
        if scored:
            table.add_column("LSPI score")
            if robot is not None:
                table.add_column("robot's score")
        for r in result["rows"]:
            cells = [
                str(r["learner"]),
                r["reward_sensor"],
                f"{r['iterations']}" + ("" if r["converged"] else " (no fixed policy)"),
                f"{r['lspi']['avg_reward']:.3f}",
            ]
            if robot is not None:
                cells.append(f"{r['robot']['avg_reward']:.3f}")
            if scored:
                for name in ("lspi", "robot") if robot is not None else ("lspi",):
                    s = r[name].get("score")
                    cells.append("n/a" if s is None else f"{s:.2f}")
            table.add_row(*cells)
        Console().print(table)
