"""Replay a recording (docs/recording.md) as live radar + sensor streams: ``k2pi serve RUN``.

A recording holding range spectra (from a live radar) is served as recorded; one holding beat
frames (simulated, or raw) has each azimuth's spectrum computed with ``k2pi.RangeProcessor`` as
it comes due, exactly as ``k2pi onboard`` does. Sensor messages become NMEA / ``$PK2OD`` lines.
Times: ntp and tag-block times are ``t0_unix_s + t_s`` where ``t0_unix_s`` is the recording's
``time_origin_unix_ns`` (a live recording keeps its wall-clock times) or, for a simulated
recording (origin 0), the moment the replay starts.
"""

from __future__ import annotations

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


__all__ = ["open_replay", "recording_events"]
