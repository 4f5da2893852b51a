"""The QEMU board's transports side by side (issue 14): lockstep ticks per second, instructions
per tick under -icount and the network stack's share of them, RAM and flash of each image.

1. Lockstep ticks/s (wall), each the median of REPEATS rounds run one after the other in each
   round: the simulator alone on its bus (critter-sim's BufferedSlcanBus to a stub peer process
   that answers like the firmware, tests/bench/sim_speed.py), the native build, the QEMU image
   over Ethernet and the QEMU image over its UARTs. Every board runs the same: a host connected
   (signed keep-alives every 100 ms, StateDrops at the default telemetry rate read), the robot
   learning, `critter-sim run --lockstep` over SLCAN on TCP, started by run-qemu.sh (the same
   QEMU flags as the tests).
2. Instructions per tick (the run of median busy instructions of REPEATS): the same runs on
   the loop-meter images (`critter-qemu-eth-meter`,
   `critter-qemu-uart-meter`, firmware/boards/qemu/src/serve.rs), whose main loop reads SysTick
   around its two parts, the network (smoltcp's poll of the LAN9118 and the ports' upkeep) and
   the app (`Firmware::poll`: SLCAN, learners, host link, the socket or UART reads and writes),
   and reports through semihosting. Under -icount shift=0 a SysTick count is 40 instructions.
   A turn is busy if it moved an Ethernet frame or a byte; idle turns are the wait for input.
3. RAM and flash of both images from their ELF sections (tests/bench/firmware_memory.py).

    .venv/bin/python tests/bench/qemu_transport.py [--repeats N] [--json]
"""

from __future__ import annotations

import importlib.util
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
THUMB = "thumbv7em-none-eabihf"
REPEATS = 3
TICKS = {"native": 5_000, "eth": 5_000, "uart": 300}
METER_TICKS = {"eth": 3_000, "uart": 520}
INSTRUCTIONS_PER_COUNT = 40
M4_HZ = 168_000_000
ROBOT_TICKS_PER_S = 100


def load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


hil = load("hil_conftest", ROOT / "tests" / "hil" / "conftest.py")
firmware_memory = load("firmware_memory", ROOT / "tests" / "bench" / "firmware_memory.py")
sim_speed = load("sim_speed", ROOT / "tests" / "bench" / "sim_speed.py")


def build() -> dict[str, Path]:
    bins = [
        "critter-qemu",
        "critter-qemu-uart",
        "critter-qemu-eth-meter",
        "critter-qemu-uart-meter",
    ]
    args = ["-p", "critter-board-qemu", "--target", THUMB]
    for b in bins:
        args += ["--bin", b]
    hil.cargo_build(args)
    hil.cargo_build(["-p", "critter-board-native"])
    images = {b: hil.target_dir() / THUMB / "release" / b for b in bins}
    images["native"] = hil.target_dir() / "release" / "critter-native"
    return images


def start(board: str, images: dict[str, Path], meter: bool = False):
    if board == "native":
        return hil.start_native(images["native"])
    name = {"eth": "critter-qemu", "uart": "critter-qemu-uart"}[board]
    if meter:
        name = f"critter-qemu-{board}-meter"
    return hil.start_qemu(images[name], board)


def lockstep(board: str, images: dict[str, Path], ticks: int, meter: bool = False):
    """One lockstep run with a learning robot and a host; (ticks/s, the board's stdout)."""
    proc, host_port, bus_port = start(board, images, meter)
    try:
        robot = hil.handshake(host_port, proc, timeout=10.0)
        robot.command(hil.Command.SetMode(mode=hil.Mode.Learn()))
        # The UART path can take seconds for a tick on a loaded machine.
        sim = hil.start_sim(bus_port, ticks=ticks, reply_timeout=60.0)
        while sim.poll() is None:
            robot.pump(0.2)
        out, err = sim.communicate()
        if sim.returncode != 0:
            raise RuntimeError(f"critter-sim failed on {board}: {err.strip()}")
        summary = json.loads(out.strip().splitlines()[-1])
        assert robot.status().tick == ticks - 1
    finally:
        hil.stop_process(proc)
    board_out = proc.stdout.read() if proc.stdout else ""
    return summary["ticks_per_s"], board_out


def loop_rows(board_out: str) -> list[dict[str, int]]:
    """The meter image's `LOOP key=value ...` reports, in order."""
    return [
        {k: int(v) for k, v in (f.split("=") for f in line.split()[1:])}
        for line in board_out.splitlines()
        if line.startswith("LOOP ")
    ]


def meter_per_tick(board_out: str) -> dict[str, float]:
    """Per-tick figures between the first and the last LOOP report."""
    rows = loop_rows(board_out)
    # The first report comes at the first tick, then one every 250 ticks.
    first, last = rows[0], rows[-1]
    if last["tick"] <= first["tick"]:
        raise RuntimeError(f"the meter image reported no ticks: {board_out[-500:]}")
    d = {k: last[k] - first[k] for k in first}
    if any(v < 0 for v in d.values()):
        raise RuntimeError(f"a meter counter went backwards between its reports: {d}")
    ticks = d["tick"]
    per_tick = {k: d[k] * INSTRUCTIONS_PER_COUNT / ticks for k in ("net_busy", "app_busy")}
    per_tick["busy"] = per_tick["net_busy"] + per_tick["app_busy"]
    per_tick["net_share"] = per_tick["net_busy"] / per_tick["busy"]
    per_tick["rx_frames"] = d["rx_frames"] / ticks
    per_tick["tx_frames"] = d["tx_frames"] / ticks
    per_tick["frames"] = per_tick["rx_frames"] + per_tick["tx_frames"]
    per_tick["busy_turns"] = d["busy_turns"] / ticks
    per_tick["idle_turns"] = d["idle_turns"] / ticks
    idle = (d["net_idle"] + d["app_idle"]) * INSTRUCTIONS_PER_COUNT
    per_tick["per_idle_turn"] = idle / max(d["idle_turns"], 1)
    per_tick["ticks"] = ticks
    return per_tick


def main() -> int:
    args = sys.argv[1:]
    repeats = int(args[args.index("--repeats") + 1]) if "--repeats" in args else REPEATS
    images = build()
    rates: dict[str, list[float]] = {"sim": [], "native": [], "eth": [], "uart": []}
    for _ in range(repeats):
        rates["sim"].append(sim_speed.buffered_slcan()[0])
        for board in ("native", "eth", "uart"):
            rates[board].append(lockstep(board, images, TICKS[board])[0])
    meters, meter_runs = {}, {}
    for board in ("eth", "uart"):
        # How the simulator's writes fall into segments moves the count by a few hundred
        # between runs: the run of median busy instructions stands for the board.
        meter_runs[board] = sorted(
            (
                meter_per_tick(lockstep(board, images, METER_TICKS[board], True)[1])
                for _ in range(repeats)
            ),
            key=lambda m: m["busy"],
        )
        meters[board] = meter_runs[board][len(meter_runs[board]) // 2]
    memory = {
        "eth": firmware_memory.memory_report(images["critter-qemu"]),
        "uart": firmware_memory.memory_report(images["critter-qemu-uart"]),
    }
    medians = {k: statistics.median(v) for k, v in rates.items()}
    report = {
        "ticks_per_s": medians,
        "runs": rates,
        "per_tick": meters,
        "per_tick_runs": meter_runs,
        "memory": memory,
    }
    if "--json" in args:
        print(json.dumps(report))
        return 0
    with open("/proc/loadavg") as f:
        load_avg = f.read().split()[0]
    print(f"lockstep ticks/s, median of {repeats} rounds side by side (load average {load_avg}):")
    names = {
        "sim": "simulator alone (BufferedSlcanBus, stub peer)",
        "native": "native build",
        "eth": "QEMU over Ethernet (LAN9118 + smoltcp)",
        "uart": "QEMU over the UARTs",
    }
    for k, name in names.items():
        runs = ", ".join(f"{r:.0f}" for r in rates[k])
        print(f"  {name:<48}{medians[k]:>8.0f}   ({runs})")
    print(
        f"  QEMU over Ethernet / native: {medians['eth'] / medians['native']:.2f}; "
        f"/ QEMU over the UARTs: {medians['eth'] / medians['uart']:.0f}x"
    )
    print(
        f"instructions per lockstep tick (-icount, learning, host connected), the run of median "
        f"busy instructions of {repeats}:"
    )
    for board in ("eth", "uart"):
        m = meters[board]
        runs = ", ".join(f"{r['busy']:.0f}" for r in meter_runs[board])
        print(
            f"  {names[board]:<48}{m['busy']:>8.0f} ({runs}) = network {m['net_busy']:.0f} "
            f"({100 * m['net_share']:.1f}%) + app {m['app_busy']:.0f}; "
            f"{m['frames']:.1f} frames ({m['rx_frames']:.2f} in, {m['tx_frames']:.2f} out), "
            f"{m['busy_turns']:.1f} busy and {m['idle_turns']:.0f} "
            f"idle loop turns per tick ({m['per_idle_turn']:.0f} instructions each), "
            f"over {m['ticks']} ticks"
        )
    eth = meters["eth"]
    share = eth["net_busy"] * ROBOT_TICKS_PER_S / M4_HZ
    print(
        f"  the network stack at 100 ticks/s on a 168 MHz M4: {100 * share:.3f}% of the CPU; "
        f"the whole loop over Ethernet {100 * eth['busy'] * ROBOT_TICKS_PER_S / M4_HZ:.3f}%"
    )
    print("memory (ELF sections; on-chip RAM = .data + .bss + .uninit + stack reserve):")
    for board in ("eth", "uart"):
        r = memory[board]
        print(
            f"  {names[board]:<48}RAM {r['on_chip_ram']:>7} B ({r['on_chip_ram'] / 1024:.1f} KiB "
            f"of 512 KiB), flash {r['flash']:>7} B ({r['flash'] / 1024:.1f} KiB)"
        )
    d_ram = memory["eth"]["on_chip_ram"] - memory["uart"]["on_chip_ram"]
    d_flash = memory["eth"]["flash"] - memory["uart"]["flash"]
    print(f"  Ethernet adds RAM {d_ram} B ({d_ram / 1024:.1f} KiB), flash {d_flash} B")
    return 0


if __name__ == "__main__":
    sys.exit(main())
