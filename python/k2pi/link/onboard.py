"""The onboard computer: beat frames in, range spectra out over Colossus, sensors alongside.

The K2Pi's embedded computer does the signal processing and sends computed data over Ethernet
(paper §2.4). :class:`Onboard` plays that part: it takes a time-ordered stream of events —
azimuth rows ``(t_s, encoder_angle_rad, power_db)`` for the radar and ``(t_s, line)`` for the
vehicle sensors — paces them at ``rate``× real time on one clock, and publishes each radar row
on a :class:`~k2pi.link.server.ColossusServer` (ntp time = ``t0_unix_s + t_s``) and each sensor
line on a :class:`~k2pi.link.sensors_server.SensorServer` (tag-block time on the same clock).

:func:`simulator_events` makes that stream from a live ``k2pi.Simulator``, computing each
azimuth's spectrum with ``k2pi.RangeProcessor`` as it arrives (both ramps combined with the
stationary radial velocity −v·cos θ, v from the previous revolution's odometer); any other
iterable of events (synthetic spectra, a recording) works the same.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, fields
from typing import Callable, Iterable, Iterator, Union

import numpy as np

from k2pi.errors import InvalidInputError
from k2pi.link.colossus import Configuration
from k2pi.link.sensors_server import SensorServer, SimSensorEncoder
from k2pi.link.server import ColossusServer, PowerQuantiser, encoder_count

DEFAULT_ENCODER_SIZE = 5760  # 16 counts per degree: k2pi's choice (the K2Pi's is not published)


@dataclass(slots=True)
class RadarRow:
    """One azimuth. ``power_db`` float32 (bins,) dB or already-quantised uint8/uint16 counts;
    or ``None`` with ``compute`` a function returning it from the beat frame, which
    :class:`Onboard` calls when the azimuth comes due (that moment is the "beat frame in" of
    the latency figures)."""

    t_s: float
    encoder_angle_rad: float
    power_db: np.ndarray | None
    compute: Callable[[], np.ndarray] | None = None


@dataclass(slots=True)
class SensorLine:
    t_s: float
    line: bytes


Event = Union[RadarRow, SensorLine]


def colossus_configuration(range_axis_m: np.ndarray, azimuths_per_revolution: int,
                           rotation_rate_hz: float, *,
                           encoder_size: int = DEFAULT_ENCODER_SIZE) -> Configuration:
    """The Colossus configuration describing spectra on ``range_axis_m`` (uniform, metres).

    bin_size = spacing in 0.1 mm rounded, range_gain = spacing / (bin_size · 0.1 mm) so that
    ``range_offset_m + k · bin_size · 1e-4 · range_gain`` reproduces the axis.
    """
    r = np.asarray(range_axis_m, dtype=np.float64)
    if r.ndim != 1 or r.size < 2:
        raise InvalidInputError("range_axis_m must be 1-D with at least 2 bins")
    spacing = float(np.mean(np.diff(r)))
    if not (spacing > 0) or np.max(np.abs(np.diff(r) - spacing)) > 1e-6 * spacing + 1e-9:
        raise InvalidInputError("range_axis_m must be uniformly increasing")
    bin_size = int(round(spacing * 1e4))
    if not 1 <= bin_size <= 0xFFFF:
        raise InvalidInputError(f"range bin spacing {spacing} m does not fit Colossus bin_size")
    if r.size > 0xFFFF or azimuths_per_revolution > 0xFFFF:
        raise InvalidInputError("too many bins or azimuths for the Colossus configuration")
    return Configuration(
        azimuth_samples=int(azimuths_per_revolution), bin_size=bin_size,
        range_in_bins=int(r.size), encoder_size=int(encoder_size),
        rotation_speed_mhz=int(round(rotation_rate_hz * 1000.0)),
        packet_rate=min(0xFFFF, int(round(azimuths_per_revolution * rotation_rate_hz))),
        range_gain=spacing / (bin_size * 1e-4), range_offset_m=float(r[0]))


@dataclass(slots=True)
class OnboardStats:
    radar_rows: int = 0
    sensor_lines: int = 0
    late_events: int = 0      # published more than 50 ms after their due time
    max_lag_s: float = 0.0    # worst publish delay behind the paced clock

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Onboard:
    """Pace events and publish them on the radar and sensor servers (see the module doc)."""

    def __init__(self, radar: ColossusServer, sensors: SensorServer | None = None, *,
                 quantiser: PowerQuantiser | None = None, t0_unix_s: float | None = None,
                 rate: float | None = 1.0) -> None:
        if rate is not None and not rate > 0:
            raise InvalidInputError(f"rate must be > 0 (or None: as fast as possible), got {rate}")
        self.radar = radar
        self.sensors = sensors
        self.quantiser = quantiser or PowerQuantiser(radar.bit_depth)
        self.t0_unix_s = time.time() if t0_unix_s is None else float(t0_unix_s)
        self.rate = rate
        self.stats = OnboardStats()
        # beat frame in (due) → spectrum computed, quantised, queued to every client; per row
        # computed here (bounded: the last 100,000)
        self.latencies_s: collections.deque[float] = collections.deque(maxlen=100_000)
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    def run(self, events: Iterable[Event]) -> OnboardStats:
        enc = self.radar.configuration.encoder_size
        wall0: float | None = None
        t_first = 0.0
        q = self.quantiser
        for ev in events:
            if self._stop.is_set():
                break
            if self.rate is not None:
                now = time.monotonic()
                if wall0 is None:
                    wall0, t_first = now, ev.t_s
                due = wall0 + (ev.t_s - t_first) / self.rate
                if due > now:
                    if self._stop.wait(due - now):
                        break
                else:
                    lag = now - due
                    if lag > 0.05:
                        self.stats.late_events += 1
                    self.stats.max_lag_s = max(self.stats.max_lag_s, lag)
            if isinstance(ev, RadarRow):
                t_in = time.perf_counter()
                p = ev.power_db if ev.compute is None else ev.compute()
                counts = p if p.dtype in (np.uint8, np.uint16) else q.to_counts(p)
                self.radar.publish_azimuth(self.t0_unix_s + ev.t_s,
                                           encoder_count(ev.encoder_angle_rad, enc), counts)
                if ev.compute is not None:
                    self.latencies_s.append(time.perf_counter() - t_in)
                self.stats.radar_rows += 1
            elif self.sensors is not None:
                self.sensors.publish(ev.line)
                self.stats.sensor_lines += 1
        return self.stats


def _spectrum(processor, beats: np.ndarray, v: np.ndarray) -> Callable[[], np.ndarray]:
    return lambda: np.asarray(processor.process(beats, v)[0])


def _forward_speed_mps(odometer_rows, span_s: float) -> float:
    if odometer_rows is None or len(odometer_rows) == 0 or not span_s > 0:
        return 0.0
    return float(np.sum(odometer_rows["distance_m"])) / span_s


def _prefetched(sim, max_revolutions: int | None) -> Iterator:
    """``sim.next_revolution()`` run one revolution ahead in a thread, so that synthesising
    revolution k+1 overlaps the paced serving of revolution k (as on the radar, where beats
    arrive continuously)."""
    import queue

    q: queue.Queue = queue.Queue(maxsize=1)
    done = threading.Event()

    def put(item) -> None:
        while not done.is_set():
            try:
                q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def work() -> None:
        n = 0
        try:
            while not done.is_set() and (max_revolutions is None or n < max_revolutions):
                rev = sim.next_revolution()
                if rev is None:
                    break
                n += 1
                put(rev)
        except BaseException as exc:  # handed to the consumer, raised there
            put(exc)
            return
        put(None)

    th = threading.Thread(target=work, name="sim-prefetch", daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is None:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        done.set()
        th.join(5.0)


def simulator_events(sim, processor, *, sensors: SimSensorEncoder | None = None,
                     max_revolutions: int | None = None) -> Iterator[Event]:
    """Events from a live simulator, each azimuth's spectrum computed as it arrives.

    A revolution's beats are produced by the simulator at once; the per-azimuth processing
    happens lazily as the paced consumer reaches each azimuth's time, so the spectrum of an
    azimuth is computed at (about) the moment its beat frame is due, as on the radar.
    """
    speed = 0.0
    n = 0
    for rev in _prefetched(sim, max_revolutions):
        n += 1
        lines = []
        if sensors is not None:
            lines = sensors.lines(odometer_rows=rev.odometer, compass_rows=rev.compass,
                                  gps_rows=rev.gps)
        t = np.asarray(rev.t_s, dtype=np.float64)
        theta = np.asarray(rev.encoder_angle_rad, dtype=np.float64)
        beats = rev.beats
        li = 0
        for i in range(t.shape[0]):
            while li < len(lines) and lines[li][0] <= t[i]:
                yield SensorLine(*lines[li])
                li += 1
            v = np.array([-speed * math.cos(theta[i])], dtype=np.float64)
            yield RadarRow(float(t[i]), float(theta[i]), None,
                           _spectrum(processor, beats[i:i + 1], v))
        for tl in lines[li:]:
            yield SensorLine(*tl)
        span = float(t[-1] - t[0]) * t.shape[0] / (t.shape[0] - 1) if t.shape[0] > 1 else 0.0
        speed = _forward_speed_mps(rev.odometer, span)


__all__ = ["Onboard", "OnboardStats", "RadarRow", "SensorLine", "colossus_configuration",
           "simulator_events", "DEFAULT_ENCODER_SIZE"]
