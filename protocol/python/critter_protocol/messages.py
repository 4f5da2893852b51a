"""Every host-link message, as in ``protocol/src/messages.rs`` (the single source of truth).

Structs are frozen dataclasses; a Rust enum with data is a base class whose variants are
subclasses reached as attributes (``Mode.Evaluate(learner=3, steps=250)``,
``ControlDrop.Wheels(commands=(21, -21, 0))``); a Rust enum without data is an IntEnum. The
field order and the variant order are the wire format.
"""

from __future__ import annotations

import dataclasses
import enum
import struct
from typing import Any

from critter_protocol.errors import EncodeError, MalformedError
from critter_protocol.postcard import (
    F32,
    I8,
    I16,
    I32,
    U8,
    U16,
    U32,
    U64,
    ArrayOf,
    ByteVec,
    FixedBytes,
    ListOf,
    OptionOf,
    Reader,
    Record,
    StructType,
    Type,
    UnionType,
    UnitEnum,
    Variant,
)
from critter_protocol.sensors import SENSOR_COUNT

LOG_CHUNK_MAX = 128
WEIGHTS_CHUNK_MAX = 32
LOG_LIST_MAX = 4
TAG_LEN = 16
# Bytes of the host's and the robot's session nonces (protocol/src/auth.rs NONCE_LEN).
NONCE_LEN = 16
NO_ACTION = 0xFF
# The ranges SetParameter accepts, ms (inclusive), as in messages.rs.
SAFETY_TIMEOUT_MS_RANGE = (200, 10_000)
BUS_SILENCE_MS_RANGE = (50, 10_000)


class Fault(enum.IntFlag):
    """Fault bits of StateDrop.faults and Status.faults."""

    MOTOR = 1 << 0
    LINK_TIMEOUT = 1 << 1
    INVALID_COMMAND = 1 << 2
    SAMPLE_INCOMPLETE = 1 << 3
    BUS_TIMEOUT = 1 << 4
    LEARNER_SATURATION = 1 << 5
    AUTH_REFUSED = 1 << 6
    LOG_OVERWRITTEN = 1 << 7


_SENSORS = struct.Struct(f"<{SENSOR_COUNT}h")


class RawSensorsType(Type):
    """The 46 raw sensors: 92 bytes of little-endian i16 (fixed width, not varints)."""

    def encode(self, value: Any, out: bytearray) -> None:
        if len(value) != SENSOR_COUNT:
            raise EncodeError(f"a StateDrop carries {SENSOR_COUNT} sensors, got {len(value)}")
        try:
            out += _SENSORS.pack(*value)
        except struct.error as e:
            raise EncodeError(f"sensor values must be i16: {e}") from None

    def decode(self, r: Reader) -> tuple[int, ...]:
        return _SENSORS.unpack(r.take(2 * SENSOR_COUNT))

    def to_json(self, value: Any) -> list[int]:
        return list(value)

    def from_json(self, obj: Any) -> tuple[int, ...]:
        return tuple(obj)


RAW_SENSORS = RawSensorsType()


def record(name: str, fields: list[tuple[str, Type]], doc: str, base: type = Record) -> type:
    """A frozen dataclass with a SCHEMA, for a Rust struct or enum variant."""
    cls = dataclasses.make_dataclass(
        name,
        [(f, Any) for f, _ in fields],
        bases=(base,),
        frozen=True,
        namespace={"SCHEMA": tuple(fields), "__doc__": doc},
    )
    cls.__module__ = __name__
    if base is not Record:
        cls.__qualname__ = f"{base.__name__}.{name}"
        setattr(base, name, cls)
    return cls


def union(base: type, variants: list[tuple[str, str, list[tuple[str, Type]], str]]) -> UnionType:
    """Make the variant classes of `base` and the union type over them."""
    out = []
    for name, kind, fields, doc in variants:
        cls = record(name, fields, doc, base)
        out.append(Variant(name, kind, cls))
    return UnionType(base.__name__, out)


# ---------------------------------------------------------------- plain enums
class ModeKind(enum.IntEnum):
    """The robot's mode as reported in drops and status."""

    Idle = 0
    Calibrating = 1
    Learning = 2
    Evaluating = 3
    Stopped = 4


class Algorithm(enum.IntEnum):
    Gq = 0
    GreedyGq = 1
    Td = 2


class TraceKind(enum.IntEnum):
    Accumulating = 0
    Replacing = 1


class WeightVector(enum.IntEnum):
    Theta = 0
    W = 1


class HelloVerdict(enum.IntEnum):
    Accepted = 0
    ProtocolMismatch = 1
    ConfigMismatch = 2


class NackReason(enum.IntEnum):
    Unsigned = 0
    BadTag = 1
    Replayed = 2
    Busy = 3
    InvalidArgument = 4
    OutOfBudget = 5
    Faulted = 6
    UnknownParameter = 7
    NoHello = 8
    LogUnavailable = 9


class Argument(enum.IntEnum):
    """An argument of a command, as a Nack names it (NackDetail.Argument)."""

    Learner = 0
    Steps = 1
    Action = 2
    WheelCommand = 3
    RewardSensor = 4
    Gamma = 5
    Lambda = 6
    AlphaTheta = 7
    AlphaW = 8
    LearnerConfig = 9
    Sensor = 10
    CalibrationRange = 11
    RepeatBias = 12
    SafetyTimeout = 13
    BusSilence = 14
    Log = 15
    LogOffset = 16
    WeightsRange = 17
    Demon = 18
    HordeShape = 19
    DemonTrace = 20


class DemonRole(enum.IntEnum):
    """What a horde demon does with its sensor."""

    Maximize = 0
    Minimize = 1
    PredictTd = 2
    PredictGq = 3


class ErrorCode(enum.IntEnum):
    LinkDecode = 0
    BusSample = 1
    SafetyStop = 2
    Unexpected = 3
    LinkBusy = 4


MODE_KIND = UnitEnum(ModeKind)
ALGORITHM = UnitEnum(Algorithm)
TRACE_KIND = UnitEnum(TraceKind)
WEIGHT_VECTOR = UnitEnum(WeightVector)
HELLO_VERDICT = UnitEnum(HelloVerdict)
NACK_REASON = UnitEnum(NackReason)
ARGUMENT = UnitEnum(Argument)
ERROR_CODE = UnitEnum(ErrorCode)
DEMON_ROLE = UnitEnum(DemonRole)

# ---------------------------------------------------------------- structs
Version = record("Version", [("major", U16), ("minor", U16), ("patch", U16)], "A semantic version.")
VERSION = StructType(Version)

StateDrop = record(
    "StateDrop",
    [
        ("tick", U32),
        ("time_ms", U32),
        ("sensors", RAW_SENSORS),
        ("wheel_commands", ArrayOf(I8, 3)),
        ("action", U8),
        ("mode", MODE_KIND),
        ("faults", U8),
    ],
    "Telemetry: tick, robot time (ms), the 46 raw sensors, wheel commands, action, mode, faults.",
)


class ControlDrop(Record):
    """Wheel commands or a discrete action (always signed)."""


CONTROL_DROP = union(
    ControlDrop,
    [
        ("Wheels", "newtype", [("commands", ArrayOf(I8, 3))], "Speeds for motors 0..3."),
        ("Action", "newtype", [("action", U8)], "A discrete action index."),
    ],
)


class Mode(Record):
    """A mode change."""


MODE = union(
    Mode,
    [
        ("Idle", "unit", [], "Stop the wheels, keep everything."),
        ("Calibrate", "unit", [], "Run the calibration routine."),
        ("Learn", "unit", [], "Learn online with the behaviour policy."),
        ("Evaluate", "struct", [("learner", U8), ("steps", U32)], "Greedy policy, no learning."),
        ("Stop", "unit", [], "Brake now."),
        (
            "LearnFor",
            "struct",
            [("decisions", U32)],
            "Learn for exactly `decisions` learning updates (counted by the robot), then Idle.",
        ),
    ],
)

LearnerConfig = record(
    "LearnerConfig",
    [
        ("algorithm", ALGORITHM),
        ("reward_sensor", U8),
        ("gamma", F32),
        ("lambda_", F32),
        ("alpha_theta", F32),
        ("alpha_w", F32),
        ("trace", TRACE_KIND),
    ],
    "One learner's configuration (step sizes and rates as f32).",
)
LEARNER_CONFIG = StructType(LearnerConfig)

DemonConfig = record(
    "DemonConfig",
    [
        ("role", DEMON_ROLE),
        ("sensor", U8),
        ("gamma", F32),
        ("lambda_", F32),
        ("alpha_theta", F32),
        ("alpha_w", F32),
        ("trace", TRACE_KIND),
    ],
    "One horde demon's configuration (step sizes before the division by the active features).",
)
DEMON_CONFIG = StructType(DemonConfig)


class BehaviourPolicy(Record):
    """The behaviour policy while learning."""


BEHAVIOUR_POLICY = union(
    BehaviourPolicy,
    [
        ("UniformRandom", "struct", [("repeat_bias_q15", U16)], "Uniform, biased to repeat."),
        ("Fixed", "struct", [("action", U8)], "Always this action."),
    ],
)


class ParameterId(Record):
    """Which parameter GetParameter asks for."""


PARAMETER_ID = union(
    ParameterId,
    [
        ("Learner", "newtype", [("learner", U8)], "Learner k's configuration."),
        ("BehaviourPolicy", "unit", [], "The behaviour policy."),
        ("TelemetryRate", "unit", [], "This link's telemetry rate."),
        ("SafetyTimeout", "unit", [], "The host-link safety timeout."),
        ("CalibrationRange", "newtype", [("sensor", U8)], "Sensor k's calibrated range."),
        ("BusSilence", "unit", [], "The robot-bus silence threshold."),
        ("HordeShape", "unit", [], "The horde's demons of each kind."),
        ("Demon", "newtype", [("demon", U8)], "Demon k's configuration."),
        ("HordeCapacity", "unit", [], "The board's pool of demon slots."),
    ],
)


class Parameter(Record):
    """A parameter value."""


PARAMETER = union(
    Parameter,
    [
        (
            "Learner",
            "struct",
            [("learner", U8), ("config", LEARNER_CONFIG)],
            "Learner k's configuration.",
        ),
        ("BehaviourPolicy", "newtype", [("policy", BEHAVIOUR_POLICY)], "The behaviour policy."),
        ("TelemetryRate", "struct", [("period_ticks", U16)], "A StateDrop every N ticks."),
        ("SafetyTimeout", "struct", [("ms", U16)], "Stop after this much link silence."),
        (
            "CalibrationRange",
            "struct",
            [("sensor", U8), ("min", I16), ("max", I16)],
            "A sensor's calibrated raw range.",
        ),
        (
            "BusSilence",
            "struct",
            [("ms", U16)],
            "Flag the bus silent after this long without a TickMarker (Idle only).",
        ),
        (
            "HordeShape",
            "struct",
            [("control", U8), ("prediction", U8)],
            "The horde's control and prediction demons (Idle only; a new experiment).",
        ),
        (
            "Demon",
            "struct",
            [("demon", U8), ("config", DEMON_CONFIG)],
            "Demon k's configuration (Idle only; a new experiment).",
        ),
        (
            "HordeCapacity",
            "struct",
            [("control", U8), ("prediction", U8)],
            "Read-only: the most demons of each kind the board holds.",
        ),
    ],
)

WeightsChunk = record(
    "WeightsChunk",
    [
        ("learner", U8),
        ("vector", WEIGHT_VECTOR),
        ("offset", U32),
        ("total", U32),
        ("values", ListOf(I32, WEIGHTS_CHUNK_MAX)),
    ],
    "A run of one learner's fixed-point weights from index `offset`.",
)
WEIGHTS_CHUNK = StructType(WeightsChunk)


class Command(Record):
    """A host request."""

    def requires_signature(self) -> bool:
        return isinstance(self, Command.SetMode | Command.SetParameter | Command.WriteWeights)


COMMAND = union(
    Command,
    [
        ("SetMode", "newtype", [("mode", MODE)], "Change mode."),
        ("SetParameter", "newtype", [("parameter", PARAMETER)], "Set a parameter."),
        ("GetParameter", "newtype", [("id", PARAMETER_ID)], "Read a parameter."),
        ("GetStatus", "unit", [], "Ask for Status."),
        ("GetLearnerStatus", "struct", [("learner", U8)], "Ask for LearnerStatus."),
        ("ListLogs", "unit", [], "Ask for LogList."),
        ("ReadLog", "struct", [("log", U8), ("offset", U32), ("len", U16)], "Ask for LogChunk."),
        (
            "ReadWeights",
            "struct",
            [("learner", U8), ("vector", WEIGHT_VECTOR), ("offset", U32), ("len", U16)],
            "Ask for a weights chunk.",
        ),
        ("WriteWeights", "newtype", [("chunk", WEIGHTS_CHUNK)], "Write weights."),
    ],
)

Request = record(
    "Request",
    [("id", U32), ("command", COMMAND)],
    "A command with the host's id for it, echoed by the Ack or Nack; a retry keeps the id and "
    "is answered again without being applied twice (protocol/src/messages.rs Request).",
)
REQUEST = StructType(Request)
# State-changing requests whose answers the robot remembers per session.
REMEMBERED_REQUESTS = 8

TAG = OptionOf(FixedBytes(TAG_LEN))
SignedControlDrop = record(
    "SignedControlDrop",
    [("counter", U64), ("body", CONTROL_DROP), ("tag", TAG)],
    "Signed<ControlDrop>: session-key HMAC over (counter ‖ postcard(body)).",
)
SignedCommand = record(
    "SignedCommand",
    [("counter", U64), ("body", REQUEST), ("tag", TAG)],
    "Signed<Request>: session-key HMAC over (counter ‖ postcard(body)); tag None for unsigned"
    " queries.",
)

Hello = record(
    "Hello",
    [
        ("protocol_version", U8),
        ("host_version", VERSION),
        ("expected_config_hash", OptionOf(U32)),
        ("host_nonce", FixedBytes(NONCE_LEN)),
    ],
    "Host to robot, first on a link; starts a session (host_nonce fresh and random).",
)
HelloAck = record(
    "HelloAck",
    [
        ("protocol_version", U8),
        ("firmware_version", VERSION),
        ("config_hash", U32),
        ("verdict", HELLO_VERDICT),
        ("robot_nonce", FixedBytes(NONCE_LEN)),
    ],
    "Robot to host: versions, configuration hash, verdict, the robot's session nonce.",
)
Ack = record(
    "Ack", [("command_seq", U16), ("request_id", U32)], "A state-changing command was done."
)


class NackDetail(Record):
    """What exactly a Nack refers to: the robot's mode, an argument, or active fault bits."""


NACK_DETAIL = union(
    NackDetail,
    [
        ("Mode", "newtype", [("mode", MODE_KIND)], "The mode the command cannot run in."),
        ("Argument", "newtype", [("argument", ARGUMENT)], "The argument out of range."),
        ("Faults", "newtype", [("faults", U8)], "The fault bits active."),
    ],
)
Nack = record(
    "Nack",
    [
        ("command_seq", U16),
        ("request_id", U32),
        ("reason", NACK_REASON),
        ("detail", OptionOf(NACK_DETAIL)),
    ],
    "A command was refused: why, and which mode, argument or fault.",
)
Status = record(
    "Status",
    [
        ("mode", MODE_KIND),
        ("tick", U32),
        ("faults", U8),
        ("learners", U8),
        ("evaluation_steps_left", U32),
        ("telemetry_period_ticks", U16),
        ("safety_timeout_ms", U16),
        ("refused_unsigned", U32),
        ("refused_bad_tag", U32),
        ("refused_replayed", U32),
        ("link_errors", U32),
        ("bus_errors", U32),
        ("link_timeout_stops", U32),
        ("motor_fault_stops", U32),
        ("invalid_commands", U32),
        ("evaluation_reward_sum_q16", U64),
        ("evaluation_steps_done", U32),
        ("bus_frames_rejected", U32),
        ("slcan_lines_refused", U32),
        ("bus_silence_stops", U32),
        ("bus_silence_ms", U16),
    ],
    "The robot's status.",
)
LearnerStatus = record(
    "LearnerStatus",
    [
        ("learner", U8),
        ("steps", U32),
        ("recent_abs_delta_q16", U32),
        ("saturations", U32),
        ("trace_len", U16),
        ("weights_crc", U32),
    ],
    "One learner's progress: steps, recent |delta| (Q16), saturations.",
)
LogInfo = record(
    "LogInfo",
    [
        ("log", U8),
        ("epoch", U16),
        ("start", U32),
        ("end", U32),
        ("record_len", U8),
        ("overwritten", U32),
    ],
    "One log on the robot (byte offsets).",
)
LogList = record(
    "LogList", [("logs", ListOf(StructType(LogInfo), LOG_LIST_MAX))], "The robot's logs."
)
LogChunk = record(
    "LogChunk",
    [
        ("log", U8),
        ("epoch", U16),
        ("offset", U32),
        ("data", ByteVec(LOG_CHUNK_MAX)),
        ("crc", U32),
    ],
    "Bytes of a log from `offset`, with the CRC-32 of `data` as stored.",
)
Heartbeat = record(
    "Heartbeat",
    [("uptime_ms", U32)],
    "Liveness only: unsigned, so it does not refresh the robot's safety timeout (signed "
    "messages do; a signed GetStatus is the keep-alive).",
)
ErrorReport = record("ErrorReport", [("code", ERROR_CODE), ("detail", U32)], "An error report.")

# Message ids are the variant indices.
MESSAGE = UnionType(
    "Message",
    [
        Variant("StateDrop", "direct", StateDrop, StructType(StateDrop)),
        Variant("ControlDrop", "direct", SignedControlDrop, StructType(SignedControlDrop)),
        Variant("Hello", "direct", Hello, StructType(Hello)),
        Variant("HelloAck", "direct", HelloAck, StructType(HelloAck)),
        Variant("Command", "direct", SignedCommand, StructType(SignedCommand)),
        Variant("Ack", "direct", Ack, StructType(Ack)),
        Variant("Nack", "direct", Nack, StructType(Nack)),
        Variant("Status", "direct", Status, StructType(Status)),
        Variant("Parameter", "direct", Parameter, PARAMETER),
        Variant("LearnerStatus", "direct", LearnerStatus, StructType(LearnerStatus)),
        Variant("LogList", "direct", LogList, StructType(LogList)),
        Variant("LogChunk", "direct", LogChunk, StructType(LogChunk)),
        Variant("Weights", "direct", WeightsChunk, WEIGHTS_CHUNK),
        Variant("Heartbeat", "direct", Heartbeat, StructType(Heartbeat)),
        Variant("Error", "direct", ErrorReport, StructType(ErrorReport)),
    ],
)
MESSAGE_KINDS = len(MESSAGE.variants)

Frame = record("Frame", [("seq", U16), ("message", MESSAGE)], "Sequence number and message.")
FRAME = StructType(Frame)


def message_id(message: Any) -> int:
    """The wire id of a message value."""
    return MESSAGE.index_of(message)


def frame_from_json(obj: Any) -> Any:
    """A Frame from its serde JSON form (the vectors' `frame`), MalformedError if it is not one."""
    try:
        return FRAME.from_json(obj)
    except (KeyError, TypeError, ValueError, AttributeError, EncodeError) as e:
        raise MalformedError(f"not the JSON of a critter frame: {e!r}") from None


def frame_to_json(frame: Any) -> Any:
    """The serde JSON form of a Frame, as the Rust side writes it."""
    try:
        return FRAME.to_json(frame)
    except (AttributeError, TypeError, ValueError) as e:
        raise EncodeError(f"not a critter frame: {e!r}") from None
