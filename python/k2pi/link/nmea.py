"""NMEA 0183 sentences for the vehicle sensors: HDT/HDG heading, GGA/RMC position, VTG speed.

Encoding and parsing, with the checksum (XOR of every character between ``$`` and ``*``, two
upper-case hex digits) and an optional NMEA 4 tag block ``\\c:<unix time ms>*hh\\`` in front of
the sentence, which k2pi uses to carry the measurement time (``c:`` in milliseconds; a value
below 1e11 is read as seconds). Angles are degrees on the wire, as NMEA writes them
(headings clockwise from north; convert to yaw once: yaw = π/2 − heading); speeds are knots
and km/h on the wire, metres per second in the dataclasses.

:class:`NmeaStreamParser` takes bytes in any split and never raises: bad checksums, malformed
and unknown sentences are counted and skipped. :class:`LocalTangentPlane` maps the simulator's
metric (x east, y north) positions to latitude/longitude around a datum and back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Union

from k2pi.errors import InvalidInputError

KNOT_MPS = 1852.0 / 3600.0
MAX_LINE = 256  # NMEA allows 82 characters; tag blocks and slack included


def checksum(body: str) -> str:
    """Two-digit hex XOR of the characters of ``body`` (between ``$``/``\\`` and ``*``)."""
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return f"{c:02X}"


def _sentence(body: str, t_unix_s: float | None = None) -> bytes:
    line = f"${body}*{checksum(body)}\r\n"
    if t_unix_s is not None:
        tag = f"c:{int(round(t_unix_s * 1000.0))}"
        line = f"\\{tag}*{checksum(tag)}\\" + line
    return line.encode("ascii")


# ----------------------------------------------------------------------------- sentences


@dataclass(slots=True)
class Hdt:
    """True heading, degrees clockwise from north."""

    heading_deg: float
    talker: str = "HE"
    t_unix_s: float | None = None

    @property
    def heading_rad(self) -> float:
        return math.radians(self.heading_deg)


@dataclass(slots=True)
class Hdg:
    """Heading from a magnetic sensor (+ optional deviation/variation, degrees, east > 0)."""

    heading_deg: float
    deviation_deg: float | None = None
    variation_deg: float | None = None
    talker: str = "HC"
    t_unix_s: float | None = None

    @property
    def heading_rad(self) -> float:
        return math.radians(self.heading_deg)


@dataclass(slots=True)
class Gga:
    """GNSS fix: UTC time of day (s), latitude/longitude (degrees, north/east > 0)."""

    time_of_day_s: float
    lat_deg: float
    lon_deg: float
    quality: int = 1
    satellites: int = 8
    hdop: float = 1.0
    altitude_m: float = 0.0
    talker: str = "GP"
    t_unix_s: float | None = None


@dataclass(slots=True)
class Rmc:
    """Recommended minimum: time, validity, position, speed over ground, course, date."""

    time_of_day_s: float
    valid: bool
    lat_deg: float
    lon_deg: float
    speed_mps: float
    course_deg: float
    date: tuple[int, int, int]  # (year, month, day)
    talker: str = "GP"
    t_unix_s: float | None = None


@dataclass(slots=True)
class Vtg:
    """Course over ground (true, degrees) and speed over ground (m/s)."""

    course_deg: float
    speed_mps: float
    talker: str = "GP"
    t_unix_s: float | None = None


Sentence = Union[Hdt, Hdg, Gga, Rmc, Vtg]


def _hhmmss(t: float) -> str:
    t = t % 86400.0
    cs = int(round(t * 100.0)) % 8_640_000
    h, rem = divmod(cs, 360_000)
    m, rem = divmod(rem, 6000)
    s, c = divmod(rem, 100)
    return f"{h:02d}{m:02d}{s:02d}.{c:02d}"


def _lat(lat: float) -> str:
    a = abs(lat)
    d = int(a)
    m = (a - d) * 60.0
    if round(m, 6) >= 60.0:
        d, m = d + 1, 0.0
    return f"{d:02d}{m:09.6f},{'N' if lat >= 0 else 'S'}"


def _lon(lon: float) -> str:
    a = abs(lon)
    d = int(a)
    m = (a - d) * 60.0
    if round(m, 6) >= 60.0:
        d, m = d + 1, 0.0
    return f"{d:03d}{m:09.6f},{'E' if lon >= 0 else 'W'}"


def _opt(v: float | None, fmt: str = ".1f") -> tuple[str, str]:
    if v is None:
        return "", ""
    return f"{abs(v):{fmt}}", "E" if v >= 0 else "W"


def encode(s: Sentence) -> bytes:
    """The sentence as an NMEA line (with a ``c:`` tag block when ``t_unix_s`` is set)."""
    if isinstance(s, Hdt):
        body = f"{s.talker}HDT,{s.heading_deg % 360.0:.2f},T"
    elif isinstance(s, Hdg):
        d, de = _opt(s.deviation_deg)
        v, ve = _opt(s.variation_deg)
        body = f"{s.talker}HDG,{s.heading_deg % 360.0:.2f},{d},{de},{v},{ve}"
    elif isinstance(s, Gga):
        body = (f"{s.talker}GGA,{_hhmmss(s.time_of_day_s)},{_lat(s.lat_deg)},{_lon(s.lon_deg)},"
                f"{s.quality:d},{s.satellites:02d},{s.hdop:.1f},{s.altitude_m:.2f},M,0.0,M,,")
    elif isinstance(s, Rmc):
        y, mo, d = s.date
        body = (f"{s.talker}RMC,{_hhmmss(s.time_of_day_s)},{'A' if s.valid else 'V'},"
                f"{_lat(s.lat_deg)},{_lon(s.lon_deg)},{s.speed_mps / KNOT_MPS:.3f},"
                f"{s.course_deg % 360.0:.2f},{d:02d}{mo:02d}{y % 100:02d},,,A")
    elif isinstance(s, Vtg):
        body = (f"{s.talker}VTG,{s.course_deg % 360.0:.2f},T,,M,{s.speed_mps / KNOT_MPS:.3f},N,"
                f"{s.speed_mps * 3.6:.3f},K,A")
    else:
        raise TypeError(f"cannot encode {type(s).__name__} as NMEA")
    return _sentence(body, s.t_unix_s)


def _f(x: str, what: str) -> float:
    try:
        v = float(x)
    except ValueError:
        raise InvalidInputError(f"NMEA field {what}: not a number: {x!r}") from None
    if not math.isfinite(v):
        raise InvalidInputError(f"NMEA field {what}: not finite: {x!r}")
    return v


def _fopt(x: str, hemi: str, what: str) -> float | None:
    if not x:
        return None
    v = _f(x, what)
    return -v if hemi == "W" else v


def _tod(x: str) -> float:
    if len(x) < 6 or not x[:6].isdigit():
        raise InvalidInputError(f"NMEA time field: expected hhmmss[.ss], got {x!r}")
    frac = _f("0" + x[6:], "time") if len(x) > 6 else 0.0
    return int(x[0:2]) * 3600 + int(x[2:4]) * 60 + int(x[4:6]) + frac


def _year(yy: int) -> int:
    """Two-digit RMC year: 80–99 → 19xx, 00–79 → 20xx."""
    return 1900 + yy if yy >= 80 else 2000 + yy


def _latlon(v: str, hemi: str, deg_digits: int, what: str) -> float:
    if len(v) < deg_digits + 2:
        raise InvalidInputError(f"NMEA {what}: too short: {v!r}")
    deg = _f(v[:deg_digits], what) + _f(v[deg_digits:], what) / 60.0
    if hemi in ("S", "W"):
        return -deg
    if hemi not in ("N", "E"):
        raise InvalidInputError(f"NMEA {what}: hemisphere must be N/S/E/W, got {hemi!r}")
    return deg


def parse(line: str | bytes) -> Sentence:
    """Parse one line (with or without CR LF, with or without a tag block).

    Raises :class:`~k2pi.errors.InvalidInputError` naming what is wrong (checksum, field, type).
    """
    if isinstance(line, bytes):
        try:
            line = line.decode("ascii")
        except UnicodeDecodeError:
            raise InvalidInputError("NMEA line is not ASCII") from None
    line = line.strip()
    t_unix = None
    if line.startswith("\\"):
        end = line.find("\\", 1)
        if end < 0:
            raise InvalidInputError("NMEA tag block not closed")
        tag = line[1:end]
        line = line[end + 1:]
        body, star, cs = tag.rpartition("*")
        if not star or checksum(body) != cs.upper():
            raise InvalidInputError(f"NMEA tag block checksum mismatch in {tag!r}")
        for item in body.split(","):
            if item.startswith("c:"):
                c = _f(item[2:], "tag c")
                t_unix = c / 1000.0 if c >= 1e11 else c
    if not line.startswith("$"):
        raise InvalidInputError(f"NMEA sentence must start with '$': {line[:20]!r}")
    body, star, cs = line[1:].rpartition("*")
    if not star:
        raise InvalidInputError("NMEA sentence has no checksum")
    if checksum(body) != cs.upper():
        raise InvalidInputError(f"NMEA checksum mismatch: {cs!r} != {checksum(body)!r}")
    f = body.split(",")
    addr = f[0]
    if len(addr) != 5:
        raise InvalidInputError(f"NMEA address must be 5 characters, got {addr!r}")
    talker, kind = addr[:2], addr[2:]
    try:
        if kind == "HDT":
            return Hdt(_f(f[1], "HDT heading"), talker, t_unix)
        if kind == "HDG":
            return Hdg(_f(f[1], "HDG heading"), _fopt(f[2], f[3], "HDG deviation"),
                       _fopt(f[4], f[5], "HDG variation"), talker, t_unix)
        if kind == "GGA":
            return Gga(_tod(f[1]), _latlon(f[2], f[3], 2, "latitude"),
                       _latlon(f[4], f[5], 3, "longitude"), int(f[6]), int(f[7] or 0),
                       _f(f[8] or "0", "hdop"), _f(f[9] or "0", "altitude"), talker, t_unix)
        if kind == "RMC":
            date = f[9]
            if len(date) != 6 or not date.isdigit():
                raise InvalidInputError(f"NMEA RMC date must be ddmmyy, got {date!r}")
            return Rmc(_tod(f[1]), f[2] == "A", _latlon(f[3], f[4], 2, "latitude"),
                       _latlon(f[5], f[6], 3, "longitude"),
                       _f(f[7] or "0", "speed") * KNOT_MPS, _f(f[8] or "0", "course"),
                       (_year(int(date[4:6])), int(date[2:4]), int(date[0:2])), talker, t_unix)
        if kind == "VTG":
            speed = _f(f[7], "speed km/h") / 3.6 if f[7] else _f(f[5] or "0", "knots") * KNOT_MPS
            return Vtg(_f(f[1] or "0", "course"), speed, talker, t_unix)
    except IndexError:
        raise InvalidInputError(f"NMEA {kind}: too few fields ({len(f)})") from None
    except ValueError as exc:
        if isinstance(exc, InvalidInputError):
            raise
        raise InvalidInputError(f"NMEA {kind}: {exc}") from None
    raise InvalidInputError(f"NMEA sentence type {kind!r} not handled")


@dataclass(slots=True)
class NmeaStats:
    lines: int = 0
    sentences: int = 0
    bad_checksum: int = 0
    malformed: int = 0
    unknown: int = 0
    overlong: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class NmeaStreamParser:
    """Bytes in any split → sentences; never raises (counts what it skips).

    ``extra`` maps a proprietary address (e.g. ``"PK2OD"``) to a parser function of the line
    for sentences handled elsewhere (the odometer).
    """

    def __init__(self, extra: dict | None = None) -> None:
        self._buf = bytearray()
        self._skipping = False
        self._out: list = []
        self.stats = NmeaStats()
        self.extra = dict(extra or {})

    def feed(self, data: bytes) -> None:
        self._buf += data
        while True:
            i = self._buf.find(b"\n")
            if i < 0:
                if len(self._buf) > MAX_LINE:
                    if not self._skipping:
                        self.stats.overlong += 1
                        self._skipping = True  # discard up to the next newline
                    self._buf.clear()
                break
            line = bytes(self._buf[:i + 1])
            del self._buf[:i + 1]
            if self._skipping:
                self._skipping = False
                continue
            self.feed_line(line)

    def feed_line(self, line: bytes) -> None:
        line = line.strip()
        if not line:
            return
        self.stats.lines += 1
        if len(line) > MAX_LINE:
            self.stats.overlong += 1
            return
        try:
            dollar = line.find(b"$")
            addr = line[dollar + 1:dollar + 6].decode("ascii", "replace") if dollar >= 0 else ""
            if addr in self.extra:
                msg = self.extra[addr](line)
            else:
                msg = parse(line)
        except InvalidInputError as exc:
            text = str(exc)
            if "checksum" in text:
                self.stats.bad_checksum += 1
            elif "not handled" in text:
                self.stats.unknown += 1
            else:
                self.stats.malformed += 1
            return
        except Exception:  # never out of the driver loop
            self.stats.malformed += 1
            return
        self.stats.sentences += 1
        self._out.append(msg)

    def messages(self) -> list:
        out = self._out
        self._out = []
        return out


# ----------------------------------------------------------------------------- geodesy

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True, slots=True)
class LocalTangentPlane:
    """Metric (x east, y north) ↔ (lat, lon) degrees around a datum, first order.

    Uses the WGS-84 meridian (M) and prime-vertical (N) radii at the datum:
    lat = lat0 + y/M, lon = lon0 + x/(N·cos lat0). The error grows as (d/R)²·d: under a
    millimetre for d = 2 km. The default datum is arbitrary (a field in France).
    """

    lat0_deg: float = 45.76
    lon0_deg: float = 3.11

    def _radii(self) -> tuple[float, float]:
        s = math.sin(math.radians(self.lat0_deg))
        w = 1.0 - _WGS84_E2 * s * s
        return _WGS84_A * (1 - _WGS84_E2) / w ** 1.5, _WGS84_A / math.sqrt(w)

    def to_latlon(self, x_m: float, y_m: float) -> tuple[float, float]:
        m, n = self._radii()
        lat = self.lat0_deg + math.degrees(y_m / m)
        lon = self.lon0_deg + math.degrees(x_m / (n * math.cos(math.radians(self.lat0_deg))))
        return lat, lon

    def to_xy(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        m, n = self._radii()
        y = math.radians(lat_deg - self.lat0_deg) * m
        x = math.radians(lon_deg - self.lon0_deg) * n * math.cos(math.radians(self.lat0_deg))
        return x, y


def heading_to_yaw_rad(heading_rad: float) -> float:
    """Compass heading (clockwise from north) → yaw (CCW from east), wrapped to (−π, π]."""
    y = math.pi / 2 - heading_rad
    return math.atan2(math.sin(y), math.cos(y))


__all__ = ["Hdt", "Hdg", "Gga", "Rmc", "Vtg", "Sentence", "encode", "parse", "checksum",
           "NmeaStreamParser", "NmeaStats", "LocalTangentPlane", "heading_to_yaw_rad",
           "KNOT_MPS"]
