"""Navtech Colossus protocol, sans-I/O: an encoder and a ``bytes -> messages`` parser.

No sockets here. :class:`ColossusParser` is fed whatever bytes arrive (any split) with
:meth:`~ColossusParser.feed` and hands back complete messages from
:meth:`~ColossusParser.messages`; it never raises on bad input, it counts what it drops and
why (:class:`ParserStats`) and resynchronises on the next signature. :func:`encode` turns a
message back into its frame. :class:`RevolutionAssembler` groups FFT azimuth messages into
revolutions. The socket client and server (``client.py``, ``server.py``) sit on top.

Wire format (``docs/link.md``; facts from Navtech's MIT SDK, tables in
``shared/spec/navtech-colossus.md``)::

    frame   = signature(16) version(u8 = 1) message_id(u8) payload_length(u32 BE) payload
    config  = azimuth_samples bin_size range_in_bins encoder_size rotation_speed packet_rate
              (u16 BE each) range_gain range_offset (float32 BE)  [protobuf bytes]
    fft     = fft_data_offset sweep_counter azimuth (u16 BE) ntp_seconds ntp_split (u32 LE!)
              then bins from fft_data_offset: u8 (id 30) or u16 little-endian (id 31)

Truncation detection: a frame is declared truncated when the signature of another frame
starts inside its declared extent (checked as the bytes arrive, so a truncated frame never
holds back the frames after it). A frame truncated by fewer than 16 bytes cannot be told from
a complete one until its successor's signature is seen straddling its end; the parser then
resynchronises on that signature (the successor is not lost) and counts the earlier frame in
``overlapped``: it was already delivered and its last bytes are not its own.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Union

import numpy as np

SIGNATURE = bytes([0x00, 0x01, 0x03, 0x03, 0x07, 0x07, 0x0F, 0x0F,
                   0x1F, 0x1F, 0x3F, 0x3F, 0x7F, 0x7F, 0xFE, 0xFE])
VERSION = 1
HEADER_SIZE = 22
#: Navtech's receiver rejects payload lengths at or above this (it also catches lengths that
#: are negative when read as int32).
MAX_PAYLOAD = 1_000_000
CONFIG_HEADER_SIZE = 20
FFT_HEADER_SIZE = 14
DEFAULT_PORT = 6317

_HEADER = struct.Struct(">16sBBI")
_HEADER_TAIL = struct.Struct(">BBI")  # version, id, length at offset 16
_CONFIG = struct.Struct(">HHHHHHff")
_FFT_BE = struct.Struct(">HHH")
_FFT_LE = struct.Struct("<II")
_FFT_FULL = struct.Struct(">16sBBIHHH")  # header + first 3 fft fields (ntp fields packed LE)
_SIG_LEN = len(SIGNATURE)


class MessageId(IntEnum):
    """Colossus message ids handled by k2pi (others are counted and ignored)."""

    KEEP_ALIVE = 1
    CONFIGURATION = 10
    CONFIGURATION_REQUEST = 20
    START_FFT_DATA = 21
    STOP_FFT_DATA = 22
    FFT_DATA = 30
    HIGH_PRECISION_FFT_DATA = 31
    HEALTH = 40


@dataclass(slots=True)
class KeepAlive:
    """id 1, radar → client, empty payload."""


@dataclass(slots=True)
class ConfigurationRequest:
    """id 20, client → radar, empty payload."""


@dataclass(slots=True)
class StartFftData:
    """id 21, client → radar, empty payload."""


@dataclass(slots=True)
class StopFftData:
    """id 22, client → radar, empty payload."""


@dataclass(slots=True)
class Health:
    """id 40, radar → client: a protobuf, kept as raw bytes (not decoded by k2pi)."""

    payload: bytes = b""


@dataclass(slots=True)
class Configuration:
    """id 10, radar → client: the geometry of the stream.

    Range convention (k2pi, written where defined): bin ``k`` is at
    ``range_offset_m + k * bin_size * 1e-4 * range_gain`` metres, ``bin_size`` being in units
    of 0.1 mm and ``range_gain`` a dimensionless correction (so a spacing that is not a whole
    number of 0.1 mm is carried exactly to float32 precision). ``rotation_speed_mhz`` is in
    millihertz. ``protobuf`` is the optional trailing protobuf, kept as raw bytes.
    """

    azimuth_samples: int
    bin_size: int
    range_in_bins: int
    encoder_size: int
    rotation_speed_mhz: int
    packet_rate: int
    range_gain: float
    range_offset_m: float
    protobuf: bytes = b""

    @property
    def bin_spacing_m(self) -> float:
        return self.bin_size * 1e-4 * self.range_gain

    @property
    def rotation_rate_hz(self) -> float:
        return self.rotation_speed_mhz * 1e-3

    def range_axis_m(self) -> np.ndarray:
        """float64 (range_in_bins,): the range of each bin, metres."""
        return self.range_offset_m + np.arange(self.range_in_bins) * self.bin_spacing_m

    def same_geometry(self, other: "Configuration | None") -> bool:
        return other is not None and self == other


@dataclass(slots=True)
class FftData:
    """id 30 (8-bit bins) or 31 (16-bit little-endian bins): one azimuth.

    ``azimuth`` is the encoder count (angle = azimuth · 2π / encoder_size, CCW from the vehicle
    x axis in k2pi); ``sweep_counter`` increments by one per azimuth message, wrapping at
    65536; ``ntp_seconds`` is UNIX seconds and ``ntp_split_seconds`` the sub-second part
    (nanoseconds in k2pi's server; configurable on the receiving side). ``bins`` are the raw
    bin bytes as on the wire.
    """

    sweep_counter: int
    azimuth: int
    ntp_seconds: int
    ntp_split_seconds: int
    bins: bytes
    bit_depth: int = 8

    @property
    def bins_array(self) -> np.ndarray:
        """uint8 or uint16 (bins,) view of the bin bytes."""
        return np.frombuffer(self.bins, dtype=np.uint8 if self.bit_depth == 8 else "<u2")

    @property
    def n_bins(self) -> int:
        return len(self.bins) if self.bit_depth == 8 else len(self.bins) // 2


Message = Union[KeepAlive, Configuration, ConfigurationRequest, StartFftData, StopFftData,
                FftData, Health]


# ----------------------------------------------------------------------------- encoding


def frame(message_id: int, payload: bytes = b"", *, version: int = VERSION) -> bytes:
    """A raw frame: header + payload (no validation of the payload; used for tests too)."""
    return _HEADER.pack(SIGNATURE, version, message_id, len(payload)) + payload


def encode_fft(sweep_counter: int, azimuth: int, ntp_seconds: int, ntp_split_seconds: int,
               bins: bytes, bit_depth: int = 8) -> bytes:
    """The frame of one FFT azimuth (fast path of :func:`encode`)."""
    mid = 30 if bit_depth == 8 else 31
    return (_FFT_FULL.pack(SIGNATURE, VERSION, mid, FFT_HEADER_SIZE + len(bins),
                           FFT_HEADER_SIZE, sweep_counter & 0xFFFF, azimuth & 0xFFFF)
            + _FFT_LE.pack(ntp_seconds & 0xFFFFFFFF, ntp_split_seconds & 0xFFFFFFFF) + bins)


def encode(message: Message) -> bytes:
    """The wire bytes of ``message``."""
    if isinstance(message, FftData):
        if message.bit_depth not in (8, 16):
            raise ValueError(f"FftData.bit_depth must be 8 or 16, got {message.bit_depth}")
        if message.bit_depth == 16 and len(message.bins) % 2:
            raise ValueError("16-bit FftData.bins must hold an even number of bytes")
        return encode_fft(message.sweep_counter, message.azimuth, message.ntp_seconds,
                          message.ntp_split_seconds, message.bins, message.bit_depth)
    if isinstance(message, KeepAlive):
        return frame(MessageId.KEEP_ALIVE)
    if isinstance(message, Configuration):
        c = message
        head = _CONFIG.pack(c.azimuth_samples, c.bin_size, c.range_in_bins, c.encoder_size,
                            c.rotation_speed_mhz, c.packet_rate, c.range_gain, c.range_offset_m)
        return frame(MessageId.CONFIGURATION, head + c.protobuf)
    if isinstance(message, ConfigurationRequest):
        return frame(MessageId.CONFIGURATION_REQUEST)
    if isinstance(message, StartFftData):
        return frame(MessageId.START_FFT_DATA)
    if isinstance(message, StopFftData):
        return frame(MessageId.STOP_FFT_DATA)
    if isinstance(message, Health):
        return frame(MessageId.HEALTH, message.payload)
    raise TypeError(f"cannot encode {type(message).__name__}")


# ----------------------------------------------------------------------------- parsing


@dataclass(slots=True)
class ParserStats:
    """What a :class:`ColossusParser` saw and dropped, by reason (event counts unless noted)."""

    bytes_in: int = 0
    messages: int = 0            # messages delivered
    garbage_bytes: int = 0       # bytes skipped looking for a signature (incl. rejected headers)
    resyncs: int = 0             # times the stream lost frame alignment (then searched)
    bad_version: int = 0         # signature found, version != 1
    bad_length: int = 0          # payload length >= MAX_PAYLOAD (includes negative_length)
    negative_length: int = 0     # ... of which negative when read as int32
    truncated: int = 0           # another frame's signature inside the declared frame
    overlapped: int = 0          # delivered frame whose tail was the next frame's signature
    malformed: int = 0           # payload too short / inconsistent for its message type
    unknown_id: int = 0          # well-formed frame with an id k2pi does not handle (ignored)
    wrong_bit_depth: int = 0     # 16-bit FFT data when 8-bit expected, or the reverse
    configuration_changes: int = 0  # a configuration differing from the previous one

    @property
    def dropped(self) -> int:
        """Frames or fragments dropped (unknown ids and garbage bytes not included)."""
        return (self.bad_version + self.bad_length + self.truncated + self.malformed
                + self.wrong_bit_depth)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def add(self, other: "ParserStats") -> None:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


class ColossusParser:
    """Incremental Colossus parser. ``feed(bytes)`` then ``messages()``; never raises on data.

    ``bit_depth``: 8 or 16 drops (and counts) FFT messages of the other depth; ``None``
    accepts both. ``max_payload`` is the length at or above which a header is rejected.
    ``configuration`` is the last configuration seen.
    """

    __slots__ = ("_buf", "_pos", "_scan", "_lookback", "_last_end", "_searching", "_out", "stats",
                 "bit_depth", "max_payload", "configuration")

    def __init__(self, *, bit_depth: int | None = None, max_payload: int = MAX_PAYLOAD):
        if bit_depth not in (None, 8, 16):
            raise ValueError(f"bit_depth must be 8, 16 or None, got {bit_depth!r}")
        self._buf = bytearray()
        self._pos = 0        # start of the unparsed bytes
        self._scan = 0       # inner-signature search resumes here (for the frame at _pos)
        self._lookback: int | None = None  # a resync may search from here (last frame's tail)
        self._last_end = 0   # end of the last delivered frame
        self._searching = False  # between a lost signature and the next one found
        self._out: list[Message] = []
        self.stats = ParserStats()
        self.bit_depth = bit_depth
        self.max_payload = max_payload
        self.configuration: Configuration | None = None

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        """Append received bytes and parse every complete frame they finish."""
        if not data:
            return
        self.stats.bytes_in += len(data)
        self._buf += data
        try:
            self._parse()
        except Exception:  # pragma: no cover - a bug; never let it escape the driver loop
            # Count it as malformed and drop everything buffered: the stream resyncs.
            self.stats.malformed += 1
            self._buf.clear()
            self._pos = self._scan = self._last_end = 0
            self._lookback = None

    def messages(self) -> list[Message]:
        """The messages completed since the last call, in stream order."""
        out = self._out
        self._out = []
        return out

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf) - self._pos

    def _parse(self) -> None:
        buf = self._buf
        n = len(buf)
        pos = self._pos
        stats = self.stats
        while pos < n:
            avail = n - pos
            if not (avail >= _SIG_LEN and buf.startswith(SIGNATURE, pos)):
                if avail < _SIG_LEN and SIGNATURE.startswith(buf[pos:n]):
                    break  # may be the start of the next signature: wait for more bytes
                # Resynchronise; a signature may start in the previous frame's last bytes.
                start = self._lookback if self._lookback is not None else pos
                if not self._searching:
                    self._searching = True
                    stats.resyncs += 1
                p = buf.find(SIGNATURE, start)
                if p < 0:
                    keep_from = max(start, n - (_SIG_LEN - 1))
                    while keep_from < n and not SIGNATURE.startswith(buf[keep_from:n]):
                        keep_from += 1
                    stats.garbage_bytes += max(0, keep_from - max(pos, self._last_end))
                    pos = keep_from
                    self._lookback = None
                    break
                stats.garbage_bytes += max(0, p - max(pos, self._last_end))
                pos = p
                self._scan = pos + 1
                avail = n - pos
            # At a signature.
            self._lookback = None
            self._searching = False
            if pos < self._last_end:
                stats.overlapped += 1
                self._last_end = pos
            if self._scan <= pos:
                self._scan = pos + 1
            if avail < HEADER_SIZE:
                inner = buf.find(SIGNATURE, self._scan, n)
                if inner > 0:
                    stats.truncated += 1
                    pos = inner
                    continue
                self._scan = max(pos + 1, n - _SIG_LEN + 1)
                break
            version, mid, length = _HEADER_TAIL.unpack_from(buf, pos + _SIG_LEN)
            if version != VERSION:
                stats.bad_version += 1
                pos += 1
                continue
            if length >= self.max_payload:
                stats.bad_length += 1
                if length >= 0x80000000:
                    stats.negative_length += 1
                pos += 1
                continue
            end = pos + HEADER_SIZE + length
            # Another signature inside the declared frame: this frame was truncated.
            inner = buf.find(SIGNATURE, self._scan, min(n, end))
            if inner > 0:
                stats.truncated += 1
                pos = inner
                continue
            if n < end:
                self._scan = max(pos + 1, n - _SIG_LEN + 1)
                break
            self._decode(mid, pos + HEADER_SIZE, end, buf, self._out, stats)
            self._lookback = max(end - (_SIG_LEN - 1), pos + 1)
            pos = end
            self._last_end = end
        # Compact, keeping the previous frame's tail while it may still hold a signature.
        cut = pos if self._lookback is None else min(pos, self._lookback)
        if cut > 0:
            del buf[:cut]
            pos -= cut
            self._scan -= cut
            self._last_end -= cut
            if self._lookback is not None:
                self._lookback -= cut
        self._pos = pos

    def _decode(self, mid: int, start: int, end: int, buf: bytearray, out: list,
                stats: ParserStats) -> None:
        length = end - start
        if mid == 30 or mid == 31:
            depth = 8 if mid == 30 else 16
            if self.bit_depth is not None and depth != self.bit_depth:
                stats.wrong_bit_depth += 1
                return
            if length < FFT_HEADER_SIZE:
                stats.malformed += 1
                return
            offset, sweep, az = _FFT_BE.unpack_from(buf, start)
            if offset < FFT_HEADER_SIZE or offset > length or (
                    depth == 16 and (length - offset) % 2):
                stats.malformed += 1
                return
            sec, split = _FFT_LE.unpack_from(buf, start + 6)
            out.append(FftData(sweep, az, sec, split, bytes(buf[start + offset:end]), depth))
            stats.messages += 1
            return
        if mid == 1:
            out.append(KeepAlive())
        elif mid == 10:
            if length < CONFIG_HEADER_SIZE:
                stats.malformed += 1
                return
            vals = _CONFIG.unpack_from(buf, start)
            cfg = Configuration(*vals, protobuf=bytes(buf[start + CONFIG_HEADER_SIZE:end]))
            if not (math.isfinite(cfg.range_gain) and math.isfinite(cfg.range_offset_m)):
                stats.malformed += 1
                return
            if self.configuration is not None and cfg != self.configuration:
                stats.configuration_changes += 1
            self.configuration = cfg
            out.append(cfg)
        elif mid == 20:
            out.append(ConfigurationRequest())
        elif mid == 21:
            out.append(StartFftData())
        elif mid == 22:
            out.append(StopFftData())
        elif mid == 40:
            out.append(Health(bytes(buf[start:end])))
        else:
            stats.unknown_id += 1
            return
        stats.messages += 1


def parse_all(data: bytes, **kwargs) -> tuple[list[Message], ParserStats]:
    """Parse a complete byte string (convenience for tests and tools)."""
    p = ColossusParser(**kwargs)
    p.feed(data)
    return p.messages(), p.stats


# ----------------------------------------------------------------------------- revolutions


@dataclass(slots=True)
class RadarRevolution:
    """One revolution of FFT azimuths as received.

    ``azimuth`` uint16 encoder counts, ``azimuth_rad`` float64 (count · 2π / encoder_size,
    CCW from the vehicle x axis), ``sweep_counter`` uint16, ``t_unix_s`` float64 (ntp seconds +
    split / split_units_per_s), ``bins`` uint8 or uint16 (azimuths, range_in_bins) raw counts.
    ``lost_packets``: messages missing according to sweep-counter jumps inside this revolution
    (and between the previous message and its first). ``partial``: it did not start at an
    azimuth wrap (first revolution of a connection, or after a configuration change).
    """

    index: int
    configuration: Configuration
    azimuth: np.ndarray
    azimuth_rad: np.ndarray
    sweep_counter: np.ndarray
    t_unix_s: np.ndarray
    bins: np.ndarray
    lost_packets: int = 0
    partial: bool = False

    def __len__(self) -> int:
        return int(self.azimuth.shape[0])


@dataclass(slots=True)
class AssemblerStats:
    azimuths: int = 0
    revolutions: int = 0
    lost_packets: int = 0         # from sweep-counter jumps
    duplicate_packets: int = 0    # sweep counter repeated (message dropped)
    bin_count_mismatch: int = 0   # a message whose bin count differs from the configuration
    discarded_azimuths: int = 0   # azimuths of a partial revolution thrown away on reset

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class RevolutionAssembler:
    """Groups :class:`FftData` into :class:`RadarRevolution`, sans-I/O.

    A revolution ends at its last azimuth slot (encoder count within half a slot of
    ``encoder_size − encoder_size / azimuth_samples``), or failing that when the encoder count
    decreases (the wrap). A sweep-counter step other
    than +1 (mod 65536) counts the missing messages as lost. ``split_units_per_s`` scales
    ``ntp_split_seconds`` (1e9: nanoseconds).
    """

    def __init__(self, configuration: Configuration, *, split_units_per_s: float = 1e9):
        self.configuration = configuration
        self.split_units_per_s = float(split_units_per_s)
        self.stats = AssemblerStats()
        self._index = 0
        self._last_sweep: int | None = None
        self._partial = True
        self._geometry()
        self._reset_rows()

    def _reset_rows(self) -> None:
        self._az: list[int] = []
        self._sweep: list[int] = []
        self._sec: list[int] = []
        self._split: list[int] = []
        self._bins: list[bytes] = []
        self._lost = 0
        self._depth = 8

    def reset(self, configuration: Configuration | None = None) -> None:
        """Throw away the partial revolution (counted), e.g. on reconnect or new geometry."""
        self.stats.discarded_azimuths += len(self._az)
        self._reset_rows()
        self._last_sweep = None
        self._partial = True
        if configuration is not None:
            self.configuration = configuration
            self._geometry()

    def _geometry(self) -> None:
        cfg = self.configuration
        self._n_bins = cfg.range_in_bins
        n, enc = cfg.azimuth_samples, cfg.encoder_size
        # An encoder count at or past this is the last azimuth slot (within half a slot).
        self._last_slot = enc * (n - 1.5) / n if n and enc else math.inf
        self._first_slot = enc / n if n else 0.0

    def push(self, msg: FftData) -> RadarRevolution | None:
        """Add one azimuth; returns the revolution it completed, if any."""
        depth = msg.bit_depth
        if len(msg.bins) != self._n_bins * (1 if depth == 8 else 2) or (
                self._az and depth != self._depth):
            self.stats.bin_count_mismatch += 1
            return None
        done = None
        az = self._az
        a = msg.azimuth
        sweep = msg.sweep_counter
        if az and a < az[-1]:
            done = self._finish()
            az = self._az
        last = self._last_sweep
        if last is not None:
            step = (sweep - last) & 0xFFFF
            if step != 1:
                if step == 0:
                    self.stats.duplicate_packets += 1
                    return done
                self._lost += step - 1
                self.stats.lost_packets += step - 1
        self._last_sweep = sweep
        if not az:
            self._depth = depth
            if self._partial and a < self._first_slot:
                self._partial = False  # the first azimuth of a revolution: it is whole
        az.append(a)
        self._sweep.append(sweep)
        self._sec.append(msg.ntp_seconds)
        self._split.append(msg.ntp_split_seconds)
        self._bins.append(msg.bins)
        self.stats.azimuths += 1
        if done is None and a >= self._last_slot:
            # The last azimuth slot of a revolution: complete now rather than at the wrap.
            done = self._finish()
        return done

    def flush(self) -> RadarRevolution | None:
        """The revolution in progress, if any (marked partial: it has not wrapped)."""
        if not self._az:
            return None
        self._partial = True
        rev = self._finish()
        rev.partial = True
        return rev

    def _finish(self) -> RadarRevolution:
        cfg = self.configuration
        dtype = np.uint8 if self._depth == 8 else np.dtype("<u2")
        n = len(self._az)
        bins = np.frombuffer(b"".join(self._bins), dtype=dtype).reshape(n, cfg.range_in_bins)
        az = np.array(self._az, dtype=np.uint16)
        enc = cfg.encoder_size if cfg.encoder_size > 0 else 65536
        t = np.array(self._sec, dtype=np.float64) + np.array(self._split, dtype=np.float64) / (
            self.split_units_per_s)
        rev = RadarRevolution(
            index=self._index, configuration=cfg, azimuth=az,
            azimuth_rad=az.astype(np.float64) * (2.0 * math.pi / enc),
            sweep_counter=np.array(self._sweep, dtype=np.uint16), t_unix_s=t, bins=bins,
            lost_packets=self._lost, partial=self._partial)
        self._index += 1
        self.stats.revolutions += 1
        self._partial = False
        self._reset_rows()
        return rev


__all__ = [
    "SIGNATURE", "VERSION", "HEADER_SIZE", "MAX_PAYLOAD", "DEFAULT_PORT", "MessageId",
    "KeepAlive", "Configuration", "ConfigurationRequest", "StartFftData", "StopFftData",
    "FftData", "Health", "Message", "encode", "encode_fft", "frame", "ColossusParser",
    "ParserStats", "parse_all", "RadarRevolution", "RevolutionAssembler", "AssemblerStats",
]
