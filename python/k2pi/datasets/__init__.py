"""Loaders for real polar radar scans recorded by others (Navtech sensors).

Each returns :class:`k2pi.PolarScan` objects in k2pi's conventions (``docs/imaging.md``):

- azimuth ``θ`` counter-clockwise from the vehicle's forward axis. Navtech sensors spin
  **clockwise** seen from above and count their encoder clockwise from forward, so
  ``θ = −encoder_angle`` (wrapped); the rows keep their recorded (clockwise) order.
- ``t_s`` in seconds since ``t0_unix_s`` (default: the first azimuth of the first scan
  loaded); the epoch is kept in ``metadata["t0_unix_s"]``.
- ``power`` float32 = the raw uint8 value (0..255) of the sensor's log-scaled power;
  ``metadata["power_unit"] = "navtech_u8"``, and ``metadata["db_per_unit"] = 0.5``. That scale is
  an **assumption** (half-dB steps, as commonly stated for Navtech's 8-bit FFT output; none of
  the dataset READMEs states it); it only matters for linear-power averaging.

Bad files raise :class:`k2pi.InvalidInputError` naming the file and the problem. Rows that a
file marks invalid (Oxford valid flag ≠ 255) are dropped: the remaining rows are kept and the
missing azimuths become empty wedges in the Cartesian image (see ``CartesianPlan``).

Layouts (from each dataset folder's README):

- Oxford Radar RobotCar (CTS350-X): PNG 8-bit, (400, 11 + 3768). Per row: bytes 0–7 int64 LE
  UNIX time (µs), 8–9 uint16 LE encoder (0..5599, 2π/5600 per count), 10 valid flag (255),
  11.. power bins. Bin size: **0.0438 m** (the dataset's documentation and the sensor's
  specified 4.38 cm resolution; the SDK's 0.0432 m is not documented by the dataset and we
  do not use that code). Bin ``g`` is at ``g · 0.0438`` m.
- RADIATE (CTS350-X): PNG 8-bit, (576 range rows, 400 azimuth columns); column 0 = straight
  ahead, clockwise, 0.9° per column; row ``g`` at ``g · 100/576`` m. No per-azimuth times:
  each frame's time (``Navtech_Polar.txt``) is taken as its first azimuth's, and the others
  are spread uniformly over the revolution (the median frame interval);
  ``metadata["azimuth_times"] = "synthesised"``.
- Navtech RAS6 (Boreas-RT era): PNG 8-bit, (400, 11 + 6848). Per row: int64 µs time,
  uint16 encoder (2π/5600 per count), byte 10 chirp direction (0 = down, 255 = up), bins at
  0.0438 m with a −0.31 m offset (``range = g · 0.0438 − 0.31``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from k2pi.errors import InvalidInputError
from k2pi.imaging import PolarScan

OXFORD_BIN_M = 0.0438
OXFORD_BINS = 3768
NAVTECH_ENCODER_COUNTS = 5600
NAVTECH_DB_PER_UNIT = 0.5
RADIATE_BIN_M = 100.0 / 576.0
RAS6_BIN_M = 0.0438
RAS6_RANGE_OFFSET_M = -0.31
RAS6_BINS = 6848


def _read_png_u8(path: Path) -> np.ndarray:
    """The PNG as a 2-D uint8 array; an InvalidInputError if it is not an 8-bit greyscale PNG."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            if im.format != "PNG":
                raise InvalidInputError(f"{path}: not a PNG file (format {im.format})")
            if im.mode != "L":
                raise InvalidInputError(f"{path}: expected an 8-bit greyscale PNG (mode 'L'), got mode {im.mode!r}")
            im.load()
            arr = np.array(im, dtype=np.uint8)
    except FileNotFoundError:
        raise InvalidInputError(f"{path}: no such file") from None
    except UnidentifiedImageError:
        raise InvalidInputError(f"{path}: not a readable image (corrupt or not a PNG)") from None
    except (OSError, SyntaxError, ValueError) as exc:
        if isinstance(exc, InvalidInputError):
            raise
        raise InvalidInputError(f"{path}: corrupt PNG ({exc})") from None
    return arr


def _decode_header(raw: np.ndarray, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time µs int64, encoder uint16, byte 10 uint8) of an Oxford-style row header."""
    ts = np.ascontiguousarray(raw[:, 0:8]).view("<i8")[:, 0].copy()
    enc = np.ascontiguousarray(raw[:, 8:10]).view("<u2")[:, 0].copy()
    flag = raw[:, 10].copy()
    if np.any(enc >= NAVTECH_ENCODER_COUNTS):
        bad = int(np.argmax(enc >= NAVTECH_ENCODER_COUNTS))
        raise InvalidInputError(f"{path}: row {bad} has encoder count {int(enc[bad])} >= {NAVTECH_ENCODER_COUNTS}")
    if np.any(np.diff(ts) < 0):
        bad = int(np.argmax(np.diff(ts) < 0)) + 1
        raise InvalidInputError(f"{path}: azimuth timestamps go backwards at row {bad}")
    return ts, enc, flag


def _theta_from_encoder(enc: np.ndarray) -> np.ndarray:
    """Navtech encoder (clockwise from forward) → θ CCW from forward, wrapped to (−π, π]."""
    cw = enc.astype(np.float64) * (2.0 * np.pi / NAVTECH_ENCODER_COUNTS)
    return np.ascontiguousarray(np.angle(np.exp(-1j * cw)))


def load_oxford_scan(path: str | Path, *, t0_unix_s: float | None = None, bin_m: float = OXFORD_BIN_M) -> PolarScan:
    """One Oxford Radar RobotCar polar PNG (see the module docs)."""
    p = Path(path)
    raw = _read_png_u8(p)
    if raw.ndim != 2 or raw.shape[1] != 11 + OXFORD_BINS or raw.shape[0] < 2:
        raise InvalidInputError(
            f"{p}: Oxford polar scans are (azimuths, {11 + OXFORD_BINS}) uint8, got shape {raw.shape}"
        )
    ts, enc, flag = _decode_header(raw, p)
    valid = flag == 255
    if not np.any(valid):
        raise InvalidInputError(f"{p}: no row has the valid flag (255)")
    t0 = ts[valid][0] * 1e-6 if t0_unix_s is None else float(t0_unix_s)
    return PolarScan(
        t_s=np.ascontiguousarray(ts[valid] * 1e-6 - t0),
        azimuth_rad=_theta_from_encoder(enc[valid]),
        range_m=np.arange(OXFORD_BINS, dtype=np.float64) * bin_m,
        power=np.ascontiguousarray(raw[valid, 11:], dtype=np.float32),
        metadata={
            "source": "oxford-radar-robotcar",
            "file": str(p),
            "t0_unix_s": t0,
            "range_bin_m": bin_m,
            "power_unit": "navtech_u8",
            "db_per_unit": NAVTECH_DB_PER_UNIT,
            "encoder": enc[valid],
            "dropped_rows": np.flatnonzero(~valid),
        },
    )


def load_oxford_folder(folder: str | Path, **kwargs: Any) -> list[PolarScan]:
    """Every ``<timestamp>.png`` of an Oxford ``radar/`` folder, in time order, on one epoch."""
    files = sorted(Path(folder).glob("*.png"), key=lambda f: f.stem)
    if not files:
        raise InvalidInputError(f"{folder}: no .png scans")
    first = load_oxford_scan(files[0], **kwargs)
    t0 = first.metadata["t0_unix_s"]
    kwargs = {k: v for k, v in kwargs.items() if k != "t0_unix_s"}
    return [first] + [load_oxford_scan(f, t0_unix_s=t0, **kwargs) for f in files[1:]]


_RADIATE_LINE = re.compile(r"Frame:\s*(\d+)\s+Time:\s*([0-9.]+)")


def _radiate_times(index_file: Path) -> dict[int, float]:
    times: dict[int, float] = {}
    try:
        text = index_file.read_text()
    except OSError as exc:
        raise InvalidInputError(f"{index_file}: cannot read ({exc})") from None
    for k, line in enumerate(text.splitlines()):
        if not line.strip():
            continue
        m = _RADIATE_LINE.match(line.strip())
        if m is None:
            raise InvalidInputError(f"{index_file}: line {k + 1} is not 'Frame: N Time: T': {line!r}")
        times[int(m.group(1))] = float(m.group(2))
    return times


def load_radiate_scan(
    path: str | Path, frame_time_unix_s: float, revolution_s: float = 0.25, *, t0_unix_s: float | None = None
) -> PolarScan:
    """One RADIATE ``Navtech_Polar/NNNNNN.png`` (see the module docs)."""
    p = Path(path)
    raw = _read_png_u8(p)
    if raw.ndim != 2 or raw.shape != (576, 400):
        raise InvalidInputError(f"{p}: RADIATE polar scans are (576 range rows, 400 azimuths) uint8, got {raw.shape}")
    if not revolution_s > 0:
        raise InvalidInputError(f"revolution_s must be > 0, got {revolution_s}")
    n = raw.shape[1]
    t0 = frame_time_unix_s if t0_unix_s is None else float(t0_unix_s)
    cw = np.arange(n, dtype=np.float64) * (2.0 * np.pi / n)
    return PolarScan(
        t_s=frame_time_unix_s - t0 + np.arange(n, dtype=np.float64) * (revolution_s / n),
        azimuth_rad=np.ascontiguousarray(np.angle(np.exp(-1j * cw))),
        range_m=np.arange(576, dtype=np.float64) * RADIATE_BIN_M,
        power=np.ascontiguousarray(raw.T, dtype=np.float32),
        metadata={
            "source": "radiate",
            "file": str(p),
            "t0_unix_s": t0,
            "range_bin_m": RADIATE_BIN_M,
            "power_unit": "navtech_u8",
            "db_per_unit": NAVTECH_DB_PER_UNIT,
            "azimuth_times": "synthesised",
        },
    )


def load_radiate_folder(sequence_dir: str | Path) -> list[PolarScan]:
    """Every frame of a RADIATE sequence (``Navtech_Polar/`` + ``Navtech_Polar.txt``)."""
    root = Path(sequence_dir)
    times = _radiate_times(root / "Navtech_Polar.txt")
    if len(times) == 0:
        raise InvalidInputError(f"{root}/Navtech_Polar.txt lists no frames")
    frames = sorted(times)
    t = np.array([times[f] for f in frames])
    if np.any(np.diff(t) <= 0):
        raise InvalidInputError(f"{root}/Navtech_Polar.txt: frame times are not increasing")
    rev = float(np.median(np.diff(t))) if len(t) > 1 else 0.25
    t0 = float(t[0])
    scans = []
    for f, tf in zip(frames, t):
        png = root / "Navtech_Polar" / f"{f:06d}.png"
        scans.append(load_radiate_scan(png, float(tf), rev, t0_unix_s=t0))
    return scans


def load_ras6_frame(path: str | Path, *, t0_unix_s: float | None = None) -> PolarScan:
    """One Navtech RAS6 polar frame (see the module docs). ``metadata["chirp_up"]`` is the
    per-azimuth chirp direction (True = up chirp, byte 255)."""
    p = Path(path)
    raw = _read_png_u8(p)
    if raw.ndim != 2 or raw.shape[1] != 11 + RAS6_BINS or raw.shape[0] < 2:
        raise InvalidInputError(f"{p}: RAS6 frames are (azimuths, {11 + RAS6_BINS}) uint8, got shape {raw.shape}")
    ts, enc, chirp = _decode_header(raw, p)
    if not np.all((chirp == 0) | (chirp == 255)):
        bad = int(np.argmax((chirp != 0) & (chirp != 255)))
        raise InvalidInputError(f"{p}: row {bad} has chirp byte {int(chirp[bad])}, expected 0 or 255")
    t0 = ts[0] * 1e-6 if t0_unix_s is None else float(t0_unix_s)
    return PolarScan(
        t_s=np.ascontiguousarray(ts * 1e-6 - t0),
        azimuth_rad=_theta_from_encoder(enc),
        range_m=np.arange(RAS6_BINS, dtype=np.float64) * RAS6_BIN_M + RAS6_RANGE_OFFSET_M,
        power=np.ascontiguousarray(raw[:, 11:], dtype=np.float32),
        metadata={
            "source": "navtech-ras6",
            "file": str(p),
            "t0_unix_s": t0,
            "range_bin_m": RAS6_BIN_M,
            "range_offset_m": RAS6_RANGE_OFFSET_M,
            "power_unit": "navtech_u8",
            "db_per_unit": NAVTECH_DB_PER_UNIT,
            "encoder": enc,
            "chirp_up": chirp == 255,
        },
    )


def load_folder(folder: str | Path) -> list[PolarScan]:
    """Detects the layout of a folder of real scans: an Oxford ``radar/`` folder (or its parent),
    a RADIATE sequence, or PNGs of RAS6 frames."""
    root = Path(folder)
    if not root.is_dir():
        raise InvalidInputError(f"{root}: not a folder")
    if (root / "Navtech_Polar.txt").is_file():
        return load_radiate_folder(root)
    if (root / "radar").is_dir():
        root = root / "radar"
    pngs = sorted(root.glob("*.png"))
    if not pngs:
        raise InvalidInputError(f"{root}: no .png scans")
    from PIL import Image

    with Image.open(pngs[0]) as im:
        width = im.size[0]
    if width == 11 + OXFORD_BINS:
        return load_oxford_folder(root)
    if width == 11 + RAS6_BINS:
        scans = [load_ras6_frame(pngs[0])]
        t0 = scans[0].metadata["t0_unix_s"]
        return scans + [load_ras6_frame(p, t0_unix_s=t0) for p in pngs[1:]]
    raise InvalidInputError(f"{pngs[0]}: unknown polar layout (width {width})")


__all__ = [
    "load_oxford_scan",
    "load_oxford_folder",
    "load_radiate_scan",
    "load_radiate_folder",
    "load_ras6_frame",
    "load_folder",
    "OXFORD_BIN_M",
]
