"""Reading k2pi recordings back, robust to truncation and corruption.

The reader walks the MCAP data section sequentially (it never needs the summary, which a
crashed writer did not write) over a read-only memory map:

* a file cut short anywhere is read up to its last complete chunk; the cut is reported;
* a chunk whose CRC fails is *salvaged*: the binary frames inside it carry their own CRC and
  those that pass are kept, the rest (and the JSON messages, which cannot be checked) are
  reported and skipped;
* a record whose framing is broken (bad opcode, length past the end of the file) is
  reported, and the reader resynchronises on the next chunk whose CRC holds;
* a message that does not decode is reported and skipped.

Nothing before a fault is ever lost. Problems are collected in :attr:`Recording.problems`
(one pass of the file: each full iteration starts a fresh list).
"""

from __future__ import annotations

import math
import mmap
import struct
import zlib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from k2pi.errors import RecordingError
from k2pi.recording import format as fmt

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 7, 9, 12, 15
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")


class _Malformed(Exception):
    """Internal: a record whose inner structure does not hold together."""


class _Cur:
    """Bounds-checked little-endian reader over a bytes-like object."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: Any, pos: int = 0, end: int | None = None) -> None:
        self.buf, self.pos, self.end = buf, pos, len(buf) if end is None else end

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise _Malformed(f"field of {n} bytes runs past the end of its record")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return bytes(out)

    def u16(self) -> int:
        return _U16.unpack(self.take(2))[0]

    def u32(self) -> int:
        return _U32.unpack(self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _Malformed(f"string is not UTF-8: {exc}") from exc

    def str_map(self) -> dict[str, str]:
        stop = self.pos + self.u32()
        if stop > self.end:
            raise _Malformed("map runs past the end of its record")
        out = {}
        while self.pos < stop:
            k = self.string()
            out[k] = self.string()
        return out


@dataclass(frozen=True)
class RecordingProblem:
    """One thing wrong in a recording: where (byte offset), what kind, and what was lost."""

    offset: int
    kind: str  # truncated | corrupt-chunk | corrupt-record | corrupt-message | unknown-channel
    detail: str

    def __str__(self) -> str:
        return f"byte {self.offset}: {self.kind}: {self.detail}"


@dataclass(frozen=True)
class Entry:
    """One message read back: its topic, MCAP log time and decoded (typed) value."""

    topic: str
    log_time_ns: int
    message: Any


@dataclass
class RecordedRevolution:
    """One revolution read from a recording: the simulator's ``Revolution`` fields, plus more.

    Same fields and shapes as ``k2pi.Simulator``'s Revolution (``index``, ``t_s``,
    ``encoder_angle_rad``, ``beats`` (az, 2, N), ``true_pose`` (az, 3), ``odometer``,
    ``compass``, ``gps``, ``truth``), so downstream code accepts either. Extra:
    ``azimuth_index`` (az,) int (a corrupt frame that was skipped leaves a gap here),
    ``config`` (the RadarConfig in effect), and the range spectra when the recording holds
    them (``spectra`` float32 power dB (az_s, bins), ``spectrum_t_s``, ``spectrum_azimuth_rad``,
    ``spectrum_azimuth_index``, ``range_axis_m``; otherwise None). ``true_pose`` is NaN where
    the recording has no ground truth (a real drive).
    """

    index: int
    t_s: np.ndarray
    encoder_angle_rad: np.ndarray
    beats: np.ndarray
    true_pose: np.ndarray
    odometer: np.ndarray
    compass: np.ndarray
    gps: np.ndarray
    truth: np.ndarray
    azimuth_index: np.ndarray
    config: Any
    spectra: np.ndarray | None = None
    spectrum_t_s: np.ndarray | None = None
    spectrum_azimuth_rad: np.ndarray | None = None
    spectrum_azimuth_index: np.ndarray | None = None
    range_axis_m: np.ndarray | None = None


@dataclass
class RecordingSummary:
    """What one full pass of a recording found."""

    path: Path
    size_bytes: int
    complete: bool  # the footer was reached: the writer finished cleanly
    chunks: int
    messages_by_topic: dict[str, int]
    problems: list[RecordingProblem] = field(default_factory=list)

    @property
    def messages(self) -> int:
        return sum(self.messages_by_topic.values())


class Recording:
    """A k2pi recording (MCAP, docs/recording.md) opened for reading.

    >>> rec = Recording("run.mcap")                 # doctest: +SKIP
    >>> for rev in rec.revolutions(): ...           # doctest: +SKIP

    Raises :class:`~k2pi.RecordingError` naming the file if it is missing, not MCAP, or an
    MCAP file without k2pi channels.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            with open(self.path, "rb") as f:
                head = f.read(len(MAGIC))
                self._size = f.seek(0, 2)
        except OSError as exc:
            raise RecordingError(f"cannot open recording {self.path}: {exc}") from exc
        if len(head) < len(MAGIC):
            raise RecordingError(
                f"{self.path} is not an MCAP recording ({self._size} bytes, no MCAP magic)")
        if head != MAGIC:
            raise RecordingError(f"{self.path} is not an MCAP recording (bad magic bytes)")
        self._schemas: dict[int, tuple[str, str]] = {}  # id -> (name, encoding)
        self._channels: dict[int, tuple[str, str]] = {}  # id -> (topic, schema name)
        self.metadata: dict[str, dict[str, str]] = {}
        self.problems: list[RecordingProblem] = []
        self.complete = False
        self._config: Any = None
        self._attachments: list[tuple[str, str, bytes]] | None = None
        self.chunks_read = 0
        # Read the beginning: schemas, channels, metadata and the first chunk.
        for _ in self._walk(topics=(fmt.TOPIC_CONFIG,), stop_after_first_chunk=True):
            pass
        if self._channels and not any(
            name in fmt.CHANNEL_BY_SCHEMA for _t, name in self._channels.values()
        ):
            raise RecordingError(
                f"{self.path} is an MCAP file but not a k2pi recording (no k2pi.* schemas)")

    @classmethod
    def open(cls, path: str | Path) -> Recording:
        return cls(path)

    # --- plumbing ---------------------------------------------------------------------------

    def close(self) -> None:
        """Nothing to release: each pass opens the file and closes it when it ends."""

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _problem(self, offset: int, kind: str, detail: str) -> None:
        self.problems.append(RecordingProblem(offset, kind, detail))

    @property
    def run_metadata(self) -> dict[str, str]:
        """The ``k2pi.run`` metadata record (scenario, seed, time origin, ...)."""
        return dict(self.metadata.get(fmt.RUN_METADATA_NAME, {}))

    @property
    def time_origin_unix_ns(self) -> int:
        try:
            return int(self.run_metadata.get("time_origin_unix_ns", "0"))
        except ValueError:
            return 0

    @property
    def config(self) -> Any:
        """The RadarConfig of the recording (its first ``/radar/config`` message)."""
        if self._config is None:
            for e in self.messages(topics=(fmt.TOPIC_CONFIG,)):
                self._config = e.message.config
                break
        if self._config is None:
            raise RecordingError(f"{self.path} holds no readable /radar/config message")
        return self._config

    def _chunk_ok(self, mm: Any, size: int, pos: int) -> bool:
        """Whether a well-formed chunk whose CRC holds starts at ``pos`` (for resync)."""
        if pos + 9 > size or mm[pos] != OP_CHUNK:
            return False
        (length,) = _U64.unpack_from(mm, pos + 1)
        if length < 40 or pos + 9 + length > size:
            return False
        try:
            parsed = self._parse_chunk(mm, pos + 9, pos + 9 + length)
        except _Malformed:
            return False
        return parsed[2] and crc_stored_nonzero(mm, pos)

    def _parse_chunk(self, mm: Any, start: int, end: int) -> tuple[bytes | None, str, bool, int]:
        """(uncompressed records or None, compression, crc_ok, file offset of the records)."""
        c = _Cur(mm, start, end)
        c.u64(), c.u64()
        usize = c.u64()
        crc = c.u32()
        compression = c.string()
        data_len = c.u64()
        if c.pos + data_len != end:
            raise _Malformed(f"chunk records length {data_len} disagrees with the record length")
        data_at = c.pos
        raw = c.take(data_len)
        if compression == "":
            data = raw
        elif compression == "zstd":
            import zstandard

            try:
                data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
            except zstandard.ZstdError:
                return None, compression, False, data_at
        elif compression == "lz4":
            import lz4.frame

            try:
                data = lz4.frame.decompress(raw)
            except RuntimeError:
                return None, compression, False, data_at
        else:
            raise _Malformed(f"unknown chunk compression {compression!r}")
        if len(data) != usize:
            return (data if compression == "" else None), compression, False, data_at
        return data, compression, crc == 0 or zlib.crc32(data) == crc, data_at

    def _resync(self, mm: Any, size: int, pos: int) -> int | None:
        """The offset of the next chunk after ``pos`` that is intact, or None."""
        q = pos + 1
        while True:
            q = mm.find(b"\x06", q)
            if q < 0:
                return None
            if self._chunk_ok(mm, size, q):
                return q
            q += 1

    def _schema_channel(self, op: int, c: _Cur) -> None:
        if op == OP_SCHEMA:
            sid = c.u16()
            name = c.string()
            enc = c.string()
            c.take(c.u32())
            if c.pos != c.end:
                raise _Malformed("schema record has bytes left over")
            self._schemas[sid] = (name, enc)
        else:
            cid = c.u16()
            sid = c.u16()
            topic = c.string()
            c.string()
            c.str_map()
            if c.pos != c.end:
                raise _Malformed("channel record has bytes left over")
            name = self._schemas.get(sid, ("", ""))[0]
            self._channels[cid] = (topic, name)

    def _messages_in(self, buf: bytes, base: int, exact: bool, salvage: bool,
                     topics: frozenset[str] | None, counts: dict[str, int]) -> Iterator[Entry]:
        """Decode the records of a chunk (``salvage``: its CRC failed, trust only CRC'd frames).

        Problems are reported at ``base`` + the offset in ``buf`` when ``exact`` (uncompressed
        chunk: a file offset), else at ``base`` (the compressed chunk's offset)."""
        c = _Cur(buf)
        dropped = 0
        while c.pos < c.end:
            at = c.pos if exact else 0
            try:
                if c.end - c.pos < 9:
                    raise _Malformed("record header cut short")
                op, length = _REC.unpack_from(buf, c.pos)
                c.pos += 9
                body = _Cur(buf, c.pos, c.pos + length)
                if body.end > c.end:
                    raise _Malformed(f"record length {length} runs past the end of the chunk")
                c.pos = body.end
                if op in (OP_SCHEMA, OP_CHANNEL):
                    if not salvage:
                        self._schema_channel(op, body)
                    continue
                if op != OP_MESSAGE:
                    continue
                cid, _seq, log_ns, _pub = _MSG.unpack(body.take(_MSG.size))
                data = body.take(body.end - body.pos)
            except (_Malformed, struct.error) as exc:
                self._problem(base + at, "corrupt-chunk",
                              f"records from here to the end of the chunk lost ({exc})")
                dropped += 1
                break
            entry = self._decode(cid, log_ns, data, base + at, salvage, topics)
            if entry is None:
                if salvage:
                    dropped += 1
                continue
            if entry is not _SKIP:
                counts[entry.topic] = counts.get(entry.topic, 0) + 1
                yield entry
        if salvage and dropped:
            self._problem(base, "corrupt-chunk", f"{dropped} unverifiable or damaged messages "
                          "skipped in a chunk whose CRC failed")

    def _decode(self, cid: int, log_ns: int, data: bytes, offset: int, salvage: bool,
                topics: frozenset[str] | None) -> Entry | None | object:
        ch = self._channels.get(cid)
        if ch is None:
            if not salvage:
                self._problem(offset, "unknown-channel", f"message on undeclared channel {cid}")
            return None
        topic, schema = ch
        if salvage and schema not in fmt.SELF_CHECKED:
            return None
        if topics is not None and topic not in topics:
            return _SKIP
        decoder = fmt.DECODERS.get(schema)
        if decoder is None:
            return Entry(topic, log_ns, fmt.UnknownMessage(topic, schema, data))
        try:
            msg = decoder(data)
            if salvage:
                # The record header is outside the frame's CRC: derive log time from t_s.
                t = msg.rows[0, 0] if isinstance(msg, fmt.RadarPoses) and len(msg.rows) else (
                    getattr(msg, "t_s", 0.0))
                log_ns = self.time_origin_unix_ns + round(float(t) * 1e9)
            return Entry(topic, log_ns, msg)
        except RecordingError as exc:
            self._problem(offset, "corrupt-message", f"{topic} message skipped: {exc}")
            return None

    def _walk(self, topics: Iterable[str] | None = None, stop_after_first_chunk: bool = False,
              counts: dict[str, int] | None = None) -> Iterator[Entry]:
        """Every decodable message in file order (see the module doc for fault handling)."""
        topic_set = None if topics is None else frozenset(topics)
        counts = {} if counts is None else counts
        self.problems = []
        self.complete = False
        self.chunks_read = 0
        try:
            f = open(self.path, "rb")  # noqa: SIM115 (closed below, also if abandoned)
        except OSError as exc:
            raise RecordingError(f"cannot open recording {self.path}: {exc}") from exc
        with f:
            size = f.seek(0, 2)
            if size < len(MAGIC):
                raise RecordingError(f"{self.path} shrank to {size} bytes while being read")
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            try:
                yield from self._walk_map(mm, size, topic_set, stop_after_first_chunk, counts)
            finally:
                mm.close()

    def _walk_map(self, mm: Any, size: int, topic_set: frozenset[str] | None,
                  stop_after_first_chunk: bool, counts: dict[str, int]) -> Iterator[Entry]:
        self._size = size
        pos = len(MAGIC)
        in_summary = False
        while True:
            if pos >= size:
                if not stop_after_first_chunk:
                    self._problem(pos, "truncated", "file ends without a footer (the writer did "
                                  "not finish); everything up to here was read")
                return
            if size - pos < 9:
                self._problem(pos, "truncated", f"file cut short: last {size - pos} bytes (a "
                              "partial record) lost")
                return
            op, length = _REC.unpack_from(mm, pos)
            end = pos + 9 + length
            bad = None
            if not (1 <= op <= 0x0F or op >= 0x80):
                bad = f"invalid record opcode {op:#04x}"
            elif end > size:
                bad = f"record of {length} bytes runs past the end of the file"
            if bad is None and op == OP_FOOTER:
                if length != 20:
                    bad = f"footer of {length} bytes (expected 20)"
                else:
                    self.complete = True
                    return
            elif bad is None and in_summary:
                pass  # summary records repeat what the data section held: not needed
            elif bad is None and op >= 0x80:
                self._problem(pos, "unknown-record", f"private record opcode {op:#04x} of "
                              f"{length} bytes skipped")
            elif bad is None:
                try:
                    yield from self._data_record(mm, pos, op, length, end, topic_set, counts)
                    if op == OP_DATA_END:
                        in_summary = True
                    elif op == OP_CHUNK and stop_after_first_chunk:
                        return
                except (_Malformed, struct.error) as exc:
                    bad = f"malformed record (opcode {op:#04x}): {exc}"
            if bad is not None:
                nxt = self._resync(mm, size, pos)
                if nxt is None:
                    kind = "truncated" if end > size and op in range(1, 16) else "corrupt-record"
                    self._problem(pos, kind, f"{bad}; the remaining {size - pos} bytes hold no "
                                  "intact chunk and are lost")
                    return
                self._problem(pos, "corrupt-record", f"{bad}; skipped {nxt - pos} bytes to the "
                              f"next intact chunk at byte {nxt}")
                pos = nxt
                continue
            pos = end

    def _data_record(self, mm: Any, pos: int, op: int, length: int, end: int,
                     topic_set: frozenset[str] | None, counts: dict[str, int]) -> Iterator[Entry]:
        """Handle one data-section record; raise _Malformed unless it holds together exactly
        (a damaged opcode must not make a chunk pass silently for another record type)."""
        c = _Cur(mm, pos + 9, end)
        if op == OP_HEADER:
            c.string(), c.string()
        elif op in (OP_SCHEMA, OP_CHANNEL):
            self._schema_channel(op, c)
        elif op == OP_METADATA:
            name = c.string()
            meta = c.str_map()
            if c.pos == end:
                self.metadata[name] = meta
        elif op == OP_ATTACHMENT:
            c.u64(), c.u64()
            name, media = c.string(), c.string()
            data = c.take(c.u64())
            c.u32()  # crc of the attachment
            if c.pos == end and self._attachments is not None:
                self._attachments.append((name, media, data))
        elif op == OP_MESSAGE:
            cid, _s, log_ns, _p = _MSG.unpack(c.take(_MSG.size))
            entry = self._decode(cid, log_ns, c.take(end - c.pos), pos, False, topic_set)
            if isinstance(entry, Entry):
                counts[entry.topic] = counts.get(entry.topic, 0) + 1
                yield entry
        elif op == OP_CHUNK:
            data, comp, crc_ok, data_at = self._parse_chunk(mm, pos + 9, end)
            self.chunks_read += 1
            if data is None:
                self._problem(pos, "corrupt-chunk", f"{comp} chunk of {length} bytes does not "
                              "decompress; its messages are lost")
            else:
                if not crc_ok:
                    self._problem(pos, "corrupt-chunk", "chunk CRC mismatch; keeping only the "
                                  "frames whose own CRC holds")
                exact = comp == ""  # then problem offsets are file offsets
                yield from self._messages_in(data, data_at if exact else pos, exact,
                                             not crc_ok, topic_set, counts)
            c.pos = end
        elif op == OP_MESSAGE_INDEX:
            c.u16()
            n = c.u32()
            if n % 16:
                raise _Malformed(f"message index of {n} bytes is not whole entries")
            c.take(n)
        elif op == OP_DATA_END:
            c.u32()
        else:
            raise _Malformed(f"record opcode {op:#04x} does not belong in the data section")
        if c.pos != end:
            raise _Malformed(f"{end - c.pos} bytes left over at the end of the record")

    # --- public reading ---------------------------------------------------------------------

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Entry]:
        """Every message (optionally only on ``topics``), decoded, in file order."""
        return self._walk(topics)

    def __iter__(self) -> Iterator[Entry]:
        return self._walk()

    def summary(self) -> RecordingSummary:
        """Read the whole file once and say what is in it and what is wrong with it."""
        counts: dict[str, int] = {}
        for _ in self._walk(counts=counts):
            pass
        return RecordingSummary(self.path, self._size, self.complete, self.chunks_read,
                                counts, list(self.problems))

    def _structured(self, topic: str, dtype: np.dtype) -> np.ndarray:
        names = dtype.names or ()
        rows = [tuple(getattr(e.message, n) for n in names) for e in self.messages((topic,))]
        return np.array(rows, dtype=dtype)

    def odometer(self) -> np.ndarray:
        """Structured (t_s, distance_m): distance increments since the previous message."""
        return self._structured(fmt.TOPIC_ODOMETER, fmt.ODOMETER_DTYPE)

    def compass(self) -> np.ndarray:
        """Structured (t_s, heading_rad), heading clockwise from north."""
        return self._structured(fmt.TOPIC_COMPASS, fmt.COMPASS_DTYPE)

    def gps(self) -> np.ndarray:
        """Structured (t_s, x_m, y_m) in the world frame (x east, y north)."""
        return self._structured(fmt.TOPIC_GPS, fmt.GPS_DTYPE)

    def truth(self) -> np.ndarray:
        """Structured (t_s, x_m, y_m, yaw_rad): the true world_from_vehicle poses."""
        return self._structured(fmt.TOPIC_TRUTH, fmt.TRUTH_DTYPE)

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """(name, media type, data) of every attachment (e.g. the simulated scene)."""
        self._attachments = []
        try:
            for _ in self._walk(topics=()):
                pass
            return list(self._attachments)
        finally:
            self._attachments = None

    def revolutions(self, lag_s: float = 0.5) -> Iterator[RecordedRevolution]:
        """One :class:`RecordedRevolution` at a time, streamed (one or two in memory).

        A revolution is the run of beat frames (or spectra) with one revolution index. Sensor
        messages go to the revolution whose time span holds them: from the end of the
        previous revolution to the first azimuth of the next (the first revolution also takes
        those before it, the last those after it, so none is lost). A revolution is handed out
        once messages ``lag_s`` past its end have been read, which absorbs live recorders
        writing sensor messages slightly late.
        """
        return _assemble(self, lag_s)

    def revolution(self, index: int) -> RecordedRevolution:
        """The revolution with this index, as arrays (reads the file up to it)."""
        for rev in self.revolutions():
            if rev.index == index:
                return rev
        raise RecordingError(f"{self.path} has no revolution {index}")


_SKIP = object()


def crc_stored_nonzero(mm: Any, pos: int) -> bool:
    """A resync candidate must carry a CRC (8 + 8 + 8 bytes into the chunk body)."""
    return _U32.unpack_from(mm, pos + 9 + 24)[0] != 0


class _Builder:
    def __init__(self, index: int, t0: float, config: Any) -> None:
        self.index, self.t0, self.config = index, t0, config
        self.end_t = math.inf
        self.frames: list[fmt.BeatFrame] = []
        self.spectra: list[fmt.RangeSpectrum] = []
        self.poses: list[np.ndarray] = []


def _take(buf: deque, end_t: float, dtype: np.dtype) -> np.ndarray:
    rows = []
    while buf and buf[0][0] < end_t:
        rows.append(buf.popleft())
    return np.array(rows, dtype=dtype)


def _assemble(rec: Recording, lag_s: float) -> Iterator[RecordedRevolution]:
    sensors: dict[str, deque] = {k: deque() for k in ("odometer", "compass", "gps", "truth")}
    truth_hist: deque = deque()  # recent truth rows for interpolating true poses
    current: _Builder | None = None
    closed: deque[_Builder] = deque()
    latest = -math.inf
    config = None

    def emit(b: _Builder) -> RecordedRevolution:
        odo = _take(sensors["odometer"], b.end_t, fmt.ODOMETER_DTYPE)
        com = _take(sensors["compass"], b.end_t, fmt.COMPASS_DTYPE)
        gps = _take(sensors["gps"], b.end_t, fmt.GPS_DTYPE)
        tru = _take(sensors["truth"], b.end_t, fmt.TRUTH_DTYPE)
        cfg = b.config
        n_samples = cfg.samples_per_ramp if cfg is not None else 0
        if b.spectra:
            size = b.spectra[0].values.size
            keep = [s for s in b.spectra if s.values.size == size]
            if len(keep) != len(b.spectra):
                rec._problem(-1, "corrupt-message", f"revolution {b.index}: "
                             f"{len(b.spectra) - len(keep)} range spectra unlike its first "
                             f"({size} bins) skipped")
                b.spectra = keep
        if b.frames:
            shape, dtype = b.frames[0].samples.shape, b.frames[0].samples.dtype
            keep = [f for f in b.frames if f.samples.shape == shape and f.samples.dtype == dtype]
            if len(keep) != len(b.frames):
                rec._problem(-1, "corrupt-message", f"revolution {b.index}: "
                             f"{len(b.frames) - len(keep)} beat frames unlike its first "
                             f"({shape[1]} {dtype} samples per ramp) skipped")
                b.frames = keep
            t_s = np.array([f.t_s for f in b.frames])
            enc = np.array([f.encoder_angle_rad for f in b.frames])
            azi = np.array([f.azimuth_index for f in b.frames], dtype=np.int64)
            beats = np.stack([f.samples for f in b.frames])
        else:
            t_s = np.array([s.t_s for s in b.spectra])
            enc = np.array([s.azimuth_rad for s in b.spectra])
            azi = np.array([s.azimuth_index for s in b.spectra], dtype=np.int64)
            beats = np.zeros((0, 2, n_samples), dtype=np.int16)
        pose = _true_pose(t_s, b.poses, truth_hist)
        out = RecordedRevolution(b.index, t_s, enc, beats, pose, odo, com, gps, tru, azi, cfg)
        if b.spectra:
            out.spectra = np.stack([s.power_db for s in b.spectra])
            out.spectrum_t_s = np.array([s.t_s for s in b.spectra])
            out.spectrum_azimuth_rad = np.array([s.azimuth_rad for s in b.spectra])
            out.spectrum_azimuth_index = np.array(
                [s.azimuth_index for s in b.spectra], dtype=np.int64)
            out.range_axis_m = b.spectra[0].range_m
        return out

    for e in rec.messages():
        m = e.message
        if isinstance(m, (fmt.BeatFrame, fmt.RangeSpectrum)):
            if current is None or m.revolution != current.index:
                if current is not None:
                    current.end_t = m.t_s
                    closed.append(current)
                current = _Builder(m.revolution, m.t_s, config)
            (current.frames if isinstance(m, fmt.BeatFrame) else current.spectra).append(m)
            t = m.t_s
        elif isinstance(m, fmt.Odometer):
            sensors["odometer"].append((m.t_s, m.distance_m))
            t = m.t_s
        elif isinstance(m, fmt.Compass):
            sensors["compass"].append((m.t_s, m.heading_rad))
            t = m.t_s
        elif isinstance(m, fmt.Gps):
            sensors["gps"].append((m.t_s, m.x_m, m.y_m))
            t = m.t_s
        elif isinstance(m, fmt.GroundTruth):
            row = (m.t_s, m.x_m, m.y_m, m.yaw_rad)
            sensors["truth"].append(row)
            truth_hist.append(row)
            while len(truth_hist) > 2 and truth_hist[1][0] < latest - 5.0:
                truth_hist.popleft()
            t = m.t_s
        elif isinstance(m, fmt.RadarPoses):
            target = current if current is not None and current.index == m.revolution else next(
                (b for b in closed if b.index == m.revolution), None)
            if target is not None:
                target.poses.append(m.rows)
            continue
        elif isinstance(m, fmt.ConfigMessage):
            config = m.config
            if current is not None and current.config is None:
                current.config = config
            continue
        else:
            continue
        latest = max(latest, t)
        while closed and latest >= closed[0].end_t + lag_s:
            yield emit(closed.popleft())
    if current is not None:
        closed.append(current)
    while closed:
        yield emit(closed.popleft())


def _true_pose(t_s: np.ndarray, pose_rows: list[np.ndarray], truth_hist: deque) -> np.ndarray:
    """World_from_vehicle (az, 3) at each azimuth time: exact from /truth/radar_pose, else
    interpolated from /truth/pose (yaw unwrapped), else NaN (no ground truth)."""
    out = np.full((t_s.size, 3), np.nan)
    if pose_rows:
        rows = np.concatenate(pose_rows)
        order = np.argsort(rows[:, 0], kind="stable")
        rows = rows[order]
        idx = np.clip(np.searchsorted(rows[:, 0], t_s), 0, len(rows) - 1)
        hit = rows[idx, 0] == t_s
        out[hit] = rows[idx[hit], 1:]
        if hit.all():
            return out
    if len(truth_hist) >= 2:
        tr = np.array(truth_hist)
        yaw = np.unwrap(tr[:, 3])
        inside = (t_s >= tr[0, 0]) & (t_s <= tr[-1, 0]) & np.isnan(out[:, 0])
        tt = t_s[inside]
        out[inside, 0] = np.interp(tt, tr[:, 0], tr[:, 1])
        out[inside, 1] = np.interp(tt, tr[:, 0], tr[:, 2])
        out[inside, 2] = (np.interp(tt, tr[:, 0], yaw) + np.pi) % (2 * np.pi) - np.pi
    return out
