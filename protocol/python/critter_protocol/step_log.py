"""The step-log format, as ``protocol/src/step_log.rs`` (whose module documentation has the
layout): chunks of ``CHUNK_BYTES`` holding up to ``RECORDS_PER_CHUNK`` records, one per decision,
each with the tick, all 46 raw sensors, the action, its behaviour probability (Q15) and flags.

``parse_log(data)`` reads what ``Command.ReadLog`` serves (whole chunk slots, each CRC-checked)
into chunk headers and records; ``encode_chunk`` writes one chunk (for tests and tools).
"""

from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass

from critter_protocol.errors import ProtocolError
from critter_protocol.sensors import SENSOR_COUNT

CHUNK_BYTES = 1024
CHUNK_HEADER_BYTES = 16
RECORD_HEADER_BYTES = 8
RECORD_BYTES = RECORD_HEADER_BYTES + 2 * SENSOR_COUNT
RECORDS_PER_CHUNK = (CHUNK_BYTES - CHUNK_HEADER_BYTES) // RECORD_BYTES
LAST_ACTION_SHIFT = 4

_HEADER = struct.Struct("<IHBBII")
_RECORD = struct.Struct(f"<IBBH{SENSOR_COUNT}h")


class Flag(enum.IntFlag):
    """Record flags (low nibble of ``Record.flags``)."""

    LEARNED = 1 << 0
    EPISODE_START = 1 << 1
    EVALUATING = 1 << 2
    FAULTED = 1 << 3


class LogFormatError(ProtocolError):
    """Bytes that are not a valid step-log chunk; the message says what to do."""


class LogCrcError(LogFormatError):
    """A chunk's CRC does not match its bytes: corrupted; pull it again."""


@dataclass(frozen=True)
class ChunkHeader:
    seq: int
    epoch: int
    records: int
    first_decision: int
    crc: int

    @property
    def used_bytes(self) -> int:
        return CHUNK_HEADER_BYTES + self.records * RECORD_BYTES


@dataclass(frozen=True)
class Record:
    tick: int
    action: int
    flags: int
    mu_q15: int
    sensors: tuple[int, ...]

    @property
    def last_action(self) -> int:
        """The last-action feature (the action before this one)."""
        return self.flags >> LAST_ACTION_SHIFT

    @property
    def kind(self) -> Flag:
        return Flag(self.flags & 0x0F)


def chunk_crc(used: bytes) -> int:
    """CRC-32 over a chunk's first 12 header bytes and its records."""
    return zlib.crc32(bytes(used[CHUNK_HEADER_BYTES:]), zlib.crc32(bytes(used[:12])))


def parse_chunk(chunk: bytes) -> tuple[ChunkHeader, list[Record]]:
    """One chunk (a slot, or at least its used bytes), checked: record length, count, CRC."""
    if len(chunk) < CHUNK_HEADER_BYTES:
        raise LogFormatError("log chunk cut off before its last record: pull it again")
    seq, epoch, record_len, records, first, crc = _HEADER.unpack_from(chunk)
    if record_len != RECORD_BYTES:
        raise LogFormatError(
            f"log records of {record_len} bytes, this version reads {RECORD_BYTES}: "
            "use host and firmware of one release"
        )
    if records > RECORDS_PER_CHUNK:
        raise LogFormatError(
            f"log chunk claims {records} records, at most {RECORDS_PER_CHUNK} fit: "
            "the header is corrupt"
        )
    header = ChunkHeader(seq, epoch, records, first, crc)
    if len(chunk) < header.used_bytes:
        raise LogFormatError("log chunk cut off before its last record: pull it again")
    computed = chunk_crc(chunk[: header.used_bytes])
    if computed != crc:
        raise LogCrcError(
            f"log chunk CRC {crc:#010x} does not match its bytes ({computed:#010x}): "
            "corrupted; pull it again"
        )
    out = []
    for i in range(records):
        tick, action, flags, mu, *sensors = _RECORD.unpack_from(
            chunk, CHUNK_HEADER_BYTES + i * RECORD_BYTES
        )
        out.append(Record(tick, action, flags, mu, tuple(sensors)))
    return header, out


def parse_log(data: bytes) -> tuple[list[ChunkHeader], list[Record]]:
    """The chunk slots a ReadLog pull returns, each parsed and CRC-checked, in order."""
    if len(data) % CHUNK_BYTES:
        raise LogFormatError(
            f"a pulled log is whole chunks of {CHUNK_BYTES} bytes, got {len(data)}: "
            "the pull was cut off; pull again"
        )
    headers: list[ChunkHeader] = []
    records: list[Record] = []
    for i in range(0, len(data), CHUNK_BYTES):
        h, recs = parse_chunk(data[i : i + CHUNK_BYTES])
        headers.append(h)
        records.extend(recs)
    return headers, records


def encode_chunk(seq: int, epoch: int, first_decision: int, records: list[Record]) -> bytes:
    """A sealed chunk slot (CHUNK_BYTES, zero tail) holding `records`."""
    if len(records) > RECORDS_PER_CHUNK:
        raise LogFormatError(f"a chunk holds at most {RECORDS_PER_CHUNK} records")
    body = bytearray(CHUNK_BYTES)
    for i, r in enumerate(records):
        if len(r.sensors) != SENSOR_COUNT:
            raise LogFormatError(f"a record holds all {SENSOR_COUNT} sensors")
        _RECORD.pack_into(
            body,
            CHUNK_HEADER_BYTES + i * RECORD_BYTES,
            r.tick,
            r.action,
            r.flags,
            r.mu_q15,
            *r.sensors,
        )
    _HEADER.pack_into(body, 0, seq, epoch, RECORD_BYTES, len(records), first_decision, 0)
    used = CHUNK_HEADER_BYTES + len(records) * RECORD_BYTES
    crc = chunk_crc(bytes(body[:used]))
    _HEADER.pack_into(body, 0, seq, epoch, RECORD_BYTES, len(records), first_decision, crc)
    return bytes(body)
