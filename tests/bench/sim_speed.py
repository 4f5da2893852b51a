"""Simulator speed in lockstep: simulated ticks per wall second (real time is 100 ticks/s).

Measurements side by side in one run, each the median of 5 repetitions:
  1. the simulator alone (physics + 46 sensors + noise + delays), thesis random behaviour;
  2. the same plus the robot-bus frames (BusRunner in lockstep, DBC-derived packing) against an
     in-process bus whose far end answers each TickMarker at once;
  3. the same over python-can's virtual bus with a client thread answering (as the
     firmware-free test does), decoding the TickMarker with cantools;
  4. the same over SLCAN on socket:// (TCP) to a stub peer in another process that answers
     like the firmware (TickEcho + 3 WheelCommands per TickMarker): the path that reaches the
     firmware, without the firmware's own time; once through python-can's ``slcan`` interface
     and once through critter_sim's BufferedSlcanBus, the bus the simulator uses.
"""

from __future__ import annotations

import os
import random
import statistics
import sys
import threading
import time
import uuid

import can
import cantools

from critter_protocol import bus as protocol_bus
from critter_sim.robot_bus import BusRunner, RobotBusLayout, dbc_path
from critter_sim.simulator import Simulator

ACTIONS = ((0, 0, 0), (10, 10, 10), (-10, -10, -10))
REPEATS = 5


class Clock:
    """Wall time and this process's CPU time (all threads) over a block."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu

    def rates(self, ticks):
        return ticks / self.wall, ticks / self.cpu


def behaviour(seed):
    rng = random.Random(seed)
    action = 0
    while True:
        if rng.random() >= 0.5:
            action = rng.randrange(3)
        for _ in range(10):
            yield ACTIONS[action]


def alone(ticks=20_000):
    sim = Simulator("lab", seed=1)
    commands = behaviour(1)
    with Clock() as clock:
        for _ in range(ticks):
            sim.step(next(commands))
    return clock.rates(ticks)


class AnsweringBus(can.BusABC):
    """Answers every TickMarker with three WheelCommands, in-process, without decoding cost."""

    def __init__(self, layout):
        super().__init__(channel="bench")
        self.layout, self.replies = layout, []
        self.commands = behaviour(2)

    def send(self, msg, timeout=None):
        if msg.arbitration_id == 0x110:
            n = int.from_bytes(msg.data[:4], "little")
            cmd = next(self.commands)
            for m in range(3):
                data = protocol_bus.pack(0x10 + m, cmd[m], 0, n)
                self.replies.append(can.Message(arbitration_id=0x10 + m, data=data,
                                                is_extended_id=False))  # fmt: skip

    def _recv_internal(self, timeout):
        return (self.replies.pop(0) if self.replies else None), False


def with_frames(ticks=10_000):
    layout = RobotBusLayout()
    bus = AnsweringBus(layout)
    with Clock() as clock:
        stats = BusRunner(Simulator("lab", seed=1), bus, layout=layout).run(ticks)
    bus.shutdown()
    return clock.rates(stats.ticks)


def virtual_bus(ticks=3_000):
    db = cantools.database.load_file(str(dbc_path()))
    wc = [db.get_message_by_name(f"WheelCommand{m}") for m in range(3)]
    channel = f"bench-{uuid.uuid4()}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    fw_bus = can.Bus(interface="virtual", channel=channel)
    commands = behaviour(3)

    def firmware():
        done = 0
        while done < ticks:
            msg = fw_bus.recv(timeout=5)
            if msg is None:
                return
            if msg.arbitration_id == 0x110:
                n = db.decode_message(0x110, msg.data)["SampleCounter"]
                cmd = next(commands)
                for m in range(3):
                    fw_bus.send(can.Message(arbitration_id=0x10 + m, is_extended_id=False,
                                            data=wc[m].encode({"Command": cmd[m], "Flags": 0,
                                                               "TickEcho": n})))  # fmt: skip
                done += 1

    t = threading.Thread(target=firmware)
    with Clock() as clock:
        t.start()
        stats = BusRunner(Simulator("lab", seed=1), sim_bus).run(ticks)
        t.join()
    sim_bus.shutdown()
    fw_bus.shutdown()
    return clock.rates(stats.ticks)


STUB_PEER = r"""
import socket, sys
from critter_protocol import bus as protocol_bus
server = socket.create_server(("127.0.0.1", 0))
print(server.getsockname()[1], flush=True)
conn, _ = server.accept()
conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
commands = ((0, 0, 0), (10, 10, 10), (-10, -10, -10))
buf, n_decisions, action, state = b"", 0, 0, 12345
with conn:
    while chunk := conn.recv(65536):
        buf += chunk
        *lines, buf = buf.split(b"\r")
        out = []
        for line in lines:
            if line[:4] == b"t110":
                n = int.from_bytes(bytes.fromhex(line[5:13].decode()), "little")
                if n % 10 == 0:  # the thesis behaviour, from a small LCG
                    state = (state * 1103515245 + 12345) & 0x7FFFFFFF
                    if state & 1:
                        action = (state >> 1) % 3
                for m in range(3):
                    data = protocol_bus.pack(0x10 + m, commands[action][m], 0, n)
                    out.append(b"t%03X%d%s\r" % (0x10 + m, len(data), data.hex().upper().encode()))
        if out:
            conn.sendall(b"".join(out))
"""


def slcan_socket(open_bus, ticks=2_000):
    """Lockstep over SLCAN on socket:// to the stub peer in its own process."""
    import subprocess

    from critter_sim.robot_bus import close_bus

    peer = subprocess.Popen([sys.executable, "-c", STUB_PEER], stdout=subprocess.PIPE, text=True)
    try:
        port = int(peer.stdout.readline())
        bus = open_bus(f"socket://127.0.0.1:{port}")
        runner = BusRunner(Simulator("lab", seed=1), bus)
        runner.run(20)  # connection warm-up
        with Clock() as clock:
            stats = runner.run(ticks)
        close_bus(bus)
    finally:
        peer.wait(5)
    return clock.rates(stats.ticks - 20)


def python_can_slcan():
    def open_bus(channel):
        import socket as socket_module

        bus = can.Bus(interface="slcan", channel=channel, sleep_after_open=0)
        bus.serialPortOrig._socket.setsockopt(
            socket_module.IPPROTO_TCP, socket_module.TCP_NODELAY, 1
        )
        return bus

    return slcan_socket(open_bus)


def buffered_slcan():
    from critter_sim.slcan_bus import BufferedSlcanBus

    return slcan_socket(BufferedSlcanBus, ticks=10_000)


def main() -> None:
    rows = []
    for name, fn in (
        ("simulator alone (lockstep, thesis behaviour)", alone),
        ("simulator + robot-bus frames, in-process answer", with_frames),
        ("simulator + frames over python-can virtual bus", virtual_bus),
        ("... over socket:// SLCAN, python-can slcan, stub peer", python_can_slcan),
        ("... over socket:// SLCAN, BufferedSlcanBus, stub peer", buffered_slcan),
    ):
        runs = [fn() for _ in range(REPEATS)]
        wall = [w for w, _ in runs]
        cpu = [c for _, c in runs]
        rows.append((name, statistics.median(wall), min(wall), max(wall), statistics.median(cpu)))
    print(f"{'measurement':<56}{'ticks/s wall':>13}{'x real time':>12}{'min':>8}{'max':>8}"
          f"{'ticks/CPU-s':>13}")  # fmt: skip
    for name, med, lo, hi, cpu in rows:
        print(f"{name:<56}{med:>13.0f}{med / 100:>12.0f}{lo:>8.0f}{hi:>8.0f}{cpu:>13.0f}")
    print("(medians of 5; real time is 100 ticks/s; the goal for the simulator alone is >= 10000")
    print(" ticks/s; ticks per CPU second counts this process's CPU time, all threads)")
    load = os.getloadavg()
    print(f"(load average while measuring: {load[0]:.1f} on {os.cpu_count()} CPUs)")


if __name__ == "__main__":
    main()
