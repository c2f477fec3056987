"""Vehicle sensors over the network: NMEA 0183 heading/GNSS and the odometer line protocol.

:class:`SensorServer` sends each line to every TCP client (bounded backlog per client; a slow
client loses lines, counted, and never stalls the others) and/or as one UDP datagram per line
to fixed destinations. :class:`SensorReceiver` is the host side (TCP client or UDP listener),
yielding parsed sentences. :class:`SimSensorEncoder` turns the simulator's per-revolution
sensor arrays into time-ordered lines: compass → HDG (or HDT), GNSS → GGA + RMC + VTG (speed
and course from successive fixes), odometer → ``$PK2OD``; every line carries a ``c:`` tag
block with its measurement time ``t0_unix_s + t_s``, the same clock as the radar's ntp fields.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, fields
from typing import Iterable, Iterator

import numpy as np

from k2pi.link import nmea, odometer


@dataclass(slots=True)
class SensorServerStats:
    lines: int = 0
    tcp_clients: int = 0
    tcp_disconnected: int = 0
    tcp_dropped_lines: int = 0
    udp_datagrams: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class SensorServer:
    """Serve sensor lines over TCP (``tcp_port``; 0 = ephemeral, None = off) and UDP.

    ``max_backlog_bytes`` bounds what is buffered per TCP client.
    """

    def __init__(self, *, host: str = "127.0.0.1", tcp_port: int | None = 0,
                 udp_targets: Iterable[tuple[str, int]] = (),
                 max_backlog_bytes: int = 256 * 1024) -> None:
        self.host = host
        self.tcp_port = tcp_port
        self.udp_targets = list(udp_targets)
        self.max_backlog_bytes = max_backlog_bytes
        self.stats = SensorServerStats()
        self._clients: dict[socket.socket, bytearray] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> "SensorServer":
        if self.tcp_port is not None:
            ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            ls.bind((self.host, self.tcp_port))
            ls.listen(8)
            ls.settimeout(0.01)
            self._listener = ls
        if self.udp_targets:
            self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._thread = threading.Thread(target=self._loop, name="sensor-server", daemon=True)
        self._thread.start()
        return self

    @property
    def address(self) -> tuple[str, int]:
        if self._listener is None:
            raise RuntimeError("TCP not enabled or not started")
        return self._listener.getsockname()[:2]

    @property
    def n_clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def publish(self, line: bytes) -> None:
        """Send one line (never blocks)."""
        self.stats.lines += 1
        if self._udp is not None:
            for target in self.udp_targets:
                try:
                    self._udp.sendto(line, target)
                    self.stats.udp_datagrams += 1
                except OSError:
                    pass
        with self._lock:
            for buf in self._clients.values():
                if len(buf) + len(line) > self.max_backlog_bytes:
                    self.stats.tcp_dropped_lines += 1
                else:
                    buf += line

    def _loop(self) -> None:
        while not self._stop.is_set():
            if self._listener is not None:
                try:
                    sock, _ = self._listener.accept()
                    sock.setblocking(False)
                    with self._lock:
                        self._clients[sock] = bytearray()
                        self.stats.tcp_clients += 1
                except (socket.timeout, BlockingIOError):
                    pass
                except OSError:
                    if self._stop.is_set():
                        return
            else:
                time.sleep(0.01)
            with self._lock:
                items = list(self._clients.items())
            for sock, buf in items:
                self._service(sock, buf)

    def _service(self, sock: socket.socket, buf: bytearray) -> None:
        try:
            try:
                if sock.recv(4096) == b"":  # peer closed
                    raise ConnectionError
            except (BlockingIOError, InterruptedError):
                pass
            with self._lock:
                data = bytes(buf)
            if data:
                n = sock.send(data)
                with self._lock:
                    del buf[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            with self._lock:
                self._clients.pop(sock, None)
                self.stats.tcp_disconnected += 1
            sock.close()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._listener is not None:
            self._listener.close()
        if self._udp is not None:
            self._udp.close()
        with self._lock:
            for sock in self._clients:
                sock.close()
            self._clients.clear()

    def __enter__(self) -> "SensorServer":
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.stop()


def _parser() -> nmea.NmeaStreamParser:
    return nmea.NmeaStreamParser(extra={odometer.ADDRESS: odometer.parse})


class SensorReceiver:
    """Host side: connect over TCP (``udp=False``) or listen on UDP ``port`` (``udp=True``)."""

    def __init__(self, host: str, port: int, *, udp: bool = False, poll_s: float = 0.05):
        self.parser = _parser()
        self._stop = threading.Event()
        if udp:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, port))
        else:
            self.sock = socket.create_connection((host, port), timeout=2.0)
        self.sock.settimeout(poll_s)
        self.udp = udp

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def stop(self) -> None:
        self._stop.set()

    def sentences(self, *, timeout_s: float | None = None) -> Iterator:
        """Parsed sentences (NMEA dataclasses and :class:`odometer.Odometer`) until stop, the
        peer closes (TCP), or ``timeout_s`` without data."""
        last = time.monotonic()
        try:
            while not self._stop.is_set():
                try:
                    data = self.sock.recv(65536)
                except socket.timeout:
                    if timeout_s is not None and time.monotonic() - last > timeout_s:
                        return
                    continue
                except OSError:
                    return
                if not data and not self.udp:
                    return
                last = time.monotonic()
                self.parser.feed(data)
                yield from self.parser.messages()
        finally:
            self.sock.close()


class SimSensorEncoder:
    """Simulator sensor arrays → time-ordered ``(t_s, line)``; keeps seq/total across calls.

    ``heading_sentence``: ``"HDG"`` (magnetic compass, default) or ``"HDT"``.
    """

    def __init__(self, t0_unix_s: float, plane: nmea.LocalTangentPlane | None = None, *,
                 heading_sentence: str = "HDG") -> None:
        self.t0_unix_s = float(t0_unix_s)
        self.plane = plane or nmea.LocalTangentPlane()
        self.heading_sentence = heading_sentence
        self._seq = 0
        self._total_m = 0.0
        self._prev_fix: tuple[float, float, float] | None = None

    def _tod_date(self, t_unix: float) -> tuple[float, tuple[int, int, int]]:
        tm = time.gmtime(t_unix)
        return t_unix % 86400.0, (tm.tm_year, tm.tm_mon, tm.tm_mday)

    def lines(self, *, odometer_rows=None, compass_rows=None, gps_rows=None
              ) -> list[tuple[float, bytes]]:
        """Rows are the simulator's structured arrays (``odometer``: t_s, distance_m;
        ``compass``: t_s, heading_rad; ``gps``: t_s, x_m, y_m)."""
        out: list[tuple[float, bytes]] = []
        t0 = self.t0_unix_s
        if odometer_rows is not None:
            for t_s, d in zip(np.asarray(odometer_rows["t_s"]),
                              np.asarray(odometer_rows["distance_m"])):
                self._total_m += float(d)
                o = odometer.Odometer(self._seq, t0 + float(t_s), float(d), self._total_m)
                self._seq = (self._seq + 1) & 0xFFFFFFFF
                out.append((float(t_s), odometer.encode(o)))
        if compass_rows is not None:
            for t_s, h in zip(np.asarray(compass_rows["t_s"]),
                              np.asarray(compass_rows["heading_rad"])):
                deg = math.degrees(float(h)) % 360.0
                s = (nmea.Hdt(deg, t_unix_s=t0 + float(t_s)) if self.heading_sentence == "HDT"
                     else nmea.Hdg(deg, t_unix_s=t0 + float(t_s)))
                out.append((float(t_s), nmea.encode(s)))
        if gps_rows is not None:
            for t_s, x, y in zip(np.asarray(gps_rows["t_s"]), np.asarray(gps_rows["x_m"]),
                                 np.asarray(gps_rows["y_m"])):
                t_s, x, y = float(t_s), float(x), float(y)
                lat, lon = self.plane.to_latlon(x, y)
                speed, course = 0.0, 0.0
                if self._prev_fix is not None and t_s > self._prev_fix[0]:
                    pt, px, py = self._prev_fix
                    speed = math.hypot(x - px, y - py) / (t_s - pt)
                    course = math.degrees(math.atan2(x - px, y - py)) % 360.0
                self._prev_fix = (t_s, x, y)
                tu = t0 + t_s
                tod, date = self._tod_date(tu)
                for s in (nmea.Gga(tod, lat, lon, t_unix_s=tu),
                          nmea.Rmc(tod, True, lat, lon, speed, course, date, t_unix_s=tu),
                          nmea.Vtg(course, speed, t_unix_s=tu)):
                    out.append((t_s, nmea.encode(s)))
        out.sort(key=lambda r: r[0])
        return out


__all__ = ["SensorServer", "SensorServerStats", "SensorReceiver", "SimSensorEncoder"]
