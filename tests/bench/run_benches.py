"""`make bench`: critter's benchmarks, each printing its own table.

Benchmarks measure; they never gate. Each entry is a command run from the repository root.
`--full` (`make bench-full`) runs the long tier instead.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CRITTER_MDP = [sys.executable, "-m", "critter", "mdp"]
FIGURE_4_2 = [*CRITTER_MDP, "figure-4-2", "--out", "target/bench/fig42.png"]
SETTLE_GQ = [*CRITTER_MDP, "settle-episodes", "--algorithm", "gq", "--episodes", "10000"]
SETTLE_TD_IS = [*CRITTER_MDP, "settle-episodes", "--algorithm", "td_is", "--alpha", "3e-4"]
SETTLE_TD_IS += ["--episodes", "1000000", "--scalar", "fixed", "--window", "10000"]

BENCHES: list[tuple[str, list[str]]] = [
    ("firmware memory (ELF sections)", [sys.executable, "tests/bench/firmware_memory.py"]),
    ("firmware CPU (QEMU -icount)", [sys.executable, "tests/bench/firmware_cpu.py"]),
    (
        "a 200-demon horde on the QEMU board, weights in PSRAM (QEMU -icount, SDRAM estimate)",
        [sys.executable, "tests/bench/horde_bench.py"],
    ),
    (
        "the production horde image: the whole firmware with 200 demons (QEMU -icount)",
        [sys.executable, "tests/bench/horde_loop.py"],
    ),
    (
        "QEMU board transports: Ethernet vs UART vs native (lockstep ticks/s, instructions)",
        [sys.executable, "tests/bench/qemu_transport.py"],
    ),
    (
        "QEMU board over Ethernet: instructions per lockstep tick by part of the firmware",
        [sys.executable, "tests/bench/qemu_profile.py", "--functions"],
    ),
    (
        "learner core (thesis stream, nexting scale, memory)",
        [sys.executable, "tests/bench/learner_bench.py"],
    ),
    ("simulator speed (lockstep ticks/s)", [sys.executable, "tests/bench/sim_speed.py"]),
    (
        "lockstep loop: simulator alone, native firmware strict and pipelined (idle, a host, "
        "learning, evaluating), QEMU",
        [sys.executable, "tests/bench/lockstep_speed.py"],
    ),
    (
        "simulator drift (100,000 thesis-behaviour decisions, minutes)",
        [sys.executable, "tests/bench/sim_drift.py"],
    ),
    ("host-link protocol (sizes, frames/s)", [sys.executable, "tests/bench/protocol.py"]),
    ("step-log pull over the 115,200-baud budget", [sys.executable, "tests/bench/log_pull.py"]),
    ("thesis Figure 4.2: random walk convergence times (Rust learners)", FIGURE_4_2),
    ("gridworld: episodes until GQ(0) settles on its fixed point (§6.2)", SETTLE_GQ),
    ("gridworld: episodes until TD(0)-IS settles (10^6 episodes, minutes)", SETTLE_TD_IS),
    (
        "thesis chapter 4 grid on Dask (350 M learner-steps, f64 and fixed, 1 vs 2 workers)",
        [sys.executable, "tests/bench/experiments_bench.py"],
    ),
]

# `make bench-full`: the long runs. Chapter 6 at the thesis's sizes from an empty cache
# (its timing is in the JSON it prints and in target/bench/experiments/chapter6.json).
CHAPTER_6 = [
    sys.executable,
    "-m",
    "critter",
    "experiment",
    "chapter6",
    "--out-dir",
    "target/bench/experiments",
    "--report",
    "target/bench/EXPERIMENTS.md",
    "--cache-dir",
    "target/bench/chapter6-cache",
]
BENCHES_FULL: list[tuple[str, list[str]]] = [
    ("thesis chapter 6 at full size (GQ(0), GQ(0.5) studies, TD(λ)-IS run)", CHAPTER_6),
]


def main() -> int:
    full = "--full" in sys.argv[1:]
    if full:
        import shutil

        shutil.rmtree(ROOT / "target/bench/chapter6-cache", ignore_errors=True)
    failed = []
    for name, cmd in BENCHES_FULL if full else BENCHES:
        print(f"\n=== {name} ===", flush=True)
        if subprocess.call(cmd, cwd=ROOT) != 0:
            failed.append(name)
    if failed:
        print(f"\nbenchmarks that failed to run: {', '.join(failed)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
