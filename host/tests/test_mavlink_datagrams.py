"""The MAVLink bridge: each UDP datagram parsed on its own (critter.mavlink.parse_datagram), long
STATUSTEXTs in chunks, and whole numbers for the choices and counts a PARAM_SET sets."""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from critter.mavlink import parse_datagram

ML = mavutil.mavlink


def packet(index: int) -> bytes:
    encoder = ML.MAVLink(None, srcSystem=255)
    return bytes(encoder.param_request_read_encode(1, 1, b"", index).pack(encoder))


def test_a_truncated_datagram_costs_only_itself() -> None:
    # The ground station's datagrams: a packet cut short, then ten whole ones.
    datagrams = [packet(0)[:9]] + [packet(i) for i in range(1, 11)]
    got = [parse_datagram(ML.MAVLink, d) for d in datagrams]
    assert got[0] == []
    assert [[m.param_index for m in msgs] for msgs in got[1:]] == [[i] for i in range(1, 11)]


def test_a_datagram_of_several_packets_and_one_of_noise() -> None:
    both = packet(3) + packet(4)
    assert [m.param_index for m in parse_datagram(ML.MAVLink, both)] == [3, 4]
    assert parse_datagram(ML.MAVLink, b"\xfd\x00garbage\xfe\xff" * 20) == []
    assert parse_datagram(ML.MAVLink, b"") == []


def test_a_long_statustext_is_cut_into_chunks_between_characters() -> None:
    from critter.mavlink import text_chunks

    assert text_chunks("fault bus_timeout raised") == [b"fault bus_timeout raised"]
    message = "L1_GAMMA refused: learner.1.gamma: 1.5 is outside [0, 1): give γ below 1"
    chunks = text_chunks(message)
    assert len(chunks) == 2 and all(len(c) <= 50 for c in chunks)
    assert b"".join(chunks).decode() == message
    # γ is two bytes: a chunk ends before it rather than through it.
    cut = text_chunks("x" * 49 + "γ" + "y")
    assert cut == [b"x" * 49, "γy".encode()]
    # A text that fills its last chunk is ended by an empty one (a receiver ends at a short
    # chunk); one of exactly 50 bytes is a single full STATUSTEXT.
    assert text_chunks("z" * 100) == [b"z" * 50, b"z" * 50, b""]
    assert text_chunks("z" * 50) == [b"z" * 50]


def test_a_choice_or_a_count_from_param_set_must_be_whole() -> None:
    from critter import params
    from critter.errors import CritterError
    from critter.mavlink import as_text

    algo = params.Name("learner", learner=1, field="algorithm")
    assert as_text(algo, 1.0) == list(params.ALGORITHMS)[1]
    for name, value in (
        (algo, 0.4),
        (params.Name("learner", learner=1, field="reward_sensor"), 13.6),
        (params.Name("safety_timeout"), 250.7),
        (params.Name("telemetry_period"), 2.5),
    ):
        with pytest.raises(CritterError, match="not a whole number"):
            as_text(name, value)
    with pytest.raises(CritterError, match=r"not one of 0\.\.2"):
        as_text(algo, 3.0)
    assert as_text(params.Name("safety_timeout"), 250.0) == "250"


def test_sys_status_packs_counters_past_their_field() -> None:
    """errors_comm is a uint16: 65,536 CRC errors on a noisy link ended the bridge, packing
    failed. It stops at 65,535; the battery, not measured, is UINT16_MAX."""
    import io
    from types import SimpleNamespace

    from critter.mavlink import Bridge

    out = io.BytesIO()
    mav = ML.MAVLink(SimpleNamespace(write=out.write), srcSystem=1, srcComponent=1)
    fake = SimpleNamespace(
        mav=mav,
        robot=SimpleNamespace(stats=SimpleNamespace(crc_errors=70_000)),
    )
    Bridge.sys_status(fake, SimpleNamespace(faults=0b101))
    (msg,) = parse_datagram(ML.MAVLink, out.getvalue())
    assert msg.get_type() == "SYS_STATUS"
    assert msg.errors_comm == 65_535 and msg.errors_count1 == 0b101
    assert msg.voltage_battery == 65_535
