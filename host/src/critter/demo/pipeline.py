"""The demo's phases, in order: start, calibrate, learn, pull, replay, trials (with the
yardsticks), report. Each phase is timed; a failure names its phase and reason; Ctrl-C stops
every robot (Idle, wheels stopped) and process and keeps what was measured, marked partial."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import hashlib
import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from critter import logs as logfiles
from critter import params
from critter.cli_common import path_error
from critter.commands import (
    CALIBRATION_TICKS,
    pull_weights,
    run_calibration,
    run_learning,
    status_record,
    write_ranges,
)
from critter.demo import yardsticks
from critter.demo.procs import ROOT, Pair
from critter.demo.report import SCENARIO_FILE
from critter.errors import CritterError
from critter.experiment import read_experiment
from critter.steplog import Flag
from critter.trial import CI_METHOD, summary
from critter.weights import Weights
from critter_protocol.messages import Fault, Mode, ModeKind
from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES

console = Console(stderr=True)
RESULTS_FORMAT = "critter-demo-results"
RESULTS_VERSION = 1
# The learning pair's world parks at HOLD_TICK until the calibration starts, and again
# CALIBRATION_SLACK ticks after the calibration's 1,500, until the learning starts: both start
# on ticks the seed alone fixes, so a seed's ranges, weights and log repeat bit for bit.
HOLD_TICK = 100
CALIBRATION_SLACK = 200


class DemoError(CritterError):
    """A phase failed; the message names it and why."""

    def __init__(self, phase: str, reason: str) -> None:
        self.phase = phase
        self.reason = reason
        super().__init__(f"the demo failed in phase {phase}: {reason}")


@dataclass
class Config:
    seed: int = 1
    scenario: str = "lab"
    board: str = "native"
    decisions: int = 100_000
    checkpoints: list[int] = field(default_factory=lambda: [0, 10_000, 50_000, 100_000])
    steps: int = 250
    orientations: int = 3
    trials: int = 10
    pairs: int = 2
    out: Path = Path("demo-out")
    quick: bool = False
    # A previous run's directory whose learning (ranges, robot.npz, log.parquet) to evaluate
    # again: the replay and the trials run anew, calibration and learning do not.
    resume: Path | None = None
    # The SHA-256 of the scenario's TOML text (`check` sets it): results.json keeps it, and a
    # resume compares it.
    scenario_sha256: str = ""

    @classmethod
    def quick_config(cls, **kw) -> Config:
        """The CI size: 2,000 decisions, one checkpoint, one orientation, one trial, 50
        decisions per evaluation, one pair."""
        base = dict(decisions=2_000, checkpoints=[2_000], steps=50, orientations=1, trials=1,
                    pairs=1, quick=True)  # fmt: skip
        base.update(kw)
        return cls(**base)

    def check(self) -> None:
        if self.board not in ("native", "qemu"):
            raise CritterError(f"board {self.board!r}: use native or qemu")
        if any(c < 0 or c > self.decisions for c in self.checkpoints) or not self.checkpoints:
            raise CritterError(
                f"checkpoints {self.checkpoints}: give decision counts from 0 to --decisions "
                f"({self.decisions})"
            )
        if self.decisions not in self.checkpoints:
            raise CritterError(
                f"checkpoints {self.checkpoints} must include the last, --decisions "
                f"({self.decisions}): that one is checked against the robot's weights"
            )
        for name in ("steps", "orientations", "trials", "pairs", "decisions"):
            if getattr(self, name) < 1:
                raise CritterError(f"--{name} must be at least 1")
        from critter_sim.scenario import (
            ScenarioError,
            builtin_names,
            parse_scenario,
            scenario_text,
        )

        try:
            text = scenario_text(self.scenario)
            parse_scenario(text, self.scenario)
        except ScenarioError as e:
            builtins = ", ".join(builtin_names())
            hint = "" if builtins in str(e) else f" (built-in scenarios: {builtins})"
            raise CritterError(f"{e}{hint}") from None
        self.scenario_sha256 = hashlib.sha256(text.encode()).hexdigest()
        # The text itself, for the run to save: a file given from OUT (a run's own
        # scenario.toml) is among what a new run there removes first.
        self._scenario_text = text
        if self.resume is not None:
            self.resumed()

    def resumed(self) -> dict:
        """The results.json of `resume`, checked before anything starts: a demo's OUT with a
        finished, bit-exact learning run of this seed, scenario, board and size, and its
        ranges, robot weights and log."""
        src = Path(self.resume)
        if not src.is_dir():
            raise CritterError(f"--resume {src} is not a directory: give a `make demo` OUT")
        try:
            prev = json.loads((src / "results.json").read_text())
        except (OSError, ValueError) as e:
            raise CritterError(
                f"{src}/results.json does not read ({e}): resume a demo's OUT"
            ) from None
        if not isinstance(prev, dict) or not isinstance(prev.get("config"), dict):
            raise CritterError(f"{src}/results.json is not a demo's results: resume a demo's OUT")
        facts = prev.get("facts") if isinstance(prev.get("facts"), dict) else {}
        if (
            not isinstance(prev.get("learning"), dict)
            or not isinstance(prev.get("ranges"), dict | list)
            or (facts.get("bit_exact") or {}).get("identical") is not True
        ):
            raise CritterError(f"{src} holds no finished, bit-exact learning run to resume")
        c = prev["config"]
        # The world is compared by its text where the run recorded it (a file edited since,
        # or the same file by another path, is told apart), else by the name given.
        recorded = c.get("scenario_sha256")
        if recorded and self.scenario_sha256 and recorded != self.scenario_sha256:
            raise CritterError(
                f"--scenario {self.scenario} is not the world the resumed run learned in (its "
                f"text differs from the one saved in {src / SCENARIO_FILE}): give --scenario "
                f"{src / SCENARIO_FILE}"
            )
        keys = ("seed", "board", "decisions") if recorded else ("seed", "scenario", "board",
                                                                "decisions")  # fmt: skip
        for key in keys:
            if c.get(key) != getattr(self, key):
                raise CritterError(
                    f"--{key} {getattr(self, key)} differs from the resumed run's {c.get(key)}: "
                    f"give --{key} {c.get(key)}"
                )
        missing = [
            n for n in ("robot.npz", "log.parquet", "ranges.toml") if not (src / n).is_file()
        ]
        if missing:
            raise CritterError(f"{src} lacks {', '.join(missing)}: resume a whole demo OUT")
        return prev

    def to_json(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        d["resume"] = None if self.resume is None else str(self.resume)
        if not d["scenario_sha256"]:
            del d["scenario_sha256"]  # not checked yet (`check` sets it)
        return d


# What a run writes into OUT (and so what a new run there replaces).
EARLIER_RUN_FILES = (
    "results.json", "report.md", "report.html", "fig53.png", "fig54.png", "aliasing.png",
    "reference.png", "robot.npz", "log.parquet", "ranges.toml", "replay*.npz", "logs", "runs",
    SCENARIO_FILE,
)  # fmt: skip


def _oracle_worker_init() -> None:
    """The oracle's worker process leaves Ctrl-C to the demo, which cancels what it has not
    started: with the demo's own handlers (inherited by fork) a Ctrl-C at the terminal raised
    KeyboardInterrupt inside the pool and printed its traceback. A hangup is the demo's too;
    SIGTERM ends it quietly."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def critter_exe() -> str:
    return shutil.which("critter") or str(Path(sys.executable).parent / "critter")


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return (
            out.stdout.strip() + ("-dirty" if dirty else "") if out.returncode == 0 else "unknown"
        )
    except OSError:
        return "unknown"


def start_headings(seed: int, orientations: int) -> list[float]:
    """Start headings 360/orientations degrees apart from an offset drawn from `seed`."""
    offset = float(np.random.default_rng(seed).uniform(0.0, 360.0))
    return [round((offset + 360.0 * i / orientations) % 360.0, 3) for i in range(orientations)]


class Demo:
    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.out = cfg.out
        self.logs = cfg.out / "logs"
        self.pairs: list[Pair] = []
        self.children: set[subprocess.Popen] = set()
        self.lock = threading.Lock()
        self.stopping = threading.Event()
        self.t0 = time.monotonic()
        self.results: dict = {
            "format": RESULTS_FORMAT,
            "version": RESULTS_VERSION,
            "partial": True,
            "failed": None,
            "config": cfg.to_json(),
            "facts": {
                "seed": cfg.seed,
                "scenario": cfg.scenario,
                "board": cfg.board,
                "commit": git_commit(),
                "phases": {},
                "ticks_per_second": {},
                "ci_method": CI_METHOD,
                "bit_exact": None,
                "pairs": {},
            },
            "headings_deg": start_headings(cfg.seed, cfg.orientations),
            "ranges": None,
            "learning": None,
            "learners": [],
            "random_runs": [],
        }

    # ------------------------------------------------------------------ phases
    def phase(self, name: str, fn, *args):
        console.rule(f"[bold]{name}")
        t = time.monotonic()
        ticks0 = self._ticks()
        try:
            value = fn(*args)
        except (KeyboardInterrupt, DemoError):
            raise
        except typer.Exit as e:
            if e.exit_code == 130:
                raise KeyboardInterrupt from None
            raise DemoError(name, f"exit code {e.exit_code}") from None
        except CritterError as e:
            raise DemoError(name, str(e)) from None
        except OSError as e:
            if e.filename is not None:
                raise DemoError(name, path_error(e)) from None
            # a socket to a firmware or a simulator that ended (its log in logs/ says why)
            raise DemoError(
                name, f"{e.strerror or e}: did a firmware or simulator end? see {self.logs}"
            ) from None
        finally:
            seconds = time.monotonic() - t
            self.results["facts"]["phases"][name] = round(seconds, 3)
            ticks1 = self._ticks()
            if ticks0 is not None and ticks1 is not None and seconds > 0:
                self.results["facts"]["ticks_per_second"][name] = {
                    "ticks": ticks1 - ticks0,
                    "per_second": round((ticks1 - ticks0) / seconds, 1),
                }
        return value

    def _ticks(self) -> int | None:
        ticks = [p.sim_tick() for p in self.pairs if p.alive()]
        if not ticks or any(t is None for t in ticks):
            return None
        return sum(ticks)

    def run(self) -> int:
        self.out.mkdir(parents=True, exist_ok=True)
        self._clear_earlier_run()
        self.logs.mkdir(parents=True, exist_ok=True)
        self._save_scenario()
        try:
            if self.cfg.resume is not None:
                self.phase("resume", self.resume_learning)
            else:
                self.phase("start", self.start_pair, 0)
                self.phase("calibrate", self.calibrate)
                self.phase("learn", self.learn)
                self.phase("pull", self.pull)
            self.phase("replay", self.replay)
            self.phase("trials", self.trials)
            self.results["partial"] = False
        except KeyboardInterrupt:
            console.print("[bold red]interrupted[/]: stopping every robot and process")
            self.results["failed"] = {"phase": self._current_phase(), "reason": "interrupted"}
            self.shutdown()
            self._collect_partial()
            self.finish()
            console.print(f"partial results kept in {self.out} (named partial)")
            return 130
        except DemoError as e:
            self.results["failed"] = {"phase": e.phase, "reason": e.reason}
            console.print(f"[bold red]error[/]: {e}")
            self.shutdown()
            self._collect_partial()
            self.finish()
            return 1
        except Exception as e:
            # Unforeseen: every robot and process stopped and what was measured kept all the
            # same, then the error goes on to be reported as one.
            self.results["failed"] = {
                "phase": self._current_phase(),
                "reason": f"unexpected {type(e).__name__}: {e}",
            }
            self.shutdown()
            with contextlib.suppress(Exception):
                self._collect_partial()
            with contextlib.suppress(Exception):
                self.finish()
            raise
        self.shutdown()
        self.finish()
        return 0

    def _clear_earlier_run(self) -> None:
        """An OUT that holds an earlier run gets this one's files only: the earlier run's own
        files go first (its results.json would otherwise outlive a failed run, and its
        checkpoints, reference and run directories stay beside the new ones). Not when this
        run resumes from OUT itself."""
        if not (self.out / "results.json").is_file():
            return
        if self.cfg.resume is not None and Path(self.cfg.resume).resolve() == self.out.resolve():
            return
        console.print(f"{self.out} holds an earlier run: its files are replaced")
        for name in EARLIER_RUN_FILES:
            for path in self.out.glob(name):
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path)
                else:
                    path.unlink()

    @property
    def scenario(self) -> str:
        """The world every process of the run reads: the scenario saved in OUT (saved here
        if the run has not saved it yet)."""
        path = self.out / SCENARIO_FILE
        if not path.is_file():
            self.out.mkdir(parents=True, exist_ok=True)
            self._save_scenario()
        return str(path.resolve())

    def _save_scenario(self) -> None:
        from critter_sim.scenario import scenario_text

        path = self.out / SCENARIO_FILE
        text = getattr(self.cfg, "_scenario_text", None)
        if text is None:  # a Config not checked (tests that drive phases themselves)
            text = scenario_text(self.cfg.scenario)
        if path.is_file() and path.read_text(encoding="utf-8") == text:
            return
        path.write_text(text, encoding="utf-8")

    def _collect_partial(self) -> None:
        if hasattr(self, "trial_results") and not self.results["learners"]:
            self._collect()

    def _current_phase(self) -> str:
        phases = list(self.results["facts"]["phases"])
        return phases[-1] if phases else "start"

    # ------------------------------------------------------------------ start
    def start_pair(self, index: int) -> Pair:
        seed = self.cfg.seed if index == 0 else self.cfg.seed * 1000 + 100 + index
        # The learning pair's world waits at HOLD_TICK for the calibration (Pair.hold).
        park = HOLD_TICK if index == 0 and self.cfg.resume is None else None
        pair = Pair(index, self.cfg.board, self.scenario, seed, self.logs, park_at=park)
        with self.lock:
            self.pairs.append(pair)
        pair.start()
        console.print(
            f"{pair.name}: {self.cfg.board} firmware (host {pair.link}) + simulator "
            f"({self.cfg.scenario}, seed {seed}, lockstep)"
        )
        return pair

    # ------------------------------------------------------------------ calibrate, learn
    def calibrate(self) -> None:
        """§5.2.8 from the world's tick HOLD_TICK, which then parks CALIBRATION_SLACK ticks
        after the calibration ends (later if it ends later: a fault pauses it), with the
        wheels at rest: the learning starts there."""
        pair = self.pairs[0]
        with pair.connect() as robot:
            tick = pair.hold(robot)
            # Stopped at boot until a host speaks (the link-silence stop): Idle clears it.
            robot.set_mode(Mode.Idle())
            robot.wait_for(lambda s: s.mode == ModeKind.Idle, 10.0, "Idle")
            end = [tick + CALIBRATION_TICKS + CALIBRATION_SLACK]

            def longer(s) -> None:
                if s.mode == ModeKind.Calibrating and pair.parked()[1]:
                    end[0] += CALIBRATION_SLACK
                    pair.run_to(end[0])

            # 1,500 ticks: seconds on the native build, minutes in QEMU (20-50 ticks/s).
            run_calibration(
                robot,
                timeout=120.0 if self.cfg.board == "native" else 900.0,
                quiet=False,
                started=lambda: pair.run_to(end[0]),
                on_status=longer,
            )
            pair.settle(
                robot, lambda s: not s.faults & Fault.MOTOR, "rest of the wheels after calibrating"
            )
            ranges = robot.ranges(range(SENSOR_COUNT))
        write_ranges(self.out / "ranges.toml", ranges)
        self.results["ranges"] = [list(ranges[s]) for s in range(SENSOR_COUNT)]
        console.print(f"calibrated: ranges in {self.out / 'ranges.toml'}")

    def learn(self) -> None:
        pair = self.pairs[0]
        with pair.connect() as robot:
            # On the tick the calibration left the world parked at (Demo.calibrate).
            pair.hold(robot)
            rec = run_learning(
                robot, self.cfg.decisions, timeout=None, quiet=False, started=pair.resume
            )
        self.results["learning"] = rec
        console.print(
            f"learned {rec['decisions']} decisions in {rec['seconds']:.1f} s "
            f"({rec['decisions_per_second']:.1f}/s)"
        )

    def pull(self) -> None:
        with self.pairs[0].connect() as robot:
            weights, crcs = pull_weights(robot)
            weights.save(self.out / "robot.npz")
            with _bar() as bar:
                task = bar.add_task("step log (bytes)", total=None)
                result = logfiles.pull(
                    robot,
                    self.out / "log.parquet",
                    progress=lambda done, total: bar.update(task, completed=done, total=total),
                )
        self.results["learning"]["log"] = {
            "records": result.records,
            "bytes": result.bytes,
            "epoch": result.epoch,
            "overwritten_chunks": result.overwritten_chunks,
        }
        self.results["learning"]["weights_crc"] = crcs
        console.print(f"pulled robot.npz and log.parquet ({result.records} records)")

    def resume_learning(self) -> None:
        """The learning run of `cfg.resume`: its ranges, pulled weights and log, and its facts
        (kept under facts.resumed_from); the replay then checks them again."""
        src = Path(self.cfg.resume)
        prev = self.cfg.resumed()
        if self.out.resolve() != src.resolve():
            for name in ("robot.npz", "log.parquet", "ranges.toml"):
                shutil.copyfile(src / name, self.out / name)
        self.results["learning"] = prev["learning"]
        self.results["ranges"] = prev["ranges"]
        self.results["facts"]["resumed_from"] = {
            "dir": str(src),
            "commit": prev["facts"].get("commit"),
            "phases": prev["facts"].get("phases"),
            "ticks_per_second": prev["facts"].get("ticks_per_second"),
            "pairs": prev["facts"].get("pairs"),
        }
        console.print(
            f"resuming the learning run of {src}: {prev['learning']['decisions']} decisions"
        )

    # ------------------------------------------------------------------ replay
    def replay(self) -> None:
        """`critter replay` in a process of its own, from the pulled log and its recorded
        experiment only (no link), compared bit for bit with `weights pull`."""
        final = self.cfg.decisions
        marks = sorted(c for c in self.cfg.checkpoints if 0 < c < final)
        cmd = [critter_exe(), "replay", "log.parquet", "--compare", "robot.npz", "--out",
               "replay.npz", "--json"]  # fmt: skip
        if marks:
            cmd += ["--checkpoints", ",".join(map(str, marks))]
        proc = self._child(cmd, cwd=self.out)
        out, err = proc.communicate()
        self._done(proc)
        try:
            rec = json.loads(out)
        except ValueError:
            raise DemoError(
                "replay", f"critter replay exited {proc.returncode}: {err.strip()}"
            ) from None
        cmp = rec["compare"]
        self.results["facts"]["bit_exact"] = {
            "identical": bool(cmp["identical"]),
            "decisions": rec["decisions"],
            "robot_decisions": self.results["learning"]["learners"][0]["steps"],
            "learners": cmp["learners"],
            "how": "critter replay (separate process, from log.parquet and its experiment "
            "record only) --compare robot.npz (critter weights pull)",
        }
        if proc.returncode != 0 or not cmp["identical"]:
            raise DemoError(
                "replay",
                f"the replayed weights DIFFER from the robot's ({cmp['why']}): {cmp['learners']}",
            )
        console.print(
            f"replay of {rec['decisions']} decisions: identical to the robot, bit for bit"
        )
        robot_w = Weights.load(self.out / "robot.npz")
        zero = Weights(
            robot_w.experiment,
            np.zeros_like(robot_w.theta),
            np.zeros_like(robot_w.w),
            source={"kind": "initial", "decisions": 0},
        )
        self.checkpoints: dict[int, Path] = {}
        for c in self.cfg.checkpoints:
            if c == 0:
                zero.save(self.out / "replay-0.npz")
                self.checkpoints[0] = self.out / "replay-0.npz"
            elif c == final:
                self.checkpoints[c] = self.out / "replay.npz"
            else:
                self.checkpoints[c] = self.out / f"replay-{c}.npz"
        self.experiment = robot_w.experiment

    # ------------------------------------------------------------------ trials
    def trials(self) -> None:
        cfg = self.cfg
        for p in range(len(self.pairs), cfg.pairs):
            self.start_pair(p)
        for pair in self.pairs:
            self._prepare_pair(pair)
        n = len(self.experiment.learners)
        assignment = {
            p.index: [k for k in range(n) if k % cfg.pairs == p.index] for p in self.pairs
        }
        random_pair = self.pairs[-1]
        jobs = {p.index: [] for p in self.pairs}
        for c in sorted(self.checkpoints):
            for p in self.pairs:
                if assignment[p.index]:
                    jobs[p.index].append(("trial", c, assignment[p.index]))
        jobs[random_pair.index].append(("random", None, None))
        evaluations = cfg.trials * cfg.orientations
        # Counted in evaluations done, as each set of trials ends (its ticks would count the
        # world's time between evaluations too).
        expected = {
            i: sum(len(j[2]) * evaluations if j[0] == "trial" else evaluations for j in js)
            for i, js in jobs.items()
        }
        self.evaluations_done = dict.fromkeys(expected, 0)
        self.trial_results: dict[tuple[int, int], dict] = {}
        oracle_pool = cf.ProcessPoolExecutor(max_workers=1, initializer=_oracle_worker_init)
        oracle_futures = self.oracle_futures = self._submit_oracle(oracle_pool)
        pool = cf.ThreadPoolExecutor(len(self.pairs))
        try:
            with _bar() as bar:
                tasks = {
                    p.index: bar.add_task(f"{p.name} trials (evaluations)", total=expected[p.index])
                    for p in self.pairs
                }
                oracle_task = bar.add_task("oracle (evaluations)", total=len(oracle_futures))
                futures = [pool.submit(self._run_jobs, p, jobs[p.index]) for p in self.pairs]
                while not all(f.done() for f in futures):
                    if any(f.done() and f.exception() is not None for f in futures):
                        break  # one pair failed: the others stop too (finally, below)
                    for p in self.pairs:
                        bar.update(tasks[p.index], completed=self.evaluations_done[p.index])
                    bar.update(oracle_task, completed=sum(f.done() for f in oracle_futures))
                    time.sleep(0.5)
                for f in futures:
                    f.result()
                for p in self.pairs:
                    bar.update(tasks[p.index], completed=expected[p.index])
                for i, f in enumerate(oracle_futures):
                    f.result()
                    bar.update(oracle_task, completed=i + 1)
        finally:
            # On a failure or Ctrl-C: no new job starts, running trials are interrupted (they
            # leave their robots Idle), then the pairs' threads end.
            self.stopping.set()
            self._interrupt_children()
            pool.shutdown(wait=True, cancel_futures=True)
            oracle_pool.shutdown(wait=False, cancel_futures=True)
        self._collect()

    def _prepare_pair(self, pair: Pair) -> None:
        """The learning run's ranges on the pair (a new calibration would be a new experiment),
        and the same experiment as the checkpoints, checked."""
        with pair.connect() as robot:
            robot.stop_to_idle()
            if read_experiment(robot).to_json() != self.experiment.to_json():
                for s, (lo, hi) in enumerate(self.experiment.ranges):
                    robot.set_parameter(
                        params.new_parameter(params.Name("range", sensor=s), f"{lo},{hi}", None)
                    )
                    robot.keepalive()
            got = read_experiment(robot)
        if got.to_json() != self.experiment.to_json():
            raise DemoError(
                "trials", f"{pair.name} holds another experiment than the learning run's"
            )

    def _submit_oracle(self, pool) -> list:
        cfg = self.cfg
        futures = []
        for k, spec in enumerate(self.experiment.learners):
            for t in range(cfg.trials):
                f = pool.submit(
                    yardsticks.oracle_run,
                    self.scenario,
                    spec.reward_sensor,
                    cfg.seed * 1000 + t,
                    cfg.steps,
                    [list(r) for r in self.experiment.ranges],
                    self.results["headings_deg"],
                )
                f.meta = (k, t)
                futures.append(f)
        return futures

    def _child(self, cmd: list[str], **kw) -> subprocess.Popen:
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw
        )
        with self.lock:
            self.children.add(proc)
        return proc

    def _done(self, proc: subprocess.Popen) -> None:
        with self.lock:
            self.children.discard(proc)

    def _run_jobs(self, pair: Pair, jobs: list) -> None:
        for kind, c, learners in jobs:
            if self.stopping.is_set():
                return
            if kind == "trial":
                self._trial_job(pair, c, learners)
            else:
                self._random_job(pair)

    def _trial_job(self, pair: Pair, c: int, learners: list[int]) -> None:
        # One set of trials per learner: each starts where the thesis placed the robot, so a
        # learner that spins or oscillates (and moves the robot) does not move the next one's
        # start away from the oracle's and the random behaviour's.
        for k in learners:
            if self.stopping.is_set():
                return
            self._trial_set(pair, c, k)

    def _trial_set(self, pair: Pair, c: int, k: int) -> None:
        cfg = self.cfg
        start = _scenario_start(self.scenario)
        with pair.connect() as robot:
            robot.stop_to_idle()
            offset = robot.list_logs().logs[0].end
        # The position once per set of trials, as the thesis placed the robot once near the
        # wall; the heading before each evaluation (critter trial --orient sim).
        pair.control(op="set_pose", x=start.x, y=start.y)
        cmd = [critter_exe(), "trial", "--steps", str(cfg.steps), "--orientations",
               str(cfg.orientations), "--trials", str(cfg.trials), "--orient", "sim",
               "--sim-control", pair.sim_control, "--headings",
               ",".join(f"{h:g}" for h in self.results["headings_deg"]), "--weights",
               str(self.checkpoints[c]), "--no-restore", "--json"]  # fmt: skip
        cmd += ["--learner", str(k)]
        # its run directory beside the demo's others in OUT, not in the working directory
        runs = str((self.out / "runs").resolve())
        proc = self._child(cmd, env={**pair.env(), "CRITTER_RUNS": runs})
        out, err = proc.communicate()
        self._done(proc)
        if proc.returncode != 0:
            raise DemoError(
                "trials",
                f"critter trial on {pair.name} (checkpoint {c}) exited {proc.returncode}: "
                f"{err.strip().splitlines()[-1] if err.strip() else 'no message'}",
            )
        rec = json.loads(out)
        with pair.connect() as robot:
            records, _end = yardsticks.read_log_since(robot, offset)
        rows = np.flatnonzero(records.flags & Flag.EVALUATING)
        at = 0
        for r in rec["results"]:
            if r["learner"] != k:
                raise DemoError("trials", f"{pair.name}: critter trial answered for learner "
                                f"{r['learner']}, asked for {k}")  # fmt: skip
            sensor = self.experiment.learners[k].reward_sensor
            for e in r["evaluations"]:
                ev_rows = rows[at : at + e["steps"]]
                at += e["steps"]
                # A fault during an evaluation (a safety stop of any kind) is a
                # faulted decision between two evaluating ones: no step, no reward; the
                # decisions themselves stay 10 ticks apart.
                span = np.arange(ev_rows[0], ev_rows[-1] + 1) if len(ev_rows) else ev_rows
                between = np.setdiff1d(span, ev_rows)
                if (
                    len(ev_rows) != e["steps"]
                    or np.any(records.flags[between] & Flag.FAULTED == 0)
                    or np.any(np.diff(records.tick[span].astype(np.int64)) != 10)
                ):
                    raise DemoError(
                        "trials",
                        f"{pair.name}: the step log's evaluating records do not match "
                        f"evaluation {e} of learner {k}",
                    )
                e["faulted_decisions"] = len(between)
                logged = yardsticks.normalized_rewards(
                    records, ev_rows[1:], self.experiment, sensor
                )
                reward_sum = e["avg_reward"] * e["steps"]
                e["pair"] = pair.index
                e["reward_sum_robot"] = reward_sum
                e["reward_logged_sum"] = float(logged.sum())
                e["final_reward"] = reward_sum - float(logged.sum())
                e["records"] = {
                    "tick": records.tick[ev_rows].astype(int).tolist(),
                    "action": records.action[ev_rows].astype(int).tolist(),
                    "flags": records.flags[ev_rows].astype(int).tolist(),
                    "reward_raw": records.sensors[ev_rows, sensor].astype(int).tolist(),
                }
                if not -1e-9 <= e["final_reward"] <= 1 + 1e-9:  # Q16 sums: exact
                    raise DemoError(
                        "trials",
                        f"learner {k}: the robot's reward sum {reward_sum:.4f} and the step "
                        f"log's {logged.sum():.4f} disagree by more than one step's reward",
                    )
            self.trial_results[(k, c)] = r
            with self.lock:
                self.evaluations_done[pair.index] += len(r["evaluations"])
        if at != len(rows):
            raise DemoError(
                "trials", f"{pair.name}: {len(rows) - at} evaluating records belong to no trial"
            )

    def _random_job(self, pair: Pair) -> None:
        cfg = self.cfg
        start = _scenario_start(self.scenario)
        pair.control(op="set_pose", x=start.x, y=start.y)
        with pair.connect() as robot:
            robot.stop_to_idle()
            for t in range(cfg.trials):
                for h in self.results["headings_deg"]:
                    if self.stopping.is_set():
                        return
                    run = yardsticks.random_run(
                        robot, pair.control, self.experiment, h, cfg.steps,
                        timeout=cfg.steps * (2.0 if cfg.board == "native" else 60.0) + 60.0,
                    )  # fmt: skip
                    run["trial"] = t
                    run["pair"] = pair.index
                    self.results["random_runs"].append(run)
                    with self.lock:
                        self.evaluations_done[pair.index] += 1

    # ------------------------------------------------------------------ collect
    def _collect(self) -> None:
        """Per learner: its checkpoints' trials, the oracle's and the random behaviour's
        evaluations; after an interruption, whatever of them finished."""
        oracle = [
            f.result()
            for f in getattr(self, "oracle_futures", [])
            if f.done() and not f.cancelled() and f.exception() is None
        ]
        learners = []
        for k, spec in enumerate(self.experiment.learners):
            s = spec.reward_sensor
            mine = [o for o in oracle if o["sensor"] == s]
            oracle_evals = [v for o in mine for v in o["per_start"]]
            random_evals = [r["avg_reward"][str(s)] for r in self.results["random_runs"]]
            checkpoints = []
            for c in sorted(self.checkpoints):
                r = self.trial_results.get((k, c))
                if r is None:
                    continue
                checkpoints.append(
                    {
                        "decisions": int(r["decisions"]),
                        "checkpoint": c,
                        "evaluations": r["evaluations"],
                        "avg_reward": r["avg_reward"],
                        "avg_return": r["avg_return"],
                    }
                )
            learners.append(
                {
                    "learner": k,
                    "sensor": s,
                    "reward_sensor": SENSOR_NAMES[s],
                    "checkpoints": checkpoints,
                    "oracle": {
                        "mode": mine[0]["mode"] if mine else None,
                        "target_heading_deg": mine[0]["target_heading_deg"] if mine else None,
                        # per start heading (the run's headings_deg, in order)
                        "target_headings_deg": (
                            mine[0].get("target_headings_deg") if mine else None
                        ),
                        "evaluations": oracle_evals,
                        "avg_reward": summary(oracle_evals),
                    },
                    "random": {"evaluations": random_evals, "avg_reward": summary(random_evals)},
                }
            )
        self.results["learners"] = learners

    # ------------------------------------------------------------------ end
    def shutdown(self) -> None:
        """Every child command ended, every robot Idle with its wheels stopped, every process
        ended; each pair's counters kept."""
        self.stopping.set()
        self._interrupt_children()
        for pair in self.pairs:
            facts: dict = {
                "seed": pair.seed,
                "host_port": pair.host_port,
                "bus_port": pair.bus_port,
                "control_port": pair.control_port,
            }
            if pair.alive():
                try:
                    # A world held between phases ticks again, so telemetry can show Idle.
                    with contextlib.suppress(OSError):
                        pair.resume()
                    with pair.connect() as robot:
                        robot.stop_to_idle()
                        facts["status"] = status_record(robot)
                        facts["idle"] = True
                except CritterError as e:
                    facts["idle"] = False
                    facts["stop_error"] = str(e)
                    console.print(f"[red]{pair.name}: could not confirm Idle: {e}")
            pair.stop()
            facts["exit_codes"] = {
                "firmware": None if pair.firmware is None else pair.firmware.poll(),
                "simulator": None if pair.sim is None else pair.sim.poll(),
            }
            try:
                facts["simulator"] = json.loads(
                    (self.logs / f"{pair.name}-sim.json").read_text().strip().splitlines()[-1]
                )
            except (OSError, ValueError, IndexError):
                facts["simulator"] = None
            self.results["facts"]["pairs"][pair.name] = facts

    def _interrupt_children(self) -> None:
        with self.lock:
            children = list(self.children)
        for proc in children:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)  # `critter trial` then leaves its robot Idle
        for proc in children:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def finish(self) -> None:
        from critter.demo import report

        self.results["facts"]["wall_s"] = round(time.monotonic() - self.t0, 3)
        try:
            report.attach_paths(self.results, self.logs)
        except (OSError, ValueError) as e:
            console.print(f"[yellow]paths not attached: {e}")
        self._feature_ceilings()
        report.analyse(self.results)
        (self.out / "results.json").write_text(json.dumps(self.results, indent=1) + "\n")
        paths = report.write(self.results, self.out)
        console.print(
            f"report: {paths['md']} and {paths['html']}; data: {self.out / 'results.json'}"
        )

    def _feature_ceilings(self) -> None:
        """Per learner, what the thesis features let a policy reach at the learning spot with
        the run's ranges (critter.demo.aliasing)."""
        from critter.demo.aliasing import feature_ceiling

        learners = self.results["learners"]
        if not learners or self.results["ranges"] is None:
            return
        start = _scenario_start(self.scenario)
        ranges = [tuple(r) for r in self.results["ranges"]]
        try:
            ceilings = feature_ceiling(
                self.scenario, self.cfg.seed, ranges, [lr["sensor"] for lr in learners],
                start.x, start.y,
            )  # fmt: skip
        except (CritterError, ValueError) as e:
            console.print(f"[yellow]no feature ceilings: {e}")
            return
        for lr in learners:
            lr["feature_ceiling"] = ceilings[lr["sensor"]]


def _scenario_start(name: str):
    from critter_sim.scenario import load_scenario

    return load_scenario(name).start


def _bar() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
    )
