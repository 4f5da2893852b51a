"""`critter mavlink`: a MAVLink 2 bridge so that a ground station (QGroundControl, MAVProxy) sees
the robot.

- HEARTBEAT each second: MAV_TYPE_GROUND_ROVER, custom_mode = the robot's mode (ModeKind),
  system_status CRITICAL while a fault is raised;
- SYS_STATUS: errors_count1 = the fault bits, errors_comm = host-link CRC errors;
- NAMED_VALUE_FLOAT per learner k: `L{k}_DELTA` (recent |δ|) and `L{k}_REW` (its normalized
  reward sensor in the latest telemetry);
- STATUSTEXT when a fault is raised or clears, and for refused parameter writes (in MAVLink 2
  chunks past 50 bytes);
- COMMAND_ACK for every COMMAND_LONG and COMMAND_INT: AUTOPILOT_VERSION on
  MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, and MAV_CMD_REQUEST_MESSAGE for it, HEARTBEAT or
  SYS_STATUS; anything else is unsupported. Messages addressed to another system or component
  than 1/1 (or 0, the broadcast) are ignored;
- the PARAM protocol over the robot's parameters: `L{k}_ALGO` (0 gq, 1 greedy_gq, 2 td),
  `L{k}_REWARD` (sensor index), `L{k}_GAMMA`, `L{k}_LAMBDA`, `L{k}_ALPHA_TH`, `L{k}_ALPHA_W`,
  `L{k}_TRACE` (0 accumulating, 1 replacing), `TELEM_PERIOD`, `SAFETY_MS`. PARAM_VALUE always
  echoes what the robot stored.

MAVLink arrives unsigned over UDP, so a PARAM_SET becomes a signed SetParameter only with
--allow-param-set and only from a loopback address; the robot refuses it outside Idle, and the
bridge says so in a STATUSTEXT.
"""

from __future__ import annotations

import math
import os
import time
from typing import Annotated, Any

import numpy as np
import typer

from critter import params
from critter.cli_common import BaudOption, KeyOption, LinkOption, command, connect
from critter.errors import CritterError
from critter.experiment import read_experiment
from critter.robot import Robot
from critter_protocol.messages import Fault, ModeKind

os.environ.setdefault("MAVLINK20", "1")
LEARNER_PARAMS = {
    "ALGO": "algorithm",
    "REWARD": "reward_sensor",
    "GAMMA": "gamma",
    "LAMBDA": "lambda",
    "ALPHA_TH": "alpha_theta",
    "ALPHA_W": "alpha_w",
    "TRACE": "trace",
}
GLOBAL_PARAMS = {"TELEM_PERIOD": "telemetry_period", "SAFETY_MS": "safety_timeout"}
LOOPBACK = ("127.0.0.1", "::1", "localhost")
UINT16_MAX = 0xFFFF
# The bridge's MAVLink address: system 1, component 1 (the autopilot's).
SYSTEM_ID, COMPONENT_ID = 1, 1


def param_names(learners: int) -> list[tuple[str, params.Name]]:
    out = [
        (f"L{k}_{short}", params.Name("learner", learner=k, field=field))
        for k in range(learners)
        for short, field in LEARNER_PARAMS.items()
    ]
    return out + [(short, params.Name(name)) for short, name in GLOBAL_PARAMS.items()]


def as_float(name: params.Name, value: Any) -> float:
    """A parameter's value as PARAM_VALUE's float."""
    if name.field == "algorithm":
        return float(list(params.ALGORITHMS).index(value))
    if name.field == "trace":
        return float(list(params.TRACES).index(value))
    if name.field == "reward_sensor":
        return float(params.SENSOR_NAMES.index(value))
    return float(value)


def as_text(name: params.Name, value: float) -> str:
    """PARAM_SET's float as the text params.new_parameter checks. A choice (`ALGO`, `TRACE`,
    `REWARD`) or a count (`TELEM_PERIOD`, `SAFETY_MS`) must be a whole number: 0.4 is no
    algorithm, and rounding it would change the learner (a new experiment) unasked."""
    integral = name.field in ("algorithm", "trace", "reward_sensor") or name.kind in (
        "telemetry_period",
        "safety_timeout",
    )
    if integral and value != math.floor(value):
        raise CritterError(f"{name}: {value:g} is not a whole number")
    if name.field in ("algorithm", "trace"):
        choices = list(params.ALGORITHMS if name.field == "algorithm" else params.TRACES)
        i = int(value)
        if not 0 <= i < len(choices):
            raise CritterError(f"{name}: {value:g} is not one of 0..{len(choices) - 1}")
        return choices[i]
    if integral:
        return str(int(value))
    return repr(float(np.float32(value)))


# STATUSTEXT's text field: 50 bytes a chunk (MAVLink 2 joins chunks that share an id).
STATUSTEXT_BYTES = 50


def text_chunks(message: str) -> list[bytes]:
    """`message` as STATUSTEXT chunks of at most 50 bytes of UTF-8, cut between characters; a
    text that fills its last chunk gets an empty one after it, because a receiver takes a chunk
    shorter than 50 bytes as the end."""
    chunks: list[bytes] = []
    current = b""
    for ch in message:
        b = ch.encode()
        if len(current) + len(b) > STATUSTEXT_BYTES:
            chunks.append(current)
            current = b""
        current += b
    chunks.append(current)
    if len(chunks) > 1 and len(chunks[-1]) == STATUSTEXT_BYTES:
        chunks.append(b"")
    return chunks


def parse_datagram(parser: Any, data: bytes) -> list[Any]:
    """The whole MAVLink packets of one UDP datagram, parsed by a fresh `parser` (a pymavlink
    dialect's MAVLink class), so that nothing of one datagram joins the next: a datagram
    carries whole packets, and a packet cut short, or bytes that are none, are dropped with
    the datagram's end (BAD_DATA is not returned)."""
    mav = parser(None)
    mav.robust_parsing = True
    return [m for m in mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


# The build identity goes out with the first telemetry and every this many after it.
IDENTITY_EVERY = 10


class Bridge:
    def __init__(self, robot: Robot, out: str, allow_param_set: bool) -> None:
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.robot = robot
        self.allow_param_set = allow_param_set
        self.conn = mavutil.mavlink_connection(
            out, source_system=SYSTEM_ID, source_component=COMPONENT_ID
        )
        # Connected to --out, the UDP socket gets datagrams from that address only (the kernel
        # drops the rest), so the sender of a PARAM_SET is the --out host; unconnected, it
        # heard any host.
        self.conn.port.connect(self.conn.destination_addr)
        self.mav = self.conn.mav
        self.load_experiment()
        self.faults = 0
        self.text_id = 0
        self.t0 = time.monotonic()

    def reward_sensors(self) -> dict[int, tuple[int, bool]]:
        """Per learner or control demon k, its reward sensor and whether it minimizes (its
        reward is then 1 − the normalized reading); a horde's prediction demons have none."""
        if self.experiment.horde:
            from critter.horde import horde_from_json

            horde = horde_from_json(self.experiment.horde)
            return {k: (c.sensor, c.goal == "minimize") for k, c in enumerate(horde.control)}
        return {k: (lr.reward_sensor, False) for k, lr in enumerate(self.experiment.learners)}

    def log_epoch(self) -> int | None:
        """The step log's epoch: a new experiment (a parameter, a calibration, a horde) starts
        a new one."""
        info = next((i for i in self.robot.list_logs().logs if i.log == 0), None)
        return None if info is None else info.epoch

    def load_experiment(self, epoch: int | None = None) -> None:
        """The robot's experiment and what the bridge keeps of it: its learners, reward
        sensors, the step log's `epoch` (read unless given) and the parameter table."""
        self.learners = self.robot.status().learners
        self.experiment = read_experiment(self.robot)
        self.rewards = self.reward_sensors()
        self.epoch = self.log_epoch() if epoch is None else epoch
        # A horde's demons are configured by `critter bank set` (a horde file), not parameter
        # by parameter: its table holds the robot-wide parameters only.
        self.names = param_names(0 if self.experiment.horde else self.learners)
        self.by_id = {n: (i, name) for i, (n, name) in enumerate(self.names)}

    def follow_experiment(self, learners: int | None = None) -> None:
        """A new experiment since the last look (another client's `params set`, `calibrate`
        or `bank set`): its ranges, reward sensors and learners (a horde's size) are read
        again, so that `L{k}_REW` is not normalized by the old ranges and no learner is asked
        for that the robot no longer has, and a STATUSTEXT says so. `learners`, the count a
        Status gave, forces the look when it differs from the bridge's."""
        epoch = self.log_epoch()
        if epoch == self.epoch and (learners is None or learners == self.learners):
            return
        self.load_experiment(epoch)
        self.text(self.mavutil.mavlink.MAV_SEVERITY_INFO, f"new experiment: log epoch {epoch}")

    def ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000) & 0xFFFFFFFF

    def text(self, severity: int, message: str) -> None:
        """A STATUSTEXT; one longer than 50 bytes goes in chunks under one id (MAVLink 2's
        `id` and `chunk_seq`), so that the end of a refusal, which names the fix, is not cut."""
        chunks = text_chunks(message)
        if len(chunks) == 1:
            self.mav.statustext_send(severity, chunks[0])
            return
        self.text_id = self.text_id % 0xFFFF + 1
        for seq, chunk in enumerate(chunks):
            self.mav.statustext_send(severity, chunk, self.text_id, seq)

    def send_param(self, index: int) -> None:
        short, name = self.names[index]
        value = params.value_of(name, self.robot.get_parameter(name.id))
        self.mav.param_value_send(
            short.encode(),
            as_float(name, value),
            self.mavutil.mavlink.MAV_PARAM_TYPE_REAL32,
            len(self.names),
            index,
        )

    def autopilot_version(self) -> None:
        """AUTOPILOT_VERSION from the session's HelloAck (`identity`)."""
        ml = self.mavutil.mavlink
        ack = self.robot.hello_ack
        v = ack.firmware_version
        packed = (
            (v.major << 24) | (v.minor << 16) | (v.patch << 8) | ml.FIRMWARE_VERSION_TYPE_OFFICIAL
        )
        custom = list(ack.config_hash.to_bytes(4, "little")) + [0] * 4
        self.mav.autopilot_version_send(
            ml.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
            packed, 0, 0, 0, custom, [0] * 8, [0] * 8, 0, 0, ack.config_hash,
        )  # fmt: skip

    def identity(self) -> None:
        """The firmware's build identity from the session's HelloAck: AUTOPILOT_VERSION
        (flight_sw_version = major.minor.patch as MAVLink packs it, uid = configuration hash)
        and a STATUSTEXT saying the same."""
        ml = self.mavutil.mavlink
        ack = self.robot.hello_ack
        v = ack.firmware_version
        self.autopilot_version()
        self.text(
            ml.MAV_SEVERITY_INFO,
            f"critter fw {v.major}.{v.minor}.{v.patch} config {ack.config_hash:#010x}",
        )

    def heartbeat(self, s: Any = None) -> None:
        ml = self.mavutil.mavlink
        s = self.robot.status() if s is None else s
        # Critical while a fault is raised; active while the robot drives its wheels (it
        # learns, calibrates or is evaluated); standby when Idle or Stopped.
        moving = ModeKind(s.mode) in (ModeKind.Learning, ModeKind.Calibrating, ModeKind.Evaluating)
        severity_status = (
            ml.MAV_STATE_CRITICAL
            if s.faults
            else ml.MAV_STATE_ACTIVE
            if moving
            else ml.MAV_STATE_STANDBY
        )
        self.mav.heartbeat_send(
            ml.MAV_TYPE_GROUND_ROVER, ml.MAV_AUTOPILOT_GENERIC,
            ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(s.mode), severity_status,
        )  # fmt: skip

    def sys_status(self, s: Any = None) -> None:
        s = self.robot.status() if s is None else s
        # voltage_battery UINT16_MAX: not measured; errors_comm is a uint16, so it stops at
        # its top (a long run on a noisy link passed it, and packing failed).
        self.mav.sys_status_send(
            0, 0, 0, 0, UINT16_MAX, -1, -1, 0, min(self.robot.stats.crc_errors, UINT16_MAX),
            s.faults & UINT16_MAX, 0, 0, 0,
        )  # fmt: skip

    def telemetry(self) -> None:
        ml = self.mavutil.mavlink
        s = self.robot.status()
        if s.learners != self.learners:  # another horde set meanwhile
            self.follow_experiment(s.learners)
        self.heartbeat(s)
        self.sys_status(s)
        for bit in Fault:
            if (s.faults ^ self.faults) & bit:
                raised = bool(s.faults & bit)
                self.text(
                    ml.MAV_SEVERITY_WARNING if raised else ml.MAV_SEVERITY_INFO,
                    f"fault {bit.name.lower()} {'raised' if raised else 'cleared'}",
                )
        self.faults = s.faults
        drop = self.robot.last_drop
        for k in range(self.learners):
            ls = self.robot.learner_status(k)
            self.mav.named_value_float_send(
                self.ms(), f"L{k}_DELTA".encode(), ls.recent_abs_delta_q16 / 65536.0
            )
            if drop is not None and k in self.rewards:
                sensor, minimize = self.rewards[k]
                lo, hi = self.experiment.range_of(sensor)
                r = min(max((drop.sensors[sensor] - lo) / (hi - lo), 0.0), 1.0)
                r = 1.0 - r if minimize else r
                self.mav.named_value_float_send(self.ms(), f"L{k}_REW".encode(), r)

    def addressed_here(self, msg: Any) -> bool:
        """A message with a target is this bridge's only when it names this system (1) and
        component (1), or broadcasts (0): with several vehicles on one ground-station network,
        a PARAM_SET meant for another must not change this robot."""
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, SYSTEM_ID) and component in (0, COMPONENT_ID)

    def command(self, msg: Any) -> None:
        """COMMAND_LONG and COMMAND_INT: every command addressed here gets its COMMAND_ACK
        (a ground station waits for one, and retries, then times out, without it). Supported:
        MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, and MAV_CMD_REQUEST_MESSAGE for
        AUTOPILOT_VERSION, HEARTBEAT and SYS_STATUS; anything else is MAV_RESULT_UNSUPPORTED."""
        ml = self.mavutil.mavlink
        cmd = int(msg.command)
        answer = None
        if cmd == ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            answer = self.identity
        elif cmd == ml.MAV_CMD_REQUEST_MESSAGE:
            wanted = msg.param1
            answer = {
                float(ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION): self.autopilot_version,
                float(ml.MAVLINK_MSG_ID_HEARTBEAT): self.heartbeat,
                float(ml.MAVLINK_MSG_ID_SYS_STATUS): self.sys_status,
            }.get(wanted)
        result = ml.MAV_RESULT_UNSUPPORTED if answer is None else ml.MAV_RESULT_ACCEPTED
        self.mav.command_ack_send(
            cmd, result, 0, 0, getattr(msg, "get_srcSystem", lambda: 0)(),
            getattr(msg, "get_srcComponent", lambda: 0)(),
        )  # fmt: skip
        if answer is not None:
            answer()

    def handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if not self.addressed_here(msg):
            return
        if kind == "PARAM_REQUEST_LIST":
            for i in range(len(self.names)):
                self.send_param(i)
                self.robot.keepalive()
        elif kind == "PARAM_REQUEST_READ":
            pid = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
            if msg.param_index >= 0 and msg.param_index < len(self.names):
                self.send_param(msg.param_index)
            elif pid in self.by_id:
                self.send_param(self.by_id[pid][0])
        elif kind == "PARAM_SET":
            self.param_set(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.command(msg)

    def param_set(self, msg: Any) -> None:
        ml = self.mavutil.mavlink
        pid = msg.param_id.rstrip("\x00")
        if pid not in self.by_id:
            self.text(ml.MAV_SEVERITY_WARNING, f"{pid}: no such parameter")
            return
        index, name = self.by_id[pid]
        # The bridge's UDP socket is connected to --out (Bridge.__init__), so the kernel
        # delivers datagrams from that address only: the sender is the --out host.
        source = self.conn.destination_addr[0]
        value = msg.param_value
        if not self.allow_param_set:
            self.text(ml.MAV_SEVERITY_WARNING, f"{pid} refused: needs --allow-param-set")
        elif source not in LOOPBACK:
            self.text(ml.MAV_SEVERITY_WARNING, f"{pid} refused: not from loopback")
        elif not isinstance(value, float | int) or not math.isfinite(value):
            self.text(ml.MAV_SEVERITY_WARNING, f"{pid} refused: {value} is not a finite number")
        else:
            try:
                current = self.robot.get_parameter(name.id) if name.kind == "learner" else None
                self.robot.set_parameter(
                    params.new_parameter(name, as_text(name, msg.param_value), current)
                )
                self.load_experiment()  # its own change: no "new experiment" later
            except CritterError as e:
                self.text(ml.MAV_SEVERITY_WARNING, f"{pid} refused: {e}")
        self.send_param(index)

    def receive(self) -> list[Any]:
        """The messages of every datagram waiting on the socket, each datagram parsed on its
        own (`parse_datagram`): pymavlink's connection keeps one parser buffer across
        datagrams, so the tail of a truncated packet took the next datagram's bytes as its
        own, and the parser, resynchronizing, lost about ten valid messages after it."""
        msgs: list[Any] = []
        while data := self.conn.recv():
            msgs.extend(parse_datagram(type(self.mav), data))
        return msgs

    def run(self, period: float, seconds: float | None) -> None:
        end = None if seconds is None else time.monotonic() + seconds
        next_telemetry = 0.0
        beats = 0
        while end is None or time.monotonic() < end:
            now = time.monotonic()
            if now >= next_telemetry:
                next_telemetry = now + period
                if beats % IDENTITY_EVERY == 0:
                    if beats:
                        self.follow_experiment()
                    self.identity()
                beats += 1
                self.telemetry()
            for msg in self.receive():
                try:
                    self.handle(msg)
                except CritterError:
                    raise  # the robot link: the command's own error line
                except Exception as e:  # a message from outside never ends the bridge
                    self.text(
                        self.mavutil.mavlink.MAV_SEVERITY_WARNING,
                        f"{msg.get_type()} ignored: {type(e).__name__}",
                    )
            self.robot.pump(0.02)


def check_out(out: str) -> None:
    """--out as udp:HOST:PORT with a port of 1..65535 and a host that resolves, before the
    robot link opens (a bad port ended the bridge as "a critter bug", a bad host as "a file")."""
    import socket

    usage = f"--out {out!r}: give udp:HOST:PORT, e.g. udp:127.0.0.1:14550"
    if not out.startswith("udp:") or out.count(":") != 2:
        raise CritterError(usage)
    host, port_text = out.removeprefix("udp:").split(":")
    digits = port_text.isascii() and port_text.isdecimal()
    if not host or not digits or not 1 <= int(port_text) <= 65535:
        raise CritterError(f"{usage} (a host, and a port of 1..65535)")
    try:
        socket.getaddrinfo(host, int(port_text), type=socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as e:
        raise CritterError(f"--out {out!r}: the host {host!r} does not resolve ({e})") from None


def register(app: typer.Typer) -> None:
    @app.command()
    @command
    def mavlink(
        out: Annotated[
            str, typer.Option(help="Where the ground station listens: udp:HOST:PORT.")
        ] = "udp:127.0.0.1:14550",
        allow_param_set: Annotated[
            bool, typer.Option(help="Let loopback PARAM_SETs change the robot's parameters.")
        ] = False,
        period: Annotated[float, typer.Option(help="Seconds between telemetry.", min=0.1)] = 1.0,
        seconds: Annotated[
            float | None, typer.Option(help="Stop after this long (default: Ctrl-C).")
        ] = None,
        link: LinkOption = None,
        key: KeyOption = None,
        baud: BaudOption = None,
    ) -> None:
        """A MAVLink 2 bridge: HEARTBEAT, SYS_STATUS, NAMED_VALUE_FLOAT per learner, STATUSTEXT
        and the PARAM protocol onto the robot's parameters."""
        check_out(out)
        if not math.isfinite(period):
            raise CritterError(f"--period {period}: give a finite number of seconds")
        if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
            raise CritterError(
                f"--seconds {seconds}: give a positive, finite number of seconds (or leave it "
                "out to run until Ctrl-C)"
            )
        with connect(link, key, baud) as robot:
            bridge = Bridge(robot, "udpout:" + out.removeprefix("udp:"), allow_param_set)
            try:
                bridge.run(period, seconds)
            except KeyboardInterrupt:
                return
