"""A buffered SLCAN bus: python-can's ``slcan`` wire format, read in blocks, written per tick.

python-can's ``slcan`` interface reads one byte per call and writes (and flushes) one frame per
call: about 100 us per received frame over ``socket://``, which bounds a lockstep tick. This
bus speaks the same lines (``tIIIL<data>`` / ``TIIIIIIIIL<data>`` / ``rIIIL`` / ``RIIIIIIIIL``,
``\\r``-terminated, ``O`` on open, ``C`` on shutdown) but

- reads whatever has arrived in one call and parses every complete line in it;
- queues sent frames and writes them in one write when the caller next waits for input
  (``recv``), or at ``send_pending()``; a tick's twenty frames are one TCP segment;
- parses a whole read's lines at once into plain ``(id, extended, remote, dlc, data)`` tuples
  (:data:`RawFrame`), and builds a :class:`can.Message` only for ``recv``: the simulator's
  runner takes a tick's frames with ``recv_frames`` and decodes the payloads itself.

Lines python-can decodes into a frame decode into the same :class:`can.Message` here (id,
standard or extended, remote, DLC, data). Acks (``\\r``), error bells (``\\a``) and lines
that are no frame (``V...``, ``z``...) are skipped and counted in ``other_lines``; a frame line
that is malformed (a bad hex digit, a DLC above 8 or a data field that does not match it, an
id out of range, a line over 64 bytes) is refused and counted in ``bad_lines`` instead of
raising, where python-can raises or returns a truncated frame. CAN FD lines are refused too:
the robot bus is classic CAN.

``channel`` is ``socket://HOST:PORT`` (TCP, as the native firmware and QEMU's UART serve the
bus) or a serial device or pyserial URL.
"""

from __future__ import annotations

import binascii
import collections
import contextlib
import select
import socket
import struct
import threading
import time
from collections.abc import Iterable, Sequence
from typing import Any

import can

_MAX_LINE = 64  # the longest classic frame line is 27 bytes
_FLUSH_BYTES = 1 << 16  # write queued frames at once beyond this
# python-can's slcan bitrate codes.
_BITRATES = {10_000: "S0", 20_000: "S1", 50_000: "S2", 100_000: "S3", 125_000: "S4",
             250_000: "S5", 500_000: "S6", 750_000: "S7", 1_000_000: "S8",
             83_300: "S9"}  # fmt: skip


def encode_frame(msg: can.Message) -> bytes:
    """The SLCAN line of a classic CAN frame, as python-can's ``slcan`` writes it."""
    if msg.is_fd:
        raise ValueError("CAN FD frames have no place on the robot bus (classic CAN)")
    if msg.is_remote_frame:
        if msg.is_extended_id:
            return b"R%08X%d\r" % (msg.arbitration_id, msg.dlc)
        return b"r%03X%d\r" % (msg.arbitration_id, msg.dlc)
    head = b"T%08X%d" % (msg.arbitration_id, msg.dlc) if msg.is_extended_id else (
        b"t%03X%d" % (msg.arbitration_id, msg.dlc))  # fmt: skip
    return head + binascii.hexlify(msg.data).upper() + b"\r"


class FrameTextEncoder:
    """The SLCAN text of a fixed sequence of standard-id data frames (a tick's frames), from
    their signal values in one pass: one ``struct`` pack of every frame's data, one hex
    conversion, and the lines spliced from it. Byte for byte what ``send_standard_frames``
    queues for the same (id, data) frames (a test checks it)."""

    def __init__(self, layouts: Sequence[tuple[int, struct.Struct]]) -> None:
        fmt, heads, offsets, at = "<", [], [], 0
        for frame_id, layout in layouts:
            if not layout.format.startswith("<"):
                raise ValueError(f"the layout of {frame_id:#05x} is not little-endian packed")
            fmt += layout.format[1:]
            heads.append(b"t%03X%d" % (frame_id, layout.size))
            offsets.append((2 * at, 2 * (at + layout.size)))
            at += layout.size
        self._struct = struct.Struct(fmt)
        if self._struct.size != at:
            raise ValueError("the frame layouts pack with padding; give '<' layouts")
        self._heads, self._offsets = heads, offsets
        self.frames = len(heads)

    def encode(self, values: Sequence[int]) -> bytes:
        """The lines of the frames whose signal values, frame after frame, are ``values``;
        raises ``struct.error`` if one does not fit its signal."""
        text = binascii.hexlify(self._struct.pack(*values)).upper()
        parts = []
        for head, (a, b) in zip(self._heads, self._offsets, strict=True):
            parts += (head, text[a:b], b"\r")
        return b"".join(parts)


RawFrame = tuple[int, bool, bool, int, bytes]
"""A received classic CAN frame: (id, extended id, remote, DLC, data)."""

_HEX_DIGITS = b"0123456789abcdefABCDEF"
_SKIPPED = frozenset((b"", b"z", b"Z"))  # an empty line and the transmit acks: no frame


def _is_hex(digits: bytes) -> bool:
    return not digits.translate(None, _HEX_DIGITS)


def decode_raw(line: bytes) -> RawFrame | None:
    """The frame an SLCAN line (without its terminator) means, as a :data:`RawFrame`, or None
    if it is no frame line; raises ValueError if it is a frame line that is malformed."""
    if not line:
        return None
    if not line.isascii() or not line.isalnum():
        raise ValueError(f"{line!r} is not an SLCAN line (letters and hex digits)")
    kind = line[0]
    if kind in (0x74, 0x72):  # t, r: 11-bit id
        id_end, limit, extended = 4, 0x7FF, False
    elif kind in (0x54, 0x52, 0x78):  # T, R, x: 29-bit id
        id_end, limit, extended = 9, 0x1FFFFFFF, True
    elif kind in b"dDbB":
        raise ValueError("a CAN FD frame; the robot bus is classic CAN")
    else:
        return None
    if len(line) <= id_end or not _is_hex(line[1:id_end]):
        raise ValueError(f"the id of {line!r} is not {id_end - 1} hex digits")
    can_id = int(line[1:id_end], 16)
    if can_id > limit:
        raise ValueError(f"id {can_id:#x} is out of range for its kind")
    dlc = line[id_end] - 0x30
    if not 0 <= dlc <= 8:
        raise ValueError(f"the DLC of {line!r} is not a digit 0..8")
    if kind in (0x72, 0x52):  # remote
        if len(line) != id_end + 1:
            raise ValueError(f"a remote frame carries no data: {line!r}")
        return can_id, extended, True, dlc, b""
    body = line[id_end + 1 :]
    if len(body) != 2 * dlc or not _is_hex(body):
        raise ValueError(f"the data of {line!r} is not {dlc} bytes of hex")
    return can_id, extended, False, dlc, binascii.unhexlify(body)


def to_message(frame: RawFrame, timestamp: float = 0.0) -> can.Message:
    """The :class:`can.Message` of a :data:`RawFrame`, as python-can's ``slcan`` builds it."""
    can_id, extended, remote, dlc, data = frame
    return can.Message(arbitration_id=can_id, is_extended_id=extended, is_remote_frame=remote,
                       dlc=dlc, data=data, timestamp=timestamp)  # fmt: skip


def decode_line(line: bytes) -> can.Message | None:
    """The frame an SLCAN line (without its terminator) means, or None if it is no frame line;
    raises ValueError if it is a frame line that is malformed."""
    frame = decode_raw(line)
    return None if frame is None else to_message(frame, time.time())


class SlcanLines:
    """Splits received bytes into SLCAN lines and decodes them (counting what it skips).

    Every complete line of a fed chunk is parsed in one pass over the chunk; the frames wait
    in ``frames`` with the time their chunk arrived (``stamps``)."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.frames: collections.deque[RawFrame] = collections.deque()
        self.stamps: collections.deque[float] = collections.deque()
        self.bad_lines = 0
        self.other_lines = 0
        self._discarding = False  # inside a line already too long: drop up to its end

    @property
    def messages(self) -> list[can.Message]:
        """The frames waiting, as Messages (for inspection; ``frames`` is the queue)."""
        return [to_message(f, t) for f, t in zip(self.frames, self.stamps, strict=True)]

    def feed(self, chunk: bytes) -> None:
        buf = self.buffer
        buf += chunk
        start = 0
        if self._discarding:
            end = min((i for i in (buf.find(b"\r"), buf.find(b"\a")) if i >= 0), default=-1)
            if end < 0:
                buf.clear()
                return
            self._discarding = False
            start = end + 1
        end = max(buf.rfind(b"\r"), buf.rfind(b"\a"))
        if end >= start:
            block = bytes(buf[start : end + 1])
            del buf[: end + 1]
            if b"\a" in block:
                self._lines_with_bells(block)
            else:
                self._lines(block.split(b"\r")[:-1], time.time())
        elif start:
            del buf[:start]
        if len(buf) > _MAX_LINE:
            # No terminator in sight: a line longer than any frame. Refuse it, up to its end.
            self.bad_lines += 1
            self._discarding = True
            buf.clear()

    def _lines(self, lines: list[bytes], stamp: float) -> None:
        """Decode ``\r``-terminated lines (terminators removed)."""
        frames, stamps, skipped = self.frames, self.stamps, _SKIPPED
        for line in lines:
            if line in skipped:
                self.other_lines += 1
                continue
            if len(line) > _MAX_LINE:
                self.bad_lines += 1
                continue
            try:
                frame = decode_raw(line)
            except ValueError:
                self.bad_lines += 1
                continue
            if frame is None:
                self.other_lines += 1
            else:
                frames.append(frame)
                stamps.append(stamp)

    def _lines_with_bells(self, block: bytes) -> None:
        """A block with error bells: a line ended by ``\a`` is refused (or, if empty, skipped
        as a bare bell), the others decode as usual."""
        stamp = time.time()
        start = 0
        while start < len(block):
            end_r = block.find(b"\r", start)
            end_a = block.find(b"\a", start)
            end = end_r if end_a < 0 or (0 <= end_r < end_a) else end_a
            line = block[start:end]
            start = end + 1
            if block[end] == 0x07:
                if line:
                    self.bad_lines += 1
                else:
                    self.other_lines += 1
            else:
                self._lines([line], stamp)


# How long a write waits for a peer that takes no bytes before the bus fails.
WRITE_TIMEOUT_S = 10.0


class SerialChannelError(can.CanInitializationError):
    """A channel that is no socket:// URL did not open as a serial device."""


class BusWriteAborted(can.CanOperationError):
    """A write waiting for the peer was given up because a stop was asked for."""


class BufferedSlcanBus(can.BusABC):
    """SLCAN over TCP or a serial port, reading in blocks and writing a tick's frames at once
    (module docstring). ``bitrate`` and ``sleep_after_open`` are python-can's: with a bitrate
    the device gets ``C``, ``Sn``, an empty line and ``O`` before the ``O`` of the open."""

    def __init__(self, channel: str, bitrate: int | None = None,
                 sleep_after_open: float = 0.0, connect_timeout: float = 1.0,
                 write_timeout: float = WRITE_TIMEOUT_S, **kwargs: Any) -> None:  # fmt: skip
        if not write_timeout > 0:  # (NaN too)
            raise ValueError(f"write_timeout must be a positive number of seconds, not "
                             f"{write_timeout}")  # fmt: skip
        self.write_timeout = write_timeout
        self._abort = threading.Event()
        if bitrate is not None and bitrate not in _BITRATES:
            raise ValueError(f"bitrate {bitrate} is not an SLCAN bitrate; choose one of "
                             f"{', '.join(str(b) for b in _BITRATES)}")  # fmt: skip
        self._sock: socket.socket | None = None
        self._serial: Any = None
        if channel.startswith("socket://"):
            host, _, port = channel[len("socket://") :].rpartition(":")
            if host.startswith("[") and host.endswith("]"):
                host = host[1:-1]  # an IPv6 address, socket://[::1]:PORT
            if not host or not port.isdigit():
                raise ValueError(f"channel {channel!r} is not socket://HOST:PORT")
            if not 0 < int(port) < 65536:
                # (the kernel would take a port above 65535 modulo 65536: another port)
                raise ValueError(f"channel {channel!r}: the port {port} is not in 1..65535")
            try:
                self._sock = socket.create_connection((host, int(port)), timeout=connect_timeout)
            except OSError as e:
                raise can.CanInitializationError(f"cannot connect to {channel}: {e}") from e
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock.setblocking(False)
        else:
            import serial  # pyserial, python-can's own dependency for slcan

            try:
                self._serial = serial.serial_for_url(channel, baudrate=115_200, timeout=0)
            except (serial.SerialException, ValueError, OSError) as e:
                raise SerialChannelError(f"cannot open {channel!r}: {e}") from e
        self._lines = SlcanLines()
        self._out = bytearray()
        self._heads: dict[tuple[int, int], bytes] = {}
        self._can_protocol = can.CanProtocol.CAN_20
        time.sleep(sleep_after_open)
        opening = b""
        if bitrate is not None:
            opening += b"C\r" + _BITRATES[bitrate].encode() + b"\r\rO\r"
        self._write(opening + b"O\r")
        super().__init__(channel, **kwargs)

    @property
    def bad_lines(self) -> int:
        """Frame lines refused as malformed since the bus opened."""
        return self._lines.bad_lines

    @property
    def other_lines(self) -> int:
        """Acks, error bells and other non-frame lines skipped since the bus opened."""
        return self._lines.other_lines

    # ------------------------------------------------------------ sending
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._out += encode_frame(msg)
        if len(self._out) >= _FLUSH_BYTES:
            self.send_pending()

    def send_standard(self, frame_id: int, data: bytes) -> None:
        """Queue a data frame with an 11-bit id: ``send`` without building a Message."""
        self.send_standard_frames(((frame_id, data),))

    def send_standard_frames(self, frames: Iterable[tuple[int, bytes]]) -> None:
        """Queue (id, data) frames with 11-bit ids, in order, in one join: a tick's frames."""
        heads, hexlify = self._heads, binascii.hexlify
        parts = []
        for frame_id, data in frames:
            head = heads.get((frame_id, len(data)))
            if head is None:
                head = heads[frame_id, len(data)] = b"t%03X%d" % (frame_id, len(data))
            parts += (head, hexlify(data).upper(), b"\r")
        out = self._out
        out += b"".join(parts)
        if len(out) >= _FLUSH_BYTES:
            self.send_pending()

    def send_text(self, text: bytes) -> None:
        """Queue SLCAN lines already encoded (:class:`FrameTextEncoder`), as they are."""
        out = self._out
        out += text
        if len(out) >= _FLUSH_BYTES:
            self.send_pending()

    def send_pending(self) -> None:
        """Write every queued frame now, in one write."""
        if self._out:
            data = bytes(self._out)
            self._out.clear()
            self._write(data)

    def abort_writes(self) -> None:
        """Make a write that waits for the peer to take bytes give up (BusWriteAborted): for a
        stop asked for from another thread or a signal handler while the peer reads nothing."""
        self._abort.set()

    def _write(self, data: bytes) -> None:
        try:
            if self._sock is not None:
                view = memoryview(data)
                stalled_since = None
                while view:
                    try:
                        sent = self._sock.send(view)
                    except BlockingIOError:
                        # The peer reads nothing and the socket's buffer is full.
                        if self._abort.is_set():
                            raise BusWriteAborted("a stop was asked for") from None
                        now = time.monotonic()
                        if stalled_since is None:
                            stalled_since = now
                        elif now - stalled_since > self.write_timeout:
                            raise can.CanOperationError(
                                f"the peer took no bytes for {self.write_timeout:g} s (it stopped "
                                "reading the robot bus: a stopped or paused firmware?)"
                            ) from None
                        select.select([], [self._sock], [], 0.2)
                        continue
                    stalled_since = None
                    view = view[sent:]
            else:
                self._serial.write(data)
                self._serial.flush()
        except OSError as e:
            raise can.CanOperationError(f"could not write to the SLCAN device: {e}") from e

    # ------------------------------------------------------------ receiving
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        lines = self._lines
        if self._wait_frames(timeout):
            return to_message(lines.frames.popleft(), lines.stamps.popleft()), False
        return None, False

    def recv_frames(self, timeout: float | None = None) -> list[RawFrame]:
        """Every frame received so far, as :data:`RawFrame` tuples without a Message each,
        waiting up to ``timeout`` seconds (None: for ever) for the first; [] if none came.
        The bus's software filters (``can_filters``) apply as in ``recv``."""
        if not self._wait_frames(timeout):
            return []
        return self._take_frames()

    def recv_ready(self) -> list[RawFrame]:
        """As ``recv_frames(0)``, but what is queued to send stays queued: the frames that
        have arrived by now, read without waiting; [] if none."""
        lines = self._lines
        if not lines.frames:
            chunk = self._read(0.0, wait=False)
            if chunk:
                lines.feed(chunk)
            if not lines.frames:
                return []
        return self._take_frames()

    def _take_frames(self) -> list[RawFrame]:
        lines = self._lines
        frames = list(lines.frames)
        lines.frames.clear()
        if self._filters:
            stamps = list(lines.stamps)
            frames = [f for f, t in zip(frames, stamps, strict=True)
                      if self._matches_filters(to_message(f, t))]  # fmt: skip
        lines.stamps.clear()
        return frames

    def _wait_frames(self, timeout: float | None) -> bool:
        """Send what is queued, then read until a frame is there or ``timeout`` passed."""
        self.send_pending()
        frames = self._lines.frames
        if frames:
            return True
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            chunk = self._read(remaining)
            if chunk:
                self._lines.feed(chunk)
                if frames:
                    return True
            if deadline is not None and time.monotonic() >= deadline:
                return False

    def _read(self, timeout: float | None, wait: bool = True) -> bytes:
        """What has arrived, waiting up to ``timeout`` for it unless ``wait`` is False (then
        one read call and no more)."""
        try:
            if self._sock is not None:
                # Read first: in lockstep the answer has usually arrived while the simulator
                # advanced, and then no select call is needed.
                try:
                    chunk = self._sock.recv(1 << 16)
                except BlockingIOError:
                    if not wait:
                        return b""
                    readable, _, _ = select.select([self._sock], [], [], timeout)
                    if not readable:
                        return b""
                    try:
                        chunk = self._sock.recv(1 << 16)
                    except BlockingIOError:
                        return b""
                if not chunk:
                    raise can.CanOperationError("the SLCAN peer closed the connection")
                return chunk
            port = self._serial
            port.timeout = timeout
            return port.read(max(1, port.in_waiting))
        except OSError as e:
            raise can.CanOperationError(f"could not read from the SLCAN device: {e}") from e

    # ------------------------------------------------------------ the rest
    def shutdown(self) -> None:
        with contextlib.suppress(can.CanError):
            self.send_pending()
            self._write(b"C\r")
        super().shutdown()
        if self._sock is not None:
            self._close_socket(self._sock)
        if self._serial is not None:
            self._serial.close()

    @staticmethod
    def _close_socket(sock: socket.socket, linger_s: float = 0.2) -> None:
        """Half-close, read what the peer still sends (its ack of ``C``) until it closes or
        ``linger_s`` passes, then close: closing with unread input would reset the peer."""
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_WR)
            give_up = time.monotonic() + linger_s
            while (remaining := give_up - time.monotonic()) > 0:
                readable, _, _ = select.select([sock], [], [], remaining)
                if readable and not sock.recv(1 << 16):
                    break
        sock.close()

    def fileno(self) -> int:
        if self._sock is not None:
            return self._sock.fileno()
        return self._serial.fileno()
