"""The odometer line protocol: one NMEA-style proprietary sentence per odometer reading.

::

    $PK2OD,<seq>,<t_unix_s>,<delta_m>,<total_m>*hh\\r\\n

- ``PK2OD``: proprietary address (``P`` + maker ``K2`` + ``OD``), so it can share a stream and
  the checksum rule (XOR of the characters between ``$`` and ``*``) with NMEA sentences.
- ``seq``: decimal counter, +1 per sentence, wraps at 2³² (a gap = lost sentences).
- ``t_unix_s``: measurement time, UNIX seconds, 6 decimals.
- ``delta_m``: distance travelled since the previous sentence, metres, 5 decimals (signed:
  negative when reversing).
- ``total_m``: cumulative distance since the odometer started, metres, 5 decimals. With it a
  receiver that lost sentences still knows the distance it missed
  (:attr:`OdometerStats.recovered_m`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from k2pi.errors import InvalidInputError
from k2pi.link.nmea import checksum

ADDRESS = "PK2OD"


@dataclass(slots=True)
class Odometer:
    seq: int
    t_unix_s: float
    delta_m: float
    total_m: float


def encode(o: Odometer) -> bytes:
    body = f"{ADDRESS},{o.seq & 0xFFFFFFFF:d},{o.t_unix_s:.6f},{o.delta_m:.5f},{o.total_m:.5f}"
    return f"${body}*{checksum(body)}\r\n".encode("ascii")


def parse(line: str | bytes) -> Odometer:
    """Parse one odometer line; raises InvalidInputError naming what is wrong."""
    if isinstance(line, bytes):
        try:
            line = line.decode("ascii")
        except UnicodeDecodeError:
            raise InvalidInputError("odometer line is not ASCII") from None
    line = line.strip()
    if line.startswith("\\"):  # tolerate an NMEA 4 tag block
        end = line.find("\\", 1)
        line = line[end + 1:] if end > 0 else line
    if not line.startswith("$"):
        raise InvalidInputError(f"odometer line must start with '$': {line[:20]!r}")
    body, star, cs = line[1:].rpartition("*")
    if not star or checksum(body) != cs.upper():
        raise InvalidInputError(f"odometer checksum mismatch in {line[:40]!r}")
    f = body.split(",")
    if f[0] != ADDRESS:
        raise InvalidInputError(f"odometer sentence type {f[0]!r} not handled")
    if len(f) != 5:
        raise InvalidInputError(f"odometer sentence needs 5 fields, got {len(f)}")
    try:
        seq = int(f[1])
        t, d, tot = float(f[2]), float(f[3]), float(f[4])
    except ValueError:
        raise InvalidInputError(f"odometer field not a number in {body!r}") from None
    if not (0 <= seq <= 0xFFFFFFFF) or not all(map(math.isfinite, (t, d, tot))):
        raise InvalidInputError(f"odometer field out of range in {body!r}")
    return Odometer(seq, t, d, tot)


@dataclass(slots=True)
class OdometerStats:
    readings: int = 0
    lost: int = 0              # sentences missing according to seq
    recovered_m: float = 0.0   # distance of the missing sentences, from total_m

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class OdometerTracker:
    """Follows ``seq``/``total_m`` to count lost readings and return each reading's true
    increment (including the distance of any lost ones just before it)."""

    def __init__(self) -> None:
        self.stats = OdometerStats()
        self._last: Odometer | None = None

    def push(self, o: Odometer) -> float:
        """The distance travelled since the previous reading received, metres."""
        self.stats.readings += 1
        last = self._last
        self._last = o
        if last is None:
            return o.delta_m
        gap = (o.seq - last.seq) & 0xFFFFFFFF
        if gap > 1:
            self.stats.lost += gap - 1
            missed = (o.total_m - last.total_m) - o.delta_m
            self.stats.recovered_m += missed
            return o.delta_m + missed
        return o.delta_m


__all__ = ["Odometer", "encode", "parse", "OdometerTracker", "OdometerStats", "ADDRESS"]
