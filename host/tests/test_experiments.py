"""`critter experiment chapter4|chapter6`, `critter study` and the Dask runner, at CI sizes.

The local clusters here run their workers as threads (--threads): the learners release the GIL,
and a process cluster's start-up would cost more than these small studies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from critter.cli import app
from critter.runner import Runner, RunnerError, Task
from critter.studies import claims4, claims6, figures4, figures6

cli = CliRunner()


@pytest.fixture(autouse=True)
def one_blas_thread():
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        yield


# ------------------------------------------------------------------ the runner
def square(x: int, fail_marker: str = "") -> dict:
    """A task that fails once for x = 3 while ``fail_marker`` does not exist (an interruption)."""
    if x == 3 and fail_marker and not Path(fail_marker).exists():
        Path(fail_marker).touch()
        raise RuntimeError("interrupted")
    return {"y": np.array([x * x]), "x": x}


def test_resume_recomputes_nothing_cached(tmp_path):
    marker = str(tmp_path / "failed-once")
    tasks = [Task("toy", "square", x, square, dict(x=x, fail_marker=marker)) for x in range(6)]
    seen = []
    with Runner(
        tmp_path / "cache", workers=2, processes=False, progress=lambda d, n: seen.append((d, n))
    ) as runner:
        with pytest.raises(RunnerError, match="1 of 6 tasks failed"):
            runner.run(tasks, "cfg")
        files = sorted((tmp_path / "cache" / "toy" / "cfg" / "square").glob("*.npz"))
        assert [f.stem for f in files] == ["0", "1", "2", "4", "5"]
        stamps = {f: (f.stat().st_mtime_ns, f.stat().st_ino) for f in files}
        results, stats = runner.run(tasks, "cfg")
    assert (stats.total, stats.cached, stats.computed) == (6, 5, 1)
    assert {f: (f.stat().st_mtime_ns, f.stat().st_ino) for f in files} == stamps
    assert [int(results[t.key]["y"][0]) for t in tasks] == [x * x for x in range(6)]
    assert seen[-1] == (6, 6)
    # Everything cached: no cluster is needed at all.
    with Runner(tmp_path / "cache", workers=1, processes=False) as runner:
        _, stats = runner.run(tasks, "cfg")
        assert (stats.cached, stats.computed) == (6, 0)
        assert runner._client is None


def test_a_damaged_cache_entry_is_computed_again(tmp_path):
    """An entry cut short (a full disk, a kill), holding other bytes or no arrays is no result:
    its task runs again and the entry is rewritten; the whole entries are kept as they are."""
    tasks = [Task("toy", "square", x, square, dict(x=x)) for x in range(4)]
    with Runner(tmp_path / "cache", workers=1, processes=False) as runner:
        runner.run(tasks, "cfg")
        files = [runner.path("cfg", t) for t in tasks]
        files[0].write_bytes(b"")
        files[1].write_bytes(files[1].read_bytes()[:40])
        with open(files[2], "wb") as f:
            np.savez(f)
        results, stats = runner.run(tasks, "cfg")
    assert (stats.cached, stats.computed) == (1, 3)
    assert [int(results[t.key]["y"][0]) for t in tasks] == [0, 1, 4, 9]
    with Runner(tmp_path / "cache", workers=1, processes=False) as runner:
        assert runner.run(tasks, "cfg")[1].cached == 4


def test_bad_scheduler_is_a_typed_error(tmp_path, monkeypatch):
    import socket
    import threading

    import critter.runner

    for address in ("localhost:8786", "tcp://", "inproc://x", "tcp://127.0.0.1:99999",
                    "tcp://:8786"):  # fmt: skip
        with pytest.raises(RunnerError, match="tcp://host:port"):
            Runner(tmp_path, scheduler=address)
    # A peer that takes the connection and says nothing, or sends garbage: a typed error
    # within the handshake's timeout (the silent one used to keep the study waiting for ever).
    monkeypatch.setattr(critter.runner, "SCHEDULER_TIMEOUT_S", 2.0)
    for reply in (b"", bytes(range(256)) * 64):
        server = socket.create_server(("127.0.0.1", 0))
        held = []

        def serve(server=server, reply=reply, held=held):
            conn, _ = server.accept()
            held.append(conn)
            if reply:
                conn.sendall(reply)

        threading.Thread(target=serve, daemon=True).start()
        address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
        runner = Runner(tmp_path, scheduler=address)
        with pytest.raises(RunnerError, match="cannot reach the Dask scheduler"):
            runner.client()
        server.close()
    with pytest.raises(RunnerError, match="workers"):
        Runner(tmp_path, workers=0)


# ------------------------------------------------------------------ the two chapters
SCHEMAS = Path(__file__).resolve().parents[1] / "src" / "critter" / "schemas"


def _run(args: list[str]):
    """Runs the CLI with --json and checks its output against the command's committed schema."""
    import jsonschema

    result = cli.invoke(app, args)
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    name = "study" if args[0] == "study" else f"experiment_{args[1]}"
    jsonschema.validate(data, json.loads((SCHEMAS / f"{name}.json").read_text()))
    return data


def test_chapter4_small(tmp_path):
    out = tmp_path / "docs"
    report = tmp_path / "EXPERIMENTS.md"
    args = [
        "experiment",
        "chapter4",
        "--runs",
        "3",
        "--steps",
        "100",
        "--runs-per-task",
        "3",
        "--threads",
        "--workers",
        "2",
        "--out-dir",
        str(out),
        "--report",
        str(report),
        "--cache-dir",
        str(tmp_path / "cache"),
        "--json",
    ]
    data = _run(args)
    assert [c["id"] for c in data["claims"]] == [c.id for c in claims4.CLAIMS]
    assert {c["verdict"] for c in data["claims"]} <= {
        "reproduced",
        "not reproduced",
        "not testable",
    }
    assert sorted(Path(f).name for f in data["figures"]) == sorted(figures4.FIGURES)
    assert all(Path(f).stat().st_size > 1000 for f in data["figures"])
    assert data["sizes"]["learner_steps"] == 70 * 25 * 3 * 100
    assert data["timing"]["tasks"] == 7
    text = report.read_text()
    for c in claims4.CLAIMS:
        assert f"| {c.id} | {c.section} |" in text
    # §4.5's exact table does not depend on the sampled runs.
    assert next(c for c in data["claims"] if c["id"] == "4.20")["verdict"] == "reproduced"


def test_chapter6_small(tmp_path):
    out = tmp_path / "docs"
    report = tmp_path / "EXPERIMENTS.md"
    data = _run(
        [
            "experiment",
            "chapter6",
            "--runs",
            "2",
            "--episodes",
            "200",
            "--episodes-05",
            "100",
            "--td-episodes",
            "1000",
            "--sample-episodes",
            "1000",
            "--replacing-steps",
            "2000",
            "--threads",
            "--out-dir",
            str(out),
            "--report",
            str(report),
            "--cache-dir",
            str(tmp_path / "cache"),
            "--json",
        ]
    )
    assert [c["id"] for c in data["claims"]] == [c.id for c in claims6.CLAIMS]
    assert sorted(Path(f).name for f in data["figures"]) == sorted(figures6.FIGURES)
    verdicts = {c["id"]: c["verdict"] for c in data["claims"]}
    # The exact claims hold whatever the sampled sizes.
    for cid in ("6.7", "6.8", "6.10", "6.11", "6.12", "6.16"):
        assert verdicts[cid] == "reproduced", (cid, data["claims"])
    # Fewer than 10,000 episodes cannot test the spike count.
    assert verdicts["6.9"] == "not testable"
    text = report.read_text()
    assert "Chapter 6" in text and "| 6.16 |" in text
    assert "Not run yet" in text  # chapter 4 was not run into this directory


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["experiment", "chapter4", "--runs", "0"], "--runs 0"),
        (["experiment", "chapter4", "--scalar", "f32"], "f64 or fixed"),
        (["experiment", "chapter4", "--steps", "5"], "at least 10"),
        (["experiment", "chapter6", "--scheduler", "8786"], "tcp://host:port"),
        (["study", "missing.parquet", "--grid", "alpha_theta=0.1"], "does not exist"),
    ],
)
def test_bad_arguments_exit_2(args, message, tmp_path):
    result = cli.invoke(app, [*args, "--cache-dir", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output


def test_experiment_outputs_are_checked_before_any_work(tmp_path):
    """A report that is no Markdown file or cannot be written, or a figures directory that
    cannot be made, is refused before the run, where the report was written (or failed) only
    after it."""
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    cache = tmp_path / "cache"
    for args, message in (
        (
            [
                "chapter4",
                "--report",
                str(tmp_path / "rep.xyz"),
                "--out-dir",
                str(tmp_path / "figs-a"),
            ],
            "ending in .md",
        ),
        (["chapter6", "--report", str(blocker / "r.md")], "a-file is a file: give a directory"),
        (["chapter6", "--report", str(blocker / "sub" / "r.md")], "cannot be made or written"),
        (["chapter4", "--out-dir", str(blocker)], "is a file: give a directory"),
        (["chapter6", "--report", str(tmp_path)], "ending in .md"),
    ):
        result = cli.invoke(app, ["experiment", *args, "--cache-dir", str(cache)])
        assert result.exit_code == 2, (args, result.output)
        assert message in result.output, (args, result.output)
        assert not cache.exists(), args  # no task ran
        assert not (tmp_path / "figs-a").exists(), args  # nor a figures directory made
    # A report in a directory that does not exist yet is made, as before.
    result = cli.invoke(
        app,
        ["experiment", "chapter4", "--runs", "1", "--steps", "10", "--workers", "1",
         "--out-dir", str(tmp_path / "figs"), "--report", str(tmp_path / "new" / "r.md"),
         "--cache-dir", str(cache)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert (tmp_path / "new" / "r.md").read_text().startswith("#")


# ------------------------------------------------------------------ critter study
@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    from critter.studies.logstudy import simulated_log

    path = tmp_path_factory.mktemp("log") / "sim.parquet"
    return simulated_log(path, decisions=300, calibration_seconds=0.5)


def test_study_grid(sim_log, tmp_path):
    png = tmp_path / "study.png"
    data = _run(
        [
            "study",
            str(sim_log),
            "--grid",
            "alpha_theta=0.05,0.4",
            "--grid",
            "lambda=0.4",
            "--steps",
            "20",
            "--orientations",
            "2",
            "--learner",
            "0",
            "--threads",
            "--plot",
            str(png),
            "--cache-dir",
            str(tmp_path / "cache"),
            "--json",
        ]
    )
    assert len(data["rows"]) == 2 and data["decisions"] == 300
    for row in data["rows"]:
        assert 0.0 <= row["average_reward"] <= 1.0 and len(row["per_start"]) == 2
    assert data["best"]["0"]["alpha_theta"] in (0.05, 0.4)
    assert png.stat().st_size > 1000
    # The grid changes the replay: the two points learn different weights.
    from critter.logs import read_records
    from critter.replay import replay
    from critter.studies.logstudy import with_point

    records, experiment, _ = read_records(sim_log)
    thetas = [
        replay(records, with_point(experiment, {"alpha_theta": a}), scalar="f64")[0].theta(0)
        for a in (0.05, 0.4)
    ]
    assert not np.array_equal(thetas[0], thetas[1])


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        ("alpha=0.1", "NAME=v1,v2"),
        ("lambda=1.5", "lie in [0, 1]"),
        ("alpha_theta=x", "numbers"),
        ("lambda=", "at least one value"),
    ],
)
def test_study_bad_grid(sim_log, grid, message, tmp_path):
    result = cli.invoke(app, ["study", str(sim_log), "--grid", grid, "--cache-dir", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert message in result.output


def test_committed_results_are_generated():
    """EXPERIMENTS.md is exactly what the committed chapter records render to, and each record
    matches its command's schema and lists every claim of its chapter."""
    import jsonschema

    from critter.studies.report import render

    root = Path(__file__).resolve().parents[2]
    out = root / "docs" / "experiments"
    for chapter, claims in (("chapter4", claims4.CLAIMS), ("chapter6", claims6.CLAIMS)):
        data = json.loads((out / f"{chapter}.json").read_text())
        schema = json.loads((SCHEMAS / f"experiment_{chapter}.json").read_text())
        jsonschema.validate(data, schema)
        assert [c["id"] for c in data["claims"]] == [c.id for c in claims]
        for fig in data["figures"]:
            assert (root / fig).is_file(), fig
    report = root / "EXPERIMENTS.md"
    assert report.read_text() == render(out, report)


def test_a_grid_that_changes_nothing_has_no_best_point() -> None:
    from critter.studies.logstudy import best_points

    grid = {"alpha_theta": [0.05, 0.1]}
    rows = [
        {"alpha_theta": 0.05, "learner": 0, "average_reward": 0.5},
        {"alpha_theta": 0.1, "learner": 0, "average_reward": 0.5},
        {"alpha_theta": 0.05, "learner": 1, "average_reward": 0.4},
        {"alpha_theta": 0.1, "learner": 1, "average_reward": 0.7},
    ]
    best = best_points(rows, grid, [0, 1])
    assert best[0]["tie"] and best[0]["alpha_theta"] == 0.05
    assert not best[1]["tie"] and best[1] == {
        "alpha_theta": 0.1,
        "average_reward": 0.7,
        "tie": False,
    }
    assert not best_points(rows[:1], grid, [0])[0]["tie"]  # one point: best by default, no tie
