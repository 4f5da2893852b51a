"""Learner core throughput, side by side in one run.

1. `cargo bench -p critter-learn --bench learner`: the synthetic thesis stream through the
   8-learner bank natively (µs per step, learner-steps/s, f64 and fixed point), the
   nexting-scale workload (2000 learners, 6065 features, 457 active, λ 0.7: ms per step), and
   the thesis bank's memory. Medians of process CPU time. Then `--bench floor`: the nexting
   step's accesses to θ, w and the trace alone, with one multiply-add each (what memory costs
   any implementation with these arrays).
2. The same benchmark built against the learner core of commit 83aa070 (the baseline of the
   trace rework, extracted with `git archive` under target/bench-baseline), run alternately
   with this build: the nexting scale and the thesis stream, with the ratios, and whether both
   builds computed the same weights (digests of every learner).
3. Instructions per learner-step on the thesis stream, for both builds, counted by valgrind's
   callgrind when it is installed (exact and independent of machine load, unlike CPU times).
4. The Python batch API (`critter_learn.Bank.run`) on the same stream, fixed point: the cost
   of an offline replay from the host.

    .venv/bin/python tests/bench/learner_bench.py [--no-callgrind] [--no-baseline]
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
THESIS_STEPS_IN_BENCH = 20_000
REPEATS_IN_BENCH = 7
LEARNERS = 8
BASELINE = "83aa070"
BASELINE_DIR = ROOT / "target" / "bench-baseline"
# What the workspace needs to build critter-learn at the baseline.
BASELINE_PATHS = ["Cargo.toml", "Cargo.lock", "rust-toolchain.toml", "firmware", "protocol"]
# Taken from this tree: the benchmark itself and the manifest that names its dependencies.
HARNESS = [
    "firmware/learn/benches/learner.rs",
    "firmware/learn/benches/floor.rs",
    "firmware/learn/benches/shared/mod.rs",
    "firmware/learn/Cargo.toml",
]
BENCH = ["cargo", "bench", "-q", "-p", "critter-learn", "--bench", "learner"]
FLOOR = ["cargo", "bench", "-q", "-p", "critter-learn", "--bench", "floor"]


def bench_executable(cwd: Path, env: dict[str, str] | None = None) -> Path | None:
    """Builds the benchmark in `cwd` and returns its executable."""
    built = subprocess.run(
        [*BENCH, "--no-run", "--message-format=json"],
        cwd=cwd,
        capture_output=True,
        text=True,
        env=env,
    )
    if built.returncode != 0:
        sys.stdout.write(built.stderr[-3000:])
        return None
    for line in built.stdout.splitlines():
        if '"executable"' not in line:
            continue
        exe = json.loads(line).get("executable")
        if exe and "learner" in Path(exe).name:
            return Path(exe)
    return None


def cargo_bench() -> Path | None:
    """Runs the native benchmark, prints its table, returns the benchmark executable."""
    print("$ " + " ".join(BENCH), flush=True)
    proc = subprocess.run(BENCH, cwd=ROOT, capture_output=True, text=True)
    sys.stdout.write(proc.stdout)
    if proc.returncode != 0:
        sys.stdout.write(proc.stderr)
        return None
    return bench_executable(ROOT)


def memory_floor() -> None:
    """The nexting step's accesses to θ, w and the trace alone (benches/floor.rs): what memory
    costs any implementation with these arrays, beside the step's own figures above."""
    print("$ " + " ".join(FLOOR), flush=True)
    proc = subprocess.run(FLOOR, cwd=ROOT, capture_output=True, text=True)
    sys.stdout.write(proc.stdout if proc.returncode == 0 else proc.stderr[-3000:])


def baseline_executable() -> Path | None:
    """The benchmark built against the learner core of BASELINE: `git archive` of the
    workspace at that commit, with this tree's benchmark file and manifest over it."""
    src = BASELINE_DIR / BASELINE
    archive = subprocess.run(
        ["git", "archive", "--format=tar", BASELINE, *BASELINE_PATHS],
        cwd=ROOT,
        capture_output=True,
    )
    if archive.returncode != 0:
        print(f"baseline: git archive {BASELINE} failed: {archive.stderr.decode().strip()}")
        return None
    if src.exists():
        shutil.rmtree(src)
    src.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(src, filter="data")
    for path in HARNESS:
        (src / path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / path, src / path)
    env = dict(os.environ, CARGO_TARGET_DIR=str(BASELINE_DIR / "target"))
    print(f"baseline: critter-learn at {BASELINE} (git archive), this tree's benchmark", flush=True)
    return bench_executable(src, env)


ROW = re.compile(
    r"^\s+(TD\(λ\)|GQ\(λ\))\s+(f64|fixed)\s+([0-9.]+)\s+([0-9]+)\s+\S+×\s+([0-9a-f]{16})",
    re.MULTILINE,
)
THESIS_ROW = re.compile(r"^\s+(f64|fixed)\s+([0-9.]+)\s", re.MULTILINE)


def run_part(executable: Path, *args: str) -> str:
    proc = subprocess.run(
        [str(executable), *args], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return proc.stdout


def side_by_side(new: Path, old: Path) -> None:
    """Both builds, alternately, one process per configuration (the machine's load at the
    moment falls on both alike)."""
    print(f"side by side with {BASELINE} (process CPU time, medians; ratio = {BASELINE} / this):")
    print("  nexting scale       ms per step    " + f"{BASELINE:>9}       this    ratio   weights")
    for kind in ("td", "gq"):
        for scalar in ("f64", "fixed"):
            rows = {}
            for label, exe in (("old", old), ("new", new)):
                match = ROW.search(run_part(exe, "nexting", kind, scalar))
                rows[label] = match
            if rows["old"] is None or rows["new"] is None:
                print(f"  {kind} {scalar}: no figure")
                continue
            o, n = rows["old"], rows["new"]
            same = "same" if o.group(5) == n.group(5) else "DIFFER"
            ratio = float(o.group(3)) / float(n.group(3))
            print(
                f"  {n.group(1):<8} {scalar:<6} {float(o.group(3)):>24.2f} "
                f"{float(n.group(3)):>10.2f} {ratio:>7.2f}×   {same}"
            )
    print("  thesis stream       µs per step " + f"{BASELINE:>9}       this    ratio")
    for scalar in ("f64", "fixed"):
        figures = []
        for exe in (old, new):
            match = THESIS_ROW.search(run_part(exe, "thesis", scalar))
            figures.append(float(match.group(2)) if match else float("nan"))
        print(
            f"  8 learners {scalar:<6} {figures[0]:>24.3f} {figures[1]:>10.3f} "
            f"{figures[0] / figures[1]:>7.2f}×"
        )


def callgrind_total(executable: Path, *args: str, env: dict[str, str] | None = None) -> int | None:
    """Instructions the whole run of `executable args` executes, counted by callgrind."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", str(executable),
             *args],
            cwd=ROOT,
            capture_output=True,
            check=True,
            env=None if env is None else {**os.environ, **env},
        )  # fmt: skip
        summary = re.search(r"^summary:\s+(\d+)", out.read_text(), re.MULTILINE)
    return None if summary is None else int(summary.group(1))


def instructions(executable: Path, scalar: str) -> float | None:
    total = callgrind_total(executable, "thesis", scalar)
    if total is None:
        return None
    return total / (THESIS_STEPS_IN_BENCH * REPEATS_IN_BENCH * LEARNERS)


# Nexting scale under callgrind: few learners (the instructions per learner-step do not depend
# on their number; their cache misses, which callgrind does not count, do).
NEXTING_LEARNERS_IN_CALLGRIND = 20
NEXTING_STEPS_IN_BENCH = 200


def nexting_instructions(executable: Path, kind: str, scalar: str) -> float | None:
    """Instructions per nexting learner-step, set-up included."""
    env = {"CRITTER_NEXTING_LEARNERS": str(NEXTING_LEARNERS_IN_CALLGRIND)}
    total = callgrind_total(executable, "nexting", kind, scalar, env=env)
    if total is None:
        return None
    return total / (NEXTING_LEARNERS_IN_CALLGRIND * NEXTING_STEPS_IN_BENCH)


def callgrind_instructions(executable: Path, baseline: Path | None) -> None:
    if shutil.which("valgrind") is None:
        print("instructions per learner-step: valgrind not installed, skipped")
        return
    print(
        "instructions per learner-step (callgrind, thesis stream, x86-64 build; "
        "includes tile coding and rewards):"
    )
    if baseline is not None:
        print(f"  scalar   {BASELINE:>8}     this")
    for scalar in ("f64", "fixed"):
        new = instructions(executable, scalar)
        if new is None:
            print(f"  {scalar}: no callgrind summary")
            continue
        if baseline is None:
            print(f"  {scalar:<6} {new:>8.0f}")
            continue
        old = instructions(baseline, scalar)
        print(f"  {scalar:<6} {old or float('nan'):>10.0f} {new:>8.0f}")
    print(
        f"instructions per learner-step at nexting scale (callgrind, "
        f"{NEXTING_LEARNERS_IN_CALLGRIND} learners × {NEXTING_STEPS_IN_BENCH} steps, set-up "
        "included; machine load does not move them):"
    )
    if baseline is not None:
        print(f"  learner  scalar {BASELINE:>9}      this    ratio")
    for kind in ("td", "gq"):
        for scalar in ("f64", "fixed"):
            new = nexting_instructions(executable, kind, scalar)
            if new is None:
                print(f"  {kind} {scalar}: no callgrind summary")
                continue
            if baseline is None:
                print(f"  {kind:<8} {scalar:<6} {new:>10.0f}")
                continue
            old = nexting_instructions(baseline, kind, scalar)
            ratio = (old or float("nan")) / new
            print(f"  {kind:<8} {scalar:<6} {old or float('nan'):>9.0f} {new:>9.0f} {ratio:>7.2f}×")


def python_replay() -> None:
    import critter_learn as cl

    steps = 114_000
    stream = cl.synthetic_thesis_stream(steps, seed=1)
    config = cl.synthetic_thesis_config(seed=2026)
    times = []
    for _ in range(5):
        coder = cl.TileCoder(
            config["tile_inputs"],
            bins=config["bins"],
            tilings=config["tilings"],
            n_actions=config["n_actions"],
        )
        bank = cl.Bank(coder, config["learners"], scalar="fixed")
        start = time.perf_counter()
        bank.run(stream["sensors"], stream["actions"], stream["behaviour"])
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    print(
        f"Python batch replay (Bank.run, fixed, {steps} steps × 8 learners, median of 5): "
        f"{median:.3f} s = {median / steps * 1e6:.2f} µs per step, "
        f"{steps * LEARNERS / median / 1e6:.2f} M learner-steps/s"
    )


def main() -> int:
    executable = cargo_bench()
    if executable is None:
        print("cargo bench failed")
        return 1
    memory_floor()
    baseline = None
    if "--no-baseline" not in sys.argv:
        baseline = baseline_executable()
        if baseline is None:
            print(f"baseline: the build of {BASELINE} failed; side-by-side figures skipped")
        else:
            side_by_side(executable, baseline)
    if "--no-callgrind" not in sys.argv and os.environ.get("CRITTER_BENCH_CALLGRIND", "1") != "0":
        callgrind_instructions(executable, baseline)
    python_replay()
    return 0


if __name__ == "__main__":
    sys.exit(main())
