"""The robot's step log as columns: `critter_protocol.step_log` reads the chunks (layout, record
length, CRC); this module checks that the chunks pulled follow one another and lays the records
out as arrays for the log files, replay and trials."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from critter.errors import CritterError
from critter_protocol.sensors import SENSOR_COUNT
from critter_protocol.step_log import (
    CHUNK_BYTES,
    LAST_ACTION_SHIFT,
    ChunkHeader,
    Flag,
    LogFormatError,
    parse_log,
)

__all__ = ["CHUNK_BYTES", "MU_ONE_Q15", "Flag", "Records", "parse_chunks"]

MU_ONE_Q15 = 1 << 15


@dataclass
class Records:
    """A log's records as columns; `sensors` is decisions × 46 (sensors not in `logged` are 0,
    which happens only for files of a log that held fewer sensors)."""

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
        return (self.flags >> LAST_ACTION_SHIFT).astype(np.uint8)


def parse_chunks(data: bytes, epoch: int | None = None) -> Records:
    """Whole chunk slots as ReadLog serves them: every chunk's layout and CRC checked by
    critter_protocol, then sequence, decision continuity and (if given) epoch; CritterError
    naming the chunk and the fix otherwise."""
    try:
        headers, records = parse_log(data)
    except LogFormatError as e:
        raise CritterError(f"the step log does not read: {e}") from None
    _check_sequence(headers, epoch)
    first = [np.arange(h.first_decision, h.first_decision + h.records) for h in headers]
    n = len(records)
    return Records(
        tick=np.fromiter((r.tick for r in records), np.uint32, n),
        decision=(np.concatenate(first) if first else np.zeros(0)).astype(np.uint32),
        action=np.fromiter((r.action for r in records), np.uint8, n),
        flags=np.fromiter((r.flags for r in records), np.uint8, n),
        mu_q15=np.fromiter((r.mu_q15 for r in records), np.uint16, n),
        sensors=np.array([r.sensors for r in records], np.int16).reshape(n, SENSOR_COUNT),
        logged=list(range(SENSOR_COUNT)),
    )


def _check_sequence(headers: list[ChunkHeader], epoch: int | None) -> None:
    prev: ChunkHeader | None = None
    for h in headers:
        if epoch is not None and h.epoch != epoch:
            raise CritterError(
                f"log chunk {h.seq} is of epoch {h.epoch}, not {epoch}: a new experiment "
                "started; pull the log again"
            )
        if prev is not None:
            if h.seq != prev.seq + 1:
                raise CritterError(
                    f"log chunk {prev.seq} is followed by {h.seq}: a gap; pull the log again"
                )
            if h.first_decision != prev.first_decision + prev.records:
                raise CritterError(
                    f"log chunk {h.seq} does not continue chunk {prev.seq}: pull the log again"
                )
        prev = h
