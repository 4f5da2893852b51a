"""`critter keys`: the robot's signing key (HMAC-SHA256, 32 bytes as 64 hex digits)."""

from __future__ import annotations

import enum
import os
from pathlib import Path
from typing import Annotated

import typer

from critter.cli_common import JsonOption, command, emit
from critter.errors import CritterError
from critter_protocol.auth import Key
from critter_protocol.errors import KeyFileError

app = typer.Typer(help="Make and install the robot's signing key.", no_args_is_help=True)

KEY_MODE = 0o600
# Where `keys install --board B` puts the key: the native board reads it with --key-file, the
# QEMU image at boot through semihosting (run-qemu.sh --key-file, firmware/boards/qemu/src/key.rs),
# a real board's image has it compiled in by `make flash KEY_FILE=...`
# (firmware/boards/stm32f429i-disc1/build.rs).
NATIVE_KEY_PATH = Path("~/.config/critter/native.key")
QEMU_KEY_PATH = Path("~/.config/critter/qemu.key")
DISC1_KEY_PATH = Path("~/.config/critter/stm32f429i-disc1.key")


class Board(enum.StrEnum):
    native = "native"
    qemu = "qemu"
    stm32f429i_disc1 = "stm32f429i-disc1"


DEFAULT_KEY_PATHS = {
    Board.native: NATIVE_KEY_PATH,
    Board.qemu: QEMU_KEY_PATH,
    Board.stm32f429i_disc1: DISC1_KEY_PATH,
}


def write_key_file(path: Path, text: str, force: bool) -> None:
    """Write a key file readable only by its owner; refuse to replace one without force."""
    path = path.expanduser()
    if path.is_dir():
        raise CritterError(f"{path} is a directory: give the key file's path")
    if path.exists() and not force:
        raise CritterError(f"{path} exists: pass --force to replace the key (the old one is lost)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CritterError(
            f"cannot make {path.parent} for the key ({e.strerror}): choose a directory you can "
            "write"
        ) from None
    tmp = path.with_name(path.name + ".tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, KEY_MODE)
    except OSError as e:
        raise CritterError(
            f"cannot write {path} ({e.strerror}): choose a path you can write"
        ) from None
    try:
        try:
            os.fchmod(fd, KEY_MODE)
            os.write(fd, text.encode("ascii"))
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        # No copy of a secret is left behind when the key cannot be put in place.
        tmp.unlink(missing_ok=True)
        raise


@app.command("new")
@command
def keys_new(
    path: Annotated[Path, typer.Argument(help="Where to write the key file (0600).")],
    force: Annotated[bool, typer.Option(help="Replace an existing key file.")] = False,
    as_json: JsonOption = False,
) -> None:
    """Write a new random key; the firmware boards take the same file."""
    write_key_file(path, Key.generate().to_file_text(), force)
    emit(as_json, {"path": str(path), "mode": "0600"}, lambda: typer.echo(f"wrote {path} (0600)"))


@app.command("install")
@command
def keys_install(
    key: Annotated[Path, typer.Argument(help="The key file to install (from `keys new`).")],
    board: Annotated[Board, typer.Option(help="Which board takes the key.")],
    to: Annotated[
        Path | None,
        typer.Option(
            help=f"Destination; default {NATIVE_KEY_PATH} (native), {QEMU_KEY_PATH} (qemu) or "
            f"{DISC1_KEY_PATH} (stm32f429i-disc1)."
        ),
    ] = None,
    force: Annotated[bool, typer.Option(help="Replace a key already installed.")] = False,
    as_json: JsonOption = False,
) -> None:
    """Put the key where a board reads it; refuses to replace an installed key without --force."""
    try:
        parsed = Key.from_file(key)
    except KeyFileError as e:
        raise CritterError(f"{e}; `critter keys new FILE` writes a valid key") from None
    dest = (to or DEFAULT_KEY_PATHS[board]).expanduser().absolute()
    if board == Board.qemu and any(c.isspace() or c == "," for c in str(dest)):
        raise CritterError(
            f"{dest}: QEMU's semihosting arguments cannot carry a path with spaces or commas; "
            "pass --to with a plain path"
        )
    write_key_file(dest, parsed.to_file_text(), force)
    if board == Board.qemu:
        run = f"firmware/boards/qemu/run-qemu.sh --key-file {dest}"
    elif board == Board.stm32f429i_disc1:
        run = f"make flash BOARD=stm32f429i-disc1 KEY_FILE={dest}"
    else:
        run = f"critter-native --host-port 7000 --bus-port 7001 --key-file {dest}"
    then = "flash" if board == Board.stm32f429i_disc1 else "start"
    emit(
        as_json,
        {"board": board.value, "path": str(dest), "run": run},
        lambda: typer.echo(f"installed the key at {dest} (0600); {then} the board with\n  {run}"),
    )
