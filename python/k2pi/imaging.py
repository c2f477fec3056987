"""Radar imaging on the Python side: the polar scan type and the glue that turns scans and
dead-reckoned poses into Cartesian and integrated images (the numerics are in ``k2pi._core``).

Conventions (``docs/imaging.md``): azimuth ``θ`` counter-clockwise from the vehicle's forward
axis; images row-major with row 0 at the top; ``frame="vehicle"`` images have the vehicle's
forward axis up, ``frame="world"`` images have north up; empty cells are NaN.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from k2pi._core import CartesianPlan, SpatialIntegrator, check_polar_scan
from k2pi.errors import InvalidInputError


@dataclass(frozen=True, eq=False)
class PolarScan:
    """One revolution of polar radar data, from any source.

    - ``t_s`` float64 (azimuths,): time of each azimuth (s since the start of the run; the
      absolute epoch, if known, is ``metadata["t0_unix_s"]``). Never decreasing.
    - ``azimuth_rad`` float64 (azimuths,): antenna angle CCW from the vehicle x (forward) axis,
      cyclically monotonic (rows may turn either way; gaps are allowed and stay empty).
    - ``range_m`` float64 (bins,): uniformly spaced bin-centre ranges.
    - ``power`` float32 (azimuths, bins): power (``metadata["power_unit"]`` says which unit;
      ``metadata["db_per_unit"]`` converts to dB where known).
    - ``metadata``: how the scan was made (source, file, bin size, notes).
    """

    t_s: np.ndarray
    azimuth_rad: np.ndarray
    range_m: np.ndarray
    power: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_polar_scan(self.t_s, self.azimuth_rad, self.range_m, self.power)

    @property
    def azimuths(self) -> int:
        return int(self.power.shape[0])

    @property
    def bins(self) -> int:
        return int(self.power.shape[1])

    @property
    def db_per_unit(self) -> float:
        """dB per unit of ``power`` (1.0 for dB spectra); an error if the source does not say."""
        v = self.metadata.get("db_per_unit")
        if v is None:
            raise InvalidInputError(
                f"scan from {self.metadata.get('source', '?')}: power unit "
                f"{self.metadata.get('power_unit', '?')!r} has no known dB scale; pass db_per_unit"
            )
        return float(v)

    def plan(
        self,
        width: int,
        cell_m: float,
        *,
        frame: str = "vehicle",
        frame_from_radar: np.ndarray | None = None,
        **kwargs: Any,
    ) -> CartesianPlan:
        """A :class:`k2pi.CartesianPlan` for this scan's geometry."""
        return CartesianPlan(
            self.range_m,
            self.azimuth_rad,
            width,
            cell_m,
            frame=frame,
            frame_from_radar=frame_from_radar,
            **kwargs,
        )

    def to_cartesian(self, width: int, cell_m: float, **kwargs: Any) -> np.ndarray:
        """float32 (width, width) image of this scan (NaN = empty); see :meth:`plan`."""
        return self.plan(width, cell_m, **kwargs).apply(self.power)


def scan_from_revolution(
    revolution: Any, power_db: np.ndarray, range_m: np.ndarray, **metadata: Any
) -> PolarScan:
    """A :class:`PolarScan` from a simulator/recording ``Revolution`` and its range-processed
    power (``RangeProcessor.process`` output, dB) on ``range_m`` (``RangeProcessor.range_axis_m``)."""
    meta = {"source": "k2pi", "power_unit": "dB", "db_per_unit": 1.0, "revolution": int(revolution.index)}
    meta.update(metadata)
    return PolarScan(
        t_s=np.ascontiguousarray(revolution.t_s, dtype=np.float64),
        azimuth_rad=np.ascontiguousarray(revolution.encoder_angle_rad, dtype=np.float64),
        range_m=np.ascontiguousarray(range_m, dtype=np.float64),
        power=np.ascontiguousarray(power_db, dtype=np.float32),
        metadata=meta,
    )


def compose_poses(a_from_b: np.ndarray, b_from_c: np.ndarray) -> np.ndarray:
    """Row-wise SE(2) composition of float64 (..., 3) pose arrays (x_m, y_m, yaw_rad)."""
    a = np.asarray(a_from_b, dtype=np.float64)
    b = np.asarray(b_from_c, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.float64)
    out[..., 0] = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    out[..., 1] = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    out[..., 2] = np.angle(np.exp(1j * (a[..., 2] + b[..., 2])))
    return out


PoseSource = Callable[[np.ndarray], np.ndarray]


def poses_from(source: Any) -> PoseSource:
    """Turns a :class:`k2pi.DeadReckoner` (or any ``t_s -> (n, 3)`` callable) into a pose
    function ``world_from_vehicle(t_s)``."""
    if hasattr(source, "poses_at"):
        return lambda t: source.poses_at(np.ascontiguousarray(t, dtype=np.float64))[0]
    if callable(source):
        return source
    raise InvalidInputError("poses must be a DeadReckoner or a callable t_s -> (n, 3) poses")


@dataclass
class IntegratedImage:
    """The result of :func:`integrate_scans`: mean power (dB, NaN = empty), per-cell counts,
    the grid, and the track (world_from_vehicle at each scan's mid time)."""

    mean_db: np.ndarray
    mean_linear: np.ndarray
    counts: np.ndarray
    integrator: SpatialIntegrator
    track: np.ndarray
    scans_used: int


def integrate_scans(
    scans: Sequence[PolarScan],
    poses: Any,
    *,
    width: int = 1024,
    cell_m: float = 0.2,
    n_scans: int | None = 10,
    distance_m: float | None = None,
    centre_xy_m: tuple[float, float] | None = None,
    vehicle_from_radar: tuple[float, float, float] = (0.0, 0.0, 0.0),
    motion_compensation: bool = True,
    db_per_unit: float | None = None,
    max_azimuth_gap_rad: float | None = None,
    gate_min_m: float | None = None,
) -> IntegratedImage:
    """Integrates the **last** scans of ``scans`` (``n_scans`` of them, default 10, or as many
    as cover ``distance_m`` of travel when given) into one north-oriented grid, averaging in
    linear power with per-cell counts. Each azimuth is placed with its own pose
    (``poses(t_s)`` at that azimuth's time, composed with ``vehicle_from_radar``) unless
    ``motion_compensation=False`` (then every azimuth uses the scan's mid-time pose).
    The grid is centred on the last scan's position unless ``centre_xy_m`` is given."""
    if len(scans) == 0:
        raise InvalidInputError("integrate_scans: no scans")
    pose_fn = poses_from(poses)
    mids = np.array([0.5 * (s.t_s[0] + s.t_s[-1]) for s in scans], dtype=np.float64)
    track_all = pose_fn(mids)
    if distance_m is not None:
        if not distance_m > 0:
            raise InvalidInputError(f"distance_m must be > 0, got {distance_m}")
        steps = np.hypot(np.diff(track_all[:, 0]), np.diff(track_all[:, 1]))
        travelled = np.concatenate([[0.0], np.cumsum(steps[::-1])])  # from the last scan back
        k = int(np.searchsorted(travelled, distance_m)) + 1
        chosen = list(range(max(0, len(scans) - k), len(scans)))
    else:
        k = len(scans) if n_scans is None else int(n_scans)
        if k < 1:
            raise InvalidInputError(f"n_scans must be >= 1, got {n_scans}")
        chosen = list(range(max(0, len(scans) - k), len(scans)))
    track = track_all[chosen]
    cx, cy = centre_xy_m if centre_xy_m is not None else (float(track[-1, 0]), float(track[-1, 1]))
    integ = SpatialIntegrator(width, cell_m, centre_x_m=cx, centre_y_m=cy)
    mount = np.asarray(vehicle_from_radar, dtype=np.float64)
    for idx in chosen:
        s = scans[idx]
        if motion_compensation:
            wfv = pose_fn(s.t_s)
        else:
            wfv = pose_fn(np.array([mids[idx]]))[:1]
        wfr = np.ascontiguousarray(compose_poses(wfv, mount[None, :]))
        if wfr.shape[0] == 1:
            wfr = np.ascontiguousarray(wfr[0])
        plan = integ.plan(
            s.range_m, s.azimuth_rad, wfr, max_azimuth_gap_rad=max_azimuth_gap_rad, gate_min_m=gate_min_m
        )
        dpu = s.db_per_unit if db_per_unit is None else db_per_unit
        integ.add(plan, s.power, scale="db", db_per_unit=dpu)
    return IntegratedImage(
        mean_db=integ.mean_db(),
        mean_linear=integ.mean_linear(),
        counts=integ.counts(),
        integrator=integ,
        track=track,
        scans_used=len(chosen),
    )


def equivalent_number_of_looks(linear_power: np.ndarray) -> float:
    """ENL = mean² / variance of the finite values (linear power) of a homogeneous region."""
    from k2pi._core import equivalent_number_of_looks as _enl

    return float(_enl(np.ascontiguousarray(linear_power, dtype=np.float32)))


__all__ = [
    "PolarScan",
    "IntegratedImage",
    "scan_from_revolution",
    "integrate_scans",
    "compose_poses",
    "equivalent_number_of_looks",
]
