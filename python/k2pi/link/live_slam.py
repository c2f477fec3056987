"""Live SLAM: the Scan-SLAM pipeline on live radar + vehicle streams, one revolution at a time.

:class:`LiveSlam` takes the bundles of a :class:`~k2pi.link.live.LiveLink` (one per radar
revolution, with the odometer / compass / GNSS messages of its span) and runs
:meth:`k2pi.pipeline.ScanSlam.step` on each as soon as it completes. As it goes it

- appends the estimated pose to ``OUT/trajectory.tum`` (one line per processed revolution,
  flushed at once, so a reader or a crash sees every pose computed so far);
- rewrites the map (``map.png``, ``map.pgm`` + ``map.yaml``, each written whole then renamed)
  every ``map_interval_s`` seconds of wall clock;
- measures each revolution's **latency**: from the moment its last azimuth was parsed off the
  socket to the moment its pose is on disk (waiting in the backlog + processing), and the
  processing time alone.

- appends one line per revolution to ``OUT/live_revolutions.csv`` (index, time, pose,
  latency, processing time, the glue's own time, backlog, skipped or not).

Falling behind: the link keeps at most ``max_backlog`` completed revolutions waiting; when the
pipeline is slower than the radar, the **oldest** waiting revolution is skipped: its spectra
are dropped, and it is handed over as a bundle without spectra but with all its sensor
messages, on which the pipeline runs a prediction-only step (odometer + compass, ~2 ms: no
imaging, no matching). No odometer distance is lost, the trajectory keeps one pose per
revolution, and the skipped revolutions are counted and listed. A recorder (``recorder``)
has its own connections to the radar and the sensor stream, in a child process
(:class:`~k2pi.link.recorder.RecorderProcess`) or a thread, so it receives every message
whatever the pipeline does.

The map is written in the background at a low CPU priority (nice 10): by a child process
forked between two revolutions (it sees the pipeline's state frozen, copy-on-write, and
shares no GIL with it), or where there is no ``fork`` by a thread working from a snapshot. A
map write (0.3–1.8 s of CPU with 15–60 landmark frames) never holds up the revolution being
processed; if one is still running when the next is due, that one is postponed; and the
interval stretches so that the map costs at most 5 % of a core on average.

Memory is bounded whatever the run length: the backlog, the skipped stubs and the sensor
queue are capped; the latency, processing and glue figures are fixed-size histograms
(:class:`DurationStats`: exact count / mean / max, percentiles to 0.5 %); the per-revolution
lines go to disk, and so do the pipeline's per-revolution results when it was built with a
step log and a ``keep_results`` window (what ``k2pi live`` does: ``OUT/steps.jsonl``). What
grows is what the area mapped holds — one landmark-frame image (256² float32 = 256 KiB with
the defaults) and one EKF state entry per ``frames.new_frame_distance_m`` of new ground — so
it stops growing on a vehicle circling one area.

The spectra arrive with the radar's range axis (the Colossus configuration, float32-exact);
when it is the pipeline's axis they are used as they are, otherwise they are resampled onto it
(linear, NaN outside) — a real Navtech radar has its own bin spacing.
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from k2pi.errors import InvalidInputError


@dataclass
class SpectraRevolution:
    """A live revolution in the form :meth:`ScanSlam.step` takes for recorded spectra."""

    index: int
    t_s: np.ndarray
    encoder_angle_rad: np.ndarray
    spectra: np.ndarray            # float32 (az, bins) power dB on the pipeline's range axis
    range_axis_m: np.ndarray       # the pipeline's own axis (identical array)
    spectrum_t_s: np.ndarray
    spectrum_azimuth_rad: np.ndarray
    odometer: np.ndarray
    compass: np.ndarray
    gps: np.ndarray


def to_range_axis(power_db: np.ndarray, axis_in_m: np.ndarray, axis_out_m: np.ndarray
                  ) -> np.ndarray:
    """``power_db`` (az, bins on ``axis_in_m``) on ``axis_out_m``: the same array when the axes
    agree to 1 % of a bin, else linear interpolation in dB along range, NaN outside."""
    p = np.asarray(power_db, dtype=np.float32)
    a = np.asarray(axis_in_m, dtype=np.float64)
    b = np.asarray(axis_out_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != a.size:
        raise InvalidInputError(
            f"spectra have shape {p.shape}, the range axis has {a.size} bins")
    if a.size < 2 or not np.all(np.diff(a) > 0):
        raise InvalidInputError("the radar's range axis must have ≥ 2 increasing bins")
    if a.size == b.size:
        tol = 0.01 * float(np.min(np.diff(b))) if b.size > 1 else 1e-6
        if float(np.max(np.abs(a - b))) <= tol:
            return np.ascontiguousarray(p)
    pos = (b - a[0]) / (a[-1] - a[0]) * (a.size - 1)  # fractional input bin (uniform axis)
    if not np.allclose(np.diff(a), a[1] - a[0], rtol=1e-4, atol=0.0):
        pos = np.interp(b, a, np.arange(a.size), left=-1.0, right=a.size)
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, a.size - 2)
    f = (pos - i0).astype(np.float32)
    out = p[:, i0] * (1.0 - f) + p[:, i0 + 1] * f
    out[:, (pos < -1e-6) | (pos > a.size - 1 + 1e-6)] = np.nan
    return np.ascontiguousarray(out, dtype=np.float32)


@dataclass
class RevolutionLog:
    """One revolution handed to the pipeline."""

    index: int
    t_s: float
    pose: tuple[float, float, float]
    latency_s: float               # last azimuth parsed → pose written
    process_s: float               # ScanSlam.step alone
    backlog: int                   # revolutions waiting (with spectra) when it was done
    skipped: bool                  # the link skipped it: prediction-only step, no spectra
    pipeline_skipped: str | None   # why the pipeline did not image/match it (prediction only)
    glue_s: float = 0.0            # this module's own time for it, outside ScanSlam.step
    discarded_before: int = 0      # skipped stubs thrown away just before it (a data gap)


class DurationStats:
    """Running statistics of durations in fixed memory, whatever their number: exact count,
    mean and max; percentiles from a histogram of logarithmic bins, each ``ratio`` (0.5 %)
    wide from ``lo_s`` (10 µs: anything shorter counts in the first bin) to ``hi_s`` (1000 s),
    the value reported being the bin's geometric centre (within 0.25 % of the exact value
    inside the range). 3 700 counters: 30 KB."""

    def __init__(self, lo_s: float = 1e-5, hi_s: float = 1e3, ratio: float = 1.005) -> None:
        self.lo_s, self.hi_s = float(lo_s), float(hi_s)
        self._log_ratio = math.log(ratio)
        self.bins = int(math.ceil(math.log(hi_s / lo_s) / self._log_ratio))
        self.counts = np.zeros(self.bins, dtype=np.int64)
        self.n = 0
        self.total_s = 0.0
        self.max_s = -math.inf

    def add(self, value_s: float) -> None:
        v = float(value_s)
        if not math.isfinite(v):
            return
        self.n += 1
        self.total_s += v
        self.max_s = max(self.max_s, v)
        k = int(math.log(v / self.lo_s) / self._log_ratio) if v > self.lo_s else 0
        self.counts[min(max(k, 0), self.bins - 1)] += 1

    def __len__(self) -> int:
        return self.n

    def percentile_s(self, q: float) -> float:
        """The ``q``-th percentile (0–100), to the bin width; NaN without data."""
        if self.n == 0:
            return math.nan
        # The rank of numpy's default (linear) percentile, rounded to the nearest sample.
        rank = round(q / 100.0 * (self.n - 1))
        k = int(np.searchsorted(np.cumsum(self.counts), rank + 1))
        centre = self.lo_s * math.exp((k + 0.5) * self._log_ratio)
        return min(centre, self.max_s)

    def summary_ms(self) -> dict[str, float | None]:
        if self.n == 0:
            return {"p50_ms": None, "p99_ms": None, "max_ms": None, "mean_ms": None}
        return {"p50_ms": round(self.percentile_s(50) * 1e3, 2),
                "p99_ms": round(self.percentile_s(99) * 1e3, 2),
                "max_ms": round(self.max_s * 1e3, 2),
                "mean_ms": round(self.total_s / self.n * 1e3, 2)}

    def merged(self, other: DurationStats) -> DurationStats:
        out = DurationStats.__new__(DurationStats)
        out.__dict__.update(self.__dict__)
        out.counts = self.counts + other.counts
        out.n = self.n + other.n
        out.total_s = self.total_s + other.total_s
        out.max_s = max(self.max_s, other.max_s)
        return out


def _warm_up() -> None:
    """Imports the pipeline and the map writer do lazily (Pillow, the figure code), done
    before the first revolution arrives so that it does not pay for them."""
    from PIL import Image  # noqa: F401

    import k2pi.cli.process  # noqa: F401


class _MapSnapshot:
    """What :meth:`ScanSlam.global_map` reads, copied between two revolutions (the frames'
    images are never modified once stored), so the map can be computed in another thread
    while the pipeline goes on."""

    def __init__(self, slam: Any) -> None:
        self.config = slam.config
        self.frames = list(slam.frames)
        self._half_extent_m = slam._half_extent_m
        self._bounds = slam.trajectory_bounds()
        self._frame_poses = slam.smoothed_frame_poses()

    def trajectory_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self._bounds

    def smoothed_frame_poses(self) -> np.ndarray:
        return self._frame_poses

    def global_map(self) -> dict[str, Any]:
        from k2pi.pipeline import ScanSlam

        return ScanSlam.global_map(self)  # type: ignore[arg-type]


# The map writer's niceness: below the pipeline (sharing a core with a busy pipeline it gets
# ~1/10 of it: weights 110 vs 1024) but not 19, at which a loaded machine (load 8 on 2 cores)
# starved one map write for 51 s.
MAP_NICE = 10
# The map writer's average share of one core at most (the interval stretches beyond it).
MAP_CPU_FRACTION = 0.05

CSV_HEADER = ("index,t_s,x_m,y_m,yaw_rad,latency_ms,process_ms,glue_ms,backlog,skipped,"
              "pipeline_skipped\n")


class LiveSlam:
    """Run a :class:`~k2pi.pipeline.ScanSlam` on a :class:`~k2pi.link.live.LiveLink` (module doc).

    ``map_in_child``: write the map from a forked child process (default, where ``fork``
    exists) rather than a thread. ``recorder``: an optional :class:`~k2pi.link.recorder.RecorderProcess` (a child process,
    started and connected before the pipeline's own link, what ``k2pi live --record`` uses) or
    :class:`~k2pi.link.recorder.LinkRecorder` (run in a thread of this process). ``on_revolution(log)`` is called after each processed revolution
    (the CLI prints it). The latency / processing / glue figures cover every revolution
    (fixed-size histograms, :class:`DurationStats`); the CSV has each one.
    """

    def __init__(self, link: Any, slam: Any, out_dir: str | Path, *, recorder: Any = None,
                 map_interval_s: float = 5.0,
                 on_revolution: Callable[[RevolutionLog], None] | None = None,
                 map_in_child: bool = True) -> None:
        self.link = link
        self.map_in_child = bool(map_in_child)
        self.slam = slam
        self.out = Path(out_dir)
        self.recorder = recorder
        self.map_interval_s = float(map_interval_s)
        self.on_revolution = on_revolution
        # latency, processing and glue of full and of skipped (prediction-only) revolutions:
        # running statistics in fixed memory (not a list per revolution).
        self._full = {k: DurationStats() for k in ("latency", "process", "glue")}
        self._pred = {k: DurationStats() for k in ("latency", "process", "glue")}
        self.recent: collections.deque[RevolutionLog] = collections.deque(maxlen=100)
        self.processed = 0             # revolutions with spectra through the whole pipeline
        self.predicted = 0             # skipped by the link: prediction-only steps
        self.first_t_s: float | None = None
        self.last_t_s: float | None = None
        self.pipeline_skips: dict[str, int] = {}
        self.maps_written = 0
        self.maps_postponed = 0
        self.map_s = 0.0
        self.snapshot_s = 0.0
        self.error: str | None = None
        self.stop_reason: str | None = None
        self.wall_s = 0.0
        self.cpu_s: dict[str, float] = {}
        self._stop = threading.Event()
        self._rec_thread: threading.Thread | None = None
        self._map_thread: threading.Thread | None = None
        self._map_pid: int | None = None
        self._map_started = 0.0
        self._map_cpu_s = 0.0
        self.map_errors = 0
        self._csv: Any = None
        self.recording: dict[str, Any] = {}
        self.recording_ready = False
        self._gps: Any = None  # the GPS fixes for Fig. 5, spooled to a temporary file (run())
        self._axis_ok: tuple[Any, bool] = (None, False)

    def stop(self, reason: str = "stopped") -> None:
        """Stop from any thread (signal handler, timer): the link ends, what is waiting in the
        backlog is still processed, the outputs are written."""
        if self.stop_reason is None:
            self.stop_reason = reason
        self._stop.set()
        self.link.stop()

    # -- the loop
    def run(self, *, duration_s: float | None = None, stop_when_radar_closes: bool = False,
            max_revolutions: int | None = None) -> dict[str, Any]:
        """Process revolutions until :meth:`stop`, ``duration_s`` of wall clock, the radar
        closing its connection (``stop_when_radar_closes``: a replay that ended) or
        ``max_revolutions``; then writes the final outputs and returns the live report."""
        from k2pi.trajectory_io import TrajectoryWriter

        self.out.mkdir(parents=True, exist_ok=True)
        _warm_up()
        t_start = time.monotonic()
        cpu0 = time.process_time()
        thread_cpu0 = time.thread_time()
        self._start_recorder()
        watch = threading.Thread(target=self._watch, args=(t_start, duration_s,
                                                            stop_when_radar_closes),
                                 daemon=True, name="k2pi-live-watch")
        watch.start()
        from k2pi.cli.process import _SpoolRows

        self._gps = _SpoolRows()  # on disk as it comes, like k2pi process (bounded memory)
        traj = TrajectoryWriter(self.out / "trajectory.tum", "tum",
                                comment="k2pi live Scan-SLAM estimate, appended per revolution")
        self._csv = open(self.out / "live_revolutions.csv", "w", encoding="utf-8")  # noqa: SIM115
        self._csv.write(CSV_HEADER)
        next_map = time.monotonic() + self.map_interval_s
        postponed = False
        try:
            for bundle in self.link.revolutions(max_revolutions=max_revolutions):
                self._process(bundle, traj)
                if time.monotonic() >= next_map:
                    if self._start_map():
                        next_map = time.monotonic() + self._map_period_s()
                        postponed = False
                    elif not postponed:
                        self.maps_postponed += 1  # once per map that comes due while busy
                        postponed = True
        except KeyboardInterrupt:
            self.stop("interrupted")
        except Exception as exc:  # noqa: BLE001 - the outputs and the recording must survive
            self.error = f"{type(exc).__name__}: {exc}"
            self.stop("error")
        finally:
            traj.close()
            self._csv.close()
            self._stop.set()
            self.link.stop()
            watch.join(1.0)
            if self._map_thread is not None:
                self._map_thread.join()
            self._reap_map(block=True)
            self._finish_recorder(stop_when_radar_closes)
        if self.stop_reason is None:
            self.stop_reason = ("max_revolutions" if max_revolutions is not None
                                and self.processed + self.predicted >= max_revolutions
                                else "radar link ended")
        self.wall_s = time.monotonic() - t_start
        ls = self.link.stats
        self.cpu_s = {"process": round(time.process_time() - cpu0, 3),
                      "pipeline_thread": round(time.thread_time() - thread_cpu0, 3),
                      "radar_receive_thread": round(ls.radar_cpu_s, 3),
                      "sensor_receive_thread": round(ls.sensor_cpu_s, 3),
                      "map": round(self._map_cpu_s, 3)}
        return self._final_outputs()

    def _spectra(self, bundle: Any) -> np.ndarray:
        """The bundle's spectra on the pipeline's range axis (the axis check is done once per
        axis array: the link hands out the same array while the configuration holds)."""
        ax = bundle.range_axis_m
        if self._axis_ok[0] is ax and self._axis_ok[1]:
            return bundle.power_db
        out = to_range_axis(bundle.power_db, ax, self.slam.range_m)
        self._axis_ok = (ax, out is bundle.power_db)
        return out

    def _process(self, bundle: Any, traj: Any) -> None:
        from k2pi.trajectory_io import TRAJECTORY_DTYPE

        g0 = time.monotonic()
        if bundle.skipped:
            # Prediction only: the sensors of its span, no spectra (the pipeline says "no
            # beat frames or spectra" and predicts).
            spectra = np.zeros((0, self.slam.range_m.size), dtype=np.float32)
            az = np.zeros(0)
        else:
            spectra = self._spectra(bundle)
            az = bundle.encoder_angle_rad
        rev = SpectraRevolution(
            index=int(bundle.index), t_s=bundle.t_s, encoder_angle_rad=az, spectra=spectra,
            range_axis_m=self.slam.range_m, spectrum_t_s=bundle.t_s, spectrum_azimuth_rad=az,
            odometer=bundle.odometer, compass=bundle.compass, gps=bundle.gps)
        if self._gps is not None and len(bundle.gps):
            self._gps.append(bundle.gps)
        t0 = time.monotonic()
        res = self.slam.step(rev)
        t1 = time.monotonic()
        if self.slam.last_result() is res:
            # (A revolution out of time order gets no pose: the pipeline says so in its events.)
            row = np.zeros(1, dtype=TRAJECTORY_DTYPE)
            row["t_s"], row["x_m"], row["y_m"], row["yaw_rad"] = res.t_s, *res.pose[:3]
            traj.write(row)
        pose = (float(res.pose[0]), float(res.pose[1]), float(res.pose[2]))
        why = None if bundle.skipped else res.skipped
        if why:
            key = why if (why in self.pipeline_skips or len(self.pipeline_skips) < 50) else "other"
            self.pipeline_skips[key] = self.pipeline_skips.get(key, 0) + 1
        backlog = self.link.pending
        done = time.monotonic()
        latency = done - bundle.received_monotonic_s
        glue = (t0 - g0) + (done - t1)
        self._csv.write(
            f"{int(bundle.index)},{float(res.t_s):.6f},{pose[0]:.4f},{pose[1]:.4f},"
            f"{pose[2]:.6f},{1e3 * latency:.3f},{1e3 * (t1 - t0):.3f},{1e3 * glue:.3f},"
            f"{backlog},{int(bundle.skipped)},{(why or '').replace(',', ';')}\n")
        self._csv.flush()
        stats = self._pred if bundle.skipped else self._full
        stats["latency"].add(latency)
        stats["process"].add(t1 - t0)
        stats["glue"].add(glue)
        if bundle.skipped:
            self.predicted += 1
        else:
            self.processed += 1
        if self.first_t_s is None:
            self.first_t_s = float(res.t_s)
        self.last_t_s = float(res.t_s)
        log = RevolutionLog(
            index=int(bundle.index), t_s=float(res.t_s), pose=pose, latency_s=latency,
            process_s=t1 - t0, backlog=backlog, skipped=bool(bundle.skipped),
            pipeline_skipped=why, glue_s=glue,
            discarded_before=int(getattr(bundle, "discarded_before", 0)))
        self.recent.append(log)
        if self.on_revolution is not None:
            self.on_revolution(log)

    # -- the map, in the background
    def _start_map(self) -> bool:
        """Write the map in the background: in a forked child process where ``fork`` exists
        (the default), else in a thread from a snapshot; False if the previous map write is
        still running."""
        if self.map_in_child and hasattr(os, "fork"):
            return self._fork_map()
        if self._map_thread is not None and self._map_thread.is_alive():
            return False
        t0 = time.monotonic()
        snap = _MapSnapshot(self.slam)
        self.snapshot_s += time.monotonic() - t0
        self._map_thread = threading.Thread(target=self._write_map, args=(snap,), daemon=True,
                                            name="k2pi-live-map")
        self._map_thread.start()
        return True

    def _map_period_s(self) -> float:
        """``map_interval_s``, or longer when maps are expensive: the map writer's CPU stays
        ≤ ``MAP_CPU_FRACTION`` of the wall clock on average (a map of 60 frames costs ~1.8 s of
        CPU: every 36 s instead of 5 s), so that on one core it cannot push the pipeline past
        its budget."""
        done = self.maps_written + self.map_errors
        if done == 0:
            return self.map_interval_s
        return max(self.map_interval_s, self._map_cpu_s / done / MAP_CPU_FRACTION)

    def _fork_map(self) -> bool:
        """A child forked between two revolutions sees the pipeline's state frozen as it was
        (copy-on-write): it computes and writes the map at nice ``MAP_NICE`` and exits. It
        shares no GIL with the pipeline, so a map write never makes the pipeline wait (a
        nice'd thread holding the GIL while descheduled can: a priority inversion)."""
        if self._map_pid is not None and not self._reap_map(block=False):
            return False
        t0 = time.monotonic()
        pid = os.fork()
        if pid == 0:  # the child: only this thread exists; never return into the caller
            code = 1
            try:
                os.nice(MAP_NICE)
                from k2pi.cli.process import _write_map

                _write_map(self.out, self.slam.global_map())
                code = 0
            except BaseException:  # noqa: BLE001 - report, never unwind into the parent's code
                try:
                    import traceback

                    traceback.print_exc()
                except BaseException:  # noqa: BLE001
                    pass
            finally:
                os._exit(code)  # no atexit handlers, no flushing of the parent's buffers
        self.snapshot_s += time.monotonic() - t0
        self._map_pid, self._map_started = pid, t0
        return True

    def _reap_map(self, *, block: bool, timeout_s: float = 120.0) -> bool:
        """Collect the map child (True once it is gone). ``block``: wait up to
        ``timeout_s``, then kill it (a child stuck on a lock another thread held at fork)."""
        if self._map_pid is None:
            return True
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                pid, status, ru = os.wait4(self._map_pid, os.WNOHANG)
            except ChildProcessError:
                self._map_pid = None
                return True
            if pid != 0:
                break
            if not block:
                return False
            if time.monotonic() > deadline:
                os.kill(self._map_pid, 9)
                self.error = self.error or "map: the map process hung and was killed"
                block = False  # collect it on the next pass
                time.sleep(0.1)
                continue
            time.sleep(0.02)
        self.map_s += time.monotonic() - self._map_started
        self._map_cpu_s += ru.ru_utime + ru.ru_stime
        if os.waitstatus_to_exitcode(status) == 0:
            self.maps_written += 1
        else:
            self.map_errors += 1
        self._map_pid = None
        return True

    def _write_map(self, snap: _MapSnapshot) -> None:
        from k2pi.cli.process import _write_map

        try:  # a low CPU priority for this thread only (Linux: threads have their own)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), MAP_NICE)
        except (AttributeError, OSError):
            pass
        t0 = time.monotonic()
        c0 = time.thread_time()
        try:
            _write_map(self.out, snap.global_map())
            self.maps_written += 1
        except Exception as exc:  # noqa: BLE001 - a map is not worth losing the run
            self.map_errors += 1
            self.error = self.error or f"map: {type(exc).__name__}: {exc}"
        self.map_s += time.monotonic() - t0
        self._map_cpu_s += time.thread_time() - c0

    def _watch(self, t_start: float, duration_s: float | None, on_close: bool) -> None:
        st = self.link.client.stats
        while not self._stop.wait(0.05):
            if duration_s is not None and time.monotonic() - t_start >= duration_s:
                self.stop("duration")
                return
            if on_close and st.sessions >= 1 and (st.disconnects + st.idle_timeouts) >= 1:
                # Every revolution of the session is in the backlog by now (the client
                # counts the disconnect after handing out its last message).
                self.stop("radar closed the connection")
                return

    # -- the recorder
    def _start_recorder(self) -> None:
        if self.recorder is None:
            return
        if hasattr(self.recorder, "finish"):  # a RecorderProcess: a child process
            # Connected before the pipeline's own link, so that it sees everything the
            # pipeline sees.
            self.recording_ready = self.recorder.start()
            return
        self._rec_thread = threading.Thread(target=self._record, daemon=True,
                                            name="k2pi-live-recorder")
        self._rec_thread.start()

    def _record(self) -> None:
        try:
            self.recorder.run()
        except Exception as exc:  # noqa: BLE001
            self.error = self.error or f"recorder: {type(exc).__name__}: {exc}"

    def _finish_recorder(self, drain: bool) -> None:
        if self.recorder is not None and hasattr(self.recorder, "finish"):
            self.recording = self.recorder.finish(drain=drain)
            err = self.recording.get("error") or (
                f"recorder exit code {self.recording['exit_code']}"
                if self.recording.get("exit_code") not in (0, None) else None)
            if err:
                self.error = self.error or f"recorder: {err}"
            return
        if self.recorder is None or self._rec_thread is None:
            return
        if drain:
            # Let the recorder read its connection to the end (it may be behind).
            st = self.recorder.client.stats
            deadline = time.monotonic() + 10.0
            while (st.disconnects + st.idle_timeouts) < 1 and time.monotonic() < deadline and (
                    self._rec_thread.is_alive()):
                time.sleep(0.05)
            time.sleep(0.3)  # the last sensor lines
        self.recorder.stop()
        self._rec_thread.join(10.0)

    # -- the end
    def report(self) -> dict[str, Any]:
        ls = self.link.stats
        cs = self.link.client.stats
        run_s = ((self.last_t_s - self.first_t_s) if self.first_t_s is not None
                 and self.last_t_s is not None else 0.0)
        full, pred = self._full, self._pred
        rep: dict[str, Any] = {
            "stop_reason": self.stop_reason,
            "error": self.error,
            "wall_time_s": round(self.wall_s, 3),
            "revolutions_received": ls.received,
            "revolutions_processed": self.processed,
            "revolutions_skipped": ls.skipped,
            "revolutions_predicted": self.predicted,
            "skipped_indices": list(ls.skipped_indices),
            "skipped_reason": (
                f"processing fell behind: the backlog of {self.link.max_backlog} revolutions "
                "was full, the oldest waiting one lost its spectra and got a prediction-only "
                "step (odometer + compass)" if ls.skipped else None),
            "skipped_discarded": ls.discarded,
            "waiting_at_end": self.link.pending + self.link.pending_skipped,
            "max_waiting": ls.max_waiting,
            "pipeline_prediction_only": dict(sorted(self.pipeline_skips.items())),
            "partial_revolutions": cs.partial_revolutions,
            "lost_packets": int(cs.assembler.lost_packets),
            "link": cs.as_dict(),
            "sensor_messages": ls.sensor_messages,
            "sensor_dropped": ls.sensor_dropped,
            "latency": full["latency"].summary_ms(),
            "processing": full["process"].summary_ms(),
            "glue": full["glue"].merged(pred["glue"]).summary_ms(),
            "prediction_only_processing": pred["process"].summary_ms(),
            "prediction_only_latency": pred["latency"].summary_ms(),
            "figures_cover": "every revolution (histograms, percentiles to 0.5 %)",
            "pipeline_results_in_memory": len(self.slam.results),
            "step_log": (str(self.slam.step_log_path) if getattr(self.slam, "step_log_path", None)
                         else None),
            "landmark_frames": len(self.slam.frames),
            "run_time_covered_s": round(run_s, 3),
            "maps_written": self.maps_written,
            "maps_postponed": self.maps_postponed,
            "map_errors": self.map_errors,
            "map_writer": "forked child" if self.map_in_child and hasattr(os, "fork")
                          else "thread",
            "map_time_s": round(self.map_s, 3),
            "map_snapshot_time_s": round(self.snapshot_s, 3),
            "cpu_s": self.cpu_s,
            "t0_unix_s": self.link.t0_unix_s,
        }
        if self.recorder is not None and hasattr(self.recorder, "finish"):
            rep["recording"] = {"path": str(self.recorder.path), "process": self.recorder.pid,
                                "connected_before_start": self.recording_ready,
                                **self.recording}
        elif self.recorder is not None:
            rep["recording"] = {"path": str(self.recorder.writer.path), "process": None,
                                **self.recorder.stats.as_dict(),
                                "link": self.recorder.client.stats.as_dict()}
        return rep

    def _final_outputs(self) -> dict[str, Any]:
        from k2pi.cli.process import write_outputs

        live = self.report()
        gps = self._gps.read() if self._gps is not None else None
        self._gps = None
        try:
            write_outputs(self.slam, self.out, gps=gps, source="live", wall_s=self.wall_s,
                          error=self.error, extra={"live": live})
        except Exception as exc:  # noqa: BLE001 - the appended trajectory is still there
            live["error"] = live["error"] or f"outputs: {type(exc).__name__}: {exc}"
        return live


__all__ = ["DurationStats", "LiveSlam", "RevolutionLog", "SpectraRevolution", "to_range_axis"]
