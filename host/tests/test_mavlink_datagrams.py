"""The MAVLink bridge parses each UDP datagram on its own (critter.mavlink.parse_datagram)."""

from __future__ import annotations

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
