"""Authenticated control in sessions, as ``protocol/src/auth.rs`` (whose module documentation
explains the design).

Every accepted Hello starts a session: the host sends a fresh random ``host_nonce``, the robot
answers its own fresh ``robot_nonce`` in the HelloAck, and

    session_key = HMAC-SHA256(key, b"critter session v1" ‖ host_nonce ‖ robot_nonce)
    tag         = HMAC-SHA256(session_key, counter as 8 little-endian bytes ‖ postcard(body))[:16]

The counter restarts at 1 in every session and rises strictly within it. A frame recorded in one
session (before a reboot, or before another Hello) never verifies in another, and a host that has
used a session's last counter (2⁶⁴−1) sends Hello and continues in a new one.

The key file is one line of 64 hex digits (32 bytes); blank lines and lines starting with '#'
are ignored.
"""

from __future__ import annotations

import hashlib
import hmac
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from critter_protocol.errors import (
    AuthError,
    BadTagError,
    EncodeError,
    KeyFileError,
    NoSessionError,
    ReplayedError,
    SessionExhaustedError,
    UnsignedError,
)
from critter_protocol.messages import (
    CONTROL_DROP,
    NONCE_LEN,
    REMEMBERED_REQUESTS,
    REQUEST,
    TAG_LEN,
    Command,
    ControlDrop,
    NackReason,
    Request,
    SignedCommand,
    SignedControlDrop,
)

KEY_LEN = 32


# The characters with Unicode's White_Space property (Rust's `char::is_whitespace`).
_WHITE_SPACE = (
    "\t\n\x0b\x0c\r \x85\xa0\u1680"
    + "".join(map(chr, range(0x2000, 0x200B)))
    + ("\u2028\u2029\u202f\u205f\u3000")
)


class Key:
    """A per-robot signing key. Its repr never shows the key."""

    __slots__ = ("_bytes",)

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_LEN:
            raise KeyFileError(f"a key is {KEY_LEN} bytes, got {len(key)}")
        self._bytes = bytes(key)

    def __repr__(self) -> str:
        return "Key(..)"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Key) and hmac.compare_digest(self._bytes, other._bytes)

    def __hash__(self) -> int:
        return hash(self._bytes)

    @property
    def raw(self) -> bytes:
        return self._bytes

    @classmethod
    def parse(cls, text: str) -> Key:
        # As Rust's `str::lines` and `str::trim` split and trim, so that both accept the same
        # files: lines end at "\n" (a "\r" before it is dropped), and only Unicode White_Space
        # is trimmed (str.splitlines and str.strip take more, \x1c to \x1f among them).
        lines = [ln.removesuffix("\r").strip(_WHITE_SPACE) for ln in text.split("\n")]
        lines = [ln for ln in lines if ln and not ln.startswith("#")]
        if not lines:
            raise KeyFileError("key file holds no key: write one line of 64 hex digits (32 bytes)")
        if len(lines) > 1:
            raise KeyFileError("key file holds more than one key line; keep exactly one")
        line = lines[0]
        for i, ch in enumerate(line):
            if ch not in "0123456789abcdefABCDEF":
                raise KeyFileError(f"key line has a non-hex character at position {i}")
        if len(line) != 2 * KEY_LEN:
            raise KeyFileError(
                f"key line has {len(line)} hex digits; it needs exactly 64 (32 bytes)"
            )
        return cls(bytes.fromhex(line))

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> Key:
        try:
            text = Path(path).read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError) as e:
            raise KeyFileError(f"cannot read the key file {path}: {e}") from None
        return cls.parse(text)

    @classmethod
    def generate(cls) -> Key:
        return cls(os.urandom(KEY_LEN))

    def to_file_text(self) -> str:
        return "# critter robot signing key (HMAC-SHA256), keep secret\n" + self._bytes.hex() + "\n"


def _body_bytes(body: Any) -> bytes:
    out = bytearray()
    if isinstance(body, ControlDrop):
        CONTROL_DROP.encode(body, out)
    elif isinstance(body, Request):
        REQUEST.encode(body, out)
    else:
        raise EncodeError(
            f"only ControlDrop and Request are signed, not {type(body).__name__}: wrap a "
            "Command in Request(id, command)"
        )
    return bytes(out)


SESSION_LABEL = b"critter session v1"
ROBOT_NONCE_LABEL = b"critter robot nonce v1"
COUNTER_MAX = (1 << 64) - 1


def new_host_nonce() -> bytes:
    """A fresh random host nonce for a Hello (never reuse one)."""
    return os.urandom(NONCE_LEN)


def _nonce(value: bytes, name: str) -> bytes:
    if not isinstance(value, bytes | bytearray) or len(value) != NONCE_LEN:
        raise EncodeError(f"{name} must be {NONCE_LEN} bytes")
    return bytes(value)


class SessionKey:
    """The key one session signs with. Its repr never shows the key."""

    __slots__ = ("_bytes",)

    def __init__(self, key: Key, host_nonce: bytes, robot_nonce: bytes) -> None:
        data = SESSION_LABEL + _nonce(host_nonce, "host_nonce") + _nonce(robot_nonce, "robot_nonce")
        self._bytes = hmac.new(key.raw, data, hashlib.sha256).digest()

    def __repr__(self) -> str:
        return "SessionKey(..)"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SessionKey) and hmac.compare_digest(self._bytes, other._bytes)

    def __hash__(self) -> int:
        return hash(self._bytes)

    @property
    def raw(self) -> bytes:
        return self._bytes


def tag(session: SessionKey, counter: int, body: ControlDrop | Request) -> bytes:
    """The truncated tag of `body` under `counter` in `session`."""
    if not 0 <= counter <= COUNTER_MAX:
        raise EncodeError(f"counter {counter} is not a u64")
    mac = hmac.new(session.raw, counter.to_bytes(8, "little") + _body_bytes(body), hashlib.sha256)
    return mac.digest()[:TAG_LEN]


def sign(
    session: SessionKey, counter: int, body: ControlDrop | Request
) -> SignedControlDrop | SignedCommand:
    """`body` signed in `session` under `counter`."""
    cls = SignedControlDrop if isinstance(body, ControlDrop) else SignedCommand
    return cls(counter=counter, body=body, tag=tag(session, counter, body))


def unsigned_command(command: Command, request_id: int = 0) -> SignedCommand:
    """A query that needs no signature (GetStatus, ReadLog, ...)."""
    return SignedCommand(counter=0, body=Request(id=request_id, command=command), tag=None)


@dataclass
class Refusals:
    unsigned: int = 0
    bad_tag: int = 0
    replayed: int = 0


def nack_reason(error: AuthError) -> NackReason:
    if isinstance(error, UnsignedError):
        return NackReason.Unsigned
    if isinstance(error, NoSessionError):
        return NackReason.NoHello
    if isinstance(error, ReplayedError | SessionExhaustedError):
        return NackReason.Replayed
    return NackReason.BadTag


class Verifier:
    """The robot's side: sessions opened by Hello; refuses unsigned, tampered, other-session and
    replayed messages and counts them."""

    def __init__(self, key: Key, boot_nonce: bytes) -> None:
        self._key = key
        self._boot_nonce = _nonce(boot_nonce, "boot_nonce")
        self._sessions_opened = 0
        self._session: SessionKey | None = None
        self._last: int | None = None
        self._answered: dict[int, NackReason | bool] = {}
        self.refusals = Refusals()

    def open_session(self, host_nonce: bytes) -> bytes:
        """Start a session for a Hello; returns the robot nonce for the HelloAck."""
        self._sessions_opened = (self._sessions_opened + 1) & COUNTER_MAX
        robot_nonce = hashlib.sha256(
            ROBOT_NONCE_LABEL + self._boot_nonce + self._sessions_opened.to_bytes(8, "little")
        ).digest()[:NONCE_LEN]
        self._session = SessionKey(self._key, host_nonce, robot_nonce)
        self._last = None
        self._answered = {}
        return robot_nonce

    def end_session(self) -> None:
        self._session = None
        self._last = None
        self._answered = {}

    @property
    def in_session(self) -> bool:
        return self._session is not None

    @property
    def last_counter(self) -> int | None:
        """The last counter accepted in this session, if any."""
        return self._last

    def verify(self, message: SignedControlDrop | SignedCommand) -> None:
        """Raise an AuthError unless `message` is signed, intact, of this session and new."""
        try:
            self._check(message)
        except UnsignedError:
            self.refusals.unsigned += 1
            raise
        except ReplayedError:
            self.refusals.replayed += 1
            raise
        except NoSessionError:
            self.refusals.bad_tag += 1
            raise
        except (BadTagError, EncodeError):
            self.refusals.bad_tag += 1
            raise BadTagError(_BAD_TAG) from None
        self._last = message.counter

    def _check(self, message: SignedControlDrop | SignedCommand) -> None:
        if message.tag is None:
            raise UnsignedError("control message is not signed: sign it with the robot's key")
        if self._session is None:
            raise NoSessionError(
                "no session on this link: send Hello, then sign with its session key"
            )
        expected = tag(self._session, message.counter, message.body)
        if not hmac.compare_digest(expected, bytes(message.tag)):
            raise BadTagError(_BAD_TAG)
        if self._last is not None and message.counter <= self._last:
            raise ReplayedError(message.counter, self._last)

    def verify_command(self, message: SignedCommand) -> None:
        """Unsigned queries pass; state-changing commands must verify."""
        if message.tag is None and not message.body.command.requires_signature():
            return
        self.verify(message)

    def recall(self, request_id: int) -> NackReason | bool | None:
        """The answer given in this session to state-changing request `request_id` (True for
        an Ack, the NackReason of a Nack), if it is one of the last REMEMBERED_REQUESTS."""
        return self._answered.get(request_id) if self._session is not None else None

    def remember(self, request_id: int, outcome: NackReason | bool) -> None:
        """Record the answer to a verified state-changing request, for `recall`."""
        if self._session is None:
            return
        self._answered.pop(request_id, None)
        self._answered[request_id] = outcome
        while len(self._answered) > REMEMBERED_REQUESTS:
            self._answered.pop(next(iter(self._answered)))


_BAD_TAG = (
    "control message tag does not match: wrong key, altered message, or a message of an "
    "earlier session (send Hello and sign with the new session key)"
)


class Signer:
    """The host's side of one session: signs with a counter that rises from 1."""

    def __init__(self, key: Key, host_nonce: bytes, robot_nonce: bytes) -> None:
        self._session = SessionKey(key, host_nonce, robot_nonce)
        self.counter = 0

    @property
    def session_key(self) -> SessionKey:
        """The session's key (to check or forge frames in tests; never print it)."""
        return self._session

    def sign(self, body: ControlDrop | Request) -> SignedControlDrop | SignedCommand:
        """Sign with the next counter; SessionExhaustedError after 2⁶⁴−1 (send Hello)."""
        if self.counter >= COUNTER_MAX:
            raise SessionExhaustedError(
                "the session's counter reached 2^64-1: send Hello for a new session"
            )
        signed = sign(self._session, self.counter + 1, body)
        self.counter += 1
        return signed
