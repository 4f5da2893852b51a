"""The `critter` command line against the native firmware and the simulator in lockstep, through
its own entry points (Typer's CliRunner, and a subprocess for Ctrl-C): calibrate, learn 2,000
decisions, trial a learner with --orient sim, pull the log, replay it bit for bit against
`weights pull`; resume a cut pull; SIGINT during learn; every --json against its schema.

One firmware + simulator session serves the whole module (CI time is tight), so the tests run
in file order and build on each other's state.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from critter.cli import app
from critter.logs import METADATA_KEY

pytestmark = [pytest.mark.hil, pytest.mark.slow]

SCHEMAS = Path(__file__).resolve().parents[2] / "host" / "src" / "critter" / "schemas"
DECISIONS = 2_000
GROUPS = ("keys", "params", "weights", "logs")


def schema(name: str) -> dict:
    return json.loads((SCHEMAS / f"{name}.json").read_text())


class Cli:
    """`critter ...` in process, with the robot's link and key in the environment."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.runner = CliRunner()

    def __call__(self, *args: str, schema_name: str | None = None, code: int = 0):
        result = self.runner.invoke(app, list(args), env=self.env)
        assert result.exit_code == code, (args, result.output)
        if code == 0 and "--json" in args:
            out = json.loads(result.stdout)
            name = f"{args[0]}_{args[1]}" if args[0] in GROUPS else args[0]
            jsonschema.validate(out, schema(schema_name or name))
            return out
        return result


# The session's simulator process and bus port, for the test that restarts its world in real time.
SIM: dict = {}


@pytest.fixture(scope="module")
def session(native_binary, harness, tmp_path_factory):
    """Native firmware + simulator (with its control channel), shared by the module."""
    proc, host_port, bus_port = harness.start_native(native_binary)
    control_port = harness.free_port()
    SIM["bus_port"] = bus_port
    SIM["process"] = harness.start_sim(bus_port, control_port=control_port)
    work = tmp_path_factory.mktemp("cli")
    env = {
        "CRITTER_LINK": f"tcp://127.0.0.1:{host_port}",
        "CRITTER_KEY": str(harness.key_file),
        "CRITTER_RUNS": str(work / "runs"),
    }
    try:
        harness.connect(control_port).close()  # the simulator is up
        yield Cli(env), work, control_port, env
    finally:
        harness.stop_process(SIM.pop("process"))
        harness.stop_process(proc)


def sim_state(control_port: int) -> dict:
    import socket

    with socket.create_connection(("127.0.0.1", control_port), timeout=5) as s:
        f = s.makefile("rw")
        f.write('{"op": "state"}\n')
        f.flush()
        return json.loads(f.readline())["state"]


def test_status_params_and_bad_input(session) -> None:
    cli, _work, _port, _env = session
    s = cli("status", "--once", "--json", schema_name="status")
    assert len(s["learners"]) == 8 and s["firmware"]["config_hash"] > 0
    got = cli("params", "get", "learner.3.gamma", "learner.3.reward_sensor", "--json")
    assert got["parameters"] == {"learner.3.gamma": 0.98, "learner.3.reward_sensor": "IrDistance2"}
    every = cli("params", "get", "--json")["parameters"]
    assert len(every) == 8 * 7 + 4 + 46
    silence = every["bus_silence"]
    cli("params", "set", "bus_silence=250", "safety_timeout=800", "--json")
    assert cli("params", "get", "bus_silence", "safety_timeout", "--json")["parameters"] == {
        "bus_silence": 250,
        "safety_timeout": 800,
    }
    cli("params", "set", f"bus_silence={silence}", f"safety_timeout={every['safety_timeout']}")
    cli("params", "set", "telemetry_period=4", "--json")
    assert cli("params", "get", "telemetry_period", "--json")["parameters"] == {
        "telemetry_period": 4
    }
    cli("params", "set", "telemetry_period=2", "--json")
    # Bad input: exit 2 with one line naming the fix, the robot untouched.
    bad = cli("params", "get", "learner.8.gamma", code=2)
    assert bad.stderr.startswith("error: learner.8.gamma: the robot has learners 0..7")
    assert cli("trial", "--learner", "Nose", "--orient", "manual", code=2).stderr.count("\n") == 1
    # All or nothing: a bad second value leaves the first learner's λ as it was.
    lam = cli("params", "get", "learner.2.lambda", "--json")["parameters"]["learner.2.lambda"]
    bad = cli("params", "set", "learner.2.lambda=0.3", "learner.3.lambda=abc", code=2)
    assert "learner.3.lambda: 'abc' is not a number" in bad.stderr
    assert cli("params", "get", "learner.2.lambda", "--json")["parameters"] == {
        "learner.2.lambda": lam
    }
    cli("idle", "--json")


def test_calibrate_learn_pull_log_and_replay_bit_exact(session) -> None:
    cli, work, _port, _env = session
    cal = cli("calibrate", "--out", str(work / "ranges.toml"), "--json")
    assert cal["ranges"]["MagX"][1] - cal["ranges"]["MagX"][0] > 100
    assert (work / "ranges.toml").is_file()
    # The saved ranges upload back unchanged.
    up = cli("calibrate", "--upload", str(work / "ranges.toml"), "--json")
    assert up["ranges"] == cal["ranges"]

    learned = cli("learn", "--decisions", str(DECISIONS), "--timeout", "300", "--json")
    # Counted by the firmware (Mode::LearnFor), which stops in Idle at exactly N.
    assert learned["decisions"] == DECISIONS, learned
    assert all(ls["decisions"] == learned["decisions"] for ls in learned["learners"])
    assert learned["mode"] == "Idle"

    listed = cli("logs", "list", "--json")["logs"]
    assert listed[0]["end"] > 0
    log = work / "log.parquet"
    pulled = cli("logs", "pull", str(log), "--json")
    table = pq.read_table(log)
    assert table.num_rows == pulled["records"] >= DECISIONS
    assert {"tick", "action", "behaviour_prob", "MagX", "IrDistance2", "WheelSpeed0"} <= set(
        table.column_names
    )
    assert int(table.column("learned").to_numpy().sum()) == learned["decisions"]
    csv = cli("logs", "pull", str(work / "log.csv"), "--format", "csv", "--json")
    assert csv["records"] == pulled["records"]
    mcap = cli("logs", "pull", str(work / "log.mcap"), "--format", "mcap", "--json")
    assert mcap["records"] == pulled["records"] and mcap["format"] == "mcap"
    # OUT is replaced by the same log pulled again, not by another experiment's, nor is a file
    # of another kind written over (--force replaces either).
    assert cli("logs", "pull", str(log), "--json")["records"] == pulled["records"]
    notes = work / "notes.parquet"
    notes.write_text("not a log")
    refused = cli("logs", "pull", str(notes), code=2)
    assert refused.stderr.count("\n") == 1 and "is not a critter log" in refused.stderr
    assert notes.read_text() == "not a log"
    older = work / "older.parquet"
    meta = json.loads(table.schema.metadata[METADATA_KEY])
    pq.write_table(
        table.replace_schema_metadata(
            {METADATA_KEY: json.dumps({**meta, "epoch": meta["epoch"] ^ 1})}
        ),
        older,
    )
    refused = cli("logs", "pull", str(older), code=2)
    assert "holds the log of another experiment" in refused.stderr and "--force" in refused.stderr
    assert pq.read_table(older).num_rows == table.num_rows
    assert cli("logs", "pull", str(older), "--force", "--json")["epoch"] == meta["epoch"]
    refused = cli("logs", "pull", str(work), code=2)
    assert f"OUT {work} is a directory" in refused.stderr

    weights = cli("weights", "pull", str(work / "robot.npz"), "--json")
    assert weights["decisions"] == learned["learners"][0]["steps"]
    out = work / "replay.npz"
    replayed = cli(
        "replay", str(log), "--out", str(out), "--compare", str(work / "robot.npz"),
        "--checkpoints", "500,1000", "--json",
    )  # fmt: skip
    assert replayed["compare"]["identical"], replayed["compare"]
    assert replayed["decisions"] == learned["decisions"]
    assert [c["decisions"] for c in replayed["checkpoints"]] == [500, 1000]
    # The CSV log replays to the same weights.
    from_csv = cli("replay", str(work / "log.csv"), "--out", str(work / "csv.npz"),
                   "--compare", str(work / "robot.npz"), "--json")  # fmt: skip
    assert from_csv["compare"]["identical"]
    # And so does the MCAP log.
    from_mcap = cli("replay", str(work / "log.mcap"), "--out", str(work / "mcap.npz"),
                    "--compare", str(work / "robot.npz"), "--json")  # fmt: skip
    assert from_mcap["compare"]["identical"]
    f64 = cli("replay", str(log), "--scalar", "f64", "--out", str(work / "f64.npz"), "--json")
    assert f64["decisions"] == learned["decisions"]
    # New demons from the same log (--bank): one the robot never ran, and in learner 1's place
    # (so with its rounding seed) the robot's learner 1 again, learned to its weights bit for bit.
    bank = work / "bank.toml"
    bank.write_text(
        'format = "critter-bank"\nversion = 1\n'
        '[[learner]]\nreward_sensor = "Light0"\ngamma = 0.9\nlambda = 0.2\n'
        '[[learner]]\nbase = 1\nreward_sensor = "MagX"\n'
    )
    demons = cli("replay", str(log), "--bank", str(bank), "--out", str(work / "demons.npz"),
                 "--json")  # fmt: skip
    assert demons["bank"] == str(bank) and demons["decisions"] == learned["decisions"]
    assert [d["reward_sensor"] for d in demons["learners"]] == ["Light0", "MagX"]
    assert demons["learners"][0]["gamma"] == 0.9
    from critter.weights import Weights

    robot_w, demon_w = Weights.load(work / "robot.npz"), Weights.load(work / "demons.npz")
    assert (demon_w.theta[1] == robot_w.theta[1]).all() and (demon_w.w[1] == robot_w.w[1]).all()
    assert demon_w.theta[0].any() and not (demon_w.theta[0] == robot_w.theta).all(axis=1).any()
    refused = cli("replay", str(log), "--bank", str(bank), "--compare", str(work / "robot.npz"),
                  code=2)  # fmt: skip
    assert refused.stderr.count("\n") == 1 and "leave out --bank" in refused.stderr
    # Weights go back to the robot (Idle, same experiment) and read back the same.
    cli("weights", "push", str(work / "robot.npz"), "--json")
    # A weights file of another experiment (other ranges) is refused, naming why.
    other = Weights.load(work / "robot.npz")
    ranges = list(other.experiment.ranges)
    ranges[13] = (ranges[13][0], ranges[13][1] + 1)
    other.experiment = dataclasses.replace(other.experiment, ranges=tuple(ranges))
    other.save(work / "other.npz")
    refused = cli("weights", "push", str(work / "other.npz"), code=2)
    assert "another experiment" in refused.stderr
    again = cli("weights", "pull", str(work / "again.npz"), "--json")
    assert again["weights_crc"] == weights["weights_crc"]


def test_every_run_wrote_a_run_directory(session) -> None:
    """learn, calibrate, logs pull, weights pull and replay each left runs/<time>-<command>/ with
    run.json (command line, firmware identity, result, files with SHA-256) and output copies."""
    import hashlib

    _cli, work, _port, _env = session
    runs = {}
    for d in sorted((work / "runs").iterdir()):
        runs.setdefault(json.loads((d / "run.json").read_text())["command"], []).append(d)
    assert {"calibrate", "learn", "logs pull", "weights pull", "replay"} <= set(runs), runs
    learn = json.loads((runs["learn"][0] / "run.json").read_text())
    assert learn["exit_code"] == 0 and learn["result"]["decisions"] == DECISIONS
    assert learn["robot"]["config_hash"] > 0 and learn["robot"]["firmware_version"]
    replay = json.loads((runs["replay"][0] / "run.json").read_text())
    roles = {Path(f["path"]).name: f for f in replay["files"]}
    assert roles["log.parquet"]["role"] == "input" and roles["replay.npz"]["role"] == "output"
    copy = runs["replay"][0] / roles["replay.npz"]["copy"]
    assert hashlib.sha256(copy.read_bytes()).hexdigest() == roles["replay.npz"]["sha256"]
    # Five replays ran; the one refused before it started (--bank with --compare) left none.
    assert len(runs["replay"]) == 5
    assert all(json.loads((d / "run.json").read_text())["exit_code"] == 0 for d in runs["replay"])


def test_a_lossy_link_pulls_the_same_log(session) -> None:
    """Through a relay that cuts the stream into 1-64-byte chunks, drops 2% and corrupts 1% of
    them and cuts the connection for 2 s once, the pull gives the same bytes: lost commands and
    answers are sent again (re-signed), and the cut link is reopened. (About one exchange in
    seven loses a chunk; each waits out the answer timeout, so the rate sets the test's time:
    at 5% it took 5 minutes of CI.)"""
    _cli, work, _port, env = session
    from critter.fault_proxy import FaultProxy

    host_port = int(env["CRITTER_LINK"].rsplit(":", 1)[1])
    proxy = FaultProxy(
        ("127.0.0.1", host_port), seed=7, drop=0.02, corrupt=0.01, cut_after_bytes=15_000
    ).start()
    # A short wait for each answer keeps the test quick; 0.15 s ran out nine times in a row once
    # on a loaded 2-core CI machine (a query gives up after nine tries), so 0.3 s.
    lossy = Cli({**env, "CRITTER_LINK": f"tcp://127.0.0.1:{proxy.port}", "CRITTER_TIMEOUT": "0.3"})
    try:
        pulled = lossy("logs", "pull", str(work / "lossy.parquet"), "--json")
    finally:
        proxy.stop()
    # Many losses, not a lucky few: each one is a command or an answer sent again.
    assert proxy.counts.dropped > 100 and proxy.counts.corrupted > 50 and proxy.counts.cuts == 1
    assert proxy.counts.connections >= 2, "the cut connection was reopened"
    assert pulled["resumed_from"] == 0
    assert (work / "lossy.parquet").read_bytes() == (work / "log.parquet").read_bytes()


def test_a_cut_pull_resumes_to_the_same_file_and_refuses_a_new_epoch(session) -> None:
    cli, work, _port, env = session
    from critter import logs
    from critter.robot import Robot
    from critter.settings import resolve

    out = work / "cut.parquet"

    def cut(done: int, total: int) -> None:
        if done >= total // 2:
            raise KeyboardInterrupt

    settings = resolve(env["CRITTER_LINK"], Path(env["CRITTER_KEY"]), None)
    with Robot.connect(settings) as robot, pytest.raises(KeyboardInterrupt):
        logs.pull(robot, out, progress=cut)
    partial = out.with_name(out.name + ".partial")
    cut_at = partial.stat().st_size
    assert cut_at > 0 and not out.exists()
    resumed = cli("logs", "pull", str(out), "--json")
    assert resumed["resumed_from"] == cut_at
    assert out.read_bytes() == (work / "log.parquet").read_bytes(), "byte-identical"
    assert not partial.exists()
    # A partial file of another epoch is refused, and kept.
    partial.write_bytes(b"\0" * 512)
    meta = out.with_name(out.name + ".partial.json")
    meta.write_text(json.dumps({"epoch": 999, "start": 0, "experiment": {}}))
    refused = cli("logs", "pull", str(out), code=2)
    assert "epoch 999" in refused.stderr and "delete" in refused.stderr
    assert partial.exists()
    # A partial of this very epoch and experiment that the robot's log does not begin with
    # (what a restarted robot's new log of the same epoch number looks like): refused, kept.
    _table, pulled = logs.read(out)
    same = {"epoch": pulled["epoch"], "start": 0, "experiment": pulled["experiment"]}
    meta.write_text(json.dumps(same))
    for wrong in (b"\x55" * 512, b"\x55" * (len(out.read_bytes()) * 64)):
        partial.write_bytes(wrong)
        refused = cli("logs", "pull", str(out), code=2)
        assert "not the one" in refused.stderr and "restarted" in refused.stderr, refused.stderr
        assert partial.read_bytes() == wrong
    # A resume record that does not read is named, with what to delete, and kept.
    for damaged in ("{not json", "[1, 2]", '{"epoch": 1}'):
        meta.write_text(damaged)
        refused = cli("logs", "pull", str(out), code=2)
        assert "is damaged" in refused.stderr and "delete it" in refused.stderr, refused.stderr
        assert meta.read_text() == damaged
    partial.unlink()
    meta.unlink()


def test_trial_one_learner_with_orient_sim(session) -> None:
    cli, work, control_port, _env = session
    plot = work / "trial.png"
    # Every checkpoint is read before the first is evaluated: a bad last one fails at once.
    (work / "empty.npz").write_bytes(b"")
    bad = cli(
        "trial", "--learner", "MagX", "--orient", "sim", "--sim-control",
        f"127.0.0.1:{control_port}", "--weights", str(work / "replay-500.npz"),
        "--weights", str(work / "empty.npz"), code=2,
    )  # fmt: skip
    assert bad.stderr.startswith("error: ") and "is not a critter weights file" in bad.stderr
    assert bad.stderr.count("\n") == 1
    own = cli("weights", "pull", str(work / "before-trial.npz"), "--json")["weights_crc"]
    rec = cli(
        "trial", "--learner", "MagX", "--steps", "30", "--orientations", "3", "--trials", "2",
        "--orient", "sim", "--sim-control", f"127.0.0.1:{control_port}",
        "--weights", str(work / "robot.npz"), "--weights", str(work / "replay-500.npz"),
        "--plot", str(plot), "--json",
    )  # fmt: skip
    second, first = rec["results"]
    # The checkpoints were pushed in turn; the robot's own weights are back.
    assert cli("weights", "pull", str(work / "after-trial.npz"), "--json")["weights_crc"] == own
    assert first["decisions"] == 500 and second["decisions"] >= DECISIONS
    for r in rec["results"]:
        assert r["learner"] == 1 and len(r["evaluations"]) == 6
        assert {e["steps"] for e in r["evaluations"]} == {30}
        assert r["avg_reward"]["ci95"][0] <= r["avg_reward"]["mean"] <= r["avg_reward"]["ci95"][1]
        # Mean over t of the truncated return of rewards in [0, 1] lies in [0, 1/(1−γ)].
        assert all(0 <= e["avg_return"] <= 50 for e in r["evaluations"])
    headings = {round(e["heading_deg"]) for e in rec["results"][0]["evaluations"]}
    assert headings == {0, 120, 240}
    assert plot.stat().st_size > 1000


def test_sigint_during_learn_leaves_the_robot_idle_with_wheels_stopped(session) -> None:
    cli, _work, control_port, env = session
    critter = shutil.which("critter") or str(Path(sys.executable).parent / "critter")
    proc = subprocess.Popen(
        [critter, "learn", "--decisions", "1000000"],
        env={**os.environ, **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not any(abs(m["setpoint"]) > 0 for m in sim_state(control_port)["motors"]):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the robot never moved"
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted: the robot is Idle with the wheels stopped" in err
    # The simulator's ground truth: every motor's set point is 0.
    time.sleep(0.3)
    assert all(m["setpoint"] == 0 for m in sim_state(control_port)["motors"])
    s = cli("status", "--once", "--json", schema_name="status")
    assert s["mode"] in ("Idle", "Stopped"), s  # Stopped: link silence after the CLI exited
    assert all(ls["steps"] > 0 for ls in s["learners"])


def test_mavlink_bridge_is_seen_by_a_ground_station_and_sets_parameters(session) -> None:
    cli, _work, _port, env = session
    import socket

    from pymavlink import mavutil

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    critter = shutil.which("critter") or str(Path(sys.executable).parent / "critter")
    firmware = cli("status", "--once", "--json", schema_name="status")["firmware"]
    bridge = subprocess.Popen(
        [critter, "mavlink", "--out", f"udp:127.0.0.1:{port}", "--allow-param-set",
         "--period", "0.3", "--seconds", "60"],
        env={**os.environ, **env}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None, "no HEARTBEAT from the bridge"
        assert hb.type == mavutil.mavlink.MAV_TYPE_GROUND_ROVER
        # The firmware's build identity (HelloAck): version and configuration hash.
        gcs.mav.command_long_send(
            1, 1, mavutil.mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ident = gcs.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=30)
        assert ident is not None and ident.uid == firmware["config_hash"]
        v = ident.flight_sw_version
        assert f"{v >> 24}.{(v >> 16) & 255}.{(v >> 8) & 255}" == firmware["version"]
        names = set()
        deadline = time.monotonic() + 10
        while not {"L1_DELTA", "L1_REW"} <= names and time.monotonic() < deadline:
            m = gcs.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=1)
            if m is not None:
                names.add(m.name)
        assert {"L1_DELTA", "L1_REW"} <= names, names

        def param(name: str, timeout: float = 10):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=1)
                if m is not None and m.param_id == name:
                    return m
            bridge.terminate()
            raise AssertionError(f"no PARAM_VALUE {name}; bridge: {bridge.communicate()}")

        gcs.mav.param_request_read_send(1, 1, b"L1_GAMMA", -1)
        assert param("L1_GAMMA").param_value == pytest.approx(0.98, abs=1e-6)
        gcs.mav.param_set_send(1, 1, b"TELEM_PERIOD", 3.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        assert param("TELEM_PERIOD").param_value == 3.0
        # A NaN is refused with a STATUSTEXT, and the bridge goes on.
        gcs.mav.param_request_read_send(1, 1, b"SAFETY_MS", -1)
        safety = param("SAFETY_MS").param_value
        gcs.mav.param_set_send(
            1, 1, b"SAFETY_MS", float("nan"), mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        )
        assert param("SAFETY_MS").param_value == safety
        # A PARAM_SET from another socket than --out's (a host the bridge was not pointed at)
        # never reaches it: the bridge's socket is connected to --out.
        encoder = mavutil.mavlink.MAVLink(None, srcSystem=254)
        packet = encoder.param_set_encode(
            1, 1, b"TELEM_PERIOD", 9.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        ).pack(encoder)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            (bridge_address,) = gcs.clients  # the one sender the ground station heard
            stranger.sendto(packet, bridge_address)
        time.sleep(0.5)
        gcs.mav.param_request_read_send(1, 1, b"TELEM_PERIOD", -1)
        assert param("TELEM_PERIOD").param_value == 3.0
        # A packet cut short costs only its own datagram: the request in the next one is
        # answered (one parser across datagrams lost about ten messages after it).
        gcs.write(bytes(packet)[:9])
        gcs.mav.param_request_read_send(1, 1, b"SAFETY_MS", -1)
        assert param("SAFETY_MS").param_value == safety
        ml = mavutil.mavlink

        def ack(command: int):
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                m = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=1)
                if m is not None and m.command == command:
                    return m
            raise AssertionError(f"no COMMAND_ACK for command {command}")

        # Every command gets its COMMAND_ACK: accepted for what the bridge answers, unsupported
        # for the rest (it sent none, so a ground station retried and timed out).
        gcs.mav.command_long_send(1, 1, ml.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert ack(ml.MAV_CMD_COMPONENT_ARM_DISARM).result == ml.MAV_RESULT_UNSUPPORTED
        # MAV_CMD_REQUEST_MESSAGE answers with the message asked for, or refuses it.
        gcs.mav.command_long_send(1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0, 30, 0, 0, 0, 0, 0, 0)
        assert ack(ml.MAV_CMD_REQUEST_MESSAGE).result == ml.MAV_RESULT_UNSUPPORTED
        gcs.mav.command_long_send(
            1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0, 0, 0, 0, 0, 0,
        )  # fmt: skip
        assert ack(ml.MAV_CMD_REQUEST_MESSAGE).result == ml.MAV_RESULT_ACCEPTED
        ident = gcs.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=10)
        assert ident is not None and ident.uid == firmware["config_hash"]
        # A PARAM_SET addressed to another vehicle (system 42) or component leaves this robot
        # alone; one to the broadcast system is this robot's.
        gcs.mav.param_set_send(42, 7, b"TELEM_PERIOD", 9.0, ml.MAV_PARAM_TYPE_REAL32)
        gcs.mav.param_set_send(1, 7, b"TELEM_PERIOD", 9.0, ml.MAV_PARAM_TYPE_REAL32)
        time.sleep(0.5)
        gcs.mav.param_request_read_send(1, 1, b"TELEM_PERIOD", -1)
        assert param("TELEM_PERIOD").param_value == 3.0
        gcs.mav.param_set_send(0, 0, b"TELEM_PERIOD", 4.0, ml.MAV_PARAM_TYPE_REAL32)
        assert param("TELEM_PERIOD").param_value == 4.0
        gcs.mav.param_set_send(1, 1, b"TELEM_PERIOD", 3.0, ml.MAV_PARAM_TYPE_REAL32)
        assert param("TELEM_PERIOD").param_value == 3.0
        # A choice or a count that is not a whole number is refused, not rounded (L1_ALGO 0.4
        # became gq, a new experiment); the refusal, longer than one STATUSTEXT, comes whole
        # in chunks of one id.
        gcs.mav.param_request_read_send(1, 1, b"L1_ALGO", -1)
        algo = param("L1_ALGO").param_value
        gcs.mav.param_set_send(1, 1, b"L1_ALGO", 0.4, ml.MAV_PARAM_TYPE_REAL32)
        assert param("L1_ALGO").param_value == algo
        gcs.mav.param_set_send(1, 1, b"L1_GAMMA", 1.5, ml.MAV_PARAM_TYPE_REAL32)
        chunks: dict[int, list] = {}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=1)
            if m is not None and m.id:
                chunks.setdefault(m.id, []).append(m)
                if len(m.text.encode()) < 50:
                    break
        whole = ["".join(c.text for c in sorted(cs, key=lambda c: c.chunk_seq))
                 for cs in chunks.values()]  # fmt: skip
        assert any(t.startswith("L1_GAMMA refused:") and "1.5" in t and len(t) > 50
                   for t in whole), whole  # fmt: skip
        assert param("L1_GAMMA").param_value == pytest.approx(0.98, abs=1e-6)
        # Idle: STANDBY (it said ACTIVE whatever the mode); the battery is not measured.
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.system_status == ml.MAV_STATE_STANDBY, hb
        sys_status = gcs.recv_match(type="SYS_STATUS", blocking=True, timeout=10)
        assert sys_status is not None and sys_status.voltage_battery == 0xFFFF, sys_status
        assert bridge.poll() is None, bridge.communicate()
    finally:
        bridge.terminate()
        bridge.wait(timeout=10)
        gcs.close()
    # What the ground station set is what the robot holds.
    got = cli("params", "get", "telemetry_period", "--json")["parameters"]
    assert got == {"telemetry_period": 3}
    cli("params", "set", "telemetry_period=2", "--json")
    # Without --allow-param-set a PARAM_SET is refused with a STATUSTEXT, and the robot keeps
    # its value (echoed in PARAM_VALUE).
    bridge = subprocess.Popen(
        [critter, "mavlink", "--out", f"udp:127.0.0.1:{port}", "--period", "0.3",
         "--seconds", "60"],
        env={**os.environ, **env}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    try:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=30) is not None
        gcs.mav.param_set_send(1, 1, b"TELEM_PERIOD", 7.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        texts = []
        deadline = time.monotonic() + 10
        while not any("refused" in t for t in texts) and time.monotonic() < deadline:
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=1)
            if m is not None:
                texts.append(m.text)
        assert "TELEM_PERIOD refused: needs --allow-param-set" in texts, texts
        assert param("TELEM_PERIOD").param_value == 2.0
    finally:
        bridge.terminate()
        bridge.wait(timeout=10)
        gcs.close()


def test_a_second_host_is_told_the_link_is_busy(session) -> None:
    """The firmware takes one host connection and closes a second with Error(LinkBusy): the CLI
    says so in one line while another connection holds the robot, and connects after it ends."""
    cli, _work, _port, env = session
    from critter.robot import Robot
    from critter.settings import resolve

    settings = resolve(env["CRITTER_LINK"], Path(env["CRITTER_KEY"]), None)
    with Robot.connect(settings) as holder:
        busy = cli("status", "--once", code=2)
        holder.status()  # the first connection keeps working (CritterError otherwise)
    assert "already has a host connection" in busy.stderr and busy.stderr.count("\n") == 1
    deadline = time.monotonic() + 5
    while cli.runner.invoke(app, ["status", "--once"], env=cli.env).exit_code != 0:
        assert time.monotonic() < deadline, "the robot never took a new connection"
        time.sleep(0.2)


def test_orient_spin_reaches_headings_the_simulator_confirms(session, harness) -> None:
    """critter.orient turns the robot by its own MagX and IrDistance2; the simulator's ground
    truth (read by the test only) shows the headings 120° apart as asked, and repeatable. The
    world runs in real time, as a robot does: the spin's stops close through the host (last in
    the module, since it replaces the session's lockstep world)."""
    _cli, _work, control_port, env = session
    from critter.orient import TOLERANCE_DEG, Spinner
    from critter.robot import Robot
    from critter.settings import resolve

    settings = resolve(env["CRITTER_LINK"], Path(env["CRITTER_KEY"]), None)
    truth = {}
    with Robot.connect(settings) as robot:
        SIM["process"] = harness.restart_sim(
            SIM["process"], SIM["bus_port"], robot, control_port=control_port, lockstep=False
        )
        spinner = Spinner(robot)
        spinner.survey()
        for heading in (0, 120, 240, 0):
            reached = spinner.orient(heading)
            assert abs(reached.error_deg) <= TOLERANCE_DEG, reached
            truth.setdefault(heading, []).append(sim_state(control_port)["heading_deg"])
        spinner.close()
        robot.stop_to_idle()

    def apart(a: float, b: float) -> float:
        return (b - a) % 360

    # Each end of a pair may miss by the tolerance.
    bound = 2 * TOLERANCE_DEG
    north = truth[0][0]
    assert abs(apart(north, truth[120][0]) - 120) <= bound, truth
    assert abs(apart(north, truth[240][0]) - 240) <= bound, truth
    assert min(apart(north, truth[0][1]), apart(truth[0][1], north)) <= bound, truth


def test_learn_on_a_robot_whose_bus_is_silent_stops_after_the_stall_time(
    native_binary, harness, tmp_path
) -> None:
    """A firmware with no simulator on its robot bus: learn puts it in Idle after --stall
    seconds without a learned decision and names the bus, where it waited for ever; calibrate
    after --stall seconds of a still tick."""
    proc, host_port, _bus = harness.start_native(native_binary)
    try:
        cli = Cli({"CRITTER_LINK": f"tcp://127.0.0.1:{host_port}",
                   "CRITTER_KEY": str(harness.key_file), "CRITTER_RUNS": "off"})  # fmt: skip
        t0 = time.monotonic()
        stalled = cli("learn", "--decisions", "10", "--stall", "2", code=2).stderr
        assert time.monotonic() - t0 < 30
        assert "no decision learned for 2 s" in stalled and "bus_timeout" in stalled, stalled
        # ("it is Idle now" is said only once stop_to_idle has seen Idle)
        assert "after 0 of 10" in stalled and "it is Idle now" in stalled
        # calibrate too stops once the tick stands still, where it waited out its 120 s and
        # left the robot calibrating
        t0 = time.monotonic()
        out = tmp_path / "ranges.toml"
        stalled = cli("calibrate", "--out", str(out), "--stall", "2", code=2).stderr
        assert time.monotonic() - t0 < 30
        assert "tick stood at" in stalled and "bus_timeout" in stalled, stalled
        assert stalled.rstrip().endswith("The robot is Idle now."), stalled
        assert not out.exists()
    finally:
        harness.stop_process(proc)
