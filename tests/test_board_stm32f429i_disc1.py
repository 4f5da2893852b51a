"""The STM32F429I-DISC1 image fits its chip: read from the release ELF that `make test` builds.

The STM32F429ZI has 2 MiB of flash at 0x0800_0000, 192 KiB of SRAM at 0x2000_0000 and 64 KiB
of core-coupled RAM at 0x1000_0000 (the stack, firmware/boards/stm32f429i-disc1/memory.x); the
board's 8 MiB SDRAM at 0xD000_0000 holds the learner pool (the thesis bank) and the step log,
neither loaded from flash nor zeroed by the reset handler (the board starts the SDRAM first).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
from pathlib import Path

import pytest

import critter_learn
from critter_protocol import step_log

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "firmware_memory", ROOT / "tests" / "bench" / "firmware_memory.py"
)
assert _spec is not None and _spec.loader is not None
firmware_memory = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(firmware_memory)

pytestmark = pytest.mark.skipif(shutil.which("readelf") is None, reason="needs binutils readelf")

PACKAGE = "critter-board-stm32f429i-disc1"
BINARY = "critter-stm32f429i-disc1"
FLASH = (0x0800_0000, 2 * 1024 * 1024)
SRAM = (0x2000_0000, 192 * 1024)
CCM = (0x1000_0000, 64 * 1024)
SDRAM = (0xD000_0000, 8 * 1024 * 1024)
# critter_learn::ThesisBank as the bindings measure it on this 64-bit host (406,136 bytes); on the
# 32-bit Cortex-M its few usize fields are half as wide, so the board's bank is a little smaller.
HOST_THESIS_BANK_BYTES = critter_learn.THESIS_BANK_BYTES


def inside(region: tuple[int, int], addr: int, size: int) -> bool:
    return region[0] <= addr and addr + size <= region[0] + region[1]


@pytest.fixture(scope="module")
def elf() -> Path:
    """The release image; cargo does nothing when `make test`'s cross build made it already."""
    env = {**os.environ, "CRITTER_ALLOW_DEV_KEY": "1"}
    env.pop("CRITTER_KEY_FILE", None)
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", PACKAGE, "--target", firmware_memory.THUMB],
        cwd=ROOT,
        env=env,
        check=True,
    )
    return firmware_memory.elf_path(BINARY)


def test_flash_holds_code_constants_and_initial_data(elf: Path) -> None:
    table = firmware_memory.section_table(elf)
    for name in (".vector_table", ".text", ".rodata"):
        addr, size, _ = table[name]
        assert inside(FLASH, addr, size), (name, hex(addr), size)
    assert table[".vector_table"][0] == FLASH[0], "the Cortex-M boots from the vector table"
    flash = firmware_memory.memory_report(elf)["flash"]
    assert flash <= FLASH[1], flash


def test_on_chip_ram_fits_the_sram_and_the_stack_has_the_ccm(elf: Path) -> None:
    table = firmware_memory.section_table(elf)
    for name in (".data", ".bss", ".uninit"):
        addr, size, _ = table[name]
        assert inside(SRAM, addr, size), (name, hex(addr), size)
    report = firmware_memory.memory_report(elf)
    assert report["static_ram"] <= SRAM[1], report
    sym = firmware_memory.symbols(elf)
    assert sym["_stack_start"][0] == CCM[0] + CCM[1]
    assert sym["_stack_end"][0] == CCM[0]
    assert report["stack_reserve"] == CCM[1]
    # Nothing else is placed in the CCM: the whole of it is the stack.
    assert not any(inside(CCM, addr, size) and size for addr, size, _ in table.values())


def test_the_thesis_bank_and_the_step_log_live_in_sdram(elf: Path) -> None:
    table = firmware_memory.section_table(elf)
    sym = firmware_memory.symbols(elf)
    bank = [(v, s) for name, (v, s) in sym.items() if "sdram4BANK" in name]
    assert len(bank) == 1, "one static bank"
    bank_addr, bank_size = bank[0]
    assert HOST_THESIS_BANK_BYTES - 1024 <= bank_size <= HOST_THESIS_BANK_BYTES, bank_size
    assert inside(SDRAM, bank_addr, bank_size)
    pool_addr, pool_size, pool_type = table[".sdram_pool"]
    assert pool_type == "NOBITS", "the pool is written at boot, after the SDRAM starts"
    assert pool_addr == SDRAM[0] and inside((pool_addr, pool_size), bank_addr, bank_size)
    log_addr, log_size, log_type = table[".log"]
    assert log_type == "NOBITS"
    assert inside(SDRAM, log_addr, log_size)
    assert log_addr >= pool_addr + pool_size, "the step log keeps its own region"
    decisions = log_size // step_log.CHUNK_BYTES * step_log.RECORDS_PER_CHUNK
    assert decisions >= 70_000, decisions


def test_nothing_in_sdram_is_loaded_from_flash(elf: Path) -> None:
    out = subprocess.run(["readelf", "-lW", str(elf)], capture_output=True, text=True, check=True)
    for line in out.stdout.splitlines():
        fields = line.split()
        if fields and fields[0] == "LOAD":
            vaddr, filesz = int(fields[2], 16), int(fields[4], 16)
            assert not (inside(SDRAM, vaddr, 1) and filesz), line
