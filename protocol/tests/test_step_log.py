"""The step-log format in Python against the Rust golden vectors (protocol/vectors/step_log.json):
Python parses Rust's chunks to the vector's records and encodes the records to Rust's bytes, and
refuses the bad chunks with the same typed error."""

import json
import pathlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from critter_protocol import step_log
from critter_protocol.sensors import SENSOR_COUNT

VECTORS = json.loads(
    (pathlib.Path(__file__).resolve().parents[1] / "vectors" / "step_log.json").read_text()
)


def test_the_constants_are_rusts():
    assert VECTORS["chunk_bytes"] == step_log.CHUNK_BYTES
    assert VECTORS["chunk_header_bytes"] == step_log.CHUNK_HEADER_BYTES
    assert VECTORS["record_bytes"] == step_log.RECORD_BYTES == 8 + 2 * SENSOR_COUNT
    assert VECTORS["records_per_chunk"] == step_log.RECORDS_PER_CHUNK
    flags = dict(VECTORS["flags"])
    assert flags.pop("last_action_shift") == step_log.LAST_ACTION_SHIFT
    assert flags == {f.name: int(f) for f in step_log.Flag}


@pytest.mark.parametrize("vector", VECTORS["chunks"], ids=lambda v: f"seq{v['header']['seq']}")
def test_chunks_both_directions(vector):
    slot = bytes.fromhex(vector["slot"])
    header, records = step_log.parse_chunk(slot)
    assert header == step_log.ChunkHeader(**vector["header"])
    expected = [step_log.Record(**{**r, "sensors": tuple(r["sensors"])}) for r in vector["records"]]
    assert records == expected
    encoded = step_log.encode_chunk(header.seq, header.epoch, header.first_decision, records)
    assert encoded == slot


def test_a_pulled_log_parses_chunk_by_chunk():
    data = b"".join(bytes.fromhex(v["slot"]) for v in VECTORS["chunks"])
    headers, records = step_log.parse_log(data)
    assert [h.seq for h in headers] == [0, 1]
    assert len(records) == sum(v["header"]["records"] for v in VECTORS["chunks"])
    with pytest.raises(step_log.LogFormatError, match="whole chunks"):
        step_log.parse_log(data[:-1])


ERRORS = {
    "BadCrc": step_log.LogCrcError,
    "WrongRecordLen": step_log.LogFormatError,
    "TooManyRecords": step_log.LogFormatError,
    "Truncated": step_log.LogFormatError,
}
FRAGMENTS = {
    "BadCrc": "pull it again",
    "WrongRecordLen": "one release",
    "TooManyRecords": "corrupt",
    "Truncated": "cut off",
}


@pytest.mark.parametrize("case", VECTORS["bad"], ids=lambda c: c["name"])
def test_bad_chunks_give_the_same_typed_error(case):
    with pytest.raises(ERRORS[case["error"]], match=FRAGMENTS[case["error"]]):
        step_log.parse_chunk(bytes.fromhex(case["bytes"]))


_I16 = st.integers(min_value=-(1 << 15), max_value=(1 << 15) - 1)
_RECORD = st.builds(
    step_log.Record,
    tick=st.integers(min_value=0, max_value=(1 << 32) - 1),
    action=st.integers(min_value=0, max_value=255),
    flags=st.integers(min_value=0, max_value=255),
    mu_q15=st.integers(min_value=0, max_value=(1 << 16) - 1),
    sensors=st.tuples(*[_I16] * SENSOR_COUNT),
)


@given(records=st.lists(_RECORD, max_size=step_log.RECORDS_PER_CHUNK), seq=st.integers(0, 1000))
def test_any_chunk_round_trips_and_any_flipped_bit_is_refused(records, seq):
    slot = step_log.encode_chunk(seq, 3, 10 * seq, records)
    header, back = step_log.parse_chunk(slot)
    assert back == records and header.seq == seq
    used = header.used_bytes
    for bit in (0, 8 * 13 + 3, 8 * (used - 1) + 7):
        flipped = bytearray(slot)
        flipped[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(step_log.LogFormatError):
            step_log.parse_chunk(bytes(flipped))
