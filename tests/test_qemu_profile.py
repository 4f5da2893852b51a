"""The QEMU execution-log profiler (tests/bench/qemu_profile.py) counts what QEMU's instruction
counter counts: blocks cut at a device access count up to the access, memcpy counts for its
caller, the warm-up is left out and the bus frames are counted at their function's entry."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_profiler():
    sys.path.insert(0, str(ROOT / "tests" / "bench"))
    spec = importlib.util.spec_from_file_location(
        "qemu_profile", ROOT / "tests/bench/qemu_profile.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def block(symbol: str, addrs: list[int]) -> str:
    lines = [f"IN: {symbol}"] + [f"0x{a:08x}:  0000       nop" for a in addrs]
    return "\n".join(lines) + "\n\n"


def trace(host: str, pc: int, symbol: str, cflags: int = 0xFF020200) -> str:
    return f"Trace 0: {host} [00800408/{pc:08x}/00000110/{cflags:08x}] {symbol}\n"


def test_cut_blocks_memcpy_callers_and_frames(tmp_path: Path) -> None:
    prof = load_profiler()
    log = tmp_path / "exec.log"
    text = ""
    # Warm-up: ten executions of a block that must not be counted.
    text += block("boot", [0x10, 0x12])
    text += "".join(trace("0xa0", 0x10, "boot") for _ in range(10))
    # A four-instruction block cut at its third instruction (a device access), which then runs
    # alone with CF_LAST_IO, and the rest of the block after it.
    text += block("driver", [0x100, 0x102, 0x104, 0x106])
    text += trace("0xb0", 0x100, "driver")
    text += block("driver", [0x104])
    text += trace("0xb1", 0x104, "driver", cflags=0xFF038201)
    text += block("driver", [0x106])
    text += trace("0xb2", 0x106, "driver")
    # A caller whose last instruction calls memcpy, which runs two blocks of 3 and 2.
    text += block("caller", [0x200, 0x202])
    text += trace("0xc0", 0x200, "caller")
    text += block("memcpy", [0x300, 0x302, 0x304])
    text += trace("0xd0", 0x300, "memcpy")
    text += block("memcpy", [0x306, 0x308])
    text += trace("0xd1", 0x306, "memcpy")
    # The bus frame entry, twice.
    text += block("on_frame", [0x400])
    text += trace("0xe0", 0x400, "on_frame") * 2
    log.write_text(text)
    # The warm-up fraction leaves out the first 10 of the 18 executions.
    prof.WARMUP_FRACTION = 10 / 18
    counts, frames_window, frames_all = prof.parse_log(log, 0x400)
    assert 0x10 not in counts
    assert counts[0x100] == 1 and counts[0x102] == 1
    assert counts[0x104] == 1 and counts[0x106] == 1
    # memcpy's five instructions count at the caller's last instruction, with its own.
    assert counts[0x202] == 1 + 5 and counts[0x200] == 1
    assert 0x300 not in counts
    assert counts[0x400] == 2
    assert (frames_window, frames_all) == (2, 2)


def test_parts_are_found_by_source_path() -> None:
    prof = load_profiler()
    rustc = "/rustc/abc/library/core/src/ptr/mod.rs:10"
    smoltcp = "/root/.cargo/registry/src/x/smoltcp-0.14.0/src/wire/ip.rs:787"
    assert prof.part_of([("core::ptr::read", rustc), ("smoltcp::wire::ip::checksum", smoltcp)]) == (
        "network: smoltcp (TCP/IP)"
    )
    learn = "/work/critter/firmware/learn/src/trace.rs:100"
    assert prof.part_of([("critter_learn::trace::merge", learn)]) == "learners"
    assert prof.part_of([("mystery", "/elsewhere/x.rs:1")]) == "other"
