"""The host tool without a robot: settings, parameter names, keys, the step-log reader, the
weights file, the trial statistics and one-line errors."""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from critter.cli import app
from critter.errors import CritterError
from critter.experiment import Experiment, LearnerSpec
from critter.params import new_parameter, parse_name, value_of
from critter.settings import resolve
from critter.steplog import CHUNK_BYTES, Flag, parse_chunks
from critter.trial import average_return, bootstrap_ci
from critter.weights import Weights
from critter_protocol.messages import Parameter
from critter_protocol.sensors import SENSOR_COUNT, SENSOR_NAMES
from critter_protocol.step_log import Record, encode_chunk

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args))


# ---------------------------------------------------------------- settings
def test_flags_beat_environment_beat_critter_toml(tmp_path: Path) -> None:
    key = tmp_path / "k.key"
    key.write_text("00" * 32 + "\n")
    (tmp_path / "critter.toml").write_text('link = "tcp://10.0.0.1:7000"\nkey = "k.key"\n')
    s = resolve(None, None, None, cwd=tmp_path, environ={})
    assert (s.link, s.key_file, s.baud) == ("tcp://10.0.0.1:7000", key.resolve(), 115_200)
    s = resolve(None, None, None, cwd=tmp_path, environ={"CRITTER_LINK": "/dev/ttyUSB0"})
    assert s.link == "/dev/ttyUSB0"
    s = resolve("socket://h:9", key, 9600, cwd=tmp_path, environ={"CRITTER_LINK": "/dev/x"})
    assert (s.link, s.baud) == ("socket://h:9", 9600)


@pytest.mark.parametrize(
    ("link", "says"),
    [("http://x:1", "tcp://host:port"), ("tcp://host", "needs a port"), ("tcp://h:0", "port"),
     ("tcp://127.0.0.1:²", "needs a port"), ("rfc2217://127.0.0.1", "rfc2217://host:port"),
     ("/dev/tty\0x", "NUL")],
)  # fmt: skip
def test_bad_links_are_refused_before_anything_opens(tmp_path: Path, link: str, says: str) -> None:
    key = tmp_path / "k.key"
    key.write_text("00" * 32)
    with pytest.raises(CritterError, match=says):
        resolve(link, key, None, cwd=tmp_path, environ={})


@pytest.mark.parametrize(
    ("conf", "says"),
    [("baud = 0", "baud 0 is out of range"), ("timeout = 0", "timeout 0 s is out of range"),
     ("timeout = true", "timeout has the wrong type"), ('key = ""', "is not a key"),
     ('key = "a\\u0000b"', "is not a key"), ('link = ""', "is not a link")],
)  # fmt: skip
def test_critter_toml_values_are_checked_not_replaced_by_defaults(
    tmp_path: Path, conf: str, says: str
) -> None:
    """A 0 or a bool in critter.toml is refused, where an `or` chain took the default."""
    key = tmp_path / "k.key"
    key.write_text("00" * 32)
    (tmp_path / "critter.toml").write_text(f'link = "tcp://h:1"\nkey = "k.key"\n{conf}\n'
                                           if not conf.startswith(("key", "link")) else
                                           f'{conf}\n')  # fmt: skip
    link = None if conf.startswith("link") else "tcp://h:1"
    with pytest.raises(CritterError, match=says):
        resolve(link, None if conf.startswith("key") else key, None, cwd=tmp_path, environ={})


def test_critter_toml_takes_a_byte_order_mark_and_a_home_key(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "k.key").write_text("00" * 32)
    (tmp_path / "critter.toml").write_bytes(b'\xef\xbb\xbflink = "tcp://h:1"\nkey = "~/k.key"\n')
    s = resolve(None, None, None, cwd=tmp_path, environ={})
    assert s.key_file == (tmp_path / "k.key").resolve()
    with pytest.raises(CritterError, match="is a directory"):
        resolve("tcp://h:1", tmp_path, None, cwd=tmp_path, environ={})


def test_a_command_in_a_removed_directory_still_ends_cleanly(tmp_path: Path) -> None:
    """The run record is the one thing that cannot be written: a warning, not a traceback."""
    import os
    import subprocess
    import sys

    from critter.studies.logstudy import simulated_log

    log = simulated_log(tmp_path / "log.parquet", decisions=50, calibration_seconds=0.5)
    gone = tmp_path / "gone"
    gone.mkdir()
    script = (
        "import os, sys; os.chdir(sys.argv[1]); os.rmdir(sys.argv[1]); "
        "from critter.cli import app; "
        "sys.argv = ['critter', 'replay', sys.argv[2], '--out', sys.argv[3]]; app()"
    )
    env = {k: v for k, v in os.environ.items() if k != "CRITTER_RUNS"}
    p = subprocess.run(
        [sys.executable, "-c", script, str(gone), str(log), str(tmp_path / "r.npz")],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr and "no run directory written" in p.stderr


def test_missing_link_and_key_name_the_fix(tmp_path: Path) -> None:
    with pytest.raises(CritterError, match="CRITTER_LINK"):
        resolve(None, None, None, cwd=tmp_path, environ={})
    with pytest.raises(CritterError, match="keys new"):
        resolve("tcp://h:1", None, None, cwd=tmp_path, environ={})
    with pytest.raises(CritterError, match="does not exist"):
        resolve("tcp://h:1", tmp_path / "nope", None, cwd=tmp_path, environ={})


# ---------------------------------------------------------------- errors
def test_unreachable_robot_is_one_line_and_exit_2(tmp_path: Path) -> None:
    key = tmp_path / "k.key"
    assert run("keys", "new", str(key)).exit_code == 0
    result = run("status", "--once", "--link", "tcp://127.0.0.1:1", "--key", str(key))
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot reach the robot"), lines
    assert "Traceback" not in result.output


def test_bad_key_file_is_one_line_and_exit_2(tmp_path: Path) -> None:
    key = tmp_path / "k.key"
    key.write_text("not a key\n")
    result = run("status", "--once", "--link", "tcp://127.0.0.1:1", "--key", str(key))
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and "keys new" in result.stderr


# ---------------------------------------------------------------- keys
def test_keys_new_writes_0600_and_refuses_to_overwrite(tmp_path: Path) -> None:
    key = tmp_path / "robot.key"
    result = run("keys", "new", str(key), "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["path"] == str(key)
    assert stat.S_IMODE(os.stat(key).st_mode) == 0o600
    first = key.read_text()
    again = run("keys", "new", str(key))
    assert again.exit_code == 2 and "--force" in again.stderr
    assert key.read_text() == first
    assert run("keys", "new", str(key), "--force").exit_code == 0
    assert key.read_text() != first


def test_keys_install_native_and_refusals(tmp_path: Path) -> None:
    key = tmp_path / "robot.key"
    run("keys", "new", str(key))
    dest = tmp_path / "board" / "native.key"
    args = ("keys", "install", str(key), "--board", "native", "--to", str(dest))
    result = run(*args, "--json")
    assert result.exit_code == 0, result.output
    assert dest.read_text() == key.read_text()
    assert stat.S_IMODE(os.stat(dest).st_mode) == 0o600
    assert f"--key-file {dest}" in json.loads(result.stdout)["run"]
    refused = run(*args)
    assert refused.exit_code == 2 and "--force" in refused.stderr
    qdest = tmp_path / "board" / "qemu.key"
    qemu = run("keys", "install", str(key), "--board", "qemu", "--to", str(qdest), "--json")
    assert qemu.exit_code == 0, qemu.output
    assert qdest.read_text() == key.read_text()
    assert stat.S_IMODE(os.stat(qdest).st_mode) == 0o600
    assert f"run-qemu.sh --key-file {qdest}" in json.loads(qemu.stdout)["run"]
    spaced = run("keys", "install", str(key), "--board", "qemu", "--to", str(tmp_path / "a b.key"))
    assert spaced.exit_code == 2 and "spaces" in spaced.stderr
    ddest = tmp_path / "board" / "disc1.key"
    disc1 = run(
        "keys", "install", str(key), "--board", "stm32f429i-disc1", "--to", str(ddest), "--json"
    )
    assert disc1.exit_code == 0, disc1.output
    assert ddest.read_text() == key.read_text()
    assert stat.S_IMODE(os.stat(ddest).st_mode) == 0o600
    assert json.loads(disc1.stdout)["run"] == f"make flash BOARD=stm32f429i-disc1 KEY_FILE={ddest}"


# ---------------------------------------------------------------- parameters
def test_parameter_names_values_and_ranges() -> None:
    assert str(parse_name("range.MagX")) == "range.MagX"
    assert parse_name("range.13") == parse_name("range.MagX")
    for bad, says in [
        ("learner.x.gamma", "learner index"),
        ("learner.0.speed", "a learner has"),
        ("range.Nose", "unknown sensor"),
        ("volume", "unknown parameter"),
    ]:
        with pytest.raises(CritterError, match=says):
            parse_name(bad)
    with pytest.raises(CritterError, match=r"0\.\.7"):
        parse_name("learner.8.gamma", learners=8)
    p = new_parameter(parse_name("range.MagX"), "-120,340", None)
    assert p == Parameter.CalibrationRange(sensor=13, min=-120, max=340)
    assert value_of(parse_name("range.MagX"), p) == [-120, 340]
    for name, value, says in [
        ("range.MagX", "5,1", "above MAX"),
        ("range.MagX", "1", "MIN,MAX"),
        ("range.MagX", "0,40000", "outside"),
        ("telemetry_period", "0", "outside 1..65535"),
        ("safety_timeout", "199", "outside 200..10000"),
        ("safety_timeout", "10001", "outside 200..10000"),
        ("bus_silence", "49", "outside 50..10000"),
        ("behaviour", "uniform:2", "outside"),
        ("behaviour", "sometimes", "uniform:BIAS"),
    ]:
        with pytest.raises(CritterError, match=says):
            new_parameter(parse_name(name), value, None)
    silence = new_parameter(parse_name("bus_silence"), "250", None)
    assert silence == Parameter.BusSilence(ms=250)
    assert value_of(parse_name("bus_silence"), silence) == 250
    assert new_parameter(parse_name("safety_timeout"), "200", None) == Parameter.SafetyTimeout(
        ms=200
    )
    b = new_parameter(parse_name("behaviour"), "uniform:0.5", None)
    assert b.policy.repeat_bias_q15 == 16384
    assert value_of(parse_name("behaviour"), b) == "uniform:0.5"


def test_params_set_checks_values_before_connecting(tmp_path: Path) -> None:
    # The link is unreachable: a bad value must be reported first, as the bad value.
    key = tmp_path / "k.key"
    run("keys", "new", str(key))
    result = run("params", "set", "telemetry_period=0", "--link", "tcp://127.0.0.1:1",
                 "--key", str(key))  # fmt: skip
    assert result.exit_code == 2 and "telemetry_period: 0 is outside" in result.stderr


# ---------------------------------------------------------------- step log
def record(tick: int, action: int, flags: int, mu: int, first: list[int]) -> Record:
    """A record whose first sensors are `first` and the rest their index (46 in all)."""
    return Record(tick, action, flags, mu, (*first, *range(len(first), SENSOR_COUNT)))


def test_step_log_records_by_sensor_and_checks() -> None:
    a = [record(10 * i, i % 3, 1 | (2 << 4), 10923, [i, -i, 7]) for i in range(3)]
    b = [record(30, 2, 2, 32768, [100, 200, 300])]
    data = encode_chunk(0, 4, 0, a) + encode_chunk(1, 4, 3, b)
    assert len(data) == 2 * CHUNK_BYTES
    r = parse_chunks(data, epoch=4)
    assert r.tick.tolist() == [0, 10, 20, 30] and r.decision.tolist() == [0, 1, 2, 3]
    assert r.sensors[:, 1].tolist() == [0, -1, -2, 200]
    assert r.sensors[:, 45].tolist() == [45] * 4 and r.logged == list(range(SENSOR_COUNT))
    assert r.last_action.tolist() == [2, 2, 2, 0] and r.mu_q15.tolist()[-1] == 32768
    assert (r.flags & Flag.LEARNED).tolist() == [1, 1, 1, 0]
    corrupt = bytearray(data)
    corrupt[20] ^= 1
    with pytest.raises(CritterError, match=r"CRC .* pull it again"):
        parse_chunks(bytes(corrupt))
    with pytest.raises(CritterError, match="a gap"):
        parse_chunks(encode_chunk(0, 4, 0, a) + encode_chunk(2, 4, 3, b))
    with pytest.raises(CritterError, match="does not continue"):
        parse_chunks(encode_chunk(0, 4, 0, a) + encode_chunk(1, 4, 9, b))
    with pytest.raises(CritterError, match="epoch 4, not 5"):
        parse_chunks(data, epoch=5)
    with pytest.raises(CritterError, match="cut off; pull again"):
        parse_chunks(data[:-1])
    assert len(parse_chunks(b"")) == 0


# ---------------------------------------------------------------- weights file
def experiment() -> Experiment:
    spec = LearnerSpec("greedy_gq", 13, 0.98, 0.4, 0.1, 0.001, "accumulating")
    return Experiment(0x1234ABCD, "0.1.0", (spec, spec), tuple((0, 100) for _ in range(46)))


def test_weights_file_round_trips_exactly_and_checks_its_format(tmp_path: Path) -> None:
    from critter.experiment import tile_coder

    rng = np.random.default_rng(1)
    coder = tile_coder(experiment())
    shape = (len(experiment().learners), coder.n_state_features * coder.n_actions)
    theta = rng.integers(-(2**31), 2**31, size=shape, dtype=np.int32)
    w = rng.integers(-(2**31), 2**31, size=shape, dtype=np.int32)
    Weights(experiment(), theta, w, {"kind": "robot", "decisions": 7}).save(tmp_path / "w.npz")
    back = Weights.load(tmp_path / "w.npz")
    np.testing.assert_array_equal(back.theta, theta)
    np.testing.assert_array_equal(back.w, w)
    assert back.experiment == experiment() and back.source["decisions"] == 7
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(CritterError, match="not a critter weights file"):
        Weights.load(tmp_path / "bad.npz")
    with pytest.raises(CritterError, match="does not exist"):
        Weights.load(tmp_path / "none.npz")


# ---------------------------------------------------------------- trial statistics
def test_average_return_matches_the_closed_form() -> None:
    # Constant reward 1 for n steps: G_t = (1 − γ^(n−t)) / (1 − γ).
    gamma, n = 0.98, 250
    exact = np.mean([(1 - gamma ** (n - t)) / (1 - gamma) for t in range(n)])
    assert average_return(np.ones(n), gamma) == pytest.approx(exact, rel=1e-12)
    # One reward at the end only: G_t = γ^(n−1−t).
    r = np.zeros(5)
    r[-1] = 1.0
    assert average_return(r, 0.5) == pytest.approx(np.mean([0.5**k for k in range(5)]))


def test_bootstrap_interval_brackets_the_mean_and_is_seeded() -> None:
    x = [0.2, 0.4, 0.35, 0.5, 0.3, 0.45]
    lo, hi = bootstrap_ci(x)
    assert lo < np.mean(x) < hi and hi - lo < 0.2
    assert bootstrap_ci(x) == [lo, hi]
    assert bootstrap_ci([0.3, 0.3, 0.3]) == [pytest.approx(0.3)] * 2


# ---------------------------------------------------------------- JSON schemas
SCHEMAS = Path(__file__).resolve().parents[1] / "src" / "critter" / "schemas"


def test_every_json_command_has_a_valid_schema() -> None:
    import jsonschema
    import typer

    missing = []

    def walk(cmd, path: list[str]) -> None:
        if hasattr(cmd, "commands"):  # a group
            for name, sub in cmd.commands.items():
                if path or name != "mdp":  # `critter mdp` has its own output tests
                    walk(sub, [*path, name])
        elif any("--json" in p.opts for p in cmd.params):
            f = SCHEMAS / f"{'_'.join(path)}.json"
            if f.is_file():
                jsonschema.Draft202012Validator.check_schema(json.loads(f.read_text()))
            else:
                missing.append(" ".join(path))

    walk(typer.main.get_command(app), [])
    assert not missing, f"commands with --json but no schema: {missing}"


def test_keys_json_matches_its_schemas(tmp_path: Path) -> None:
    import jsonschema

    key = tmp_path / "k.key"
    out = json.loads(run("keys", "new", str(key), "--json").stdout)
    jsonschema.validate(out, json.loads((SCHEMAS / "keys_new.json").read_text()))
    args = ["keys", "install", str(key), "--board", "native", "--to", str(tmp_path / "n.key")]
    out = json.loads(run(*args, "--json").stdout)
    jsonschema.validate(out, json.loads((SCHEMAS / "keys_install.json").read_text()))


# ---------------------------------------------------------------- human output
def test_status_and_trial_tables_render_what_the_json_holds() -> None:
    from rich.console import Console

    from critter.commands import status_table
    from critter.trial import print_trials

    rec = {
        "firmware": {"version": "0.1.0", "config_hash": 0x7E7E45BF},
        "mode": "Learning",
        "tick": 1234,
        "faults": ["motor"],
        "counters": {"bus_errors": 3, "link_errors": 0},
        "learners": [
            {
                "learner": 0,
                "steps": 17,
                "recent_abs_delta": 0.25,
                "saturations": 0,
                "trace_len": 6,
                "weights_crc": 1,
            }
        ],
        "link": {"frames": 10, "crc_errors": 1, "other_errors": 0, "nacks": 0, "state_drops": 9},
    }
    console = Console(width=120, record=True)
    console.print(status_table(rec))
    text = console.export_text()
    for shown in ("Learning", "tick 1234", "0x7e7e45bf", "motor", "bus_errors 3", "0.2500"):
        assert shown in text, shown
    trial = {
        "ci_method": "percentile bootstrap", "steps": 250, "orientations": 3, "trials": 10,
        "plot": None,
        "results": [{"learner": 1, "reward_sensor": "MagX", "decisions": 5000,
                     "avg_reward": {"mean": 0.5, "ci95": [0.4, 0.6]}, "avg_return": None}],
    }  # fmt: skip
    result = runner.invoke(typer_app_printing(print_trials, trial), [])
    assert "MagX" in result.stdout and "0.500" in result.stdout and "n/a" in result.stdout


def typer_app_printing(fn, rec):
    import typer

    app = typer.Typer()

    @app.command()
    def show() -> None:
        fn(rec)

    return app


# ---------------------------------------------------------------- bank files
def test_bank_file_replaces_the_logs_learners_and_checks_every_value(tmp_path: Path) -> None:
    from critter.bank import read_bank

    spec = LearnerSpec("greedy_gq", 13, 0.98, 0.4, 0.25, 0.001, "accumulating")
    other = LearnerSpec("greedy_gq", 18, 0.98, 0.2, 0.1, 0.001, "accumulating")
    exp = Experiment(1, "0.1.0", (spec, other), tuple((0, 1000) for _ in range(SENSOR_COUNT)))
    bank = tmp_path / "bank.toml"
    bank.write_text(
        'format = "critter-bank"\nversion = 1\n'
        '[[learner]]\nreward_sensor = "Light0"\ngamma = 0.9\n'
        '[[learner]]\nreward_sensor = "IrDistance2"\nbase = 1\nlambda = 0.6\ntrace = "replacing"\n'
    )
    got = read_bank(bank, exp)
    light = parse_name("range.Light0").sensor
    assert got.learners[0] == LearnerSpec("greedy_gq", light, 0.9, 0.4, 0.25, 0.001, "accumulating")
    assert got.learners[1] == LearnerSpec("greedy_gq", 18, 0.98, 0.6, 0.1, 0.001, "replacing")
    assert got.ranges == exp.ranges and got.config_hash == exp.config_hash
    head = 'format = "critter-bank"\nversion = 1\n[[learner]]\n'
    for text, says in [
        ('format = "critter-bank"\nversion = 2\n[[learner]]\nreward_sensor = "MagX"\n',
         "version-1"),
        ('format = "critter-bank"\nversion = 1\n', "no [[learner]]"),
        (head + "gamma = 0.5\n", "needs reward_sensor"),
        (head + 'reward_sensor = "Nose"\n', "unknown sensor"),
        (head + 'reward_sensor = "MagX"\ngamma = 1.5\n', "outside [0, 1]"),
        (head + 'reward_sensor = "MagX"\nbase = 2\n', "base must be"),
        (head + 'reward_sensor = "MagX"\nalgo = "gq"\n', "unknown keys"),
        ("not toml [", "cannot read"),
    ]:  # fmt: skip
        bank.write_text(text)
        with pytest.raises(CritterError, match=re.escape(says)):
            read_bank(bank, exp)
    with pytest.raises(CritterError, match="does not exist"):
        read_bank(tmp_path / "none.toml", exp)


# ---------------------------------------------------------------- log file formats
def test_a_log_reads_back_the_same_from_parquet_csv_and_mcap(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from critter import logs

    a = [record(10 * i, i % 3, 1 | (2 << 4), 10923, [i, -i, 7]) for i in range(3)]
    b = [record(30, 2, 2, 32768, [100, 200, 300])]
    recs = parse_chunks(encode_chunk(0, 4, 0, a) + encode_chunk(1, 4, 3, b), epoch=4)
    for fmt in logs.FORMATS:
        out = tmp_path / f"log.{fmt}"
        logs.write(out, recs, experiment(), epoch=4, fmt=fmt)
        back, exp, epoch = logs.read_records(out)
        assert (exp, epoch) == (experiment(), 4), fmt
        for col in ("tick", "decision", "action", "flags", "mu_q15", "sensors"):
            np.testing.assert_array_equal(getattr(back, col), getattr(recs, col), err_msg=fmt)
        # The notebook loader: the same rows as a pandas frame, the metadata in attrs.
        df = logs.frame(out)
        assert list(df.tick) == list(recs.tick), fmt
        assert list(df.action) == list(recs.action), fmt
        assert list(df.IrDistance0) == list(recs.sensors[:, SENSOR_NAMES.index("IrDistance0")])
        assert df.attrs["epoch"] == 4 and df.attrs["format"] == logs.LOG_FILE_FORMAT, fmt
    # MCAP: one JSON message per record on /critter/step, stamped with robot time.
    with open(tmp_path / "log.mcap", "rb") as f:
        msgs = list(make_reader(f).iter_messages(topics=[logs.MCAP_TOPIC]))
    assert [m.log_time for _s, _c, m in msgs] == [t * 10_000_000 for t in (0, 10, 20, 30)]
    ir0 = SENSOR_NAMES.index("IrDistance0")
    assert json.loads(msgs[3][2].data)["IrDistance0"] == recs.sensors[3, ir0]
    (tmp_path / "bad.mcap").write_bytes(b"not mcap")
    with pytest.raises(CritterError, match="not a critter log"):
        logs.read(tmp_path / "bad.mcap")
