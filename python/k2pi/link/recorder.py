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

import json
import math
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable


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
    @property
    def connected(self) -> bool:
        """The radar session is up (configuration received) and so is the sensor stream."""
        return self.client.stats.sessions >= 1 and (
            self.sensor_addr is None or self.sensor_udp or self._sensor_rx is not None)

    def run(self, *, duration_s: float | None = None, max_connects: int | None = None,
            once: bool = False, tail_s: float = 0.3,
            on_connected: Callable[[], None] | None = None) -> None:
        """Record until :meth:`stop`, ``duration_s``, or the radar is gone for good; with
        ``once``, until the radar closes its first session (the end of a replay), then
        ``tail_s`` more for the last sensor lines. ``on_connected()`` is called once the
        radar session and the sensor stream are up."""
        sensor_th = None
        if self.sensor_addr is not None:
            sensor_th = threading.Thread(target=self._sensor_loop, daemon=True)
            sensor_th.start()
        timer = None
        if duration_s is not None:
            timer = threading.Timer(duration_s, self.stop)
            timer.daemon = True
            timer.start()
        watch = None
        if once or on_connected is not None:
            watch = threading.Thread(target=self._watch, args=(once, tail_s, on_connected),
                                     daemon=True)
            watch.start()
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

    def _watch(self, once: bool, tail_s: float, on_connected) -> None:
        st = self.client.stats
        told = on_connected is None
        while not self._stop.wait(0.02):
            if not told and self.connected:
                told = True
                on_connected()
            if once and st.sessions >= 1 and (st.disconnects + st.idle_timeouts) >= 1:
                self._stop.wait(tail_s)
                self.stop()
                return

    @property
    def stopped(self) -> threading.Event:
        """Set once the recorder is told to stop."""
        return self._stop

    def stop(self) -> None:
        self._stop.set()
        self.client.stop()
        if self._sensor_rx is not None:
            self._sensor_rx.stop()


class RecorderProcess:
    """``k2pi record`` in a child process, for ``k2pi live --record``.

    The recording then has its own interpreter (no GIL shared with the pipeline), its own
    connections and its own memory: whatever the pipeline does — falls behind, stalls,
    crashes — the recorder keeps reading its sockets. The child stops when told
    (:meth:`finish`), when the radar closes its session (``once``: the end of a replay), or
    when this process dies. Its counts come back in a JSON file at the end.
    """

    def __init__(self, path: str | Path, radar: str, *, sensors: str | None = None,
                 sensor_udp: bool = False, radar_config_path: str | None = None,
                 db_per_count: float | None = None, floor_db: float = -40.0,
                 once: bool = False) -> None:
        self.path = Path(path)
        self.stats_path = self.path.with_name(self.path.name + ".stats.json")
        cmd = [sys.executable, "-m", "k2pi.cli", "record", str(self.path), "--radar", radar,
               "--floor-db", repr(float(floor_db)), "--stats-json", str(self.stats_path),
               "--stop-with-parent", str(os.getpid()), "--ready-line"]
        if sensors:
            cmd += ["--sensors", sensors] + (["--sensors-udp"] if sensor_udp else [])
        if radar_config_path:
            cmd += ["--config", str(radar_config_path)]
        if db_per_count is not None:
            cmd += ["--db-per-count", repr(float(db_per_count))]
        if once:
            cmd.append("--once")
        self.cmd = cmd
        self.proc: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None
        self.result: dict[str, Any] = {}
        self._ready = threading.Event()

    def start(self, *, ready_timeout_s: float = 20.0) -> bool:
        """Start the child; wait until it is connected (True) or ``ready_timeout_s``."""
        try:
            self.stats_path.unlink()
        except OSError:
            pass
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        self._reader = threading.Thread(target=self._read_stdout, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + ready_timeout_s
        while not self._ready.wait(0.05):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                break
        return self._ready.is_set()

    def _read_stdout(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("k2pi record: connected"):
                self._ready.set()

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def finish(self, *, drain: bool, timeout_s: float = 30.0) -> dict[str, Any]:
        """Stop the child: with ``drain`` let it read its connection to the end first (it
        stops by itself when the radar closes: ``once``), else at once (SIGTERM). Returns
        its counts (``{"error": ...}`` if it could not report)."""
        if self.proc is None:
            return {"error": "the recorder was never started"}
        if drain:
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        if self._reader is not None:
            self._reader.join(5.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        try:
            self.result = json.loads(self.stats_path.read_text())
            self.stats_path.unlink()
        except (OSError, ValueError) as exc:
            self.result = {"error": f"no counts from the recorder (exit code "
                                    f"{self.proc.returncode}): {exc}"}
        self.result["exit_code"] = self.proc.returncode
        return self.result


__all__ = ["LinkRecorder", "RecorderProcess", "RecorderStats"]
