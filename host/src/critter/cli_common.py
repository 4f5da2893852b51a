"""What every robot command shares: the connection options, `--json`, and errors as one line
with exit code 2 (never a traceback)."""

from __future__ import annotations

import functools
import json
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from critter import rundir
from critter.errors import CritterError
from critter.robot import Robot

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

LinkOption = Annotated[
    str | None,
    typer.Option(
        "--link",
        help="The robot link: a serial device (/dev/ttyUSB0, with --baud), socket://HOST:PORT, "
        "rfc2217://HOST:PORT or tcp://HOST:PORT. Default: CRITTER_LINK, else link in "
        "./critter.toml.",
        show_default=False,
    ),
]
KeyOption = Annotated[
    Path | None,
    typer.Option(
        "--key",
        help="The robot's signing key file. Default: CRITTER_KEY, else key in ./critter.toml.",
        show_default=False,
    ),
]
BaudOption = Annotated[
    int | None,
    typer.Option(
        "--baud", help="Serial baud rate (serial devices only). Default 115200.", show_default=False
    ),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object for scripts.")]


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def motion_signals() -> None:
    """A command that moves the robot must always answer Ctrl-C (and SIGTERM, and the hangup of
    its terminal) by stopping it, even when started with SIGINT ignored (a background job of a
    non-interactive shell)."""
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    # (a hangup that `nohup` asked to be ignored stays ignored)
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        signal.signal(signal.SIGHUP, _interrupt)


# `critter --serve PATH`, set by the top-level callback for the command that follows.
SERVE_SOCKET: list[Path | None] = [None]


def connect(link: str | None, key: Path | None, baud: int | None) -> Robot:
    """The robot: through `critter serve` when one runs, else the link (critter.Robot.open)."""
    robot = Robot.open(link, key, baud, serve=SERVE_SOCKET[0])
    if rundir.CURRENT[0] is not None:
        rundir.CURRENT[0].saw_robot(robot)
    return robot


class CritterApp(typer.Typer):
    """The `critter` command line: a usage error (a missing argument, an unknown option, a value
    of the wrong type or out of its range) is one line `error: ...` that names the command's
    --help, exit code 2, as every other refusal is, instead of click's boxed panel."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if kwargs.get("standalone_mode", True) is False:
            return super().__call__(*args, **kwargs)
        try:
            code = super().__call__(*args, **kwargs, standalone_mode=False)
        except typer.Abort:
            typer.echo("interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except typer.TyperException as e:  # click's exceptions, UsageError (exit 2) among them
            if type(e).__name__ == "NoArgsIsHelpError":  # `critter` alone: its help
                typer.echo(e.ctx.get_help())
                sys.exit(EXIT_USAGE)
            message = e.format_message() if hasattr(e, "format_message") else str(e)
            exit_code = getattr(e, "exit_code", 1)
            ctx = getattr(e, "ctx", None)
            if exit_code == EXIT_USAGE:
                where = ctx.command_path if ctx is not None else "critter"
                message += f" (see `{where} --help`)"
            typer.echo(f"error: {message}", err=True)
            sys.exit(exit_code)
        # Without standalone mode click returns the exit code of a typer.Exit, or the command's
        # own return value (None) when it ends normally.
        sys.exit(code if isinstance(code, int) else 0)


def path_error(e: OSError) -> str:
    """One line for a file that cannot be read or written, naming the path and what to do."""
    name = e.filename if e.filename is not None else "a file"
    if isinstance(e, IsADirectoryError):
        return f"{name} is a directory: give a file path"
    if isinstance(e, FileNotFoundError):
        return f"{name}: no such file or directory: check the path (its directory must exist)"
    if isinstance(e, PermissionError):
        return f"{name}: permission denied: choose a path you can read and write"
    return f"{name}: {e.strerror or e}: check the path"


# The picture formats a --plot path may end in (matplotlib's savefig writes them).
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def check_output(path: Path | None, option: str, suffixes: tuple[str, ...] = ()) -> None:
    """Refuses, before any work, an output path that cannot be written: a directory, one in
    a directory that does not exist or cannot be written, or (with `suffixes`) a name that ends
    in none of them."""
    if path is None:
        return
    if suffixes and path.suffix.lower() not in suffixes:
        raise CritterError(f"{option} {path}: give a file name ending in {', '.join(suffixes)}")
    if path.is_dir():
        raise CritterError(f"{option} {path} is a directory: give a file path")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise CritterError(
            f"{option} {path}: the directory {parent} does not exist; create it first"
        )
    if path.exists():
        if not os.access(path, os.W_OK):
            raise CritterError(f"{option} {path} cannot be written: choose a path you can write")
        return
    try:  # the one sure test: make the file, and take it away again
        with open(path, "x"):
            pass
        path.unlink()
    except OSError as e:
        raise CritterError(
            f"{option} {path} cannot be written ({e.strerror}): choose a path you can write"
        ) from None


def make_output_dir(path: Path, option: str) -> None:
    """Makes, before any work, a directory a command will write into (its parents too), and
    refuses a file in its place or a directory that cannot be made or written."""
    if path.exists() and not path.is_dir():
        raise CritterError(f"{option} {path} is a file: give a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".critter-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise CritterError(
            f"{option} {path} cannot be made or written ({e.strerror}): choose a directory you "
            "can write"
        ) from None


def fail(message: str, code: int = EXIT_USAGE) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def command(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a command: CritterError and anything unexpected become one line and exit 2."""

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        """With a run directory (critter.rundir) for the commands that make results."""
        if fn.__name__ not in rundir.RUN_COMMANDS:
            return _run(*args, **kwargs)
        this = rundir.CURRENT[0] = rundir.Run(fn.__name__)
        code = 0
        try:
            return _run(*args, **kwargs)
        except typer.Exit as e:
            code = e.exit_code
            raise
        except BaseException:
            code = 1
            raise
        finally:
            rundir.CURRENT[0] = None
            if this.result is not None or this.robot is not None:
                this.finish(code)

    def _run(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, SystemExit):
            raise
        except CritterError as e:
            raise fail(str(e)) from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except OSError as e:
            # A path the user gave that cannot be read or written (the link's own errors are
            # CritterErrors already).
            raise fail(path_error(e)) from None
        except Exception as e:  # a bug: still one line, with what to report
            raise fail(
                f"unexpected {type(e).__name__}: {e} (a critter bug: report it with the command)"
            ) from None

    return run


def emit(as_json: bool, data: dict, human: Callable[[], None]) -> None:
    if rundir.CURRENT[0] is not None:
        rundir.CURRENT[0].result = data
    if as_json:
        sys.stdout.write(json.dumps(data, sort_keys=True) + "\n")
    else:
        human()
