"""Where the robot is and which key signs for it: `--link`/`--key`, else `CRITTER_LINK` /
`CRITTER_KEY`, else `critter.toml` in the working directory.

`critter.toml`::

    link = "tcp://127.0.0.1:7000"   # or "/dev/ttyUSB0", "socket://host:port", "rfc2217://host:port"
    baud = 115200                   # serial devices only
    key = "robot.key"               # relative to the file's folder
    timeout = 1.0                   # seconds to wait for each answer (CRITTER_TIMEOUT)
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from critter.errors import CritterError

CONFIG_FILE = "critter.toml"
DEFAULT_BAUD = 115_200
DEFAULT_TIMEOUT_S = 1.0
LINK_SCHEMES = ("tcp://", "socket://", "rfc2217://")


@dataclass(frozen=True)
class Settings:
    link: str
    key_file: Path
    baud: int = DEFAULT_BAUD
    # Seconds to wait for each answer before the command is sent again.
    timeout: float = DEFAULT_TIMEOUT_S


def _config_file(cwd: Path) -> dict:
    path = cwd / CONFIG_FILE
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))  # (a byte-order mark taken)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CritterError(f"cannot read {path}: {e}; fix or remove the file") from None
    unknown = sorted(set(data) - {"link", "baud", "key", "timeout"})
    if unknown:
        raise CritterError(
            f"{path} has unknown keys {unknown}: it takes only link, baud, key and timeout"
        )
    for name, kind in (("link", str), ("key", str), ("baud", int), ("timeout", (int, float))):
        if name in data and (not isinstance(data[name], kind) or isinstance(data[name], bool)):
            raise CritterError(f"{path}: {name} has the wrong type")
    for name in ("link", "key"):
        if name in data and (not data[name] or "\0" in data[name]):
            raise CritterError(f"{path}: {name} = {data[name]!r} is not a {name}: fix or remove it")
    if "key" in data:
        data["key"] = str((path.parent / Path(data["key"]).expanduser()).resolve())
    return data


def check_link(link: str) -> str:
    """A link string's form, checked before anything is opened."""
    if "://" in link:
        if not link.startswith(LINK_SCHEMES):
            raise CritterError(
                f"link {link!r}: use a serial device (/dev/ttyUSB0), tcp://host:port, "
                "socket://host:port or rfc2217://host:port"
            )
        if link.startswith(("tcp://", "socket://", "rfc2217://")):
            _host, sep, port = link.split("://", 1)[1].rpartition(":")
            if not sep or not (port.isascii() and port.isdigit()):
                scheme = link.split("://", 1)[0]
                raise CritterError(f"link {link!r} needs a port: {scheme}://host:port")
            if not 0 < int(port) < 65536:
                raise CritterError(f"link {link!r}: the port {port} is not in 1..65535")
    elif not link:
        raise CritterError("the link is empty: pass --link /dev/ttyUSB0 or tcp://host:port")
    if "\0" in link:
        raise CritterError(f"link {link!r} holds a NUL character: pass --link /dev/ttyUSB0 or "
                           "tcp://host:port")  # fmt: skip
    return link


def resolve(
    link: str | None,
    key: Path | None,
    baud: int | None,
    *,
    cwd: Path | None = None,
    environ: dict[str, str] | None = None,
) -> Settings:
    """Flags first, then the environment, then critter.toml."""
    env = os.environ if environ is None else environ
    conf = _config_file(cwd or Path.cwd())
    link = link or env.get("CRITTER_LINK") or conf.get("link")
    if not link:
        raise CritterError(
            "no robot link: pass --link tcp://HOST:PORT (or a serial device), set CRITTER_LINK, "
            f'or write link = "..." in {CONFIG_FILE}'
        )
    key_text = str(key) if key else env.get("CRITTER_KEY") or conf.get("key")
    if not key_text:
        raise CritterError(
            'no signing key: pass --key FILE, set CRITTER_KEY, or write key = "FILE" in '
            f"{CONFIG_FILE} (`critter keys new FILE` makes one)"
        )
    key_file = Path(key_text).expanduser()
    if key_file.is_dir():
        raise CritterError(f"key file {key_file} is a directory: give the key file in it")
    if not key_file.is_file():
        raise CritterError(
            f"key file {key_file} does not exist: `critter keys new {key_file}` makes one"
        )
    # (`is None`, not `or`: a 0 from the file is out of range, not a request for the default)
    if baud is None:
        baud = conf.get("baud", DEFAULT_BAUD)
    if not 300 <= baud <= 12_000_000:
        raise CritterError(f"baud {baud} is out of range: use a rate such as 115200")
    timeout_text = env.get("CRITTER_TIMEOUT") or conf.get("timeout", DEFAULT_TIMEOUT_S)
    try:
        timeout = float(timeout_text)
    except ValueError:
        raise CritterError(f"CRITTER_TIMEOUT {timeout_text!r} is not a number of seconds") from None
    if not 0.01 <= timeout <= 60:
        raise CritterError(f"timeout {timeout:g} s is out of range: use 0.01 to 60 seconds")
    return Settings(link=check_link(link), key_file=key_file, baud=baud, timeout=timeout)
