"""Replay a recording (docs/recording.md) as live radar + sensor streams: ``k2pi serve RUN``.

A recording holding range spectra (from a live radar) is served as recorded; one holding beat
frames (simulated, or raw) has each azimuth's spectrum computed with ``k2pi.RangeProcessor`` as
it comes due, exactly as ``k2pi onboard`` does. Sensor messages become NMEA / ``$PK2OD`` lines.
Times: ntp and tag-block times are ``t0_unix_s + t_s`` where ``t0_unix_s`` is the recording's
``time_origin_unix_ns`` (a live recording keeps its wall-clock times) or, for a simulated
recording (origin 0), the moment the replay starts.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Iterator

import numpy as np

from k2pi.errors import InvalidInputError
from k2pi.link.colossus import Configuration
from k2pi.link.onboard import (
    DEFAULT_ENCODER_SIZE,
    Event,
    RadarRow,
    SensorLine,
    colossus_configuration,
    simulator_events,
)
from k2pi.link.sensors_server import SimSensorEncoder


class _RevolutionSource:
    """Adapts an iterator of revolutions to the simulator's ``next_revolution()``."""

    def __init__(self, revs: Iterator) -> None:
        self._it = revs

    def next_revolution(self):
        return next(self._it, None)


def open_replay(rec, *, processor_factory=None, encoder_size: int = DEFAULT_ENCODER_SIZE
                ) -> tuple[Configuration, Iterator, bool, object | None]:
    """Peek at the first revolution of ``rec`` (a ``k2pi.Recording``): its Colossus
    configuration, the revolutions (first one included), whether it holds spectra, and the
    range processor (None for spectra)."""
    revs = rec.revolutions()
    first = next(revs, None)
    if first is None:
        raise InvalidInputError(f"{rec.path}: the recording holds no radar revolution")
    revs = itertools.chain([first], revs)
    config = first.config if first.config is not None else rec.config
    if config is None:
        raise InvalidInputError(f"{rec.path}: no radar configuration in the recording")
    if first.spectra is not None:
        axis = first.range_axis_m
        return (colossus_configuration(axis, config.azimuths_per_revolution,
                                       config.rotation_rate_hz, encoder_size=encoder_size),
                revs, True, None)
    if processor_factory is None:
        raise InvalidInputError(f"{rec.path}: holds beat frames; replaying them needs "
                                "k2pi.RangeProcessor, which this build does not have")
    proc = processor_factory(config)
    return (colossus_configuration(proc.range_axis_m, config.azimuths_per_revolution,
                                   config.rotation_rate_hz, encoder_size=encoder_size),
            revs, False, proc)


def _shifted_rows(a, dt: float):
    if a is None or dt == 0.0 or not hasattr(a, "dtype") or "t_s" not in (a.dtype.names or ()):
        return a
    b = a.copy()
    b["t_s"] += dt
    return b


def _time_span(rev) -> tuple[float, float] | None:
    """(first azimuth time, end of the revolution and of its sensor messages) of ``rev``."""
    t = rev.spectrum_t_s if getattr(rev, "spectra", None) is not None else rev.t_s
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        return None
    dwell = float(t[-1] - t[0]) / (t.size - 1) if t.size > 1 else 0.0
    end = float(t[-1]) + dwell
    for name in ("odometer", "compass", "gps"):
        rows = getattr(rev, name, None)
        if rows is not None and len(rows):
            end = max(end, float(np.max(rows["t_s"])) + 1e-6)
    return float(t[0]), end


def looped_revolutions(first_pass: Iterator, rec, passes: int | None) -> Iterator:
    """The revolutions of ``first_pass`` (``rec.revolutions()``, maybe already peeked at),
    then of ``rec.revolutions()`` again, ``passes`` times in all (None: forever). Pass k is
    shifted in time by k · P and in index by k · n, P being the first pass's span (first
    azimuth → end of its last revolution or of its last sensor message, whichever is later)
    and n its revolution count: times stay increasing, the odometer keeps adding up.

    Honest only for a recording that ends where it starts (a closed loop: the simulator's
    park drive starts and ends each lap at rest at the same point); otherwise the replay
    jumps from the end back to the start while the odometer says the vehicle drove on.
    """
    if passes is not None and passes < 1:
        raise InvalidInputError(f"passes must be ≥ 1 (or None: forever), got {passes}")
    t_first: float | None = None
    t_end = -np.inf
    n_revs = 0
    k = 0
    revs = first_pass
    while True:
        dt = 0.0 if k == 0 else k * (t_end - (t_first or 0.0))
        for rev in revs:
            if k == 0:
                span = _time_span(rev)
                if span is not None:
                    t_first = span[0] if t_first is None else t_first
                    t_end = max(t_end, span[1])
                n_revs = max(n_revs, int(rev.index) + 1)
                yield rev
                continue
            yield dataclasses.replace(
                rev, index=int(rev.index) + k * n_revs, t_s=np.asarray(rev.t_s) + dt,
                odometer=_shifted_rows(rev.odometer, dt), compass=_shifted_rows(rev.compass, dt),
                gps=_shifted_rows(rev.gps, dt), truth=_shifted_rows(rev.truth, dt),
                spectrum_t_s=None if rev.spectrum_t_s is None else rev.spectrum_t_s + dt)
        k += 1
        if (passes is not None and k >= passes) or t_first is None or not t_end > t_first:
            return
        revs = rec.revolutions()


def recording_events(revs: Iterator, *, spectra: bool, processor=None,
                     sensors: SimSensorEncoder | None = None) -> Iterator[Event]:
    """Time-ordered radar rows and sensor lines of a recording's revolutions."""
    if not spectra:
        yield from simulator_events(_RevolutionSource(revs), processor, sensors=sensors)
        return
    for rev in revs:
        lines = []
        if sensors is not None:
            lines = sensors.lines(odometer_rows=rev.odometer, compass_rows=rev.compass,
                                  gps_rows=rev.gps)
        t = np.asarray(rev.spectrum_t_s, dtype=np.float64)
        theta = np.asarray(rev.spectrum_azimuth_rad, dtype=np.float64)
        li = 0
        for i in range(t.shape[0]):
            while li < len(lines) and lines[li][0] <= t[i]:
                yield SensorLine(*lines[li])
                li += 1
            yield RadarRow(float(t[i]), float(theta[i]), np.asarray(rev.spectra[i]))
        for tl in lines[li:]:
            yield SensorLine(*tl)


__all__ = ["looped_revolutions", "open_replay", "recording_events"]
