"""`critter serve` against the native firmware and the simulator in lockstep: two clients at once
(a learn and status reads), telemetry to both, the step log pulled while the robot learns, a
client that dies mid-learn gets the robot stopped, and a robot restart under serve loses nothing
already pulled.

One firmware + simulator + serve session serves the module; the tests run in file order.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import jsonschema
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from critter.cli import app
from critter.serve import ServedRobot
from critter.steplog import CHUNK_BYTES, Flag, parse_chunks
from critter_protocol.messages import Mode

pytestmark = [pytest.mark.hil, pytest.mark.slow]

SCHEMAS = Path(__file__).resolve().parents[2] / "host" / "src" / "critter" / "schemas"
CRITTER = shutil.which("critter") or str(Path(sys.executable).parent / "critter")
# Long enough for a watcher that polls `critter status --once` (a process start each) to see the
# robot learn several times, however fast the lockstep world runs.
DECISIONS = 3000


def schema(name: str) -> dict:
    return json.loads((SCHEMAS / f"{name}.json").read_text())


def start_native_on(binary: Path, key: Path, host_port: int) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(
        [str(binary), "--host-port", str(host_port), "--bus-port", "0", "--key-file", str(key)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    ports = dict(p.split("=") for p in proc.stdout.readline().split() if "=" in p)
    return proc, int(ports["bus"])


def wait_until(done, timeout: float, what: str, period: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        got = done()
        if got:
            return got
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(period)


@pytest.fixture(scope="module")
def served(native_binary, harness):
    # A short directory: a Unix socket's path is limited to about 100 bytes.
    work = Path(tempfile.mkdtemp(prefix="serve"))
    sock = work / "runs" / "serve.sock"
    proc, host_port, bus_port = harness.start_native(native_binary)
    sim = harness.start_sim(bus_port)
    link = f"tcp://127.0.0.1:{host_port}"
    serve = subprocess.Popen(
        [CRITTER, "serve", "--link", link, "--key", str(harness.key_file), "--json"],
        cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    state = types.SimpleNamespace(
        work=work, sock=sock, proc=proc, sim=sim, host_port=host_port, bus_port=bus_port,
        serve=serve,
        env={**os.environ, "CRITTER_SERVE": str(sock), "CRITTER_RUNS": str(work / "runs")},
        runner=CliRunner(),
    )  # fmt: skip
    try:
        wait_until(lambda: sock.is_socket() or serve.poll() is not None, 30, "serve's socket")
        assert serve.poll() is None, serve.communicate()
        yield state
    finally:
        if serve.poll() is None:
            serve.send_signal(signal.SIGTERM)
            try:
                serve.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                serve.kill()
        harness.stop_process(state.sim)
        harness.stop_process(state.proc)
        shutil.rmtree(work, ignore_errors=True)


def cli(state, *args: str, code: int = 0):
    """`critter ARGS` in process, through the serve (CRITTER_SERVE): no --link, no --key."""
    env = {"CRITTER_SERVE": str(state.sock), "CRITTER_LINK": "", "CRITTER_KEY": "",
           "CRITTER_RUNS": str(state.work / "runs")}  # fmt: skip
    result = state.runner.invoke(app, list(args), env=env)
    assert result.exit_code == code, (args, result.output)
    return json.loads(result.stdout) if code == 0 and "--json" in args else result


def test_the_socket_is_the_owners_alone(served) -> None:
    mode = served.sock.stat().st_mode
    assert stat.S_ISSOCK(mode) and stat.S_IMODE(mode) == 0o600
    # Commands find the serve in the working directory's run dir without being told.
    result = subprocess.run(
        [CRITTER, "status", "--once", "--json"],
        cwd=served.work, env={k: v for k, v in served.env.items() if k != "CRITTER_SERVE"},
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    jsonschema.validate(json.loads(result.stdout), schema("status"))


def test_two_clients_at_once_and_the_log_pulled_while_learning(served) -> None:
    learn = subprocess.Popen(
        [CRITTER, "learn", "--decisions", str(DECISIONS), "--timeout", "300", "--json"],
        env=served.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    modes, pulled_while_learning, drops, refused = [], [], [], []
    with ServedRobot.connect(served.sock) as watcher:
        watcher.drop_listeners.append(drops.append)
        while learn.poll() is None:
            s = cli(served, "status", "--once", "--json")
            jsonschema.validate(s, schema("status"))
            modes.append(s["mode"])
            pulling = watcher.serve_info()["log"]["pulling"]
            if s["mode"] == "Learning" and pulling is not None:
                pulled_while_learning.append(pulling["offset"] - pulling["start"])
            watcher.pump(0.2)
            if s["mode"] == "Learning" and not refused:
                # A second learn while the first runs is refused, and the first goes on.
                second = cli(served, "learn", "--decisions", "10", code=2)
                refused.append(second.output)
        out, err = learn.communicate()
        assert learn.returncode == 0, err
        assert refused and "is Learning already" in refused[0], refused
        learned = json.loads(out)
        jsonschema.validate(learned, schema("learn"))
        assert learned["decisions"] == DECISIONS, learned
        assert learned["mode"] == "Idle"
        # The second client saw the robot learn, and its telemetry, while the first drove it.
        assert "Learning" in modes, modes
        assert any(d.mode == 2 for d in drops), "no Learning telemetry reached the watcher"
        # Serve pulled the log as it grew: more and more of it while the robot learned.
        assert len(pulled_while_learning) >= 2 and max(pulled_while_learning) > 0
        assert pulled_while_learning == sorted(pulled_while_learning)
        # Once caught up with the whole log (the robot is Idle: it grows no more; serve's own
        # `robot_end` is the end it saw last, which may be before the last decisions), its file
        # holds exactly the robot's bytes.
        end = next(i.end for i in watcher.list_logs().logs if i.log == 0)
        info = wait_until(
            lambda: (
                (i := watcher.serve_info()["log"]["pulling"])
                and i["offset"] == i["robot_end"] == end > 0
                and i
            ),
            30,
            "serve to catch up with the log",
        )
        robot_bytes = bytearray()
        while len(robot_bytes) < end - info["start"]:
            chunk = watcher.read_log(0, info["start"] + len(robot_bytes))
            robot_bytes += bytes(chunk.data)
        mirrored = Path(info["path"]).read_bytes()
        assert mirrored == bytes(robot_bytes)
        records = parse_chunks(mirrored[: len(mirrored) - len(mirrored) % CHUNK_BYTES])
        assert int(((records.flags & Flag.LEARNED) != 0).sum()) == learned["decisions"]


def test_a_client_that_dies_mid_learn_gets_the_robot_stopped(served) -> None:
    learn = subprocess.Popen(
        [CRITTER, "learn", "--decisions", "1000000"],
        env=served.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_until(
            lambda: cli(served, "status", "--once", "--json")["mode"] == "Learning",
            60,
            "the robot to learn",
        )
    finally:
        learn.kill()  # no Ctrl-C handler runs: serve must stop the robot itself
        learn.wait()
    with ServedRobot.connect(served.sock) as robot:
        seen = []
        robot.drop_listeners.append(seen.append)
        wait_until(lambda: robot.status().mode == 0, 15, "serve to put the robot in Idle")
        wait_until(
            lambda: robot.pump(0.1) or any(d.wheel_commands == (0, 0, 0) for d in seen),
            15,
            "wheels stopped",
        )
    # A client whose last line breaks serve's JSON reader (nested too deep to parse) is gone
    # all the same: the robot it set learning is stopped when it leaves.
    with ServedRobot.connect(served.sock) as robot:
        robot.set_mode(Mode.LearnFor(decisions=1_000_000))
        wait_until(lambda: robot.status().mode == 2, 30, "the robot to learn")
        robot.sock.sendall(b"[" * 100_000 + b"]" * 100_000 + b"\n")
    with ServedRobot.connect(served.sock) as robot:
        wait_until(lambda: robot.status().mode == 0, 15, "serve to put the robot in Idle")


@pytest.fixture
def realtime(served, harness):
    """The served robot's world in real time (10 ms a tick, as on a robot) for one test, then
    back in lockstep: --orient spin closes its loop through the host, whose latency a lockstep
    world running many times faster than real time would multiply."""
    with ServedRobot.connect(served.sock) as watcher:
        served.sim = harness.restart_sim(served.sim, served.bus_port, watcher, lockstep=False)
    try:
        yield served
    finally:
        harness.stop_process(served.sim)
        served.sim = harness.start_sim(served.bus_port)


def test_trial_orient_spin_and_manual_without_the_simulators_channel(realtime) -> None:
    """This simulator has no control channel: --orient spin turns the robot with its own MagX
    and IrDistance2 (through serve, which drives the wheels for it)."""
    served = realtime
    rec = cli(
        served, "trial", "--learner", "MagX", "--steps", "20", "--orientations", "3",
        "--trials", "1", "--orient", "spin", "--json",
    )  # fmt: skip
    jsonschema.validate(rec, schema("trial"))
    (result,) = rec["results"]
    starts = [e["start"] for e in result["evaluations"]]
    assert [e["heading_deg"] for e in result["evaluations"]] == [0, 120, 240]
    assert all(abs(s["error_deg"]) <= 15 for s in starts), starts
    # Heading 0 is magnetic north as the robot senses it: MagX is highest there.
    assert starts[0]["MagX"] > max(starts[1]["MagX"], starts[2]["MagX"]), starts
    # MagX alone cannot tell 120° from 240° (mirrored); IrDistance2 does.
    assert abs(starts[1]["IrDistance2"] - starts[2]["IrDistance2"]) > 20, starts
    assert all(e["steps"] == 20 for e in result["evaluations"])
    # --orient manual waits for Enter before each run.
    manual = served.runner.invoke(
        app,
        ["trial", "--learner", "1", "--steps", "10", "--orientations", "2", "--trials", "1",
         "--orient", "manual", "--json"],
        env={"CRITTER_SERVE": str(served.sock), "CRITTER_RUNS": str(served.work / "runs")},
        input="\n\n",
    )  # fmt: skip
    assert manual.exit_code == 0, manual.output
    assert "turn the robot to heading 180" in manual.stderr
    assert len(json.loads(manual.stdout)["results"][0]["evaluations"]) == 2


def test_a_robot_restart_under_serve_loses_nothing_pulled(served, native_binary, harness):
    with ServedRobot.connect(served.sock) as robot:
        info = wait_until(
            lambda: (
                (i := robot.serve_info()["log"]["pulling"])
                and i["offset"] == i["robot_end"] > 0
                and i
            ),
            30,
            "serve to catch up with the log",
        )
        reconnects = robot.serve_info()["reconnects"]
    pulled = Path(info["path"]).read_bytes()
    before = parse_chunks(pulled[: len(pulled) - len(pulled) % CHUNK_BYTES])
    assert len(before) > DECISIONS
    # The robot reboots: its RAM log is gone. A new firmware comes up on the same port.
    served.proc.kill()
    served.proc.wait()
    harness.stop_process(served.sim)
    served.proc, bus_port = start_native_on(native_binary, harness.key_file, served.host_port)
    served.sim = harness.start_sim(bus_port)
    with ServedRobot.connect(served.sock) as robot:
        wait_until(lambda: robot.serve_info()["reconnects"] > reconnects, 60, "serve to reconnect")
        finished = wait_until(
            lambda: [f for f in robot.serve_info()["log"]["finished"] if f["path"]], 30,
            "serve to finish the old log file",
        )  # fmt: skip
        assert robot.status().tick < 100_000  # the new robot answers through serve
    done = next(f for f in finished if f["epoch"] == info["epoch"])
    out = Path(done["path"])
    assert out.name == Path(info["path"]).name.removesuffix(".partial")
    table = pq.read_table(out)
    # Every whole chunk pulled before the reboot is in the file, in order (the file also holds
    # the records of the last, partly filled chunk, which `before` leaves out).
    n = len(before)
    assert done["records"] == table.num_rows >= n
    assert table.column("tick").to_numpy()[:n].tolist() == before.tick.tolist()
    assert table.column("action").to_numpy()[:n].tolist() == before.action.tolist()
    assert not Path(info["path"]).exists()


def test_a_parameter_set_through_serve_is_seen_in_the_next_clients_hash(served) -> None:
    before = cli(served, "status", "--once", "--json")["firmware"]["config_hash"]
    lam = cli(served, "params", "get", "learner.1.lambda", "--json")["parameters"]
    cli(served, "params", "set", "learner.1.lambda=0.3", "--json")
    changed = cli(served, "status", "--once", "--json")["firmware"]["config_hash"]
    cli(served, "params", "set", f"learner.1.lambda={lam['learner.1.lambda']}", "--json")
    after = cli(served, "status", "--once", "--json")["firmware"]["config_hash"]
    # The hash moves with the configuration and comes back with it (HelloAck after each set).
    assert changed != before and after == before


def test_the_mavlink_bridge_follows_another_clients_new_experiment(served) -> None:
    """A bridge started before another client's `params set` (or calibrate) kept the old
    ranges and said nothing. It reads the new experiment and says so in a STATUSTEXT; its
    own PARAM_SET is not announced as another's."""
    import socket

    from pymavlink import mavutil

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    env = {**served.env, "CRITTER_LINK": "", "CRITTER_KEY": ""}
    bridge = subprocess.Popen(
        [CRITTER, "mavlink", "--out", f"udp:127.0.0.1:{port}", "--period", "0.2",
         "--seconds", "90", "--allow-param-set"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip

    def news(timeout: float) -> str | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
            if m is not None and m.text.startswith("new experiment"):
                return m.text
        return None

    lam = cli(served, "params", "get", "learner.1.lambda", "--json")["parameters"]
    try:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=30) is not None
        cli(served, "params", "set", "learner.1.lambda=0.3", "--json")
        assert news(15) is not None, bridge.poll()
        # its own write: no announcement
        ml = mavutil.mavlink
        value = lam["learner.1.lambda"]
        gcs.mav.param_set_send(1, 1, b"L1_LAMBDA", value, ml.MAV_PARAM_TYPE_REAL32)
        assert news(5) is None
        assert bridge.poll() is None, bridge.communicate()
    finally:
        bridge.terminate()
        bridge.wait(timeout=10)
        gcs.close()
    assert cli(served, "params", "get", "learner.1.lambda", "--json")["parameters"] == lam


def test_serve_ends_on_sigterm_with_its_files_listed(served) -> None:
    served.serve.send_signal(signal.SIGTERM)
    out, err = served.serve.communicate(timeout=60)
    assert served.serve.returncode == 0, err
    rec = json.loads(out)
    jsonschema.validate(rec, schema("serve"))
    assert rec["clients_served"] >= 5 and rec["reconnects"] >= 1
    assert len(rec["log"]["finished"]) >= 1
    assert all(Path(f["path"]).is_file() for f in rec["log"]["finished"])
    assert not served.sock.exists()
