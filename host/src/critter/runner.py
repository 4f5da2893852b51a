"""Run independent tasks on Dask, with every result cached on disk so a study resumes.

One module for every parameter study critter runs (``critter experiment chapter4|chapter6``,
``critter study``): a ``dask.distributed.LocalCluster`` on this machine by default, or any
existing cluster given by its scheduler address (``--scheduler tcp://host:port``; its workers
need critter installed). A task is keyed by (experiment, setting, seed); its result, a dict of
numpy arrays and numbers, is written to ``<cache>/<experiment>/<config>/<setting>/<seed>.npz``
as soon as it arrives (written to a temporary file, then renamed, so an interrupted write
leaves nothing). ``config`` is a digest of everything the results depend on (sizes, the
learner core's version, the task's code version), so a changed study never reuses stale results.
A study run again computes only the tasks that have no file yet.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import zipfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from critter.errors import CritterError

DEFAULT_CACHE = Path(".critter-cache")


class RunnerError(CritterError):
    """A study could not run (bad scheduler address, a task that failed)."""


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(**args)`` returns a dict of arrays and numbers.

    ``fn`` must be a module-level function so that Dask workers can import it.
    """

    experiment: str
    setting: str
    seed: int
    fn: Callable[..., dict]
    args: dict = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.experiment, self.setting, self.seed)


@dataclass
class RunStats:
    """What one `Runner.run` did."""

    total: int = 0
    cached: int = 0
    computed: int = 0
    startup_seconds: float = 0.0
    wall_seconds: float = 0.0
    workers: int = 0
    # Seconds the tasks spent inside fn, summed over tasks (the work without scheduling).
    task_seconds: float = 0.0

    def to_json(self) -> dict:
        return dict(vars(self))


def config_digest(config: dict) -> str:
    """A short stable digest of a JSON-able configuration."""
    text = json.dumps(config, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _timed(fn: Callable[..., dict], args: dict) -> dict:
    """Runs on the worker: the task and the seconds it took."""
    from threadpoolctl import threadpool_limits

    start = time.perf_counter()
    # One BLAS thread per task: the workers already fill the cores.
    with threadpool_limits(1):
        out = fn(**args)
    out["_task_seconds"] = time.perf_counter() - start
    return out


def save_result(path: Path, result: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **{k: np.asarray(v) for k, v in result.items()})
    os.replace(tmp, path)


def load_result(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def load_cached(path: Path) -> dict | None:
    """A cached result, or None where there is none or it is damaged (cut short by a full disk
    or a kill, overwritten, empty): the task is then computed again and the entry rewritten."""
    if not path.exists():
        return None
    try:
        result = load_result(path)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None
    return result or None


# How long connecting to a scheduler, its handshake included, may take.
SCHEDULER_TIMEOUT_S = 20.0


def _check_scheduler_address(address: str) -> None:
    """tcp://HOST:PORT or tls://HOST:PORT, the port in 1..65535; RunnerError otherwise."""
    from urllib.parse import urlsplit

    why = ""
    try:
        parts = urlsplit(address)
        port = parts.port
    except ValueError as e:
        parts, port, why = None, None, f" ({e})"
    if parts is None or parts.scheme not in ("tcp", "tls") or not parts.hostname or not port:
        raise RunnerError(
            f"--scheduler {address!r} is not a Dask scheduler address{why}; give "
            "tcp://host:port (or leave it out for a local cluster)"
        )


def _connect(client_class, address: str, timeout: float):
    """A Client of the scheduler at `address`, within `timeout` seconds: a peer that accepts
    the connection and then says nothing would otherwise keep Dask's handshake waiting."""
    import threading

    box: list = []

    def connect() -> None:
        try:
            box.append(client_class(address, timeout=timeout / 2))
        except BaseException as e:  # handed to the caller
            box.append(e)

    t = threading.Thread(target=connect, daemon=True)
    t.start()
    t.join(timeout)
    if not box:
        raise TimeoutError(f"no scheduler handshake within {timeout:g} s")
    if isinstance(box[0], BaseException):
        raise box[0]
    return box[0]


class Runner:
    """Runs tasks on a Dask cluster, caching each result.

    ``scheduler``: None for a LocalCluster of ``workers`` single-threaded worker processes
    (``processes=False`` for threads in this process: the learners release the GIL), or a
    ``tcp://host:port`` address of an existing scheduler. ``progress(done, total)`` is called
    as tasks finish (cached tasks count as done at the start). Use as a context manager so the
    local cluster stops afterwards; one Runner can run several studies on the same warm cluster.
    """

    def __init__(
        self,
        cache_dir: Path = DEFAULT_CACHE,
        scheduler: str | None = None,
        workers: int | None = None,
        processes: bool = True,
        progress: Callable[[int, int], None] | None = None,
    ) -> None:
        if scheduler is not None:
            _check_scheduler_address(scheduler)
        if workers is not None and workers < 1:
            raise RunnerError(f"--workers {workers} must be at least 1")
        self.cache_dir = Path(cache_dir)
        self.scheduler = scheduler
        self.workers = workers
        self.processes = processes
        self.progress = progress
        self._client = None
        self._cluster = None
        self.startup_seconds = 0.0

    # ------------------------------------------------------------------ cluster
    def client(self):
        if self._client is not None:
            return self._client
        import logging

        from dask.distributed import Client, LocalCluster

        # Dask's own INFO lines would interleave with the progress bar.
        logging.getLogger("distributed").setLevel(logging.ERROR)
        start = time.perf_counter()
        try:
            if self.scheduler is None:
                self._cluster = LocalCluster(
                    n_workers=self.workers or min(2, os.cpu_count() or 1),
                    threads_per_worker=1,
                    processes=self.processes,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
                self._client = Client(self._cluster)
            else:
                self._client = _connect(Client, self.scheduler, SCHEDULER_TIMEOUT_S)
        except Exception as e:  # whatever the peer sent or did not: it is no scheduler we can use
            if self.scheduler is None:
                raise
            raise RunnerError(
                f"cannot reach the Dask scheduler {self.scheduler!r} ({type(e).__name__}: "
                f"{e}); start one with 'dask scheduler' and 'dask worker tcp://host:port', or "
                "leave out --scheduler"
            ) from None
        self.startup_seconds = time.perf_counter() - start
        return self._client

    def n_workers(self) -> int:
        return len(self.client().scheduler_info(n_workers=-1)["workers"])

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ tasks
    def path(self, config: str, task: Task) -> Path:
        return self.cache_dir / task.experiment / config / task.setting / f"{task.seed}.npz"

    def run(self, tasks: Iterable[Task], config: str) -> tuple[dict, RunStats]:
        """Every task's result, by key, computing only those not cached under ``config``."""
        tasks = list(tasks)
        keys = [t.key for t in tasks]
        if len(set(keys)) != len(keys):
            raise RunnerError("two tasks share an (experiment, setting, seed) key")
        stats = RunStats(total=len(tasks))
        start = time.perf_counter()
        results: dict = {}
        missing = []
        for t in tasks:
            cached = load_cached(self.path(config, t))
            if cached is not None:
                results[t.key] = cached
                stats.cached += 1
            else:
                missing.append(t)
        done = stats.cached
        if self.progress:
            self.progress(done, stats.total)
        if missing:
            from dask.distributed import as_completed

            client = self.client()
            stats.startup_seconds = self.startup_seconds
            stats.workers = self.n_workers()
            futures = {}
            for t in missing:
                name = f"{t.experiment}-{t.setting}-{t.seed}-{config}"
                futures[client.submit(_timed, t.fn, t.args, key=name, pure=False)] = t
            failed: list[str] = []
            for fut in as_completed(futures):
                t = futures[fut]
                if fut.status != "finished":
                    failed.append(f"{t.key}: {fut.exception()!r}")
                    continue
                out = fut.result()
                stats.task_seconds += float(out.pop("_task_seconds", 0.0))
                save_result(self.path(config, t), out)
                results[t.key] = out
                stats.computed += 1
                done += 1
                if self.progress:
                    self.progress(done, stats.total)
            if failed:
                raise RunnerError(
                    f"{len(failed)} of {len(missing)} tasks failed (the others are cached; run "
                    f"again to resume): {failed[0]}"
                )
        stats.wall_seconds = time.perf_counter() - start
        return results, stats


class LazyProgress:
    """A rich Progress as a context manager that draws nothing until `start` (at the first
    report of progress), so that an error found before any work prints only itself: a
    Progress started at once leaves an empty line behind on a console that is not a
    terminal."""

    def __init__(self, bar) -> None:
        self.bar = bar
        self.started = False

    def start(self) -> None:
        if not self.started:
            self.started = True
            self.bar.start()

    def __enter__(self) -> LazyProgress:
        return self

    def __exit__(self, *exc) -> None:
        if self.started:
            self.bar.stop()


def rich_progress(description: str):
    """A (progress callback, context manager) pair drawing completed/total on stderr, from the
    first report on (`LazyProgress`)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    task = bar.add_task(description, total=None)
    lazy = LazyProgress(bar)

    def update(done: int, total: int) -> None:
        lazy.start()
        bar.update(task, completed=done, total=total)

    return update, lazy
