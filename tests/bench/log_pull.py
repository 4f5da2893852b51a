"""Step-log pull throughput over the 115,200-baud link budget, and the time a 100,000-decision
log takes to pull.

The native firmware learns a log of DECISIONS decisions against the simulator in lockstep; then
the simulator runs on the 10 ms wall clock (a robot's own pace, so telemetry runs at its default
rate, 50 StateDrops/s) and `critter logs pull` runs as a user runs it, as a subprocess, through
a relay paced at 11,520 bytes/s each way (115,200 baud, 10 bits a byte), and directly on
loopback. Medians of REPEATS pulls each, side by side in one run. Throughput is log bytes per
second of pull; efficiency is that over the link's 11,520 bytes/s.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "hil"))

from conftest import (  # noqa: E402
    DEV_KEY_FILE,
    cargo_build,
    start_native,
    start_sim,
    stop_process,
    target_dir,
)
from critter.fault_proxy import FaultProxy  # noqa: E402

DECISIONS = 1_000
REPEATS = 3
BAUD = 115_200
LINK_BYTES_PER_S = BAUD / 10
TARGET_DECISIONS = 100_000
BIN = Path(sys.executable).parent


def critter(env: dict, *args: str) -> dict:
    out = subprocess.run(
        [str(BIN / "critter"), *args, "--json"], env={**os.environ, **env}, cwd=ROOT,
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if out.returncode != 0:
        raise SystemExit(f"critter {' '.join(args)} failed: {out.stderr.strip()}")
    return json.loads(out.stdout)


def realtime_sim(bus_port: int) -> subprocess.Popen:
    sim = shutil.which("critter-sim") or str(BIN / "critter-sim")
    cmd = [sim, "run", "--scenario", "lab", "--seed", "1", "--bus", "slcan"]
    cmd += ["--channel", f"socket://127.0.0.1:{bus_port}", "--realtime"]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def main() -> int:
    cargo_build(["-p", "critter-board-native"])
    proc, host_port, bus_port = start_native(target_dir() / "release" / "critter-native")
    env = {"CRITTER_LINK": f"tcp://127.0.0.1:{host_port}", "CRITTER_KEY": str(DEV_KEY_FILE)}
    work = Path(tempfile.mkdtemp(prefix="critter-bench-"))
    sim = start_sim(bus_port)
    try:
        critter(env, "learn", "--decisions", str(DECISIONS), "--timeout", "600")
        sim.send_signal(signal.SIGTERM)
        stop_process(sim)
        sim = realtime_sim(bus_port)
        time.sleep(1.0)
        proxy = FaultProxy(
            ("127.0.0.1", host_port), drop=0.0, corrupt=0.0, rate_bytes_per_s=LINK_BYTES_PER_S
        ).start()
        paced_env = {**env, "CRITTER_LINK": f"tcp://127.0.0.1:{proxy.port}"}
        rows = {"115,200-baud pace": [], "loopback": []}
        size = records = 0
        for i in range(REPEATS):
            for name, e in (("115,200-baud pace", paced_env), ("loopback", env)):
                out = work / f"{i}-{name[:4]}.parquet"
                r = critter(e, "logs", "pull", str(out))
                rows[name].append(r["bytes"] / r["seconds"])
                size, records = r["bytes"], r["records"]
        proxy.stop()
    finally:
        stop_process(sim)
        stop_process(proc)
        shutil.rmtree(work, ignore_errors=True)
    per_decision = size / records
    print(
        f"log: {records} records, {size} bytes ({per_decision:.2f} bytes per decision with "
        f"chunk headers); telemetry at its default period; medians of {REPEATS} pulls"
    )
    print(f"{'link':<20}{'log bytes/s':>14}{'of 11,520 B/s':>16}{'100,000 decisions':>20}")
    for name, rates in rows.items():
        rate = statistics.median(rates)
        t = TARGET_DECISIONS * per_decision / rate
        share = f"{rate / LINK_BYTES_PER_S:.3f}" if name != "loopback" else "-"
        print(f"{name:<20}{rate:>14,.0f}{share:>16}{t:>18,.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
