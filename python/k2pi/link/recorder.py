"""``k2pi record``: write every message received from the radar and the vehicle sensors to a
k2pi recording (MCAP, docs/recording.md), streamed to disk.

- Each Colossus FFT azimuth becomes a ``/radar/range_spectrum`` message: raw counts (uint8 or
  uint16) with the link's power scaling (``db_per_count``, ``db_offset`` = the quantiser's
  floor) and the range axis of the Colossus configuration; ``t_s`` = its ntp time minus the
  recording's time origin (the recorder's start, ``time_origin_unix_ns``); the revolution index
  advances when the encoder count decreases; ``azimuth_index`` = count · azimuth_samples /
  encoder_size, rounded.
- Sensor lines: ``$PK2OD`` → ``/vehicle/odometer`` (the distance of lost lines recovered from
  the running total), HDG/HDT → ``/vehicle/compass`` (heading_rad clockwise from north),
  GGA → ``/vehicle/gps`` (projected to the local metric frame around a datum). Times come from
  the lines' ``c:`` tag blocks, else from the reception time.
- The writer is flushed by a background thread at least every 0.5 s, so a recorder killed with
  SIGKILL loses at most the last second and what was written is readable.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path


from k2pi.link import nmea, odometer
from k2pi.link.client import ColossusClient
from k2pi.link.colossus import Configuration, FftData
from k2pi.link.sensors_server import SensorReceiver


@dataclass(slots=True)
class RecorderStats:
    spectra: int = 0
    odometer: int = 0
    compass: int = 0
    gps: int = 0
    configurations: int = 0
    unhandled: int = 0
    write_errors: int = 0   # a message the writer rejected (logged here, never raised)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class LinkRecorder:
    """Record a Colossus stream (and optionally a sensor stream) into ``path``.

    ``db_per_count`` / ``floor_db`` describe the radar's power scaling (docs/link.md; default
    0.5 dB per count for 8-bit data, 1/256 for 16-bit, from −40 dB, as ``k2pi onboard``). ``radar_config`` is the RadarConfig written on
    ``/radar/config`` (default: the k2pi profile).
    """

    def __init__(self, path: str | Path, radar_host: str, radar_port: int, *,
                 sensor_host: str | None = None, sensor_port: int | None = None,
                 sensor_udp: bool = False, radar_config=None, db_per_count: float | None = None,
                 floor_db: float = -40.0, plane: nmea.LocalTangentPlane | None = None,
                 idle_timeout_s: float = 7.0, coalesce_s: float = 0.005) -> None:
        from k2pi import RadarConfig
        from k2pi.recording import RecordingWriter

        self.t0_unix_s = time.time()
        self.writer = RecordingWriter(
            path, radar_config if radar_config is not None else RadarConfig(),
            source="radar", time_origin_unix_ns=int(self.t0_unix_s * 1e9),
            metadata={"recorder": "k2pi record", "radar": f"{radar_host}:{radar_port}"},
            background_flush=True)
        # coalesce_s: one socket read per 5 ms at most (fewer wake-ups, same data).
        self.client = ColossusClient(radar_host, radar_port, idle_timeout_s=idle_timeout_s,
                                     coalesce_s=coalesce_s, message_hook=self._on_radar)
        self.sensor_addr = (sensor_host, sensor_port) if sensor_port is not None else None
        self.sensor_udp = sensor_udp
        self.db_per_count = db_per_count
        self.floor_db = floor_db
        self.plane = plane or nmea.LocalTangentPlane()
        self.stats = RecorderStats()
        self.odometer = odometer.OdometerTracker()
        self._cfg: Configuration | None = None
        self._rev = 0
        self._last_az: int | None = None
        self._stop = threading.Event()
        self._sensor_rx: SensorReceiver | None = None

    # -- radar
    def _on_radar(self, t_recv: float, msg) -> None:
        try:
            self._record_radar(msg)
        except Exception:  # a bad value must not stop the recording
            self.stats.write_errors += 1

    def _record_radar(self, msg) -> None:
        if isinstance(msg, FftData):
            cfg = self._cfg
            if cfg is None:
                return
            if self._last_az is not None and msg.azimuth < self._last_az:
                self._rev += 1
            self._last_az = msg.azimuth
            enc = cfg.encoder_size or 65536
            t_s = msg.ntp_seconds + msg.ntp_split_seconds * 1e-9 - self.t0_unix_s
            az_idx = int(round(msg.azimuth * cfg.azimuth_samples / enc)) % max(
                1, cfg.azimuth_samples)
            self.writer.write_range_spectrum(
                t_s, msg.azimuth * 2.0 * math.pi / enc, msg.bins_array, self._rev, az_idx,
                cfg.range_offset_m, max(cfg.bin_spacing_m, 1e-9),
                self.db_per_count if self.db_per_count is not None else (
                    0.5 if msg.bit_depth == 8 else 1.0 / 256.0),
                self.floor_db)
            self.stats.spectra += 1
        elif isinstance(msg, Configuration):
            if self._cfg is not None and msg != self._cfg:
                self._rev += 1
                self._last_az = None
            self._cfg = msg
            self.stats.configurations += 1

    # -- sensors
    def _sensor_loop(self) -> None:
        assert self.sensor_addr is not None
        while not self._stop.is_set():
            try:
                rx = SensorReceiver(*self.sensor_addr, udp=self.sensor_udp)
            except OSError:
                if self._stop.wait(0.5):
                    return
                continue
            self._sensor_rx = rx
            for s in rx.sentences():
                try:
                    self._on_sensor(s)
                except Exception:  # never out of the recording loop
                    self.stats.write_errors += 1
            if self.sensor_udp:
                return

    def _on_sensor(self, s) -> None:
        t_unix = s.t_unix_s if s.t_unix_s is not None else time.time()
        t_s = t_unix - self.t0_unix_s
        if isinstance(s, odometer.Odometer):
            self.writer.write_odometer(t_s, self.odometer.push(s))
            self.stats.odometer += 1
        elif isinstance(s, (nmea.Hdg, nmea.Hdt)):
            self.writer.write_compass(t_s, math.radians(s.heading_deg))
            self.stats.compass += 1
        elif isinstance(s, nmea.Gga):
            x, y = self.plane.to_xy(s.lat_deg, s.lon_deg)
            self.writer.write_gps(t_s, x, y)
            self.stats.gps += 1
        else:
            self.stats.unhandled += 1  # RMC / VTG: redundant with GGA and the odometer

    # -- run
    def run(self, *, duration_s: float | None = None, max_connects: int | None = None) -> None:
        """Record until :meth:`stop`, ``duration_s``, or the radar is gone for good."""
        sensor_th = None
        if self.sensor_addr is not None:
            sensor_th = threading.Thread(target=self._sensor_loop, daemon=True)
            sensor_th.start()
        timer = None
        if duration_s is not None:
            timer = threading.Timer(duration_s, self.stop)
            timer.daemon = True
            timer.start()
        try:
            for _ in self.client.messages(max_connects=max_connects):
                pass
        finally:
            self.stop()
            if timer is not None:
                timer.cancel()
            if sensor_th is not None:
                sensor_th.join(2.0)
            self.writer.close()

    def stop(self) -> None:
        self._stop.set()
        self.client.stop()
        if self._sensor_rx is not None:
            self._sensor_rx.stop()


__all__ = ["LinkRecorder", "RecorderStats"]
