"""A small host-link client that signs what must be signed, numbers frames and matches answers.

It works over any byte transport with ``write(bytes)`` and ``read(n) -> bytes`` (a pyserial
``Serial``, including ``serial.serial_for_url("socket://host:port", timeout=...)``, or a socket
wrapped with :class:`SocketTransport`). The host CLI and the HIL tests build on it.
"""

from __future__ import annotations

import socket
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

from critter_protocol.auth import Key, Signer, new_host_nonce, unsigned_command
from critter_protocol.errors import (
    EncodeError,
    FrameError,
    HandshakeError,
    LinkTimeoutError,
    NackError,
    ProtocolError,
    SessionExhaustedError,
)
from critter_protocol.link import PROTOCOL_VERSION, FrameDecoder, encode_frame
from critter_protocol.messages import (
    Ack,
    Command,
    ControlDrop,
    Frame,
    Heartbeat,
    Hello,
    HelloAck,
    HelloVerdict,
    LearnerStatus,
    LogChunk,
    LogList,
    Nack,
    Parameter,
    Request,
    Status,
    Version,
    WeightsChunk,
)

# The message that answers each query; state-changing commands are answered with an Ack.
_ANSWERS: dict[type, type] = {
    Command.GetStatus: Status,
    Command.GetParameter: Parameter,
    Command.GetLearnerStatus: LearnerStatus,
    Command.ListLogs: LogList,
    Command.ReadLog: LogChunk,
    Command.ReadWeights: WeightsChunk,
}


class Transport(Protocol):
    def write(self, data: bytes) -> Any: ...

    def read(self, n: int) -> bytes: ...


class SocketTransport:
    """A connected socket as a Transport; `read` returns b"" after `timeout` seconds."""

    def __init__(self, sock: socket.socket, timeout: float = 0.05) -> None:
        self.sock = sock
        self.sock.settimeout(timeout)

    def write(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError as e:
            raise LinkTimeoutError(f"cannot send on the host link: {e}") from None

    def read(self, n: int) -> bytes:
        try:
            return self.sock.recv(n)
        except TimeoutError:
            return b""
        except OSError as e:
            raise LinkTimeoutError(f"cannot read the host link: {e}") from None


class LinkClient:
    """Host side of one host link.

    - `hello()` checks protocol version and configuration hash and starts a session: a fresh
      random host nonce, the robot's nonce from the HelloAck, a signer whose counter starts at 1
      (see `critter_protocol.auth`). A new Hello (a reconnect, a robot reboot) is a new session.
    - `command(body)` signs state-changing commands, sends, and returns the answer (Ack or the
      data message), raising NackError on a Nack.
    - `drive(ControlDrop...)` sends a signed ControlDrop without waiting.
    - A session whose counter is spent (2⁶⁴−1) is replaced by a new Hello before signing.
    - Frames that are not the awaited answer (StateDrops, heartbeats) go to `on_frame`, or are
      kept in `unsolicited` (bounded).
    """

    def __init__(
        self,
        transport: Transport,
        key: Key,
        *,
        timeout: float = 1.0,
        host_version: Version | None = None,
        on_frame: Callable[[Frame], None] | None = None,
    ) -> None:
        self.transport = transport
        self.key = key
        self.signer: Signer | None = None
        self._expected_config_hash: int | None = None
        self.timeout = timeout
        self.host_version = host_version or Version(major=0, minor=1, patch=0)
        self.on_frame = on_frame
        self.decoder = FrameDecoder()
        self.unsolicited: deque[Frame] = deque(maxlen=1024)
        self.link_errors: list[FrameError] = []
        self.hello_ack: HelloAck | None = None
        self._seq = 0
        self._request_id = 0
        # Commands sent again by `command(..., retries=N)` because an answer did not come.
        self.resends = 0

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        return self._seq

    def send(self, message: Any) -> int:
        """Frame and send a message; returns its sequence number."""
        seq = self._next_seq()
        wire = encode_frame(Frame(seq=seq, message=message))
        try:
            self.transport.write(wire)
        except OSError as e:  # pyserial's SerialException is an OSError
            raise LinkTimeoutError(f"cannot send on the host link: {e}") from None
        return seq

    def poll(self) -> list[Frame]:
        """Read what is available and return the frames decoded (errors go to link_errors)."""
        try:
            data = self.transport.read(4096)
        except OSError as e:
            raise LinkTimeoutError(f"cannot read the host link: {e}") from None
        frames = []
        for item in self.decoder.feed(data):
            if isinstance(item, Frame):
                frames.append(item)
            else:
                self.link_errors.append(item)
        return frames

    def _await(self, accept: Callable[[Frame], bool]) -> Frame:
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            for frame in self.poll():
                if accept(frame):
                    return frame
                if self.on_frame is not None:
                    self.on_frame(frame)
                else:
                    self.unsolicited.append(frame)
        raise LinkTimeoutError(
            f"no answer from the robot within {self.timeout} s: check the link and that the "
            "firmware is running"
        )

    def hello(self, expected_config_hash: int | None = None) -> HelloAck:
        """Handshake and a new session; raises HandshakeError with the reason on a mismatch."""
        self.signer = None
        host_nonce = new_host_nonce()
        self.send(Hello(PROTOCOL_VERSION, self.host_version, expected_config_hash, host_nonce))
        ack = self._await(lambda f: isinstance(f.message, HelloAck)).message
        if ack.verdict == HelloVerdict.ProtocolMismatch or ack.protocol_version != PROTOCOL_VERSION:
            raise HandshakeError(
                f"robot speaks protocol {ack.protocol_version}, this host {PROTOCOL_VERSION}: "
                "update the host package or the firmware so they match"
            )
        if ack.verdict == HelloVerdict.ConfigMismatch:
            raise HandshakeError(
                f"robot runs configuration {ack.config_hash:#010x}, the host expects "
                f"{expected_config_hash:#010x}: re-provision the robot or use its configuration"
            )
        self.signer = Signer(self.key, host_nonce, ack.robot_nonce)
        self._expected_config_hash = expected_config_hash
        self.hello_ack = ack
        return ack

    def command(self, body: Command, *, sign: bool | None = None, retries: int = 0) -> Any:
        """Send a command and return the answer's message; NackError on a Nack.

        State-changing commands are always signed; `sign=True` signs a query too. Every
        command gets a new request id, which its Ack or Nack echoes. With `retries`, a command
        whose answer does not arrive within the timeout is sent again up to that many times:
        the same request id, re-signed under a fresh counter, so the robot's replay protection
        does not refuse it and the robot, which remembers the answers to its last requests in
        the session, answers a retry of a command it already applied with the same Ack instead
        of applying it twice. A late answer to an earlier attempt counts as the answer.
        """
        if not isinstance(body, Command):
            raise EncodeError(f"{type(body).__name__} is not a Command")
        if retries < 0:
            raise EncodeError(f"retries must be 0 or more, not {retries}")
        self._request_id = (self._request_id + 1) & 0xFFFFFFFF
        request = Request(id=self._request_id, command=body)
        signs = bool(sign) or body.requires_signature()
        expected = _ANSWERS.get(type(body), Ack)

        def answers(frame: Frame) -> bool:
            m = frame.message
            if isinstance(m, Ack | Nack):
                return m.request_id == request.id
            return isinstance(m, expected)

        retries_left = retries
        while True:
            self.send(self._sign(request) if signs else unsigned_command(body, request.id))
            try:
                answer = self._await(answers).message
            except LinkTimeoutError:
                if retries_left == 0:
                    raise
                retries_left -= 1
                self.resends += 1
                continue
            if isinstance(answer, Nack):
                raise NackError(answer.command_seq, answer.reason.name, answer.detail)
            return answer

    def drive(self, control: ControlDrop) -> int:
        """Send a signed ControlDrop; returns its sequence number."""
        return self.send(self._sign(control))

    def _sign(self, body: Request | ControlDrop) -> Any:
        if self.signer is None:
            raise HandshakeError(
                "no session with the robot: call hello() before sending signed messages"
            )
        try:
            return self.signer.sign(body)
        except SessionExhaustedError:
            # A new session's counter starts at 1, so this recursion is one level deep.
            self.hello(self._expected_config_hash)
            return self._sign(body)

    def heartbeat(self, uptime_ms: int) -> int:
        return self.send(Heartbeat(uptime_ms=uptime_ms & 0xFFFFFFFF))


__all__ = ["LinkClient", "ProtocolError", "SocketTransport", "Transport"]
