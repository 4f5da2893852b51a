"""Pulling the robot's step log (verified, resumable) and the log files: Parquet or CSV.

`critter.logs.read(path)` gives the log as a pyarrow Table (`.to_pandas()` for pandas) with its
experiment record; `Records` (critter.steplog) is what replay consumes.

A pull goes to `OUT.partial` (the raw chunk bytes, every reply's CRC checked) with
`OUT.partial.json` beside it (log epoch, configuration hash, experiment); pulling again after a
cut continues from the partial file's end, and refuses if the robot's log epoch or configuration
changed in between, since then the bytes would belong to two experiments.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from critter.errors import CritterError
from critter.experiment import Experiment, read_experiment
from critter.steplog import (
    CHUNK_BYTES,
    MU_ONE_Q15,
    Flag,
    Records,
    parse_chunks,
)
from critter_protocol.sensors import SENSOR_NAMES

LOG_FILE_FORMAT = "critter-log"
LOG_FILE_VERSION = 1
METADATA_KEY = b"critter"
FORMATS = ("parquet", "csv")


@dataclass
class PullResult:
    path: Path
    epoch: int
    bytes: int
    resumed_from: int
    records: int
    overwritten_chunks: int


def _partial_paths(out: Path) -> tuple[Path, Path]:
    return out.with_name(out.name + ".partial"), out.with_name(out.name + ".partial.json")


def pull(
    robot,
    out: Path,
    *,
    fmt: str = "parquet",
    log: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> PullResult:
    """Pull log `log` to `out`; resumes from `out.partial` when one of the same epoch exists."""
    logs = robot.list_logs().logs
    info = next((i for i in logs if i.log == log), None)
    if info is None:
        raise CritterError(f"the robot has no log {log}: `critter logs list` shows its logs")
    experiment = read_experiment(robot)
    data_path, meta_path = _partial_paths(out)
    start = info.start
    data = bytearray()
    if data_path.exists() and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta["epoch"] != info.epoch or meta["experiment"] != experiment.to_json():
            raise CritterError(
                f"{data_path} is of log epoch {meta['epoch']}, the robot's log is now epoch "
                f"{info.epoch} (or its configuration changed): the old log is gone; delete "
                f"{data_path} to pull the new one"
            )
        data = bytearray(data_path.read_bytes())
        start = meta["start"]
    resumed_from = len(data)
    if start + len(data) < info.start:
        raise CritterError(
            f"the robot overwrote the log past byte {start + len(data)} since the partial pull: "
            f"delete {data_path} and pull again (pull more often to lose nothing)"
        )
    meta_path.write_text(
        json.dumps({"epoch": info.epoch, "start": start, "experiment": experiment.to_json()})
    )
    with data_path.open("ab") as f:
        offset = start + len(data)
        while offset < info.end:
            chunk = robot.read_log(log, offset, min(128, info.end - offset))
            if chunk.epoch != info.epoch:
                raise CritterError(
                    f"the robot's log changed to epoch {chunk.epoch} during the pull (a new "
                    f"experiment started): what was pulled stays in {data_path}"
                )
            if chunk.offset != offset or not chunk.data:
                raise CritterError(f"log reply for byte {offset} came back for {chunk.offset}")
            piece = bytes(chunk.data)
            if zlib.crc32(piece) & 0xFFFFFFFF != chunk.crc:
                raise CritterError(f"log reply for byte {offset} fails its CRC: pull again")
            f.write(piece)
            f.flush()
            data += piece
            offset += len(piece)
            robot.keepalive()
            if progress is not None:
                progress(offset - info.start, info.end - info.start)
    whole = bytes(data[: len(data) - len(data) % CHUNK_BYTES])
    records = parse_chunks(whole, epoch=info.epoch)
    write(out, records, experiment, epoch=info.epoch, fmt=fmt)
    data_path.unlink()
    meta_path.unlink()
    return PullResult(
        path=out,
        epoch=info.epoch,
        bytes=len(whole),
        resumed_from=resumed_from,
        records=len(records),
        overwritten_chunks=info.overwritten,
    )


def to_table(records: Records, experiment: Experiment, epoch: int):
    import pyarrow as pa

    columns = {
        "decision": pa.array(records.decision, pa.uint32()),
        "tick": pa.array(records.tick, pa.uint32()),
        "action": pa.array(records.action, pa.uint8()),
        "behaviour_prob": pa.array(records.mu_q15 / MU_ONE_Q15, pa.float64()),
        "mu_q15": pa.array(records.mu_q15, pa.uint16()),
        "flags": pa.array(records.flags, pa.uint8()),
        "learned": pa.array((records.flags & Flag.LEARNED) != 0),
        "episode_start": pa.array((records.flags & Flag.EPISODE_START) != 0),
        "evaluating": pa.array((records.flags & Flag.EVALUATING) != 0),
        "faulted": pa.array((records.flags & Flag.FAULTED) != 0),
        "last_action": pa.array(records.last_action, pa.uint8()),
    }
    for s in records.logged:
        columns[SENSOR_NAMES[s]] = pa.array(records.sensors[:, s], pa.int16())
    meta = {
        "format": LOG_FILE_FORMAT,
        "version": LOG_FILE_VERSION,
        "epoch": epoch,
        "logged_sensors": records.logged,
        "experiment": experiment.to_json(),
    }
    return pa.table(columns).replace_schema_metadata({METADATA_KEY: json.dumps(meta)})


def write(out: Path, records: Records, experiment: Experiment, *, epoch: int, fmt: str) -> None:
    if fmt not in FORMATS:
        raise CritterError(f"log format {fmt!r}: use one of {', '.join(FORMATS)}")
    table = to_table(records, experiment, epoch)
    if fmt == "parquet":
        import pyarrow.parquet as pq

        pq.write_table(table, out)
    else:
        import pyarrow.csv as pacsv

        pacsv.write_csv(table, out)
        out.with_name(out.name + ".json").write_text(
            table.schema.metadata[METADATA_KEY].decode() + "\n"
        )


def read(path: str | Path):
    """A log file (Parquet, or CSV with its .json beside) as (pyarrow Table, metadata dict)."""
    path = Path(path)
    if not path.is_file():
        raise CritterError(f"log file {path} does not exist: `critter logs pull {path}` makes it")
    try:
        if path.suffix == ".csv":
            import pyarrow.csv as pacsv

            meta = json.loads(path.with_name(path.name + ".json").read_text())
            table = pacsv.read_csv(path)
        else:
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            meta = json.loads(table.schema.metadata[METADATA_KEY])
    except (OSError, KeyError, TypeError, ValueError) as e:
        raise CritterError(
            f"{path} is not a critter log ({e}): pull it with `critter logs pull`"
        ) from None
    if meta.get("format") != LOG_FILE_FORMAT or meta.get("version") != LOG_FILE_VERSION:
        raise CritterError(f"{path} is not a version-{LOG_FILE_VERSION} critter log")
    return table, meta


def read_records(path: str | Path) -> tuple[Records, Experiment, int]:
    """A log file as Records, its Experiment and its epoch."""
    table, meta = read(path)
    logged = [int(s) for s in meta["logged_sensors"]]
    n = table.num_rows
    sensors = np.zeros((n, len(SENSOR_NAMES)), dtype=np.int16)
    for s in logged:
        sensors[:, s] = table.column(SENSOR_NAMES[s]).to_numpy()

    def col(name: str, dtype: str) -> np.ndarray:
        return table.column(name).to_numpy().astype(dtype)

    records = Records(
        tick=col("tick", "uint32"),
        decision=col("decision", "uint32"),
        action=col("action", "uint8"),
        flags=col("flags", "uint8"),
        mu_q15=col("mu_q15", "uint16"),
        sensors=sensors,
        logged=logged,
    )
    return records, Experiment.from_json(meta["experiment"]), int(meta["epoch"])
