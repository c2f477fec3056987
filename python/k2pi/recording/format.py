"""The k2pi recording format, version 1: topics, schemas and message layouts.

Everything here is documented for people in ``docs/recording.md``; this module is the one
place the code defines it. A recording is an MCAP file whose channels are:

==========================  ===================  ======================  =================
topic                       schema name          message encoding        rate
==========================  ===================  ======================  =================
``/radar/config``           ``k2pi.RadarConfig``  ``json``                at start (+ changes)
``/radar/beat_frame``       ``k2pi.BeatFrame``    ``k2pi-binary-v1``      one per azimuth
``/radar/range_spectrum``   ``k2pi.RangeSpectrum`` ``k2pi-binary-v1``     one per azimuth
``/vehicle/odometer``       ``k2pi.Odometer``     ``json``                odometer rate
``/vehicle/compass``        ``k2pi.Compass``      ``json``                compass rate
``/vehicle/gps``            ``k2pi.Gps``          ``json``                1 Hz
``/truth/pose``             ``k2pi.GroundTruth``  ``json``                truth rate (simulator)
``/truth/radar_pose``       ``k2pi.PoseArray``    ``k2pi-binary-v1``      one per revolution
==========================  ===================  ======================  =================

Binary layouts are little-endian, packed (no padding), and end with a CRC-32 (zlib / IEEE
802.3, the polynomial MCAP uses) of every byte before it, so that a damaged frame is detected
and skipped even inside a chunk whose own CRC failed.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from k2pi.errors import RecordingError

FORMAT_VERSION = 1
PROFILE = "k2pi"
BINARY_ENCODING = "k2pi-binary-v1"
JSON_ENCODING = "json"
RUN_METADATA_NAME = "k2pi.run"

TOPIC_CONFIG = "/radar/config"
TOPIC_BEAT_FRAME = "/radar/beat_frame"
TOPIC_RANGE_SPECTRUM = "/radar/range_spectrum"
TOPIC_ODOMETER = "/vehicle/odometer"
TOPIC_COMPASS = "/vehicle/compass"
TOPIC_GPS = "/vehicle/gps"
TOPIC_TRUTH = "/truth/pose"
TOPIC_RADAR_POSE = "/truth/radar_pose"

# Structured dtypes of the sensor streams (same field names as the simulator's Revolution).
ODOMETER_DTYPE = np.dtype([("t_s", "f8"), ("distance_m", "f8")])
COMPASS_DTYPE = np.dtype([("t_s", "f8"), ("heading_rad", "f8")])
GPS_DTYPE = np.dtype([("t_s", "f8"), ("x_m", "f8"), ("y_m", "f8")])
TRUTH_DTYPE = np.dtype([("t_s", "f8"), ("x_m", "f8"), ("y_m", "f8"), ("yaw_rad", "f8")])

# --- binary layouts -------------------------------------------------------------------------

BEAT_MAGIC = b"K2BF"
SPECTRUM_MAGIC = b"K2RS"
POSE_MAGIC = b"K2PA"
LAYOUT_VERSION = 1

# magic, version, header_size, revolution, azimuth_index, sample_type, ramps, samples_per_ramp,
# reserved, t_s, encoder_angle_rad
BEAT_HEADER = struct.Struct("<4sHHIHBBIIdd")
# magic, version, header_size, revolution, azimuth_index, bin_type, reserved, bins, reserved,
# t_s, azimuth_rad, range_first_m, range_step_m, db_per_count, db_offset
SPECTRUM_HEADER = struct.Struct("<4sHHIHBBIIdddddd")
# magic, version, header_size, revolution, count
POSE_HEADER = struct.Struct("<4sHHII")
CRC = struct.Struct("<I")

# sample_type codes of a beat frame and their numpy dtypes (little-endian).
SAMPLE_TYPES: dict[int, np.dtype] = {
    1: np.dtype("<i2"),  # real int16 ADC counts
    2: np.dtype("<f4"),  # real float32
    3: np.dtype("<c8"),  # complex IQ, float32 real then imaginary
}
# bin_type codes of a range spectrum.
BIN_TYPES: dict[int, np.dtype] = {1: np.dtype("u1"), 2: np.dtype("<u2"), 3: np.dtype("<f4")}


def _code_of(dtype: np.dtype, table: dict[int, np.dtype]) -> int | None:
    for code, dt in table.items():
        if np.dtype(dtype).newbyteorder("<") == dt:
            return code
    return None


def _layout_doc(name: str, header: struct.Struct, fields: list[str], payload: str) -> bytes:
    """The schema data of a binary channel: a JSON description of the layout."""
    return json.dumps(
        {
            "name": name,
            "layout_version": LAYOUT_VERSION,
            "byte_order": "little",
            "header_struct": header.format,
            "header_size": header.size,
            "header_fields": fields,
            "payload": payload,
            "trailer": "uint32 CRC-32 (zlib) of all preceding bytes of the message",
            "spec": "docs/recording.md",
        },
        indent=1,
    ).encode()


BEAT_FIELDS = [
    "magic 'K2BF'", "layout_version u16 = 1", "header_size u16 = 40", "revolution u32",
    "azimuth_index u16 (index within the revolution)",
    "sample_type u8 (1 int16, 2 float32, 3 complex64)", "ramps u8 (2: up then down)",
    "samples_per_ramp u32", "reserved u32 = 0", "t_s f64 (up-ramp start, s since run start)",
    "encoder_angle_rad f64 (CCW from vehicle x axis)",
]
SPECTRUM_FIELDS = [
    "magic 'K2RS'", "layout_version u16 = 1", "header_size u16 = 72", "revolution u32",
    "azimuth_index u16", "bin_type u8 (1 uint8, 2 uint16, 3 float32)", "reserved u8 = 0",
    "bins u32", "reserved u32 = 0", "t_s f64", "azimuth_rad f64 (CCW from vehicle x axis)",
    "range_first_m f64 (range of bin 0)", "range_step_m f64 (bin k at first + k*step)",
    "db_per_count f64", "db_offset f64 (power_db = db_offset + db_per_count * value)",
]
POSE_FIELDS = [
    "magic 'K2PA'", "layout_version u16 = 1", "header_size u16 = 16", "revolution u32",
    "count u32 (rows)",
]


def _json_schema(title: str, props: dict[str, str], required: list[str] | None = None) -> bytes:
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": {k: {"type": "number", "description": d} for k, d in props.items()},
        "required": required if required is not None else list(props),
    }
    return json.dumps(schema, indent=1).encode()


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    schema_data: bytes = field(repr=False)


CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec(
        TOPIC_CONFIG, "k2pi.RadarConfig", "jsonschema", JSON_ENCODING,
        json.dumps({
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": "k2pi.RadarConfig",
            "type": "object",
            "properties": {
                "t_s": {"type": "number", "description": "s since run start"},
                "config": {"type": "object",
                           "description": "RadarConfig.to_dict(): every key of k2pi dump-config"},
            },
            "required": ["t_s", "config"],
        }, indent=1).encode(),
    ),
    ChannelSpec(TOPIC_BEAT_FRAME, "k2pi.BeatFrame", BINARY_ENCODING, BINARY_ENCODING,
                _layout_doc("k2pi.BeatFrame", BEAT_HEADER, BEAT_FIELDS,
                            "ramps x samples_per_ramp samples of sample_type, ramp-major")),
    ChannelSpec(TOPIC_RANGE_SPECTRUM, "k2pi.RangeSpectrum", BINARY_ENCODING, BINARY_ENCODING,
                _layout_doc("k2pi.RangeSpectrum", SPECTRUM_HEADER, SPECTRUM_FIELDS,
                            "bins values of bin_type")),
    ChannelSpec(TOPIC_ODOMETER, "k2pi.Odometer", "jsonschema", JSON_ENCODING,
                _json_schema("k2pi.Odometer", {
                    "t_s": "s since run start",
                    "distance_m": "distance travelled since the previous odometer message"})),
    ChannelSpec(TOPIC_COMPASS, "k2pi.Compass", "jsonschema", JSON_ENCODING,
                _json_schema("k2pi.Compass", {
                    "t_s": "s since run start",
                    "heading_rad": "heading clockwise from north (yaw = pi/2 - heading)"})),
    ChannelSpec(TOPIC_GPS, "k2pi.Gps", "jsonschema", JSON_ENCODING,
                _json_schema("k2pi.Gps", {
                    "t_s": "s since run start",
                    "x_m": "east in the world frame", "y_m": "north in the world frame"})),
    ChannelSpec(TOPIC_TRUTH, "k2pi.GroundTruth", "jsonschema", JSON_ENCODING,
                _json_schema("k2pi.GroundTruth", {
                    "t_s": "s since run start", "x_m": "east", "y_m": "north",
                    "yaw_rad": "world_from_vehicle yaw, CCW from +x (east)"})),
    ChannelSpec(TOPIC_RADAR_POSE, "k2pi.PoseArray", BINARY_ENCODING, BINARY_ENCODING,
                _layout_doc("k2pi.PoseArray", POSE_HEADER, POSE_FIELDS,
                            "count rows of (t_s f64, x_m f64, y_m f64, yaw_rad f64): the true "
                            "world_from_vehicle pose at each azimuth time of the revolution")),
)
CHANNEL_BY_TOPIC = {c.topic: c for c in CHANNELS}
CHANNEL_BY_SCHEMA = {c.schema_name: c for c in CHANNELS}

# --- typed messages -------------------------------------------------------------------------


@dataclass(frozen=True)
class BeatFrame:
    """Beat samples of one azimuth: ``samples`` (2, N) [ramp 0 up, 1 down]."""

    t_s: float
    encoder_angle_rad: float
    revolution: int
    azimuth_index: int
    samples: np.ndarray


@dataclass(frozen=True)
class RangeSpectrum:
    """One azimuth's range spectrum; ``power_db`` float32 (bins,) at ``range_m``."""

    t_s: float
    azimuth_rad: float
    revolution: int
    azimuth_index: int
    values: np.ndarray
    range_first_m: float
    range_step_m: float
    db_per_count: float
    db_offset: float

    @property
    def range_m(self) -> np.ndarray:
        return self.range_first_m + self.range_step_m * np.arange(self.values.size)

    @property
    def power_db(self) -> np.ndarray:
        if self.values.dtype.kind == "f":
            return self.values.astype(np.float32)
        return (self.db_offset + self.db_per_count * self.values.astype(np.float64)).astype(
            np.float32
        )


@dataclass(frozen=True)
class ConfigMessage:
    t_s: float
    config: Any  # RadarConfig


@dataclass(frozen=True)
class Odometer:
    t_s: float
    distance_m: float


@dataclass(frozen=True)
class Compass:
    t_s: float
    heading_rad: float


@dataclass(frozen=True)
class Gps:
    t_s: float
    x_m: float
    y_m: float


@dataclass(frozen=True)
class GroundTruth:
    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float


@dataclass(frozen=True)
class RadarPoses:
    """True world_from_vehicle poses at each azimuth time of one revolution (simulator only)."""

    revolution: int
    rows: np.ndarray  # float64 (count, 4): t_s, x_m, y_m, yaw_rad


@dataclass(frozen=True)
class UnknownMessage:
    """A message on a channel this version does not know (kept, not decoded)."""

    topic: str
    schema_name: str
    data: bytes


# --- encoders -------------------------------------------------------------------------------


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise RecordingError(f"{name} must be finite, got {value!r}")
    return v


def _with_crc(body: bytes) -> bytes:
    return body + CRC.pack(zlib.crc32(body))


def encode_beat_frame(
    t_s: float, encoder_angle_rad: float, revolution: int, azimuth_index: int,
    samples: np.ndarray,
) -> bytes:
    if not isinstance(samples, np.ndarray):
        raise TypeError(f"samples must be a numpy array, got {type(samples).__name__}")
    code = _code_of(samples.dtype, SAMPLE_TYPES)
    if code is None:
        raise TypeError(f"samples must be int16, float32 or complex64, got {samples.dtype}")
    if samples.ndim != 2 or samples.shape[0] != 2 or samples.shape[1] == 0:
        raise RecordingError(f"samples must have shape (2, samples_per_ramp), got {samples.shape}")
    if code != 1 and not np.all(np.isfinite(samples)):
        raise RecordingError("samples contain NaN or inf")
    if not (0 <= revolution < 2**32) or not (0 <= azimuth_index < 2**16):
        raise RecordingError(
            f"revolution {revolution} / azimuth_index {azimuth_index} out of range"
        )
    header = BEAT_HEADER.pack(
        BEAT_MAGIC, LAYOUT_VERSION, BEAT_HEADER.size, revolution, azimuth_index, code, 2,
        samples.shape[1], 0, _finite("t_s", t_s), _finite("encoder_angle_rad", encoder_angle_rad),
    )
    payload = np.ascontiguousarray(samples, dtype=SAMPLE_TYPES[code]).tobytes()
    return _with_crc(header + payload)


def encode_range_spectrum(
    t_s: float, azimuth_rad: float, revolution: int, azimuth_index: int, values: np.ndarray,
    range_first_m: float, range_step_m: float, db_per_count: float = 1.0, db_offset: float = 0.0,
) -> bytes:
    if not isinstance(values, np.ndarray):
        raise TypeError(f"values must be a numpy array, got {type(values).__name__}")
    code = _code_of(values.dtype, BIN_TYPES)
    if code is None:
        raise TypeError(f"values must be uint8, uint16 or float32, got {values.dtype}")
    if values.ndim != 1 or values.size == 0:
        raise RecordingError(f"values must have shape (bins,), got {values.shape}")
    if code == 3:
        if not np.all(np.isfinite(values)):
            raise RecordingError("spectrum values contain NaN or inf")
        if db_per_count != 1.0 or db_offset != 0.0:
            raise RecordingError("float32 spectra are in dB already: db_per_count=1, db_offset=0")
    if not range_step_m > 0:
        raise RecordingError(f"range_step_m must be > 0, got {range_step_m}")
    header = SPECTRUM_HEADER.pack(
        SPECTRUM_MAGIC, LAYOUT_VERSION, SPECTRUM_HEADER.size, revolution, azimuth_index, code, 0,
        values.size, 0, _finite("t_s", t_s), _finite("azimuth_rad", azimuth_rad),
        _finite("range_first_m", range_first_m), _finite("range_step_m", range_step_m),
        _finite("db_per_count", db_per_count), _finite("db_offset", db_offset),
    )
    return _with_crc(header + np.ascontiguousarray(values, dtype=BIN_TYPES[code]).tobytes())


def encode_radar_poses(revolution: int, rows: np.ndarray) -> bytes:
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.shape[1] != 4 or rows.dtype != np.float64:
        raise RecordingError(f"radar poses must be float64 (count, 4), got {rows.dtype} {rows.shape}")
    if not np.all(np.isfinite(rows)):
        raise RecordingError("radar poses contain NaN or inf")
    header = POSE_HEADER.pack(POSE_MAGIC, LAYOUT_VERSION, POSE_HEADER.size, revolution, rows.shape[0])
    return _with_crc(header + np.ascontiguousarray(rows, dtype="<f8").tobytes())


def encode_json(obj: dict[str, Any]) -> bytes:
    for k, v in obj.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise RecordingError(f"{k} must be finite, got {v!r}")
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# --- decoders (raise RecordingError on anything malformed) -----------------------------------


def _check_crc(data: bytes, what: str) -> bytes:
    if len(data) < CRC.size:
        raise RecordingError(f"{what}: {len(data)} bytes is shorter than its CRC")
    body = data[: -CRC.size]
    (crc,) = CRC.unpack_from(data, len(data) - CRC.size)
    actual = zlib.crc32(body)
    if crc != actual:
        raise RecordingError(f"{what}: CRC mismatch (stored {crc:#010x}, computed {actual:#010x})")
    return body


def decode_beat_frame(data: bytes) -> BeatFrame:
    body = _check_crc(data, "beat frame")
    if len(body) < BEAT_HEADER.size:
        raise RecordingError(f"beat frame: {len(body)} bytes is shorter than its header")
    (magic, version, hsize, rev, az, stype, ramps, n, _r, t_s, enc) = BEAT_HEADER.unpack_from(body)
    if magic != BEAT_MAGIC or version != LAYOUT_VERSION:
        raise RecordingError(f"beat frame: bad magic {magic!r} or layout version {version}")
    dt = SAMPLE_TYPES.get(stype)
    if dt is None:
        raise RecordingError(f"beat frame: unknown sample_type {stype}")
    if hsize < BEAT_HEADER.size or len(body) != hsize + ramps * n * dt.itemsize or ramps != 2:
        raise RecordingError(
            f"beat frame: {len(body)} bytes does not match header ({ramps} ramps x {n} {dt})"
        )
    samples = np.frombuffer(body, dtype=dt, offset=hsize).reshape(ramps, n)
    return BeatFrame(t_s, enc, rev, az, samples)


def decode_range_spectrum(data: bytes) -> RangeSpectrum:
    body = _check_crc(data, "range spectrum")
    if len(body) < SPECTRUM_HEADER.size:
        raise RecordingError(f"range spectrum: {len(body)} bytes is shorter than its header")
    (magic, version, hsize, rev, az, btype, _r0, bins, _r1, t_s, azr, r0, dr, scale, off) = (
        SPECTRUM_HEADER.unpack_from(body)
    )
    if magic != SPECTRUM_MAGIC or version != LAYOUT_VERSION:
        raise RecordingError(f"range spectrum: bad magic {magic!r} or layout version {version}")
    dt = BIN_TYPES.get(btype)
    if dt is None:
        raise RecordingError(f"range spectrum: unknown bin_type {btype}")
    if hsize < SPECTRUM_HEADER.size or len(body) != hsize + bins * dt.itemsize:
        raise RecordingError(f"range spectrum: {len(body)} bytes does not match {bins} {dt} bins")
    values = np.frombuffer(body, dtype=dt, offset=hsize)
    return RangeSpectrum(t_s, azr, rev, az, values, r0, dr, scale, off)


def decode_radar_poses(data: bytes) -> RadarPoses:
    body = _check_crc(data, "radar poses")
    if len(body) < POSE_HEADER.size:
        raise RecordingError("radar poses: shorter than its header")
    magic, version, hsize, rev, count = POSE_HEADER.unpack_from(body)
    if magic != POSE_MAGIC or version != LAYOUT_VERSION:
        raise RecordingError(f"radar poses: bad magic {magic!r} or layout version {version}")
    if hsize < POSE_HEADER.size or len(body) != hsize + count * 32:
        raise RecordingError(f"radar poses: {len(body)} bytes does not match {count} rows")
    rows = np.frombuffer(body, dtype="<f8", offset=hsize).reshape(count, 4)
    return RadarPoses(rev, rows)


def decode_json(data: bytes, what: str, fields: tuple[str, ...]) -> dict[str, Any]:
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RecordingError(f"{what}: not valid JSON ({exc})") from exc
    if not isinstance(obj, dict):
        raise RecordingError(f"{what}: expected a JSON object")
    for f in fields:
        v = obj.get(f)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise RecordingError(f"{what}: field {f!r} must be a finite number, got {v!r}")
    return obj


def decode_config(data: bytes) -> ConfigMessage:
    from k2pi._core import RadarConfig

    obj = decode_json(data, "radar config", ("t_s",))
    cfg = obj.get("config")
    if not isinstance(cfg, dict):
        raise RecordingError("radar config: field 'config' must be an object")
    try:
        config = RadarConfig(**cfg)
    except (ValueError, TypeError) as exc:
        raise RecordingError(f"radar config: {exc}") from exc
    return ConfigMessage(float(obj["t_s"]), config)


def _json_decoder(cls: type, what: str, fields: tuple[str, ...]):
    def decode(data: bytes):
        obj = decode_json(data, what, fields)
        return cls(*(float(obj[f]) for f in fields))

    return decode


DECODERS = {
    "k2pi.RadarConfig": decode_config,
    "k2pi.BeatFrame": decode_beat_frame,
    "k2pi.RangeSpectrum": decode_range_spectrum,
    "k2pi.PoseArray": decode_radar_poses,
    "k2pi.Odometer": _json_decoder(Odometer, "odometer", ("t_s", "distance_m")),
    "k2pi.Compass": _json_decoder(Compass, "compass", ("t_s", "heading_rad")),
    "k2pi.Gps": _json_decoder(Gps, "gps", ("t_s", "x_m", "y_m")),
    "k2pi.GroundTruth": _json_decoder(GroundTruth, "ground truth", ("t_s", "x_m", "y_m", "yaw_rad")),
}
# Messages whose integrity can be checked on their own (binary layouts carry a CRC).
SELF_CHECKED = frozenset({"k2pi.BeatFrame", "k2pi.RangeSpectrum", "k2pi.PoseArray"})
