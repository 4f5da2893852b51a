"""The QEMU firmware with the thesis bank fits the 512 KiB on-chip RAM budget (issue 6).

Read from the release ELF: .data + .bss + .uninit + the stack reserve, the step log's own PSRAM
region excluded. Also checks the log region is where the board puts it and large enough for a
100,000-decision run.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pytest

from critter_protocol import step_log

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location(
    "firmware_memory", ROOT / "tests" / "bench" / "firmware_memory.py"
)
assert _spec is not None and _spec.loader is not None
firmware_memory = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(firmware_memory)

pytestmark = pytest.mark.skipif(shutil.which("readelf") is None, reason="needs binutils readelf")


@pytest.fixture(scope="module")
def elf() -> Path:
    return firmware_memory.build()


def test_on_chip_ram_within_512_kib(elf: Path) -> None:
    report = firmware_memory.memory_report(elf)
    assert report["stack_reserve"] >= 16 * 1024, "memory.x must reserve a stack"
    assert report["bss"] > 0
    assert report["on_chip_ram"] <= 512 * 1024, report


def test_step_log_lives_in_its_own_region_and_holds_100k_decisions(elf: Path) -> None:
    sections = firmware_memory.symbols(elf)
    start = sections["__slog"][0]
    end = sections["__elog"][0]
    assert start == 0x2100_0000, "PSRAM of mps2-an386"
    # Every record holds all 46 raw sensors (critter_protocol.step_log).
    decisions = (end - start) // step_log.CHUNK_BYTES * step_log.RECORDS_PER_CHUNK
    assert decisions >= 100_000, decisions
