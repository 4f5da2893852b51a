from typer.testing import CliRunner

from critter_sim import __version__
from critter_sim.cli import app


def test_version_command_prints_package_version():
    result = CliRunner().invoke(app, ["version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == __version__


def test_render_writes_a_png_with_a_trajectory(tmp_path):
    traj = tmp_path / "path.csv"
    traj.write_text("tick,x,y,theta\n0,1.3,0.45,1.57\n10,1.31,0.46,1.2\n")
    out = tmp_path / "top.png"
    result = CliRunner().invoke(app, ["render", "--trajectory", str(traj), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = tmp_path / "bad.csv"
    bad.write_text("tick,x,y\n0,1,2\n")
    result = CliRunner().invoke(app, ["render", "--trajectory", str(bad), "--out", str(out)])
    assert result.exit_code == 2 and "lacks theta" in result.output


def test_oracle_command_reports_json(tmp_path):
    import json

    result = CliRunner().invoke(
        app, ["oracle", "--sensor", "MagX", "--steps", "30", "--json",
              "--trajectory", str(tmp_path / "t.csv")],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    [row] = json.loads(result.stdout)
    assert row["sensor"] == "MagX" and 0.0 <= row["average_reward"] <= 1.0
    assert len(row["per_start"]) == 3
    assert (tmp_path / "t.csv").read_text().startswith("tick,x,y,theta")
    unknown = CliRunner().invoke(app, ["oracle", "--sensor", "Compass"])
    assert unknown.exit_code == 2 and "valid names" in unknown.output


def test_run_in_real_time_on_a_virtual_bus_and_lockstep_without_firmware():
    import json
    import uuid

    channel = f"cli-{uuid.uuid4()}"
    result = CliRunner().invoke(
        app, ["run", "--bus", "virtual", "--channel", channel, "--realtime", "--ticks", "5",
              "--json"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["ticks"] == 5 and summary["frames_sent"] == 100
    result = CliRunner().invoke(
        app, ["run", "--bus", "virtual", "--channel", channel, "--lockstep", "--ticks", "5",
              "--reply-timeout", "0.2"],
    )  # fmt: skip
    assert result.exit_code == 2 and "no WheelCommand" in result.output


def test_timing_draws_figures_a4_and_a5(tmp_path):
    out = tmp_path / "timing.png"
    result = CliRunner().invoke(app, ["timing", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_arguments_are_one_line_before_any_work(tmp_path):
    import subprocess
    import sys

    for args, fragment in [
        (["run", "--bus", "virtual", "--channel", "x", "--reply-timeout", "nan"],
         "--reply-timeout"),
        (["run", "--bus", "virtual", "--channel", "x", "--pause-at", "5"], "add --control-port"),
        (["run", "--bus", "virtual", "--channel", "x", "--realtime", "--ticks", "3",
          "--trajectory", str(tmp_path / "no" / "t.csv")], "cannot be written"),
        (["run", "--channel", "socket://127.0.0.1:73037", "--ticks", "1"], "not in 1..65535"),
        (["oracle", "--sensor", "MagX", "--trajectory", str(tmp_path)], "is a directory"),
        (["render", "--out", str(tmp_path / "top.xyz")], "ending in .png"),
        (["run", "--seed", "-1"], "--seed"),
        (["run", "--bogus"], "No such option"),
    ]:  # fmt: skip
        p = subprocess.run([sys.executable, "-m", "critter_sim.cli", *args], capture_output=True,
                           text=True, timeout=60)  # fmt: skip
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2, (args, p.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], p
    assert not (tmp_path / "no").exists()


def test_outside_files_that_cannot_be_read_or_written_are_one_line_errors(tmp_path):
    import json
    from pathlib import Path

    out = tmp_path / "top.png"
    big = tmp_path / "big.csv"
    big.write_text("tick,x,y,theta\n0,1,1," + "1" * 200_000 + "\n")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"tick,x,y,theta\n\xff\xfe,1,1\n")
    for path, says in ((big, "line 2 is not CSV"), (binary, "is not UTF-8")):
        result = CliRunner().invoke(app, ["render", "--trajectory", str(path), "--out", str(out)])
        assert result.exit_code == 2 and says in result.output, result.output
        assert result.output.count("\n") == 1
    if Path("/dev/full").exists():  # a device that takes no bytes: the write fails after the run
        args = ["run", "--bus", "virtual", "--channel", "full", "--ticks", "20", "--realtime",
                "--json", "--trajectory", "/dev/full"]  # fmt: skip
        run = CliRunner().invoke(app, args)
        assert run.exit_code == 2, run.output
        assert json.loads(run.stdout)["ticks"] == 20  # the summary is kept
        assert "cannot write the trajectory /dev/full" in run.stderr
        oracle = CliRunner().invoke(app, ["oracle", "--sensor", "MagX", "--steps", "1",
                                          "--trajectory", "/dev/full"])  # fmt: skip
        assert oracle.exit_code == 2 and "cannot write the trajectory" in oracle.output


def test_a_scenario_name_is_drawn_as_text(tmp_path):
    from importlib import resources

    lab = (resources.files("critter_sim") / "scenarios" / "lab.toml").read_text()
    for name in (r"$\\frac{$", "cost $5 and $6", "$x^{1}^{2}$"):
        sc = tmp_path / "named.toml"
        sc.write_text(lab.replace('name = "lab"', f'name = "{name}"', 1))
        result = CliRunner().invoke(app, ["render", "--scenario", str(sc), "--out",
                                          str(tmp_path / "n.png")])  # fmt: skip
        assert result.exit_code == 0, (name, result.output)
