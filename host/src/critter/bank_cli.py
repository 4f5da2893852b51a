"""`critter bank`: the robot's horde of demons. `set` configures it from a horde file (a new
experiment: zero weights, a new log epoch), `show` lists it, grouped, with each demon's progress,
and `check` replays a pulled log's recorded horde offline and compares every demon's weights
with the robot's, bit for bit (LearnerStatus's CRC-32, no weight pulled)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from critter import logs as logfiles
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
)
from critter.errors import CritterError
from critter.horde import (
    Horde,
    HordeInterrupted,
    horde_from_json,
    horde_toml,
    read_horde,
    read_robot_horde,
    set_robot_horde,
)
from critter.robot import Robot
from critter.weights import weights_crc
from critter_protocol.messages import ModeKind, ParameterId


def demon_names(horde: Horde) -> list[dict]:
    """One entry per demon in the robot's order: its index, kind, group and name."""
    out = []
    for k, c in enumerate(horde.control):
        group = f"{c.goal} (Greedy-GQ)"
        out.append({"demon": k, "kind": "control", "group": group, "name": c.name})
    for j, p in enumerate(horde.prediction):
        group = f"predict γ={p.gamma:.3g} ({p.algorithm.upper()})"
        out.append(
            {"demon": len(horde.control) + j, "kind": "prediction", "group": group, "name": p.name}
        )
    return out


def group_demons(rows: list[dict], skew: int = 0) -> list[dict]:
    """Rows with a "group" key, grouped in first-seen order, each group sorted by progress:
    most updates first, then the smallest recent |δ| (a demon that has settled). Rows read
    while the robot learns were read `skew` decisions apart at most (`read_skew`): step counts
    within `skew` of the group's most count as equal, so that the order is not merely the
    order the rows were read in."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["group"], []).append(r)
    out = []
    for name, members in groups.items():
        most = max(r["steps"] for r in members)

        def progress(r: dict, most: int = most) -> tuple:
            steps = most if most - r["steps"] <= skew else r["steps"]
            return (-steps, r["recent_abs_delta"], r["learner"])

        members = sorted(members, key=progress)
        deltas = sorted(r["recent_abs_delta"] for r in members)
        steps = sorted(r["steps"] for r in members)
        out.append(
            {
                "group": name,
                "demons": len(members),
                "median_steps": steps[len(steps) // 2],
                "median_recent_abs_delta": deltas[len(deltas) // 2],
                "members": members,
            }
        )
    return out


def horde_status(robot: Robot, horde: Horde) -> dict:
    """The horde's demons grouped (control by goal, predictions by time scale and algorithm),
    each group sorted by progress (`group_demons`)."""
    names = demon_names(horde)
    learned, skew = demon_rows(robot, len(names), robot.status())
    rows = [d | r for d, r in zip(names, learned, strict=True)]
    return {
        "control": len(horde.control),
        "prediction": len(horde.prediction),
        "groups": group_demons(rows, skew),
    }


def demon_rows(robot: Robot, count: int, before) -> tuple[list[dict], int]:
    """`learner_rows` of `count` demons read after the Status `before`, and the skew
    `group_demons` takes for them: the decisions a learning robot can have made during the
    read (`read_skew`), 0 when it did not learn (the counts are exact)."""
    from critter.commands import learner_rows

    rows = learner_rows(robot, count)
    after = robot.status()
    learning = ModeKind.Learning in (before.mode, after.mode)
    return rows, read_skew(before.tick, after.tick) if learning else 0


def read_skew(tick_before: int, tick_after: int) -> int:
    """The most decisions a learning robot can have made while rows were read between two
    status ticks (10 ticks a decision), plus the one in flight."""
    from critter.commands import TICKS_PER_DECISION

    return max(0, tick_after - tick_before) // TICKS_PER_DECISION + 1


def print_horde_status(rec: dict, limit: int) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    cap = rec.get("capacity")
    caption = f"pool {cap[0]} control + {cap[1]} prediction slots" if cap else None
    t = Table(
        title=f"horde: {rec['control']} control and {rec['prediction']} prediction demons",
        caption=caption,
    )
    for col, justify in (
        ("group", "left"),
        ("demon", "right"),
        ("name", "left"),
        ("steps", "right"),
        ("recent |δ|", "right"),
        ("trace", "right"),
    ):
        t.add_column(col, justify=justify)  # type: ignore[arg-type]
    for g in rec["groups"]:
        shown = g["members"][:limit]
        for i, m in enumerate(shown):
            label = f"{g['group']} ({g['demons']}, median |δ| {g['median_recent_abs_delta']:.4f})"
            t.add_row(
                label if i == 0 else "",
                str(m["demon"]),
                m["name"],
                str(m["steps"]),
                f"{m['recent_abs_delta']:.4f}",
                str(m["trace_len"]),
            )
        if len(g["members"]) > limit:
            t.add_row("", "…", f"{len(g['members']) - limit} more (--all)", "", "", "")
    console.print(t)


def check_log(robot: Robot, log_file: Path, quiet: bool = False) -> dict:
    """Replays the log's recorded horde and compares each demon's weights with the robot's."""
    from critter import horde_replay
    from critter.commands import progress_bar

    records, experiment, epoch = logfiles.read_records(log_file)
    if experiment.horde is None:
        raise CritterError(
            f"{log_file} was pulled from a firmware with the fixed thesis bank: check it with "
            "`critter replay LOG --compare weights.npz` instead"
        )
    if experiment.config_hash != robot.config_hash:
        raise CritterError(
            f"{log_file} is of another experiment (configuration {experiment.config_hash:#010x}; "
            f"the robot's is {robot.config_hash:#010x}): pull the robot's log again"
        )
    horde = horde_from_json(experiment.horde)
    check_steps(robot, log_file, records)
    with progress_bar(quiet) as bar:
        task = bar.add_task(f"replaying {len(horde)} demons", total=len(records))
        run = horde_replay.replay_horde(
            records,
            experiment,
            horde,
            scalar="fixed",
            progress=lambda i, n: bar.update(task, completed=i),
        )
    demons = []
    banks = [
        (run.control_bank, 0, len(horde.control)),
        (run.prediction_bank, len(horde.control), len(horde.prediction)),
    ]
    for bank, first, n in banks:
        for j in range(n):
            crc = weights_crc(bank.theta_raw(j), bank.w_raw(j))
            ls = robot.learner_status(first + j)
            demons.append(
                {
                    "demon": first + j,
                    "replay_crc": crc,
                    "robot_crc": ls.weights_crc,
                    "replay_steps": int(run.updates),
                    "robot_steps": ls.steps,
                    "identical": crc == ls.weights_crc,
                }
            )
            if (first + j) % 32 == 31:
                robot.keepalive()
    names = demon_names(horde)
    for d in demons:
        d["name"] = names[d["demon"]]["name"]
    same = sum(d["identical"] for d in demons)
    return {
        "log": str(log_file),
        "epoch": epoch,
        "decisions": int(run.updates),
        "demons": len(demons),
        "identical": same,
        "all_identical": same == len(demons),
        "differ": [d for d in demons if not d["identical"]],
    }


def check_steps(robot: Robot, log_file: Path, records) -> None:
    """Before the replay (minutes for a large horde): the log's learned decisions against the
    robot's step count, and a robot that learns still. A log and a robot at different steps
    is no mismatch of the weights: say which, and what to do."""
    from critter.replay import decisions

    s = robot.status()
    if ModeKind(s.mode) in (ModeKind.Learning, ModeKind.Calibrating, ModeKind.Evaluating):
        raise CritterError(
            f"the robot is {ModeKind(s.mode).name}: its demons move on while the log is "
            "replayed; wait for its run to end (or `critter idle`), pull the log again, then "
            "check"
        )
    learned = sum(1 for d in decisions(records) if not d.start)
    steps = robot.learner_status(0).steps if s.learners else learned
    if steps > learned:
        raise CritterError(
            f"{log_file} holds {learned} learned decisions and the robot's demons {steps} "
            "steps: the log stops short of the robot's run (pulled before it learned on); pull "
            "it again (`critter logs pull`) and check that"
        )
    if steps < learned:
        raise CritterError(
            f"{log_file} holds {learned} learned decisions and the robot's demons only "
            f"{steps} steps: the robot began a new experiment since the log was pulled (its "
            "horde set again?); pull its log again (`critter logs pull`) and check that"
        )


def register(app: typer.Typer) -> None:
    bank_app = typer.Typer(help=__doc__)
    app.add_typer(bank_app, name="bank")

    @bank_app.command("set")
    @command
    def bank_set(
        horde_file: Annotated[
            Path, typer.Argument(help="A horde file (format critter-horde, version 1).")
        ],
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Configure the robot's horde from a horde file, in Idle: a new experiment (zero
        weights, a new log epoch). The file is checked before the robot is touched; the robot
        checks each demon again and names the value it refuses."""
        horde = read_horde(horde_file)
        with connect(link, key, baud) as robot:
            mode = ModeKind(robot.status().mode)
            if mode not in (ModeKind.Idle, ModeKind.Stopped):
                raise CritterError(
                    f"the robot is {mode.name}: run `critter idle`, then set the bank"
                )
            try:
                held = set_robot_horde(robot, horde)
            except HordeInterrupted as e:
                typer.echo(str(e), err=True)
                raise typer.Exit(EXIT_INTERRUPTED) from None
        # The configuration hash a new session's Hello reports (this session's is the old one).
        with connect(link, key, baud) as robot:
            rec = {
                "file": str(horde_file),
                "control": len(held.control),
                "prediction": len(held.prediction),
                "config_hash": robot.config_hash,
            }
        emit(
            as_json,
            rec,
            lambda: typer.echo(
                f"the robot's horde: {rec['control']} control and {rec['prediction']} "
                f"prediction demons (configuration {rec['config_hash']:#010x}); a new "
                "experiment: run `critter calibrate` or upload ranges, then `critter learn`"
            ),
        )

    @bank_app.command("show")
    @command
    def bank_show(
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        toml_out: Annotated[
            Path | None, typer.Option("--toml", help="Also write the horde as a horde file.")
        ] = None,
        show_all: Annotated[bool, typer.Option("--all", help="Every demon of each group.")] = False,
        as_json: JsonOption = False,
    ) -> None:
        """The robot's horde: demons grouped (control by goal, predictions by time scale),
        sorted by progress (most updates, then the smallest recent |δ|)."""
        check_output(toml_out, "--toml", (".toml",))
        with connect(link, key, baud) as robot:
            horde = read_robot_horde(robot)
            if horde is None:
                raise CritterError(
                    "this firmware has the fixed thesis bank, not a horde: `critter status` "
                    "lists its learners"
                )
            cap = robot.get_parameter(ParameterId.HordeCapacity())
            rec = horde_status(robot, horde)
            rec["capacity"] = [cap.control, cap.prediction]
            rec["config_hash"] = robot.config_hash
        if toml_out is not None:
            try:
                toml_out.write_text(horde_toml(horde), encoding="utf-8")
            except OSError as e:
                raise CritterError(
                    f"--toml {toml_out} cannot be written ({e.strerror or e}): choose a path "
                    "you can write"
                ) from None
            rec["toml"] = str(toml_out)
        emit(as_json, rec, lambda: print_horde_status(rec, 10_000 if show_all else 5))

    @bank_app.command("check")
    @command
    def bank_check(
        log_file: Annotated[Path, typer.Argument(help="A log from `critter logs pull`.")],
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Replay the log's recorded horde (fixed point, as the robot) and compare every
        demon's weights with the robot's (CRC-32 of θ then w); exit 1 on any difference."""
        # The log is read before the link opens: a bad file costs no connection.
        logfiles.read(log_file)
        with connect(link, key, baud) as robot:
            rec = check_log(robot, log_file, quiet=as_json)
        emit(
            as_json,
            rec,
            lambda: typer.echo(
                f"{rec['identical']} of {rec['demons']} demons identical to the robot's after "
                f"{rec['decisions']} decisions"
                + "".join(f"\n  differs: demon {d['demon']} {d['name']}" for d in rec["differ"])
            ),
        )
        if not rec["all_identical"]:
            raise typer.Exit(1)
