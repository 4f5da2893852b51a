"""`critter experiment chapter4|chapter6` and `critter study`: parameter studies on Dask."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from critter.cli_common import check_output, command, make_output_dir
from critter.errors import CritterError
from critter.runner import DEFAULT_CACHE, Runner, rich_progress

EXIT_USAGE = 2

experiment_app = typer.Typer(
    help="Rerun the thesis's chapter 4 and chapter 6 experiments with every figure and a "
    "claims table (EXPERIMENTS.md). Runs on a local Dask cluster, or an existing one with "
    "--scheduler; results are cached per task, so an interrupted run resumes.",
    no_args_is_help=True,
)

SchedulerOption = Annotated[
    str | None,
    typer.Option(
        help="An existing Dask scheduler, tcp://host:port (its workers need critter "
        "installed). Default: a local cluster of --workers processes.",
        show_default=False,
    ),
]
WorkersOption = Annotated[
    int | None,
    typer.Option(help="Workers of the local cluster. Default: 2.", show_default=False),
]
ProcessesOption = Annotated[
    bool,
    typer.Option(
        "--processes/--threads",
        help="Local workers as processes (default) or threads in this process (the learners "
        "release the GIL).",
    ),
]
CacheOption = Annotated[Path, typer.Option("--cache-dir", help="Where task results are cached.")]
OutDirOption = Annotated[
    Path, typer.Option("--out-dir", help="Where the PNGs and the chapter JSON go.")
]
ReportOption = Annotated[
    Path, typer.Option("--report", help="The generated claims document (Markdown).")
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object for scripts.")]
ScalarOption = Annotated[
    str, typer.Option(help="f64 (the reference) or fixed (the robot's fixed point).")
]


def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(EXIT_USAGE)


def _positive(name: str, value: int) -> None:
    if value < 1:
        raise CritterError(f"--{name} {value} must be at least 1")


def _seed(value: int) -> int:
    # (each run's stream is seeded from it and the run's number, within 64 bits)
    if not 0 <= value < 2**63:
        raise CritterError(f"--seed {value}: give a whole number from 0 to 2^63 - 1")
    return value


def _scalar(value: str) -> str:
    if value not in ("f64", "fixed"):
        raise CritterError(f"--scalar {value!r} is not known; use f64 or fixed")
    return value


def check_scenario(name: str) -> None:
    """A typed error unless `--scenario` names a simulator scenario that loads."""
    from critter_sim.scenario import load_scenario

    try:
        load_scenario(name)
    except (OSError, ValueError, KeyError) as e:
        raise CritterError(f"--scenario {name!r} does not load ({e})") from None


def _command_line() -> str:
    return "critter " + " ".join(sys.argv[1:]) if sys.argv else "critter"


@experiment_app.command("chapter4")
@command
def chapter4_command(
    runs: Annotated[int, typer.Option(help="Runs per grouping (thesis: 100).")] = 100,
    steps: Annotated[int, typer.Option(help="Time steps per run (thesis: 2000).")] = 2000,
    runs_per_task: Annotated[int, typer.Option(help="Runs in one Dask task.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the action streams.")] = 2011,
    scalar: ScalarOption = "f64",
    out_dir: OutDirOption = Path("docs/experiments"),
    report: ReportOption = Path("EXPERIMENTS.md"),
    scheduler: SchedulerOption = None,
    workers: WorkersOption = None,
    processes: ProcessesOption = True,
    cache_dir: CacheOption = DEFAULT_CACHE,
    as_json: JsonOption = False,
) -> None:
    """Thesis chapter 4: 7 behaviours × 10 targets × 25 (α, λ) settings of GQ(λ) with α_w = 0 on
    the random walk, Figures 4.2–4.10 and the chapter's claims."""
    from critter.studies import chapter4 as c4
    from critter.studies import claims4, figures4
    from critter.studies.report import chapter_json, write_chapter, write_report

    try:
        for name, v in (("runs", runs), ("steps", steps), ("runs-per-task", runs_per_task)):
            _positive(name, v)
        _check_outputs(out_dir, report)
        if steps < 10:
            raise CritterError(f"--steps {steps}: give at least 10 (one 10-step bin)")
        cfg = c4.Config(
            runs=runs,
            steps=steps,
            runs_per_task=runs_per_task,
            seed=_seed(seed),
            scalar=_scalar(scalar),
        )
        update, bar = rich_progress("chapter 4 tasks")
        with bar, Runner(cache_dir, scheduler, workers, processes, update) as runner:
            res = c4.run(cfg, runner)
        figs = figures4.all_figures(res, out_dir)
        verdicts = claims4.verdicts(res)
    except CritterError as e:
        raise _fail(str(e)) from None
    st = res.stats
    timing = {
        "tasks": st.total,
        "cached": st.cached,
        "computed": st.computed,
        "workers": st.workers,
        "wall_s": round(st.wall_seconds, 2),
        "cluster_start_s": round(st.startup_seconds, 2),
        "task_s_summed": round(st.task_seconds, 2),
    }
    sizes = {
        "runs": runs,
        "steps": steps,
        "groupings": len(cfg.behaviours) * len(cfg.targets),
        "settings": len(cfg.alphas) * len(cfg.lambdas),
        "learner_steps": cfg.learner_steps,
        "scalar": cfg.scalar,
        "seed": seed,
    }
    notes = [
        *_reduced({"runs": (runs, 100), "steps": (steps, 2000)}),
        f"saturations over every learner and step: {res.saturations}",
        "every (behaviour, run) has one action stream, shared by every target and setting",
    ]
    data = chapter_json(
        "chapter4",
        sizes,
        verdicts,
        figs,
        {"timing": timing, "notes": notes, "command": _command_line()},
    )
    write_chapter(out_dir, data)
    write_report(out_dir, report)
    if as_json:
        typer.echo(json.dumps(data, default=str))
        return
    _print_verdicts("chapter 4", data, report)


def _check_outputs(out_dir: Path, report: Path) -> None:
    """Before any work: the figures' directory and the report's are made (with their parents)
    and writable, and the report is a Markdown file, so that a long run is not lost at its
    end."""
    if report.suffix.lower() != ".md":
        raise CritterError(f"--report {report}: give a Markdown file name ending in .md")
    make_output_dir(out_dir, "--out-dir")
    make_output_dir(report.parent if str(report.parent) else Path("."), "--report's directory")
    check_output(report, "--report")  # (its suffix checked above, before any directory is made)


def _reduced(sizes: dict[str, tuple[int, int]]) -> list[str]:
    """A note that labels a run smaller than the thesis's, naming every reduced size."""
    small = [
        f"{name} {v:,} of the thesis's {full:,}" for name, (v, full) in sizes.items() if v < full
    ]
    return [f"REDUCED SIZE: {'; '.join(small)}."] if small else []


def _print_verdicts(title: str, data: dict, report: Path) -> None:
    s = data["summary"]
    for c in data["claims"]:
        typer.echo(f"{c['id']:>5} {c['verdict']:<15} {c['value']}")
    typer.echo(
        f"{title}: {s['reproduced']} reproduced, {s['not reproduced']} not reproduced, "
        f"{s['not testable']} not testable; {len(data['figures'])} figures; wrote {report}"
    )


@experiment_app.command("chapter6")
@command
def chapter6_command(
    runs: Annotated[int, typer.Option(help="Runs per setting (thesis: 50).")] = 50,
    episodes: Annotated[
        int, typer.Option(help="GQ(0) episodes per run (thesis: 20,000).")
    ] = 20_000,
    episodes_05: Annotated[
        int, typer.Option("--episodes-05", help="GQ(0.5) episodes per run (thesis: 50,000).")
    ] = 50_000,
    td_episodes: Annotated[
        int, typer.Option(help="Episodes of the single TD(λ)-IS run (Figure 6.3a).")
    ] = 700_000,
    sample_episodes: Annotated[
        int, typer.Option(help="Episodes of the single GQ(0) run of Figure 6.3b.")
    ] = 20_000,
    replacing_steps: Annotated[
        int, typer.Option(help="Time steps of the λ = 0.9 replacing-trace run (§6.3).")
    ] = 100_000,
    seed: Annotated[int, typer.Option(help="Seed of the experience.")] = 2011,
    scalar: ScalarOption = "f64",
    out_dir: OutDirOption = Path("docs/experiments"),
    report: ReportOption = Path("EXPERIMENTS.md"),
    scheduler: SchedulerOption = None,
    workers: WorkersOption = None,
    processes: ProcessesOption = True,
    cache_dir: CacheOption = DEFAULT_CACHE,
    as_json: JsonOption = False,
) -> None:
    """Thesis chapter 6: the GQ(0) and GQ(0.5) parameter studies (Figure 6.2), Figure 6.3 for
    GQ(0) and TD(λ)-IS, Figures 6.4–6.6, the sign-flip search and the λ = 0.9 run of §6.3."""
    from critter.studies import chapter6 as c6
    from critter.studies import claims6, figures6
    from critter.studies.report import chapter_json, write_chapter, write_report

    try:
        for name, v in (
            ("runs", runs),
            ("episodes", episodes),
            ("episodes-05", episodes_05),
            ("td-episodes", td_episodes),
            ("sample-episodes", sample_episodes),
            ("replacing-steps", replacing_steps),
        ):
            _positive(name, v)
        _check_outputs(out_dir, report)
        cfg = c6.Config(
            runs=runs,
            episodes=episodes,
            episodes_05=episodes_05,
            td_episodes=td_episodes,
            sample_episodes=sample_episodes,
            replacing_steps=replacing_steps,
            seed=_seed(seed),
            scalar=_scalar(scalar),
        )
        update, bar = rich_progress("chapter 6 tasks")
        start = time.perf_counter()
        with bar, Runner(cache_dir, scheduler, workers, processes, update) as runner:
            res = c6.run(cfg, runner)
        figs = figures6.all_figures(res, out_dir)
        verdicts = claims6.verdicts(res)
    except CritterError as e:
        raise _fail(str(e)) from None
    timing = {**res.timing, "total_wall_s": round(time.perf_counter() - start, 2)}
    res.notes[:0] = _reduced(
        {
            "runs": (runs, 50),
            "GQ(0) episodes": (episodes, 20_000),
            "GQ(0.5) episodes": (episodes_05, 50_000),
        }
    )
    data = chapter_json(
        "chapter6",
        cfg.sizes(),
        verdicts,
        figs,
        {"timing": timing, "notes": res.notes, "command": _command_line()},
    )
    write_chapter(out_dir, data)
    write_report(out_dir, report)
    if as_json:
        typer.echo(json.dumps(data, default=str))
        return
    _print_verdicts("chapter 6", data, report)


def register(app: typer.Typer) -> None:
    """Adds `experiment` and `study` to the host tool."""
    from critter.studies import logstudy, lspi

    app.add_typer(experiment_app, name="experiment")
    logstudy.register(app)
    lspi.register(app)
