"""Opening the robot link named by `--link`: a serial device, a pyserial URL or tcp://."""

from __future__ import annotations

import socket
from typing import Any

import serial

from critter.errors import CritterError
from critter.settings import Settings
from critter_protocol.client import SocketTransport

READ_TIMEOUT_S = 0.02
CONNECT_TIMEOUT_S = 3.0


class TcpTransport(SocketTransport):
    """tcp://host:port, with TCP_NODELAY so small command frames go out at once."""

    def close(self) -> None:
        self.sock.close()


def open_transport(settings: Settings) -> Any:
    """A Transport with `close()`; CritterError naming the fix if the robot is unreachable."""
    link = settings.link
    if link.startswith("tcp://"):
        host, _, port = link.removeprefix("tcp://").rpartition(":")
        if host.startswith("[") and host.endswith("]"):
            host = host[1:-1]  # an IPv6 address, tcp://[::1]:PORT
        try:
            sock = socket.create_connection((host or "127.0.0.1", int(port)), CONNECT_TIMEOUT_S)
        except OSError as e:
            raise CritterError(
                f"cannot reach the robot at {link}: {e.strerror or e}; start the firmware or "
                "check --link"
            ) from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return TcpTransport(sock, timeout=READ_TIMEOUT_S)
    try:
        return serial.serial_for_url(link, baudrate=settings.baud, timeout=READ_TIMEOUT_S)
    except (serial.SerialException, ValueError, OSError) as e:
        raise CritterError(
            f"cannot open the robot link {link}: {e}; check the device or URL (--link) and "
            "that nothing else holds it"
        ) from None
