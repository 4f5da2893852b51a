"""The robot's step-log format, read on the host: chunks with a sequence number and a CRC-32,
records of one decision each (firmware/app/src/step_log.rs).

This is the host's only reader of the format. The format is moving into critter_protocol (with
records of all 46 sensors); when it lands, this module wraps critter_protocol's reader and
nothing else in the host changes. Records of either width are read: 8 + 2 × the experiment's
logged sensors, or 8 + 2 × all 46 sensors.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from critter.errors import CritterError
from critter_protocol.sensors import SENSOR_COUNT

CHUNK_BYTES = 512
CHUNK_HEADER_BYTES = 16
RECORD_HEADER_BYTES = 8
FLAG_LEARNED = 1 << 0
FLAG_EPISODE_START = 1 << 1
FLAG_EVALUATING = 1 << 2
FLAG_FAULTED = 1 << 3
MU_ONE_Q15 = 1 << 15
_HEADER = struct.Struct("<IHBBII")


@dataclass(frozen=True)
class ChunkHeader:
    seq: int
    epoch: int
    record_len: int
    records: int
    first_decision: int


@dataclass
class Records:
    """A log's records as columns; `sensors` is decisions × 46 (sensors not logged are 0)."""

    tick: np.ndarray
    decision: np.ndarray
    action: np.ndarray
    flags: np.ndarray
    mu_q15: np.ndarray
    sensors: np.ndarray
    logged: list[int]

    def __len__(self) -> int:
        return len(self.tick)

    @property
    def last_action(self) -> np.ndarray:
        return (self.flags >> 4).astype(np.uint8)


def parse_chunks(data: bytes, logged: list[int], epoch: int | None = None) -> Records:
    """Every chunk's CRC, sequence and decision continuity checked; CritterError naming the
    chunk otherwise."""
    if len(data) % CHUNK_BYTES:
        raise CritterError(
            f"the log is {len(data)} bytes, not whole {CHUNK_BYTES}-byte chunks: pull it again"
        )
    cols: dict[str, list] = {k: [] for k in ("tick", "decision", "action", "flags", "mu")}
    rows: list[np.ndarray] = []
    prev: ChunkHeader | None = None
    for i in range(0, len(data), CHUNK_BYTES):
        chunk = data[i : i + CHUNK_BYTES]
        h = ChunkHeader(*_HEADER.unpack_from(chunk)[:5])
        crc = _HEADER.unpack_from(chunk)[5]
        used = CHUNK_HEADER_BYTES + h.records * h.record_len
        if h.record_len < RECORD_HEADER_BYTES or used > CHUNK_BYTES:
            raise CritterError(f"log chunk {h.seq} has an impossible layout: pull it again")
        if zlib.crc32(chunk[:12] + chunk[CHUNK_HEADER_BYTES:used]) & 0xFFFFFFFF != crc:
            raise CritterError(f"log chunk at byte {i} fails its CRC: pull it again")
        if epoch is not None and h.epoch != epoch:
            raise CritterError(f"log chunk {h.seq} is of epoch {h.epoch}, not {epoch}")
        if prev is not None:
            if h.seq != prev.seq + 1:
                raise CritterError(f"log chunk {prev.seq} is followed by {h.seq}: a gap")
            if h.first_decision != prev.first_decision + prev.records:
                raise CritterError(f"log chunk {h.seq} does not continue chunk {prev.seq}")
        prev = h
        n_sensors = (h.record_len - RECORD_HEADER_BYTES) // 2
        if n_sensors == SENSOR_COUNT:
            columns = list(range(SENSOR_COUNT))
        elif n_sensors == len(logged):
            columns = logged
        else:
            raise CritterError(
                f"log records hold {n_sensors} sensors, the experiment logs {len(logged)}: "
                "this log is of another configuration"
            )
        body = np.frombuffer(chunk[CHUNK_HEADER_BYTES:used], dtype=np.uint8).reshape(
            h.records, h.record_len
        )
        head = body[:, :RECORD_HEADER_BYTES].copy()
        cols["tick"].append(head[:, 0:4].copy().view("<u4").ravel())
        cols["action"].append(head[:, 4])
        cols["flags"].append(head[:, 5])
        cols["mu"].append(head[:, 6:8].copy().view("<u2").ravel())
        cols["decision"].append(h.first_decision + np.arange(h.records, dtype=np.uint32))
        sensors = np.zeros((h.records, SENSOR_COUNT), dtype=np.int16)
        sensors[:, columns] = body[:, RECORD_HEADER_BYTES:].copy().view("<i2")
        rows.append(sensors)

    def cat(name: str, dtype: str) -> np.ndarray:
        return np.concatenate(cols[name]).astype(dtype) if cols[name] else np.zeros(0, dtype)

    return Records(
        tick=cat("tick", "uint32"),
        decision=cat("decision", "uint32"),
        action=cat("action", "uint8"),
        flags=cat("flags", "uint8"),
        mu_q15=cat("mu", "uint16"),
        sensors=np.concatenate(rows) if rows else np.zeros((0, SENSOR_COUNT), np.int16),
        logged=list(logged),
    )
