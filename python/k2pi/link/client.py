"""Colossus socket client: the thin I/O loop over :mod:`k2pi.link.colossus`.

Session (Navtech's): connect, the radar sends its configuration unasked, the client sends
start_fft_data, then FFT azimuths and keep-alives flow. This client:

- assembles azimuths into :class:`~k2pi.link.colossus.RadarRevolution` (wrap = encoder count
  decreases; lost packets = sweep-counter jumps);
- drops the link after ``idle_timeout_s`` (7 s, Navtech's figure) without a byte, and when the
  radar closes or refuses the connection; then reconnects with exponential back-off
  (``backoff_initial_s`` doubling up to ``backoff_max_s``), reset after a good session;
- stops cleanly on :meth:`ColossusClient.stop` (from any thread) or when the consumer stops
  iterating: it sends stop_fft_data and closes the socket.

It never raises on bad data: the parser counts and drops it (:attr:`ColossusClient.stats`).
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field, fields
from typing import Callable, Iterator

from k2pi.link.colossus import (
    DEFAULT_PORT,
    AssemblerStats,
    ColossusParser,
    Configuration,
    FftData,
    Health,
    KeepAlive,
    Message,
    ParserStats,
    RadarRevolution,
    RevolutionAssembler,
    StartFftData,
    StopFftData,
    encode,
)

_START = encode(StartFftData())
_STOP = encode(StopFftData())


@dataclass(slots=True)
class ClientStats:
    connects: int = 0              # TCP connections established
    connect_failures: int = 0      # connection attempts that failed
    sessions: int = 0              # connections that delivered a configuration
    refused: int = 0               # closed by the radar before any configuration
    disconnects: int = 0           # closed by the radar (or a socket error) mid-session
    idle_timeouts: int = 0         # dropped after idle_timeout_s without a byte
    keep_alives: int = 0
    health_messages: int = 0
    revolutions: int = 0           # yielded
    partial_revolutions: int = 0   # not yielded: first of a connection or cut by a reset
    parser: ParserStats = field(default_factory=ParserStats)
    assembler: AssemblerStats = field(default_factory=AssemblerStats)

    def as_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name not in ("parser", "assembler")}
        out["parser"] = self.parser.as_dict()
        out["assembler"] = self.assembler.as_dict()
        return out


class ColossusClient:
    """Receive FFT revolutions from a Colossus radar (or ``k2pi onboard``).

    ``bit_depth`` (8, 16 or None) is what the client expects; the other depth is dropped and
    counted. ``message_hook(t_recv_s, message)`` is called for every message received (e.g. by
    a recorder), ``t_recv_s`` being ``time.time()`` at reception.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 bit_depth: int | None = None, connect_timeout_s: float = 2.0,
                 idle_timeout_s: float = 7.0, backoff_initial_s: float = 0.5,
                 backoff_max_s: float = 5.0, split_units_per_s: float = 1e9,
                 emit_partial: bool = False, poll_s: float = 0.05, coalesce_s: float = 0.0,
                 message_hook: Callable[[float, Message], None] | None = None) -> None:
        self.host = host
        self.port = port
        self.bit_depth = bit_depth
        self.connect_timeout_s = connect_timeout_s
        self.idle_timeout_s = idle_timeout_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.split_units_per_s = split_units_per_s
        self.emit_partial = emit_partial
        self.poll_s = poll_s
        self.coalesce_s = max(0.0, float(coalesce_s))
        self.message_hook = message_hook
        self.stats = ClientStats()
        self.configuration: Configuration | None = None
        self._stop = threading.Event()
        self._assembler: RevolutionAssembler | None = None

    def stop(self) -> None:
        """Ask the receive loop to stop (thread-safe); it returns within ``poll_s``."""
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    # -- the loop
    def messages(self, *, max_connects: int | None = None) -> Iterator[Message]:
        """Every message received, across reconnections, until :meth:`stop`.

        ``max_connects`` bounds the connection attempts (None: retry forever).
        """
        backoff = self.backoff_initial_s
        attempts = 0
        while not self._stop.is_set():
            if max_connects is not None and attempts >= max_connects:
                return
            attempts += 1
            try:
                sock = socket.create_connection((self.host, self.port),
                                                timeout=self.connect_timeout_s)
            except OSError:
                self.stats.connect_failures += 1
                if self._stop.wait(backoff):
                    return
                backoff = min(self.backoff_max_s, backoff * 2)
                continue
            self.stats.connects += 1
            good = False
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.settimeout(self.poll_s)
                for msg in self._session(sock):
                    if isinstance(msg, Configuration):
                        good = True
                    yield msg
            finally:
                self._close(sock)
            if self._assembler is not None:
                self._assembler.reset()
            if good:
                # A session that worked: retry after the initial delay (not in a tight loop
                # should the radar accept and hang up at once), then back off again.
                backoff = self.backoff_initial_s
                if self._stop.wait(backoff):
                    return
            elif not self._stop.is_set():
                if self._stop.wait(backoff):
                    return
                backoff = min(self.backoff_max_s, backoff * 2)

    def _session(self, sock: socket.socket) -> Iterator[Message]:
        parser = ColossusParser(bit_depth=self.bit_depth)
        last_byte = last_read = time.monotonic()
        started = False
        got_config = False
        coalesce = self.coalesce_s
        try:
            while not self._stop.is_set():
                if coalesce:
                    # At most one read per coalesce_s: the bytes of several azimuths come
                    # in one recv (fewer system calls and wake-ups; adds ≤ coalesce_s of
                    # latency to an azimuth, nothing to the data).
                    rest = coalesce - (time.monotonic() - last_read)
                    if rest > 0 and self._stop.wait(rest):
                        return
                    last_read = time.monotonic()
                try:
                    data = sock.recv(262144)
                except socket.timeout:
                    if time.monotonic() - last_byte > self.idle_timeout_s:
                        self.stats.idle_timeouts += 1
                        return
                    continue
                except OSError:
                    self.stats.disconnects += 1
                    return
                if not data:
                    if got_config:
                        self.stats.disconnects += 1
                    else:
                        self.stats.refused += 1
                    return
                last_byte = time.monotonic()
                parser.feed(data)
                msgs = parser.messages()
                if not msgs:
                    continue
                t_recv = time.time()
                for msg in msgs:
                    if isinstance(msg, Configuration):
                        if not got_config:
                            got_config = True
                            self.stats.sessions += 1
                        self.configuration = msg
                        if not started:
                            try:
                                sock.sendall(_START)
                            except OSError:
                                self.stats.disconnects += 1
                                return
                            started = True
                    elif isinstance(msg, KeepAlive):
                        self.stats.keep_alives += 1
                    elif isinstance(msg, Health):
                        self.stats.health_messages += 1
                    if self.message_hook is not None:
                        self.message_hook(t_recv, msg)
                    yield msg
        finally:
            self.stats.parser.add(parser.stats)

    def _close(self, sock: socket.socket) -> None:
        try:
            sock.settimeout(0.5)
            sock.sendall(_STOP)
        except OSError:
            pass
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        sock.close()

    def revolutions(self, *, max_revolutions: int | None = None,
                    max_connects: int | None = None) -> Iterator[RadarRevolution]:
        """Complete revolutions as they arrive (partial ones only if ``emit_partial``)."""
        n = 0
        gen = self.messages(max_connects=max_connects)
        try:
            for msg in gen:
                if isinstance(msg, FftData):
                    asm = self._assembler
                    if asm is None:
                        continue  # no configuration yet on this connection
                    rev = asm.push(msg)
                    if rev is None:
                        continue
                    if rev.partial and not self.emit_partial:
                        self.stats.partial_revolutions += 1
                        continue
                    self.stats.revolutions += 1
                    n += 1
                    yield rev
                    if max_revolutions is not None and n >= max_revolutions:
                        return
                elif isinstance(msg, Configuration):
                    asm = self._assembler
                    if asm is None:
                        self._assembler = RevolutionAssembler(
                            msg, split_units_per_s=self.split_units_per_s)
                        self._assembler.stats = self.stats.assembler
                    elif msg != asm.configuration:
                        asm.reset(msg)
        finally:
            gen.close()


__all__ = ["ColossusClient", "ClientStats"]
