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

from critter.cli_common import PLOT_SUFFIXES, check_output, command
from critter.errors import CritterError
from critter.studies.cli import JsonOption, _fail, check_scenario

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
    # [T] transition t starts where t − 1 ended (the trace carries over); False at an
    # episode's first transition and after a gap. None: every transition follows its last.
    follows: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.a)


def transitions(records, experiment) -> Transitions:
    """Every learned transition of the log (episode starts begin, evaluations and faults end
    the runs of transitions, as in the robot's replay)."""
    from critter.experiment import tile_coder
    from critter.replay import transition_records

    coder = tile_coder(experiment)
    start, end, follows = transition_records(records)
    if not len(end):
        raise CritterError("the log holds no learned transition: pull a log of a learning run")
    last = records.last_action.astype(np.uint8)
    phi = np.asarray(coder.encode_batch(records.sensors.astype(np.int64), last), dtype=np.int64)
    return Transitions(
        x=phi[start],
        a=records.action[start].astype(np.int64),
        x_next=phi[end],
        sensors_next=records.sensors[end],
        n_state=int(coder.n_state_features),
        n_actions=int(coder.n_actions),
        follows=follows,
    )


def action_values(theta: np.ndarray, x: np.ndarray, n_state: int, n_actions: int) -> np.ndarray:
    """Q(x, a) = θᵀφ(x, a) for each row of state features x [T, k] -> [T, n_actions]."""
    return np.stack([theta[x + a * n_state].sum(axis=1) for a in range(n_actions)], axis=1)


TRACE_FLOOR = 1e-9  # trace coefficients below this are dropped ((γλ)^j: j ≈ 22 at 0.392)


def lstdq(
    tr: Transitions,
    reward: np.ndarray,
    gamma: float,
    policy_next: np.ndarray,
    lam: float = 0.0,
    policy_now: np.ndarray | None = None,
) -> np.ndarray:
    """θ of the GQ(λ) fixed point for the greedy policy π that takes `policy_next[t]` at
    x_{t+1} and `policy_now[t]` at x_t: Σ_t e_t δ_t = 0 with δ_t = r_{t+1} + γ θᵀφ(x_{t+1},
    π(x_{t+1})) − θᵀφ(x_t, a_t) and e_t = φ(x_t, a_t) + γ λ ρ_t e_{t−1}, ρ_t = 1 if a_t is π's
    action at x_t and 0 otherwise (Greedy-GQ's ρ with b taken as 1, §5.2.7). At λ = 0 this is
    LSTD-Q.

    Only the visited state-action features (those of some (x_t, a_t)) have rows with samples;
    the others keep θ = 0 under the ridge, so the system is solved densely over the visited
    ones alone (about 3,000 on a 100,000-decision run of the thesis coder)."""
    n = tr.n_state * tr.n_actions
    k = tr.x.shape[1]
    t_n = len(tr.a)
    sa = tr.x + (tr.a * tr.n_state)[:, None]  # [T, k]
    sa_next = tr.x_next + (policy_next * tr.n_state)[:, None]
    visited = np.unique(sa)
    m = len(visited)
    compact = np.full(n, -1, dtype=np.int64)
    compact[visited] = np.arange(m)
    row = compact[sa]  # [T, k], all >= 0
    col_next = compact[sa_next]  # -1 where unvisited: its θ is 0, so the term drops
    a_flat = np.zeros(m * m)
    b = np.zeros(m)
    # e_t = Σ_j c_j[t] φ(x_{t−j}, a_{t−j}); c_0 = 1, c_j[t] = c_{j−1}[t−1]·γλρ... written
    # forward: c_j[t] = Π_{i=t−j+1..t} γλρ_i over transitions that follow one another.
    decay = np.zeros(t_n)
    if lam > 0.0:
        if policy_now is None:
            raise ValueError("lstdq with lam > 0 needs policy_now (π at each x_t)")
        follows = tr.follows if tr.follows is not None else np.r_[False, np.ones(t_n - 1, bool)]
        decay = gamma * lam * (tr.a == policy_now) * follows
    coeff = np.ones(t_n)
    j = 0
    while True:
        live = np.nonzero(coeff > TRACE_FLOOR)[0]  # t with a live term of lag j
        if len(live) == 0:
            break
        c = coeff[live]
        src = row[live - j]  # [L, k]: the features φ_{t−j}
        # + c φ_{t−j} φ_tᵀ
        cells = (src[:, :, None] * m + row[live][:, None, :]).reshape(-1)
        a_flat += np.bincount(cells, weights=np.repeat(c, k * k), minlength=m * m)
        # − γ c φ_{t−j} φ'ᵀ over the visited next features
        nxt = col_next[live]
        cells = src[:, :, None] * m + nxt[:, None, :]
        keep = np.broadcast_to(nxt[:, None, :] >= 0, cells.shape)
        weights = np.broadcast_to((-gamma * c)[:, None, None], cells.shape)
        a_flat += np.bincount(cells[keep], weights=weights[keep], minlength=m * m)
        b += np.bincount(src.reshape(-1), weights=np.repeat(c * reward[live], k), minlength=m)
        # lag j + 1 at t: c_j[t − 1] · decay[t]
        j += 1
        nxt_coeff = np.zeros(t_n)
        nxt_coeff[1:] = coeff[:-1] * decay[1:]
        coeff = nxt_coeff
    a_mat = a_flat.reshape(m, m) + RIDGE * np.eye(m)
    theta = np.zeros(n)
    theta[visited] = np.linalg.solve(a_mat, b)
    return theta


@dataclass
class LspiResult:
    theta: np.ndarray
    iterations: int
    converged: bool
    changed: list[int]  # greedy actions that changed at each iteration's sampled states


def lspi(tr: Transitions, reward: np.ndarray, gamma: float, lam: float = 0.0) -> LspiResult:
    """Policy iteration from the all-zero weights' greedy policy (action 0 everywhere, the
    robot's tie rule aside) until the greedy actions at the sampled states repeat; a policy
    that cycles ends early or at `MAX_ITERATIONS` with `converged` false."""
    now = np.zeros(len(reward), dtype=np.int64)
    nxt = np.zeros(len(reward), dtype=np.int64)
    changed: list[int] = []
    theta = np.zeros(tr.n_state * tr.n_actions)
    seen: set[bytes] = set()
    for it in range(1, MAX_ITERATIONS + 1):
        theta = lstdq(tr, reward, gamma, nxt, lam, now)
        new_nxt = np.argmax(action_values(theta, tr.x_next, tr.n_state, tr.n_actions), axis=1)
        new_now = (
            np.argmax(action_values(theta, tr.x, tr.n_state, tr.n_actions), axis=1)
            if lam > 0.0
            else now
        )
        changed.append(int(np.count_nonzero(new_nxt != nxt) + np.count_nonzero(new_now != now)))
        if changed[-1] == 0:
            return LspiResult(theta, it, True, changed)
        key = new_nxt.astype(np.uint8).tobytes() + new_now.astype(np.uint8).tobytes()
        if key in seen:  # a cycle of policies: keep the last one evaluated
            return LspiResult(theta, it, False, changed)
        seen.add(key)
        nxt, now = new_nxt, new_now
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
    levels: str | dict | None = None,
    steps: int = 250,
    orientations: int = 3,
    seeds: tuple[int, ...] = (0, 1, 2),
    lam: float | None = None,
    progress=None,
    headings_deg: list[float] | None = None,
) -> dict:
    """LSPI on the log, each learner's reference policy evaluated in the simulator by the
    offline trial protocol (`logstudy.evaluate_bank`: learning off, `steps` decisions from each
    of `orientations` headings, once per simulator seed), beside the robot's weights under the
    same protocol when `robot` (a weights file) is given. With `levels`, a demo's results.json
    (its path, or its contents already read), each reward is also scored against that run's
    random and oracle levels."""
    from critter.experiment import SENSOR_NAMES
    from critter.logs import read_records
    from critter.studies.logstudy import evaluate_bank
    from critter.weights import Weights

    records, experiment, _ = read_records(log)
    tr = transitions(records, experiment)
    ks = list(range(len(experiment.learners)))
    # The inputs besides the log are checked before the minutes of fits and evaluations.
    robot_weights = None
    if robot is not None:
        w = Weights.load(robot)
        if w.theta.shape[0] != len(ks) or w.experiment.ranges != experiment.ranges:
            raise CritterError(
                f"{robot} holds weights of another experiment than {log}: give the weights "
                "pulled with this log (critter weights pull) or the demo's robot.npz"
            )
        robot_weights = w.theta_f64()
    if isinstance(levels, str):
        data = _levels_file(levels)
        level = levels_of(data, experiment, str(levels))
    elif levels is not None:  # a demo's results, already read
        data = levels
        level = levels_of(levels, experiment, "the demo's results.json")
    else:
        data, level = None, None
    # Scored against a demo's levels, the trials start from the demo's start headings: its
    # oracle and random levels were measured from those.
    if headings_deg is None and isinstance(data, dict):
        demo_heads = data.get("headings_deg")
        if isinstance(demo_heads, list) and len(demo_heads) >= orientations:
            headings_deg = [float(h) for h in demo_heads]
    fits: dict[int, LspiResult] = {}
    for k in ks:
        spec = experiment.learners[k]
        r = np.asarray(
            experiment.rewards(tr.sensors_next[:, spec.reward_sensor], spec.reward_sensor), float
        )
        fits[k] = lspi(tr, r, spec.gamma, spec.lam if lam is None else lam)
        if progress is not None:
            progress("fit", k + 1, len(ks))
    policies = {"lspi": {k: f.theta for k, f in fits.items()}}
    if robot_weights is not None:
        policies["robot"] = {k: robot_weights[k] for k in ks}
    rewards: dict[str, np.ndarray] = {}
    for name, thetas in policies.items():
        pol = LinearPolicies(experiment, thetas)
        runs = []
        for i, s in enumerate(seeds):
            runs.append(
                evaluate_bank(pol, experiment, ks, scenario, steps, orientations, s, headings_deg)
            )
            if progress is not None:
                progress(name, i + 1, len(seeds))
        rewards[name] = np.concatenate(runs, axis=1)  # [learner, evaluation]
    rows = []
    for k in ks:
        row = {
            "learner": k,
            "reward_sensor": SENSOR_NAMES[experiment.learners[k].reward_sensor],
            "gamma": experiment.learners[k].gamma,
            "lambda": experiment.learners[k].lam if lam is None else lam,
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
        "protocol": {
            "steps": steps,
            "orientations": orientations,
            "seeds": list(seeds),
            "headings_deg": None if not headings_deg else list(headings_deg[:orientations]),
        },
        "ridge": RIDGE,
        "rows": rows,
    }


def _levels_file(path: str) -> dict:
    """A demo's results.json, read for its levels (and its start headings)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise CritterError(
            f"--levels {path}: not a demo results.json ({e!r}); give OUT/results.json of "
            "`make demo`"
        ) from None
    return data


def levels_of(data: dict, experiment, name: str) -> dict[int, tuple[float, float]]:
    """(random, oracle) mean rewards per learner of a demo's results."""
    try:
        out = {
            int(entry["learner"]): (
                float(entry["random"]["avg_reward"]["mean"]),
                float(entry["oracle"]["avg_reward"]["mean"]),
            )
            for entry in data["learners"]
        }
    except (ValueError, KeyError, TypeError) as e:
        raise CritterError(
            f"{name}: not a demo results.json with both yardsticks ({e!r}); give "
            "OUT/results.json of a whole `make demo` run"
        ) from None
    if sorted(out) != list(range(len(experiment.learners))):
        raise CritterError(
            f"{name} has learners {sorted(out)}, the log has "
            f"{len(experiment.learners)}: give the results.json of the run that wrote the log"
        )
    return out


def _demo_run(out: Path) -> dict:
    """The results of a whole `make demo` run in `out`, with its log and weights."""
    try:
        data = json.loads((out / "results.json").read_text(encoding="utf-8"))
        data["config"]["scenario"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CritterError(
            f"{out} is a directory but not a `make demo` OUT ({e!r}): give a demo's output "
            "directory or a step log"
        ) from None
    if data.get("partial") or data.get("failed"):
        raise CritterError(f"{out} holds a partial or failed demo run: run `make demo` whole first")
    for name in ("log.parquet", "robot.npz"):
        if not (out / name).is_file():
            raise CritterError(f"{out} has no {name}: the demo's pull did not finish; run it again")
    return data


def attach_to_demo(out: Path, demo: dict, result: dict) -> dict:
    """Adds the reference to each learner of the demo's results.json and writes its report
    again (critter.demo.report)."""
    from critter.demo import report

    by_learner = {r["learner"]: r for r in result["rows"]}
    for lr in demo["learners"]:
        r = by_learner.get(lr["learner"])
        if r is None:
            continue
        lr["reference"] = {
            "lambda": r["lambda"],
            "iterations": r["iterations"],
            "converged": r["converged"],
            "avg_reward": r["lspi"]["avg_reward"],
            "score": r["lspi"].get("score"),
            "robot_avg_reward": r["robot"]["avg_reward"] if "robot" in r else None,
            "robot_score": r["robot"].get("score") if "robot" in r else None,
        }
    demo["reference"] = {
        "protocol": result["protocol"],
        "transitions": result["transitions"],
        "ridge": result["ridge"],
        "plot": result.get("plot"),
    }
    (out / "results.json").write_text(json.dumps(demo, indent=1) + "\n", encoding="utf-8")
    return report.write(demo, out)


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
        label = {"lspi": "fixed point (LSPI)", "robot": "robot's weights"}.get(s, s)
        ax.bar(x + (j - (len(present) - 1) / 2) * width, vals, width, color=c, label=label)
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("average normalized reward")
    ax.set_ylim(0, 1)
    ax.set_title(f"{result['scenario']}: {result['transitions']:,} logged transitions")
    ax.legend(fontsize=8, ncol=len(present), loc="upper center", bbox_to_anchor=(0.5, -0.35))
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def register(app) -> None:
    """Adds `critter reference` to the host tool."""

    @app.command("reference")
    @command
    def reference_command(
        log: Annotated[
            Path,
            typer.Argument(
                help="A step log of the simulator (critter logs pull), or a `make demo` OUT "
                "directory: its log, robot weights, yardsticks and scenario, and the reference "
                "goes into its results.json and report."
            ),
        ],
        scenario: Annotated[
            str | None,
            typer.Option(
                help="The simulator scenario the log ran in. Default: the demo's, or lab.",
                show_default=False,
            ),
        ] = None,
        robot: Annotated[
            Path | None,
            typer.Option(help="The robot's weights at the log's end (the demo's robot.npz)."),
        ] = None,
        levels: Annotated[
            Path | None,
            typer.Option(help="A demo's results.json: score against its random and oracle."),
        ] = None,
        steps: Annotated[
            int | None,
            typer.Option(
                help="Decisions per evaluation. Default: the demo's, or 250 (§5.2.8).",
                show_default=False,
            ),
        ] = None,
        orientations: Annotated[
            int | None,
            typer.Option(
                help="Start headings per seed. Default: the demo's, or 3.", show_default=False
            ),
        ] = None,
        seeds: Annotated[int, typer.Option(help="Simulator seeds 0..N-1 of the evaluations.")] = 3,
        lam: Annotated[
            float | None,
            typer.Option(
                "--lambda",
                help="λ of the fixed point. Default: each learner's own (the robot's).",
                show_default=False,
            ),
        ] = None,
        plot_path: Annotated[
            Path | None, typer.Option("--plot", help="Write a PNG of the results.")
        ] = None,
        out: Annotated[Path | None, typer.Option(help="Write the results as JSON here.")] = None,
        as_json: JsonOption = False,
    ) -> None:
        """The least-squares reference of a learning run: per learner, LSPI to the exact
        Greedy-GQ(λ) fixed point on the robot's features and the log's transitions, its greedy
        policy evaluated in the simulator beside the robot's weights. Tells whether a learner
        that misses the bar was held back by what it sees or by its own course."""
        from rich.console import Console
        from rich.progress import Progress
        from rich.table import Table

        from critter.runner import LazyProgress

        try:
            if any(v is not None and v < 1 for v in (steps, orientations, seeds)):
                raise CritterError("--steps, --orientations and --seeds must be at least 1")
            if lam is not None and not 0.0 <= lam <= 1.0:
                raise CritterError(f"--lambda {lam} is outside [0, 1]")
            demo = None
            if log.is_dir():
                demo = _demo_run(log)
                log, robot = log / "log.parquet", robot or log / "robot.npz"
                from critter.demo.report import SCENARIO_FILE

                saved = log.parent / SCENARIO_FILE  # the world the run read, if saved
                scenario = scenario or (str(saved) if saved.is_file() else None)
                scenario = scenario or demo["config"]["scenario"]
                demo_steps = demo["config"].get("steps")
                # a QUICK demo's sizes unless told otherwise (`make demo QUICK=1 REFERENCE=1`)
                steps = demo_steps if steps is None else steps
                if orientations is None:
                    orientations = demo["config"].get("orientations")
                if steps != demo_steps:
                    raise CritterError(
                        f"--steps {steps} differs from the demo's {demo_steps}: its random and "
                        f"oracle levels are for {demo_steps}-decision evaluations; give --steps "
                        f"{demo_steps}, or give {log} to evaluate apart from the "
                        "demo"
                    )
                if plot_path is None:
                    plot_path = log.parent / "reference.png"
            if not log.is_file():
                raise CritterError(
                    f"{log} is not a file: give a pulled step log or a `make demo` OUT directory"
                )
            steps = 250 if steps is None else steps
            orientations = 3 if not isinstance(orientations, int) else orientations
            scenario = scenario or "lab"
            check_scenario(scenario)
            check_output(out, "--out")
            check_output(plot_path, "--plot", PLOT_SUFFIXES)
            bar = Progress(transient=True, disable=as_json)
            with LazyProgress(bar) as lazy:
                tasks: dict[str, int] = {}

                def progress(name: str, done: int, total: int) -> None:
                    lazy.start()
                    if name not in tasks:
                        label = {"fit": "LSPI fits", "lspi": "reference trials"}.get(
                            name, f"{name} trials"
                        )
                        tasks[name] = bar.add_task(label, total=total)
                    bar.update(tasks[name], completed=done)

                # The demo's own yardsticks unless --levels names others (the trials then
                # start from their run's start headings: `reference`).
                level = str(levels) if levels else demo
                result = reference(
                    str(log),
                    scenario,
                    robot=str(robot) if robot else None,
                    levels=level,
                    steps=steps,
                    orientations=orientations,
                    seeds=tuple(range(seeds)),
                    lam=lam,
                    progress=progress,
                )
            if plot_path is not None:
                result["plot"] = plot(result, plot_path)
            if out is not None:
                out.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
            if demo is not None:
                report_paths = attach_to_demo(log.parent, demo, result)
        except CritterError as e:
            raise _fail(str(e)) from None
        if as_json:
            typer.echo(json.dumps(result))
            return
        if demo is not None:
            typer.echo(f"report: {report_paths['md']} and {report_paths['html']}")
        scored = levels is not None or demo is not None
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
