"""Firmware + simulator pairs: one firmware process (native or QEMU) with the simulator attached
to its robot-bus port in lockstep, and the simulator's control channel for poses."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from critter.errors import CritterError
from critter.robot import Robot
from critter.settings import Settings

ROOT = Path(__file__).resolve().parents[4]
THUMB = "thumbv7em-none-eabihf"
DEV_KEY_FILE = ROOT / "firmware" / "app" / "dev-key.txt"
BOARDS = ("native", "qemu")


def target_dir() -> Path:
    return Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))


def firmware_path(board: str) -> Path:
    if board == "native":
        return target_dir() / "release" / "critter-native"
    return target_dir() / THUMB / "release" / "critter-qemu"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Runs a command with SIGINT ignored: an ignored signal stays ignored through exec (the native
# firmware keeps it so; Python, critter-sim, installs no handler for a SIGINT it finds ignored).
IGNORE_CTRL_C = ["/bin/sh", "-c", 'trap "" INT; exec "$@"', "sh"]

# Ends a pair's process with SIGTERM when the demo dies, a SIGKILL included, where a killed
# demo left its firmware and simulator running: Linux's parent-death signal, set by
# util-linux's setpriv before it execs (the setting stays through exec). It follows the
# thread that started the child, so only children started on the demo's main thread take it.
# Where setpriv is missing, a killed demo's children outlive it.
DIE_WITH_DEMO = ["setpriv", "--pdeathsig", "TERM", "--"] if shutil.which("setpriv") else []


def _drain(stream, path: Path) -> None:
    with path.open("a") as out:
        for line in stream:
            out.write(line)
            out.flush()


def _stop(proc: subprocess.Popen | None, sig: int = signal.SIGTERM, wait: float = 5.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(timeout=wait)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@dataclass
class Pair:
    """A running firmware and its simulator. `stop()` ends both (the simulator first, so it
    writes its trajectory). Both ignore SIGINT (`IGNORE_CTRL_C`), so that a Ctrl-C at the
    terminal, which reaches the demo's whole process group, leaves them to the demo: it puts
    every robot in Idle before it stops them. They stay in the demo's group, so a hangup or a
    SIGTERM to the group ends them with it, and a demo killed outright ends them by their
    parent-death signal (`DIE_WITH_DEMO`). (QEMU takes SIGINT itself: a Ctrl-C ends it, and
    the demo then finds its firmware gone.)"""

    index: int
    board: str
    scenario: str
    seed: int
    logs: Path
    firmware: subprocess.Popen | None = None
    sim: subprocess.Popen | None = None
    host_port: int = 0
    bus_port: int = 0
    control_port: int = 0
    key_file: Path = DEV_KEY_FILE
    # The world parks at this tick and waits there for the first command (see `hold`).
    park_at: int | None = None
    threads: list[threading.Thread] = field(default_factory=list)

    @property
    def name(self) -> str:
        return f"pair{self.index}"

    @property
    def link(self) -> str:
        return f"tcp://127.0.0.1:{self.host_port}"

    @property
    def sim_control(self) -> str:
        return f"127.0.0.1:{self.control_port}"

    @property
    def trajectory(self) -> Path:
        return self.logs / f"{self.name}-trajectory.csv"

    def settings(self, timeout: float = 1.0) -> Settings:
        return Settings(link=self.link, key_file=self.key_file, timeout=timeout)

    def connect(self) -> Robot:
        return Robot.connect(self.settings())

    def env(self) -> dict[str, str]:
        return {**os.environ, "CRITTER_LINK": self.link, "CRITTER_KEY": str(self.key_file)}

    # ------------------------------------------------------------ start and stop
    def start(self) -> Pair:
        self.logs.mkdir(parents=True, exist_ok=True)
        image = firmware_path(self.board)
        if not image.is_file():
            raise CritterError(
                f"no {self.board} firmware at {image}: `make demo` builds it (or "
                + (
                    "`cargo build --release -p critter-board-native`)"
                    if self.board == "native"
                    else "`make firmware-qemu`)"
                )
            )
        err = (self.logs / f"{self.name}-firmware.log").open("w")
        if self.board == "native":
            self.firmware = subprocess.Popen(
                [*DIE_WITH_DEMO, *IGNORE_CTRL_C, str(image), "--host-port", "0", "--bus-port", "0",
                 "--key-file", str(self.key_file)],
                stdout=subprocess.PIPE, stderr=err, text=True,
            )  # fmt: skip
            assert self.firmware.stdout is not None
            line = self.firmware.stdout.readline().split()
            ports = dict(p.split("=") for p in line if "=" in p)
            if "host" not in ports:
                raise CritterError(
                    f"the native firmware did not start (see {err.name}): {' '.join(line)}"
                )
            self.host_port, self.bus_port = int(ports["host"]), int(ports["bus"])
            t = threading.Thread(
                target=_drain,
                args=(self.firmware.stdout, self.logs / f"{self.name}-firmware.out"),
                daemon=True,
            )
            t.start()
            self.threads.append(t)
        else:
            if shutil.which("qemu-system-arm") is None:
                raise CritterError("qemu-system-arm is missing: `make setup` installs it")
            self.host_port, self.bus_port = free_port(), free_port()
            self.firmware = subprocess.Popen(
                [*DIE_WITH_DEMO, str(ROOT / "firmware" / "boards" / "qemu" / "run-qemu.sh"),
                 str(image), str(self.host_port), str(self.bus_port)],
                stdout=err, stderr=subprocess.STDOUT, text=True,
            )  # fmt: skip
        self.control_port = free_port()
        sim = shutil.which("critter-sim") or str(Path(sys.executable).parent / "critter-sim")
        cmd = [sim, "run", "--scenario", self.scenario, "--seed", str(self.seed), "--bus",
               "slcan", "--channel", f"socket://127.0.0.1:{self.bus_port}", "--lockstep",
               "--control-port", str(self.control_port), "--trajectory", str(self.trajectory),
               "--connect-timeout", "30", "--json"]  # fmt: skip
        if self.park_at is not None:
            cmd += ["--pause-at", str(self.park_at)]
        self.sim = subprocess.Popen(
            [*DIE_WITH_DEMO, *IGNORE_CTRL_C, *cmd],
            stdout=(self.logs / f"{self.name}-sim.json").open("w"),
            stderr=(self.logs / f"{self.name}-sim.log").open("w"),
            text=True,
        )
        self._wait_up()
        return self

    def _wait_up(self, timeout: float = 60.0) -> None:
        """Until the simulator's control channel answers and the firmware has seen ticks."""
        deadline = time.monotonic() + timeout
        while True:
            for proc, what in ((self.firmware, "firmware"), (self.sim, "simulator")):
                if proc is not None and proc.poll() is not None:
                    raise CritterError(
                        f"the {what} of {self.name} exited with code {proc.returncode} while "
                        f"starting; see {self.logs}/{self.name}-*.log"
                    )
            try:
                state = self.control(op="state")
                if state["state"]["tick"] > 0:
                    break
            except (OSError, ValueError, KeyError):
                pass
            if time.monotonic() > deadline:
                raise CritterError(
                    f"{self.name}: the simulator did not start ticking in {timeout:g} s; see "
                    f"{self.logs}/{self.name}-sim.log"
                )
            time.sleep(0.2)
        with self.connect() as robot:
            robot.wait_for(lambda s: s.tick > 0, timeout, "the simulator's first ticks")

    def control(self, **request) -> dict:
        """One request on the simulator's control channel (a short connection)."""
        with socket.create_connection(("127.0.0.1", self.control_port), timeout=5.0) as s:
            f = s.makefile("rw")
            f.write(json.dumps(request) + "\n")
            f.flush()
            reply = json.loads(f.readline() or "{}")
        if not reply.get("ok"):
            raise CritterError(f"{self.name}: the simulator refused {request}: {reply}")
        return reply

    # ------------------------------------------------------------ a world held between phases
    # A lockstep world runs on while the robot idles and the host works between two phases,
    # for as many ticks as the host happens to take, and a phase that starts on another tick
    # meets other sensor noise. Held parked between phases, the world lets each phase start on
    # a tick fixed by the seed: a seed's calibration and learning come out the same, bit for bit.
    def parked(self) -> tuple[int, bool]:
        """The world's tick and whether it is parked."""
        reply = self.control(op="state")
        return int(reply["state"]["tick"]), bool(reply.get("parked"))

    def run_to(self, tick: int) -> None:
        """Let a parked world run on until `tick`, and park it there."""
        self.control(op="pause_at", tick=tick)
        self.control(op="resume")

    def resume(self) -> None:
        self.control(op="resume")

    def hold(self, robot: Robot, timeout: float = 120.0) -> int:
        """Until the world is parked (the robot link kept alive meanwhile); its tick."""
        deadline = time.monotonic() + timeout
        while True:
            tick, parked = self.parked()
            if parked:
                return tick
            if time.monotonic() > deadline:
                raise CritterError(
                    f"{self.name}: the simulator did not park in {timeout:g} s (tick {tick}); "
                    f"see {self.logs}/{self.name}-sim.log"
                )
            robot.pump(0.05)

    def settle(self, robot: Robot, done, what: str, step: int = 100, limit: int = 6000) -> int:
        """Run a parked world on `step` ticks at a time until `done(robot.status())`, at most
        `limit` ticks; the world is parked again at the end. Returns its tick."""
        tick = self.hold(robot)
        start = tick
        while not done(robot.status()):
            if tick - start >= limit:
                raise CritterError(f"{self.name}: no {what} after {limit} ticks")
            self.run_to(tick + step)
            tick = self.hold(robot)
        return tick

    def sim_tick(self) -> int | None:
        try:
            return int(self.control(op="state")["state"]["tick"])
        except (OSError, ValueError, KeyError, CritterError):
            return None

    def alive(self) -> bool:
        return all(p is not None and p.poll() is None for p in (self.firmware, self.sim))

    def stop(self) -> None:
        _stop(self.sim)
        _stop(self.firmware)
        for t in self.threads:
            t.join(timeout=1.0)
