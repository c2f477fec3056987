"""Live input for a SLAM pipeline: radar revolutions bundled with the sensor data of their span.

:class:`LiveLink` runs the Colossus client and the sensor receiver in background threads and
hands out :class:`LiveRevolution` bundles, one per radar revolution, with the odometer,
compass and GNSS messages whose time falls in the revolution's span ``[t_first, t_end)``
(``t_end`` = last azimuth + one azimuth dwell; the first bundle also takes earlier messages).
The same fields as the simulator's / a recording's revolution, so one pipeline serves all.

Falling behind: completed revolutions wait in a bounded backlog (``max_backlog``). When the
consumer is too slow and the backlog is full, the **oldest** waiting revolution is skipped
(counted, its index listed in :attr:`LiveStats.skipped_indices`); its sensor messages are not
lost, they go to the next bundle handed out (odometer distances stay complete). Everything
received still reaches ``message_hook`` (e.g. a :class:`~k2pi.link.recorder.LinkRecorder`)
whatever the consumer does. Memory is bounded by the backlog and ``max_sensor_messages``.

Per-revolution latency (:attr:`LiveStats.latencies_s`, the last ``latency_window``): from the
moment the revolution's last azimuth was parsed to the moment the consumer asked for the next
bundle, i.e. waiting + processing.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from k2pi.link import nmea, odometer
from k2pi.link.client import ColossusClient
from k2pi.link.colossus import Message, RadarRevolution
from k2pi.link.sensors_server import SensorReceiver
from k2pi.link.server import PowerQuantiser

ODOMETER_DTYPE = np.dtype([("t_s", "<f8"), ("distance_m", "<f8")])
COMPASS_DTYPE = np.dtype([("t_s", "<f8"), ("heading_rad", "<f8")])
GPS_DTYPE = np.dtype([("t_s", "<f8"), ("x_m", "<f8"), ("y_m", "<f8")])


@dataclass
class LiveRevolution:
    """One revolution as received, with its sensors. ``t_s`` = UNIX time − ``t0_unix_s``."""

    index: int
    t_s: np.ndarray                # float64 (az,)
    encoder_angle_rad: np.ndarray  # float64 (az,), CCW from the vehicle x axis
    power_db: np.ndarray           # float32 (az, bins)
    range_axis_m: np.ndarray       # float64 (bins,)
    odometer: np.ndarray           # (t_s, distance_m)
    compass: np.ndarray            # (t_s, heading_rad), clockwise from north
    gps: np.ndarray                # (t_s, x_m, y_m), local metric frame
    lost_packets: int
    t_end_s: float
    received_monotonic_s: float
    skipped_before: int = 0        # revolutions skipped since the previous bundle


@dataclass
class LiveStats:
    received: int = 0
    handed_out: int = 0
    skipped: int = 0
    skipped_indices: collections.deque = field(default_factory=lambda: collections.deque(
        maxlen=1000))
    sensor_messages: int = 0
    sensor_dropped: int = 0
    latencies_s: collections.deque = field(default_factory=lambda: collections.deque(
        maxlen=10000))

    def summary(self) -> dict:
        lat = np.array(self.latencies_s) if self.latencies_s else np.zeros(0)
        return {"received": self.received, "handed_out": self.handed_out,
                "skipped": self.skipped, "sensor_messages": self.sensor_messages,
                "sensor_dropped": self.sensor_dropped,
                "latency_p50_ms": float(np.median(lat) * 1e3) if lat.size else math.nan,
                "latency_max_ms": float(lat.max() * 1e3) if lat.size else math.nan}


class LiveLink:
    """Bundled live revolutions from a Colossus radar and a sensor stream (module doc)."""

    def __init__(self, radar_host: str, radar_port: int, *, sensor_host: str | None = None,
                 sensor_port: int | None = None, sensor_udp: bool = False,
                 quantiser: PowerQuantiser | None = None, t0_unix_s: float | None = None,
                 max_backlog: int = 4, lag_s: float = 0.2, idle_timeout_s: float = 7.0,
                 max_sensor_messages: int = 100_000,
                 plane: nmea.LocalTangentPlane | None = None,
                 message_hook: Callable[[float, Message], None] | None = None) -> None:
        self.quantiser = quantiser
        self.t0_unix_s = t0_unix_s
        self.max_backlog = max(1, int(max_backlog))
        self.lag_s = lag_s
        self.plane = plane or nmea.LocalTangentPlane()
        self.stats = LiveStats()
        self.client = ColossusClient(radar_host, radar_port, idle_timeout_s=idle_timeout_s,
                                     message_hook=message_hook)
        self.sensor_addr = (sensor_host, sensor_port) if sensor_port is not None else None
        self.sensor_udp = sensor_udp
        self._odo = odometer.OdometerTracker()
        self._sensors: collections.deque = collections.deque()
        self.max_sensor_messages = max_sensor_messages
        self._latest_sensor_t = -math.inf
        self._backlog: collections.deque[RadarRevolution] = collections.deque()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._rx: SensorReceiver | None = None
        self._radar_done = False
        self._first = True
        self._skipped_since = 0

    @property
    def pending(self) -> int:
        """Revolutions received and waiting in the backlog."""
        with self._cond:
            return len(self._backlog)

    def stop(self) -> None:
        self._stop.set()
        self.client.stop()
        if self._rx is not None:
            self._rx.stop()
        with self._cond:
            self._cond.notify_all()

    # -- background threads
    def _radar_loop(self) -> None:
        try:
            for rev in self.client.revolutions():
                with self._cond:
                    self.stats.received += 1
                    if len(self._backlog) >= self.max_backlog:
                        old, _ = self._backlog.popleft()  # (revolution, time received)
                        self.stats.skipped += 1
                        self.stats.skipped_indices.append(old.index)
                        self._skipped_since += 1
                    rev_t = time.monotonic()
                    self._backlog.append((rev, rev_t))
                    self._cond.notify_all()
        finally:
            with self._cond:
                self._radar_done = True
                self._cond.notify_all()

    def _sensor_loop(self) -> None:
        assert self.sensor_addr is not None
        while not self._stop.is_set():
            try:
                rx = SensorReceiver(*self.sensor_addr, udp=self.sensor_udp)
            except OSError:
                if self._stop.wait(0.5):
                    return
                continue
            self._rx = rx
            for s in rx.sentences():
                self._on_sensor(s)
            if self.sensor_udp:
                return

    def _t_s(self, t_unix: float) -> float:
        if self.t0_unix_s is None:
            self.t0_unix_s = math.floor(t_unix)
        return t_unix - self.t0_unix_s

    def _on_sensor(self, s) -> None:
        t_unix = s.t_unix_s if s.t_unix_s is not None else time.time()
        with self._cond:
            t = self._t_s(t_unix)
            if isinstance(s, odometer.Odometer):
                item = ("odometer", (t, self._odo.push(s)))
            elif isinstance(s, (nmea.Hdg, nmea.Hdt)):
                item = ("compass", (t, math.radians(s.heading_deg)))
            elif isinstance(s, nmea.Gga):
                item = ("gps", (t, *self.plane.to_xy(s.lat_deg, s.lon_deg)))
            else:
                return
            if len(self._sensors) >= self.max_sensor_messages:
                self._sensors.popleft()
                self.stats.sensor_dropped += 1
            self._sensors.append(item)
            self.stats.sensor_messages += 1
            self._latest_sensor_t = max(self._latest_sensor_t, t)
            self._cond.notify_all()

    # -- the consumer side
    def revolutions(self, *, max_revolutions: int | None = None) -> Iterator[LiveRevolution]:
        """Bundles as revolutions complete, until :meth:`stop` or the radar link ends."""
        self._threads = [threading.Thread(target=self._radar_loop, daemon=True)]
        if self.sensor_addr is not None:
            self._threads.append(threading.Thread(target=self._sensor_loop, daemon=True))
        for th in self._threads:
            th.start()
        n = 0
        try:
            while max_revolutions is None or n < max_revolutions:
                item = self._next()
                if item is None:
                    return
                bundle = item
                n += 1
                yield bundle
                self.stats.latencies_s.append(time.monotonic() - bundle.received_monotonic_s)
        finally:
            self.stop()
            for th in self._threads:
                th.join(2.0)

    def _next(self) -> LiveRevolution | None:
        with self._cond:
            while not self._backlog:
                if self._radar_done or self._stop.is_set():
                    return None
                self._cond.wait(0.1)
            rev, rev_t = self._backlog.popleft()
            skipped = self._skipped_since
            self._skipped_since = 0
            if self.t0_unix_s is None and rev.t_unix_s.size:
                self.t0_unix_s = math.floor(float(rev.t_unix_s[0]))
            t_s = rev.t_unix_s - (self.t0_unix_s or 0.0)
            dwell = float(np.median(np.diff(t_s))) if t_s.size > 1 else 0.0
            t_end = float(t_s[-1] + dwell)
            # Give late sensor lines up to lag_s (wall clock) to arrive.
            if self.sensor_addr is not None:
                deadline = time.monotonic() + self.lag_s
                while self._latest_sensor_t < t_end and time.monotonic() < deadline and (
                        not self._stop.is_set()):
                    self._cond.wait(max(0.0, deadline - time.monotonic()))
            rows = {"odometer": [], "compass": [], "gps": []}
            while self._sensors and self._sensors[0][1][0] < t_end:
                kind, row = self._sensors.popleft()
                rows[kind].append(row)
        cfg = rev.configuration
        q = self.quantiser or PowerQuantiser(8 if rev.bins.dtype == np.uint8 else 16)
        self.stats.handed_out += 1
        return LiveRevolution(
            index=rev.index, t_s=t_s, encoder_angle_rad=rev.azimuth_rad,
            power_db=q.to_db(rev.bins), range_axis_m=cfg.range_axis_m(),
            odometer=np.array(rows["odometer"], dtype=ODOMETER_DTYPE),
            compass=np.array(rows["compass"], dtype=COMPASS_DTYPE),
            gps=np.array(rows["gps"], dtype=GPS_DTYPE), lost_packets=rev.lost_packets,
            t_end_s=t_end, received_monotonic_s=rev_t, skipped_before=skipped)


__all__ = ["LiveLink", "LiveRevolution", "LiveStats"]
