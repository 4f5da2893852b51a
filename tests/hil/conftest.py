"""Hardware-in-the-loop harness: the firmware (native build or QEMU image) and the simulator as
real processes on loopback, and a test client written on critter_protocol's LinkClient.

The firmware is always the TCP server of both links (ARCHITECTURE.md, time model); the
simulator connects to the robot-bus port and runs in lockstep, the client to the host-link port.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import types
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from critter_protocol import step_log as step_log_format
from critter_protocol.auth import Key
from critter_protocol.client import LinkClient, SocketTransport
from critter_protocol.messages import (
    Command,
    Frame,
    LogChunk,
    LogList,
    Mode,
    Parameter,
    ParameterId,
    StateDrop,
    Status,
    WeightVector,
)

ROOT = Path(__file__).resolve().parents[2]
THUMB = "thumbv7em-none-eabihf"
DEV_KEY_FILE = ROOT / "firmware" / "app" / "dev-key.txt"


def target_dir() -> Path:
    return Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))


def cargo_build(args: list[str]) -> None:
    subprocess.run(["cargo", "build", "--release", "-q", *args], cwd=ROOT, check=True)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connect(port: int, timeout: float = 10.0) -> socket.socket:
    """Connect to a firmware port, retrying while it starts."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return sock
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def stop_process(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@dataclass
class Robot:
    """A running firmware with a connected, handshaken client."""

    client: LinkClient
    process: subprocess.Popen
    host_port: int
    bus_port: int
    drops: list[StateDrop] = field(default_factory=list)
    _last_heartbeat: float = 0.0

    def on_frame(self, frame: Frame) -> None:
        if isinstance(frame.message, StateDrop):
            self.drops.append(frame.message)
            if len(self.drops) > 20_000:
                del self.drops[:10_000]

    def alive(self) -> bool:
        return self.process.poll() is None

    def heartbeat(self) -> None:
        """Keep the host link alive: only signed messages refresh the robot's safety timer
        (an unsigned Heartbeat does not), so this is a signed GetStatus every 100 ms."""
        now = time.monotonic()
        if now - self._last_heartbeat > 0.1:
            self._last_heartbeat = now
            self.client.command(Command.GetStatus(), sign=True)

    def command(self, body: Command, **kw):
        self.heartbeat()
        return self.client.command(body, **kw)

    def status(self) -> Status:
        return self.command(Command.GetStatus())

    def pump(self, seconds: float) -> None:
        """Keep the link alive (heartbeats, drops read) for a while."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.heartbeat()
            for f in self.client.poll():
                self.on_frame(f)

    def wait_for(self, done: Callable[[Status], bool], timeout: float, what: str) -> Status:
        deadline = time.monotonic() + timeout
        while True:
            s = self.status()
            if done(s):
                return s
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}; last {s}")
            self.pump(0.05)

    def set_mode(self, mode: Mode) -> None:
        self.command(Command.SetMode(mode=mode))

    def parameter(self, pid: ParameterId) -> Parameter:
        return self.command(Command.GetParameter(id=pid))

    def learner_status(self, k: int):
        return self.command(Command.GetLearnerStatus(learner=k))

    def pull_log(self) -> tuple[LogList, bytes]:
        """The whole log as bytes, each reply's CRC checked."""
        logs = self.command(Command.ListLogs())
        info = logs.logs[0]
        data = bytearray()
        offset = info.start
        while offset < info.end:
            chunk: LogChunk = self.command(Command.ReadLog(log=0, offset=offset, len=128))
            assert chunk.offset == offset and chunk.epoch == info.epoch
            assert zlib.crc32(bytes(chunk.data)) & 0xFFFFFFFF == chunk.crc, "reply CRC"
            data += bytes(chunk.data)
            offset += len(chunk.data)
        return logs, bytes(data)

    def read_weights(self, k: int, vector: WeightVector) -> list[int]:
        values: list[int] = []
        total = None
        while total is None or len(values) < total:
            chunk = self.command(
                Command.ReadWeights(learner=k, vector=vector, offset=len(values), len=32)
            )
            assert chunk.offset == len(values)
            total = chunk.total
            values.extend(chunk.values)
        return values


def start_sim(
    bus_port: int,
    ticks: int | None = None,
    seed: int = 1,
    control_port: int | None = None,
    pause_at: int | None = None,
    reply_timeout: float | None = None,
    lockstep: bool = True,
    pipeline: int | None = None,
) -> subprocess.Popen:
    # The same bus for both boards: SLCAN over TCP (the native build's bus port, QEMU's UART1)
    # through critter_sim's BufferedSlcanBus. Lockstep by default; `lockstep=False` runs the
    # world in real time (10 ms a tick), as a robot does.
    sim = shutil.which("critter-sim") or str(Path(sys.executable).parent / "critter-sim")
    cmd = [sim, "run", "--scenario", "lab", "--seed", str(seed), "--bus", "slcan"]
    pace = "--lockstep" if lockstep else "--realtime"
    cmd += ["--channel", f"socket://127.0.0.1:{bus_port}", pace, "--json"]
    if ticks is not None:
        cmd += ["--ticks", str(ticks)]
    if control_port is not None:
        cmd += ["--control-port", str(control_port)]
    if pause_at is not None:
        cmd += ["--pause-at", str(pause_at)]
    if reply_timeout is not None:
        cmd += ["--reply-timeout", str(reply_timeout)]
    if pipeline is not None:
        cmd += ["--pipeline", str(pipeline)]
    return subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def wait_for_simulator(robot: Robot, timeout: float = 30.0) -> None:
    """Return once the firmware has seen the simulator's ticks: the simulator is a Python
    process that takes a second or more to start on a loaded machine, and the tests time
    their silences and pumps from a running robot."""
    robot.wait_for(lambda s: s.tick > 0, timeout, "the simulator's first ticks")


def restart_sim(
    old: subprocess.Popen,
    bus_port: int,
    robot,
    *,
    control_port: int | None = None,
    lockstep: bool = True,
) -> subprocess.Popen:
    """Stop the simulator `old` and start another world on `bus_port` (in real time with
    `lockstep=False`); return it once `robot` (a Robot or a ServedRobot, pumped here) sees the
    new world's ticks, which start again from 0 (the robot takes the simulator's tick numbers)."""
    robot.pump(0.3)
    assert robot.last_drop is not None, "no telemetry from the old world"
    before = robot.last_drop.tick
    stop_process(old)
    sim = start_sim(bus_port, control_port=control_port, lockstep=lockstep)
    deadline = time.monotonic() + 30
    while True:
        robot.pump(0.2)
        if robot.last_drop is not None and 0 < robot.last_drop.tick < before:
            return sim
        assert time.monotonic() < deadline, "the new world's first ticks never came"


class RecordingTransport(SocketTransport):
    """A SocketTransport that keeps every write: what an eavesdropper on the link records."""

    def __init__(self, sock: socket.socket) -> None:
        super().__init__(sock)
        self.written: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.written.append(bytes(data))
        super().write(data)


def handshake(
    host_port: int, process: subprocess.Popen, timeout: float = 2.0, record: bool = False
) -> Robot:
    """Connect and say Hello (a new session). With `record`, the transport keeps every write
    (`robot.client.transport.written`)."""
    sock = connect(host_port)
    key = Key.from_file(DEV_KEY_FILE)
    robot = Robot(client=None, process=process, host_port=host_port, bus_port=0)  # type: ignore[arg-type]
    transport = RecordingTransport(sock) if record else SocketTransport(sock)
    robot.client = LinkClient(transport, key, timeout=timeout, on_frame=robot.on_frame)
    robot.client.hello()
    return robot


def wait_serving(host_port: int, timeout: float = 5.0) -> None:
    """Wait until a board started in the background answers a Hello on its host link, then
    hang up: a CLI run next finds it serving (QEMU's ports open a moment after its start)."""
    sock = connect(host_port)
    try:
        LinkClient(SocketTransport(sock), Key.from_file(DEV_KEY_FILE), timeout=timeout).hello()
    finally:
        sock.close()


def start_qemu(
    image: Path, transport: str = "eth", key_file: Path | None = None
) -> tuple[subprocess.Popen, int, int]:
    """Boot a QEMU image with its host link and robot bus on two free loopback ports: over
    Ethernet (`critter-qemu`, QEMU's user network forwarding the ports) or over its UARTs
    (`critter-qemu-uart`, QEMU's chardevs as TCP servers); run-qemu.sh --transport. With
    `key_file`, the image signs with that key (run-qemu.sh --key-file) instead of the
    development key."""
    host_port, bus_port = free_port(), free_port()
    ports = [str(host_port), str(bus_port)]
    script = ROOT / "firmware" / "boards" / "qemu" / "run-qemu.sh"
    keyed = ["--key-file", str(key_file)] if key_file is not None else []
    proc = subprocess.Popen(
        [str(script), "--transport", transport, *keyed, str(image), *ports],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    return proc, host_port, bus_port


@pytest.fixture(scope="session")
def native_binary() -> Path:
    cargo_build(["-p", "critter-board-native"])
    return target_dir() / "release" / "critter-native"


def qemu_build(binary: str) -> Path:
    """The release build of one QEMU image; the test is skipped where QEMU is missing."""
    if shutil.which("qemu-system-arm") is None:
        pytest.skip("qemu-system-arm is not installed (make setup installs it)")
    cargo_build(["-p", "critter-board-qemu", "--bin", binary, "--target", THUMB])
    return target_dir() / THUMB / "release" / binary


@pytest.fixture(scope="session")
def qemu_image() -> Path:
    return qemu_build("critter-qemu")


@pytest.fixture(scope="session")
def qemu_horde_image() -> Path:
    """The QEMU image with a horde the host configures (critter-qemu-horde), over Ethernet."""
    return qemu_build("critter-qemu-horde")


@pytest.fixture(scope="session")
def qemu_uart_image() -> Path:
    """The QEMU image over its UARTs (a board without Ethernet): start_qemu(..., "uart")."""
    return qemu_build("critter-qemu-uart")


def start_native(binary: Path, *extra: str) -> tuple[subprocess.Popen, int, int]:
    """The native build on two free ports; `extra` arguments (`--horde`) after the rest."""
    ports = ["--host-port", "0", "--bus-port", "0", "--key-file", str(DEV_KEY_FILE)]
    proc = subprocess.Popen(
        [str(binary), *ports, *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline().split()
    ports = dict(part.split("=") for part in line if "=" in part)
    return proc, int(ports["host"]), int(ports["bus"])


def start_board(board: str, request: pytest.FixtureRequest) -> tuple[subprocess.Popen, int, int]:
    """Start the native build ("native") or the QEMU image over Ethernet ("qemu")."""
    if board == "native":
        return start_native(request.getfixturevalue("native_binary"))
    return start_qemu(request.getfixturevalue("qemu_image"))


@pytest.fixture
def native_robot(native_binary: Path) -> Iterator[tuple[Robot, subprocess.Popen]]:
    """A native firmware with the simulator attached in lockstep and a client."""
    proc, host_port, bus_port = start_native(native_binary)
    sim = start_sim(bus_port)
    try:
        robot = handshake(host_port, proc)
        robot.bus_port = bus_port
        wait_for_simulator(robot)
        yield robot, sim
    finally:
        stop_process(sim)
        stop_process(proc)


@pytest.fixture(params=["native", "qemu"])
def board_robot(request: pytest.FixtureRequest) -> Iterator[tuple[Robot, subprocess.Popen]]:
    """As native_robot, on the native build and on the QEMU image over Ethernet: both serve
    the same TCP ports the same way."""
    proc, host_port, bus_port = start_board(request.param, request)
    sim = start_sim(bus_port)
    try:
        robot = handshake(host_port, proc, timeout=5.0)
        robot.bus_port = bus_port
        wait_for_simulator(robot)
        yield robot, sim
    finally:
        stop_process(sim)
        stop_process(proc)


@pytest.fixture(scope="session")
def step_log() -> types.SimpleNamespace:
    """The step-log format helpers, for the test modules."""
    return types.SimpleNamespace(
        parse=step_log_format.parse_log,
        LEARNED=step_log_format.Flag.LEARNED,
        EPISODE_START=step_log_format.Flag.EPISODE_START,
        EVALUATING=step_log_format.Flag.EVALUATING,
        FAULTED=step_log_format.Flag.FAULTED,
    )


@pytest.fixture(scope="session")
def harness() -> types.SimpleNamespace:
    """Process and socket helpers, for the test modules."""
    return types.SimpleNamespace(
        start_native=start_native,
        start_qemu=start_qemu,
        start_board=start_board,
        start_sim=start_sim,
        restart_sim=restart_sim,
        connect=connect,
        stop_process=stop_process,
        handshake=handshake,
        wait_serving=wait_serving,
        key_file=DEV_KEY_FILE,
        free_port=free_port,
    )


class SimControl:
    """The simulator's JSON-lines test-control channel (hil-sim/src/critter_sim/control.py)."""

    def __init__(self, port: int) -> None:
        self.sock = connect(port)
        self.file = self.sock.makefile("rw")

    def __call__(self, **request) -> dict:
        import json

        self.file.write(json.dumps(request) + "\n")
        self.file.flush()
        reply = json.loads(self.file.readline())
        assert reply.get("ok"), reply
        return reply


@pytest.fixture
def controlled_robot(native_binary: Path) -> Iterator[tuple[Robot, SimControl]]:
    """A native firmware with the simulator in lockstep and its test-control channel."""
    proc, host_port, bus_port = start_native(native_binary)
    control_port = free_port()
    sim = start_sim(bus_port, control_port=control_port)
    try:
        robot = handshake(host_port, proc)
        wait_for_simulator(robot)
        yield robot, SimControl(control_port)
    finally:
        stop_process(sim)
        stop_process(proc)
