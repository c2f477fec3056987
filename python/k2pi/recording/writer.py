"""Streamed writer of k2pi recordings (MCAP; format in docs/recording.md).

Nothing of a run is kept in memory beyond the chunk being filled: a chunk is closed, written
and flushed to the operating system when it holds ``chunk_size_bytes`` of messages, when it
spans ``chunk_span_s`` of message time, or when ``flush_interval_s`` of wall-clock time has
passed since it was opened — whichever comes first. A writer killed at any moment (SIGKILL,
power kept) therefore leaves a file readable up to its last flushed chunk: at most about one
flush interval of data is lost. A live writer whose input may pause passes
``background_flush=True`` (a thread then flushes a waiting chunk on time even when no message
arrives) or calls :meth:`RecordingWriter.flush_if_due` from its own loop. The writer is
thread-safe. ``flush_interval_s=None`` turns the wall-clock rule off: chunk boundaries then
depend on the data only, so a simulated recording is byte-for-byte reproducible.

Schema and channel records are written once before any chunk (outside chunks) as well as in
the first chunk and the summary, so that losing any one chunk never makes later ones
undecodable.
"""

from __future__ import annotations

import io
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from k2pi.errors import RecordingError
from k2pi.recording import format as fmt


def _field(obj: Any, name: str) -> Any:
    try:
        return getattr(obj, name)
    except AttributeError:
        raise RecordingError(f"revolution has no attribute {name!r}") from None


class RecordingWriter:
    """Write a k2pi recording to ``path``, streamed (use as a context manager).

    ``config`` is the RadarConfig in effect (written on ``/radar/config`` at t_s = 0).
    ``metadata`` (str -> str) is stored in the ``k2pi.run`` metadata record with the format
    version, source and ``time_origin_unix_ns``: MCAP log times are
    ``time_origin_unix_ns + round(t_s * 1e9)`` (0 for simulated runs, so that a simulated
    recording is byte-for-byte deterministic).
    """

    def __init__(
        self,
        path: str | Path,
        config: Any,
        *,
        metadata: dict[str, str] | None = None,
        source: str = "simulator",
        time_origin_unix_ns: int = 0,
        compression: str = "none",
        chunk_size_bytes: int = 1 << 20,
        chunk_span_s: float = 1.0,
        flush_interval_s: float | None = 0.5,
        fsync: bool = False,
        background_flush: bool = False,
    ) -> None:
        from mcap.records import Channel, Schema
        from mcap.data_stream import RecordBuilder
        from mcap.writer import CompressionType, Writer

        if not callable(getattr(config, "to_dict", None)):
            raise TypeError(f"config must be a RadarConfig, got {type(config).__name__}")
        comp = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                "lz4": CompressionType.LZ4}.get(compression)
        if comp is None:
            raise RecordingError(f"compression must be 'none', 'zstd' or 'lz4', got {compression!r}")
        if chunk_size_bytes < 1024:
            raise RecordingError(f"chunk_size_bytes must be >= 1024, got {chunk_size_bytes}")
        if not chunk_span_s > 0 or (flush_interval_s is not None and not flush_interval_s > 0):
            raise RecordingError("chunk_span_s and flush_interval_s must be > 0")
        if background_flush and flush_interval_s is None:
            raise RecordingError("background_flush needs a flush_interval_s")
        self.path = Path(path)
        try:
            self._file = open(self.path, "wb", buffering=0)  # noqa: SIM115 (raw: one buffer)
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.path}: {exc}") from exc
        self._stream = io.BufferedWriter(self._file, buffer_size=1 << 16)
        self._writer = Writer(self._stream, chunk_size=1 << 62, compression=comp)
        self._origin_ns = int(time_origin_unix_ns)
        self._chunk_size = int(chunk_size_bytes)
        self._chunk_span_ns = int(chunk_span_s * 1e9)
        self._flush_interval_s = math.inf if flush_interval_s is None else float(flush_interval_s)
        self._lock = threading.RLock()
        self._fsync = fsync
        self._pending_bytes = 0
        self._chunk_first_ns: int | None = None
        self._chunk_opened = time.monotonic()
        self._closed = False
        self.messages_written = 0
        self.chunks_written = 0
        self.messages_by_topic: dict[str, int] = {}

        self._writer.start(profile=fmt.PROFILE, library=f"k2pi {_version()}")
        # Schemas and channels first, outside any chunk (see module doc), then registered
        # with the mcap writer (which repeats them in the first chunk and in the summary).
        builder = RecordBuilder()
        self._channel_ids: dict[str, int] = {}
        for i, spec in enumerate(fmt.CHANNELS, start=1):
            Schema(id=i, name=spec.schema_name, encoding=spec.schema_encoding,
                   data=spec.schema_data).write(builder)
            Channel(id=i, topic=spec.topic, message_encoding=spec.message_encoding,
                    schema_id=i, metadata={}).write(builder)
        self._stream.write(builder.end())
        for i, spec in enumerate(fmt.CHANNELS, start=1):
            sid = self._writer.register_schema(spec.schema_name, spec.schema_encoding,
                                               spec.schema_data)
            cid = self._writer.register_channel(spec.topic, spec.message_encoding, sid)
            if sid != i or cid != i:  # pragma: no cover - the mcap writer numbers from 1
                raise RecordingError("mcap writer numbered schemas/channels unexpectedly")
            self._channel_ids[spec.topic] = cid
        meta = {
            "format_version": str(fmt.FORMAT_VERSION),
            "source": source,
            "time_origin_unix_ns": str(self._origin_ns),
            "k2pi_version": _version(),
        }
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self._writer.add_metadata(fmt.RUN_METADATA_NAME, meta)
        self.write_config(0.0, config)
        self.flush()
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if background_flush:
            self._flusher = threading.Thread(target=self._flush_loop, name="k2pi-recording-flush",
                                             daemon=True)
            self._flusher.start()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self._flush_interval_s / 4):
            self.flush_if_due()

    # --- low level --------------------------------------------------------------------------

    def _log_ns(self, t_s: float) -> int:
        ns = self._origin_ns + round(t_s * 1e9)
        if ns < 0:
            raise RecordingError(f"t_s {t_s} is before the time origin")
        return ns

    def write_raw(self, topic: str, t_s: float, data: bytes) -> None:
        """Append an already-encoded message on a k2pi topic."""
        with self._lock:
            self._write_raw(topic, t_s, data)

    def _write_raw(self, topic: str, t_s: float, data: bytes) -> None:
        if self._closed:
            raise RecordingError(f"recording {self.path} is closed")
        cid = self._channel_ids.get(topic)
        if cid is None:
            raise RecordingError(f"unknown topic {topic!r}; known: {sorted(self._channel_ids)}")
        log_ns = self._log_ns(t_s)
        seq = self.messages_by_topic.get(topic, 0)
        self._writer.add_message(cid, log_ns, data, log_ns, sequence=seq & 0xFFFFFFFF)
        self.messages_by_topic[topic] = seq + 1
        self.messages_written += 1
        self._pending_bytes += len(data) + 31
        if self._chunk_first_ns is None:
            self._chunk_first_ns = log_ns
            self._chunk_opened = time.monotonic()
        if (
            self._pending_bytes >= self._chunk_size
            or log_ns - self._chunk_first_ns >= self._chunk_span_ns
        ):
            self.flush()
        else:
            self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush the chunk in progress if it has been open ``flush_interval_s`` or longer."""
        with self._lock:
            if (self._pending_bytes
                    and time.monotonic() - self._chunk_opened >= self._flush_interval_s):
                self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything written so far to the OS."""
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        if self._closed:
            return
        if self._pending_bytes:
            self.chunks_written += 1
        self._writer.flush()
        self._stream.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._pending_bytes = 0
        self._chunk_first_ns = None
        self._chunk_opened = time.monotonic()

    # --- typed messages ---------------------------------------------------------------------

    def write_config(self, t_s: float, config: Any) -> None:
        try:
            cfg = config.to_dict()
        except AttributeError:
            raise TypeError(f"config must be a RadarConfig, got {type(config).__name__}") from None
        self.write_raw(fmt.TOPIC_CONFIG, t_s, fmt.encode_json({"t_s": float(t_s), "config": cfg}))

    def write_beat_frame(self, t_s: float, encoder_angle_rad: float, samples: np.ndarray,
                         revolution: int, azimuth_index: int) -> None:
        self.write_raw(fmt.TOPIC_BEAT_FRAME, t_s, fmt.encode_beat_frame(
            t_s, encoder_angle_rad, int(revolution), int(azimuth_index), samples))

    def write_range_spectrum(self, t_s: float, azimuth_rad: float, values: np.ndarray,
                             revolution: int, azimuth_index: int, range_first_m: float,
                             range_step_m: float, db_per_count: float = 1.0,
                             db_offset: float = 0.0) -> None:
        self.write_raw(fmt.TOPIC_RANGE_SPECTRUM, t_s, fmt.encode_range_spectrum(
            t_s, azimuth_rad, int(revolution), int(azimuth_index), values, range_first_m,
            range_step_m, db_per_count, db_offset))

    def write_odometer(self, t_s: float, distance_m: float) -> None:
        self.write_raw(fmt.TOPIC_ODOMETER, t_s, fmt.encode_json(
            {"t_s": float(t_s), "distance_m": float(distance_m)}))

    def write_compass(self, t_s: float, heading_rad: float) -> None:
        self.write_raw(fmt.TOPIC_COMPASS, t_s, fmt.encode_json(
            {"t_s": float(t_s), "heading_rad": float(heading_rad)}))

    def write_gps(self, t_s: float, x_m: float, y_m: float) -> None:
        self.write_raw(fmt.TOPIC_GPS, t_s, fmt.encode_json(
            {"t_s": float(t_s), "x_m": float(x_m), "y_m": float(y_m)}))

    def write_truth(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.write_raw(fmt.TOPIC_TRUTH, t_s, fmt.encode_json(
            {"t_s": float(t_s), "x_m": float(x_m), "y_m": float(y_m), "yaw_rad": float(yaw_rad)}))

    def write_radar_poses(self, revolution: int, t_s: np.ndarray, poses: np.ndarray) -> None:
        """True world_from_vehicle pose (az, 3) at each azimuth time ``t_s`` (az,)."""
        t = np.asarray(t_s, dtype=np.float64)
        p = np.asarray(poses, dtype=np.float64)
        if t.ndim != 1 or p.shape != (t.size, 3):
            raise RecordingError(f"poses must be (az, 3) with t_s (az,), got {p.shape}, {t.shape}")
        if t.size == 0:
            return
        rows = np.column_stack([t, p])
        self.write_raw(fmt.TOPIC_RADAR_POSE, float(t[0]), fmt.encode_radar_poses(int(revolution), rows))

    def write_revolution(self, rev: Any) -> None:
        """Write a simulator ``Revolution`` (or anything with its attributes), in time order.

        Beat frames, odometer, compass, GPS and truth messages are merged by ``t_s`` (beat
        frames first on ties); the per-azimuth true poses go on ``/truth/radar_pose``.
        """
        index = int(_field(rev, "index"))
        t_s = np.asarray(_field(rev, "t_s"), dtype=np.float64)
        enc = np.asarray(_field(rev, "encoder_angle_rad"), dtype=np.float64)
        beats = _field(rev, "beats")
        if not isinstance(beats, np.ndarray) or beats.ndim != 3 or beats.shape[1] != 2:
            raise RecordingError(
                f"revolution {index}: beats must be an (az, 2, samples) array, "
                f"got {getattr(beats, 'shape', type(beats).__name__)}")
        az = beats.shape[0]
        if t_s.shape != (az,) or enc.shape != (az,):
            raise RecordingError(
                f"revolution {index}: t_s {t_s.shape} and encoder_angle_rad {enc.shape} "
                f"must be ({az},) like beats")
        events: list[tuple[float, int, int, Any]] = []
        for i in range(az):
            events.append((float(t_s[i]), 0, i, ("beat", i)))
        order = 1
        for name in ("odometer", "compass", "gps", "truth"):
            arr = getattr(rev, name, None)
            if arr is None:
                continue
            for j, row in enumerate(arr):
                events.append((float(row["t_s"]), order, j, (name, row)))
            order += 1
        events.sort(key=lambda e: (e[0], e[1], e[2]))
        for t, _o, _j, (kind, payload) in events:
            if kind == "beat":
                i = payload
                self.write_beat_frame(t, float(enc[i]), beats[i], index, i)
            elif kind == "odometer":
                self.write_odometer(t, payload["distance_m"])
            elif kind == "compass":
                self.write_compass(t, payload["heading_rad"])
            elif kind == "gps":
                self.write_gps(t, payload["x_m"], payload["y_m"])
            else:
                self.write_truth(t, payload["x_m"], payload["y_m"], payload["yaw_rad"])
        true_pose = getattr(rev, "true_pose", None)
        if true_pose is not None:
            self.write_radar_poses(index, t_s, true_pose)

    def add_attachment(self, name: str, media_type: str, data: bytes, t_s: float = 0.0) -> None:
        """Store a file (e.g. the scene's points as ``.npy``) in the recording."""
        with self._lock:
            self.flush()
            ns = self._log_ns(t_s)
            self._writer.add_attachment(ns, ns, name, media_type, data)
            self._stream.flush()

    # --- end --------------------------------------------------------------------------------

    @property
    def bytes_written(self) -> int:
        return self._final_size if self._closed else self._stream.tell()

    def close(self) -> None:
        """Write the summary and footer (an index for seeking readers) and close the file."""
        if self._flusher is not None:
            self._stop.set()
            self._flusher.join()
            self._flusher = None
        with self._lock:
            self._close()

    def _close(self) -> None:
        if self._closed:
            return
        self.flush()
        self._writer.finish()
        self._stream.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._final_size = self._stream.tell()
        self._closed = True
        self._stream.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _version() -> str:
    try:
        from k2pi import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"
