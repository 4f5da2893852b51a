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
