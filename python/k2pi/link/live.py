"""Live input for a SLAM pipeline: radar revolutions bundled with the sensor data of their span.

:class:`LiveLink` runs the Colossus client and the sensor receiver in background threads and
hands out :class:`LiveRevolution` bundles, one per radar revolution, with the odometer,
compass and GNSS messages whose time falls in the revolution's span ``[t_first, t_end)``
(``t_end`` = last azimuth + one azimuth dwell; the first bundle also takes earlier messages).
The same fields as the simulator's / a recording's revolution, so one pipeline serves all.

Receiving never waits for the consumer: the receive threads only parse, assemble and append
under a lock held for microseconds; all conversion (counts → dB, sensor bundling) happens on
the consumer's side when it asks for the next bundle.

Falling behind: completed revolutions wait in a bounded backlog (``max_backlog``). When the
consumer is too slow and the backlog is full, the **oldest** waiting revolution is *skipped*:
its spectra are dropped at once (memory stays bounded) and only its time span is kept, so it
is still handed out, in order, as a bundle with ``skipped=True`` and ``power_db=None`` but
with all the sensor messages of its span. A SLAM consumer runs a prediction-only step on it
(cheap: no imaging, no matching), so no odometer distance or compass reading is lost and the
trajectory keeps one pose per revolution. The skipped revolutions are counted and listed
(:attr:`LiveStats.skipped`, :attr:`LiveStats.skipped_indices`). Should even those stubs pile
up beyond ``max_skipped_waiting`` (a consumer stalled for minutes), the oldest stub is
discarded (``stats.discarded``); its sensor messages then go to the next bundle handed out
(``LiveRevolution.discarded_before``), the consumer sees a gap in the radar data.
Everything received still reaches ``message_hook`` (e.g. a
:class:`~k2pi.link.recorder.LinkRecorder`) whatever the consumer does.

Memory is bounded: ``max_backlog`` revolutions of spectra, ``max_skipped_waiting`` stubs of a
few numbers each, ``max_sensor_messages`` sensor rows, the last 1000 latencies, the last
10 000 skipped indices.

Per-revolution latency (:attr:`LiveStats.latencies_s`): from the moment the revolution's last
azimuth was parsed to the moment the consumer asked for the next bundle, i.e. waiting +
processing. The receive threads' CPU time is in ``stats.radar_cpu_s`` / ``stats.sensor_cpu_s``.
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
from k2pi.link.colossus import Configuration, Message, RadarRevolution
from k2pi.link.sensors_server import SensorReceiver
from k2pi.link.server import PowerQuantiser

ODOMETER_DTYPE = np.dtype([("t_s", "<f8"), ("distance_m", "<f8")])
COMPASS_DTYPE = np.dtype([("t_s", "<f8"), ("heading_rad", "<f8")])
GPS_DTYPE = np.dtype([("t_s", "<f8"), ("x_m", "<f8"), ("y_m", "<f8")])


@dataclass
class LiveRevolution:
    """One revolution as received, with its sensors. ``t_s`` = UNIX time − ``t0_unix_s``.

    A *skipped* revolution (``skipped=True``: the consumer was behind, its spectra were
    dropped) has ``power_db=None``, an empty ``encoder_angle_rad``, ``t_s`` = its first and
    last azimuth times only, and its full sensor messages.
    """

    index: int
    t_s: np.ndarray                # float64 (az,) — (2,) for a skipped revolution
    encoder_angle_rad: np.ndarray  # float64 (az,), CCW from the vehicle x axis
    power_db: np.ndarray | None    # float32 (az, bins); None when skipped
    range_axis_m: np.ndarray       # float64 (bins,)
    odometer: np.ndarray           # (t_s, distance_m)
    compass: np.ndarray            # (t_s, heading_rad), clockwise from north
    gps: np.ndarray                # (t_s, x_m, y_m), local metric frame
    lost_packets: int
    t_end_s: float
    received_monotonic_s: float
    skipped: bool = False
    n_azimuths: int = 0
    discarded_before: int = 0      # stubs discarded since the previous bundle (a data gap)


@dataclass(slots=True)
class _Stub:
    """What is kept of a skipped revolution: its span, not its spectra."""

    index: int
    t_first_unix_s: float
    t_last_unix_s: float
    dwell_s: float
    n_azimuths: int
    lost_packets: int
    configuration: Configuration
    received_monotonic_s: float


def _dwell_s(t_unix: np.ndarray) -> float:
    if t_unix.size < 2:
        return 0.0
    # Mean spacing (the median would cost a sort per revolution for the same figure on a
    # regular radar; a revolution with a lost packet moves the mean by < 1/az).
    return float(t_unix[-1] - t_unix[0]) / (t_unix.size - 1)


@dataclass
class LiveStats:
    received: int = 0
    handed_out: int = 0            # bundles handed out, skipped ones included
    skipped: int = 0               # handed out (or waiting) without spectra
    skipped_indices: collections.deque = field(default_factory=lambda: collections.deque(
        maxlen=10_000))
    discarded: int = 0             # skipped stubs thrown away (max_skipped_waiting)
    sensor_messages: int = 0
    sensor_dropped: int = 0
    # The last 1000 (32 KB): the full-run figures are LiveSlam's histograms.
    latencies_s: collections.deque = field(default_factory=lambda: collections.deque(
        maxlen=1000))
    radar_cpu_s: float = 0.0       # CPU time of the radar receive thread so far
    sensor_cpu_s: float = 0.0      # ... of the sensor receive thread
    max_waiting: int = 0           # most revolutions ever waiting with spectra

    def summary(self) -> dict:
        lat = np.array(self.latencies_s) if self.latencies_s else np.zeros(0)
        return {"received": self.received, "handed_out": self.handed_out,
                "skipped": self.skipped, "discarded": self.discarded,
                "sensor_messages": self.sensor_messages,
                "sensor_dropped": self.sensor_dropped,
                "latency_p50_ms": float(np.median(lat) * 1e3) if lat.size else math.nan,
                "latency_max_ms": float(lat.max() * 1e3) if lat.size else math.nan}


class LiveLink:
    """Bundled live revolutions from a Colossus radar and a sensor stream (module doc)."""

    def __init__(self, radar_host: str, radar_port: int, *, sensor_host: str | None = None,
                 sensor_port: int | None = None, sensor_udp: bool = False,
                 quantiser: PowerQuantiser | None = None, t0_unix_s: float | None = None,
                 max_backlog: int = 4, lag_s: float = 0.2, idle_timeout_s: float = 7.0,
                 max_sensor_messages: int = 100_000, max_skipped_waiting: int = 10_000,
                 coalesce_s: float = 0.005,
                 plane: nmea.LocalTangentPlane | None = None,
                 message_hook: Callable[[float, Message], None] | None = None) -> None:
        self.quantiser = quantiser
        self.t0_unix_s = t0_unix_s
        self.max_backlog = max(1, int(max_backlog))
        self.max_skipped_waiting = max(1, int(max_skipped_waiting))
        self.lag_s = lag_s
        self.plane = plane or nmea.LocalTangentPlane()
        self.stats = LiveStats()
        # coalesce_s: one socket read per 5 ms at most (several azimuths per read: half the
        # receive thread's CPU at 10x; the latency added is nothing next to a revolution).
        self.client = ColossusClient(radar_host, radar_port, idle_timeout_s=idle_timeout_s,
                                     coalesce_s=coalesce_s, message_hook=message_hook)
        self.sensor_addr = (sensor_host, sensor_port) if sensor_port is not None else None
        self.sensor_udp = sensor_udp
        self._odo = odometer.OdometerTracker()
        self._sensors: collections.deque = collections.deque()
        self.max_sensor_messages = max_sensor_messages
        self._latest_sensor_t = -math.inf
        # Waiting revolutions, oldest first: the skipped stubs all precede the full ones.
        self._skipped: collections.deque[_Stub] = collections.deque()
        self._backlog: collections.deque[tuple[RadarRevolution, float]] = collections.deque()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._rx: SensorReceiver | None = None
        self._radar_done = False
        self._discarded_since = 0
        self._axis_cfg: Configuration | None = None
        self._axis_m = np.zeros(0)

    @property
    def pending(self) -> int:
        """Revolutions received and waiting with their spectra."""
        with self._cond:
            return len(self._backlog)

    @property
    def pending_skipped(self) -> int:
        """Skipped revolutions waiting to be handed out (as prediction-only bundles)."""
        with self._cond:
            return len(self._skipped)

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
                rev_t = time.monotonic()
                with self._cond:
                    self.stats.received += 1
                    if len(self._backlog) >= self.max_backlog:
                        old, old_t = self._backlog.popleft()
                        self._skip(old, old_t)
                    self._backlog.append((rev, rev_t))
                    self.stats.max_waiting = max(self.stats.max_waiting, len(self._backlog))
                    self._cond.notify_all()
                self.stats.radar_cpu_s = time.thread_time()
        finally:
            self.stats.radar_cpu_s = time.thread_time()
            with self._cond:
                self._radar_done = True
                self._cond.notify_all()

    def _skip(self, rev: RadarRevolution, received: float) -> None:
        """(Lock held.) Drop a waiting revolution's spectra, keep its span as a stub."""
        t = rev.t_unix_s
        if t.size == 0:
            return
        if len(self._skipped) >= self.max_skipped_waiting:
            self._skipped.popleft()
            self.stats.discarded += 1
            self._discarded_since += 1
        self._skipped.append(_Stub(rev.index, float(t[0]), float(t[-1]), _dwell_s(t),
                                   int(t.size), rev.lost_packets, rev.configuration, received))
        self.stats.skipped += 1
        self.stats.skipped_indices.append(rev.index)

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
                self.stats.sensor_cpu_s = time.thread_time()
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
        self._threads = [threading.Thread(target=self._radar_loop, daemon=True,
                                          name="k2pi-live-radar")]
        if self.sensor_addr is not None:
            self._threads.append(threading.Thread(target=self._sensor_loop, daemon=True,
                                                  name="k2pi-live-sensors"))
        for th in self._threads:
            th.start()
        n = 0
        try:
            while max_revolutions is None or n < max_revolutions:
                bundle = self._next()
                if bundle is None:
                    return
                n += 1
                yield bundle
                self.stats.latencies_s.append(time.monotonic() - bundle.received_monotonic_s)
        finally:
            self.stop()
            for th in self._threads:
                th.join(2.0)

    def _axis(self, cfg: Configuration) -> np.ndarray:
        """The range axis of ``cfg``, computed once per configuration (the same array is
        handed out again, so the consumer can recognise it by identity)."""
        if self._axis_cfg is not cfg and self._axis_cfg != cfg:
            self._axis_cfg, self._axis_m = cfg, cfg.range_axis_m()
        return self._axis_m

    def _next(self) -> LiveRevolution | None:
        with self._cond:
            while not self._backlog and not self._skipped:
                if self._radar_done or self._stop.is_set():
                    return None
                self._cond.wait(0.1)
            rev: RadarRevolution | None = None
            if self._skipped:
                stub = self._skipped.popleft()
                index, cfg, lost = stub.index, stub.configuration, stub.lost_packets
                t_first, t_last, dwell = stub.t_first_unix_s, stub.t_last_unix_s, stub.dwell_s
                n_az, received = stub.n_azimuths, stub.received_monotonic_s
            else:
                rev, received = self._backlog.popleft()
                index, cfg, lost = rev.index, rev.configuration, rev.lost_packets
                t_first, t_last = float(rev.t_unix_s[0]), float(rev.t_unix_s[-1])
                dwell, n_az = _dwell_s(rev.t_unix_s), len(rev)
            discarded = self._discarded_since
            self._discarded_since = 0
            if self.t0_unix_s is None:
                self.t0_unix_s = math.floor(t_first)
            t0 = self.t0_unix_s
            t_end = t_last - t0 + dwell
            # Give late sensor lines up to lag_s (wall clock) to arrive.
            if self.sensor_addr is not None:
                deadline = time.monotonic() + self.lag_s
                while self._latest_sensor_t < t_end and time.monotonic() < deadline and (
                        not self._stop.is_set()):
                    self._cond.wait(max(0.0, deadline - time.monotonic()))
            rows: dict[str, list] = {"odometer": [], "compass": [], "gps": []}
            sensors = self._sensors
            while sensors and sensors[0][1][0] < t_end:
                kind, row = sensors.popleft()
                rows[kind].append(row)
            self.stats.handed_out += 1
        if rev is None:
            t_s = np.array([t_first - t0, t_last - t0])
            az = np.zeros(0)
            power = None
        else:
            t_s = rev.t_unix_s - t0
            az = rev.azimuth_rad
            q = self.quantiser or PowerQuantiser(8 if rev.bins.dtype == np.uint8 else 16)
            power = q.to_db(rev.bins)
        return LiveRevolution(
            index=index, t_s=t_s, encoder_angle_rad=az, power_db=power,
            range_axis_m=self._axis(cfg),
            odometer=np.array(rows["odometer"], dtype=ODOMETER_DTYPE),
            compass=np.array(rows["compass"], dtype=COMPASS_DTYPE),
            gps=np.array(rows["gps"], dtype=GPS_DTYPE), lost_packets=lost,
            t_end_s=t_end, received_monotonic_s=received, skipped=rev is None,
            n_azimuths=n_az, discarded_before=discarded)


__all__ = ["LiveLink", "LiveRevolution", "LiveStats"]
