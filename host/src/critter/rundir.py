"""Run directories: every run of a command that makes results (learn, calibrate, trial, replay,
logs pull, weights pull) writes `runs/<UTC time>-<command>/` in the working directory
(`CRITTER_RUNS` names another root; `CRITTER_RUNS=off` writes none) with

- `run.json`: the command line, working directory, start and end (UTC), exit code, the host
  version, the firmware's build identity from its HelloAck (version, configuration hash) and
  link when the command reached a robot, the command's result (what `--json` prints), and every
  input and output file named in it with its size and SHA-256;
- a copy of each output file the run wrote (up to COPY_LIMIT bytes each), so inputs,
  configuration, outputs and logs of one run stay together.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

RUNS_ENV = "CRITTER_RUNS"
RUN_ROOT = "runs"
COPY_LIMIT = 64 * 1024 * 1024
RUN_COMMANDS = {"learn", "calibrate", "trial", "replay", "logs_pull", "weights_pull"}
# Result keys that name files a command read; every other file named in a result it wrote.
INPUT_KEYS = {"log", "bank", "checkpoint", "uploaded"}


class Run:
    """The run directory of one command, filled in as the command goes."""

    def __init__(self, command: str) -> None:
        self.command = command
        self.started = time.time()
        self.result: dict | None = None
        self.robot: dict | None = None

    def saw_robot(self, robot: Any) -> None:
        with contextlib.suppress(Exception):
            self.robot = {
                "link": robot.link,
                "firmware_version": robot.firmware_version,
                "config_hash": robot.config_hash,
            }

    def finish(self, exit_code: int) -> Path | None:
        root = os.environ.get(RUNS_ENV, "")
        if root.lower() == "off":
            return None
        stamp = datetime.fromtimestamp(self.started, UTC).strftime("%Y%m%dT%H%M%SZ")
        try:
            # (Path.cwd() fails in a directory removed while the command ran)
            base = Path(root) if root else Path.cwd() / RUN_ROOT
            base.mkdir(parents=True, exist_ok=True)
            n = 0
            while (d := base / f"{stamp}-{self.command}{f'-{n}' if n else ''}").exists():
                n += 1
            d.mkdir()
            files = []
            for key, path in sorted(_paths(self.result)):
                p = Path(path)
                if not p.is_file() or p.resolve().is_relative_to(d.resolve()):
                    continue
                written = key not in INPUT_KEYS
                entry = {"path": str(p), "bytes": p.stat().st_size, "sha256": _sha256(p)}
                entry["role"] = "output" if written else "input"
                if written and p.stat().st_size <= COPY_LIMIT:
                    copy = d / p.name
                    if not copy.exists():
                        shutil.copy2(p, copy)
                        entry["copy"] = copy.name
                files.append(entry)
            from critter import __version__

            record = {
                "command": self.command.replace("_", " "),
                "argv": sys.argv,
                "cwd": str(Path.cwd()),
                "started": _utc(self.started),
                "finished": _utc(time.time()),
                "exit_code": exit_code,
                "host_version": __version__,
                "robot": self.robot,
                "result": self.result,
                "files": files,
            }
            (d / "run.json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
            return d
        except OSError as e:  # a run directory never fails the command that made its results
            print(f"warning: no run directory written ({e})", file=sys.stderr)
            return None


def _utc(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat()


def _sha256(p: Path) -> str:
    h = hashlib.sha256()
    with p.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _paths(obj: Any, key: str = "") -> set[tuple[str, str]]:
    """(key, path) of every string in a result that names an existing file."""
    out: set[tuple[str, str]] = set()
    if isinstance(obj, dict):
        for k, v in obj.items():
            out |= _paths(v, k)
    elif isinstance(obj, list):
        for v in obj:
            out |= _paths(v, key)
    elif isinstance(obj, str) and obj and len(obj) < 4096:
        with contextlib.suppress(OSError, ValueError):
            if Path(obj).is_file():
                out.add((key, obj))
    return out


# The run of the command being executed (one command per process, or per CliRunner invoke).
CURRENT: list[Run | None] = [None]
