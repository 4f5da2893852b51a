"""Python host-link framing: typed errors, any chunking, resync after garbage, never raising
anything but the protocol's own errors."""

import contextlib
import json
import pathlib

import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from critter_protocol import errors
from critter_protocol.link import (
    DEFAULT_LINK_BAUD,
    DEFAULT_TELEMETRY_PERIOD_TICKS,
    MAX_ENCODED,
    MAX_WIRE_FRAME,
    PROTOCOL_VERSION,
    STATE_DROP_MAX_WIRE,
    FrameDecoder,
    crc32,
    decode_frame,
    encode_frame,
    hello_verdict,
    telemetry_period_for,
)
from critter_protocol.messages import (
    FRAME,
    Frame,
    Heartbeat,
    Hello,
    HelloVerdict,
    ModeKind,
    StateDrop,
    Version,
)

VECTORS = pathlib.Path(__file__).resolve().parents[1] / "vectors"
FRAMES = [
    FRAME.from_json(v["frame"]) for v in json.loads((VECTORS / "frames.json").read_text())["frames"]
]
WIRES = [encode_frame(f) for f in FRAMES]

# Each example carries 10 to 20 garbage regions, so 1,000 examples are over 10,000 randomized
# garbage-between-frames cases, in about two seconds.
FAST = settings(
    max_examples=1_000,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def test_largest_state_drop_frames_to_120_bytes():
    drop = StateDrop(
        tick=2**32 - 1,
        time_ms=2**32 - 1,
        sensors=(-32768,) * 46,
        wheel_commands=(-128,) * 3,
        action=255,
        mode=ModeKind.Stopped,
        faults=255,
    )
    assert len(encode_frame(Frame(seq=65535, message=drop))) == STATE_DROP_MAX_WIRE == 120
    assert max(len(w) for w in WIRES) <= MAX_WIRE_FRAME


def test_default_telemetry_rate_keeps_a_quarter_of_the_link_free():
    assert DEFAULT_TELEMETRY_PERIOD_TICKS == 2
    drops_per_second = 100 / DEFAULT_TELEMETRY_PERIOD_TICKS
    assert drops_per_second * STATE_DROP_MAX_WIRE <= 0.75 * DEFAULT_LINK_BAUD / 10
    assert 100 * STATE_DROP_MAX_WIRE > 0.75 * DEFAULT_LINK_BAUD / 10  # every tick would not fit
    assert telemetry_period_for(57_600, 25, STATE_DROP_MAX_WIRE) == 3


def test_hello_verdicts():
    v = Version(major=0, minor=1, patch=0)
    assert hello_verdict(Hello(9, v, None), 5) == HelloVerdict.ProtocolMismatch
    assert hello_verdict(Hello(PROTOCOL_VERSION, v, 4), 5) == HelloVerdict.ConfigMismatch
    assert hello_verdict(Hello(PROTOCOL_VERSION, v, 5), 5) == HelloVerdict.Accepted
    assert hello_verdict(Hello(PROTOCOL_VERSION, v, None), 5) == HelloVerdict.Accepted


def test_oversized_and_truncated_streams():
    hb = Frame(seq=1, message=Heartbeat(uptime_ms=2))
    d = FrameDecoder()
    items = d.feed(b"\x07" * (MAX_ENCODED + 40) + encode_frame(hb))
    assert isinstance(items[0], errors.OversizedError) and items[1:] == [hb]
    with pytest.raises(errors.OversizedError):
        decode_frame(b"\x01" * (MAX_ENCODED + 1))
    assert d.feed(encode_frame(hb)[:-3]) == []
    assert isinstance(d.finish(), errors.TruncatedError)


def test_encoding_out_of_range_values_raises_encode_error():
    with pytest.raises(errors.EncodeError):
        encode_frame(Frame(seq=70000, message=Heartbeat(uptime_ms=1)))
    with pytest.raises(errors.EncodeError):
        encode_frame(Frame(seq=1, message=Heartbeat(uptime_ms=-1)))
    with pytest.raises(errors.EncodeError):
        encode_frame(Frame(seq=1, message="not a message"))


@FAST
@given(
    items=st.lists(
        st.tuples(st.integers(0, len(WIRES) - 1), st.binary(max_size=40)), min_size=10, max_size=20
    ),
    chunk=st.integers(1, 64),
)
def test_garbage_between_frames_is_reported_once_and_never_loses_a_frame(items, chunk):
    stream = bytearray()
    regions = 0
    for i, garbage in items:
        if any(garbage):
            regions += 1
        stream += garbage + WIRES[i]
    d = FrameDecoder()
    out = []
    for at in range(0, len(stream), chunk):
        out += d.feed(stream[at : at + chunk])
    assert d.finish() is None
    frames = [x for x in out if isinstance(x, Frame)]
    reported = [x for x in out if not isinstance(x, Frame)]
    assert frames == [FRAMES[i] for i, _ in items]
    assert len(reported) == regions
    assert all(isinstance(e, errors.FrameError) for e in reported)


@FAST
@given(pieces=st.lists(st.binary(max_size=300), min_size=10, max_size=10))
def test_arbitrary_bytes_raise_only_protocol_errors(pieces):
    d = FrameDecoder()
    for item in d.feed(b"".join(pieces)):
        if isinstance(item, Frame):
            wire = encode_frame(item)
            assert encode_frame(decode_frame(wire)) == wire
        else:
            assert isinstance(item, errors.FrameError)
    for data in pieces:
        # Anything but a FrameError propagates and fails the test.
        with contextlib.suppress(errors.FrameError):
            decode_frame(data)


def _reframe(payload: bytes) -> bytes:
    """Frame payload bytes with a fresh CRC, as a sender with a bug (or an attacker) would."""
    body = payload[:-4]
    return b"\x00" + cobs.encode(body + crc32(body).to_bytes(4, "little")) + b"\x00"


@FAST
@given(
    index=st.integers(0, len(WIRES) - 1),
    edits=st.lists(st.tuples(st.integers(0, 255), st.integers(0, 255)), min_size=1, max_size=4),
    cut=st.integers(0, 8),
)
def test_mutated_frames_with_valid_crc_decode_or_raise_frame_errors(index, edits, cut):
    payload = bytearray(cobs.decode(WIRES[index][1:-1]))
    for at, value in edits:
        payload[1 + at % (len(payload) - 5)] = value
    payload = payload[: max(5, len(payload) - cut)]
    try:
        frame = decode_frame(_reframe(bytes(payload)))
    except errors.FrameError:
        return
    # Compared as bytes: a mutated f32 may be NaN, which equals nothing.
    wire = encode_frame(frame)
    assert encode_frame(decode_frame(wire)) == wire
