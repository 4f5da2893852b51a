"""The robot commands: status, idle, params, weights, calibrate, learn, logs, replay."""

from __future__ import annotations

import math
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import numpy as np
import tomli_w
import typer
from rich.console import Console
from rich.live import Live
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from critter import logs as logfiles
from critter import params
from critter.bank import read_bank
from critter.cli_common import (
    EXIT_INTERRUPTED,
    BaudOption,
    JsonOption,
    KeyOption,
    LinkOption,
    check_output,
    command,
    connect,
    emit,
    make_output_dir,
    motion_signals,
)
from critter.errors import CritterError
from critter.experiment import read_experiment
from critter.horde import is_horde, read_horde
from critter.replay import replay as replay_log
from critter.replay import weights_of
from critter.robot import Robot
from critter.weights import Weights, q_formats, weights_crc
from critter_protocol.messages import Fault, Mode, ModeKind, Status, WeightVector
from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES

console = Console(stderr=True)
Q16 = 65536.0
# Calibration (§5.2.8): each of the 3 actions for 5 s at 100 ticks/s.
CALIBRATION_TICKS = 3 * 500
# Seconds `calibrate` waits for the robot's tick to move before it stops the routine.
CALIBRATE_STALL_S = 15.0
TICKS_PER_DECISION = 10


def faults_of(bits: int) -> list[str]:
    return [f.name.lower() for f in Fault if bits & f]


def learner_rows(robot: Robot, count: int) -> list[dict]:
    """LearnerStatus of learners 0..count as records, keeping the link alive on a long list."""
    rows = []
    for k in range(count):
        ls = robot.learner_status(k)
        rows.append(
            {
                "learner": k,
                "steps": ls.steps,
                "recent_abs_delta": ls.recent_abs_delta_q16 / Q16,
                "saturations": ls.saturations,
                "trace_len": ls.trace_len,
                "weights_crc": ls.weights_crc,
            }
        )
        if k % 32 == 31:
            robot.keepalive()
    return rows


def status_record(robot: Robot, horde=None) -> dict:
    """The status record; with the robot's `horde` (critter.horde.read_robot_horde) each
    learner is named as its demon and the demons are grouped, sorted by progress."""
    from critter.bank_cli import demon_names, demon_rows, group_demons

    s = robot.status()
    names = demon_names(horde) if horde is not None else []
    if horde is not None:
        learners, skew = demon_rows(robot, s.learners, s)
    else:
        learners = learner_rows(robot, s.learners)
    for entry, d in zip(learners, names, strict=False):
        entry.update(name=d["name"], group=d["group"])
    extra = {}
    if horde is not None:
        extra["horde"] = {
            "control": len(horde.control),
            "prediction": len(horde.prediction),
            "groups": [
                {k: v for k, v in g.items() if k != "members"}
                | {"order": [m["learner"] for m in g["members"]]}
                for g in group_demons(learners, skew)
            ],
        }
    return extra | {
        "firmware": {"version": robot.firmware_version, "config_hash": robot.config_hash},
        "mode": ModeKind(s.mode).name,
        "tick": s.tick,
        "faults": faults_of(s.faults),
        "counters": {
            name: getattr(s, name)
            for name in (
                "refused_unsigned",
                "refused_bad_tag",
                "refused_replayed",
                "link_errors",
                "bus_errors",
                "link_timeout_stops",
                "motor_fault_stops",
                "invalid_commands",
                "bus_frames_rejected",
                "slcan_lines_refused",
                "bus_silence_stops",
            )
        },
        "telemetry_period_ticks": s.telemetry_period_ticks,
        "safety_timeout_ms": s.safety_timeout_ms,
        "bus_silence_ms": s.bus_silence_ms,
        "learners": learners,
        "link": {
            "frames": robot.stats.frames,
            "crc_errors": robot.stats.crc_errors,
            "other_errors": robot.stats.other_errors,
            "nacks": robot.stats.nacks,
            "state_drops": robot.stats.state_drops,
        },
    }


def status_table(rec: dict) -> Table:
    t = Table(
        title=f"robot {rec['mode']}, tick {rec['tick']}, firmware {rec['firmware']['version']} "
        f"config {rec['firmware']['config_hash']:#010x}",
        caption=f"faults: {', '.join(rec['faults']) or 'none'}; link: "
        + ", ".join(f"{k} {v}" for k, v in rec["link"].items())
        + "; "
        + ", ".join(f"{k} {v}" for k, v in rec["counters"].items() if v),
    )
    if "horde" in rec:
        # A horde: a row per group, its demons sorted by progress (critter bank show lists
        # every demon).
        for col in ("group", "demons", "median steps", "median recent |δ|", "leading demons"):
            t.add_column(col, justify="left" if col in ("group", "leading demons") else "right")
        by_k = {ls["learner"]: ls for ls in rec["learners"]}
        for g in rec["horde"]["groups"]:
            lead = [by_k[k]["name"] for k in g["order"][:3]]
            t.add_row(
                g["group"],
                str(g["demons"]),
                str(g["median_steps"]),
                f"{g['median_recent_abs_delta']:.4f}",
                ", ".join(lead) + (" …" if g["demons"] > 3 else ""),
            )
        return t
    for col in ("learner", "steps", "recent |δ|", "saturations", "trace"):
        t.add_column(col, justify="right")
    for ls in rec["learners"]:
        t.add_row(
            str(ls["learner"]),
            str(ls["steps"]),
            f"{ls['recent_abs_delta']:.4f}",
            str(ls["saturations"]),
            str(ls["trace_len"]),
        )
    return t


def register(app: typer.Typer) -> None:
    """Add the robot commands to the top-level app."""
    params_app = typer.Typer(help="Read and set the robot's parameters.\n\n" + params.__doc__)
    weights_app = typer.Typer(help="Move learner weights between the robot and a weights file.")
    logs_app = typer.Typer(help="The robot's step log: list it, pull it (verified, resumable).")
    app.add_typer(params_app, name="params")
    app.add_typer(weights_app, name="weights")
    app.add_typer(logs_app, name="logs")

    @app.command()
    @command
    def status(
        once: Annotated[bool, typer.Option(help="One read, then exit.")] = False,
        period: Annotated[
            float, typer.Option(help="Seconds between refreshes.", min=0.05, max=3600)
        ] = 0.5,
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """The robot's mode, tick, faults, counters, learners and link statistics; a live view
        unless --once (Ctrl-C ends it)."""
        from critter.horde import read_robot_horde

        with connect(link, key, baud) as robot:
            horde = read_robot_horde(robot)
            if once or as_json:
                rec = status_record(robot, horde)
                emit(as_json, rec, lambda: Console().print(status_table(rec)))
                return
            try:
                with Live(status_table(status_record(robot, horde)), console=Console()) as live:
                    while True:
                        robot.pump(period)
                        live.update(status_table(status_record(robot, horde)))
            except KeyboardInterrupt:
                return

    @app.command()
    @command
    def idle(
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Put the robot in Idle and confirm from its telemetry that the wheels stopped."""
        with connect(link, key, baud) as robot:
            s = robot.stop_to_idle()
            emit(
                as_json,
                {"mode": ModeKind(s.mode).name, "tick": s.tick, "wheels_stopped": True},
                lambda: typer.echo(f"robot Idle at tick {s.tick}, wheels stopped"),
            )

    # ------------------------------------------------------------------ params
    @params_app.command("get")
    @command
    def params_get(
        names: Annotated[
            list[str] | None, typer.Argument(help="Parameter names; none: all.")
        ] = None,
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Read parameters (all of them without names; on a horde firmware all but the
        demons, which `critter bank show` lists)."""
        from critter_protocol.messages import ParameterId

        parsed = [params.parse_name(n) for n in names or []]
        with connect(link, key, baud) as robot:
            learners = robot.status().learners
            if not parsed and robot.optional_parameter(ParameterId.HordeShape()) is not None:
                # A horde's demons are not all learners of the thesis bank's kind: they are
                # `critter bank show`'s; list the rest.
                learners = 0
            for n in parsed:
                if n.kind == "learner" and n.learner >= learners:
                    raise CritterError(f"{n}: the robot has learners 0..{learners - 1}")
            values = {}
            cache: dict = {}
            for n in parsed or params.all_names(learners):
                pid = n.id
                if repr(pid) not in cache:
                    cache[repr(pid)] = robot.get_parameter(pid)
                values[str(n)] = params.value_of(n, cache[repr(pid)])
        emit(
            as_json,
            {"parameters": values},
            lambda: [typer.echo(f"{k} = {v}") for k, v in values.items()],
        )

    @params_app.command("set")
    @command
    def params_set(
        assignments: Annotated[list[str], typer.Argument(help="NAME=VALUE, one or more.")],
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Set parameters (learner and range changes only in Idle; they start a new experiment)."""
        pairs = []
        for a in assignments:
            name, sep, value = a.partition("=")
            if not sep:
                raise CritterError(f"{a!r}: write NAME=VALUE, for example learner.0.gamma=0.9")
            pairs.append((params.parse_name(name), value))
        # Values are checked before the robot is touched.
        for n, v in pairs:
            if n.kind == "learner":
                params.learner_value(n, v)
            else:
                params.new_parameter(n, v, None)
        with connect(link, key, baud) as robot:
            learners = robot.status().learners
            for n, _v in pairs:  # every index before any change: all or nothing is set
                if n.kind == "learner" and n.learner >= learners:
                    raise CritterError(f"{n}: the robot has learners 0..{learners - 1}")
            stored = {}
            for n, v in pairs:
                current = robot.get_parameter(n.id) if n.kind == "learner" else None
                robot.set_parameter(params.new_parameter(n, v, current))
                stored[str(n)] = params.value_of(n, robot.get_parameter(n.id))
        emit(
            as_json,
            {"parameters": stored},
            lambda: [typer.echo(f"{k} = {v}") for k, v in stored.items()],
        )

    # ------------------------------------------------------------------ weights
    @weights_app.command("pull")
    @command
    def weights_pull(
        out: Annotated[Path, typer.Argument(help="The weights file to write (.npz).")],
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Every learner's θ and w, with the experiment they belong to."""
        with connect(link, key, baud) as robot:
            weights, crcs = pull_weights(robot)
        weights.save(out)
        theta_a, steps = weights.theta, weights.source["decisions"]
        emit(
            as_json,
            {
                "path": str(out),
                "learners": len(crcs),
                "weights": int(theta_a.shape[1]),
                "decisions": steps,
                "weights_crc": crcs,
                "q_formats": q_formats(),
            },
            lambda: typer.echo(f"wrote {out}: {len(crcs)} learners × {theta_a.shape[1]} weights"),
        )

    @weights_app.command("push")
    @command
    def weights_push(
        path: Annotated[
            Path, typer.Argument(help="A weights file from `weights pull` or `replay`.")
        ],
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Write a weights file's θ and w to the robot (Idle only; same experiment only)."""
        weights = Weights.load(path)
        with connect(link, key, baud) as robot:
            push_weights(robot, weights, read_experiment(robot), path)
        emit(
            as_json,
            {"path": str(path), "learners": int(weights.theta.shape[0])},
            lambda: typer.echo(f"wrote {path} to the robot"),
        )

    # ------------------------------------------------------------------ calibrate
    @app.command()
    @command
    def calibrate(
        out: Annotated[
            Path | None,
            typer.Option(
                help="Where to save the ranges. Default: ranges.toml.", show_default=False
            ),
        ] = None,
        upload: Annotated[
            Path | None,
            typer.Option(help="Send these saved ranges instead of calibrating (saves none)."),
        ] = None,
        timeout: Annotated[
            float, typer.Option(help="Seconds to wait for the routine (above 0).")
        ] = 120.0,
        stall: Annotated[
            float,
            typer.Option(
                help="Give up after this many seconds with the robot's tick standing still "
                "(nothing drives it: no simulator, a silent robot bus); 0: only --timeout.",
                min=0,
            ),
        ] = CALIBRATE_STALL_S,
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """The §5.2.8 calibration: each action for 5 s while every sensor's range is recorded;
        prints and saves the ranges (`--upload FILE` sends saved ones instead)."""
        if upload is not None and out is not None:
            raise CritterError(
                "give --out or --upload, not both: --upload sends saved ranges and saves none"
            )
        if not math.isfinite(stall) or not math.isfinite(timeout):
            raise CritterError("--timeout and --stall take a finite number of seconds")
        if timeout <= 0:
            raise CritterError(f"--timeout {timeout:g}: give the seconds to wait, above 0")
        uploaded = read_ranges(upload) if upload is not None else None
        out = Path("ranges.toml") if out is None else out
        if uploaded is None:
            # before the robot moves: a path that cannot be written would lose the ranges
            check_output(out, "--out")
        motion_signals()
        with connect(link, key, baud) as robot:
            try:
                if uploaded is not None:
                    for s, (lo, hi) in uploaded.items():
                        robot.set_parameter(
                            params.new_parameter(params.Name("range", sensor=s), f"{lo},{hi}", None)
                        )
                        robot.keepalive()
                else:
                    run_calibration(robot, timeout, quiet=as_json, stall=stall or None)
                ranges = robot.ranges(range(SENSOR_COUNT))
            except KeyboardInterrupt:
                leave_idle(robot)
        if uploaded is None:
            write_ranges(out, ranges)
        rec = {
            "ranges": {SENSOR_NAMES[s]: list(r) for s, r in ranges.items()},
            "saved": None if uploaded is not None else str(out),
            "uploaded": None if upload is None else str(upload),
        }
        emit(as_json, rec, lambda: print_ranges(ranges, out if uploaded is None else None))

    # ------------------------------------------------------------------ learn
    @app.command()
    @command
    def learn(
        decisions: Annotated[
            int,
            typer.Option(
                help="Decisions to learn from (10 per second of robot time).", min=1, max=2**32 - 1
            ),
        ],
        timeout: Annotated[
            float | None,
            typer.Option(help="Give up after this many seconds. Default: no limit.", min=0),
        ] = None,
        stall: Annotated[
            float,
            typer.Option(
                help="Give up after this many seconds without a learned decision (a robot "
                "stopped by a fault that does not clear, such as a silent robot bus); 0: wait "
                "for ever.",
                min=0,
            ),
        ] = STALL_S,
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Learn online under the behaviour policy for N decisions; Ctrl-C leaves the robot Idle
        with the wheels stopped."""
        if not math.isfinite(stall) or (timeout is not None and not math.isfinite(timeout)):
            raise CritterError("--timeout and --stall take a finite number of seconds")
        motion_signals()
        with connect(link, key, baud) as robot:
            rec = run_learning(
                robot,
                decisions,
                timeout,
                quiet=as_json,
                stall=stall if stall > 0 else None,
                stall_fix=" (--stall sets the wait)",
            )
        emit(as_json, rec, lambda: print_learning(rec))

    # ------------------------------------------------------------------ logs
    @logs_app.command("list")
    @command
    def logs_list(
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """The robot's logs: epoch, byte range, record size, chunks lost to a full ring."""
        with connect(link, key, baud) as robot:
            infos = robot.list_logs().logs
        rows = [
            {
                "log": i.log,
                "epoch": i.epoch,
                "start": i.start,
                "end": i.end,
                "record_len": i.record_len,
                "overwritten_chunks": i.overwritten,
            }
            for i in infos
        ]
        emit(
            as_json,
            {"logs": rows},
            lambda: [
                typer.echo(
                    f"log {r['log']}: epoch {r['epoch']}, bytes {r['start']}..{r['end']}, "
                    f"records of {r['record_len']} B, {r['overwritten_chunks']} chunks overwritten"
                )
                for r in rows
            ],
        )

    @logs_app.command("pull")
    @command
    def logs_pull(
        out: Annotated[Path, typer.Argument(help="The log file to write.")],
        fmt: Annotated[
            str, typer.Option("--format", help="parquet, csv or mcap (JSON messages, robot time).")
        ] = "parquet",
        log: Annotated[int, typer.Option(help="Which log.")] = 0,
        force: Annotated[
            bool,
            typer.Option("--force", help="Replace OUT even if it holds another experiment's log."),
        ] = False,
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Pull the step log, every reply's and chunk's CRC and sequence checked; pulling again
        after a cut resumes from OUT.partial. OUT is replaced only by the same log pulled
        again (`--force` replaces another)."""
        if fmt not in logfiles.FORMATS:
            raise CritterError(f"--format {fmt!r}: use one of {', '.join(logfiles.FORMATS)}")
        check_output(out, "OUT")
        t0 = time.monotonic()
        with connect(link, key, baud) as robot:
            if not force:
                logfiles.check_replaces(robot, out, log, fmt)
            with progress_bar(as_json) as bar:
                task = bar.add_task("log", total=None)
                result = logfiles.pull(
                    robot,
                    out,
                    fmt=fmt,
                    log=log,
                    progress=lambda done, total: bar.update(task, completed=done, total=total),
                )
        seconds = time.monotonic() - t0
        rec = {
            "path": str(out),
            "format": fmt,
            "epoch": result.epoch,
            "bytes": result.bytes,
            "records": result.records,
            "resumed_from": result.resumed_from,
            "overwritten_chunks": result.overwritten_chunks,
            "seconds": seconds,
        }
        emit(
            as_json,
            rec,
            lambda: typer.echo(
                f"wrote {out}: {result.records} records ({result.bytes} B, epoch {result.epoch})"
                + (f", resumed at byte {result.resumed_from}" if result.resumed_from else "")
            ),
        )

    # ------------------------------------------------------------------ replay
    @app.command()
    @command
    def replay(
        log_file: Annotated[Path, typer.Argument(help="A log from `critter logs pull`.")],
        scalar: Annotated[
            str, typer.Option(help="fixed (bit-exact with the robot) or f64.")
        ] = "fixed",
        out: Annotated[
            Path | None,
            typer.Option(help="The weights file to write (a bank's replay; default replay.npz)."),
        ] = None,
        checkpoints: Annotated[
            str | None,
            typer.Option(help="Decisions at which to also save weights, e.g. 10000,50000."),
        ] = None,
        compare: Annotated[
            Path | None,
            typer.Option(help="A weights file (`weights pull`) to compare bit for bit."),
        ] = None,
        bank_file: Annotated[
            Path | None,
            typer.Option(
                "--bank",
                help="A bank file (format critter-bank, version 1: [[learner]] tables with "
                "reward_sensor, gamma, lambda, alpha_theta, alpha_w, algorithm, trace) of new "
                "demons to learn from the log instead of the robot's (critter.bank); or a "
                "horde file (format critter-horde, version 1: [[control]] tables with sensors, "
                "goal = maximize|minimize, and [[prediction]] tables with sensors, gammas "
                "and a step size alpha_theta for all or one per gamma; "
                "critter.horde), whose predictions are scored against the log's own returns.",
            ),
        ] = None,
        report: Annotated[
            Path | None,
            typer.Option(
                help="With a horde: the directory for results.json, curves.png (prediction "
                "error per sensor and γ) and control.png (default horde-report)."
            ),
        ] = None,
        as_json: JsonOption = False,
    ) -> None:
        """Rebuild the robot's bank from the log's configuration and ranges and replay the log
        through critter_learn; exit 1 if --compare finds a difference. With --bank, learn other
        demons (reward sensors, γ, λ, ...) from the same log. With a horde file as --bank, learn
        its control and prediction demons and report each prediction's RMSE against the
        discounted return computed from the log, beside a running-mean baseline (README,
        "A horde of demons")."""
        if scalar not in ("fixed", "f64"):
            raise CritterError(f"--scalar {scalar!r}: use fixed or f64")
        records, experiment, _epoch = logfiles.read_records(log_file)
        robot_horde = bank_file is None and experiment.horde is not None
        if robot_horde or (bank_file is not None and is_horde(bank_file)):
            given = [
                flag
                for flag, value in (
                    ("--out", out),
                    ("--compare", compare),
                    ("--checkpoints", checkpoints),
                )
                if value is not None
            ]
            if given:
                raise CritterError(
                    f"{' and '.join(given)}: for a bank's weights; a horde replay writes a "
                    "report (--report): leave them out"
                )
            report = Path("horde-report") if report is None else report
            rec = replay_horde_command(
                log_file, records, experiment, bank_file, scalar, report, quiet=as_json
            )
            emit(as_json, rec, lambda: print_horde(rec))
            return
        if report is not None:
            if bank_file is not None:
                # a --bank that does not read is what to fix first (a horde file meant, perhaps)
                read_bank(bank_file, experiment)
            raise CritterError(
                "--report is for a horde's replay; a bank's replay writes weights (--out): "
                "leave out --report"
            )
        out = Path("replay.npz") if out is None else out
        if bank_file is not None and compare is not None:
            raise CritterError(
                "--compare checks a replay of the robot's own bank against its weights: leave "
                "out --bank (or --compare)"
            )
        marks = parse_checkpoints(checkpoints)
        checkpoint_path = lambda n: out.with_name(f"{out.stem}-{n}{out.suffix}")  # noqa: E731
        inputs = [p for p in (log_file, compare) if p is not None]
        for path in [out, *(checkpoint_path(n) for n in marks)]:
            if any(path.resolve() == p.resolve() for p in inputs):
                raise CritterError(
                    f"--out would write {path} over an input of this replay: give another --out"
                )
        check_output(out, "--out")
        for n in marks:  # each checkpoint's file too, before the replay reaches it
            check_output(checkpoint_path(n), f"--checkpoints {n}: its file")
        against = Weights.load(compare) if compare is not None else None
        if against is not None:
            check_same_experiment(
                against, experiment, compare, "give the weights pulled with this log"
            )
        if bank_file is not None:
            experiment = read_bank(bank_file, experiment)
        saved = []

        def save_checkpoint(n: int, weights: Weights) -> None:
            path = checkpoint_path(n)
            weights.save(path)
            saved.append({"decisions": n, "path": str(path)})

        bank, updates = replay_log(
            records, experiment, scalar=scalar, checkpoints=marks, on_checkpoint=save_checkpoint
        )
        weights = weights_of(bank, experiment, scalar, updates)
        weights.save(out)
        rec = {
            "path": str(out),
            "scalar": scalar,
            "decisions": updates,
            "checkpoints": saved,
            "compare": None,
            "bank": None if bank_file is None else str(bank_file),
            "log": str(log_file),
            "learners": [
                {
                    "learner": k,
                    "reward_sensor": SENSOR_NAMES[s.reward_sensor],
                    "gamma": s.gamma,
                    "lambda": s.lam,
                    "alpha_theta": s.alpha_theta,
                    "alpha_w": s.alpha_w,
                    "algorithm": s.algorithm,
                    "trace": s.trace,
                }
                for k, s in enumerate(experiment.learners)
            ],
        }
        if against is not None:
            rec["compare"] = compare_weights(weights, against)
        emit(as_json, rec, lambda: print_replay(rec))
        if against is not None and not rec["compare"]["identical"]:
            raise typer.Exit(1)


# ---------------------------------------------------------------------- helpers
def progress_bar(quiet: bool, *extra) -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        *extra,
        TimeElapsedColumn(),
        console=console,
        disable=quiet,
        transient=False,
    )


def pull_weights(robot: Robot) -> tuple[Weights, list[int]]:
    """Every learner's θ and w from the robot, each learner's CRC checked against the robot's."""
    experiment = read_experiment(robot)
    if experiment.horde is not None:
        raise CritterError(
            "the robot runs a horde, whose demons' weights differ in size by kind: check them "
            "against a replay of its log with `critter bank check LOG` (CRC-32 per demon), or "
            "read one with critter.robot.Robot.read_weights"
        )
    theta, w, crcs = [], [], []
    for k in range(len(experiment.learners)):
        theta.append(robot.read_weights(k, WeightVector.Theta))
        w.append(robot.read_weights(k, WeightVector.W))
        crcs.append(robot.learner_status(k).weights_crc)
    steps = robot.learner_status(0).steps
    theta_a, w_a = np.array(theta, np.int32), np.array(w, np.int32)
    for k, crc in enumerate(crcs):
        got = weights_crc(theta_a[k], w_a[k])
        if got != crc:
            raise CritterError(
                f"learner {k}'s weights changed during the pull (CRC {got:#010x}, robot "
                f"{crc:#010x}): put the robot in Idle (`critter idle`) and pull again"
            )
    return Weights(experiment, theta_a, w_a, source={"kind": "robot", "decisions": steps}), crcs


def check_same_experiment(
    weights: Weights, experiment, path: Path, fix: str = "set the robot up the same way first"
) -> None:
    """CritterError, naming `fix`, for a weights file of another experiment than
    `experiment` (the robot's, or a log's)."""
    if weights.experiment.to_json() != experiment.to_json():
        raise CritterError(
            f"{path} belongs to another experiment (configuration "
            f"{weights.experiment.config_hash:#010x}, or its learner settings or ranges differ): "
            f"{fix}"
        )


def push_weights(robot: Robot, weights: Weights, experiment, path: Path) -> None:
    """Write a weights file to the robot, refusing one of another experiment."""
    check_same_experiment(weights, experiment, path)
    for k in range(weights.theta.shape[0]):
        robot.write_weights(k, WeightVector.Theta, weights.theta[k].tolist())
        robot.write_weights(k, WeightVector.W, weights.w[k].tolist())


def leave_idle(robot: Robot) -> None:
    """After Ctrl-C in a command that moved the robot: Idle, wheels stopped, and say so."""
    try:
        s = robot.stop_to_idle()
    except CritterError as e:
        typer.echo(f"interrupted; could not confirm the robot stopped: {e}", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    typer.echo(f"interrupted: the robot is Idle with the wheels stopped (tick {s.tick})", err=True)
    raise typer.Exit(EXIT_INTERRUPTED)


def run_calibration(
    robot: Robot,
    timeout: float,
    quiet: bool,
    started: Callable[[], None] | None = None,
    on_status: Callable[[Status], None] | None = None,
    stall: float | None = CALIBRATE_STALL_S,
) -> None:
    """§5.2.8 on the robot, until it is Idle again; `started` runs once the robot calibrates
    (a lockstep world held until then is let go there), `on_status` on every status read. The
    robot is put Idle when the routine times out or its tick stands still for `stall` seconds
    (None: no such limit): nothing drives it (no simulator, a silent robot bus)."""
    robot.set_mode(Mode.Calibrate())
    if started is not None:
        started()
    with progress_bar(quiet) as bar:
        task = bar.add_task("calibrating (ticks)", total=CALIBRATION_TICKS)
        first: list[int] = []
        moved = [time.monotonic(), -1]

        def show(s) -> None:
            if on_status is not None:
                on_status(s)
            now = time.monotonic()
            if s.tick != moved[1]:
                moved[:] = [now, s.tick]
            elif stall is not None and now - moved[0] > stall and s.mode != ModeKind.Idle:
                raise CritterError(
                    f"the robot's tick stood at {s.tick} for {stall:g} s while calibrating "
                    f"(mode {ModeKind(s.mode).name}, faults "
                    f"{', '.join(faults_of(s.faults)) or 'none'}): nothing drives it; is the "
                    "robot bus (or simulator) running?"
                )
            if s.mode == ModeKind.Calibrating:
                first[:] = first or [s.tick]
                bar.update(task, completed=min(s.tick - first[0], CALIBRATION_TICKS))

        try:
            robot.wait_for(
                lambda s: s.mode == ModeKind.Idle,
                timeout,
                "calibration to finish",
                on_status=show,
                poll_s=0.1,
            )
        except CritterError as e:
            # Not left calibrating: a robot that starts moving later would spin unattended.
            try:
                robot.stop_to_idle()
            except CritterError as idle_error:
                raise CritterError(f"{e} The robot did not confirm Idle: {idle_error}") from e
            raise CritterError(f"{e} The robot is Idle now.") from e
        bar.update(task, completed=CALIBRATION_TICKS)


def read_ranges(path: Path) -> dict[int, tuple[int, int]]:
    if not path.is_file():
        raise CritterError(f"{path} does not exist: `critter calibrate --out {path}` writes it")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))["ranges"]
    except (OSError, KeyError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CritterError(
            f"{path} is not a ranges file ({e}): write it with `critter calibrate`"
        ) from None
    if not isinstance(data, dict):
        raise CritterError(
            f"{path}: [ranges] must be a table of SENSOR = [MIN, MAX]: write it with "
            "`critter calibrate --out`"
        )
    out = {}
    for name, value in data.items():
        s = params.sensor_of(name)
        if not (
            isinstance(value, list)
            and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        ):
            raise CritterError(f"{path}: {name} must be [MIN, MAX] in raw sensor units")
        params.new_parameter(params.Name("range", sensor=s), f"{value[0]},{value[1]}", None)
        out[s] = (value[0], value[1])
    return out


def write_ranges(path: Path, ranges: dict[int, tuple[int, int]]) -> None:
    doc = {"ranges": {SENSOR_NAMES[s]: list(r) for s, r in sorted(ranges.items())}}
    path.write_text(
        "# Raw sensor ranges from `critter calibrate` (§5.2.8); `critter calibrate --upload` "
        "sends them back.\n" + tomli_w.dumps(doc)
    )


def print_ranges(ranges: dict[int, tuple[int, int]], saved: Path | None) -> None:
    t = Table(title="calibrated ranges (raw)")
    for c in ("sensor", "min", "max"):
        t.add_column(c, justify="right")
    for s, (lo, hi) in sorted(ranges.items()):
        t.add_row(SENSOR_NAMES[s], str(lo), str(hi))
    Console().print(t)
    if saved is not None:
        typer.echo(f"saved {saved}")


# Seconds `learn` waits without a learned decision before it stops the robot and says so.
STALL_S = 30.0


def run_learning(
    robot: Robot,
    decisions: int,
    timeout: float | None,
    quiet: bool,
    started: Callable[[], None] | None = None,
    stall: float | None = STALL_S,
    stall_fix: str = "",
) -> dict:
    """Learn for exactly `decisions` learning updates, counted by the robot (Mode::LearnFor:
    the firmware returns to Idle with the wheels stopped at the last one); Idle on Ctrl-C or a
    timeout too, and when no decision is learned for `stall` seconds (None: wait for ever): a
    robot held in a safety stop by a fault that does not clear (a silent robot bus, say);
    `stall_fix` ends that error (the option that sets the wait). `started` runs once the robot
    learns (as in `run_calibration`)."""
    s = robot.status()
    if s.mode in (ModeKind.Calibrating, ModeKind.Learning, ModeKind.Evaluating):
        # Another client's run (through `critter serve`): a LearnFor now would cut it short.
        raise CritterError(
            f"the robot is {ModeKind(s.mode).name} already (another client's command?): wait "
            "for it to end or stop it with `critter idle`"
        )
    n = s.learners
    start = [robot.learner_status(k).steps for k in range(n)]
    t0 = time.monotonic()
    deadline = None if timeout is None else t0 + timeout
    progressed, last = t0, start[0]
    robot.set_mode(Mode.LearnFor(decisions=decisions))
    if started is not None:
        started()
    try:
        with progress_bar(
            quiet, TextColumn("{task.fields[rate]}"), TextColumn("{task.fields[delta]}")
        ) as bar:
            task = bar.add_task("decisions", total=decisions, rate="", delta="")
            while True:
                status = robot.status()
                steps = robot.learner_status(0).steps if n else start[0]
                # Stopped with faults is a safety stop inside Learning: it resumes by itself.
                if status.mode == ModeKind.Idle or steps - start[0] >= decisions:
                    break
                if status.mode not in (ModeKind.Learning, ModeKind.Stopped) or (
                    status.mode == ModeKind.Stopped and not status.faults
                ):
                    raise CritterError(
                        f"the robot left Learning for {ModeKind(status.mode).name} after "
                        f"{steps - start[0]} of {decisions} decisions (another command?): see "
                        "`critter status`"
                    )
                now = time.monotonic()
                if deadline is not None and now > deadline:
                    robot.stop_to_idle()
                    raise CritterError(
                        f"learned {steps - start[0]} of {decisions} decisions in {timeout:g} s: "
                        "the robot is Idle; is the robot bus (or simulator) running?"
                    )
                if steps != last:
                    progressed, last = now, steps
                elif stall is not None and now - progressed > stall:
                    # A safety stop that does not clear (no motors or sensors on the bus: a
                    # stopped simulator) would hold the robot in Learning for ever.
                    robot.stop_to_idle()
                    raise CritterError(
                        f"no decision learned for {stall:g} s, after {steps - start[0]} of "
                        f"{decisions} (the robot was {ModeKind(status.mode).name} with faults "
                        f"{', '.join(faults_of(status.faults)) or 'none'} at tick "
                        f"{status.tick}); it is Idle now: is the robot bus (or simulator) "
                        f"running?{stall_fix}"
                    )
                deltas = " ".join(
                    f"{robot.learner_status(k).recent_abs_delta_q16 / Q16:.3f}" for k in range(n)
                )
                done = steps - start[0]
                bar.update(
                    task,
                    completed=done,
                    rate=f"{done / max(now - t0, 1e-9):.1f}/s",
                    delta=f"|δ| {deltas}",
                )
                robot.pump(0.2)
            # what the robot learned: short of N when another client stopped it
            bar.update(task, completed=max(0, min(steps - start[0], decisions)))
    except KeyboardInterrupt:
        leave_idle(robot)
    status = robot.stop_to_idle()
    seconds = time.monotonic() - t0
    learners = []
    for k in range(n):
        ls = robot.learner_status(k)
        learners.append(
            {
                "learner": k,
                "steps": ls.steps,
                "decisions": ls.steps - start[k],
                "recent_abs_delta": ls.recent_abs_delta_q16 / Q16,
                "saturations": ls.saturations,
            }
        )
    done = learners[0]["decisions"] if learners else 0
    if learners and done != decisions:
        # Idle before the count: the robot restarted (its step counts began again) or another
        # client changed its mode. "Exactly N" does not hold, so this is not a success.
        why = (
            "the robot restarted during the run (its step counts began again; this run's "
            "weights are lost)"
            if done < 0
            else "another client's command or a restart stopped it"
        )
        raise CritterError(
            f"the robot went Idle after {done} of {decisions} decisions: {why}; see "
            "`critter status` and the step log, then learn again"
        )
    return {
        "requested": decisions,
        "decisions": done,
        "seconds": seconds,
        "decisions_per_second": done / seconds if seconds > 0 else 0.0,
        "tick": status.tick,
        "mode": ModeKind(status.mode).name,
        "learners": learners,
    }


def print_learning(rec: dict) -> None:
    typer.echo(
        f"learned {rec['decisions']} decisions (asked {rec['requested']}) in "
        f"{rec['seconds']:.1f} s ({rec['decisions_per_second']:.1f}/s); robot {rec['mode']}"
    )
    if len(rec["learners"]) > 16:
        # A horde: one line for all (`critter status` and `critter bank show` group them).
        steps = sorted(ls["steps"] for ls in rec["learners"])
        saturations = sum(ls["saturations"] for ls in rec["learners"])
        typer.echo(
            f"  {len(steps)} learners: {steps[0]}..{steps[-1]} steps, {saturations} "
            "saturations; `critter bank show` groups them by progress"
        )
        return
    for ls in rec["learners"]:
        typer.echo(
            f"  learner {ls['learner']}: {ls['steps']} steps, |δ| "
            f"{ls['recent_abs_delta']:.4f}, {ls['saturations']} saturations"
        )


def parse_checkpoints(text: str | None) -> tuple[int, ...]:
    if not text:
        return ()
    try:
        marks = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise CritterError(
            f"--checkpoints {text!r}: give decision counts like 10000,50000"
        ) from None
    if any(m <= 0 for m in marks):
        raise CritterError("--checkpoints: each decision count must be positive")
    return marks


def compare_weights(mine: Weights, robot: Weights) -> dict:
    if mine.theta.shape != robot.theta.shape:
        return {"identical": False, "learners": [], "why": "different shapes"}
    per = []
    for k in range(mine.theta.shape[0]):
        per.append(
            {
                "learner": k,
                "theta_differences": int(np.count_nonzero(mine.theta[k] != robot.theta[k])),
                "w_differences": int(np.count_nonzero(mine.w[k] != robot.w[k])),
            }
        )
    same = all(p["theta_differences"] == 0 and p["w_differences"] == 0 for p in per)
    same = same and mine.experiment.to_json() == robot.experiment.to_json()
    return {
        "identical": same,
        "learners": per,
        "why": None if same else "weights or experiment differ",
    }


def print_replay(rec: dict) -> None:
    typer.echo(f"replayed {rec['decisions']} decisions ({rec['scalar']}); wrote {rec['path']}")
    for c in rec["checkpoints"]:
        typer.echo(f"  checkpoint {c['decisions']}: {c['path']}")
    if rec["compare"] is not None:
        cmp = rec["compare"]
        typer.echo(
            "identical to the robot's weights, bit for bit"
            if cmp["identical"]
            else f"DIFFERS from the robot's weights ({cmp['why']}): {cmp['learners']}"
        )


# ---------------------------------------------------------------------- horde replay
def replay_horde_command(
    log_file: Path,
    records,
    experiment,
    horde_file: Path | None,
    scalar: str,
    report: Path,
    *,
    quiet: bool,
) -> dict:
    """`critter replay --bank horde.toml`: replay, score, write the report; the --json record.
    Without a horde file, the horde the log's robot ran (its experiment's record)."""
    import json

    from critter import horde_replay
    from critter.horde import horde_from_json

    if horde_file is not None:
        horde = read_horde(horde_file)
    elif experiment.horde is not None:
        horde = horde_from_json(experiment.horde)
    else:
        raise CritterError(f"{log_file} holds no horde: give one with --bank horde.toml")
    horde, skipped = horde_replay.usable(horde, records)
    # The report's directory is made before the replay, so a bad --report costs no work.
    make_output_dir(report, "--report")
    with progress_bar(quiet) as bar:
        task = bar.add_task(f"replaying {len(horde)} demons", total=len(records))
        run = horde_replay.replay_horde(
            records,
            experiment,
            horde,
            scalar=scalar,
            progress=lambda i, n: bar.update(task, completed=i),
        )
    results = horde_replay.score(run, records, experiment)
    bank = str(horde_file) if horde_file is not None else "the robot's (the log's record)"
    results.update(log=str(log_file), bank=bank, skipped=skipped)
    curves = horde_replay.plot_curves(results, report / "curves.png")
    control = horde_replay.plot_control(results, report / "control.png")
    results["figures"] = [str(p) for p in (curves, control) if p is not None]
    path = report / "results.json"
    path.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
    brief = {k: v for k, v in results.items() if k not in ("prediction", "control")}
    brief["results"] = str(path)
    brief["prediction"] = [
        {k: v for k, v in p.items() if not k.startswith("curve")} for p in results["prediction"]
    ]
    brief["control"] = [
        {k: v for k, v in c.items() if not k.startswith("curve")} for c in results["control"]
    ]
    return brief


def _num(x: float | None, fmt: str = ".3f") -> str:
    return "—" if x is None else format(x, fmt)


def print_horde(rec: dict) -> None:
    out = Console()
    n_p, n_c = len(rec["prediction"]), len(rec["control"])
    typer.echo(
        f"replayed {rec['decisions']} decisions ({rec['scalar']}) through {n_c} control and "
        f"{n_p} prediction demons; scored from record {rec['score_from']} of {rec['records']}"
    )
    if rec["skipped"]:
        typer.echo(f"skipped (their sensor is not in the log): {', '.join(rec['skipped'])}")
    if rec["summary"]:
        t = Table(title="prediction demons by time scale (RMSE × (1 − γ), medians)")
        for col in ("γ", "demons", "beat baseline", "RMSE/step", "baseline/step", "ratio",
                    "fixed points beat it"):  # fmt: skip
            t.add_column(col, justify="right")
        for g, s in rec["summary"].items():
            t.add_row(g, str(s["demons"]), str(s["beat_baseline"]),
                      _num(s["median_rmse_per_step"]), _num(s["median_baseline_rmse_per_step"]),
                      _num(s["median_error_ratio"]),
                      str(s["fixed_point_beat_baseline"]))  # fmt: skip
        out.print(t)
    if rec["prediction"]:
        t = Table(title="prediction demons, by progress (1 − RMSE / baseline RMSE)")
        for col in ("demon", "scored", "RMSE", "baseline", "best constant", "progress",
                    "TD fixed point", "its progress"):  # fmt: skip
            t.add_column(col, justify="right")
        for p in rec["prediction"]:
            t.add_row(p["demon"], str(p["scored"]), _num(p["rmse"]), _num(p["baseline_rmse"]),
                      _num(p["constant_rmse"]), _num(p["progress"], "+.3f"),
                      _num(p["fixed_point_rmse"]),
                      _num(p["fixed_point_progress"], "+.3f"))  # fmt: skip
        out.print(t)
    if rec["control"]:
        t = Table(
            title="control demons, by progress (own estimate (1 − γ) max Q − behaviour's "
            "mean reward)"
        )
        for col in ("demon", "behaviour reward", "own estimate", "progress"):
            t.add_column(col, justify="right")
        for c in rec["control"]:
            t.add_row(c["demon"], _num(c["behaviour_reward"]), _num(c["expected_reward"]),
                      _num(c["progress"], "+.3f"))  # fmt: skip
        out.print(t)
    typer.echo(f"wrote {rec['results']}" + "".join(f", {f}" for f in rec["figures"]))
