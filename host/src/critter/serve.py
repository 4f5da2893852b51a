"""`critter serve`: one process owns the robot link, its key and counter, for every local client.

The firmware takes one host connection. `critter serve` holds it and listens on a Unix socket
(default `./runs/serve.sock`; `--socket`, `CRITTER_SERVE`) that only its owner can use: the
socket is created 0600 and every connection's peer credentials (SO_PEERCRED) must be the serving
user's, since serve signs for its clients and must not be an open signing proxy. While any
client is connected, serve keeps the link alive with signed keep-alives; telemetry (StateDrops)
goes to every client; a client that put the robot in motion and goes away without stopping it
gets the robot stopped for it (Idle, wheels stopped). In the background serve pulls the step log
as it grows into `steplog-NNN-eE.parquet.partial` (the format `critter logs pull` resumes from)
beside the socket, and finishes each file as Parquet when the log's epoch changes, the robot
restarts or serve ends, so a robot reboot loses nothing already pulled; a partial file that a
serve killed outright left behind is finished by the next serve started on that directory.

Clients reach serve through `critter.Robot.open` (every CLI command does), which returns a
`ServedRobot`: the same operations as a direct link. The socket carries one JSON object per
line; commands and answers are the protocol's own frames in their serde JSON form:

- serve → client, first: `{"serve": 1, "link": ..., "hello": FRAME}` (or `{"error": ...}`);
- client → serve: `{"id": N, "op": "command", "frame": FRAME, "sign": BOOL}`,
  `{"id": N, "op": "drive", "wheels": [a, b, c]}`, `{"id": N, "op": "info"}`;
- serve → client: `{"id": N, "frame": FRAME}`, `{"id": N, "info": {...}}`,
  `{"id": N, "error": "one line", "nack": BOOL}`, and unsolicited `{"drop": FRAME}` and
  `{"hello": FRAME}` (a new robot session after a reconnect).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import select
import socket
import stat
import struct
import sys
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer

from critter.cli_common import (
    BaudOption,
    JsonOption,
    KeyOption,
    LinkOption,
    command,
    emit,
    make_output_dir,
    motion_signals,
)
from critter.errors import CritterError
from critter.robot import LinkStats, Robot, UnknownParameterError
from critter.settings import resolve
from critter_protocol.auth import unsigned_command
from critter_protocol.messages import (
    Command,
    Frame,
    HelloAck,
    Mode,
    ModeKind,
    StateDrop,
    frame_from_json,
    frame_to_json,
)

SERVE_ENV = "CRITTER_SERVE"
RUN_DIR = "runs"
SOCKET_NAME = "serve.sock"
SERVE_PROTOCOL = 1
# A client's longest request line; past it the client is taken as gone (a line that size is
# no request serve makes or takes).
MAX_REQUEST_LINE = 1 << 20
# The accept queue: a burst of commands started at once must not find the socket full and
# take serve for absent.
LISTEN_BACKLOG = 256
# The accept thread's word that a client arrived (an object no JSON line can be).
CONNECTED = object()
# How long a client waits for serve's answer: serve itself retries a lost command and reopens
# a cut link (critter.robot.RETRIES, RECONNECT_S), which this covers.
ANSWER_TIMEOUT_S = 60.0
CONNECT_TIMEOUT_S = 5.0
# The step log is looked at this often; while it is behind, up to PULL_READS_PER_TURN reads go
# between two client requests.
PULL_PERIOD_S = 0.5
PULL_READS_PER_TURN = 8
LOG_READ_BYTES = 128
# Telemetry lines waiting for a slow client before its oldest are dropped.
CLIENT_QUEUE = 2048
# The link's read timeout under serve: short, so a client's request never waits on a read.
SERVE_READ_TIMEOUT_S = 0.001
MOTION_MODES = (ModeKind.Calibrating, ModeKind.Learning, ModeKind.Evaluating)


def default_socket(cwd: Path | None = None) -> Path:
    """`./runs/serve.sock`: where commands look for a running `critter serve`."""
    return (cwd or Path.cwd()) / RUN_DIR / SOCKET_NAME


def _listening(path: Path) -> bool:
    if not path.is_socket():
        return False
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(CONNECT_TIMEOUT_S)
        try:
            s.connect(str(path))
        except OSError:
            return False
    return True


def find_socket(serve: str | Path | None, *, explicit_link: bool = False) -> Path | None:
    """The socket of the `critter serve` to use, or None for a direct link.

    `serve` (`critter --serve PATH`) first, then CRITTER_SERVE (both must name a running serve),
    then `./runs/serve.sock` if a serve listens there. With an explicit `--link` and no `serve`,
    None: the command goes to that link directly.
    """
    named = serve if serve is not None else (None if explicit_link else os.environ.get(SERVE_ENV))
    if named:
        path = Path(named)
        if not _listening(path):
            raise CritterError(
                f"no critter serve listens at {path}: start `critter serve --socket {path}`, "
                f"or unset {SERVE_ENV} / drop --serve to use the link directly"
            )
        return path
    if explicit_link:
        return None
    path = default_socket()
    return path if _listening(path) else None


# ---------------------------------------------------------------------- client side
# The longest line serve sends is a frame in JSON, well under a kilobyte.
MAX_LINE_BYTES = 1 << 20


class ServedRobot(Robot):
    """A Robot whose link is a `critter serve`: the same operations, signed by serve."""

    def __init__(self, sock: socket.socket, path: Path) -> None:
        self.sock = sock
        self.path = path
        self.settings = None
        self.transport = None
        self.retries = 0
        self.reconnects = 0
        self.stats = LinkStats()
        self.last_drop: StateDrop | None = None
        self.drop_listeners: list[Callable[[StateDrop], None]] = []
        self._last_signed = 0.0
        self._buf = bytearray()
        self._id = 0
        first = self._read_line(CONNECT_TIMEOUT_S)
        if first is None or "error" in first or first.get("serve") != SERVE_PROTOCOL:
            why = "no greeting" if first is None else first.get("error", "another protocol")
            raise CritterError(f"critter serve at {path} refused this client: {why}")
        self._hello: HelloAck = frame_from_json(first["hello"]).message
        self.link = f"{first['link']} (through critter serve at {path})"

    @classmethod
    def connect(cls, path: Path, *, timeout: float | None = None) -> ServedRobot:  # type: ignore[override]
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.settimeout(CONNECT_TIMEOUT_S)
            sock.connect(str(path))
            return cls(sock, path)
        except OSError as e:
            sock.close()
            raise CritterError(
                f"cannot reach critter serve at {path}: {e.strerror or e}; start `critter serve`"
            ) from None
        except BaseException:
            sock.close()
            raise

    @property
    def hello_ack(self) -> HelloAck:
        return self._hello

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()

    def _read_line(self, timeout: float) -> dict | None:
        """The next line from serve as a dict, or None when none came within `timeout` s."""
        deadline = time.monotonic() + timeout
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                line = bytes(self._buf[:i])
                del self._buf[: i + 1]
                try:
                    msg = json.loads(line)
                except ValueError:  # (not UTF-8 too)
                    msg = None
                if not isinstance(msg, dict):
                    raise CritterError(
                        f"{self.path} sent a line that is not critter serve's protocol: is it "
                        "critter serve's socket?"
                    )
                return msg
            if len(self._buf) > MAX_LINE_BYTES:
                raise CritterError(
                    f"{self.path} sent over {MAX_LINE_BYTES >> 20} MiB without a line end: it is "
                    "not critter serve's socket"
                )
            left = max(deadline - time.monotonic(), 0.0)
            try:
                ready, _, _ = select.select([self.sock], [], [], left)
                data = self.sock.recv(65536) if ready else None
            except OSError as e:
                raise CritterError(f"lost critter serve at {self.path}: {e}") from None
            if data is None:
                return None
            if not data:
                raise CritterError(
                    f"critter serve at {self.path} closed the connection: is it still running? "
                    "Start it again, or run without it"
                )
            self._buf += data

    def _dispatch(self, msg: dict) -> None:
        if "drop" in msg:
            drop = frame_from_json(msg["drop"]).message
            self.stats.frames += 1
            self.stats.state_drops += 1
            self.last_drop = drop
            for listener in self.drop_listeners:
                listener(drop)
        elif "hello" in msg:
            self._hello = frame_from_json(msg["hello"]).message
            self.reconnects += 1

    def _request(self, op: str, **fields: Any) -> dict:
        self._id += 1
        rid = self._id
        line = json.dumps({"id": rid, "op": op, **fields}, separators=(",", ":")) + "\n"
        try:
            self.sock.sendall(line.encode())
        except OSError as e:
            raise CritterError(f"lost critter serve at {self.path}: {e}") from None
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        while True:
            msg = self._read_line(deadline - time.monotonic())
            if msg is None:
                raise CritterError(
                    f"critter serve at {self.path} gave no answer in {ANSWER_TIMEOUT_S:g} s: "
                    "check the robot with `critter status`"
                )
            if msg.get("id") == rid:
                if "error" in msg:
                    if msg.get("nack"):
                        self.stats.nacks += 1
                    if msg.get("unknown_parameter"):
                        raise UnknownParameterError(msg["error"])
                    raise CritterError(msg["error"])
                return msg
            self._dispatch(msg)

    def command(
        self,
        body: Command,
        *,
        sign: bool | None = None,
        accept: Callable[[Any], bool] | None = None,
    ) -> Any:
        """Serve sends the command (signed when it must be, or with `sign`), retries it and
        checks that the answer is to it (critter.robot.answers_query)."""
        frame = frame_to_json(Frame(seq=0, message=unsigned_command(body)))
        msg = self._request("command", frame=frame, sign=bool(sign))
        answer = frame_from_json(msg["frame"]).message
        if accept is not None and not accept(answer):
            raise CritterError(f"critter serve answered {type(body).__name__} out of turn")
        return answer

    def poll(self) -> None:
        while (msg := self._read_line(0.0)) is not None:
            self._dispatch(msg)

    def pump(self, seconds: float, until: Callable[[StateDrop], bool] | None = None) -> None:
        """Read what serve relays for `seconds`, or until a StateDrop that arrives meanwhile
        satisfies `until` (as `Robot.pump`)."""

        def step(deadline: float) -> bool:
            msg = self._read_line(max(deadline - time.monotonic(), 0.0))
            if msg is None:
                return False
            self._dispatch(msg)
            return True

        self._pump(step, seconds, until)

    def keepalive(self) -> None:
        """Serve keeps the link alive while this client is connected."""

    def drive(self, wheels: tuple[int, int, int]) -> None:
        self._request("drive", wheels=list(wheels))

    def serve_info(self) -> dict:
        """Serve's state: its link, clients, and the step-log files it pulls."""
        return self._request("info")["info"]


# ---------------------------------------------------------------------- the step-log mirror
@dataclass
class Segment:
    """One stretch of one epoch's log, pulled into `out`.partial (+ .partial.json)."""

    out: Path
    epoch: int
    start: int
    experiment: Any
    data: bytearray = field(default_factory=bytearray)

    @property
    def offset(self) -> int:
        return self.start + len(self.data)

    @property
    def partial(self) -> Path:
        return self.out.with_name(self.out.name + ".partial")

    @property
    def meta(self) -> Path:
        return self.out.with_name(self.out.name + ".partial.json")


class LogMirror:
    """Pulls the robot's step log as it grows (whole chunks, each reply's CRC checked)."""

    def __init__(self, robot: Robot, directory: Path, log: int = 0, say=None) -> None:
        self.robot = robot
        self.directory = directory
        self.log = log
        self.segment: Segment | None = None
        self.finished: list[dict] = []
        self.robot_end = 0
        self.behind = False
        self._reconnects = robot.reconnects
        self._say = say or (lambda text: None)

    def recover(self) -> None:
        """Finish as Parquet the partial files an earlier serve left in the directory (one
        killed before it could finish them): every byte in them came from a reply whose CRC
        was checked, so each is the robot's log as far as it goes. A partial whose record
        (`.partial.json`) does not read, whose bytes are not a log, or whose Parquet name is
        taken, is kept, and named."""
        from critter.experiment import Experiment

        for data_path in sorted(self.directory.glob("steplog-*.parquet.partial")):
            out = data_path.with_name(data_path.name.removesuffix(".partial"))
            meta_path = out.with_name(out.name + ".partial.json")
            if out.exists():
                self._say(f"kept {data_path}: {out.name} exists beside it")
                continue
            try:
                meta = json.loads(meta_path.read_text())
                seg = Segment(
                    out,
                    int(meta["epoch"]),
                    int(meta["start"]),
                    Experiment.from_json(meta["experiment"]),
                    bytearray(data_path.read_bytes()),
                )
            except (OSError, ValueError, KeyError, TypeError, CritterError) as e:
                self._say(f"kept {data_path}: its record {meta_path.name} does not read ({e})")
                continue
            self.segment = seg
            self.finish("left by an earlier serve")

    def _next_out(self, epoch: int) -> Path:
        taken = {p.name.split("-")[1] for p in self.directory.glob("steplog-*-e*")}
        n = 0
        while f"{n:03d}" in taken:
            n += 1
        return self.directory / f"steplog-{n:03d}-e{epoch}.parquet"

    def step(self) -> None:
        """Look at the log and pull up to PULL_READS_PER_TURN replies of what is new."""
        from critter.experiment import read_experiment

        info = next((i for i in self.robot.list_logs().logs if i.log == self.log), None)
        if info is None:
            return
        self.robot_end = info.end
        seg = self.segment
        if seg is not None and self.robot.reconnects != self._reconnects:
            self._reconnects = self.robot.reconnects
            if not self._continues(seg, info):
                self.finish("the robot's log restarted")
                seg = None
        if seg is not None and (info.epoch != seg.epoch or info.end < seg.offset):
            self.finish(f"the log's epoch changed to {info.epoch}")
            seg = None
        if seg is not None and info.start > seg.offset:
            self.finish("the robot's ring overwrote records before they were pulled")
            seg = None
        if seg is None:
            experiment = read_experiment(self.robot)
            again = next(i for i in self.robot.list_logs().logs if i.log == self.log)
            if again.epoch != info.epoch:
                return  # a new experiment started meanwhile: look again next turn
            seg = Segment(self._next_out(info.epoch), info.epoch, again.start, experiment)
            seg.meta.write_text(
                json.dumps(
                    {"epoch": seg.epoch, "start": seg.start, "experiment": experiment.to_json()}
                )
            )
            seg.partial.write_bytes(b"")
            self.segment = seg
            self._reconnects = self.robot.reconnects
            info = again
        reads = 0
        with seg.partial.open("ab") as f:
            while seg.offset < info.end and reads < PULL_READS_PER_TURN:
                offset = seg.offset
                chunk = self.robot.read_log(
                    self.log, offset, min(LOG_READ_BYTES, info.end - offset)
                )
                reads += 1
                if chunk.epoch != seg.epoch:
                    return  # the next turn sees the new epoch and finishes this file
                piece = bytes(chunk.data)
                if chunk.offset != offset or not piece:
                    raise CritterError(f"log reply for byte {offset} came back for {chunk.offset}")
                if zlib.crc32(piece) & 0xFFFFFFFF != chunk.crc:
                    continue  # read it again
                f.write(piece)
                f.flush()
                seg.data += piece
        self.behind = seg.offset < info.end

    def _continues(self, seg: Segment, info: Any) -> bool:
        """After a reconnect: does the robot still hold the log this segment is a copy of?
        (Its last pulled bytes read back the same; a rebooted robot's log does not.)"""
        if not seg.data:
            return info.epoch == seg.epoch and info.start <= seg.start
        if info.epoch != seg.epoch or info.end < seg.offset or info.start > seg.offset - 1:
            return False
        offset = seg.offset - min(LOG_READ_BYTES, len(seg.data))
        try:
            chunk = self.robot.read_log(self.log, offset, seg.offset - offset)
        except CritterError:
            return False
        return chunk.epoch == seg.epoch and bytes(chunk.data) == bytes(
            seg.data[offset - seg.start :]
        )

    def finish(self, why: str) -> None:
        """Write the current segment as Parquet (its partial files go), if it holds records."""
        from critter import logs
        from critter.steplog import CHUNK_BYTES, parse_chunks

        seg, self.segment = self.segment, None
        if seg is None:
            return
        whole = bytes(seg.data[: len(seg.data) - len(seg.data) % CHUNK_BYTES])
        if not whole:
            seg.partial.unlink(missing_ok=True)
            seg.meta.unlink(missing_ok=True)
            return
        try:
            records = parse_chunks(whole, epoch=seg.epoch)
            logs.write(seg.out, records, seg.experiment, epoch=seg.epoch, fmt="parquet")
        except CritterError as e:
            self._say(f"kept {seg.partial}: it does not read as a log ({e})")
            return
        seg.partial.unlink(missing_ok=True)
        seg.meta.unlink(missing_ok=True)
        self.finished.append({"path": str(seg.out), "epoch": seg.epoch, "records": len(records)})
        self._say(f"wrote {seg.out}: {len(records)} records of epoch {seg.epoch} ({why})")

    def info(self) -> dict:
        seg = self.segment
        return {
            "pulling": None
            if seg is None
            else {
                "path": str(seg.partial),
                "epoch": seg.epoch,
                "start": seg.start,
                "offset": seg.offset,
                "robot_end": self.robot_end,
            },
            "finished": list(self.finished),
        }


# ---------------------------------------------------------------------- server side
def peer_credentials(sock: socket.socket) -> tuple[int, int] | None:
    """(pid, uid) of a Unix-socket peer, where the system says (Linux SO_PEERCRED)."""
    option = getattr(socket, "SO_PEERCRED", None)
    if option is None:
        return None
    pid, uid, _gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, option, 12))
    return pid, uid


class Client:
    def __init__(self, sock: socket.socket, pid: int | None) -> None:
        self.sock = sock
        self.pid = pid
        self.out: queue.Queue[bytes | None] = queue.Queue(maxsize=CLIENT_QUEUE)
        self.dropped = 0
        self.moved = False  # it set a motion mode or drove the wheels
        self.writer = threading.Thread(target=self._write, daemon=True)
        self.writer.start()

    def send(self, obj: dict, telemetry: bool = False) -> None:
        self.send_line((json.dumps(obj, separators=(",", ":")) + "\n").encode(), telemetry)

    def send_line(self, line: bytes, telemetry: bool = False) -> None:
        try:
            self.out.put_nowait(line)
        except queue.Full:
            if not telemetry:
                with contextlib.suppress(queue.Empty):
                    self.out.get_nowait()
                    self.dropped += 1
                with contextlib.suppress(queue.Full):
                    self.out.put_nowait(line)
            else:
                self.dropped += 1

    def _write(self) -> None:
        while (line := self.out.get()) is not None:
            try:
                self.sock.sendall(line)
            except OSError:
                return

    def close(self) -> None:
        with contextlib.suppress(queue.Full):
            self.out.put_nowait(None)
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()


class Server:
    """The link loop (the calling thread) and an accept thread with one reader per client."""

    def __init__(
        self,
        robot: Robot,
        socket_path: Path,
        log_dir: Path,
        *,
        pull_period: float = PULL_PERIOD_S,
        owner_uid: int | None = None,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.robot = robot
        self.socket_path = socket_path
        self.log_dir = log_dir
        self.pull_period = pull_period
        self.owner_uid = os.getuid() if owner_uid is None else owner_uid
        self.say = say or (lambda text: print(f"critter serve: {text}", file=sys.stderr))
        self.requests: queue.Queue[tuple[Client, dict | None]] = queue.Queue()
        self.clients: list[Client] = []
        self.served = 0
        self.refused = 0
        self.listener: socket.socket | None = None
        self.mirror = LogMirror(robot, log_dir, say=self.say)
        self._stop = threading.Event()
        self._tuned: Any = None
        self._reconnects = robot.reconnects
        robot.drop_listeners.append(self._fan_out)

    # ------------------------------------------------------------ socket
    def start(self) -> Server:
        path = self.socket_path
        path.parent.mkdir(parents=True, exist_ok=True)
        # The mirror writes there for as long as serve runs: a directory it cannot write is
        # refused now, not at the first write (which ended serve).
        make_output_dir(self.log_dir, "--log-dir")
        if path.exists() or path.is_socket():
            if _listening(path):
                raise CritterError(f"a critter serve already listens at {path}: use that one")
            if not path.is_socket():
                raise CritterError(f"{path} exists and is not a socket: remove it or pick --socket")
            path.unlink()  # left by a serve that did not end cleanly
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)  # the socket is born 0600: no moment when others may connect
        try:
            sock.bind(str(path))
        except OSError as e:
            sock.close()
            raise CritterError(f"cannot listen at {path}: {e.strerror or e}") from None
        finally:
            os.umask(old)
        os.chmod(path, stat.S_IRUSR | stat.S_IWUSR)
        sock.listen(LISTEN_BACKLOG)
        self.listener = sock
        # Only now that this serve holds the socket: a second serve, refused above, must not
        # finish the partial files of the one still running.
        self.mirror.recover()
        threading.Thread(target=self._accept, daemon=True).start()
        return self

    def _accept(self) -> None:
        assert self.listener is not None
        while not self._stop.is_set():
            try:
                sock, _ = self.listener.accept()
            except OSError:
                return
            creds = peer_credentials(sock)
            if creds is not None and creds[1] != self.owner_uid:
                self.refused += 1
                with contextlib.suppress(OSError):
                    sock.sendall(
                        json.dumps({"error": f"user {creds[1]} is not this serve's owner"}).encode()
                        + b"\n"
                    )
                sock.close()
                continue
            client = Client(sock, None if creds is None else creds[0])
            self.requests.put((client, CONNECTED))
            threading.Thread(target=self._read, args=(client,), daemon=True).start()

    def _read(self, client: Client) -> None:
        # Whatever ends this reader (the client closing, a line too long, anything a line
        # does), the client is gone: the link loop then stops a robot it left in motion.
        try:
            self._read_lines(client)
        finally:
            self.requests.put((client, None))

    def _read_lines(self, client: Client) -> None:
        buf = bytearray()
        while True:
            try:
                data = client.sock.recv(65536)
            except OSError:
                data = b""
            if not data:
                return
            buf += data
            while (i := buf.find(b"\n")) >= 0:
                line = bytes(buf[:i])
                del buf[: i + 1]
                try:
                    msg = json.loads(line)
                    if not isinstance(msg, dict):
                        raise ValueError("not an object")
                except (ValueError, RecursionError):
                    client.send({"id": None, "error": "not a JSON object per line"})
                    continue
                self.requests.put((client, msg))
            if len(buf) > MAX_REQUEST_LINE:
                client.send({"id": None, "error": "a request line over 1 MiB: closing"})
                return

    def _fan_out(self, drop: StateDrop) -> None:
        if not self.clients:
            return
        line = (json.dumps({"drop": frame_to_json(Frame(seq=0, message=drop))}) + "\n").encode()
        for c in self.clients:
            c.send_line(line, telemetry=True)

    # ------------------------------------------------------------ the link loop
    def stop(self) -> None:
        self._stop.set()

    def run(self, seconds: float | None = None) -> None:
        """Serve until `stop()` (or Ctrl-C / SIGTERM as KeyboardInterrupt), or `seconds`."""
        end = None if seconds is None else time.monotonic() + seconds
        next_pull = 0.0
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            self._tune_link()
            try:
                client, msg = self.requests.get(timeout=0.0 if self.mirror.behind else 0.01)
            except queue.Empty:
                pass
            else:
                self._handle(client, msg)
                continue
            try:
                if self.clients:
                    self.robot.keepalive()
                self.robot.poll()
                now = time.monotonic()
                if now >= next_pull or self.mirror.behind:
                    next_pull = now + self.pull_period
                    self.mirror.step()
            except CritterError as e:
                self.say(f"robot link: {e}")
                time.sleep(0.2)
            self._announce_reconnect()

    def _tune_link(self) -> None:
        t = self.robot.transport
        if t is self._tuned:
            return
        sock = getattr(t, "sock", None)
        if sock is not None:
            sock.settimeout(SERVE_READ_TIMEOUT_S)
        elif hasattr(t, "timeout"):
            t.timeout = SERVE_READ_TIMEOUT_S
        self._tuned = t

    def _announce_reconnect(self) -> None:
        if self.robot.reconnects == self._reconnects:
            return
        self._reconnects = self.robot.reconnects
        self.say(f"reopened the robot link ({self.robot.link})")
        hello = {"hello": frame_to_json(Frame(seq=0, message=self.robot.hello_ack))}
        for c in self.clients:
            c.send(hello)

    def _handle(self, client: Client, msg: dict | None) -> None:
        if msg is None:
            self._gone(client)
            return
        if msg is CONNECTED:
            self.clients.append(client)
            self.served += 1
            client.send(
                {
                    "serve": SERVE_PROTOCOL,
                    "link": self.robot.link,
                    "hello": frame_to_json(Frame(seq=0, message=self.robot.hello_ack)),
                }
            )
            return
        op = msg.get("op")
        rid = msg.get("id")
        nacks = self.robot.stats.nacks
        try:
            if op == "command":
                sent = frame_from_json(msg.get("frame")).message
                body = getattr(getattr(sent, "body", None), "command", None)
                if not isinstance(body, Command):
                    raise CritterError("serve takes a Command frame")
                answer = self.robot.command(body, sign=bool(msg.get("sign")))
                if isinstance(body, Command.SetMode):
                    client.moved = not isinstance(body.mode, Mode.Idle | Mode.Stop)
                if isinstance(body, Command.SetParameter):
                    # A parameter can change the configuration hash, which only a HelloAck
                    # carries: a new session hands it to the clients that come next and to
                    # the step-log mirror's experiment record.
                    self.robot.say_hello()
                reply = {"id": rid, "frame": frame_to_json(Frame(seq=0, message=answer))}
            elif op == "drive":
                wheels = msg.get("wheels")
                if not (isinstance(wheels, list) and len(wheels) == 3):
                    raise CritterError("drive takes three wheel commands")
                self.robot.drive(tuple(int(w) for w in wheels))
                client.moved = client.moved or any(wheels)
                reply = {"id": rid}
            elif op == "info":
                reply = {"id": rid, "info": self.info()}
            else:
                raise CritterError(f"serve does not know the request {op!r}")
        except CritterError as e:
            reply = {"id": rid, "error": str(e), "nack": self.robot.stats.nacks > nacks}
            if isinstance(e, UnknownParameterError):
                reply["unknown_parameter"] = True
        except Exception as e:  # a malformed frame from a client: answer, keep serving
            reply = {"id": rid, "error": f"bad request to serve: {type(e).__name__}: {e}"}
        self._announce_reconnect()
        client.send(reply)

    def _gone(self, client: Client) -> None:
        if client in self.clients:
            self.clients.remove(client)
        client.close()
        if not client.moved:
            return
        try:
            mode = ModeKind(self.robot.status().mode)
            if mode != ModeKind.Stopped:  # a stopped robot stays so until someone clears it
                self.robot.stop_to_idle()
                self.say(
                    f"client{'' if client.pid is None else f' (pid {client.pid})'} left the "
                    f"robot in {mode.name}: stopped it (Idle, wheels stopped)"
                )
        except CritterError as e:
            self.say(f"could not stop the robot after a client left: {e}")

    def info(self) -> dict:
        return {
            "socket": str(self.socket_path),
            "link": self.robot.link,
            "clients": len(self.clients),
            "clients_served": self.served,
            "clients_refused": self.refused,
            "reconnects": self.robot.reconnects,
            "log": self.mirror.info(),
        }

    def close_socket(self) -> None:
        """Stop accepting clients, end every connection and remove the socket."""
        self._stop.set()
        if self.listener is not None:
            with contextlib.suppress(OSError):
                self.listener.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                self.listener.close()
            self.socket_path.unlink(missing_ok=True)
            self.listener = None
        for c in list(self.clients):
            self.clients.remove(c)
            c.close()

    def close(self) -> None:
        """Stop accepting, stop the robot if a client left it moving, finish the log file."""
        self.close_socket()
        with contextlib.suppress(CritterError):
            if ModeKind(self.robot.status().mode) in MOTION_MODES:
                self.robot.stop_to_idle()
                self.say("stopped the robot (Idle, wheels stopped) on the way out")
        try:
            self.mirror.step()
            while self.mirror.behind:
                self.mirror.step()
        except CritterError as e:
            self.say(f"the last of the step log was not pulled: {e}")
        self.mirror.finish("serve ended")


# ---------------------------------------------------------------------- the command
def register(app: typer.Typer) -> None:

    @app.command()
    @command
    def serve(
        socket_path: Annotated[
            Path | None,
            typer.Option(
                "--socket",
                help=f"The Unix socket to listen on. Default: {SERVE_ENV}, else "
                f"./{RUN_DIR}/{SOCKET_NAME}.",
                show_default=False,
            ),
        ] = None,
        log_dir: Annotated[
            Path | None,
            typer.Option(help="Where the step log goes. Default: beside the socket."),
        ] = None,
        seconds: Annotated[
            float | None, typer.Option(help="End after this many seconds (default: Ctrl-C).")
        ] = None,
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
        as_json: JsonOption = False,
    ) -> None:
        """Own the robot link for every local `critter` command (0600 Unix socket, owner only):
        telemetry to all clients, signed keep-alives while any is connected, and the step log
        pulled as it grows into steplog-NNN-eE.parquet beside the socket. Ctrl-C ends it."""
        settings = resolve(link, key, baud)
        path = socket_path or Path(os.environ.get(SERVE_ENV) or default_socket())
        if seconds is not None and seconds <= 0:
            raise CritterError(f"--seconds {seconds:g}: give a positive number of seconds")
        if len(str(path)) > 100:
            raise CritterError(
                f"socket path {path} is too long for a Unix socket: use a shorter one"
            )
        if _listening(path):
            raise CritterError(f"a critter serve already listens at {path}: use that one")
        motion_signals()
        t0 = time.monotonic()
        with Robot.connect(settings, timeout=settings.timeout) as robot:
            server = Server(robot, path, log_dir or path.parent).start()
            server.say(f"serving {settings.link} at {path}; step log into {server.log_dir}")
            try:
                server.run(seconds)
            except KeyboardInterrupt:
                pass
            finally:
                server.close()
        rec = {**server.info(), "seconds": time.monotonic() - t0}
        emit(
            as_json,
            rec,
            lambda: typer.echo(
                f"served {rec['clients_served']} clients in {rec['seconds']:.1f} s; step log: "
                + (", ".join(f["path"] for f in rec["log"]["finished"]) or "none")
            ),
        )
