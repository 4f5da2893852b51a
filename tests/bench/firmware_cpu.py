"""The firmware's CPU cost on the Cortex-M4F as it runs by default, measured in QEMU.

Runs `critter-qemu-bench` (firmware/boards/qemu/src/bin/bench.rs) on mps2-an386 with
`-icount shift=0,align=off,sleep=off`, so that every instruction advances virtual time by the
same amount and SysTick deltas are repeatable instruction counts (one count = 40 instructions
at 25 MHz; the image checks that against loops of known length). The image runs the whole
firmware through `Firmware::poll` at its default settings: 100 ticks/s of SLCAN bus text with
their WheelCommands, a decision every 10th tick, StateDrops at 50 Hz, and a signed keep-alive
from the host every 100 ms, over 10,000 measured ticks of a seeded synthetic thesis stream.
It reports:

- the whole firmware as a share of a 168 MHz Cortex-M4 (goal: under 1%), counting one cycle
  per instruction (the M4 issues most instructions in one cycle; flash wait states and
  multiply-accumulates make real cycles somewhat higher), and each part's share: the bus
  (SLCAN parsing, sample assembly, safety, WheelCommands), the decisions, the telemetry, the
  host keep-alive. Each part's cost per event is the difference of two medians of whole
  ticks (a tick with a StateDrop minus one without, and so on);
- instructions per learner-step (goal: at most 20,000), from the bank alone;
- how many thesis learners would fit in the CPU and in the 512 KiB of on-chip RAM next to the
  rest of the firmware (from the firmware image's ELF, tests/bench/firmware_memory.py).

    .venv/bin/python tests/bench/firmware_cpu.py [--json]
"""

from __future__ import annotations

import importlib.util
import json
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
TICKS_PER_S = 100
DECISIONS_PER_S = 10
KEEP_ALIVES_PER_S = 10
GOAL_PER_LEARNER_STEP = 20_000
GOAL_SHARE_PERCENT = 1.0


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
    if "done" not in out.stdout or "firmware_total" not in values:
        raise RuntimeError(f"the bench image printed no results:\n{out.stdout}\n{out.stderr}")
    return values


def shares(bench: dict[str, int]) -> dict[str, float]:
    """Percent of a 168 MHz M4: the whole (every measured tick) and each part."""
    seconds = bench["measured_ticks"] / TICKS_PER_S
    drops_per_s = bench["state_drops"] / seconds
    plain = bench["plain_tick_median"]
    with_drop = bench["plain_tick_with_drop_median"]
    per_s = {
        "bus": TICKS_PER_S * plain,
        "decisions": DECISIONS_PER_S * (bench["decision_tick_median"] - with_drop),
        "telemetry": drops_per_s * (with_drop - plain),
        "host_keep_alive": KEEP_ALIVES_PER_S * (bench["keep_alive_tick_median"] - with_drop),
        "whole": bench["firmware_total"] / seconds,
    }
    return {k: round(100 * v / CPU_HZ, 3) for k, v in per_s.items()}


def main() -> int:
    bench = run_bench(firmware_memory.build("critter-qemu-bench"))
    memory = firmware_memory.memory_report(firmware_memory.build("critter-qemu"))
    learners = bench["learners"]
    per_learner = bench["bank_step_median"] / learners
    share = shares(bench)
    seconds = bench["measured_ticks"] / TICKS_PER_S
    whole_per_s = bench["firmware_total"] / seconds
    # What is left of the CPU after everything but the learners, in learner-steps per second.
    without_bank = whole_per_s - DECISIONS_PER_S * bench["bank_step_median"]
    fit_cpu = int((CPU_HZ - without_bank) // (DECISIONS_PER_S * per_learner))
    not_learners = memory["on_chip_ram"] - learners * bench["learner_bytes"]
    fit_ram = (memory["on_chip_ram_budget"] - not_learners) // bench["learner_bytes"]
    report = {
        **bench,
        "per_learner_step": round(per_learner),
        "telemetry_instructions_per_drop": bench["plain_tick_with_drop_median"]
        - bench["plain_tick_median"],
        **{f"share_percent_{k}": v for k, v in share.items()},
        "learners_fit_cpu_168mhz": fit_cpu,
        "learners_fit_ram_512k": fit_ram,
        "on_chip_ram": memory["on_chip_ram"],
        "flash": memory["flash"],
    }
    if "--json" in sys.argv[1:]:
        print(json.dumps(report))
        return 0
    print(
        f"SysTick: {bench['instructions_per_systick_count']} instructions/count (loop checks: "
        f"4-instruction loop {bench['loop4_instructions_per_count_x1000'] / 1000:.2f}, "
        f"2-instruction loop {bench['loop2_instructions_per_count_x1000'] / 1000:.2f})"
    )
    print(
        f"the whole firmware at its defaults, {bench['measured_ticks']} ticks "
        f"({seconds:.0f} s of robot time), QEMU -icount instructions, medians per tick:"
    )
    print(f"  plain tick (bus: SLCAN in, WheelCommands out)    {bench['plain_tick_median']:>8}")
    with_drop = bench["plain_tick_with_drop_median"]
    print(f"  plain tick with a StateDrop                      {with_drop:>8}")
    print(
        f"  tick with a StateDrop and a signed keep-alive    {bench['keep_alive_tick_median']:>8}"
    )
    print(f"  decision tick (with its StateDrop)               {bench['decision_tick_median']:>8}")
    print(
        f"  bank step alone, {learners} learners                     {bench['bank_step_median']:>8}"
    )
    print(
        f"  per learner-step                                 {per_learner:>8.0f}"
        f"  (goal <= {GOAL_PER_LEARNER_STEP})"
    )
    print(
        f"share of a 168 MHz Cortex-M4: whole firmware {share['whole']}% "
        f"(goal < {GOAL_SHARE_PERCENT}%) = {whole_per_s / 1e6:.2f} M instructions/s"
    )
    for part, label in [
        ("bus", "bus, 100 ticks/s"),
        ("decisions", "decisions, 10/s"),
        ("telemetry", "telemetry, 50 StateDrops/s"),
        ("host_keep_alive", "host keep-alive, 10/s"),
    ]:
        print(f"  {label:<28} {share[part]:>6}%")
    print(f"thesis learners that fit: {fit_cpu} in the CPU at 168 MHz, {fit_ram} in 512 KiB")
    print(
        f"  (one learner: {bench['learner_bytes']} bytes; the rest of the firmware: "
        f"{not_learners} bytes of on-chip RAM with the stack reserve)"
    )
    print(f"trace length at the end: {bench['trace_len']}, saturations: {bench['saturations']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
