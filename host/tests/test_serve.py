"""`critter serve` without a robot: its socket is the owner's alone, and commands find it (or
fall back to the link) as documented. The robot side is tested in tests/hil/test_serve_hil.py."""

from __future__ import annotations

import contextlib
import os
import socket
import stat
from pathlib import Path
from types import SimpleNamespace

import pytest

from critter.errors import CritterError
from critter.robot import LinkStats
from critter.serve import (
    CONNECTED,
    SERVE_ENV,
    ServedRobot,
    Server,
    default_socket,
    find_socket,
)


def stub_robot() -> SimpleNamespace:
    """What Server touches before its link loop runs."""
    return SimpleNamespace(drop_listeners=[], reconnects=0, stats=LinkStats(), link="stub")


@pytest.fixture
def short_tmp():
    """A directory with a path short enough for a Unix socket (pytest's can be too long)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="srv") as d:
        yield Path(d)


def test_the_socket_is_born_0600_and_refuses_another_user(short_tmp: Path) -> None:
    path = short_tmp / "runs" / "serve.sock"
    server = Server(stub_robot(), path, short_tmp, owner_uid=os.getuid() + 1).start()
    try:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert stat.S_ISSOCK(path.stat().st_mode)
        # This process is not the (pretended) owner: SO_PEERCRED says so and serve refuses.
        with pytest.raises(CritterError, match=r"refused this client: user .* not this serve"):
            ServedRobot.connect(path)
        assert server.refused == 1 and server.requests.empty()
    finally:
        server.close_socket()
    assert not path.exists()


def test_the_owner_is_let_in(short_tmp: Path) -> None:
    path = short_tmp / "serve.sock"
    server = Server(stub_robot(), path, short_tmp).start()
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.connect(str(path))
            client, msg = server.requests.get(timeout=5)
            assert msg is CONNECTED and client.pid == os.getpid()
    finally:
        server.close_socket()


def test_a_client_is_gone_whatever_ends_its_reader(short_tmp: Path) -> None:
    path = short_tmp / "serve.sock"
    server = Server(stub_robot(), path, short_tmp).start()
    try:
        for last in (b"[" * 100_000 + b"]" * 100_000 + b"\n", b"x" * (2 << 20)):
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.connect(str(path))
                client, msg = server.requests.get(timeout=5)
                assert msg is CONNECTED
                # A client may say {"op": "connected"}; it reaches the loop as a request like
                # any other, not as a second arrival.
                s.sendall(b'{"op": "connected"}\n')
                assert server.requests.get(timeout=5) == (client, {"op": "connected"})
                # The deep line is answered as bad JSON. The long one ends the client's reader
                # at 1 MiB, and the rest stays unread (serve's loop would close the socket).
                s.settimeout(5)
                with contextlib.suppress(OSError):
                    s.sendall(last)
                if last.endswith(b"\n"):
                    assert b"not a JSON object" in s.recv(4096)
            # Either way the loop hears of the client's end.
            assert server.requests.get(timeout=10) == (client, None)
    finally:
        server.close_socket()


def test_a_second_serve_on_the_same_socket_is_refused(short_tmp: Path) -> None:
    path = short_tmp / "serve.sock"
    server = Server(stub_robot(), path, short_tmp).start()
    try:
        with pytest.raises(CritterError, match="already listens"):
            Server(stub_robot(), path, short_tmp).start()
    finally:
        server.close_socket()
    # A socket file left by a serve that died is taken over.
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as dead:
        dead.bind(str(path))
    server = Server(stub_robot(), path, short_tmp).start()
    server.close_socket()


def test_commands_find_serve_or_go_direct(short_tmp: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(short_tmp)
    monkeypatch.delenv(SERVE_ENV, raising=False)
    assert default_socket() == short_tmp / "runs" / "serve.sock"
    assert find_socket(None) is None  # nothing listens: the link directly
    with pytest.raises(CritterError, match="no critter serve listens at"):
        find_socket(short_tmp / "nope.sock")
    monkeypatch.setenv(SERVE_ENV, str(short_tmp / "nope.sock"))
    with pytest.raises(CritterError, match=f"unset {SERVE_ENV}"):
        find_socket(None)
    assert find_socket(None, explicit_link=True) is None  # --link beats CRITTER_SERVE
    monkeypatch.delenv(SERVE_ENV)
    server = Server(stub_robot(), default_socket(), short_tmp).start()
    try:
        assert find_socket(None) == default_socket()
        assert find_socket(None, explicit_link=True) is None
    finally:
        server.close_socket()


def test_a_partial_log_left_by_a_killed_serve_is_finished_by_the_next(short_tmp: Path) -> None:
    import json

    import pyarrow.parquet as pq

    from critter.experiment import Experiment, LearnerSpec
    from critter.serve import LogMirror
    from critter_protocol.sensors import SENSOR_COUNT
    from critter_protocol.step_log import Record, encode_chunk

    spec = LearnerSpec("greedy_gq", 13, 0.98, 0.4, 0.1, 0.001, "accumulating")
    exp = Experiment(0x1234ABCD, "0.1.0", (spec,), tuple((0, 100) for _ in range(SENSOR_COUNT)))
    recs = [Record(10 * i, i % 3, 1, 1 << 15, tuple(range(SENSOR_COUNT))) for i in range(5)]
    logs = short_tmp / "runs"
    logs.mkdir()
    # What a serve killed with SIGKILL leaves: two whole chunks and part of a third pulled.
    data = encode_chunk(0, 7, 0, recs[:3]) + encode_chunk(1, 7, 3, recs[3:])
    left = logs / "steplog-000-e7.parquet"
    Path(f"{left}.partial").write_bytes(data + data[:40])
    meta = {"epoch": 7, "start": 0, "experiment": exp.to_json()}
    Path(f"{left}.partial.json").write_text(json.dumps(meta))
    # And one whose record is damaged: kept, and named.
    bad = logs / "steplog-001-e8.parquet"
    Path(f"{bad}.partial").write_bytes(data)
    Path(f"{bad}.partial.json").write_text("{")
    said: list[str] = []
    mirror = LogMirror(stub_robot(), logs, say=said.append)
    mirror.recover()
    table = pq.read_table(left)
    assert table.column("tick").to_pylist() == [0, 10, 20, 30, 40]
    assert not Path(f"{left}.partial").exists() and not Path(f"{left}.partial.json").exists()
    assert [f["records"] for f in mirror.finished] == [5]
    assert Path(f"{bad}.partial").exists() and not bad.exists()
    assert any("kept" in s and bad.name in s for s in said), said
    # A partial beside a finished file of its name is kept too.
    Path(f"{left}.partial").write_bytes(data)
    # Started on that directory, a Server finishes what is left before it listens.
    other = logs / "steplog-002-e9.parquet"
    Path(f"{other}.partial").write_bytes(encode_chunk(0, 9, 0, recs))
    Path(f"{other}.partial.json").write_text(json.dumps({**meta, "epoch": 9}))
    server = Server(stub_robot(), short_tmp / "s.sock", logs, say=said.append).start()
    try:
        assert pq.read_table(other).num_rows == 5 and not Path(f"{other}.partial").exists()
        # A second serve on the same socket is refused, and leaves the running one's partial
        # file alone.
        growing = logs / "steplog-003-e9.parquet"
        Path(f"{growing}.partial").write_bytes(encode_chunk(0, 9, 0, recs))
        Path(f"{growing}.partial.json").write_text(json.dumps({**meta, "epoch": 9}))
        with pytest.raises(CritterError, match="already listens"):
            Server(stub_robot(), short_tmp / "s.sock", logs, say=said.append).start()
        assert Path(f"{growing}.partial").exists() and not growing.exists()
    finally:
        server.close_socket()
    assert Path(f"{left}.partial").exists()
    assert any("kept" in s and "exists beside it" in s for s in said), said


@pytest.mark.parametrize(
    ("sent", "says"),
    [(b"\x86\xff\xfe garbage\n", "not critter serve's protocol"),
     (b"[1, 2]\n", "not critter serve's protocol"),
     (b"x" * (2 << 20), "without a line end")],
)  # fmt: skip
def test_a_socket_that_is_not_serve_is_named_as_such(short_tmp: Path, sent: bytes, says: str):
    import threading

    path = short_tmp / "other.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(str(path))
    server.listen(1)

    def talk() -> None:
        conn, _ = server.accept()
        with conn, contextlib.suppress(OSError):
            conn.sendall(sent)
            conn.recv(1)  # until the client hangs up

    threading.Thread(target=talk, daemon=True).start()
    try:
        with pytest.raises(CritterError, match=says):
            ServedRobot.connect(path)
    finally:
        server.close()
