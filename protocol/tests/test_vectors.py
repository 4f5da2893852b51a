"""The Rust golden vectors (protocol/vectors) checked by the independent Python implementation,
in both directions: Python decodes Rust's bytes to the vector's value, and Python encodes the
value to Rust's bytes."""

import json
import pathlib

import can
import pytest

from critter_protocol import bus, errors
from critter_protocol.auth import Key, SessionKey, tag
from critter_protocol.link import PROTOCOL_VERSION, FrameDecoder, decode_frame, encode_frame
from critter_protocol.messages import (
    CONTROL_DROP,
    FRAME,
    REQUEST,
    frame_from_json,
    frame_to_json,
    message_id,
)
from critter_protocol.postcard import Reader

VECTORS = pathlib.Path(__file__).resolve().parents[1] / "vectors"


def load(name):
    return json.loads((VECTORS / name).read_text())


FRAMES = load("frames.json")["frames"]
SIGNING = load("signing.json")
CAN = load("can.json")["frames"]
BAD = load("bad_input.json")["cases"]


def test_json_that_is_no_frame_is_a_malformed_error():
    for obj in [{}, {"seq": 1}, {"seq": 1, "message": {"NoSuchMessage": {}}}, [], "x"]:
        with pytest.raises(errors.MalformedError):
            frame_from_json(obj)
    assert frame_to_json(frame_from_json(FRAMES[0]["frame"])) is not None


def test_vectors_cover_every_message_kind():
    assert load("frames.json")["protocol_version"] == PROTOCOL_VERSION
    assert {v["message_id"] for v in FRAMES} == set(range(15))


@pytest.mark.parametrize("vector", FRAMES, ids=[v["name"] for v in FRAMES])
def test_frame_vector_both_directions(vector):
    value = FRAME.from_json(vector["frame"])
    wire = bytes.fromhex(vector["wire"])
    # Rust bytes -> Python value
    assert decode_frame(wire) == value
    # Python value -> Rust bytes, both the postcard body and the framed wire bytes
    body = bytearray()
    FRAME.encode(value, body)
    assert body.hex() == vector["postcard"]
    assert encode_frame(value) == wire
    assert message_id(value.message) == vector["message_id"]
    # The JSON mapping is faithful too (floats compared as the f32 they are).
    assert FRAME.from_json(FRAME.to_json(value)) == value


@pytest.mark.parametrize("vector", SIGNING["signed"], ids=[v["name"] for v in SIGNING["signed"]])
def test_signing_vector_both_directions(vector):
    key = Key.parse(SIGNING["key"])
    frame = decode_frame(bytes.fromhex(vector["wire"]))
    assert frame == FRAME.from_json(vector["frame"])
    signed = frame.message
    assert signed.counter == vector["counter"]
    body_type = CONTROL_DROP if vector["name"].startswith("control") else REQUEST
    body = bytearray()
    body_type.encode(signed.body, body)
    assert body.hex() == vector["body_postcard"]
    assert body_type.decode(Reader(bytes(body))) == signed.body
    host_nonce = bytes.fromhex(SIGNING["host_nonce"])
    robot_nonce = bytes.fromhex(SIGNING["robot_nonce"])
    session = SessionKey(key, host_nonce, robot_nonce)
    assert session.raw.hex() == SIGNING["session_key"]
    assert tag(session, signed.counter, signed.body).hex() == vector["tag"]
    assert signed.tag.hex() == vector["tag"]
    # Under another session's key the same frame does not verify.
    assert tag(SessionKey(key, robot_nonce, host_nonce), signed.counter, signed.body) != signed.tag


@pytest.mark.parametrize("vector", CAN, ids=[f"{v['id']:#05x}" for v in CAN])
def test_can_vector_both_directions(vector):
    fields = dict(vector["fields"])
    kind = getattr(bus, fields.pop("kind"))
    if "values" in fields:
        fields["values"] = tuple(fields["values"])
    frame = kind(**fields)
    message = bus.encode(frame)
    assert message.arbitration_id == vector["id"]
    assert not message.is_extended_id
    assert bytes(message.data).hex() == vector["data"]
    received = can.Message(
        arbitration_id=vector["id"], data=bytes.fromhex(vector["data"]), is_extended_id=False
    )
    assert bus.decode(received) == frame
    # The SLCAN line python-can's slcan interface would send for this frame.
    text = f"t{message.arbitration_id:03X}{message.dlc:d}" + message.data.hex().upper() + "\r"
    assert text == vector["slcan"]


ERROR_TYPES = {
    "BadCrc": errors.BadCrcError,
    "WrongVersion": errors.WrongVersionError,
    "UnknownMessage": errors.UnknownMessageError,
    "Truncated": errors.TruncatedError,
    "Malformed": errors.MalformedError,
    "Garbage": errors.GarbageError,
    "NonCanonical": errors.NonCanonicalError,
}


@pytest.mark.parametrize("case", BAD, ids=[c["name"] for c in BAD])
def test_bad_input_vectors_give_the_same_typed_error(case):
    wire = bytes.fromhex(case["wire"])
    with pytest.raises(ERROR_TYPES[case["error"]]):
        decode_frame(wire)
    decoder = FrameDecoder()
    items = decoder.feed(wire)
    if (end := decoder.finish()) is not None:
        items.append(end)
    if not wire.strip(b"\x00"):
        assert items == []  # the stream decoder skips empty frames
    else:
        assert len(items) == 1 and isinstance(items[0], ERROR_TYPES[case["error"]])


MUTATIONS = load("bad_input.json")["mutations"]


def test_python_agrees_with_rust_on_every_mutated_frame():
    verdicts = {"ok": 0}
    for case in MUTATIONS:
        wire = bytes.fromhex(case["wire"])
        try:
            frame = decode_frame(wire)
        except errors.FrameError as e:
            assert case["result"] != "ok", f"{case['wire']}: Rust accepts, Python says {e!r}"
            assert isinstance(e, ERROR_TYPES[case["result"]]), f"{case['wire']}: {e!r}"
            verdicts[case["result"]] = verdicts.get(case["result"], 0) + 1
            continue
        assert case["result"] == "ok", f"{case['wire']}: Python accepts, Rust says {case['result']}"
        assert encode_frame(frame).hex() == case["reencoded"]
        verdicts["ok"] += 1
    # The mutations reach both outcomes in quantity: decoded frames and refusals.
    assert len(MUTATIONS) == 400
    assert verdicts["ok"] > 40 and verdicts.get("Malformed", 0) + verdicts.get("Truncated", 0) > 40
