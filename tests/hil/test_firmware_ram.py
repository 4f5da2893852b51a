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


def test_the_horde_image_holds_its_pool_and_log_in_psram() -> None:
    """critter-qemu-horde: the 200-demon pool (92 control slots of the thesis coder, 108
    prediction slots of its one-action twin) after a 9 MiB step log, all inside the 16 MiB
    PSRAM, and the on-chip budget kept for the rest."""
    elf = firmware_memory.build("critter-qemu-horde")
    report = firmware_memory.memory_report(elf)
    assert report["on_chip_ram"] <= 512 * 1024, report
    table = firmware_memory.section_table(elf)
    log_at, log_size, _ = table[".log"]
    pool_at, pool_size, _ = table[".horde"]
    assert log_at == 0x2100_0000 and pool_at >= log_at + log_size
    assert pool_at + pool_size <= 0x2100_0000 + 16 * 1024 * 1024
    # The pool's size is the demons' slots: each control slot holds 2 × 6,156 weights and a
    # trace of 128 entries, each prediction slot 2 × 2,050 weights and 702 entries.
    symbols = firmware_memory.symbols(elf)
    control = next(v for k, v in symbols.items() if "CONTROL_POOL" in k)[1]
    prediction = next(v for k, v in symbols.items() if "PREDICTION_POOL" in k)[1]
    assert control % 92 == 0 and prediction % 108 == 0
    assert control // 92 > 2 * 6156 * 4 and prediction // 108 > 2 * 2050 * 4
    assert control + prediction <= pool_size
    decisions = log_size // step_log.CHUNK_BYTES * step_log.RECORDS_PER_CHUNK
    assert decisions >= 90_000, decisions
