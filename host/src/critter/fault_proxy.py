"""A seeded lossy TCP relay for testing the host link: it cuts the byte stream into random chunks
of 1-64 bytes regardless of frame boundaries, in both directions, drops 5% of the chunks,
corrupts 1% (one byte flipped), and cuts the connection once for 2 s. With drop = corrupt = 0
and `rate_bytes_per_s` it is a serial link's pace instead (the log-pull benchmark).

    proxy = FaultProxy(("127.0.0.1", robot_port), seed=1, cut_after_bytes=20_000)
    proxy.start()       # listens on proxy.port; the host connects to tcp://127.0.0.1:PORT
    ...
    proxy.stop()
"""

from __future__ import annotations

import contextlib
import random
import socket
import threading
import time
from dataclasses import dataclass


@dataclass
class FaultCounts:
    chunks: int = 0
    dropped: int = 0
    corrupted: int = 0
    cuts: int = 0
    connections: int = 0


class FaultProxy:
    def __init__(
        self,
        upstream: tuple[str, int],
        *,
        seed: int = 1,
        drop: float = 0.05,
        corrupt: float = 0.01,
        max_chunk: int = 64,
        cut_after_bytes: int | None = None,
        cut_seconds: float = 2.0,
        rate_bytes_per_s: float | None = None,
    ) -> None:
        self.upstream = upstream
        self.seed = seed
        self.drop = drop
        self.corrupt = corrupt
        self.max_chunk = max_chunk
        self.cut_after_bytes = cut_after_bytes
        self.cut_seconds = cut_seconds
        # A serial link's pace: at 115,200 baud and 10 bits a byte, 11,520 bytes/s each way.
        self.rate_bytes_per_s = rate_bytes_per_s
        self.counts = FaultCounts()
        self._relayed = 0
        self._cut_until = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._listener = socket.socket()
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind(("127.0.0.1", 0))
        self._listener.listen(4)
        self._listener.settimeout(0.1)
        self.port = self._listener.getsockname()[1]
        self._threads: list[threading.Thread] = []

    def start(self) -> FaultProxy:
        t = threading.Thread(target=self._accept_loop, daemon=True)
        t.start()
        self._threads.append(t)
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self._listener.close()

    def _accept_loop(self) -> None:
        n = 0
        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except TimeoutError:
                continue
            if time.monotonic() < self._cut_until:
                client.close()  # the link is down: the connection is refused at once
                continue
            try:
                robot = socket.create_connection(self.upstream, timeout=2)
            except OSError:
                client.close()
                continue
            for s in (client, robot):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.settimeout(0.1)
            self.counts.connections += 1
            n += 1
            pair = (client, robot)
            for direction, (src, dst) in enumerate(((client, robot), (robot, client))):
                rng = random.Random(self.seed * 1000 + n * 2 + direction)
                t = threading.Thread(target=self._pump, args=(src, dst, rng, pair), daemon=True)
                t.start()
                self._threads.append(t)

    def _pump(self, src: socket.socket, dst: socket.socket, rng: random.Random, pair) -> None:
        next_send = time.monotonic()
        while not self._stop.is_set():
            try:
                data = src.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
                break
            i = 0
            while i < len(data):
                size = rng.randint(1, self.max_chunk)
                chunk = bytearray(data[i : i + size])
                i += size
                self.counts.chunks += 1
                roll = rng.random()
                if roll < self.drop:
                    self.counts.dropped += 1
                    continue
                if roll < self.drop + self.corrupt:
                    self.counts.corrupted += 1
                    chunk[rng.randrange(len(chunk))] ^= rng.randint(1, 255)
                if self.rate_bytes_per_s is not None:
                    next_send = (
                        max(next_send, time.monotonic()) + len(chunk) / self.rate_bytes_per_s
                    )
                    time.sleep(max(0.0, next_send - time.monotonic()))
                try:
                    dst.sendall(chunk)
                except OSError:
                    break
                with self._lock:
                    self._relayed += len(chunk)
                    cut = (
                        self.cut_after_bytes is not None
                        and self.counts.cuts == 0
                        and self._relayed >= self.cut_after_bytes
                    )
                    if cut:
                        self.counts.cuts += 1
                        self._cut_until = time.monotonic() + self.cut_seconds
                if cut:
                    for s in pair:
                        s.close()
                    return
        for s in pair:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()
