"""`critter mdp`: the thesis domains and their exact answers on the command line."""

from __future__ import annotations

import enum
import json
import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from critter.cli_common import PLOT_SUFFIXES, check_output, command
from critter.mdp import domains
from critter.mdp.errors import MdpInputError
from critter.mdp.exact import FiniteMdp, state_action_distribution, td_fixed_point

app = typer.Typer(
    help=(
        "The thesis domains (random walk §4.2, gridworld §6.1, Baird's counterexample §2.7) and "
        "their exact answers: the behaviour's state-action distribution and the TD fixed point "
        "of §3.3. Policies are action probabilities, the same in every state."
    ),
    no_args_is_help=True,
)


class Domain(enum.StrEnum):
    randomwalk = "randomwalk"
    gridworld = "gridworld"
    baird = "baird"


class Weighting(enum.StrEnum):
    behaviour = "behaviour"
    target = "target"


POLICY_HELP = (
    "Action probabilities, comma separated, summing to 1, in the domain's action order: "
    "randomwalk LEFT,RIGHT (or just P(RIGHT), e.g. 0.8), gridworld DOWN,UP,LEFT,RIGHT, "
    "baird DASHED,SOLID (or just P(SOLID)). Default: the thesis's policy for the domain."
)
DomainOption = Annotated[Domain, typer.Option(help="Which thesis domain.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object for scripts.")]


def parse_policy(mdp: FiniteMdp, text: str | None, role: str) -> np.ndarray:
    """Per-action probabilities from the command line; a typed error names the fix."""
    if text is None:
        return domains.THESIS_POLICIES[mdp.name][role].copy()
    option = f"--{role}"
    example = ",".join(f"{p:g}" for p in domains.THESIS_POLICIES[mdp.name][role])
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        raise MdpInputError(
            f"{option} {text!r} is not a list of numbers; give probabilities like {example}"
        ) from None
    if mdp.n_actions == 2 and len(values) == 1:
        values = [1.0 - values[0], values[0]]
    if len(values) != mdp.n_actions:
        raise MdpInputError(
            f"{option} has {len(values)} probabilities but {mdp.name} has {mdp.n_actions} "
            f"actions ({', '.join(mdp.actions)}); give {mdp.n_actions}, e.g. {example}"
        )
    p = np.array(values)
    if not np.all(np.isfinite(p)) or (p < 0).any() or (p > 1).any():
        raise MdpInputError(f"{option} {text!r}: each probability must lie in [0, 1]")
    if abs(p.sum() - 1.0) > 1e-6:
        raise MdpInputError(
            f"{option} {text!r} sums to {p.sum():.6g}; make the probabilities sum to 1, "
            f"e.g. {example}"
        )
    return p / p.sum()


def check_lambda(lam: float) -> float:
    if not 0.0 <= lam <= 1.0:
        raise MdpInputError(f"--lambda {lam:g} is outside [0, 1]; give λ between 0 and 1")
    return lam


def check_seed(seed: int) -> int:
    if not 0 <= seed < 2**64:
        raise MdpInputError(f"--seed {seed}: give a whole number from 0 to 2^64 - 1")
    return seed


def check_step(name: str, value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise MdpInputError(f"--{name} {value:g}: give a finite step size of at least 0")
    return value


def fail(err: Exception) -> typer.Exit:
    typer.echo(f"error: {err}", err=True)
    return typer.Exit(code=2)


def live_states(mdp: FiniteMdp) -> list[int]:
    return [s for s in range(mdp.n_states) if not mdp.terminal[s]]


def state_label(mdp: FiniteMdp, s: int) -> str:
    return mdp.state_names[s] if mdp.state_names else str(s)


@app.command()
@command
def distribution(
    domain: DomainOption = Domain.randomwalk,
    behaviour: Annotated[str | None, typer.Option(help=POLICY_HELP)] = None,
    as_json: JsonOption = False,
) -> None:
    """The behaviour's state-action distribution d_b(s,a) (thesis §4.5 table, Figure 6.5).

    Units: the fraction of all time steps spent in (s,a); the values sum to 1 over the
    non-terminal states. Episodic tasks: expected visits per episode from the start state,
    normalized. Continuing tasks (baird): the stationary distribution.
    """
    try:
        mdp = domains.domain(domain.value)
        b = parse_policy(mdp, behaviour, "behaviour")
        d = state_action_distribution(mdp, mdp.policy(b))
    except MdpInputError as err:
        raise fail(err) from None
    states = live_states(mdp)
    if as_json:
        out = {
            "domain": mdp.name,
            "behaviour": _policy_json(mdp, b),
            "states": [state_label(mdp, s) for s in states],
            "distribution": {a: d[states, i].tolist() for i, a in enumerate(mdp.actions)},
        }
        typer.echo(json.dumps(out))
        return
    typer.echo(f"{mdp.name}: d_b(s,a), fraction of time steps; behaviour {_policy_text(mdp, b)}")
    if mdp.name == "gridworld":
        g = domains.GRID_SIZE
        grid = d.sum(axis=1).reshape(g, g)
        typer.echo("state distribution (row 0 = top), summed over actions:")
        for row in grid:
            typer.echo(" ".join(f"{v:.4f}" for v in row))
        typer.echo("per action: " + ", ".join(f"{a} {d[:, i].sum():.4f}" for i, a in
                                             enumerate(mdp.actions)))  # fmt: skip
        return
    names = [state_label(mdp, s) for s in states]
    width = max(8, *(len(n) for n in names))
    typer.echo(" " * 8 + "".join(f"{n:>{width}}" for n in names))
    for i, a in enumerate(mdp.actions):
        typer.echo(f"{a:<8}" + "".join(f"{d[s, i]:>{width}.4f}" for s in states))


@app.command("fixed-point")
@command
def fixed_point(
    domain: DomainOption = Domain.gridworld,
    behaviour: Annotated[str | None, typer.Option(help=POLICY_HELP)] = None,
    target: Annotated[str | None, typer.Option(help=POLICY_HELP)] = None,
    lam: Annotated[
        float, typer.Option("--lambda", help="Trace decay λ in [0, 1] (dimensionless).")
    ] = 0.0,
    weighting: Annotated[
        Weighting,
        typer.Option(
            "--distribution",
            help="Weight the projection by the behaviour's distribution (what GQ(λ) learns) "
            "or by the target's own (what TD(λ) with importance sampling learns).",
        ),
    ] = Weighting.behaviour,
    as_json: JsonOption = False,
) -> None:
    """The λ-weighted TD fixed point θ* of thesis §3.3 (eq. 3.9–3.10).

    θ* = −A⁻¹x with A = Φᵀ D (I − γλP_π)⁻¹ (γP_π − I) Φ and x = Φᵀ D (I − γλP_π)⁻¹ R. θ is
    printed per action, then per feature; Q_θ(s,a) = θᵀφ(s,a) is in reward units (an expected
    return; γ is the domain's: 1 for randomwalk and gridworld, 0.99 for baird). If the features
    are dependent (gridworld, baird) the fixed point reported is the one a learner started at
    θ = 0 (baird: at the book's (1,1,1,1,1,1,10,1)) converges to.
    """
    try:
        lam = check_lambda(lam)
        mdp = domains.domain(domain.value)
        b = parse_policy(mdp, behaviour, "behaviour")
        pi = parse_policy(mdp, target, "target")
        if weighting is Weighting.behaviour:
            d = state_action_distribution(mdp, mdp.policy(b))
        else:
            # TD(λ)-IS follows π after the behaviour's first action (c_0 = 1).
            d = state_action_distribution(mdp, mdp.policy(pi), start_policy=mdp.policy(b))
        theta_0 = domains.BAIRD_THETA_0 if mdp.name == "baird" else None
        fp = td_fixed_point(mdp, mdp.policy(pi), d, lam, theta_0=theta_0)
    except MdpInputError as err:
        raise fail(err) from None
    per_action = fp.theta.reshape(mdp.n_actions, -1)
    if as_json:
        out = {
            "domain": mdp.name,
            "behaviour": _policy_json(mdp, b),
            "target": _policy_json(mdp, pi),
            "lambda": lam,
            "gamma": mdp.gamma,
            "distribution": weighting.value,
            "features_per_action": list(mdp.feature_names or range(per_action.shape[1])),
            "theta": {a: per_action[i].tolist() for i, a in enumerate(mdp.actions)},
            "rank": fp.rank,
            "n_features": mdp.n_features,
            "unique": fp.unique,
        }
        typer.echo(json.dumps(out))
        return
    typer.echo(
        f"{mdp.name}: θ* for target {_policy_text(mdp, pi)}, weighted by the {weighting.value} "
        f"distribution (behaviour {_policy_text(mdp, b)}), λ = {lam:g}, γ = {mdp.gamma:g}"
    )
    if not fp.unique:
        typer.echo(
            f"A has rank {fp.rank} of {mdp.n_features}: the features are dependent; this is the "
            "fixed point in the span of the features from the learners' start"
        )
    for i, a in enumerate(mdp.actions):
        typer.echo(f"{a:<7}" + " ".join(f"{_tidy(v):+.4f}" for v in per_action[i]))


def _policy_text(mdp: FiniteMdp, p: np.ndarray) -> str:
    return "(" + ", ".join(f"{a} {v:g}" for a, v in zip(mdp.actions, p, strict=True)) + ")"


def _number(value: float) -> float | None:
    """A float for JSON; None for an f64 weight that overflowed (JSON has no inf or nan)."""
    value = float(value)
    return value if np.isfinite(value) else None


def _tidy(value: float) -> float:
    """Round-off below the printed precision shows as 0, not as -0.0000."""
    return 0.0 if abs(value) < 5e-5 else float(value)


def _signed(value: float | None) -> str:
    if value is None:
        return "overflowed"
    return f"{value:+.4g}" if abs(value) >= 1e4 else f"{value:+.4f}"


def _policy_json(mdp: FiniteMdp, p: np.ndarray) -> dict[str, float]:
    # Rounded so that 1 - 0.8 prints as 0.2; the computation used the unrounded values.
    return {a: round(float(v), 12) for a, v in zip(mdp.actions, p, strict=True)}


class Scalar(enum.StrEnum):
    f64 = "f64"
    fixed = "fixed"


class Kind(enum.StrEnum):
    gq = "gq"
    td_is = "td_is"
    off_policy_td = "off_policy_td"


ScalarOption = Annotated[
    Scalar, typer.Option(help="The learner's arithmetic: f64 (reference) or fixed (the robot's).")
]


def check_positive(name: str, value: int) -> int:
    if value < 1:
        raise MdpInputError(f"--{name} is {value}; give a whole number of at least 1")
    return value


@app.command("figure-4-2")
@command
def figure_4_2_command(
    out: Annotated[Path, typer.Option(help="Where to write the PNG.")] = Path("fig42.png"),
    runs: Annotated[int, typer.Option(help="Independent seeded runs to average.")] = 100,
    steps: Annotated[
        int, typer.Option(help="Time steps per run (every transition, across episodes).")
    ] = 2000,
    scalar: ScalarOption = Scalar.f64,
    seed: Annotated[int, typer.Option(help="Seed of the sampled experience.")] = 0,
    as_json: JsonOption = False,
) -> None:
    """Thesis Figure 4.2: Expected Sarsa(λ) (GQ(λ), α_w = 0) learning curves, random walk B50-T50.

    α = 1, θ₀ = 0.5, λ ∈ {0, .25, .5, .75, .9}, run by the Rust learners. The curve is the RMSE
    of eq. 4.2 (reward units: probability of a right exit) averaged over runs and over bins of
    10 steps; the convergence time is the first step count below 0.005 (1% of θ₀).
    """
    from critter.mdp import experiments, figures

    try:
        check_positive("runs", runs)
        check_positive("steps", steps)
        if steps < 10:
            raise MdpInputError(f"--steps {steps}: give at least 10 (one bin of the curve)")
        check_seed(seed)
        check_output(out, "--out", PLOT_SUFFIXES)
        curves = experiments.figure_4_2(runs=runs, steps=steps, scalar=scalar.value, seed=seed)
    except MdpInputError as err:
        raise fail(err) from None
    figures.plot_learning_curves(
        curves.binned, curves.bin_width, curves.threshold,
        f"Figure 4.2: random walk B50-T50, α = 1, {runs} runs, {scalar.value} learners",
        out, experiments.THESIS_CONVERGENCE,
    )  # fmt: skip
    rows = [
        {
            "lambda": lam,
            "convergence_steps": curves.convergence[lam],
            "thesis_convergence_steps": experiments.THESIS_CONVERGENCE.get(lam),
            "average_error": curves.average_error[lam],
            "saturations": curves.saturations[lam],
        }
        for lam in curves.binned
    ]
    if as_json:
        typer.echo(json.dumps({"scalar": scalar.value, "runs": runs, "steps": steps,
                               "out": str(out), "curves": rows}))  # fmt: skip
        return
    typer.echo(f"{'λ':>5} {'below 0.005 at':>15} {'thesis':>7} {'eq. 4.3 error':>14}")
    for row in rows:
        conv = row["convergence_steps"]
        typer.echo(
            f"{row['lambda']:>5g} {conv if conv is not None else 'never':>15} "
            f"{row['thesis_convergence_steps']:>7} {row['average_error']:>14.5f}"
        )
    typer.echo(f"wrote {out}")


@app.command("figure-6-3")
@command
def figure_6_3_command(
    out: Annotated[Path, typer.Option(help="Where to write the PNG.")] = Path("fig63.png"),
    kind: Annotated[Kind, typer.Option("--algorithm", help="The learner.")] = Kind.gq,
    episodes: Annotated[int, typer.Option(help="Episodes to learn from.")] = 10_000,
    lam: Annotated[float, typer.Option("--lambda", help="Trace decay λ in [0, 1].")] = 0.0,
    alpha: Annotated[
        float, typer.Option(help="α_θ (the thesis divides by the 3 active features).")
    ] = 2.0**-3 / 3,
    eta: Annotated[float, typer.Option(help="α_w / α_θ (GQ only).")] = 0.0,
    scalar: ScalarOption = Scalar.f64,
    seed: Annotated[int, typer.Option(help="Seed of the sampled experience.")] = 0,
    as_json: JsonOption = False,
) -> None:
    """Thesis Figure 6.3: the leftmost and rightmost DOWN weights on the gridworld, per episode.

    The behaviour drifts up, the target down (§6.1); θ starts at 0 and γ = 1, so weights are in
    reward units (±1 at the corners). Broken lines are the exact fixed points: weighted by the
    behaviour's distribution (what GQ(λ) learns) and by the target's own (what TD(λ)-IS learns).
    """
    from critter.mdp import experiments, figures

    try:
        check_lambda(lam)
        check_positive("episodes", episodes)
        check_step("alpha", alpha)
        check_step("eta", eta)
        check_seed(seed)
        check_output(out, "--out", PLOT_SUFFIXES)
        trace = experiments.gridworld_weights(
            kind=kind.value, lam=lam, alpha_theta=alpha, eta=eta, episodes=episodes,
            scalar=scalar.value, seed=seed,
        )  # fmt: skip
        fixed = experiments.gridworld_fixed_points(lam)
    except MdpInputError as err:
        raise fail(err) from None
    left, right = trace.features
    names = {left: "leftmost DOWN", right: "rightmost DOWN"}
    figures.plot_weight_traces(
        trace.episodes,
        {names[f]: trace.weights[:, i] for i, f in enumerate(trace.features)},
        [(names[f], f"θ* ({w} distribution) {float(fixed[w][f]):+.3f}", float(fixed[w][f]))
         for f in trace.features for w in ("behaviour", "target")],
        f"Figure 6.3: {kind.value}, λ = {lam:g}, α_θ = {alpha:.4g}, η = {eta:g}, {scalar.value}",
        out,
    )  # fmt: skip
    tail = trace.weights[int(0.8 * episodes) :].mean(axis=0)
    report = {
        "algorithm": kind.value, "lambda": lam, "alpha_theta": alpha, "eta": eta,
        "scalar": scalar.value, "episodes": episodes, "steps": trace.steps, "out": str(out),
        "weights": {
            names[f]: {
                "final": _number(trace.weights[-1, i]),
                "mean_last_20_percent": _number(tail[i]),
                "theta_star_behaviour": float(fixed["behaviour"][f]),
                "theta_star_target": float(fixed["target"][f]),
            }
            for i, f in enumerate(trace.features)
        },
        "saturations": trace.saturations,
    }  # fmt: skip
    if as_json:
        typer.echo(json.dumps(report))
        return
    typer.echo(f"{kind.value} on the gridworld, {episodes} episodes ({trace.steps} steps)")
    for name, w in report["weights"].items():
        typer.echo(
            f"{name:>15}: final {_signed(w['final'])}, "
            f"mean of last 20% {_signed(w['mean_last_20_percent'])}; "
            f"θ* behaviour {w['theta_star_behaviour']:+.4f}, target {w['theta_star_target']:+.4f}"
        )
    typer.echo(f"wrote {out}")


@app.command("settle-episodes")
@command
def settle_episodes_command(
    kind: Annotated[Kind, typer.Option("--algorithm", help="The learner.")] = Kind.td_is,
    episodes: Annotated[int, typer.Option(help="Episodes to learn from.")] = 1_000_000,
    lam: Annotated[float, typer.Option("--lambda", help="Trace decay λ in [0, 1].")] = 0.0,
    alpha: Annotated[
        float, typer.Option(help="α_θ (the thesis divides by the 3 active features).")
    ] = 2.0**-3 / 3,
    eta: Annotated[float, typer.Option(help="α_w / α_θ (GQ only).")] = 0.0,
    tolerance: Annotated[
        float, typer.Option(help="How close to θ* counts as settled (reward units).")
    ] = 0.02,
    window: Annotated[int, typer.Option(help="Episodes per window of the median.")] = 1000,
    scalar: ScalarOption = Scalar.f64,
    seed: Annotated[int, typer.Option(help="Seed of the sampled experience.")] = 0,
    as_json: JsonOption = False,
) -> None:
    """How many gridworld episodes a learner needs to settle on its own fixed point (§6.2).

    GQ(λ) is measured against θ* weighted by the behaviour's distribution, TD(λ)-IS against θ*
    weighted by the target's own, at the leftmost and rightmost DOWN features. Settled = every
    later window of --window episodes has a median distance below --tolerance. Progress goes
    to stderr.
    """
    from rich.console import Console
    from rich.progress import Progress

    from critter.mdp import experiments

    try:
        check_lambda(lam)
        check_positive("episodes", episodes)
        check_positive("window", window)
        check_step("alpha", alpha)
        check_step("eta", eta)
        check_seed(seed)
        if episodes < window:
            raise MdpInputError(
                f"--episodes {episodes} is fewer than one --window of {window}: give more "
                "episodes or a smaller window"
            )
        if not (math.isfinite(tolerance) and tolerance > 0):
            raise MdpInputError(f"--tolerance {tolerance:g}: give a finite distance above 0")
        with Progress(console=Console(stderr=True), transient=True) as bar:
            task = bar.add_task(f"{kind.value} episodes", total=episodes)
            trace = experiments.gridworld_weights(
                kind=kind.value, lam=lam, alpha_theta=alpha, eta=eta, episodes=episodes,
                scalar=scalar.value, seed=seed,
                progress=lambda done: bar.update(task, completed=done),
            )  # fmt: skip
        weighting = "target" if kind is Kind.td_is else "behaviour"
        theta_star = experiments.gridworld_fixed_points(lam)[weighting][list(trace.features)]
        settling = experiments.settling_episode(trace.weights, theta_star, tolerance, window)
    except MdpInputError as err:
        raise fail(err) from None
    names = ("leftmost DOWN", "rightmost DOWN")
    report = {
        "algorithm": kind.value, "lambda": lam, "alpha_theta": alpha, "eta": eta,
        "scalar": scalar.value, "seed": seed, "episodes": episodes, "steps": trace.steps,
        "fixed_point_distribution": weighting, "tolerance": tolerance, "window": window,
        "features": {
            name: {
                "theta_star": float(theta_star[i]),
                "final": float(trace.weights[-1, i]),
                "settled_after_episodes": settling.settled_at[i],
                "last_window_median_error": settling.final_window_error[i],
            }
            for i, name in enumerate(names)
        },
        "saturations": trace.saturations,
    }  # fmt: skip
    if as_json:
        typer.echo(json.dumps(report))
        return
    typer.echo(
        f"{kind.value} (λ = {lam:g}, α_θ = {alpha:.4g}, {scalar.value}) on the gridworld: "
        f"{episodes} episodes, {trace.steps} steps; θ* of the {weighting} distribution"
    )
    for name, f in report["features"].items():
        settled = f["settled_after_episodes"]
        verdict = (
            f"settled within {tolerance:g} after {settled} episodes"
            if settled is not None
            else f"not settled within {tolerance:g}"
        )
        typer.echo(f"{name:>15}: θ* {f['theta_star']:+.4f}, final {_signed(f['final'])}, {verdict}")
