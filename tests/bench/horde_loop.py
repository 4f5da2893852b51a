"""The production horde image as it runs: the whole firmware, 200 demons learning on board.

Boots `critter-qemu-horde-meter` (`critter-qemu-horde` with the main loop's instruction meter,
firmware/boards/qemu/src/serve.rs `LoopMeter`) under `-icount shift=0` over Ethernet, sets
the 200 demons of host/hordes/horde.toml from the host (Parameter::HordeShape and ::Demon, as
`critter bank set` does), calibrates, and learns in lockstep with the simulator, telemetry at
its default rate. The meter counts the instructions of every loop turn that moved a frame or a
byte; after the predictions' traces have filled (117 decisions for γ = 0.99, λ = 0.9), the
figures per tick and per decision give the whole firmware's share of a 168 MHz Cortex-M4 at
100 ticks/s, beside the horde's own per-decision cost from horde_bench.py's bench image.

    .venv/bin/python tests/bench/horde_loop.py [--decisions N] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import qemu_transport as qt  # the loop meter's helpers and the HIL harness

ROOT = qt.ROOT
hil = qt.hil
TICKS_PER_DECISION = 10
CALIBRATION_TICKS = 1500
# The γ = 0.99, λ = 0.9 traces fill after 117 decisions: measure after 150.
WARMUP_DECISIONS = 150


def run(decisions: int) -> dict:
    from critter.horde import read_horde, to_wire
    from critter_protocol.messages import Command, Mode, ModeKind, Parameter

    hil.cargo_build(["-p", "critter-board-qemu", "--bin", "critter-qemu-horde-meter",
                     "--target", qt.THUMB])  # fmt: skip
    image = hil.target_dir() / qt.THUMB / "release" / "critter-qemu-horde-meter"
    horde = read_horde(ROOT / "host" / "hordes" / "horde.toml")
    ticks = CALIBRATION_TICKS + 200 + decisions * TICKS_PER_DECISION
    proc, host_port, bus_port = hil.start_qemu(image, "eth")
    sim = None
    try:
        robot = hil.handshake(host_port, proc, timeout=10.0)
        robot.command(Command.SetMode(mode=Mode.Idle()))
        shape = Parameter.HordeShape(control=len(horde.control), prediction=len(horde.prediction))
        robot.command(Command.SetParameter(parameter=shape))
        for k, config in enumerate(to_wire(horde)):
            robot.command(Command.SetParameter(parameter=Parameter.Demon(demon=k, config=config)))
        sim = hil.start_sim(bus_port, ticks=ticks, reply_timeout=60.0)
        robot.wait_for(lambda s: s.tick > 0, 60.0, "the simulator's first ticks")
        robot.set_mode(Mode.Calibrate())
        robot.wait_for(lambda s: s.mode == ModeKind.Idle, 600.0, "the calibration")
        learn_from = robot.status().tick
        robot.set_mode(Mode.Learn())
        while sim.poll() is None:
            robot.pump(0.2)
        learned = robot.learner_status(len(horde) - 1).steps
        traces = [robot.learner_status(k).trace_len for k in range(len(horde))]
    finally:
        if sim is not None:
            hil.stop_process(sim)
        hil.stop_process(proc)
    rows = qt.loop_rows(proc.stdout.read() if proc.stdout else "")
    start_tick = learn_from + (WARMUP_DECISIONS + 1) * TICKS_PER_DECISION
    measured = [r for r in rows if r["tick"] >= start_tick]
    if len(measured) < 2:
        raise RuntimeError(f"too few meter reports after tick {start_tick}: run more decisions")
    first, last = measured[0], measured[-1]
    d = {k: last[k] - first[k] for k in first}
    n = d["tick"]
    net = d["net_busy"] * qt.INSTRUCTIONS_PER_COUNT / n
    app = d["app_busy"] * qt.INSTRUCTIONS_PER_COUNT / n
    per_tick = net + app
    return {
        "demons": len(horde),
        "decisions_learned": learned,
        "measured_ticks": n,
        "instructions_per_tick": round(per_tick),
        "network_per_tick": round(net),
        "app_per_tick": round(app),
        "instructions_per_decision": round(per_tick * TICKS_PER_DECISION),
        "cpu_share": per_tick * qt.ROBOT_TICKS_PER_S / qt.M4_HZ,
        "frames_per_tick": (d["rx_frames"] + d["tx_frames"]) / n,
        # Trace lengths at the end (the bench image reports its stream's means).
        "mean_control_trace": sum(traces[: len(horde.control)]) / len(horde.control),
        "mean_prediction_trace": sum(traces[len(horde.control) :]) / len(horde.prediction),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=400)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    r = run(args.decisions)
    if args.json:
        print(json.dumps(r))
        return 0
    print(
        f"critter-qemu-horde, {r['demons']} demons learning in lockstep over Ethernet, telemetry "
        f"on: {r['measured_ticks']} ticks measured after {WARMUP_DECISIONS} decisions of warm-up"
    )
    print(f"  instructions per tick (whole loop): {r['instructions_per_tick']:,} = network "
          f"{r['network_per_tick']:,} + app {r['app_per_tick']:,}")  # fmt: skip
    print(f"  instructions per decision: {r['instructions_per_decision']:,}")
    print(f"  share of a 168 MHz Cortex-M4 at 100 ticks/s: {100 * r['cpu_share']:.2f}%")
    print(f"  Ethernet frames per tick: {r['frames_per_tick']:.2f}")
    print(f"  mean trace entries at the end: control {r['mean_control_trace']:.1f}, "
          f"prediction {r['mean_prediction_trace']:.1f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
