"""Planar trajectories (t_s, x_m, y_m, yaw_rad) to and from TUM and KITTI text files.

A trajectory is a numpy structured array of :data:`TRAJECTORY_DTYPE` (fields ``t_s``, ``x_m``,
``y_m``, ``yaw_rad``: world_from_vehicle poses, world x east, y north, yaw CCW from +x);
writers also accept a float64 (n, 4) array in that column order.

TUM (``t x y z qx qy qz qw``, one pose per line, ``#`` comments): the pose is lifted to 3-D
with z = 0 and the rotation about +z by yaw, q = (0, 0, sin(yaw/2), cos(yaw/2)). Reading
takes yaw from the full quaternion (roll/pitch are discarded, a warning-free projection) and
normalises it; a zero or non-finite quaternion is an error naming the line.

KITTI (12 numbers per line: the 3 x 4 matrix [R | t] of world_from_vehicle, row-major):
the world frame is ours (z up), R = Rz(yaw), t = (x, y, 0). KITTI poses carry no time;
:func:`write_kitti` writes the times one per line to ``times_path`` when given (the KITTI
odometry ``times.txt`` convention) and :func:`read_kitti` reads them back, else ``t_s`` is
NaN. A rotation that is not close to a rotation about z (|R22| < cos 0.25 rad) is refused:
a camera-frame KITTI file (y down, z forward) needs converting first.

Writers stream: :class:`TrajectoryWriter` appends poses as they come (flushed per call), so a
long run never holds its trajectory in memory.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import IO, Any

import numpy as np

from k2pi.errors import InvalidInputError

TRAJECTORY_DTYPE = np.dtype([("t_s", "f8"), ("x_m", "f8"), ("y_m", "f8"), ("yaw_rad", "f8")])
FORMATS = ("tum", "kitti")
_MAX_TILT_RAD = 0.25


def as_trajectory(poses: Any, name: str = "poses") -> np.ndarray:
    """``poses`` as a TRAJECTORY_DTYPE array: a structured array with (at least) the four
    fields, or a float (n, 4) array [t_s, x_m, y_m, yaw_rad]. Non-finite x/y/yaw is an error."""
    arr = np.asarray(poses)
    if arr.dtype.names is not None:
        missing = [f for f in TRAJECTORY_DTYPE.names if f not in arr.dtype.names]
        if missing:
            raise InvalidInputError(f"{name} lacks the fields {missing} (has {arr.dtype.names})")
        if arr.ndim != 1:
            raise InvalidInputError(f"{name} must be one-dimensional, got shape {arr.shape}")
        out = np.empty(arr.shape[0], dtype=TRAJECTORY_DTYPE)
        for f in TRAJECTORY_DTYPE.names:
            out[f] = arr[f]
    else:
        if arr.ndim != 2 or arr.shape[1] != 4 or arr.dtype.kind not in "fiu":
            raise InvalidInputError(
                f"{name} must be a structured trajectory or a float (n, 4) array "
                f"[t_s, x_m, y_m, yaw_rad], got {arr.dtype} {arr.shape}")
        out = np.empty(arr.shape[0], dtype=TRAJECTORY_DTYPE)
        for i, f in enumerate(TRAJECTORY_DTYPE.names):
            out[f] = arr[:, i]
    for f in ("x_m", "y_m", "yaw_rad"):
        bad = ~np.isfinite(out[f])
        if bad.any():
            raise InvalidInputError(f"{name}: {f} is not finite at row {int(np.argmax(bad))}")
    return out


def yaw_to_quaternion(yaw_rad: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (qx, qy, qz, qw) of rotations by ``yaw_rad`` about +z."""
    h = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    z = np.zeros_like(h)
    return np.column_stack([z, z, np.sin(h), np.cos(h)])


def quaternion_to_yaw(q: np.ndarray) -> np.ndarray:
    """Yaw (rad, in (-pi, pi]) of (n, 4) quaternions (qx, qy, qz, qw), ZYX convention."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class TrajectoryWriter:
    """Append poses to a TUM or KITTI file as they come (use as a context manager)."""

    def __init__(self, path: str | Path, fmt: str = "tum", times_path: str | Path | None = None,
                 comment: str | None = None) -> None:
        if fmt not in FORMATS:
            raise InvalidInputError(f"trajectory format must be one of {FORMATS}, got {fmt!r}")
        if times_path is not None and fmt != "kitti":
            raise InvalidInputError("times_path is only for the KITTI format")
        self.path = Path(path)
        self.fmt = fmt
        self.rows_written = 0
        self._times: IO[str] | None = None
        try:
            self._f: IO[str] = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
            if times_path is not None:
                self._times = open(times_path, "w", encoding="utf-8")  # noqa: SIM115
        except OSError as exc:
            raise InvalidInputError(f"cannot write trajectory {path}: {exc}") from exc
        if fmt == "tum":
            self._f.write("# timestamp tx ty tz qx qy qz qw\n")
            if comment:
                for line in comment.splitlines():
                    self._f.write(f"# {line}\n")

    def write(self, poses: Any) -> None:
        traj = as_trajectory(poses)
        lines = []
        if self.fmt == "tum":
            bad = ~np.isfinite(traj["t_s"])
            if bad.any():
                raise InvalidInputError(f"t_s is not finite at row {int(np.argmax(bad))}")
            q = yaw_to_quaternion(traj["yaw_rad"])
            for r, qq in zip(traj, q):
                lines.append(f"{r['t_s']:.9f} {r['x_m']:.6f} {r['y_m']:.6f} 0.000000 "
                             f"{qq[0]:.9f} {qq[1]:.9f} {qq[2]:.9f} {qq[3]:.9f}\n")
        else:
            for r in traj:
                c, s = math.cos(r["yaw_rad"]), math.sin(r["yaw_rad"])
                lines.append(f"{c:.9e} {-s:.9e} 0.000000000e+00 {r['x_m']:.9e} "
                             f"{s:.9e} {c:.9e} 0.000000000e+00 {r['y_m']:.9e} "
                             "0.000000000e+00 0.000000000e+00 1.000000000e+00 0.000000000e+00\n")
            if self._times is not None:
                self._times.writelines(f"{t:.9f}\n" for t in traj["t_s"])
                self._times.flush()
        self._f.writelines(lines)
        self._f.flush()
        self.rows_written += len(traj)

    def close(self) -> None:
        self._f.close()
        if self._times is not None:
            self._times.close()

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_tum(path: str | Path, poses: Any, comment: str | None = None) -> None:
    """Write a planar trajectory as a TUM file (``t x y z qx qy qz qw``)."""
    with TrajectoryWriter(path, "tum", comment=comment) as w:
        w.write(poses)


def write_kitti(path: str | Path, poses: Any, times_path: str | Path | None = None) -> None:
    """Write a planar trajectory as a KITTI poses file (and its times, if ``times_path``)."""
    with TrajectoryWriter(path, "kitti", times_path=times_path) as w:
        w.write(poses)


def _rows(path: Path, width: int, what: str) -> tuple[np.ndarray, list[int]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"cannot read {what} file {path}: {exc}") from exc
    rows, lines = [], []
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != width:
            raise InvalidInputError(
                f"{path}:{n}: expected {width} numbers per {what} line, got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError as exc:
            raise InvalidInputError(f"{path}:{n}: not a number ({exc})") from None
        if not all(math.isfinite(v) for v in vals):
            raise InvalidInputError(f"{path}:{n}: non-finite value")
        rows.append(vals)
        lines.append(n)
    return np.array(rows, dtype=np.float64).reshape(-1, width), lines


def read_tum(path: str | Path) -> np.ndarray:
    """Read a TUM file into a TRAJECTORY_DTYPE array (yaw from the quaternion; z dropped)."""
    p = Path(path)
    a, lines = _rows(p, 8, "TUM")
    q = a[:, 4:8]
    norm = np.linalg.norm(q, axis=1)
    if (norm < 1e-9).any():
        raise InvalidInputError(f"{p}:{lines[int(np.argmax(norm < 1e-9))]}: zero quaternion")
    out = np.empty(len(a), dtype=TRAJECTORY_DTYPE)
    out["t_s"], out["x_m"], out["y_m"] = a[:, 0], a[:, 1], a[:, 2]
    out["yaw_rad"] = quaternion_to_yaw(q / norm[:, None])
    return out


def read_kitti(path: str | Path, times_path: str | Path | None = None) -> np.ndarray:
    """Read a KITTI poses file (our world frame, z up) into a TRAJECTORY_DTYPE array."""
    p = Path(path)
    a, lines = _rows(p, 12, "KITTI")
    m = a.reshape(-1, 3, 4)
    r = m[:, :, :3]
    ortho = np.abs(np.einsum("nij,nkj->nik", r, r) - np.eye(3)).max(axis=(1, 2)) if len(a) else []
    for i, err in enumerate(ortho):
        if err > 1e-4:
            raise InvalidInputError(f"{p}:{lines[i]}: not a rotation matrix (|R Rt - I| = {err:.2g})")
    tilt = r[:, 2, 2] < math.cos(_MAX_TILT_RAD)
    if tilt.any():
        i = int(np.argmax(tilt))
        raise InvalidInputError(
            f"{p}:{lines[i]}: rotation is not about z (R22 = {r[i, 2, 2]:.3f}); a camera-frame "
            "KITTI file (y down, z forward) must be converted to a z-up world frame first")
    out = np.empty(len(a), dtype=TRAJECTORY_DTYPE)
    out["x_m"], out["y_m"] = m[:, 0, 3], m[:, 1, 3]
    out["yaw_rad"] = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    out["t_s"] = np.nan
    if times_path is not None:
        t, _ = _rows(Path(times_path), 1, "KITTI times")
        if len(t) != len(a):
            raise InvalidInputError(
                f"{times_path} has {len(t)} times for the {len(a)} poses of {p}")
        out["t_s"] = t[:, 0]
    return out
