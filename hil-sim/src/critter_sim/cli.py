"""The ``critter-sim`` command line."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer


class _OneLineErrors(typer.Typer):
    """A usage error (a missing or unknown option, a value out of its range) is one line
    `error: ...` that names the command's --help, exit code 2, like every other refusal here,
    not click's boxed panel. (The host tool's `critter.cli_common.CritterApp` does the same;
    the simulator does not depend on the host tool.)"""

    def __call__(self, *args, **kwargs):
        if kwargs.get("standalone_mode", True) is False:
            return super().__call__(*args, **kwargs)
        try:
            code = super().__call__(*args, **kwargs, standalone_mode=False)
        except typer.Abort:
            sys.exit(130)
        except typer.TyperException as e:
            ctx = getattr(e, "ctx", None)
            if type(e).__name__ == "NoArgsIsHelpError" and ctx is not None:
                typer.echo(ctx.get_help())
                sys.exit(2)
            message = e.format_message() if hasattr(e, "format_message") else str(e)
            exit_code = getattr(e, "exit_code", 1)
            if exit_code == 2:
                message += f" (see `{ctx.command_path if ctx else 'critter-sim'} --help`)"
            typer.echo(f"error: {message}", err=True)
            sys.exit(exit_code)
        sys.exit(code if isinstance(code, int) else 0)


app = _OneLineErrors(help="critter's hardware-in-the-loop simulator.", no_args_is_help=True)

ScenarioOpt = Annotated[
    str, typer.Option("--scenario", "-s", help="built-in scenario name (lab) or a .toml path")
]
SeedOpt = Annotated[
    int | None, typer.Option(help="random seed (default: the scenario's seed)", min=0)
]


def _fail(message: str, code: int = 2) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _check_output(path: Path | None, option: str, suffixes: tuple[str, ...] = ()) -> None:
    """Refuses, before the run, an output file that cannot be written (or of a kind the
    writer does not make)."""
    if path is None:
        return
    if suffixes and path.suffix.lower() not in suffixes:
        _fail(f"{option} {path}: give a file name ending in {' or '.join(suffixes)}")
    if path.is_dir():
        _fail(f"{option} {path} is a directory: give a file path")
    if path.exists():
        if not os.access(path, os.W_OK):
            _fail(f"{option} {path} cannot be written: choose a path you can write")
        return
    try:  # the one sure test: make the file, and take it away again
        with open(path, "x"):
            pass
        path.unlink()
    except OSError as e:
        _fail(f"{option} {path} cannot be written ({e.strerror}): give a file in a directory "
              "you can write")  # fmt: skip


def _load(scenario: str):
    from critter_sim.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(scenario)
    except ScenarioError as e:
        _fail(str(e))


@app.callback()
def main() -> None:
    """Subcommands are verbs; every one has --help."""


@app.command()
def version() -> None:
    """Print the simulator's version."""
    from critter_sim import __version__

    typer.echo(__version__)


@app.command()
def run(
    scenario: ScenarioOpt = "lab",
    seed: SeedOpt = None,
    bus: Annotated[
        str,
        typer.Option(help="slcan (buffered SLCAN over socket:// or a serial port) or virtual"),
    ] = "slcan",
    channel: Annotated[
        str, typer.Option(help="slcan: socket://127.0.0.1:PORT (the firmware listens there)")
    ] = "socket://127.0.0.1:7301",
    lockstep: Annotated[
        bool,
        typer.Option("--lockstep/--realtime", help="wait for the firmware each tick, or 10 ms"),
    ] = True,
    ticks: Annotated[
        int | None, typer.Option(help="ticks (10 ms each) to run; default: until Ctrl-C", min=0)
    ] = None,
    connect_timeout: Annotated[
        float, typer.Option(help="seconds to keep retrying the connection", min=0)
    ] = 10.0,
    reply_timeout: Annotated[
        float, typer.Option(help="lockstep: seconds to wait for the firmware's wheel commands")
    ] = 5.0,
    pipeline: Annotated[
        int,
        typer.Option(
            help="lockstep: ticks per write, the simulator running ahead of the firmware's "
            "answers as far as no tick depends on them (the same world); 0: strict lockstep, "
            "each tick's answers before the next tick",
            min=0,
            max=2,
        ),
    ] = 2,
    loss_rate: Annotated[float, typer.Option(help="fault: lose outgoing frames", min=0, max=1)] = 0,
    corrupt_rate: Annotated[
        float, typer.Option(help="fault: flip a bit in outgoing frames", min=0, max=1)
    ] = 0,
    trajectory: Annotated[
        Path | None, typer.Option(help="write tick,x,y,theta every decision (10 ticks) as CSV")
    ] = None,
    control_port: Annotated[
        int | None,
        typer.Option(
            help="serve the JSON-lines test-control channel on 127.0.0.1:PORT "
            "(0: any free port, printed on stderr)",
            min=0,
            max=65535,
        ),
    ] = None,
    pause_at: Annotated[
        int | None,
        typer.Option(
            help="park the run once it reaches this tick (resume through the control channel)",
            min=0,
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the summary as JSON")] = False,
) -> None:
    """Be the robot's motors and sensor node on the robot bus.

    Exits 0 after --ticks ticks (or on Ctrl-C / SIGTERM) and prints a summary: ticks done,
    frames, commands, overruns. Exit code 2 on a bad scenario, a bus that cannot be opened,
    or (lockstep) a firmware that stops answering.
    """
    from critter_sim.robot_bus import BusRunner, RobotBusError, close_bus, open_bus
    from critter_sim.simulator import Simulator

    if not (math.isfinite(reply_timeout) and reply_timeout > 0):
        _fail(f"--reply-timeout {reply_timeout}: give a finite number of seconds above 0")
    if not (math.isfinite(connect_timeout) and connect_timeout >= 0):
        _fail(f"--connect-timeout {connect_timeout}: give a finite number of seconds, 0 or more")
    if pause_at is not None and control_port is None:
        _fail("--pause-at parks the run until the control channel resumes it: add --control-port")
    _check_output(trajectory, "--trajectory")
    sc = _load(scenario)
    sim = Simulator(sc, seed)
    try:
        can_bus = open_bus(bus, channel, connect_timeout)
    except RobotBusError as e:
        _fail(str(e))
    rows: list[tuple[int, float, float, float]] = []

    def record(s: Simulator) -> None:
        if s.tick % 10 == 0:
            b = s.body
            rows.append((s.tick, b.x, b.y, b.theta))

    runner = BusRunner(
        sim,
        can_bus,
        "lockstep" if lockstep else "realtime",
        reply_timeout=reply_timeout,
        loss_rate=loss_rate,
        corrupt_rate=corrupt_rate,
        on_tick=record if trajectory else None,
        pipeline=pipeline,
    )
    signal.signal(signal.SIGTERM, lambda *_: runner.stop())
    control = None
    if control_port is not None:
        from critter_sim.control import ControlServer

        try:
            control = ControlServer(runner, port=control_port).start()
        except OSError as e:
            close_bus(can_bus)
            _fail(f"cannot serve the control port {control_port}: {e.strerror}")
        typer.echo(f"control port {control.port}", err=True)
    if pause_at is not None:
        runner.pause_at(pause_at)
    error = None
    try:
        runner.run(ticks)
    except KeyboardInterrupt:
        pass
    except RobotBusError as e:
        error = str(e)
    finally:
        if control is not None:
            control.close()
        close_bus(can_bus)
    summary = runner.stats.as_dict()
    summary["tick"] = sim.tick
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        typer.echo(
            f"ran {summary['ticks']} ticks in {summary['wall_s']:.2f} s "
            f"({summary['ticks_per_s']:.0f} ticks/s, {runner.mode}); frames sent "
            f"{summary['frames_sent']}, commands {summary['commands_received']}, overruns "
            f"{summary['overruns']}"
        )
    # The trajectory after the summary, which one that cannot be written keeps.
    failures = [error] if error else []
    if trajectory and (failed := _trajectory_failure(trajectory, rows)):
        failures.append(failed)
    for message in failures[:-1]:
        typer.echo(f"error: {message}", err=True)
    if failures:
        _fail(failures[-1])


@app.command()
def render(
    scenario: ScenarioOpt = "lab",
    out: Annotated[Path, typer.Option(help="PNG file to write")] = Path("top.png"),
    trajectory: Annotated[
        Path | None, typer.Option(help="tick,x,y,theta CSV (from run or oracle --trajectory)")
    ] = None,
) -> None:
    """Draw the scenario (pen, dock, window, heat sources, north) and a path as a PNG."""
    from critter_sim.render import render_top_view

    _check_output(out, "--out", (".png",))
    sc = _load(scenario)
    rows = None
    if trajectory is not None:
        try:
            rows = read_trajectory(trajectory)
        except OSError as e:
            _fail(f"cannot read the trajectory {trajectory}: {e.strerror}")
        except ValueError as e:
            _fail(str(e))
    try:
        render_top_view(sc, out, rows)
    except OSError as e:
        _fail(f"cannot write {out}: {e.strerror}")
    typer.echo(f"wrote {out}")


@app.command()
def timing(
    scenario: ScenarioOpt = "lab",
    out: Annotated[Path, typer.Option(help="PNG file to write")] = Path("timing.png"),
) -> None:
    """Draw the simulator's version of thesis Figures A.4 (a spin command from rest) and A.5
    (random actions at 10, 100 and 500 ms)."""
    from critter_sim.render import render_timing

    _check_output(out, "--out", (".png",))
    sc = _load(scenario)
    try:
        render_timing(sc, out)
    except OSError as e:
        _fail(f"cannot write {out}: {e.strerror}")
    typer.echo(f"wrote {out}")


@app.command()
def oracle(
    scenario: ScenarioOpt = "lab",
    seed: SeedOpt = None,
    sensor: Annotated[
        list[str] | None,
        typer.Option(help="reward sensor name (repeatable); default: the thesis's eight"),
    ] = None,
    steps: Annotated[int, typer.Option(help="decisions (100 ms) per start heading", min=1)] = 250,
    trajectory: Annotated[
        Path | None, typer.Option(help="write the path of the first sensor's runs as CSV")
    ] = None,
    baseline: Annotated[
        bool, typer.Option(help="also evaluate the thesis random behaviour for comparison")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print results as JSON")] = False,
) -> None:
    """The oracle's average normalized reward under the §5.2.8 evaluation (calibrate, then
    250 steps from each of 3 start headings), per reward sensor."""
    from critter_protocol.sensors import SENSOR_NAMES
    from critter_sim.oracle import THESIS_REWARD_SENSORS, oracle_evaluation

    _check_output(trajectory, "--trajectory")
    sc = _load(scenario)
    names = sensor or list(THESIS_REWARD_SENSORS)
    for name in names:
        if name not in SENSOR_NAMES:
            _fail(f"unknown sensor {name!r}; valid names: {', '.join(SENSOR_NAMES)}")
    results, randoms = [], []
    for i, name in enumerate(names):
        rows = [] if (trajectory and i == 0) else None
        results.append(oracle_evaluation(sc, name, seed=seed, steps=steps, trajectory=rows))
        if rows is not None:
            write_trajectory(trajectory, rows)
        if baseline:
            randoms.append(oracle_evaluation(sc, name, seed=seed, steps=steps, baseline=True))
    if as_json:
        from dataclasses import asdict

        out = [asdict(r) for r in results]
        for row, rnd in zip(out, randoms, strict=False):
            row["random_behaviour_reward"] = rnd.average_reward
        typer.echo(json.dumps(out, indent=2))
        return
    head = f"{'sensor':<13}{'behaviour':<12}{'target':>8}{'oracle':>9}"
    typer.echo(head + (f"{'random':>9}" if baseline else "") + "  oracle per start")
    for i, r in enumerate(results):
        per = " ".join(f"{v:.3f}" for v in r.per_start)
        rnd = f"{randoms[i].average_reward:>9.3f}" if baseline else ""
        typer.echo(
            f"{r.sensor:<13}{r.mode:<12}{r.target_heading_deg:>7.0f}°{r.average_reward:>9.3f}"
            f"{rnd}  {per}"
        )


def write_trajectory(path: Path, rows) -> None:
    """Write the path as a tick,x,y,theta CSV; exits with a one-line error if it cannot."""
    if failed := _trajectory_failure(path, rows):
        _fail(failed)


def _trajectory_failure(path: Path, rows) -> str | None:
    """Write the path as a tick,x,y,theta CSV; the error to print if it cannot be written."""
    try:
        _write_trajectory(path, rows)
    except OSError as e:
        return f"cannot write the trajectory {path}: {e.strerror or e}"
    return None


def _write_trajectory(path: Path, rows) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tick", "x", "y", "theta"])
        for tick, x, y, theta in rows:
            w.writerow([tick, f"{x:.4f}", f"{y:.4f}", f"{theta:.4f}"])


def read_trajectory(path: Path) -> list[tuple[int, float, float, float]]:
    """Read a tick,x,y,theta CSV (as ``run --trajectory`` writes); raises ValueError."""
    rows = []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        try:
            missing = {"x", "y", "theta"} - set(reader.fieldnames or ())
            if missing:
                raise ValueError(f"{path}: the CSV header lacks {', '.join(sorted(missing))}")
            for i, row in enumerate(reader, start=2):
                try:
                    rows.append(
                        (int(row.get("tick") or 0), float(row["x"]), float(row["y"]),
                         float(row["theta"]))
                    )  # fmt: skip
                except (TypeError, ValueError):
                    raise ValueError(f"{path}: line {i} is not numbers: {row}") from None
                if not all(math.isfinite(v) for v in rows[-1][1:]):
                    raise ValueError(f"{path}: line {i} has a non-finite number")
        except UnicodeDecodeError:
            raise ValueError(
                f"{path} is not UTF-8 text: give a tick,x,y,theta CSV as run --trajectory writes"
            ) from None
        except csv.Error as e:
            raise ValueError(f"{path}: line {reader.line_num + 1} is not CSV ({e})") from None
    return rows


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
