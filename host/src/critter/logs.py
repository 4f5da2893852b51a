"""Pulling the robot's step log (verified, resumable) and the log files: Parquet, CSV or MCAP.

`critter.logs.read(path)` gives the log (any of the three) as a pyarrow Table (`.to_pandas()`
for pandas) with its experiment record; MCAP holds one JSON message per record on
`/critter/step`, stamped with the robot's time, for MCAP tooling (Foxglove and others);
`Records` (critter.steplog) is what replay consumes.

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
from critter.params import int_in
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
FORMATS = ("parquet", "csv", "mcap")
# MCAP: one JSON message per record on this topic, stamped with the robot's time (tick × 10 ms);
# the experiment record is the file's metadata of this name.
MCAP_TOPIC = "/critter/step"
MCAP_METADATA = "critter"
TICK_NS = 10_000_000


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
    """Pull log `log` to `out`; resumes from `out.partial` when one of the same epoch exists
    (`check_replaces` first keeps a file at `out` that is not the same log)."""
    info = _log_info(robot, log)
    experiment = read_experiment(robot)
    data_path, meta_path = _partial_paths(out)
    start = info.start
    data = bytearray()
    if data_path.exists() and meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            if (
                not isinstance(meta, dict)
                or not isinstance(meta.get("start"), int)
                or not {"epoch", "experiment"} <= meta.keys()
            ):
                raise ValueError("not a resume record")
        except (OSError, ValueError, KeyError) as e:
            raise CritterError(
                f"{meta_path} is damaged ({e}): delete it and {data_path} to pull the log anew"
            ) from None
        if meta["epoch"] != info.epoch or meta["experiment"] != experiment.to_json():
            raise CritterError(
                f"{data_path} is of log epoch {meta['epoch']}, the robot's log is now epoch "
                f"{info.epoch} (or its configuration changed): the old log is gone; delete "
                f"{data_path} to pull the new one"
            )
        data = bytearray(data_path.read_bytes())
        start = meta["start"]
        _check_same_log(robot, log, info, start, data, data_path)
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


def _log_info(robot, log: int):
    """The robot's LogInfo of log `log` (epoch, byte range), or a CritterError naming the fix."""
    info = next((i for i in robot.list_logs().logs if i.log == log), None)
    if info is None:
        raise CritterError(f"the robot has no log {log}: `critter logs list` shows its logs")
    return info


def check_replaces(robot, out: Path, log: int = 0, fmt: str = "parquet") -> None:
    """CritterError if a file at `out` is anything but a log in `fmt` of the robot's log `log`
    (its epoch and experiment record) pulled before, which a pull again only extends: another
    experiment's log, or a file of another kind, is kept (`critter logs pull` replaces it with
    `--force`)."""
    if not (out.exists() or out.is_symlink()):
        return
    epoch, experiment = _log_info(robot, log).epoch, read_experiment(robot)
    keep = "give another path, or --force to replace it"
    try:
        meta = _file_record(out, fmt)
        if meta.get("format") != LOG_FILE_FORMAT:
            raise ValueError("not a critter log")
        old = log_epoch(meta)
    except (CritterError, OSError, KeyError, TypeError, ValueError, AttributeError, RuntimeError):
        raise CritterError(f"{out} exists and is not a critter log: {keep}") from None
    if old != epoch or meta.get("experiment") != experiment.to_json():
        raise CritterError(
            f"{out} holds the log of another experiment (epoch {old}); the robot's log is "
            f"epoch {epoch}: {keep}"
        )


def _file_record(path: Path, fmt: str) -> dict:
    """The experiment record of a log file written in `fmt` (whatever its name ends in)."""
    if fmt == "csv":
        return json.loads(path.with_name(path.name + ".json").read_text(encoding="utf-8"))
    if fmt == "mcap":
        return _read_mcap(path)[1]
    import pyarrow.parquet as pq

    return json.loads(pq.read_schema(path).metadata[METADATA_KEY])


def _check_same_log(robot, log: int, info, start: int, data: bytearray, data_path: Path) -> None:
    """CritterError unless the partial pull `data` (from byte `start`) is the beginning of the
    robot's log now: a robot that restarted has a new log of the same epoch number, which must
    not be joined to the old one. A log only grows, so a shorter one is new; a longer one is
    the same if its bytes where the partial ends are the partial's last bytes."""
    end = start + len(data)
    restarted = (
        f"the robot's log is not the one {data_path} began (the robot restarted?): delete "
        f"{data_path} and its .json to pull the robot's new log"
    )
    if info.end < end:
        raise CritterError(restarted)
    if not data or end <= info.start:
        return
    n = min(64, len(data))
    try:
        chunk = robot.read_log(log, end - n, n)
    except CritterError:
        return  # that part is overwritten already; the check below (a gap) names it
    if bytes(chunk.data) != bytes(data[-n:]):
        raise CritterError(restarted)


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
    elif fmt == "mcap":
        _write_mcap(out, table)
    else:
        import pyarrow.csv as pacsv

        pacsv.write_csv(table, out)
        out.with_name(out.name + ".json").write_text(
            table.schema.metadata[METADATA_KEY].decode() + "\n"
        )


def _write_mcap(out: Path, table) -> None:
    """The table as MCAP (foxglove, ros tooling): a JSON message per record, robot-time stamps."""
    from mcap.writer import Writer

    meta = table.schema.metadata[METADATA_KEY].decode()
    properties = {}
    for f in table.schema:
        kind = (
            "boolean"
            if str(f.type) == "bool"
            else "number"
            if "float" in str(f.type)
            else "integer"
        )
        properties[f.name] = {"type": kind}
    schema = {"title": "critter step-log record", "type": "object", "properties": properties}
    rows = table.to_pylist()
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="critter")
        sid = w.register_schema("critter.Step", "jsonschema", json.dumps(schema).encode())
        cid = w.register_channel(MCAP_TOPIC, "json", sid)
        for i, row in enumerate(rows):
            t = int(row["tick"]) * TICK_NS
            w.add_message(
                cid, log_time=t, publish_time=t, data=json.dumps(row).encode(), sequence=i
            )
        w.add_metadata(MCAP_METADATA, {"meta": meta})
        w.finish()


def _read_mcap(path: Path):
    import pyarrow as pa
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            meta = None
            for m in reader.iter_metadata():
                if m.name == MCAP_METADATA:
                    meta = json.loads(m.metadata["meta"])
            if meta is None:
                raise KeyError(f"no {MCAP_METADATA} metadata")
            messages = reader.iter_messages(topics=[MCAP_TOPIC])
            rows = [json.loads(msg.data) for _s, _c, msg in messages]
    except McapError as e:
        raise ValueError(f"MCAP: {e}") from None
    like = to_table(
        Records(
            tick=np.zeros(0, np.uint32), decision=np.zeros(0, np.uint32),
            action=np.zeros(0, np.uint8), flags=np.zeros(0, np.uint8),
            mu_q15=np.zeros(0, np.uint16), sensors=np.zeros((0, len(SENSOR_NAMES)), np.int16),
            logged=[int(s) for s in meta["logged_sensors"]],
        ),
        Experiment.from_json(meta["experiment"]),
        log_epoch(meta),
    ).schema  # fmt: skip
    return pa.Table.from_pylist(rows, schema=like), meta


def read(path: str | Path):
    """A log file (Parquet, MCAP, or CSV with its .json beside) as (pyarrow Table, metadata
    dict)."""
    path = Path(path)
    if path.is_dir():
        raise CritterError(f"{path} is a directory: give a log file (critter logs pull makes one)")
    if path.exists() and not path.is_file():
        raise CritterError(f"{path} is not a regular file: give a log file (critter logs pull "
                           "makes one)")  # fmt: skip
    if not path.is_file():
        raise CritterError(f"log file {path} does not exist: `critter logs pull {path}` makes it")
    try:
        if path.suffix == ".mcap":
            table, meta = _read_mcap(path)
        elif path.suffix == ".csv":
            import pyarrow.csv as pacsv

            meta = json.loads(path.with_name(path.name + ".json").read_text())
            table = pacsv.read_csv(path)
        else:
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            meta = json.loads(table.schema.metadata[METADATA_KEY])
    except (
        OSError,
        KeyError,
        TypeError,
        ValueError,
        OverflowError,
        ImportError,
        RuntimeError,
    ) as e:
        raise CritterError(
            f"{path} is not a critter log ({e}): pull it with `critter logs pull`"
        ) from None
    if not isinstance(meta, dict):
        raise CritterError(f"{path} is not a critter log (its record is not a JSON object)")
    if meta.get("format") != LOG_FILE_FORMAT or meta.get("version") != LOG_FILE_VERSION:
        raise CritterError(f"{path} is not a version-{LOG_FILE_VERSION} critter log")
    return table, meta


def frame(path: str | Path):
    """A log file as a pandas DataFrame, one row per decision (tick, the logged raw sensors by
    name, action, behaviour probability, flags); the log's metadata (epoch, configuration,
    ranges, logged sensors) is in ``DataFrame.attrs``. For notebooks::

        import critter.logs
        df = critter.logs.frame("log.parquet")
        df[df.evaluating].MagX.plot()   # MagX over the evaluation decisions
    """
    table, meta = read(path)
    df = table.to_pandas()
    df.attrs.update(meta)
    return df


def read_records(path: str | Path) -> tuple[Records, Experiment, int]:
    """A log file as Records, its Experiment and its epoch."""
    table, meta = read(path)
    try:
        return _records_of(table, meta)
    except (KeyError, IndexError, TypeError, ValueError, OverflowError) as e:
        raise CritterError(
            f"{path} is a damaged critter log ({e}): pull it again with `critter logs pull`"
        ) from None


def _records_of(table, meta: dict) -> tuple[Records, Experiment, int]:
    logged = [int(s) for s in meta["logged_sensors"]]
    if any(not 0 <= s < len(SENSOR_NAMES) for s in logged) or len(set(logged)) != len(logged):
        raise ValueError(
            f"logged_sensors {logged} are not distinct sensors 0..{len(SENSOR_NAMES) - 1}"
        )
    n = table.num_rows
    sensors = np.zeros((n, len(SENSOR_NAMES)), dtype=np.int16)

    def col(name: str, dtype: str) -> np.ndarray:
        if name not in table.column_names:
            raise ValueError(f"no column {name}")
        raw = table.column(name).to_numpy(zero_copy_only=False)
        info = np.iinfo(dtype)
        if raw.dtype.kind == "f" and not np.all(np.isfinite(raw)):
            raise ValueError(f"column {name} holds a missing or non-finite value")
        if raw.dtype.kind not in "iuf" or (
            raw.size
            and (raw.min() < info.min or raw.max() > info.max or np.any(raw != np.trunc(raw)))
        ):
            raise ValueError(f"column {name} holds values that are not {dtype} integers")
        return raw.astype(dtype)

    for s in logged:
        sensors[:, s] = col(SENSOR_NAMES[s], "int16")
    records = Records(
        tick=col("tick", "uint32"),
        decision=col("decision", "uint32"),
        action=col("action", "uint8"),
        flags=col("flags", "uint8"),
        mu_q15=col("mu_q15", "uint16"),
        sensors=sensors,
        logged=logged,
    )
    return records, Experiment.from_json(meta.get("experiment")), log_epoch(meta)


def log_epoch(meta: dict) -> int:
    """The log's epoch from its record: the robot's u16 epoch number."""
    epoch = meta["epoch"]
    if not int_in(epoch, 0, 0xFFFF):
        raise ValueError(f"epoch {epoch!r} is not a log epoch (an integer 0..65535)")
    return epoch
