"""Where the QEMU board's instructions go, per lockstep tick, by part of the firmware.

One lockstep run of the Ethernet image (`critter-qemu`, the one the tests and the demo run: a
host connected with the default telemetry, the robot learning) under QEMU's execution log
(`-d in_asm,exec,nochain`: every translated block's instructions once, and a line for every
block executed). Each executed block's instructions are counted at their addresses, and each
address is placed by its debug line info (addr2line, inlined frames included) in the part of
the firmware whose source it is: the network stack (smoltcp, the LAN9118 driver, the ports),
the robot bus (SLCAN text, frame decoding and the sample assembler, the port), the learners,
the host link (framing, HMAC, the port), the robot. memcpy and memset count for the part
that called them.

Under `-icount` a block that touches a device register before its end is abandoned at that
access and run again as a shorter block from its start; the abandoned run is not counted
(QEMU's instruction counter does not count it either). Ticks are counted by the robot bus's
frames (20 a tick). The total is checked against the loop-meter image's SysTick figure
(tests/bench/qemu_transport.py), which counts only the loop's busy passes.

    .venv/bin/python tests/bench/qemu_profile.py [--ticks N] [--functions] [--json]
"""

from __future__ import annotations

import collections
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TICKS = 800
# Ticks at the start left out: the boot, the handshake and the first ticks' set-up.
WARMUP_FRACTION = 0.4
# The robot bus's frames per lockstep tick: 16 sensor-sample frames, 3 motor statuses and
# the TickMarker.
BUS_FRAMES_PER_TICK = 20
# TB flag of a block that ends at a device access (QEMU's CF_LAST_IO).
CF_LAST_IO = 0x8000
# Functions listed under each part with --functions.
TOP_FUNCTIONS = 8
# The function the robot bus's port calls once for each frame it takes.
FRAME_ENTRY = "SlcanPort12answer_frame"
MEM_FUNCTIONS = re.compile(r"memcpy|memset|memclr|memmove|copy_forward|copy_backward|set_bytes")

sys.path.insert(0, str(ROOT / "tests" / "bench"))
import qemu_transport  # noqa: E402

# Each part: a name and the source paths (or crate names) whose code it is; first match wins.
PARTS: list[tuple[str, tuple[str, ...]]] = [
    ("network: smoltcp (TCP/IP)", ("smoltcp",)),
    ("network: LAN9118 driver", ("boards/qemu/src/lan9118.rs", "boards/qemu/src/checksum.rs")),
    ("network: TCP ports (net.rs)", ("boards/qemu/src/net.rs",)),
    ("bus: SLCAN text", ("protocol/src/slcan",)),
    ("bus: frames and sample assembly", ("protocol/src/bus.rs", "protocol/src/assembler.rs")),
    ("bus: port (bus_port.rs)", ("app/src/bus_port.rs",)),
    ("learners", ("firmware/learn/",)),
    ("host link: HMAC", ("sha2", "hmac", "digest", "subtle", "protocol/src/auth.rs")),
    (
        "host link: framing and encoding",
        ("cobs", "crc", "postcard", "serde", "protocol/src/link.rs", "protocol/src/messages.rs"),
    ),
    ("host link: port", ("app/src/host_port",)),
    (
        "robot: modes, decisions, log, safety",
        (
            "app/src/robot.rs",
            "app/src/step_log.rs",
            "app/src/thesis_bank.rs",
            "app/src/behaviour.rs",
            "app/src/safety.rs",
            "app/src/calibration.rs",
            "protocol/src/step_log",
            "app/src/firmware.rs",
        ),
    ),
    ("board loop and clock", ("boards/qemu/src/",)),
]


def part_of(frames: list[tuple[str, str]]) -> str:
    """The part of an address, given its inlined frames (innermost first): the innermost frame
    whose source is not the core library's."""
    own = [f for f in frames if "/rustc/" not in f[1]] or frames
    function, path = own[0]
    for name, needles in PARTS:
        if any(n in path or n in function for n in needles):
            return name
    return "other"


def addr2line(elf: Path, addrs: list[int]) -> dict[int, list[tuple[str, str]]]:
    tool = shutil.which("llvm-addr2line") or shutil.which("addr2line")
    if tool is None:
        raise RuntimeError("neither llvm-addr2line nor addr2line is installed (binutils)")
    out = subprocess.run(
        [tool, "-e", str(elf), "-a", "-f", "-i", "-C"],
        input="\n".join(hex(a) for a in addrs),
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()
    result: dict[int, list[tuple[str, str]]] = {}
    current: list[tuple[str, str]] = []
    i = 0
    while i < len(out):
        line = out[i]
        if line.startswith("0x"):
            current = []
            result[int(line, 16)] = current
            i += 1
        elif i + 1 < len(out):
            current.append((line, out[i + 1]))
            i += 2
        else:
            i += 1
    return result


def entry_address(elf: Path, needle: str) -> int:
    """The address of the one function whose (mangled) name holds `needle`."""
    tool = shutil.which("llvm-nm") or shutil.which("nm")
    if tool is None:
        raise RuntimeError("neither llvm-nm nor nm is installed (binutils)")
    out = subprocess.run([tool, str(elf)], capture_output=True, text=True, check=True).stdout
    found = [int(line.split()[0], 16) & ~1 for line in out.splitlines() if needle in line]
    if len(found) != 1:
        raise RuntimeError(f"{len(found)} functions named like {needle} in {elf}")
    return found[0]


def parse_log(log: Path, frame_entry: int) -> tuple[collections.Counter, int, int]:
    """Instructions executed at each address after the warm-up (memcpy and memset at the
    address that called them), and the bus frames seen after the warm-up and in all."""
    # A block's instructions by its host code address, which names one translation.
    blocks: dict[str, list[int]] = {}
    symbol_of: dict[str, str] = {}
    pending: list[int] | None = None
    pending_symbol = ""
    executions: list[tuple[str, int, bool]] = []
    with open(log, errors="replace") as f:
        for line in f:
            if line.startswith("IN: "):
                pending, pending_symbol = [], line[4:].strip()
            elif line.startswith("0x") and pending is not None:
                pending.append(int(line.split(":")[0], 16))
            elif line.startswith("Trace "):
                host = line.split()[2]
                fields = line.split("[")[1].split("]")[0].split("/")
                pc, cflags = int(fields[1], 16), int(fields[3], 16)
                if pending:
                    blocks[host], symbol_of[host] = pending, pending_symbol
                pending = None
                executions.append((host, pc, bool(cflags & CF_LAST_IO)))
    counts: collections.Counter = collections.Counter()
    start = int(len(executions) * WARMUP_FRACTION)
    bus_frames_all = bus_frames_window = 0
    caller: int | None = None
    for i, (host, pc, _) in enumerate(executions):
        symbol = symbol_of.get(host, "")
        block = blocks.get(host, [])
        # A block cut at a device access runs up to it; the access runs next as a block of
        # its own, and the rest of the block after it.
        if i + 1 < len(executions) and executions[i + 1][2]:
            cut_at = executions[i + 1][1]
            if cut_at in block:
                block = block[: block.index(cut_at)]
        if pc == frame_entry and block:
            bus_frames_all += 1
            bus_frames_window += i >= start
        if MEM_FUNCTIONS.search(symbol):
            if caller is None and i > 0:
                prev = blocks.get(executions[i - 1][0], [])
                caller = prev[-1] if prev else None
            if i >= start and caller is not None:
                counts[caller] += len(block)
            continue
        caller = None
        if i >= start:
            for a in block:
                counts[a] += 1
    return counts, bus_frames_window, bus_frames_all


def profile(ticks: int) -> dict:
    images = qemu_transport.build()
    elf = images["critter-qemu"]
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "exec.log"
        wrapper = Path(tmp) / "qemu-system-arm"
        real = shutil.which("qemu-system-arm")
        if real is None:
            raise RuntimeError("qemu-system-arm is not installed (make setup installs it)")
        wrapper.write_text(
            f'#!/bin/sh\nexec {real} -d in_asm,exec,nochain -D {log} "$@"\n', encoding="utf-8"
        )
        wrapper.chmod(0o755)
        old_path = os.environ["PATH"]
        os.environ["PATH"] = f"{tmp}{os.pathsep}{old_path}"
        try:
            qemu_transport.lockstep("eth", images, ticks)
        finally:
            os.environ["PATH"] = old_path
        counts, frames_window, frames_all = parse_log(log, entry_address(elf, FRAME_ENTRY))
    if frames_all < BUS_FRAMES_PER_TICK * ticks:
        raise RuntimeError(f"the run showed {frames_all} bus frames for {ticks} ticks")
    window_ticks = frames_window / BUS_FRAMES_PER_TICK
    lines = addr2line(elf, sorted(counts))
    parts: collections.Counter = collections.Counter()
    functions: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for a, n in counts.items():
        frames = lines.get(a, [("?", "?")])
        part = part_of(frames)
        parts[part] += n
        own = [f for f in frames if "/rustc/" not in f[1]] or frames
        functions[part][re.sub(r"::h[0-9a-f]{16}$", "", own[0][0])] += n
    per_tick = {k: v / window_ticks for k, v in parts.most_common()}
    top = {
        part: {f: n / window_ticks for f, n in c.most_common(TOP_FUNCTIONS)}
        for part, c in functions.items()
    }
    return {"ticks": ticks, "window_ticks": window_ticks, "per_tick": per_tick, "functions": top}


def main() -> int:
    args = sys.argv[1:]
    ticks = int(args[args.index("--ticks") + 1]) if "--ticks" in args else TICKS
    report = profile(ticks)
    meter = qemu_transport.meter_per_tick(
        qemu_transport.lockstep("eth", qemu_transport.build(), 3_000, True)[1]
    )
    report["meter_busy_per_tick"] = meter["busy"]
    if "--json" in args:
        print(json.dumps(report))
        return 0
    total = sum(report["per_tick"].values())
    print(
        f"QEMU board over Ethernet, instructions per lockstep tick by part, learning with a "
        f"host ({report['window_ticks']:.0f} ticks after the first {WARMUP_FRACTION:.0%}):"
    )
    for name, n in report["per_tick"].items():
        print(f"  {name:<40}{n:>8.0f}  {100 * n / total:5.1f}%  {100 * n * 100 / 168e6:.3f}%")
    print(f"  {'total':<40}{total:>8.0f}  (last column: share of a 168 MHz M4 at 100 ticks/s)")
    if "--functions" in args:
        for part in report["per_tick"]:
            print(f"  {part}: its costliest functions (inlined code counted where it came from)")
            for function, n in report["functions"][part].items():
                print(f"    {n:>8.0f}  {function[:100]}")
    print(
        f"  the loop-meter image's busy passes: {meter['busy']:.0f} instructions a tick "
        f"(the profile also counts the idle passes)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
