"""The 200-demon horde of issue 16 on the Cortex-M4F, its weights in external RAM.

Runs `critter-qemu-horde-bench` (firmware/boards/qemu/src/bin/horde_bench.rs) on mps2-an386
under `-icount shift=0,align=off,sleep=off` (one SysTick count = 40 instructions): 92
Greedy-GQ(λ) control demons on the thesis coder and 108 TD(λ) nexting predictions on its
one-action twin, their slots in the board's PSRAM (memory.x's `.horde`), learning from the
seeded synthetic thesis stream. It reports:

- instructions per decision for the whole horde and per demon-step by kind (medians over 200
  decisions after 150 of warm-up), and the horde's share of a 168 MHz Cortex-M4 at 10
  decisions/s (goal: at most 10%), counting one cycle per instruction as QEMU does;
- RAM per demon by kind and the external-RAM total, from the image's ELF;
- external-RAM accesses per demon-step, counted analytically from the update's code
  (learner.rs `update_checked`, trace.rs `merge_forward`) and the mean trace lengths the image
  measured, and the cycles that would add on the STM32F429I-DISC1's SDRAM (`SDRAM` below);
- the largest horde that fits the time budget and the largest that fits the external RAM
  beside the step log, on the QEMU board and on the STM32F429I-DISC1.

    .venv/bin/python tests/bench/horde_bench.py [--json]
"""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location(
    "firmware_memory", ROOT / "tests" / "bench" / "firmware_memory.py"
)
assert _spec is not None and _spec.loader is not None
firmware_memory = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(firmware_memory)

CPU_HZ = 168_000_000
DECISIONS_PER_S = 10
GOAL_SHARE_PERCENT = 10.0
BUDGET = CPU_HZ // DECISIONS_PER_S * GOAL_SHARE_PERCENT / 100  # cycles per decision
MIB = 1024 * 1024
PSRAM_BYTES = 16 * MIB  # mps2-an386 (firmware/boards/qemu/memory.x)
DISC1_SDRAM_BYTES = 8 * MIB  # firmware/boards/stm32f429i-disc1/memory.x
DISC1_SDRAM_RS = ROOT / "firmware/boards/stm32f429i-disc1/src/sdram.rs"

# The STM32F429I-DISC1's SDRAM as the board starts it: stm32-fmc 0.4's IS42S16400J-7 (tRP =
# tRCD = 2 SDCLK, 16-bit data bus, so a 32-bit word is 2 beats), SDCLK = HCLK/2, and CAS
# latency 3 (ST's STM32F429I-Discovery BSP value; stm32-fmc programs 2, so this errs slow).
# A read stalls the core for its whole latency: a row miss (precharge, activate, CAS, 2 beats)
# takes (2 + 2 + 3 + 2) · 2 = 18 HCLK, a row hit (CAS, 2 beats) 10. Writes go through the
# FMC's write FIFO (16 words on the F42x, RM0090 §37.3) and cost their 2 beats, 4 HCLK. One
# cycle of each access is already in the instruction count. Weight reads and writes land on
# scattered rows (a row holds 512 bytes; a demon's θ spans 24 KiB): row misses. Trace entries
# and learner state are read in order: row hits.
SDRAM = {"read_miss": 18, "read_hit": 10, "write": 4}
# Learner state read and written per update besides weights and trace (configuration,
# coefficients, the rounding generator, counters, the slot's reward): an estimate from the
# fields update_checked and Bank::step touch.
STATE_READS, STATE_WRITES = 40, 16
ACTIVE = 6  # active features per state (4 tilings, last action, bias)


def run_bench(elf: Path) -> dict[str, int]:
    cmd = ["qemu-system-arm", "-machine", "mps2-an386", "-cpu", "cortex-m4", "-nographic"]
    cmd += ["-monitor", "none", "-semihosting-config", "enable=on,target=native"]
    cmd += ["-icount", "shift=0,align=off,sleep=off", "-kernel", str(elf)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=True)
    values = {}
    for line in out.stdout.splitlines():
        if line.startswith("BENCH ") and "=" in line:
            key, value = line[6:].split("=", 1)
            values[key] = int(value)
    if "done" not in out.stdout or "horde_step_median" not in values:
        raise RuntimeError(f"the horde bench image printed no results:\n{out.stdout}\n{out.stderr}")
    return values


def accesses(kind: str, trace_len: float) -> dict[str, float]:
    """32-bit external-RAM accesses of one demon-step with `trace_len` trace entries (the
    trace before the merge taken as long as after, as in a steady state)."""
    k, n = ACTIVE, trace_len
    if kind == "control":
        # θᵀφ at s_t and s_{t+1} (3 actions each), wᵀφ_t, the pass over e_t (θ and w read and
        # written per entry), the gradient correction on φ̄_{t+1} (one greedy action) and
        # w −= α_w (wᵀφ_t) φ_t.
        weight_reads = 2 * 3 * k + k + 2 * n + k + k
        weight_writes = 2 * n + k + k
    else:
        # θᵀφ at s_t and s_{t+1}, θ += α δ e_t per entry.
        weight_reads = 2 * k + n
        weight_writes = n
    # The merge reads the old trace and writes the new one; the pass reads it again (2 words
    # an entry).
    trace_reads, trace_writes = 4 * n, 2 * n
    return {
        "weight_reads": weight_reads,
        "weight_writes": weight_writes,
        "sequential_reads": trace_reads + STATE_READS,
        "sequential_writes": trace_writes + STATE_WRITES,
    }


def sdram_cycles(a: dict[str, float]) -> float:
    """Cycles the accesses add over the instruction count."""
    writes = a["weight_writes"] + a["sequential_writes"]
    return (
        a["weight_reads"] * (SDRAM["read_miss"] - 1)
        + a["sequential_reads"] * (SDRAM["read_hit"] - 1)
        + writes * (SDRAM["write"] - 1)
    )


def disc1_log_bytes() -> int:
    m = re.search(
        r"pub const LOG_BYTES: usize = (\d+) \* 1024 \* 1024;", DISC1_SDRAM_RS.read_text()
    )
    if not m:
        raise RuntimeError(f"cannot read LOG_BYTES from {DISC1_SDRAM_RS}")
    return int(m.group(1)) * MIB


def fits(room: int, control_bytes: int, prediction_bytes: int) -> dict[str, int]:
    """Demons that fit `room` bytes: control alone, predictions alone, and the issue's mix
    (92 : 108) as a total."""
    mix = (92 * control_bytes + 108 * prediction_bytes) / 200
    return {
        "control_only": max(0, room // control_bytes),
        "prediction_only": max(0, room // prediction_bytes),
        "mix_total": max(0, int(room // mix)),
    }


def main() -> int:
    elf = firmware_memory.build("critter-qemu-horde-bench")
    bench = run_bench(elf)
    sections = firmware_memory.section_table(elf)
    production = firmware_memory.memory_report(firmware_memory.build("critter-qemu"))
    n_c, n_p = bench["control_demons"], bench["prediction_demons"]
    per_control = bench["control_bank_step_median"] / n_c
    per_prediction = bench["prediction_bank_step_median"] / n_p
    whole = bench["horde_step_median"]
    share = 100 * whole * DECISIONS_PER_S / CPU_HZ
    c_bytes, p_bytes = bench["control_slot_bytes"], bench["prediction_slot_bytes"]
    horde_bytes = sections.get(".horde", (0, 0, ""))[1]
    trace = {
        "control": bench["control_trace_len_mean_x100"] / 100,
        "prediction": bench["prediction_trace_len_mean_x100"] / 100,
    }
    acc = {kind: accesses(kind, trace[kind]) for kind in trace}
    extra = {kind: sdram_cycles(acc[kind]) for kind in acc}
    cycles = {
        "control": per_control + extra["control"],
        "prediction": per_prediction + extra["prediction"],
    }
    # The horde's other work (feature codes, reward checks) is in `whole` beyond the two
    # kinds' per-demon costs; it is small and kept in the SDRAM estimate as it is.
    whole_sdram = whole + n_c * extra["control"] + n_p * extra["prediction"]
    share_sdram = 100 * whole_sdram * DECISIONS_PER_S / CPU_HZ

    def time_fits(per_c: float, per_p: float, whole_cost: float) -> dict[str, int]:
        return {
            "control_only": int(BUDGET // per_c),
            "prediction_only": int(BUDGET // per_p),
            "with_all_92_control": max(0, int((BUDGET - n_c * per_c) // per_p)),
            "mix_total": int(200 * BUDGET // whole_cost),
        }

    qemu_room = PSRAM_BYTES - production["log_region"]
    disc1_room = DISC1_SDRAM_BYTES - disc1_log_bytes()
    report = {
        **bench,
        "per_control_step": round(per_control),
        "per_prediction_step": round(per_prediction),
        "share_percent": round(share, 2),
        "horde_psram_bytes": horde_bytes,
        "accesses_per_control_step": {k: round(v) for k, v in acc["control"].items()},
        "accesses_per_prediction_step": {k: round(v) for k, v in acc["prediction"].items()},
        "sdram_cycles_per_control_step": round(cycles["control"]),
        "sdram_cycles_per_prediction_step": round(cycles["prediction"]),
        "sdram_cycles_per_decision": round(whole_sdram),
        "sdram_share_percent": round(share_sdram, 2),
        "fit_time_qemu": time_fits(per_control, per_prediction, whole),
        "fit_time_sdram": time_fits(cycles["control"], cycles["prediction"], whole_sdram),
        "qemu_log_bytes": production["log_region"],
        "fit_memory_qemu_beside_log": fits(qemu_room, c_bytes, p_bytes),
        "fit_memory_qemu_whole_psram": fits(PSRAM_BYTES, c_bytes, p_bytes),
        "disc1_log_bytes": disc1_log_bytes(),
        "fit_memory_disc1_beside_log": fits(disc1_room, c_bytes, p_bytes),
        "fit_memory_disc1_whole_sdram": fits(DISC1_SDRAM_BYTES, c_bytes, p_bytes),
    }
    if "--json" in sys.argv[1:]:
        print(json.dumps(report))
        return 0
    print(
        f"horde: {n_c} control demons (Greedy-GQ(λ), thesis coder) + {n_p} predictions "
        f"(TD(λ), one-action twin) = {n_c + n_p}; QEMU -icount, medians of "
        f"{bench['decisions']} decisions after {bench['warmup_decisions']} of warm-up"
    )
    print(f"  instructions per decision, whole horde     {whole:>10}")
    print(f"  per control demon-step                     {per_control:>10.0f}")
    print(f"  per prediction demon-step                  {per_prediction:>10.0f}")
    print(
        f"  share of a 168 MHz Cortex-M4 at {DECISIONS_PER_S} decisions/s: {share:.1f}% "
        f"(goal <= {GOAL_SHARE_PERCENT:.0f}%)"
    )
    print(
        f"  mean trace length: control {trace['control']:.1f}, prediction "
        f"{trace['prediction']:.1f} (longest {bench['prediction_trace_len_max']} of 702); "
        f"evictions {bench['trace_evictions']}, saturations {bench['saturations']}"
    )
    print("RAM per demon (bytes; weights and trace, then the learner's state):")
    for kind, slot, storage in [
        ("control", c_bytes, bench["control_storage_bytes"]),
        ("prediction", p_bytes, bench["prediction_storage_bytes"]),
    ]:
        print(f"  {kind:<11}{slot:>8} = {storage} + {slot - storage}")
    print(
        f"  external RAM (.horde in PSRAM): {horde_bytes} bytes ({horde_bytes / MIB:.2f} MiB); "
        "the bench image has no step log"
    )
    print("external-RAM accesses per demon-step (32-bit words, counted from the code):")
    for kind in acc:
        a = acc[kind]
        print(
            f"  {kind:<11}weights {a['weight_reads']:.0f} reads + {a['weight_writes']:.0f} "
            f"writes, trace and state {a['sequential_reads']:.0f} reads + "
            f"{a['sequential_writes']:.0f} writes"
        )
    print(
        "estimated on the STM32F429I-DISC1's SDRAM (CAS 3, SDCLK = HCLK/2, reads stall "
        f"{SDRAM['read_miss']} / {SDRAM['read_hit']} cycles on a row miss / hit, writes "
        f"{SDRAM['write']}):"
    )
    print(
        f"  per control step {cycles['control']:.0f} cycles, per prediction step "
        f"{cycles['prediction']:.0f}, per decision {whole_sdram:.0f} = {share_sdram:.1f}% of "
        "168 MHz"
    )
    for label, key in [("QEMU -icount", "fit_time_qemu"), ("SDRAM estimate", "fit_time_sdram")]:
        f = report[key]
        print(
            f"fits 10% of 168 MHz ({label}): {f['control_only']} control demons alone, "
            f"{f['prediction_only']} predictions alone, all 92 control + "
            f"{f['with_all_92_control']} predictions, or {f['mix_total']} demons of the 92:108 mix"
        )
    qemu_log = f"QEMU PSRAM beside the {production['log_region'] // MIB} MiB log"
    disc1_log = f"DISC1 SDRAM beside the {disc1_log_bytes() // MIB} MiB log"
    for label, key, room in [
        (qemu_log, "fit_memory_qemu_beside_log", qemu_room),
        ("QEMU PSRAM, all 16 MiB", "fit_memory_qemu_whole_psram", PSRAM_BYTES),
        (disc1_log, "fit_memory_disc1_beside_log", disc1_room),
        ("DISC1 SDRAM, all 8 MiB", "fit_memory_disc1_whole_sdram", DISC1_SDRAM_BYTES),
    ]:
        f = report[key]
        print(
            f"fits {label} ({room / MIB:.0f} MiB): {f['control_only']} control demons alone, "
            f"{f['prediction_only']} predictions alone, or {f['mix_total']} of the 92:108 mix"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
