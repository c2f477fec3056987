"""The radar side of the Colossus link: a TCP server streaming FFT azimuths to ≤ 3 clients.

Threads: one accepts connections; each client has a sender (configuration on connect, then
queued frames and a keep-alive every ``keepalive_interval_s``) and a reader (start / stop /
configuration requests). :meth:`ColossusServer.publish_azimuth` never blocks: it puts the frame
on each streaming client's bounded queue and, when a queue is full (a client that does not
read), drops the frame for that client and counts it. A client whose socket accepts nothing
for ``send_timeout_s`` is disconnected. A connection beyond ``max_clients`` is accepted and
closed at once, without a byte (counted as refused).

Power quantisation (:class:`PowerQuantiser`): ``count = clip(round((power_db − floor_db) /
db_per_count), 0, 2^bits − 1)``; defaults 0.5 dB per count from −40 dB for 8-bit bins
(−40…87.5 dB) and 1/256 dB per count from −40 dB for 16-bit bins (−40…216 dB). The floor suits
``k2pi.RangeProcessor``'s calibration (dB re unit amplitude: a full-scale 12-bit sine reads
66.2 dB, the receiver noise sits near −10 dB). The scaling is not carried in the
configuration message (its fields describe range), so both ends must agree: ``docs/link.md``.
"""

from __future__ import annotations

import math
import queue
import socket
import threading
import time
from dataclasses import dataclass, fields
from typing import Iterable

import numpy as np

from k2pi.errors import InvalidInputError
from k2pi.link.colossus import (
    DEFAULT_PORT,
    ColossusParser,
    Configuration,
    ConfigurationRequest,
    KeepAlive,
    StartFftData,
    StopFftData,
    encode,
    encode_fft,
)

_KEEPALIVE = encode(KeepAlive())
DEFAULT_FLOOR_DB = -40.0


@dataclass(slots=True)
class PowerQuantiser:
    """dB power → 8- or 16-bit bin counts and back (see the module doc for the formula)."""

    bit_depth: int = 8
    floor_db: float = DEFAULT_FLOOR_DB
    db_per_count: float | None = None

    def __post_init__(self) -> None:
        if self.bit_depth not in (8, 16):
            raise InvalidInputError(f"bit_depth must be 8 or 16, got {self.bit_depth}")
        if self.db_per_count is None:
            self.db_per_count = 0.5 if self.bit_depth == 8 else 1.0 / 256.0
        if not (self.db_per_count > 0 and math.isfinite(self.db_per_count)):
            raise InvalidInputError(f"db_per_count must be > 0, got {self.db_per_count}")

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.uint8) if self.bit_depth == 8 else np.dtype("<u2")

    def to_counts(self, power_db: np.ndarray) -> np.ndarray:
        top = 255 if self.bit_depth == 8 else 65535
        c = np.rint((np.asarray(power_db, dtype=np.float32) - self.floor_db)
                    * np.float32(1.0 / self.db_per_count))
        c = np.nan_to_num(c, nan=0.0)  # a NaN power is sent as the floor
        return np.clip(c, 0, top).astype(self.dtype)

    def to_db(self, counts: np.ndarray) -> np.ndarray:
        return (np.asarray(counts, dtype=np.float32) * np.float32(self.db_per_count)
                + np.float32(self.floor_db))


@dataclass(slots=True)
class ServerStats:
    clients_accepted: int = 0
    clients_refused: int = 0       # beyond max_clients: closed at once
    clients_disconnected: int = 0  # sessions ended (by the client, an error, or slowness)
    clients_too_slow: int = 0      # ... of which: nothing accepted for send_timeout_s
    azimuths_published: int = 0
    frames_sent: int = 0
    frames_dropped: int = 0        # queue full for a client that does not keep up
    keep_alives_sent: int = 0
    requests_received: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class _Session:
    def __init__(self, server: "ColossusServer", sock: socket.socket, addr) -> None:
        self.server = server
        self.sock = sock
        self.addr = addr
        self.queue: queue.Queue[bytes | None] = queue.Queue(server.queue_frames)
        self.streaming = False
        self.closed = threading.Event()
        self._close_lock = threading.Lock()
        self.dropped = 0
        self.sender = threading.Thread(target=self._send_loop, name=f"colossus-tx-{addr}",
                                       daemon=True)
        self.reader = threading.Thread(target=self._read_loop, name=f"colossus-rx-{addr}",
                                       daemon=True)

    def start(self) -> None:
        self.sender.start()
        self.reader.start()

    def offer(self, data: bytes, always: bool = False) -> None:
        if not (self.streaming or always) or self.closed.is_set():
            return
        try:
            self.queue.put_nowait(data)
        except queue.Full:
            self.dropped += 1
            with self.server._lock:
                self.server.stats.frames_dropped += 1

    def close(self) -> None:
        with self._close_lock:  # both threads may get here; close once
            if self.closed.is_set():
                return
            self.closed.set()
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        try:
            self.queue.put_nowait(None)
        except queue.Full:
            pass
        self.server._session_ended(self)

    def _send(self, data: bytes) -> bool:
        try:
            self.sock.sendall(data)
            return True
        except socket.timeout:
            with self.server._lock:
                self.server.stats.clients_too_slow += 1
            return False
        except OSError:
            return False

    def _send_loop(self) -> None:
        srv = self.server
        try:
            if not self._send(encode(srv.configuration)):
                return
            next_ka = time.monotonic() + srv.keepalive_interval_s
            while not self.closed.is_set():
                timeout = max(0.0, next_ka - time.monotonic())
                try:
                    data = self.queue.get(timeout=timeout)
                except queue.Empty:
                    data = b""
                if data is None:
                    return
                if data:
                    if not self._send(data):
                        return
                    with srv._lock:
                        srv.stats.frames_sent += 1
                if time.monotonic() >= next_ka:
                    if not self._send(_KEEPALIVE):
                        return
                    with srv._lock:
                        srv.stats.keep_alives_sent += 1
                    next_ka = time.monotonic() + srv.keepalive_interval_s
        finally:
            self.close()

    def _read_loop(self) -> None:
        parser = ColossusParser()
        try:
            while not self.closed.is_set():
                try:
                    data = self.sock.recv(4096)
                except socket.timeout:
                    continue
                except OSError:
                    return
                if not data:
                    return
                parser.feed(data)
                for msg in parser.messages():
                    with self.server._lock:
                        self.server.stats.requests_received += 1
                    if isinstance(msg, StartFftData):
                        self.streaming = True
                    elif isinstance(msg, StopFftData):
                        self.streaming = False
                    elif isinstance(msg, ConfigurationRequest):
                        try:
                            self.queue.put_nowait(encode(self.server.configuration))
                        except queue.Full:
                            pass
        finally:
            self.close()


class ColossusServer:
    """Serve FFT azimuths over the Colossus protocol (radar side).

    ``port=0`` binds an ephemeral port (see :attr:`address`). Use as a context manager or call
    :meth:`start` / :meth:`stop`. ``queue_frames`` bounds each client's backlog.
    """

    def __init__(self, configuration: Configuration, *, host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT, max_clients: int = 3,
                 keepalive_interval_s: float = 1.0, queue_frames: int = 2048,
                 send_timeout_s: float = 5.0, bit_depth: int = 8,
                 send_buffer_bytes: int | None = None) -> None:
        if bit_depth not in (8, 16):
            raise InvalidInputError(f"bit_depth must be 8 or 16, got {bit_depth}")
        self.configuration = configuration
        self.host = host
        self.port = port
        self.max_clients = max_clients
        self.keepalive_interval_s = keepalive_interval_s
        self.queue_frames = queue_frames
        self.send_timeout_s = send_timeout_s
        self.bit_depth = bit_depth
        self.send_buffer_bytes = send_buffer_bytes
        self.stats = ServerStats()
        self._lock = threading.Lock()
        self._sessions: list[_Session] = []
        self._sweep = 0
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._acceptor: threading.Thread | None = None

    # -- lifecycle
    def start(self) -> "ColossusServer":
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind((self.host, self.port))
        ls.listen(8)
        ls.settimeout(0.1)
        self._listener = ls
        self._acceptor = threading.Thread(target=self._accept_loop, name="colossus-accept",
                                          daemon=True)
        self._acceptor.start()
        return self

    @property
    def address(self) -> tuple[str, int]:
        if self._listener is None:
            raise RuntimeError("server not started")
        return self._listener.getsockname()[:2]

    def stop(self) -> None:
        """Close the listener and every client, join the threads."""
        self._stop.set()
        if self._listener is not None:
            self._listener.close()
        if self._acceptor is not None:
            self._acceptor.join(timeout=2.0)
        with self._lock:
            sessions = list(self._sessions)
        for s in sessions:
            s.close()
        for s in sessions:
            s.sender.join(timeout=2.0)
            s.reader.join(timeout=2.0)

    def __enter__(self) -> "ColossusServer":
        return self.start() if self._listener is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def n_clients(self) -> int:
        with self._lock:
            return len(self._sessions)

    def client_drops(self) -> list[int]:
        """Frames dropped so far for each connected client."""
        with self._lock:
            return [s.dropped for s in self._sessions]

    # -- publishing
    def publish_frame(self, data: bytes, *, all_clients: bool = False) -> None:
        """Queue a frame for every streaming client (every client if ``all_clients``)."""
        with self._lock:
            sessions = list(self._sessions)
        for s in sessions:
            s.offer(data, all_clients)

    def publish_azimuth(self, t_unix_s: float, encoder_count: int, counts: np.ndarray | bytes
                        ) -> int:
        """Send one azimuth (bins already quantised) to every streaming client; never blocks.

        Returns the sweep counter used. ``t_unix_s`` goes out as ntp seconds + nanoseconds.
        """
        raw = counts if isinstance(counts, (bytes, bytearray)) else np.ascontiguousarray(
            counts, dtype=np.uint8 if self.bit_depth == 8 else "<u2").tobytes()
        sec = math.floor(t_unix_s)
        ns = min(int(round((t_unix_s - sec) * 1e9)), 999_999_999)
        sweep = self._sweep
        self._sweep = (sweep + 1) & 0xFFFF
        self.publish_frame(encode_fft(sweep, encoder_count, int(sec), ns, raw, self.bit_depth))
        self.stats.azimuths_published += 1
        return sweep

    def set_configuration(self, configuration: Configuration) -> None:
        """Change the geometry: sent to every client at once (and to new clients)."""
        self.configuration = configuration
        self.publish_frame(encode(configuration), all_clients=True)

    # -- internals
    def _accept_loop(self) -> None:
        ls = self._listener
        assert ls is not None
        while not self._stop.is_set():
            try:
                sock, addr = ls.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            with self._lock:
                full = len(self._sessions) >= self.max_clients
                if full:
                    self.stats.clients_refused += 1
                else:
                    self.stats.clients_accepted += 1
            if full:
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                sock.close()
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.send_buffer_bytes is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.send_buffer_bytes)
            sock.settimeout(self.send_timeout_s)
            s = _Session(self, sock, addr)
            with self._lock:
                self._sessions.append(s)
            s.start()

    def _session_ended(self, s: _Session) -> None:
        with self._lock:
            if s in self._sessions:
                self._sessions.remove(s)
                self.stats.clients_disconnected += 1


def encoder_count(angle_rad: float, encoder_size: int) -> int:
    """Encoder count of an antenna angle (CCW from the vehicle x axis), in [0, encoder_size)."""
    return int(round((angle_rad % (2.0 * math.pi)) / (2.0 * math.pi) * encoder_size)) % (
        encoder_size)


def serve_rows(server: ColossusServer, rows: Iterable[tuple[float, float, np.ndarray]], *,
               quantiser: PowerQuantiser | None = None, t0_unix_s: float = 0.0,
               rate: float | None = 1.0, stop: threading.Event | None = None) -> int:
    """Publish ``(t_s, encoder_angle_rad, bins)`` rows, paced at ``rate``× real time.

    ``bins`` float (power dB, quantised with ``quantiser``) or already uint8/uint16 counts.
    ``rate=None`` publishes as fast as the rows come. Returns the number of rows published.
    """
    q = quantiser or PowerQuantiser(server.bit_depth)
    enc = server.configuration.encoder_size
    wall0 = time.monotonic()
    t_first: float | None = None
    n = 0
    for t_s, angle, bins in rows:
        if stop is not None and stop.is_set():
            break
        if rate is not None:
            if t_first is None:
                t_first = t_s
            delay = wall0 + (t_s - t_first) / rate - time.monotonic()
            if delay > 0:
                if stop is not None:
                    if stop.wait(delay):
                        break
                else:
                    time.sleep(delay)
        arr = np.asarray(bins)
        counts = arr if arr.dtype in (np.uint8, np.uint16) else q.to_counts(arr)
        server.publish_azimuth(t0_unix_s + t_s, encoder_count(angle, enc), counts)
        n += 1
    return n


__all__ = ["ColossusServer", "PowerQuantiser", "ServerStats", "serve_rows", "encoder_count"]
