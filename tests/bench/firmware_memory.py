"""Flash and RAM of the QEMU firmware image, read from its ELF section headers and symbols.

On-chip RAM counts .data + .bss + .uninit + the stack reserve (`_stack_reserve`, set in
firmware/boards/qemu/memory.x; the linker refuses an image that leaves less than that free).
The step log's own region (.log, in PSRAM at 0x21000000 as external memory would be on a real
board) is reported apart and not counted. Flash counts .vector_table + .text + .rodata + .data
(the initial values of .data live in flash).

    .venv/bin/python tests/bench/firmware_memory.py [--no-build] [--json]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from critter_protocol import step_log
from critter_protocol.sensors import SENSOR_COUNT

ROOT = Path(__file__).resolve().parents[2]
THUMB = "thumbv7em-none-eabihf"
ON_CHIP_RAM_BUDGET = 512 * 1024


def target_dir() -> Path:
    return Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))


def elf_path(binary: str = "critter-qemu") -> Path:
    return target_dir() / THUMB / "release" / binary


def build(binary: str = "critter-qemu") -> Path:
    cmd = ["cargo", "build", "--release", "-q", "-p", "critter-board-qemu", "--bin", binary]
    subprocess.run(
        [*cmd, "--target", THUMB],
        cwd=ROOT,
        check=True,
    )
    return elf_path(binary)


def section_sizes(elf: Path) -> dict[str, int]:
    """Section name -> size, from `section_table`."""
    return {name: size for name, (_, size, _) in section_table(elf).items()}


def section_table(elf: Path) -> dict[str, tuple[int, int, str]]:
    """Section name -> (address, size, type), parsed from `readelf -SW`."""
    out = subprocess.run(["readelf", "-SW", str(elf)], capture_output=True, text=True, check=True)
    table = {}
    for line in out.stdout.splitlines():
        line = line.strip()
        if not line.startswith("["):
            continue
        fields = line.split("]", 1)[1].split()
        if len(fields) >= 5 and fields[0].startswith("."):
            table[fields[0]] = (int(fields[2], 16), int(fields[4], 16), fields[1])
    return table


def symbols(elf: Path) -> dict[str, tuple[int, int]]:
    """Symbol name -> (value, size), from `readelf -sW`."""
    out = subprocess.run(["readelf", "-sW", str(elf)], capture_output=True, text=True, check=True)
    table = {}
    for line in out.stdout.splitlines():
        fields = line.split()
        if len(fields) >= 8 and fields[0].endswith(":"):
            try:
                table[fields[7]] = (int(fields[1], 16), int(fields[2], 0))
            except ValueError:
                continue
    return table


def memory_report(elf: Path) -> dict[str, int]:
    s = section_sizes(elf)
    sym = symbols(elf)
    stack_reserve = sym.get("_stack_reserve", (0, 0))[0]
    static_ram = sum(s.get(n, 0) for n in (".data", ".bss", ".uninit"))
    return {
        "flash": sum(s.get(n, 0) for n in (".vector_table", ".text", ".rodata", ".data")),
        "data": s.get(".data", 0),
        "bss": s.get(".bss", 0),
        "uninit": s.get(".uninit", 0),
        "stack_reserve": stack_reserve,
        "static_ram": static_ram,
        "on_chip_ram": static_ram + stack_reserve,
        "on_chip_ram_budget": ON_CHIP_RAM_BUDGET,
        "log_region": s.get(".log", 0),
        "log_decisions": s.get(".log", 0) // step_log.CHUNK_BYTES * step_log.RECORDS_PER_CHUNK,
    }


def largest_statics(elf: Path, count: int = 6) -> list[tuple[str, int]]:
    """The largest objects in RAM (address in 0x2000_0000..0x2008_0000)."""
    rows = [
        (name, size)
        for name, (value, size) in symbols(elf).items()
        if 0x2000_0000 <= value < 0x2008_0000 and size > 0
    ]
    return sorted(rows, key=lambda r: -r[1])[:count]


def main() -> int:
    args = sys.argv[1:]
    elf = elf_path() if "--no-build" in args else build()
    report = memory_report(elf)
    if "--json" in args:
        print(json.dumps(report))
        return 0
    print(f"{'section':<16}{'bytes':>10}")
    for name, size in sorted(section_sizes(elf).items()):
        if size and not name.startswith((".debug", ".comment", ".ARM.attributes", ".sym", ".str")):
            print(f"{name:<16}{size:>10}")
    print(f"flash: {report['flash']} bytes ({report['flash'] / 1024:.1f} KiB)")
    print(
        f"on-chip RAM: {report['on_chip_ram']} bytes ({report['on_chip_ram'] / 1024:.1f} KiB of "
        f"512 KiB) = .data {report['data']} + .bss {report['bss']} + .uninit {report['uninit']}"
        f" + stack reserve {report['stack_reserve']}"
    )
    print(
        f"step-log region (PSRAM, not counted): {report['log_region']} bytes = "
        f"{report['log_decisions']} decisions ({step_log.RECORDS_PER_CHUNK} records of "
        f"{step_log.RECORD_BYTES} bytes, all {SENSOR_COUNT} sensors, per "
        f"{step_log.CHUNK_BYTES}-byte chunk)"
    )
    print("largest statics in RAM:")
    for name, size in largest_statics(elf):
        print(f"  {size:>8}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
