"""Host-link framing: ``0x00 ‖ COBS(version ‖ postcard(frame) ‖ CRC-32) ‖ 0x00``.

As ``protocol/src/link.rs``: the CRC is CRC-32/ISO-HDLC (zlib.crc32) over version and postcard
bytes, little-endian; each frame starts and ends with a delimiter; the streaming decoder
resyncs at the next 0x00 and reports each run of bad input between two good frames once.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable

from cobs import cobs

from critter_protocol.errors import (
    BadCrcError,
    EncodeError,
    FrameError,
    GarbageError,
    MalformedError,
    OversizedError,
    TruncatedError,
    UnknownMessageError,
    WrongVersionError,
)
from critter_protocol.messages import FRAME, MESSAGE_KINDS, Frame, Hello, HelloVerdict
from critter_protocol.postcard import U16, U32, Reader

PROTOCOL_VERSION = 2
MAX_PAYLOAD = 220
MAX_ENCODED = MAX_PAYLOAD + (MAX_PAYLOAD + 253) // 254
MAX_WIRE_FRAME = MAX_ENCODED + 2
STATE_DROP_MAX_WIRE = 120

DEFAULT_LINK_BAUD = 115_200
BITS_PER_BYTE = 10
TICKS_PER_SECOND = 100
TELEMETRY_HEADROOM_PERCENT = 25


def telemetry_period_for(baud: int, headroom_percent: int, frame_len: int) -> int:
    """Smallest period in ticks at which drops of `frame_len` bytes leave the headroom free."""
    budget_bits = baud * (100 - headroom_percent) // 100
    bits_per_tick = frame_len * BITS_PER_BYTE * TICKS_PER_SECOND
    return max(1, -(-bits_per_tick // budget_bits))


DEFAULT_TELEMETRY_PERIOD_TICKS = telemetry_period_for(
    DEFAULT_LINK_BAUD, TELEMETRY_HEADROOM_PERCENT, STATE_DROP_MAX_WIRE
)


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC, the host link's and the log chunks' CRC."""
    return zlib.crc32(data) & 0xFFFFFFFF


def encode_frame(frame: Frame) -> bytes:
    """A frame as it goes on the wire, both delimiters included."""
    payload = bytearray([PROTOCOL_VERSION])
    FRAME.encode(frame, payload)
    payload += crc32(bytes(payload)).to_bytes(4, "little")
    if len(payload) > MAX_PAYLOAD:
        raise EncodeError(f"frame of {len(payload)} bytes exceeds MAX_PAYLOAD ({MAX_PAYLOAD})")
    return b"\x00" + cobs.encode(bytes(payload)) + b"\x00"


def decode_payload(encoded: bytes) -> Frame:
    """Decode the bytes between two delimiters."""
    try:
        payload = cobs.decode(encoded)
    except cobs.DecodeError:
        raise GarbageError(
            "bytes between delimiters are not COBS: line noise or a different framing"
        ) from None
    if len(payload) < 5:
        raise TruncatedError("frame too short: it was cut off")
    body, crc_bytes = payload[:-4], payload[-4:]
    received = int.from_bytes(crc_bytes, "little")
    computed = crc32(body)
    if received != computed:
        raise BadCrcError(received, computed)
    if body[0] != PROTOCOL_VERSION:
        raise WrongVersionError(body[0], PROTOCOL_VERSION)
    r = Reader(body)
    r.pos = 1
    U16.decode(r)  # seq
    message_id = U32.decode(r)
    if message_id >= MESSAGE_KINDS:
        raise UnknownMessageError(message_id, MESSAGE_KINDS)
    r.pos = 1
    frame = FRAME.decode(r)
    if r.pos != len(body):
        raise MalformedError(
            "frame passed its CRC but has bytes left over: the peer encodes it differently"
        )
    return frame


def decode_frame(wire: bytes) -> Frame:
    """Decode one wire frame (with or without its delimiters)."""
    inner = wire[1:] if wire[:1] == b"\x00" else wire
    inner = inner[:-1] if inner[-1:] == b"\x00" else inner
    if len(inner) > MAX_ENCODED:
        raise OversizedError(f"more than {MAX_ENCODED} bytes without a frame delimiter")
    if b"\x00" in inner:
        raise GarbageError("a frame delimiter inside the frame")
    return decode_payload(bytes(inner))


def hello_verdict(hello: Hello, config_hash: int) -> HelloVerdict:
    """The robot's verdict on a Hello."""
    if hello.protocol_version != PROTOCOL_VERSION:
        return HelloVerdict.ProtocolMismatch
    if hello.expected_config_hash is not None and hello.expected_config_hash != config_hash:
        return HelloVerdict.ConfigMismatch
    return HelloVerdict.Accepted


class FrameDecoder:
    """The streaming decoder: feed bytes in any chunking; get frames and FrameErrors back.

    Errors are returned, not raised, so one bad frame never stops the stream. Each run of bad
    input between two good frames is reported once (its first error); `bad_chunks` and
    `discarded_bytes` count everything.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflowed = False
        self._in_bad_run = False
        self.frames = 0
        self.errors = 0
        self.bad_chunks = 0
        self.discarded_bytes = 0

    def feed(self, data: Iterable[int] | bytes) -> list[Frame | FrameError]:
        """Take bytes; return the frames completed and the first error of each bad run."""
        out: list[Frame | FrameError] = []
        data = bytes(data)
        start = 0
        while True:
            end = data.find(b"\x00", start)
            piece = data[start:] if end < 0 else data[start:end]
            room = MAX_ENCODED - len(self._buf)
            if len(piece) > room:
                self._buf += piece[:room]
                self.discarded_bytes += len(piece) - room
                self._overflowed = True
            else:
                self._buf += piece
            if end < 0:
                return out
            item = self._end_chunk()
            if item is not None:
                out.append(item)
            start = end + 1

    def _end_chunk(self) -> Frame | FrameError | None:
        chunk, overflowed = bytes(self._buf), self._overflowed
        self._buf.clear()
        self._overflowed = False
        if not chunk and not overflowed:
            return None
        try:
            if overflowed:
                raise OversizedError(f"more than {MAX_ENCODED} bytes without a frame delimiter")
            frame = decode_payload(chunk)
        except FrameError as error:
            self.bad_chunks += 1
            self.discarded_bytes += len(chunk)
            if self._in_bad_run:
                return None
            self._in_bad_run = True
            self.errors += 1
            return error
        self._in_bad_run = False
        self.frames += 1
        return frame

    def finish(self) -> FrameError | None:
        """End of input: bytes still waiting for a delimiter are a truncated frame."""
        pending = bool(self._buf) or self._overflowed
        was_bad = self._in_bad_run
        self._buf.clear()
        self._overflowed = False
        self._in_bad_run = False
        if pending and not was_bad:
            self.errors += 1
            return TruncatedError("input ended inside a frame: it was cut off")
        return None
