"""Bad input from outside (arguments, files) is one line `error: ...` that names the fix, exit
code 2, and nothing written or lost: the offline commands' refusals, each with the file that
used to slip through (a traceback, a silent zero, an overwritten input)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from critter.cli import app
from critter.logs import METADATA_KEY

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def refused(result, fragment: str) -> None:
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert fragment in lines[0], result.output


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    from critter.studies.logstudy import simulated_log

    d = tmp_path_factory.mktemp("bad-input")
    return simulated_log(d / "log.parquet", decisions=300, calibration_seconds=0.5)


def rewrite(log: Path, out: Path, table=None, meta=None) -> Path:
    """The log with its table or its metadata changed."""
    t = pq.read_table(log)
    m = json.loads(t.schema.metadata[METADATA_KEY])
    t = table(t) if table is not None else t
    m = meta(m) if meta is not None else m
    pq.write_table(t.replace_schema_metadata({METADATA_KEY: json.dumps(m)}), out)
    return out


def test_usage_errors_are_one_line_through_the_installed_entry_point(tmp_path: Path) -> None:
    for args, fragment in [
        (["replay"], "Missing argument"),
        (["replay", "x", "--bogus"], "No such option: --bogus"),
        (["demo", "--pairs", "9"], "--pairs"),
        (["policy"], "No such command"),
    ]:
        p = subprocess.run(
            [sys.executable, "-m", "critter", *args], capture_output=True, text=True, cwd=tmp_path
        )
        assert p.returncode == 2, p
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], p
        assert "--help" in lines[0] and "Traceback" not in p.stderr


def test_damaged_weights_files_are_named_not_crashed_on(tmp_path: Path, log: Path) -> None:
    good = tmp_path / "good.npz"
    assert run("replay", log, "--out", good).exit_code == 0
    (tmp_path / "trunc.npz").write_bytes(good.read_bytes()[:2000])
    (tmp_path / "empty.npz").write_bytes(b"")
    np.save(tmp_path / "bare.npy", np.zeros(3))
    (tmp_path / "bare.npy").rename(tmp_path / "bare.npz")
    with np.load(good) as z:
        parts = dict(z)
    np.savez(tmp_path / "metalist.npz", **{**parts, "meta": np.array("[1, 2]")})
    meta = json.loads(str(parts["meta"]))
    meta["experiment"]["learners"][0]["algorithm"] = "bogus"
    np.savez(tmp_path / "algo.npz", **{**parts, "meta": np.array(json.dumps(meta))})
    np.savez(tmp_path / "short.npz", **{**parts, "theta": parts["theta"][:, :10],
                                         "w": parts["w"][:, :10]})  # fmt: skip
    np.savez(tmp_path / "wint64.npz", **{**parts, "w": parts["w"].astype(np.int64)})
    for name, fragment in [
        ("short.npz", "its experiment's bank 2 learners x"),
        ("wint64.npz", "int32 arrays of one shape"),
        ("trunc.npz", "is not a critter weights file"),
        ("empty.npz", "is not a critter weights file"),
        ("bare.npz", "one bare array"),
        ("metalist.npz", "not a JSON object"),
        ("algo.npz", "experiment record is incomplete"),
    ]:
        refused(run("replay", log, "--compare", tmp_path / name, "--out", tmp_path / "o.npz"),
                fragment)  # fmt: skip
    assert not (tmp_path / "o.npz").exists()


def test_replay_refuses_a_log_without_the_sensors_it_reads(tmp_path: Path, log: Path) -> None:
    def without(name: str):
        def meta(m):
            from critter_protocol.sensors import SENSOR_NAMES

            m["logged_sensors"] = [s for s in m["logged_sensors"] if SENSOR_NAMES[s] != name]
            return m

        return rewrite(log, tmp_path / f"no{name}.parquet", table=lambda t: t.drop([name]),
                       meta=meta)  # fmt: skip

    refused(run("replay", without("MagX"), "--out", tmp_path / "o.npz"),
            "does not hold MagX (a tile-coder input)")  # fmt: skip
    bank = tmp_path / "bank.toml"
    bank.write_text('format = "critter-bank"\nversion = 1\n[[learner]]\nreward_sensor = "Light0"\n')
    refused(run("replay", without("Light0"), "--bank", bank, "--out", tmp_path / "o.npz"),
            "does not hold Light0 (learner 0's reward)")  # fmt: skip


def test_damaged_log_columns_and_records_are_named(tmp_path: Path, log: Path) -> None:
    def column(name, f):
        def change(t):
            i = t.column_names.index(name)
            return t.set_column(i, name, pa.array(f(t.column(name).to_numpy())))

        return change

    cases = [
        ("action7", column("action", lambda a: np.where(np.arange(len(a)) == 5, 7, a)),
         "holds action 7"),
        ("mu", column("mu_q15", lambda a: a.astype(np.int64) + 70000), "not uint16 integers"),
        ("nan", column("MagX", lambda a: np.where(np.arange(len(a)) == 3, np.nan, a)),
         "non-finite"),
        ("nocol", lambda t: t.drop(["decision"]), "no column decision"),
        ("mu0", column("mu_q15", lambda a: np.zeros_like(a)), "behaviour probability 0/32768"),
        ("mubig", column("mu_q15", lambda a: np.full_like(a, 65535)), "not in (0, 1]"),
    ]  # fmt: skip
    for name, change, fragment in cases:
        bad = rewrite(log, tmp_path / f"{name}.parquet", table=change)
        refused(run("replay", bad, "--out", tmp_path / "o.npz"), fragment)
    for name, meta, fragment in [
        ("sensor99", lambda m: m | {"logged_sensors": [*m["logged_sensors"], 99]}, "0..45"),
        ("nologged", lambda m: {k: v for k, v in m.items() if k != "logged_sensors"},
         "logged_sensors"),
        ("gamma5", lambda m: m | {"experiment": m["experiment"] | {"learners": [
            m["experiment"]["learners"][0] | {"gamma": 5}]}}, "gamma = 5"),
        ("gammabool", lambda m: m | {"experiment": m["experiment"] | {"learners": [
            m["experiment"]["learners"][0] | {"gamma": True}]}}, "gamma = True is not a number"),
        ("sensorfloat", lambda m: m | {"experiment": m["experiment"] | {"learners": [
            m["experiment"]["learners"][0] | {"reward_sensor": 13.5}]}}, "reward sensor 13.5"),
        ("nolearners", lambda m: m | {"experiment": m["experiment"] | {"learners": []}},
         "no learners and no horde"),
        ("rangehuge", lambda m: m | {"experiment": m["experiment"] | {"ranges": [
            [-10**12, 10**12]] * 46}}, "not a raw sensor value"),
        ("rangebig", lambda m: m | {"experiment": m["experiment"] | {"ranges": [
            [0, 10**30]] * 46}}, "not a raw sensor value"),
        ("epochinf", lambda m: m | {"epoch": float("inf")}, "not a log epoch"),
        ("epochbig", lambda m: m | {"epoch": 1e300}, "not a log epoch"),
    ]:  # fmt: skip
        bad = rewrite(log, tmp_path / f"{name}.parquet", meta=meta)
        refused(run("replay", bad, "--out", tmp_path / "o.npz"), fragment)


def test_replay_never_writes_over_its_inputs_and_names_what_it_cannot_do(
    tmp_path: Path, log: Path
) -> None:
    copy = tmp_path / "log.parquet"
    copy.write_bytes(log.read_bytes())
    refused(run("replay", copy, "--out", copy), "over an input")
    assert copy.read_bytes() == log.read_bytes()
    robot = tmp_path / "robot.npz"
    assert run("replay", log, "--out", robot).exit_code == 0
    before = robot.read_bytes()
    refused(run("replay", log, "--compare", robot, "--out", robot), "over an input")
    assert robot.read_bytes() == before
    refused(run("replay", log, "--checkpoints", "100000", "--out", tmp_path / "c.npz"),
            "past the log's")  # fmt: skip
    refused(run("replay", log, "--out", tmp_path / "missing" / "o.npz"), "does not exist")
    refused(run("replay", log, "--out", tmp_path), "is a directory")
    # A checkpoint's file that cannot be written is refused before the replay reaches it.
    (tmp_path / "c-100.npz").mkdir()
    refused(run("replay", log, "--checkpoints", "100", "--out", tmp_path / "c.npz"),
            "--checkpoints 100: its file")  # fmt: skip
    assert not (tmp_path / "c.npz").exists()
    # Weights of another experiment (other ranges): said so, not "DIFFERS".
    other = rewrite(
        log,
        tmp_path / "other.parquet",
        meta=lambda m: (
            m
            | {
                "experiment": m["experiment"]
                | {"ranges": [[lo - 1, hi] for lo, hi in m["experiment"]["ranges"]]}
            }
        ),
    )
    theirs = tmp_path / "theirs.npz"
    assert run("replay", other, "--out", theirs).exit_code == 0
    refused(run("replay", log, "--compare", theirs, "--out", tmp_path / "o.npz"),
            "another experiment")  # fmt: skip


def test_keys_horde_and_bank_refusals(tmp_path: Path, log: Path) -> None:
    d = tmp_path / "kd"
    d.mkdir()
    refused(run("keys", "new", d, "--force"), "is a directory")
    assert not (tmp_path / "kd.tmp").exists()
    horde = tmp_path / "horde.toml"
    horde.write_text('format = "critter-horde"\nversion = 1\n[[prediction]]\n'
                     'sensors = ["Light0"]\ngamma = 0.99999999\n')  # fmt: skip
    refused(run("replay", log, "--bank", horde, "--report", tmp_path / "r"), "rounds to 1")
    bank = tmp_path / "bank.toml"
    bank.write_text('format = "critter-bank"\nversion = 1\n[[learner]]\n'
                    'reward_sensor = "Light0"\nalgorithm = ["td"]\n')  # fmt: skip
    refused(run("replay", log, "--bank", bank), "algorithm must be one of")
    # a --bank that is missing is named before the --report that only a horde takes
    refused(run("replay", log, "--bank", tmp_path / "nosuch.toml", "--report", tmp_path / "r"),
            "nosuch.toml does not exist")  # fmt: skip


def test_demo_resume_and_studies_check_their_input_before_any_work(
    tmp_path: Path, log: Path
) -> None:
    out = tmp_path / "o1"
    refused(run("demo", "--resume", tmp_path / "nonexist", "--out", out), "is not a directory")
    (tmp_path / "r2").mkdir()
    (tmp_path / "r2" / "results.json").write_text("[]")
    refused(run("demo", "--resume", tmp_path / "r2", "--out", out), "not a demo's results")
    assert not out.exists()
    refused(run("study", log, "--grid", "alpha_theta=0.1", "--seed", "-1", "--threads"),
            "--seed -1")  # fmt: skip
    refused(run("reference", log, "--out", tmp_path / "missing" / "r.json"), "does not exist")
    refused(run("reference", log, "--levels", tmp_path / "nonexist.json"),
            "not a demo results.json")  # fmt: skip
    # a seed the run streams cannot take, before the cluster starts (it failed every task)
    for chapter in ("chapter4", "chapter6"):
        refused(run("experiment", chapter, "--seed", "-1", "--cache-dir", tmp_path / "c"),
                "--seed -1")  # fmt: skip
    assert not (tmp_path / "c").exists()


def test_files_and_values_are_checked_before_a_link_opens(tmp_path: Path, log: Path) -> None:
    nowhere = ["--link", "tcp://127.0.0.1:1", "--key", tmp_path / "no.key"]
    refused(run("bank", "check", tmp_path / "absent.parquet", *nowhere), "does not exist")
    refused(run("params", "set", "learner.1.gamma=1.5", *nowhere), "outside [0, 1]")
    refused(run("replay", tmp_path), "is a directory")
    # before the robot moves for the calibration's 15 s, not after
    refused(run("calibrate", "--out", tmp_path / "none" / "r.toml", *nowhere), "does not exist")
    refused(run("calibrate", "--out", tmp_path / "r.toml", "--upload", tmp_path / "u.toml",
                *nowhere), "not both")  # fmt: skip
    refused(run("trial", "--learner", "0", "--orientations", "1", "--headings", "nan",
                *nowhere), "--headings 'nan'")  # fmt: skip
    empty = rewrite(log, tmp_path / "empty.parquet", table=lambda t: t.slice(0, 0))
    refused(run("study", empty, "--grid", "alpha_theta=0.1", "--threads"), "no learned transition")


class LearningStandIn:
    """The calls `run_learning` makes of a robot: Status, LearnerStatus and SetMode, with the
    robot's step count going as `steps_after` says once LearnFor is sent."""

    def __init__(self, mode, steps_after):
        from types import SimpleNamespace

        self.ns = SimpleNamespace
        self.mode, self.steps, self.steps_after, self.sent = mode, 1000, steps_after, []

    def status(self):
        return self.ns(mode=self.mode, learners=1, tick=7, faults=0)

    def learner_status(self, k):
        return self.ns(steps=self.steps, recent_abs_delta_q16=0, saturations=0)

    def set_mode(self, mode):
        from critter_protocol.messages import ModeKind

        self.sent.append(mode)
        self.steps, self.mode = self.steps_after(self.steps), ModeKind.Idle

    def pump(self, seconds):
        pass

    def stop_to_idle(self):
        return self.status()


def test_learn_fails_when_the_robot_stops_short_and_waits_for_another_run() -> None:
    from critter.commands import run_learning
    from critter.errors import CritterError
    from critter_protocol.messages import ModeKind

    # A restart in the run: the step count begins again, so the run is lost, not done.
    restarted = LearningStandIn(ModeKind.Idle, lambda s: 12)
    with pytest.raises(CritterError, match=r"after -988 of 500 decisions: the robot restarted"):
        run_learning(restarted, 500, timeout=5, quiet=True)
    # Another client's command stops it early.
    cut = LearningStandIn(ModeKind.Idle, lambda s: s + 120)
    with pytest.raises(CritterError, match="after 120 of 500 decisions: another client"):
        run_learning(cut, 500, timeout=5, quiet=True)
    # The whole count is a success.
    whole = LearningStandIn(ModeKind.Idle, lambda s: s + 500)
    assert run_learning(whole, 500, timeout=5, quiet=True)["decisions"] == 500
    # A robot that already learns (another client's run) is not sent a LearnFor.
    busy = LearningStandIn(ModeKind.Learning, lambda s: s)
    with pytest.raises(CritterError, match="is Learning already"):
        run_learning(busy, 500, timeout=5, quiet=True)
    assert busy.sent == []


class StalledStandIn(LearningStandIn):
    """A robot whose LearnFor leaves it held in a safety stop with the bus silent: Stopped,
    `bus_timeout`, no tick and no step after the first `moving` status reads."""

    def __init__(self, moving: int):
        from critter_protocol.messages import Fault, ModeKind

        super().__init__(ModeKind.Idle, lambda s: s)
        self.moving, self.stopped = moving, []
        self.fault = int(Fault.BUS_TIMEOUT)

    def status(self):
        from critter_protocol.messages import ModeKind

        if self.mode == ModeKind.Idle:
            return self.ns(mode=self.mode, learners=1, tick=7, faults=0)
        if self.moving > 0:
            self.moving -= 1
            self.steps += 1
            return self.ns(mode=self.mode, learners=1, tick=7, faults=0)
        return self.ns(mode=ModeKind.Stopped, learners=1, tick=7, faults=self.fault)

    def set_mode(self, mode):
        from critter_protocol.messages import ModeKind

        self.sent.append(mode)
        self.mode = ModeKind.Learning

    def stop_to_idle(self):
        from critter_protocol.messages import ModeKind

        self.stopped.append(self.steps)
        self.mode = ModeKind.Idle
        return self.status()


def test_learn_stops_when_no_decision_is_learned_for_the_stall_time() -> None:
    """A robot bus gone silent (a stopped simulator) holds the robot in its safety stop, in
    Learning: learn stops it (Idle) after --stall seconds without a learned decision and says
    how far it got, where it waited for ever."""
    from critter.commands import run_learning
    from critter.errors import CritterError

    robot = StalledStandIn(moving=3)
    with pytest.raises(
        CritterError, match=r"0.3 s, after 3 of 500 \(the robot was Stopped with faults bus_timeout"
    ):
        run_learning(robot, 500, timeout=None, quiet=True, stall=0.3)
    assert robot.stopped == [1003]
    refused(run("learn", "--decisions", "5", "--stall", "inf", "--link", "tcp://127.0.0.1:1"),
            "finite number of seconds")  # fmt: skip


class CalibratingStandIn:
    """The calls `run_calibration` makes of a robot, with the real `Robot.wait_for`: the robot
    calibrates for ever, its tick moving `tick_step` a status read (0: nothing drives it)."""

    def __init__(self, tick_step: int, idle_fails: bool = False):
        from critter_protocol.messages import Fault, ModeKind

        self.mode, self.tick, self.tick_step = ModeKind.Idle, 40, tick_step
        self.faults = 0 if tick_step else int(Fault.BUS_TIMEOUT)
        self.stopped: list[int] = []
        self.idle_fails = idle_fails

    def wait_for(self, *args, **kwargs):
        from critter.robot import Robot

        return Robot.wait_for(self, *args, **kwargs)

    def status(self):
        from types import SimpleNamespace

        from critter_protocol.messages import ModeKind

        if self.mode == ModeKind.Calibrating:
            self.tick += self.tick_step
        return SimpleNamespace(mode=self.mode, tick=self.tick, faults=self.faults)

    def set_mode(self, mode):
        from critter_protocol.messages import ModeKind

        self.mode = ModeKind.Calibrating

    def pump(self, seconds, until=None):
        time.sleep(0.01)

    def stop_to_idle(self):
        from critter.errors import CritterError
        from critter_protocol.messages import ModeKind

        self.stopped.append(self.tick)
        if self.idle_fails:
            raise CritterError("no answer")
        self.mode = ModeKind.Idle
        return self.status()


def test_calibration_that_times_out_or_stands_still_leaves_the_robot_idle() -> None:
    """A routine that does not finish in --timeout, or whose tick stands still for --stall
    seconds (no simulator on the bus), puts the robot in Idle and says so, where it was left
    calibrating (and waited out the whole timeout with nothing driving it)."""
    from critter.commands import run_calibration
    from critter.errors import CritterError

    slow = CalibratingStandIn(tick_step=1)
    with pytest.raises(CritterError, match=r"timed out after 0.3 s .* The robot is Idle now\.$"):
        run_calibration(slow, 0.3, quiet=True, stall=5.0)
    assert len(slow.stopped) == 1 and slow.stopped[0] > 40
    still = CalibratingStandIn(tick_step=0)
    t0 = time.monotonic()
    with pytest.raises(
        CritterError,
        match=r"tick stood at 40 for 0.3 s while calibrating \(mode Calibrating, faults "
        r"bus_timeout\).* The robot is Idle now\.$",
    ):
        run_calibration(still, 30.0, quiet=True, stall=0.3)
    assert still.stopped == [40] and time.monotonic() - t0 < 5
    # No stall limit: only the timeout ends it.
    with pytest.raises(CritterError, match=r"timed out after 0\.5 s"):
        run_calibration(CalibratingStandIn(tick_step=0), 0.5, quiet=True, stall=None)
    deaf = CalibratingStandIn(tick_step=0, idle_fails=True)
    with pytest.raises(CritterError, match=r"for 0.3 s .* did not confirm Idle: no answer$"):
        run_calibration(deaf, 30.0, quiet=True, stall=0.3)
    refused(run("calibrate", "--stall", "inf", "--link", "tcp://127.0.0.1:1"),
            "finite number of seconds")  # fmt: skip
    refused(run("calibrate", "--timeout", "0", "--link", "tcp://127.0.0.1:1"), "above 0")


def test_an_error_before_any_work_prints_only_itself(tmp_path: Path, log: Path) -> None:
    # No empty progress display before the error, on a console that is not a terminal.
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not a log" * 10)
    for args in (
        ["reference", bad],
        ["reference", log, "--levels", tmp_path / "nonexist.json"],
        ["study", bad, "--grid", "alpha_theta=0.1", "--threads"],
    ):
        result = run(*args)
        assert result.exit_code == 2, result.output
        assert result.output.startswith("error: "), repr(result.output)
        assert result.output.count("\n") == 1, repr(result.output)


def test_a_superscript_sensor_and_a_plot_of_no_known_kind_are_refused_before_work(
    tmp_path: Path, log: Path
) -> None:
    bank = tmp_path / "sup.toml"
    bank.write_text('format = "critter-bank"\nversion = 1\n[[learner]]\nreward_sensor = "²"\n')
    refused(run("replay", log, "--bank", bank, "--out", tmp_path / "o.npz"),
            "learner 0: unknown sensor '²'")  # fmt: skip
    bank.write_text('format = "critter-bank"\nversion = 1\n[[learner]]\nreward_sensor = [1, 2]\n')
    refused(run("replay", log, "--bank", bank, "--out", tmp_path / "o.npz"),
            "learner 0: reward_sensor = [1, 2]")  # fmt: skip
    refused(run("replay", log, "--bank", tmp_path, "--out", tmp_path / "o.npz"), "is a directory")
    # A byte-order mark, as some editors write, is taken.
    bank.write_bytes(b"\xef\xbb\xbf" + b'format = "critter-bank"\nversion = 1\n[[learner]]\n'
                     b'reward_sensor = "MagX"\n')  # fmt: skip
    assert run("replay", log, "--bank", bank, "--out", tmp_path / "bom.npz").exit_code == 0
    for args in (
        ["study", log, "--grid", "alpha_theta=0.1", "--threads", "--steps", "5",
         "--orientations", "1", "--cache-dir", tmp_path / "c"],
        ["reference", log, "--scenario", "lab"],
    ):  # fmt: skip
        refused(run(*args, "--plot", tmp_path / "x.xyz"), "ending in .png, .pdf, .svg")
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").rglob("*.npz"))


def test_a_study_of_one_evaluation_writes_json_a_strict_parser_reads(
    tmp_path: Path, log: Path
) -> None:
    """One start heading has no standard error: null, not NaN (which is not JSON)."""
    result = run("study", log, "--grid", "alpha_theta=0.1", "--threads", "--steps", "5",
                 "--orientations", "1", "--cache-dir", tmp_path / "c", "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout, parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert data["rows"] and all(r["se"] is None for r in data["rows"])


def test_sim_control_names_a_port_that_is_no_simulator(monkeypatch: pytest.MonkeyPatch) -> None:
    """--sim-control given the robot's own port (or anything that answers no JSON line) is
    named at once and let go, rather than holding the robot's one host connection; an address
    without a port is named as such."""
    import socket
    import threading

    from critter import trial
    from critter.errors import CritterError

    nowhere = ["--link", "tcp://127.0.0.1:1"]
    refused(run("trial", "--learner", "0", "--orient", "sim", "--sim-control", "localhost",
                *nowhere), "'localhost' is not HOST:PORT")  # fmt: skip
    monkeypatch.setattr(trial, "CONTROL_HELLO_S", 0.3)
    with socket.create_server(("127.0.0.1", 0)) as server:
        held = []
        taker = threading.Thread(target=lambda: held.append(server.accept()[0]), daemon=True)
        taker.start()
        port = server.getsockname()[1]
        with pytest.raises(CritterError, match="does not answer as the simulator's control"):
            trial.SimControl(f"127.0.0.1:{port}")
        taker.join(5)
        [conn] = held
        with conn:
            conn.settimeout(5)
            assert b'"op": "stats"' in conn.recv(1 << 16)  # it was asked, then let go:
            assert conn.recv(1 << 16) == b""


def test_a_study_of_a_horde_log_is_refused(tmp_path: Path, log: Path) -> None:
    """A log pulled from a horde firmware has no thesis bank to study: named, not an empty
    table with exit 0."""
    from critter.horde import horde_to_json, read_horde

    root = Path(__file__).resolve().parents[2]
    horde = horde_to_json(read_horde(root / "host" / "hordes" / "horde.toml"))

    def as_horde(m: dict) -> dict:
        m["experiment"] = {**m["experiment"], "learners": [], "horde": horde}
        return m

    hlog = rewrite(log, tmp_path / "horde.parquet", meta=as_horde)
    refused(run("study", hlog, "--grid", "alpha_theta=0.1", "--threads"), "horde firmware")


def test_reference_takes_a_demo_runs_own_evaluation_sizes(tmp_path: Path) -> None:
    """`make demo QUICK=1 REFERENCE=1` runs `critter reference OUT` with no sizes: it takes the
    demo's 50 decisions an evaluation, where it refused its own default of 250; --steps given
    that differ from the demo's are still refused."""
    demo = tmp_path / "demo-out"
    demo.mkdir()
    (demo / "results.json").write_text(
        json.dumps({"config": {"scenario": "lab", "steps": 50, "orientations": 1}})
    )
    (demo / "log.parquet").write_bytes(b"not parquet")
    (demo / "robot.npz").write_bytes(b"")
    refused(run("reference", demo), "log.parquet is not a critter log")
    refused(run("reference", demo, "--steps", "250"), "--steps 250 differs from the demo's 50")


def test_a_moving_command_answers_a_hangup_unless_nohup_ignores_it() -> None:
    import signal

    from critter.cli_common import _interrupt, motion_signals

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as `nohup` starts a command
        motion_signals()
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGINT) is _interrupt
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
        motion_signals()
        assert signal.getsignal(signal.SIGHUP) is _interrupt
    finally:
        for s, h in saved.items():
            signal.signal(s, h)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--out", "udp:127.0.0.1:99999"], "a port of 1..65535"),
        (["--out", "udp:127.0.0.1:-5"], "a port of 1..65535"),
        (["--out", "udp:127.0.0.1:abc"], "a port of 1..65535"),
        (["--out", "udp:127.0.0.1:0"], "a port of 1..65535"),
        (["--out", "udp::14550"], "a host, and a port"),
        (["--out", "udp:999.1.1.1:14550"], "does not resolve"),
        (["--period", "inf"], "--period inf: give a finite number"),
        (["--seconds", "0"], "positive, finite number of seconds"),
        (["--seconds", "nan"], "positive, finite number of seconds"),
        (["--seconds", "-1"], "positive, finite number of seconds"),
    ],
)
def test_mavlink_arguments_are_checked_before_the_robot_link(args, fragment) -> None:
    """A port out of range ended the bridge as "a critter bug" and a host that does not resolve
    as "a file"; an infinite period sent one HEARTBEAT and then none; --seconds 0 or nan ended
    at once without a word. Each is one line now, before the link opens (the link here leads
    nowhere, so a check after it would name the link instead)."""
    refused(run("mavlink", *args, "--link", "tcp://127.0.0.1:1", "--key", "/nonexistent"),
            fragment)  # fmt: skip


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["status", "--period", "inf"], ("'--period'", "3600")),
        (["status", "--period", "1e400"], ("'--period'", "3600")),
        (["trial", "--learner", "1", "--steps", "99999999999"], ("'--steps'", "4294967295")),
    ],
)
def test_bounds_a_command_would_have_broken_on_are_usage_errors(args, fragment) -> None:
    """`status --period inf` drew one refresh and ended in an OverflowError (time_t), and
    `trial --steps` past u32 reached the wire encoder after the progress bar had started."""
    result = run(*args, "--link", "tcp://127.0.0.1:1")
    assert result.exit_code == 2 and all(f in result.output for f in fragment), result.output


@pytest.mark.skipif(not Path("/dev/null").exists(), reason="needs /dev/null")
def test_a_log_that_is_no_regular_file_and_a_horde_file_name_are_named() -> None:
    """`bank check /dev/null` said the file did not exist; `bank show --toml` took any name
    and failed only after the robot's horde was read."""
    refused(run("bank", "check", "/dev/null", "--link", "tcp://127.0.0.1:1"),
            "/dev/null is not a regular file")  # fmt: skip
    refused(run("replay", "/dev/null"), "/dev/null is not a regular file")
    refused(run("bank", "show", "--toml", "horde.txt", "--link", "tcp://127.0.0.1:1"),
            "--toml horde.txt: give a file name ending in .toml")  # fmt: skip
