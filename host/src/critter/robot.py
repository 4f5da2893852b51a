"""`critter.Robot`: one robot link, the operations every CLI command is made of.

Signing, counters and framing stay inside `critter_protocol.LinkClient`; this class adds what a
session on the robot needs around it: the handshake, signed keep-alives (only signed messages
refresh the robot's link-silence stop), the latest telemetry, link statistics and typed errors
that name the fix.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from critter.errors import CritterError
from critter.settings import Settings, resolve
from critter.transport import open_transport
from critter_protocol.auth import Key
from critter_protocol.client import LinkClient
from critter_protocol.errors import (
    BadCrcError,
    HandshakeError,
    KeyFileError,
    LinkTimeoutError,
    NackError,
    ProtocolError,
)
from critter_protocol.link import FrameDecoder
from critter_protocol.messages import (
    BUS_SILENCE_MS_RANGE,
    SAFETY_TIMEOUT_MS_RANGE,
    Argument,
    Command,
    ControlDrop,
    ErrorCode,
    ErrorReport,
    Fault,
    Frame,
    HelloAck,
    LearnerStatus,
    LogList,
    Mode,
    ModeKind,
    NackDetail,
    Parameter,
    ParameterId,
    StateDrop,
    Status,
    WeightsChunk,
    WeightVector,
)

# Attempts after the first for a command whose answer did not come, and how long to try to
# reopen a cut link.
RETRIES = 8
RECONNECT_S = 10.0
# Signed keep-alive period: well inside the robot's default 1 s link-silence stop.
KEEPALIVE_S = 0.2
WEIGHTS_CHUNK_VALUES = 32
LOG_READ_BYTES = 128

# What each refusal means for the user (NackReason names from critter_protocol); a Nack's
# detail, when it has one, says more (`nack_message`).
NACK_FIX = {
    "Unsigned": "the command was not signed: pass the robot's key with --key",
    "BadTag": "the signature does not match: this is not the robot's key (--key)",
    "Replayed": "the robot saw this counter already in this session: run the command again "
    "(a new connection starts a new session)",
    "Busy": "the robot is busy in another mode: run `critter idle` (or wait) and retry",
    "InvalidArgument": "a value is out of range for the robot: see `critter params --help`",
    "OutOfBudget": "the robot has no such learner or room for it",
    "Faulted": "the robot is in a fault state: see `critter status` and clear the fault",
    "UnknownParameter": "the firmware does not know this parameter: update host or firmware",
    "NoHello": "the robot expects a Hello first: run the command again (it reconnects)",
    "LogUnavailable": "that part of the log is gone or not written yet: list it again",
}
# What to do about an argument a Nack names as out of range (NackDetail.Argument).
ARGUMENT_FIX = {
    Argument.SafetyTimeout: (
        f"safety_timeout must be {SAFETY_TIMEOUT_MS_RANGE[0]}..{SAFETY_TIMEOUT_MS_RANGE[1]} ms "
        "and is set in Idle: run `critter idle`, then `critter params set safety_timeout=MS`"
    ),
    Argument.BusSilence: (
        f"bus_silence must be {BUS_SILENCE_MS_RANGE[0]}..{BUS_SILENCE_MS_RANGE[1]} ms"
    ),
    Argument.Learner: "the robot has no such learner: `critter status` lists its learners",
    Argument.LearnerConfig: "a learner setting is out of range: see `critter params --help`",
    Argument.CalibrationRange: "a range needs MIN <= MAX: run `critter calibrate` or fix it",
    Argument.Log: "the robot has no such log: run `critter logs list`",
    Argument.LogOffset: "that part of the log is gone or not written yet: list it again",
    Argument.WeightsRange: "the weights do not fit this learner: pull them from the robot "
    "(`critter weights pull`) to see its size",
    Argument.Demon: "the robot's horde has no such demon, or a control demon was given a "
    "prediction's place (or the reverse): `critter bank show` lists its demons",
    Argument.HordeShape: "the horde does not fit the board's pool: `critter bank show` gives its "
    "capacity; leave demons out of the horde file",
    Argument.DemonTrace: "a prediction demon's gamma * lambda keeps more trace entries alive than "
    "its slot holds: lower its gamma or lambda",
}


def nack_message(reason: str, detail: Any) -> str:
    """One line for a Nack: what the robot refused and, from its detail, what to do."""
    if isinstance(detail, NackDetail.Mode):
        mode = ModeKind(detail.mode).name
        return (
            f"robot refused the command ({reason}): it cannot run while the robot is in "
            f"{mode}; run `critter idle` (or wait for {mode} to end) and retry"
        )
    if isinstance(detail, NackDetail.Argument):
        arg = Argument(detail.argument)
        fix = ARGUMENT_FIX.get(arg, f"{arg.name} is out of range: see `critter params --help`")
        return f"robot refused the command ({reason}, {arg.name}): {fix}"
    if isinstance(detail, NackDetail.Faults):
        names = ", ".join(f.name.lower() for f in Fault if detail.faults & f) or "none"
        return (
            f"robot refused the command ({reason}): faults active ({names}); see "
            "`critter status`, remove the cause and run `critter idle` to clear them"
        )
    return f"robot refused the command ({reason}): {NACK_FIX.get(reason, '')}"


# How long connect() waits for a robot whose host port is still held (see Robot.connect).
BUSY_WAIT_S = 3.0


class LinkBusyError(CritterError):
    """The robot already has a host connection and closed this one (Error(LinkBusy))."""


class UnknownParameterError(CritterError):
    """The robot's firmware has no such parameter (Nack UnknownParameter): a horde parameter
    on a firmware built with the fixed thesis bank, say."""


@dataclass
class LinkStats:
    frames: int = 0
    crc_errors: int = 0
    other_errors: int = 0
    nacks: int = 0
    state_drops: int = 0


def _protocol_error(e: ProtocolError, link: str) -> CritterError:
    if isinstance(e, NackError):
        if str(e.reason) == "UnknownParameter":
            return UnknownParameterError(nack_message(str(e.reason), e.detail))
        return CritterError(nack_message(str(e.reason), e.detail))
    if isinstance(e, LinkTimeoutError):
        return CritterError(f"{e} (link {link})")
    return CritterError(str(e))


class Robot:
    """A handshaken link to one robot. Use as a context manager, or call close()."""

    def __init__(
        self,
        transport: Any,
        key: Key,
        *,
        link: str = "",
        timeout: float = 1.0,
        settings: Settings | None = None,
    ):
        self.link = link
        self.settings = settings
        self.transport = transport
        self.retries = 0
        self.reconnects = 0
        self.stats = LinkStats()
        self.last_drop: StateDrop | None = None
        self.drop_listeners: list[Callable[[StateDrop], None]] = []
        self.client = LinkClient(transport, key, timeout=timeout, on_frame=self._on_frame)
        self._last_signed = 0.0
        self.say_hello()

    @property
    def hello_ack(self) -> HelloAck:
        """The HelloAck of the current session (LinkClient says Hello again when a session's
        counter is spent, and `_reconnect` after a cut)."""
        assert self.client.hello_ack is not None
        return self.client.hello_ack

    @classmethod
    def connect(cls, settings: Settings, *, timeout: float = 1.0) -> Robot:
        """A handshaken link; with `settings` kept, a cut link is reopened by `command`."""
        try:
            key = Key.from_file(settings.key_file)
        except KeyFileError as e:
            raise CritterError(f"{e}; `critter keys new FILE` writes a valid key") from None
        # A connection closed just before may still hold the robot's one host port for a moment
        # (the QEMU board hears of the close through its user-mode network a little later), so
        # a busy robot is tried again for BUSY_WAIT_S before the error.
        deadline = time.monotonic() + BUSY_WAIT_S
        while True:
            transport = open_transport(settings)
            try:
                return cls(transport, key, link=settings.link, timeout=timeout, settings=settings)
            except LinkBusyError:
                _close(transport)
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
            except CritterError:
                _close(transport)
                raise

    @classmethod
    def open(
        cls,
        link: str | None = None,
        key: str | Path | None = None,
        baud: int | None = None,
        *,
        serve: str | Path | None = None,
        timeout: float | None = None,
    ) -> Robot:
        """The robot, through `critter serve` when one runs, else over its link directly.

        The serve socket is `serve`, else `CRITTER_SERVE`, else `./runs/serve.sock` when a
        `critter serve` listens there; an explicit `link` (with no `serve` given) always goes
        direct. Direct links take `link`/`key`/`baud`, else CRITTER_LINK/CRITTER_KEY or
        ./critter.toml (`critter.settings`). Both give the same Robot operations.
        """
        from critter.serve import ServedRobot, find_socket

        path = find_socket(serve, explicit_link=link is not None)
        if path is not None:
            return ServedRobot.connect(path, timeout=timeout)
        settings = resolve(link, Path(key) if key is not None else None, baud)
        return cls.connect(settings, timeout=timeout or settings.timeout)

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        _close(self.transport)

    # ------------------------------------------------------------ plumbing
    def _on_frame(self, frame: Frame) -> None:
        m = frame.message
        if isinstance(m, ErrorReport) and m.code == ErrorCode.LinkBusy:
            raise LinkBusyError(
                f"the robot at {self.link} already has a host connection and closed this one: "
                "end the other `critter` command (or program) on it and retry"
            )
        if isinstance(frame.message, StateDrop):
            self.stats.state_drops += 1
            self.last_drop = frame.message
            for listener in self.drop_listeners:
                listener(frame.message)

    def _call(self, fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        try:
            return fn(*args, **kw)
        except HandshakeError as e:
            raise CritterError(f"the robot refused the handshake: {e}") from None
        except NackError as e:
            self.stats.nacks += 1
            raise _protocol_error(e, self.link) from None
        except ProtocolError as e:
            raise _protocol_error(e, self.link) from None
        finally:
            self._count_link_errors()

    def _count_link_errors(self) -> None:
        errors = self.client.link_errors
        if errors:
            for e in errors:
                if isinstance(e, BadCrcError):
                    self.stats.crc_errors += 1
                else:
                    self.stats.other_errors += 1
            errors.clear()
        self.stats.frames = self.client.decoder.frames

    def command(
        self,
        body: Command,
        *,
        sign: bool | None = None,
        accept: Callable[[Any], bool] | None = None,
    ) -> Any:
        """Send `body` and return the answer, sending it again when a command or its answer is
        lost.

        A state-changing command is sent again by LinkClient with the same request id,
        re-signed under a fresh counter: the robot answers a retry of a request it already
        applied with its remembered answer, so it is never applied twice. The robot remembers
        per session, so after a cut link (a new session) only a command that one more
        application leaves the same (WriteWeights, Idle, Stop) is repeated; any other state
        change left unanswered is an error that says to check.
        Queries are repeated freely, reopening a link that stays silent. Their answers carry no
        request id: `accept` rejects one that answers an earlier query (a late answer).
        """
        if body.requires_signature():
            return self._state_change(body)
        if accept is None:
            accept = answers_query(body)
        for attempt in range(RETRIES + 1):
            try:
                answer = self.client.command(body, sign=sign)
            except LinkTimeoutError as e:
                self._count_link_errors()
                if attempt == RETRIES:
                    raise _protocol_error(e, self.link) from None
                self.retries += 1
                if attempt >= 1:
                    self._reconnect()
                continue
            except ProtocolError as e:
                self._raise(e)
            self._count_link_errors()
            if accept is not None and not accept(answer):
                self.retries += 1
                continue
            if sign:
                self._last_signed = time.monotonic()
            return answer
        raise CritterError(
            f"the robot kept answering {type(body).__name__} out of turn (link {self.link}): "
            "is another program connected to it?"
        )

    def _state_change(self, body: Command) -> Any:
        resends = self.client.resends
        for session in range(2):
            try:
                answer = self.client.command(body, retries=RETRIES)
            except LinkTimeoutError as e:
                self._count_link_errors()
                self.retries += self.client.resends - resends
                resends = self.client.resends
                if session == 1 or self.settings is None or not _same_when_repeated(body):
                    raise CritterError(
                        f"no answer to {type(body).__name__} from the robot (link {self.link}, "
                        f"{e}): check `critter status` before repeating it"
                    ) from None
                self._reconnect()
                continue
            except ProtocolError as e:
                self.retries += self.client.resends - resends
                self._raise(e)
            self.retries += self.client.resends - resends
            self._count_link_errors()
            self._last_signed = time.monotonic()
            return answer
        raise AssertionError("unreachable: the second session returns or raises")

    def _raise(self, e: ProtocolError) -> None:
        if isinstance(e, NackError):
            self.stats.nacks += 1
        self._count_link_errors()
        raise _protocol_error(e, self.link) from None

    def say_hello(self) -> None:
        """A new session on the open link: the first, or a fresh HelloAck (the configuration
        hash after a parameter changed it)."""
        self._call(self.client.hello)
        self._last_signed = time.monotonic()

    def _reconnect(self) -> None:
        """Reopen a link that went silent (a cut connection) and say Hello again."""
        if self.settings is None:
            return
        deadline = time.monotonic() + RECONNECT_S
        while True:
            _close(self.transport)
            try:
                self.transport = open_transport(self.settings)
                self.client.transport = self.transport
                self.client.decoder = FrameDecoder()
                self.client.hello()
                self.reconnects += 1
                return
            except (CritterError, ProtocolError) as e:
                # (LinkBusy included: the robot may not have seen the cut connection close yet)
                if time.monotonic() > deadline:
                    raise CritterError(
                        f"lost the robot link {self.link} and could not reopen it in "
                        f"{RECONNECT_S:g} s: {e}"
                    ) from None
                time.sleep(0.2)

    def keepalive(self) -> None:
        """A signed GetStatus when the last signed message is older than KEEPALIVE_S."""
        if time.monotonic() - self._last_signed >= KEEPALIVE_S:
            self.command(Command.GetStatus(), sign=True)

    def poll(self) -> None:
        """Read what telemetry has arrived (to `drop_listeners`), without keeping alive."""
        for frame in self._call(self.client.poll):
            self._on_frame(frame)

    def pump(self, seconds: float, until: Callable[[StateDrop], bool] | None = None) -> None:
        """Read telemetry and keep the link alive for `seconds`, or until a StateDrop that
        arrives meanwhile satisfies `until`."""

        def step(deadline: float) -> bool:
            self.keepalive()
            self.poll()
            return time.monotonic() < deadline

        self._pump(step, seconds, until)

    def _pump(
        self,
        step: Callable[[float], bool],
        seconds: float,
        until: Callable[[StateDrop], bool] | None,
    ) -> None:
        """Run `step(deadline)` (one read; False: no more) until it says so or a StateDrop it
        delivered satisfies `until`."""
        deadline = time.monotonic() + seconds
        seen: list[StateDrop] = []
        if until is not None:
            self.drop_listeners.append(seen.append)
        try:
            while True:
                more = step(deadline)
                if until is not None and any(until(d) for d in seen):
                    return
                seen.clear()
                if not more:
                    return
        finally:
            if until is not None:
                self.drop_listeners.remove(seen.append)

    # ------------------------------------------------------------ queries
    @property
    def config_hash(self) -> int:
        return self.hello_ack.config_hash

    @property
    def firmware_version(self) -> str:
        v = self.hello_ack.firmware_version
        return f"{v.major}.{v.minor}.{v.patch}"

    def status(self) -> Status:
        return self.command(Command.GetStatus())

    def learner_status(self, k: int) -> LearnerStatus:
        return self.command(Command.GetLearnerStatus(learner=k))

    def get_parameter(self, pid: ParameterId) -> Parameter:
        return self.command(Command.GetParameter(id=pid))

    def optional_parameter(self, pid: ParameterId) -> Parameter | None:
        """GetParameter, or None if the firmware has no such parameter (a horde's on the fixed
        thesis bank): a probe, not counted as a refusal."""
        try:
            return self.get_parameter(pid)
        except UnknownParameterError:
            self.stats.nacks = max(0, self.stats.nacks - 1)
            return None

    def set_parameter(self, parameter: Parameter) -> None:
        self.command(Command.SetParameter(parameter=parameter))

    def ranges(self, sensors: range | list[int]) -> dict[int, tuple[int, int]]:
        out = {}
        for s in sensors:
            p = self.get_parameter(ParameterId.CalibrationRange(sensor=s))
            out[s] = (p.min, p.max)
        return out

    def list_logs(self) -> LogList:
        return self.command(Command.ListLogs())

    def read_log(self, log: int, offset: int, length: int = LOG_READ_BYTES) -> Any:
        return self.command(Command.ReadLog(log=log, offset=offset, len=length))

    # ------------------------------------------------------------ modes
    def set_mode(self, mode: Mode) -> None:
        self.command(Command.SetMode(mode=mode))

    def wait_for(
        self,
        done: Callable[[Status], bool],
        timeout: float,
        what: str,
        on_status: Callable[[Status], None] | None = None,
        poll_s: float = 0.05,
        hint: Callable[[StateDrop], bool] | None = None,
    ) -> Status:
        """Poll Status (keeping the link alive) until `done`; CritterError after `timeout` s.
        With `hint`, a StateDrop that satisfies it ends the wait between two polls at once
        (the telemetry shows the change first), so a wait ends within a few ticks of it
        however fast a lockstep world runs."""
        deadline = time.monotonic() + timeout
        while True:
            s = self.status()
            if on_status is not None:
                on_status(s)
            if done(s):
                return s
            if time.monotonic() > deadline:
                raise CritterError(
                    f"timed out after {timeout:g} s waiting for {what} (robot mode "
                    f"{ModeKind(s.mode).name}, tick {s.tick}); is the robot bus (or simulator) "
                    "running?"
                )
            self.pump(poll_s, until=hint)

    def stop_to_idle(self, timeout: float = 3.0) -> Status:
        """Idle with the wheels stopped, confirmed by the robot's own telemetry."""
        self.set_mode(Mode.Idle())
        status = self.wait_for(lambda s: s.mode == ModeKind.Idle, timeout, "Idle")
        seen: list[StateDrop] = []
        self.drop_listeners.append(seen.append)
        try:
            deadline = time.monotonic() + timeout
            while not any(d.mode == ModeKind.Idle and d.wheel_commands == (0, 0, 0) for d in seen):
                if time.monotonic() > deadline:
                    if not seen:
                        # No StateDrop at all: the telemetry is off (a period of 0 ticks).
                        raise CritterError(
                            "the robot reports Idle but sends no telemetry to show the wheels "
                            "stopped (is its telemetry period 0?): turn it back on with "
                            "`critter params set telemetry_period=10`, then run `critter idle`"
                        )
                    raise CritterError(
                        "the robot reports Idle but no telemetry shows the wheels stopped; "
                        "check it and run `critter idle`"
                    )
                self.pump(0.02)
        finally:
            self.drop_listeners.remove(seen.append)
        return status

    def drive(self, wheels: tuple[int, int, int]) -> None:
        """Manual wheel commands (Idle only), signed."""
        self._call(self.client.drive, ControlDrop.Wheels(commands=tuple(wheels)))
        self._last_signed = time.monotonic()

    # ------------------------------------------------------------ weights
    def read_weights(self, k: int, vector: WeightVector) -> list[int]:
        values: list[int] = []
        total = None
        while total is None or len(values) < total:
            offset = len(values)
            chunk = self.command(
                Command.ReadWeights(
                    learner=k, vector=vector, offset=offset, len=WEIGHTS_CHUNK_VALUES
                )
            )
            if total is not None and chunk.total != total:
                raise CritterError(
                    f"learner {k}'s weight count changed during the pull: pull again"
                )
            total = chunk.total
            if not chunk.values and len(values) < total:
                raise CritterError(f"learner {k}: the robot sent an empty weights chunk")
            values.extend(chunk.values)
            self.keepalive()
        return values

    def write_weights(self, k: int, vector: WeightVector, values: list[int]) -> None:
        total = len(values)
        for offset in range(0, total, WEIGHTS_CHUNK_VALUES):
            chunk = WeightsChunk(
                learner=k,
                vector=vector,
                offset=offset,
                total=total,
                values=list(values[offset : offset + WEIGHTS_CHUNK_VALUES]),
            )
            self.command(Command.WriteWeights(chunk=chunk))


def answers_query(body: Command) -> Callable[[Any], bool] | None:
    """For a query whose answer names what it answers, a check that an answer is to this
    query and not a late one to an earlier query of the same kind."""
    if isinstance(body, Command.GetParameter):
        pid = body.id
        return lambda p: (
            type(p).__name__ == type(pid).__name__
            and all(
                getattr(p, f) == getattr(pid, f)
                for f in ("learner", "sensor", "demon")
                if hasattr(pid, f)
            )
        )
    if isinstance(body, Command.ReadLog):
        return lambda c: (c.log, c.offset) == (body.log, body.offset)
    if isinstance(body, Command.ReadWeights):
        return lambda c: (c.learner, c.vector, c.offset) == (body.learner, body.vector, body.offset)
    if isinstance(body, Command.GetLearnerStatus):
        return lambda ls: ls.learner == body.learner
    return None


def _same_when_repeated(body: Command) -> bool:
    """A state change whose repetition leaves the robot as one application does: writing the
    same weights again, or Idle / Stop again (so a stop still gets through a cut link)."""
    if isinstance(body, Command.WriteWeights):
        return True
    return isinstance(body, Command.SetMode) and isinstance(body.mode, Mode.Idle | Mode.Stop)


def _close(transport: Any) -> None:
    close = getattr(transport, "close", None)
    if close is not None:
        with contextlib.suppress(OSError):
            close()
