"""`make demo QUICK=1`: the whole demo pipeline at the CI size (2,000 decisions, one checkpoint,
one orientation, one trial, 50 decisions per evaluation) on the native firmware and the
simulator, then its results.json against the committed schema and every number against the
step-log records it carries; Ctrl-C during learning (robot Idle, processes ended, results
kept and marked partial); and a demo killed outright (its pair's processes end with it)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pandas as pd
import pytest

pytestmark = [pytest.mark.hil, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SCHEMA = ROOT / "host" / "src" / "critter" / "schemas" / "demo_results.json"
CRITTER = str(Path(sys.executable).parent / "critter")


@pytest.fixture(scope="module")
def quick_run(native_binary, tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path_factory.mktemp("demo") / "demo-out"
    proc = subprocess.run(
        ["make", "-s", "demo", "QUICK=1", f"OUT={out}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return proc, out


def _normalized(raw, lo: int, hi: int) -> np.ndarray:
    """The firmware's Q16 reward, written from its arithmetic (firmware/learn/src/bank.rs,
    `RewardSource::normalize` in `Fixed`): offset × round(2⁴⁰/span), clamped to 1, floored to
    16 fraction bits."""
    hi = max(hi, lo + 1)  # the firmware's range_of: a range that never opened is one unit wide
    span = hi - lo
    scale = ((1 << 41) + span) // (2 * span)  # ⌊2⁴⁰/span + 1/2⌋
    out = []
    for v in raw:
        x = int(v) - lo
        r = 0 if x <= 0 else (1 << 40) if x >= span else min(x * scale, 1 << 40)
        out.append((r >> 24) / 65536)
    return np.asarray(out)


def test_make_demo_quick_runs_every_phase_and_the_replay_is_bit_exact(quick_run):
    proc, out = quick_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    jsonschema.validate(results, json.loads(SCHEMA.read_text()))
    assert results["partial"] is False and results["failed"] is None
    assert set(results["facts"]["phases"]) == {
        "start", "calibrate", "learn", "pull", "replay", "trials"
    }  # fmt: skip
    be = results["facts"]["bit_exact"]
    assert be["identical"] is True and be["decisions"] == be["robot_decisions"] >= 2_000
    for name in ("report.md", "report.html", "fig53.png", "fig54.png", "log.parquet"):
        assert (out / name).stat().st_size > 0, name
    md = (out / "report.md").read_text()
    assert "PARTIAL" not in md and "**identical**" in md
    for pair in results["facts"]["pairs"].values():
        assert pair["idle"] is True
    # Each set of trials' run directory is in OUT, not in the working directory.
    assert sum("-trial" in d.name for d in (out / "runs").iterdir()) == 8
    # The world the run read is kept in OUT, under the hash results.json records.
    import hashlib

    saved = (out / "scenario.toml").read_bytes()
    assert hashlib.sha256(saved).hexdigest() == results["config"]["scenario_sha256"]
    assert b'name = "lab"' in saved


def test_every_evaluation_reward_is_recomputed_from_its_step_log_records(quick_run):
    _proc, out = quick_run
    results = json.loads((out / "results.json").read_text())
    ranges = results["ranges"]
    steps = results["config"]["steps"]
    assert len(results["learners"]) == 8
    for lr in results["learners"]:
        lo, hi = ranges[lr["sensor"]]
        for cp in lr["checkpoints"]:
            assert len(cp["evaluations"]) == results["config"]["trials"] * len(
                results["headings_deg"]
            )
            for e in cp["evaluations"]:
                rec = e["records"]
                assert len(rec["tick"]) == e["steps"] == steps
                assert all(f & 0x04 for f in rec["flags"]), "every record flagged evaluating"
                # Decisions 10 ticks apart; a faulted decision in between takes no step.
                span = rec["tick"][-1] - rec["tick"][0]
                assert span == 10 * (e["steps"] - 1 + e["faulted_decisions"])
                # r_1 .. r_(n-1) from the logged states; r_n, after the last action, is the
                # robot's sum minus them and must be one reward in [0, 1].
                logged = _normalized(rec["reward_raw"][1:], lo, hi).sum()
                assert logged == pytest.approx(e["reward_logged_sum"], abs=1e-9)
                assert e["reward_sum_robot"] == pytest.approx(e["avg_reward"] * e["steps"])
                final = e["reward_sum_robot"] - logged
                # Exactly one Q16 reward: the log's rewards are the robot's to the bit.
                assert 0 <= final <= 1, (lr["reward_sensor"], final)
                # (to float rounding: the robot's sum is stored as avg_reward × steps)
                q = final * 65536
                assert abs(q - round(q)) < 1e-6, (lr["reward_sensor"], final)
                assert e["final_reward"] == pytest.approx(final, abs=1e-9)
            mean = np.mean([e["avg_reward"] for e in cp["evaluations"]])
            assert cp["avg_reward"]["mean"] == pytest.approx(mean)
        # The random yardstick from the firmware's own records, every reward logged.
        rnd = []
        for run in results["random_runs"]:
            raw = run["records"]["sensors"][str(lr["sensor"])]
            assert len(raw) == steps + 1
            rnd.append(_normalized(raw[1:], lo, hi).mean())
            assert run["avg_reward"][str(lr["sensor"])] == pytest.approx(rnd[-1], abs=1e-12)
        assert lr["random"]["avg_reward"]["mean"] == pytest.approx(np.mean(rnd))
        o, r = lr["oracle"]["avg_reward"]["mean"], lr["random"]["avg_reward"]["mean"]
        learned = lr["checkpoints"][-1]["avg_reward"]["mean"]
        if o - r > 1e-9:
            assert lr["score"] == pytest.approx((learned - r) / (o - r))
        assert lr["verdict"] in ("rests", "spins", "oscillates")


def _port_open(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        return True
    except OSError:
        return False


def test_ctrl_c_during_learning_stops_everything_and_keeps_partial_results(native_binary, tmp_path):
    """Ctrl-C as a terminal sends it: SIGINT to the demo's whole process group. The firmware and
    the simulator ignore it and are left to the demo, which puts the robot in Idle before it
    stops them (the firmware used to die first, and Idle could not be confirmed)."""
    out = tmp_path / "demo-out"
    proc = subprocess.Popen(
        [CRITTER, "demo", "--quick", "--decisions", "100000", "--checkpoints", "100000",
         "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        # Learning has begun once the calibrated ranges are saved and a few seconds passed.
        while not (out / "ranges.toml").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the demo did not reach learning"
            time.sleep(0.2)
        time.sleep(3.0)
        os.killpg(proc.pid, signal.SIGINT)
        _stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    assert "interrupted" in stderr and "partial" in stderr
    assert "could not confirm" not in stderr and "Traceback" not in stderr, stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    jsonschema.validate(results, json.loads(SCHEMA.read_text()))
    assert results["partial"] is True
    assert results["failed"] == {"phase": "learn", "reason": "interrupted"}
    pair = results["facts"]["pairs"]["pair0"]
    assert pair["idle"] is True and pair["status"]["mode"] == "Idle"
    assert "PARTIAL RESULTS" in (out / "report.md").read_text()
    # Both of the pair's processes ended, and nothing listens on its ports any more.
    assert all(code is not None for code in pair["exit_codes"].values()), pair["exit_codes"]
    assert not _port_open(pair["host_port"]) and not _port_open(pair["control_port"])


def _children(pid: int) -> dict[int, str]:
    """The live processes whose parent is `pid`, with their command lines."""
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ")
                found[int(stat.parent.name)] = cmdline.decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads the process table from /proc")
def test_a_killed_demo_takes_its_firmware_and_simulator_with_it(native_binary, tmp_path):
    """SIGKILL leaves the demo no chance to stop its pair: the firmware and the simulator end by
    their parent-death signal, where they ran on, orphaned, holding their ports."""
    from critter.demo.procs import DIE_WITH_DEMO

    if not DIE_WITH_DEMO:
        pytest.skip("setpriv (util-linux) is missing: a killed demo's children outlive it")
    out = tmp_path / "demo-out"
    proc = subprocess.Popen(
        [CRITTER, "demo", "--quick", "--decisions", "100000", "--checkpoints", "100000",
         "--out", str(out)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    pair: dict[int, str] = {}
    try:
        deadline = time.monotonic() + 120
        while not (out / "ranges.toml").exists():
            assert proc.poll() is None, "the demo ended before it calibrated"
            assert time.monotonic() < deadline, "the demo did not reach learning"
            time.sleep(0.2)
        pair = {pid: cmd for pid, cmd in _children(proc.pid).items() if "critter-" in cmd}
        assert any("critter-native" in c for c in pair.values()), pair
        assert any("critter-sim" in c for c in pair.values()), pair
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 15
        while any(_alive(pid) for pid in pair) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not [cmd for pid, cmd in pair.items() if _alive(pid)], "outlived the demo"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in pair:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_seed_calibrates_and_learns_the_same_bit_for_bit(native_binary, tmp_path):
    """The learning pair's world is held between phases, so a seed's calibration and learning
    start on the same world ticks on every run, whatever the host's pace: the same ranges, the
    same step log and the same weights. (Unheld, the idle world ran on for as many ticks as the
    host took, and two runs of one seed calibrated to other ranges.)"""
    from critter.demo.pipeline import Config, Demo

    runs = []
    for i in range(2):
        cfg = Config.quick_config(seed=5, out=tmp_path / f"run{i}", decisions=300,
                                  checkpoints=[300])  # fmt: skip
        demo = Demo(cfg)
        demo.logs.mkdir(parents=True)
        try:
            demo.start_pair(0)
            if i == 1:
                time.sleep(2.0)  # a slower host: the held world waits for it
            demo.calibrate()
            demo.learn()
            demo.pull()
        finally:
            demo.shutdown()
        log = pd.read_parquet(cfg.out / "log.parquet")
        runs.append((demo.results, log, np.load(cfg.out / "robot.npz")))
    (a, log_a, npz_a), (b, log_b, npz_b) = runs
    assert a["ranges"] == b["ranges"]
    assert len(log_a) == 301 and log_a.equals(log_b)
    assert a["learning"]["weights_crc"] == b["learning"]["weights_crc"]
    assert sorted(npz_a.files) == sorted(npz_b.files)
    assert all(np.array_equal(npz_a[k], npz_b[k]) for k in npz_a.files)
    # The learners did learn (the weights are not both still at zero).
    assert np.abs(npz_a["theta"]).max() > 0
