"""A horde on the native firmware (`critter-native --horde`) with the simulator in lockstep,
through the `critter` command line: `bank set` the 200 demons of host/hordes/horde.toml,
calibrate, learn, pull the log; every demon's replay from the log equals the robot's weights
(`bank check`), the 8 thesis demons inside equal the 8-learner thesis bank replayed from the
same log, and `status` and `bank show` group the demons. Refusals leave the horde as it was.

One firmware + simulator session serves the module; the tests run in file order."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import jsonschema
import pytest
from typer.testing import CliRunner

from critter.cli import app

pytestmark = [pytest.mark.hil, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SCHEMAS = ROOT / "host" / "src" / "critter" / "schemas"
HORDE = ROOT / "host" / "hordes" / "horde.toml"
DECISIONS = 1_500
SIM: dict = {}


class Cli:
    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.runner = CliRunner()

    def __call__(self, *args: str, code: int = 0, schema: str | None = None):
        result = self.runner.invoke(app, list(args), env=self.env)
        assert result.exit_code == code, (args, result.output)
        if code == 0 and "--json" in args:
            out = json.loads(result.stdout)
            if schema is not None:
                jsonschema.validate(out, json.loads((SCHEMAS / f"{schema}.json").read_text()))
            return out
        return result


def env_for(host_port: int, harness, work: Path) -> dict[str, str]:
    return {
        "CRITTER_LINK": f"tcp://127.0.0.1:{host_port}",
        "CRITTER_KEY": str(harness.key_file),
        "CRITTER_RUNS": str(work / "runs"),
    }


@pytest.fixture(scope="module")
def session(native_binary, harness, tmp_path_factory):
    proc, host_port, bus_port = harness.start_native(native_binary, "--horde")
    control_port = harness.free_port()
    sim = harness.start_sim(bus_port, control_port=control_port)
    work = tmp_path_factory.mktemp("horde")
    try:
        harness.connect(control_port).close()  # the simulator is up
        SIM["control"] = f"127.0.0.1:{control_port}"
        yield Cli(env_for(host_port, harness, work)), work
    finally:
        harness.stop_process(sim)
        harness.stop_process(proc)


def test_the_thesis_firmware_says_it_has_no_horde(native_binary, harness, tmp_path) -> None:
    proc, host_port, _bus = harness.start_native(native_binary)
    try:
        cli = Cli(env_for(host_port, harness, tmp_path))
        cli("idle")
        refused = cli("bank", "set", str(HORDE), code=2)
        assert "fixed thesis bank" in refused.stderr and refused.stderr.count("\n") == 1
        assert "fixed thesis bank" in cli("bank", "show", code=2).stderr
        # Probing for a horde is not a refusal: status carries no horde and counts no Nack.
        s = cli("status", "--once", "--json", schema="status")
        assert "horde" not in s and s["link"]["nacks"] == 0 and len(s["learners"]) == 8
    finally:
        harness.stop_process(proc)


def test_a_horde_that_does_not_fit_is_refused_and_changes_nothing(session, monkeypatch) -> None:
    cli, work = session
    cli("idle")
    # `params get` lists the robot's other parameters; the demons are `bank show`'s.
    got = cli("params", "get", "--json")["parameters"]
    assert "safety_timeout" in got and not any(k.startswith("learner.") for k in got)
    before = cli("bank", "show", "--json", schema="bank_show")
    assert (before["control"], before["prediction"], before["capacity"]) == (8, 0, [92, 108])
    big = work / "big.toml"
    big.write_text(HORDE.read_text() + '\n[[control]]\nsensor = "Light0"\ngoal = "maximize"\n'
                   "gamma = 0.5\n")  # fmt: skip
    assert "pool holds 92 and 108" in cli("bank", "set", str(big), code=2).stderr
    # γλ whose trace outlives the prediction slot: the host refuses it before it sends
    # anything, so the robot's demons keep their weights and its log its epoch.
    long = work / "long.toml"
    long.write_text('format = "critter-horde"\nversion = 1\n[[prediction]]\nsensor = "Light0"\n'
                    "gamma = 0.999\nlambda = 0.95\n")  # fmt: skip
    epoch = cli("logs", "list", "--json")["logs"][0]["epoch"]
    refused = cli("bank", "set", str(long), code=2).stderr
    assert "prediction Light0 γ=0.999" in refused and "lower its γ or λ" in refused
    assert refused.count("\n") == 1
    assert cli("logs", "list", "--json")["logs"][0]["epoch"] == epoch
    assert cli("bank", "show", "--json")["config_hash"] == before["config_hash"]
    # Past the host's check, the firmware refuses it too, names it, and puts the previous
    # horde back (as a new experiment).
    import critter.horde

    monkeypatch.setattr(critter.horde, "prediction_trace_steps", lambda *_: 1)
    refused = cli("bank", "set", str(long), code=2).stderr
    assert "DemonTrace" in refused and "lower its gamma or lambda" in refused
    assert "demon 0 (Light0" in refused and "previous horde is back" in refused
    assert refused.count("\n") == 1
    # The robot's previous horde is back, demon for demon (its hash too).
    after = cli("bank", "show", "--json")
    assert {k: after[k] for k in ("control", "prediction", "config_hash")} == {
        k: before[k] for k in ("control", "prediction", "config_hash")
    }


def test_set_learn_pull_and_every_demon_replays_bit_exact(session) -> None:
    cli, work = session
    done = cli("bank", "set", str(HORDE), "--json", schema="bank_set")
    assert (done["control"], done["prediction"]) == (92, 108)
    shown = cli("bank", "show", "--toml", str(work / "robot.toml"), "--json", schema="bank_show")
    assert [g["group"] for g in shown["groups"]] == [
        "maximize (Greedy-GQ)", "minimize (Greedy-GQ)",
        "predict γ=0.8 (TD)", "predict γ=0.95 (TD)", "predict γ=0.99 (TD)",
    ]  # fmt: skip
    assert sum(g["demons"] for g in shown["groups"]) == 200
    # What the robot holds, written back as a horde file, is the file that was sent.
    from critter.horde import read_horde

    assert read_horde(work / "robot.toml") == read_horde(HORDE)

    cli("calibrate", "--out", str(work / "ranges.toml"), "--json")
    learned = cli("learn", "--decisions", str(DECISIONS), "--timeout", "300", "--json")
    assert learned["decisions"] == DECISIONS and len(learned["learners"]) == 200
    log = work / "horde.parquet"
    cli("logs", "pull", str(log), "--json")
    checked = cli("bank", "check", str(log), "--json", schema="bank_check")
    assert checked["all_identical"] and checked["demons"] == 200, checked["differ"][:3]
    assert checked["decisions"] == DECISIONS

    # The 8 thesis demons are the 8-learner thesis bank, replayed from the same log.
    from critter import logs as logfiles
    from critter.experiment import Experiment, LearnerSpec
    from critter.replay import replay
    from critter_protocol.sensors import SENSOR_NAMES

    records, experiment, _ = logfiles.read_records(log)
    thesis = [SENSOR_NAMES.index(n) for n in ("WheelSpeed0", "MagX", "IrDistance0",
              "IrDistance2", "IrDistance7", "IrDistance9", "IrBeacon0", "Thermal0")]  # fmt: skip
    specs = tuple(LearnerSpec("greedy_gq", s, 0.98, 0.4, 0.1, 0.001, "accumulating")
                  for s in thesis)  # fmt: skip
    import numpy as np

    f32 = lambda x: float(np.float32(x))  # noqa: E731
    specs = tuple(
        LearnerSpec(s.algorithm, s.reward_sensor, f32(s.gamma), f32(s.lam), f32(s.alpha_theta),
                    f32(s.alpha_w), s.trace)
        for s in specs
    )  # fmt: skip
    bank8 = Experiment(experiment.config_hash, experiment.firmware_version, specs,
                       experiment.ranges)  # fmt: skip
    bank, updates = replay(records, bank8, scalar="fixed")
    assert updates == DECISIONS
    s = cli("status", "--once", "--json", schema="status")
    for k in range(8):
        crc = zlib.crc32(bank.theta_raw(k).astype("<i4").tobytes()
                         + bank.w_raw(k).astype("<i4").tobytes())  # fmt: skip
        assert s["learners"][k]["weights_crc"] == crc, f"thesis demon {k}"
    # status groups the demons, each group sorted by progress.
    groups = s["horde"]["groups"]
    assert [g["demons"] for g in groups] == [46, 46, 36, 36, 36]
    assert all(s["learners"][k]["steps"] == DECISIONS for k in range(200))
    deltas = [s["learners"][k]["recent_abs_delta"] for k in groups[2]["order"]]
    assert deltas == sorted(deltas)

    # A prediction demon's weights read back at their own size (2 × 2,050), as its CRC says.
    from critter.robot import Robot
    from critter.settings import resolve
    from critter_protocol.messages import WeightVector

    settings = resolve(cli.env["CRITTER_LINK"], Path(cli.env["CRITTER_KEY"]), None)
    with Robot.connect(settings) as robot:
        theta = robot.read_weights(150, WeightVector.Theta)
        w = robot.read_weights(150, WeightVector.W)
        assert len(theta) == len(w) == 2050
        words = np.array(theta + w, dtype="<i4").tobytes()
        assert zlib.crc32(words) == robot.learner_status(150).weights_crc

    # A weights file holds a bank of one size: for a horde, `bank check` is the comparison.
    refused = cli("weights", "pull", str(work / "horde.npz"), code=2).stderr
    assert "critter bank check" in refused and refused.count("\n") == 1

    # The horde's own replay scores the predictions against the log's returns.
    rep = cli("replay", str(log), "--report", str(work / "report"), "--json")
    assert len(rep["prediction"]) == 108 and len(rep["control"]) == 92
    assert (work / "report" / "curves.png").is_file()

    # The robot learns on: the log pulled before is not its whole run, and `bank check` says
    # so, where it reported every demon's weights as differing.
    cli("learn", "--decisions", "20", "--timeout", "120", "--json")
    short = cli("bank", "check", str(log), code=2).stderr
    assert f"holds {DECISIONS} learned decisions" in short and "pull it again" in short, short
    assert short.strip().splitlines()[-1].startswith("error: "), short


def test_a_prediction_demon_cannot_be_evaluated(session) -> None:
    cli, _work = session
    refused = cli("trial", "--learner", "150", "--trials", "1", "--orient", "manual", code=2)
    assert "prediction demon" in refused.stderr and refused.stderr.count("\n") == 1
    # A minimizing control demon is evaluated, its reward recomputed from the step log.
    out = cli("trial", "--learner", "60", "--trials", "1", "--orientations", "1", "--steps",
              "20", "--orient", "sim", "--sim-control", SIM["control"], "--json")  # fmt: skip
    assert out["results"][0]["reward_sensor"].startswith("minimize ")
    assert out["results"][0]["evaluations"][0]["avg_return"] is not None
    # A control demon by the name `bank show` prints: MagX alone is its maximizing demon.
    out = cli("trial", "--learner", "minimize MagX", "--trials", "1", "--orientations", "1",
              "--steps", "10", "--orient", "sim", "--sim-control", SIM["control"],
              "--json")  # fmt: skip
    assert [r["reward_sensor"] for r in out["results"]] == ["minimize MagX"]
    for bad, says in (("-1", "learners 0..199"), ("sideways MagX", "control demon's name")):
        refused = cli("trial", "--learner", bad, "--orient", "manual", code=2).stderr
        assert says in refused and refused.count("\n") == 1, refused


def test_the_mavlink_bridge_shows_a_horde(session) -> None:
    """`critter mavlink` on a horde firmware ended at its first telemetry (it read a reward
    sensor per thesis learner, and a horde has none). It shows every demon's |δ| and each
    control demon's reward (1 − the reading for a minimizing one), and its parameter table is
    the robot-wide parameters: the demons are set by `bank set`."""
    import os
    import socket
    import subprocess
    import sys
    import time

    from pymavlink import mavutil

    cli, _work = session
    if cli("status", "--once", "--json")["learners"] != 200:  # run alone: the boot horde
        cli("bank", "set", str(HORDE), "--json")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    critter = str(Path(sys.executable).parent / "critter")
    bridge = subprocess.Popen(
        [critter, "mavlink", "--out", f"udp:127.0.0.1:{port}", "--period", "0.3",
         "--seconds", "60"],
        env={**os.environ, **cli.env}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=30) is not None
        values: dict[str, float] = {}
        deadline = time.monotonic() + 20
        want = {"L0_REW", "L60_REW", "L150_DELTA", "L199_DELTA"}
        while not want <= set(values) and time.monotonic() < deadline:
            m = gcs.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=1)
            if m is not None:
                values[m.name] = m.value
        assert want <= set(values), (sorted(values), bridge.poll())
        assert not any(n.startswith("L150_REW") for n in values)  # a prediction demon
        assert 0.0 <= values["L60_REW"] <= 1.0
        gcs.mav.param_request_list_send(1, 1)
        names = set()
        deadline = time.monotonic() + 10
        while len(names) < 2 and time.monotonic() < deadline:
            m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=1)
            if m is not None:
                names.add(m.param_id)
                assert m.param_count == 2, m
        assert names == {"TELEM_PERIOD", "SAFETY_MS"}, names
        gcs.mav.param_request_read_send(1, 1, b"L150_GAMMA", -1)
        time.sleep(1.0)
        assert bridge.poll() is None, bridge.communicate()
    finally:
        bridge.terminate()
        bridge.wait(timeout=10)
        gcs.close()


def test_the_qemu_horde_image_learns_what_its_log_replays(qemu_horde_image, harness, tmp_path):
    """The same on the emulated Cortex-M4F: the 200 demons in PSRAM, learned on board."""
    proc, host_port, bus_port = harness.start_qemu(qemu_horde_image)
    sim = harness.start_sim(bus_port)
    try:
        harness.wait_serving(host_port)
        cli = Cli(env_for(host_port, harness, tmp_path))
        cli("idle")
        before = cli("bank", "show", "--json")
        assert before["capacity"] == [92, 108] and before["control"] == 8
        done = cli("bank", "set", str(HORDE), "--json", schema="bank_set")
        assert done["config_hash"] != before["config_hash"]
        cli("calibrate", "--out", str(tmp_path / "ranges.toml"), "--json")
        learned = cli("learn", "--decisions", "300", "--timeout", "300", "--json")
        assert learned["decisions"] == 300
        log = tmp_path / "qemu-horde.parquet"
        cli("logs", "pull", str(log), "--json")
        checked = cli("bank", "check", str(log), "--json", schema="bank_check")
        assert checked["all_identical"] and checked["demons"] == 200, checked["differ"][:3]
    finally:
        harness.stop_process(sim)
        harness.stop_process(proc)
