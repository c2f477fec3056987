"""The Scan-SLAM pipeline (paper §4): one revolution at a time, from beat signals to a pose.

Per revolution (:meth:`ScanSlam.step`):

1. **Sensors.** The revolution's odometer and compass messages go to a
   :class:`k2pi.DeadReckoner` (after a compass *jump* filter, see below). The prediction
   increment of the EKF is the dead-reckoned motion since the previous revolution.
2. **Range processing** (:class:`k2pi.RangeProcessor`) of both ramps, combined without
   Doppler bias with the stationary radial velocity ``−v·cos θ`` of each azimuth (``v`` the
   odometer speed over the revolution).
3. **Imaging.** The last ``imaging.integrate_scans`` polar scans are placed, each azimuth with
   its own dead-reckoned pose, in one *image frame* ``I_k`` attached to the vehicle at the end
   of the revolution and rotated by the current yaw estimate ``ψ_k`` (so the image is north
   up, vehicle at the centre): ``I_k_from_vehicle = (0, 0, ψ_k)``. Spatial integration in
   linear power reduces speckle (:class:`k2pi.SpatialIntegrator`).
4. **Matching** of that image against the stored image of every landmark frame it overlaps
   (nearest first, at most ``matching.max_frames``; old frames included, which is how a loop
   closes). ``matching.method = "rotation"``: a small rotation search around the
   predicted image rotation (:class:`k2pi.RotationSearch`); ``"fourier_mellin"``: log-polar
   rotation estimate (:class:`k2pi.FourierMellin`) for a poor heading prior. The match gives
   ``I_j_from_I_k`` with a 3×3 covariance from the correlation peak, hence the measurement
   ``frame_from_vehicle = (0, 0, −ψ_j) ∘ I_j_from_I_k ∘ (0, 0, ψ_k)``.
5. **EKF** (:class:`k2pi.TrajectoryEkf`, eq. 5): gated update with each accepted match.
6. **Landmark frames.** When the vehicle is ``frames.new_frame_distance_m`` from every frame
   (estimated positions), the state is augmented with the current pose and the current image
   is stored as that frame's scan (the map is auxiliary data, not state).

The global map mosaics the landmark-frame images at their final estimated poses
(:meth:`ScanSlam.global_map`). Anything skipped (a revolution with too few azimuths, a match
with too low PSR, a gated or numerically failed update, a silent odometer, a compass jump) is
counted and logged in :attr:`ScanSlam.events`; the filter then keeps going on prediction.

Conventions: world x east, y north; poses ``(x_m, y_m, yaw_rad)`` ``world_from_vehicle``;
images row 0 at the top, column = image-frame x, rows along −y, frame origin at the image
centre (``docs/imaging.md``, ``docs/slam.md``). Configuration: :class:`PipelineConfig`
(TOML tables ``[range]``, ``[imaging]``, ``[matching]``, ``[frames]``, ``[ekf]``,
``[output]``; ``k2pi dump-config`` prints them).
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from k2pi import small_linalg
from k2pi._core import (
    CartesianPlan,
    DeadReckoner,
    FourierMellin,
    ImageStage,
    Mosaic,
    RadarConfig,
    RangeProcessor,
    RotationSearch,
    ScanImage,
    TrajectoryEkf,
    warp_rigid,
)
from k2pi.errors import InvalidInputError, K2piError
from k2pi.step_log import StepArrays, StepLogWriter, read_step_log, step_arrays

# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RangeStage:
    """``[range]``: range processing of both ramps."""

    window: str = "hann"
    zero_pad_factor: int = 1
    doppler_correction: bool = True  # combine the ramps with the odometer's ego speed


@dataclass(frozen=True)
class ImagingStage:
    """``[imaging]``: the integrated, north-up image matched every revolution."""

    width_px: int = 256  # square image, even
    cell_m: float = 0.8
    integrate_scans: int = 10  # scans averaged into a landmark frame's stored image (speckle reduction; paper: 10 over ~10 m)
    match_scans: int = 1  # scans averaged into the image matched each revolution (1: no relative-pose error inside it; measured best on park seed 0)
    gate_min_m: float = 4.0  # nearer cells are dropped (leakage, the vehicle itself)
    target_height_m: float = 1.5  # typical echo height: slant range → ground range with the radar's mount height
    motion_compensation: bool = True  # each azimuth placed with its own pose
    yaw_profile: str = "radar"  # yaw through a revolution for motion compensation: "radar" (constant rate from the filter) or "compass"
    turn_change_deg: float = 3.0  # "radar" profile: a compass increment this far from the filter's rate is a turn starting/ending
    register_with_estimate: bool = True  # integrate scans at the filter's (radar-corrected) poses, not dead reckoning's
    anchor_scans: bool = True  # with register_with_estimate: a scan keeps its pose relative to the newest landmark frame of its revolution, so an update that moves the frames (a loop closure) moves the scans waiting to be integrated too
    highpass_m: float = 4.0  # subtract a Gaussian blur of this σ (m) from the matched image (0 = off)
    normalise: bool = False  # divide each range ring by its median over azimuth (removes the range law)
    floor_db: float = 0.0  # matched image = max(integrated dB above the ring median, floor_db)
    max_azimuth_gap_deg: float = 4.0  # wider holes in a scan stay empty
    min_azimuth_fraction: float = 0.5  # a revolution with fewer azimuths is not imaged


@dataclass(frozen=True)
class MatchingStage:
    """``[matching]``: the integrated image against the stored landmark-frame images."""

    method: str = "rotation"  # "rotation" (heading prior + search) or "fourier_mellin"
    mode: str = "phase"  # correlation surface: "phase" or "cross"
    window: bool = True  # Hann apodisation of both images before correlating
    rotation_range_deg: float = 1.0  # search ± this around the predicted rotation
    rotation_step_deg: float = 0.5
    refine_steps: int = 2
    # One joint (θ, t) Newton step on the exact cross-correlation after the angle search
    # (docs/slam.md); its θ and t variance factors (on top of covariance_scale).
    rotation_newton: bool = False
    # Score the candidate angles by the phase peak's amplitude at its sub-cell shift, not by
    # its integer cell (which locks the rotation onto the image grid; docs/pipeline.md, Session 14).
    subcell_score: bool = False
    newton_yaw_variance_scale: float = 60.0
    newton_translation_variance_scale: float = 1.5
    downsample: int = 1  # >1: angle search on f×f block averages, then one full-resolution joint (θ, t) Newton step (docs/slam.md)
    min_psr: float = 25.0
    # A match under min_psr: "reject" it, or "ridge": if its peak is elongated (eigenvalue
    # ratio of the peak's translation covariance ≥ ridge_min_anisotropy) and its PSR ≥
    # ridge_min_psr, use it with ridge_along_std_m of extra σ along the ridge
    # (pipeline.ridge_covariance). Off by default: measured on street, docs/pipeline.md.
    ambiguous: str = "reject"
    ridge_min_psr: float = 10.0
    ridge_along_std_m: float = 10.0
    ridge_min_anisotropy: float = 2.0
    covariance_scale: float = 10.0
    min_translation_std_m: float = 0.08  # floor added to the peak-shape covariance (speckle, moving objects)
    min_yaw_std_deg: float = 0.5  # floor on rotation (compass noise inside the images); also rotates the shift
    # The current image's own error in a turn, shared by all its matches of the revolution
    # (σ forward and yaw, vehicle frame; 0 = off): each of the N matches gets N × that
    # covariance added, so that sequential updates count it once. The values are session 5's
    # measurement (0.09-0.14 m, 0.2-0.27° shared by the matches of a revolution turning faster
    # than 3°/s); on by default since session 9, when 48 park runs and field seeds 0-3 showed
    # it more consistent than without (docs/pipeline.md, Session 9).
    turn_image_std_m: float = 0.12
    turn_image_yaw_std_deg: float = 0.25
    turn_rate_deg_s: float = 3.0  # a revolution whose predicted yaw rate exceeds this is "in a turn"
    max_frames: int = 3  # landmark frames matched per revolution (nearest first)
    overlap_distance_m: float = 60.0  # frames farther than this (estimated) are not matched
    min_overlap_cells: float = 0.25  # fraction of the image valid in both images


@dataclass(frozen=True)
class FramesStage:
    """``[frames]``: when a new landmark frame is created."""

    new_frame_distance_m: float = 12.0  # from the nearest existing frame (estimated)
    require_match: bool = True  # only after a revolution whose match was accepted (or the first)
    registration_std_m: float = 0.05  # σ of the stored image's registration to its frame, per axis (shared by all matches against it)
    registration_yaw_std_deg: float = 0.3  # the same for its rotation
    # An image of a single scan (frame 0, drawn at the first revolution) is not integrated: no
    # placement error, but none of its noise averaged. σ of its registration, vehicle axes.
    single_scan_registration_forward_std_m: float = 0.05
    single_scan_registration_lateral_std_m: float = 0.05
    single_scan_registration_yaw_std_deg: float = 0.3
    clone_scan_poses: bool = False  # keep the poses of the scans in the integration window in the EKF (stochastic clones): a stored image is drawn with its scans at their clones' estimates and its frame is their mean, correlated with the filter (measured: lower ATE, worse NEES; docs/pipeline.md, Session 9)


@dataclass(frozen=True)
class EkfStage:
    """``[ekf]``: the trajectory EKF (paper eq. 5) and its motion model."""

    gate_mahalanobis2: float = 16.27  # χ²₃ 99.9 %
    radar_odometry: bool = False  # predict with the scan-to-scan radar increment (yaw) fused with the odometer (translation)
    odometry_min_yaw_std_deg: float = 0.1  # floor added to the scan-to-scan match's yaw σ
    odometry_min_translation_std_m: float = 0.05  # floor added to its translation σ
    state_time: str = "mid"  # the filter's time in a revolution: "mid" (its middle) or "end" (last azimuth)
    # The odometer's error: its scale (a calibration constant: tyre radius, load, slip) is a
    # state of the filter, learnt from the radar matches (estimate_odometer_scale, on by default
    # since session 11: docs/pipeline.md, "Session 11"); what is left is a random walk in the
    # distance (odometer_noise_m_per_sqrt_m) and a floor (odometer_noise_m). Without the scale
    # state, odometer_noise_frac (e.g. 0.02) is a white σ per increment that also has to cover
    # the uncalibrated scale (the default before session 11).
    odometer_noise_frac: float = 0.0  # σ of a distance increment, fraction of it; also the dead reckoning's
    odometer_noise_m_per_sqrt_m: float = 0.01  # a random-walk part of that σ: this·√distance (added in variance)
    odometer_noise_m: float = 0.01  # σ floor of a distance increment (encoder ticks, timing)
    estimate_odometer_scale: bool = True  # the odometer's scale correction κ as a state of the filter (true distance = κ · odometer distance)
    odometer_scale_std: float = 0.03  # prior σ of that correction (a wheel odometer's calibration, tyre radius and load: ±3 %)
    odometer_scale_drift_per_sqrt_m: float = 1e-4  # random walk of the correction (tyre pressure and wear): 0.3 % per km
    lateral_noise_frac: float = 0.01  # σ across the motion, fraction of the distance
    yaw_increment_std_deg: float = 0.7  # compass-difference yaw increment per revolution
    initial_position_std_m: float = 0.01
    initial_yaw_std_deg: float = 2.1  # error of the first compass reading less its constant bias (local disturbance + noise)
    compass_update: bool = False  # also use the compass as an absolute heading observation (see docs/pipeline.md: off by default)
    compass_std_deg: float = 2.0  # σ of one heading observation: the local disturbance (+ smoothed noise), bias excluded
    compass_update_distance_m: float = 50.0  # travel between heading observations, so that their disturbances are ~independent
    # Added to every compass heading (deg, clockwise like the heading) before anything uses
    # it: the magnetic declination and the compass's mounting offset, which are known (what
    # compass_bias_std_deg covers is the rest). 0 = the readings as they are.
    compass_offset_deg: float = 0.0
    compass_bias_std_deg: float = 2.0  # prior σ of the compass's constant bias: unobservable, reported as a rotation of the whole estimate about the start
    compass_smoothing: int = 6  # readings on each side in the heading's local linear fit (0 = raw)
    compass_kink_ratio: float = 0.0  # > 0: one-sided fit where the centred one's residual variance is this many times a side's (turn onsets); 0 = off
    kink_inflation_ratio: float = 0.0  # > 0: where that F-test (this ratio) finds a kink, the yaw increment's variance gets the squared centred-minus-one-sided difference (estimate unchanged); 0 = off
    interpolate_compass: bool = True  # yaw between compass readings interpolated (the reckoner holds the last reading)
    compass_jump_deg: float = 20.0  # a step between consecutive readings larger than this is a jump
    odometer_timeout_s: float = 0.5  # no odometer message for this long: "odometer silent"
    max_speed_mps: float = 4.5  # motion uncertainty while the odometer is silent


@dataclass(frozen=True)
class OutputStage:
    """``[output]``: the global map and figures."""

    map_cell_m: float = 0.5
    map_margin_m: float = 20.0
    pose_marker_interval_s: float = 1.0  # the Fig. 5 crosses


_STAGES: dict[str, type] = {
    "range": RangeStage,
    "imaging": ImagingStage,
    "matching": MatchingStage,
    "frames": FramesStage,
    "ekf": EkfStage,
    "output": OutputStage,
}

_CHOICES: dict[tuple[str, str], tuple[str, ...]] = {
    ("matching", "method"): ("rotation", "fourier_mellin"),
    ("matching", "ambiguous"): ("reject", "ridge"),
    ("imaging", "yaw_profile"): ("radar", "compass"),
    ("ekf", "state_time"): ("mid", "end"),
    ("matching", "mode"): ("phase", "cross"),
    ("range", "window"): ("rect", "hann", "hamming", "blackman", "blackman-harris"),
}

# (lo, hi) inclusive ranges of the numeric keys.
_RANGES: dict[tuple[str, str], tuple[float, float]] = {
    ("range", "zero_pad_factor"): (1, 16),
    ("imaging", "width_px"): (64, 4096),
    ("imaging", "cell_m"): (0.02, 5.0),
    ("imaging", "integrate_scans"): (1, 100),
    ("imaging", "match_scans"): (1, 100),
    ("imaging", "gate_min_m"): (0.0, 50.0),
    ("imaging", "max_azimuth_gap_deg"): (0.5, 90.0),
    ("imaging", "min_azimuth_fraction"): (0.0, 1.0),
    ("imaging", "floor_db"): (-100.0, 100.0),
    ("imaging", "highpass_m"): (0.0, 1000.0),
    ("imaging", "target_height_m"): (-50.0, 50.0),
    ("imaging", "turn_change_deg"): (0.0, 180.0),
    ("matching", "rotation_range_deg"): (0.0, 45.0),
    ("matching", "rotation_step_deg"): (0.01, 10.0),
    ("matching", "refine_steps"): (0, 10),
    ("matching", "downsample"): (1, 16),
    ("matching", "min_psr"): (0.0, 1e6),
    ("matching", "covariance_scale"): (1e-6, 1e6),
    ("matching", "ridge_min_psr"): (0.0, 1e6),
    ("matching", "ridge_along_std_m"): (0.0, 1e4),
    ("matching", "ridge_min_anisotropy"): (1.0, 1e6),
    ("matching", "max_frames"): (1, 64),
    ("matching", "newton_yaw_variance_scale"): (1e-3, 1e4),
    ("matching", "newton_translation_variance_scale"): (1e-3, 1e4),
    ("matching", "turn_image_std_m"): (0.0, 100.0),
    ("matching", "turn_image_yaw_std_deg"): (0.0, 90.0),
    ("matching", "turn_rate_deg_s"): (0.0, 1e4),
    ("matching", "min_translation_std_m"): (0.0, 100.0),
    ("matching", "min_yaw_std_deg"): (0.0, 90.0),
    ("matching", "overlap_distance_m"): (0.0, 1e4),
    ("matching", "min_overlap_cells"): (0.0, 1.0),
    ("frames", "new_frame_distance_m"): (0.1, 1e4),
    ("frames", "registration_std_m"): (0.0, 100.0),
    ("frames", "registration_yaw_std_deg"): (0.0, 90.0),
    ("frames", "single_scan_registration_forward_std_m"): (0.0, 100.0),
    ("frames", "single_scan_registration_lateral_std_m"): (0.0, 100.0),
    ("frames", "single_scan_registration_yaw_std_deg"): (0.0, 90.0),
    ("ekf", "gate_mahalanobis2"): (0.0, 1e9),
    ("ekf", "odometer_noise_frac"): (0.0, 1.0),
    ("ekf", "odometer_noise_m"): (0.0, 10.0),
    ("ekf", "odometer_scale_std"): (0.0, 0.5),
    ("ekf", "odometer_scale_drift_per_sqrt_m"): (0.0, 0.1),
    ("ekf", "odometer_noise_m_per_sqrt_m"): (0.0, 1.0),
    ("ekf", "lateral_noise_frac"): (0.0, 1.0),
    ("ekf", "yaw_increment_std_deg"): (0.0, 90.0),
    ("ekf", "initial_position_std_m"): (0.0, 1e4),
    ("ekf", "initial_yaw_std_deg"): (0.0, 180.0),
    ("ekf", "compass_std_deg"): (1e-3, 180.0),
    ("ekf", "compass_update_distance_m"): (0.0, 1e6),
    ("ekf", "compass_bias_std_deg"): (0.0, 180.0),
    ("ekf", "odometry_min_yaw_std_deg"): (0.0, 90.0),
    ("ekf", "odometry_min_translation_std_m"): (0.0, 100.0),
    ("ekf", "compass_jump_deg"): (1.0, 180.0),
    ("ekf", "compass_offset_deg"): (-180.0, 180.0),
    ("ekf", "compass_smoothing"): (0, 50),
    ("ekf", "compass_kink_ratio"): (0.0, 1e6),
    ("ekf", "kink_inflation_ratio"): (0.0, 1e6),
    ("ekf", "odometer_timeout_s"): (0.01, 1e3),
    ("ekf", "max_speed_mps"): (0.0, 100.0),
    ("output", "map_cell_m"): (0.05, 10.0),
    ("output", "map_margin_m"): (0.0, 1e3),
    ("output", "pose_marker_interval_s"): (0.01, 1e4),
}


@dataclass(frozen=True)
class PipelineConfig:
    """All pipeline stages. Build from TOML with :meth:`from_toml` / :meth:`from_dict`
    (unknown tables and keys are errors that name them), print with :meth:`to_toml`."""

    range: RangeStage = field(default_factory=RangeStage)
    imaging: ImagingStage = field(default_factory=ImagingStage)
    matching: MatchingStage = field(default_factory=MatchingStage)
    frames: FramesStage = field(default_factory=FramesStage)
    ekf: EkfStage = field(default_factory=EkfStage)
    output: OutputStage = field(default_factory=OutputStage)

    @staticmethod
    def tables() -> list[str]:
        return list(_STAGES)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, ignore: Iterable[str] = ("radar",)) -> PipelineConfig:
        """Validated configuration from a dict of tables; tables in ``ignore`` belong to other
        stages (the ``[radar]`` table is the :class:`k2pi.RadarConfig`)."""
        ignore = set(ignore)
        kwargs: dict[str, Any] = {}
        for table, values in data.items():
            if table in ignore:
                continue
            if table not in _STAGES:
                raise InvalidInputError(
                    f"unknown configuration table [{table}]; allowed: {', '.join(sorted(set(_STAGES) | ignore))}"
                )
            if not isinstance(values, dict):
                raise InvalidInputError(f"[{table}] must be a table, got {type(values).__name__}")
            stage_cls = _STAGES[table]
            allowed = {f.name: f for f in fields(stage_cls)}
            checked: dict[str, Any] = {}
            for key, value in values.items():
                if key not in allowed:
                    raise InvalidInputError(
                        f"unknown key {key!r} in [{table}]; allowed keys: {', '.join(allowed)}"
                    )
                default = allowed[key].default
                checked[key] = _check_value(table, key, value, default)
            kwargs[table] = stage_cls(**checked)
        cfg = cls(**kwargs)
        if cfg.imaging.width_px % 2:
            raise InvalidInputError(f"imaging.width_px = {cfg.imaging.width_px} must be even")
        f = cfg.matching.downsample
        if cfg.imaging.width_px % (2 * f) or cfg.imaging.width_px // f < 8:
            raise InvalidInputError(
                f"matching.downsample = {f} must divide imaging.width_px = {cfg.imaging.width_px} "
                "into an even width of at least 8"
            )
        return cfg

    @classmethod
    def from_toml(cls, text: str) -> PipelineConfig:
        import tomllib

        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InvalidInputError(f"configuration is not valid TOML: {exc}") from exc
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {t: {f.name: getattr(getattr(self, t), f.name) for f in fields(_STAGES[t])} for t in _STAGES}

    def to_toml(self) -> str:
        out: list[str] = []
        for table, cls_ in _STAGES.items():
            out.append(f"[{table}]")
            doc = (cls_.__doc__ or "").strip()
            if doc:
                out.append(f"# {doc}")
            stage = getattr(self, table)
            for f in fields(cls_):
                out.append(f"{f.name} = {_toml_value(getattr(stage, f.name))}")
            out.append("")
        return "\n".join(out)

    def with_overrides(self, **tables: dict[str, Any]) -> PipelineConfig:
        """A copy with some keys replaced, e.g. ``with_overrides(matching={"method": "fourier_mellin"})``."""
        d = self.to_dict()
        for t, vals in tables.items():
            if t not in d:
                raise InvalidInputError(f"unknown configuration table [{t}]")
            d[t].update(vals)
        return PipelineConfig.from_dict(d)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _check_value(table: str, key: str, value: Any, default: Any) -> Any:
    name = f"{table}.{key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InvalidInputError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise InvalidInputError(f"{name} must be a string, got {value!r}")
        choices = _CHOICES.get((table, key))
        if choices and value not in choices:
            raise InvalidInputError(f"{name} = {value!r} is not one of {', '.join(choices)}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInputError(f"{name} must be a number, got {value!r}")
    if isinstance(default, int):
        if isinstance(value, float) and not value.is_integer():
            raise InvalidInputError(f"{name} must be an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value):
        raise InvalidInputError(f"{name} must be finite, got {value!r}")
    lo, hi = _RANGES.get((table, key), (-math.inf, math.inf))
    if not lo <= value <= hi:
        raise InvalidInputError(f"{name} = {value} is out of range: must be in [{lo:g}, {hi:g}]")
    return value


# --------------------------------------------------------------------------------------
# SE(2) helpers (row-wise on (..., 3) arrays)
# --------------------------------------------------------------------------------------


def wrap(a: Any) -> Any:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ∘ b`` for (..., 3) poses."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    out[..., 1] = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    out[..., 2] = wrap(a[..., 2] + b[..., 2])
    return out


def inverse(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.empty_like(a)
    out[..., 0] = -c * a[..., 0] - s * a[..., 1]
    out[..., 1] = s * a[..., 0] - c * a[..., 1]
    out[..., 2] = wrap(-a[..., 2])
    return out


def _rotation_floor(z: np.ndarray, sigma_rad: float) -> np.ndarray:
    """Covariance of a relative pose ``z = frame_from_vehicle`` whose images are rotated
    against each other by an error of σ (rad) about the frame's origin: σ² on the angle, the
    translation moved sideways by ``|t|·σ`` (measured: the errors of matches against older
    frames are ``(ε, |t|·ε)``), the two correlated."""
    sy2 = sigma_rad * sigma_rad
    zt = np.asarray(z, dtype=np.float64)[:2]
    dist = float(np.hypot(*zt))
    perp = np.array([-zt[1], zt[0]]) / dist if dist > 1e-9 else np.zeros(2)
    out = np.zeros((3, 3))
    out[:2, :2] = dist * dist * sy2 * np.outer(perp, perp)
    out[2, 2] = sy2
    out[:2, 2] = out[2, :2] = dist * sy2 * perp
    return out


def ridge_covariance(r: np.ndarray, r_peak: np.ndarray, along_std_m: float, min_anisotropy: float) -> np.ndarray | None:
    """The covariance of an *ambiguous* match (PSR under ``matching.min_psr``) whose
    correlation peak is a ridge — e.g. along a street between two façades, where the
    translation across the street is well defined and the one along it is not: ``r`` (the
    match's 3×3 covariance, floors included) plus ``along_std_m``² along the ridge, the
    direction of the largest translation variance of the peak-shape covariance ``r_peak``
    (the inverse Hessian of the surface at the peak). The filter then takes the across-street
    translation and the rotation from the match and leaves the along-street motion to dead
    reckoning. None (reject the match) when the peak is not elongated: its 2×2 translation
    covariance's eigenvalue ratio under ``min_anisotropy``."""
    t = 0.5 * (np.asarray(r_peak, dtype=np.float64)[:2, :2] + np.asarray(r_peak, dtype=np.float64)[:2, :2].T)
    if not np.all(np.isfinite(t)):
        return None
    w, v = small_linalg.eigh2(t)
    if not w[0] > 0 or w[1] < min_anisotropy * w[0]:
        return None
    d = v[:, 1]
    out = np.array(r, dtype=np.float64, copy=True)
    out[:2, :2] += along_std_m**2 * np.outer(d, d)
    return 0.5 * (out + out.T)


def shared_error_covariance(z: np.ndarray, shared_vehicle: np.ndarray, n: int) -> np.ndarray:
    """What to add to the covariance of each of ``n`` relative measurements ``z`` =
    ``frame_from_vehicle`` of one revolution that share one error w ~ N(0, ``shared_vehicle``)
    of the current image (vehicle frame: forward, lateral, yaw), so that ``n`` sequential
    updates that take them as independent count w once: ``n · A Σ Aᵀ``, A = blockdiag(R(z_yaw), 1)
    (z ∘ w moves z's translation by R(z_yaw)·w_t). With equal covariances R the information of
    the ``n`` inflated measurements, n (R + nΣ)⁻¹ = (R/n + Σ)⁻¹, is exactly that of the ``n``
    correlated ones (tests/test_pipeline_nees.py)."""
    a = _rot3(float(z[2]))
    return n * small_linalg.sandwich(a, shared_vehicle)


def _line_fit(t: np.ndarray, y: np.ndarray, min_points: int = 3) -> tuple[float, float] | None:
    """Least-squares line through (t, y): (its value at t = 0, the residual variance per degree
    of freedom), or None with fewer than ``min_points`` points."""
    if len(t) < max(3, min_points) or not np.ptp(t) > 0:
        return None
    a, _, rss = small_linalg.line_fit(t, y)
    return a, rss / (len(t) - 2)


def _rot3(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------


#: Seconds of dead-reckoning history kept behind the filter's time (queries reach back at most
#: one revolution; the rest is margin). Older records are dropped each revolution.
DR_HISTORY_S = 10.0


def relative_pose(ekf: Any, j: int) -> tuple[np.ndarray, np.ndarray]:
    """(frame_from_vehicle (3,), its 3×3 covariance) of landmark frame ``j`` in the filter's
    current state: z = inverse(F) ∘ V, Σ = J P Jᵀ over the joint (vehicle, frame) block of the
    covariance, J = [∂z/∂V, ∂z/∂F]; with z = (R(−ψ_F)(p_V − p_F), ψ_V − ψ_F):
    ∂z/∂V = blockdiag(R(−ψ_F), 1), ∂z/∂F = [[−R(−ψ_F), (z_y, −z_x)ᵀ], [0 0 −1]]
    (``TrajectoryEkf.relative_pose``: reads the four 3×3 blocks, O(1) in the number of frames)."""
    z, cov = ekf.relative_pose(int(j))
    cov = np.asarray(cov, dtype=np.float64)
    return np.array(z, dtype=np.float64), 0.5 * (cov + cov.T)


def anchored_poses(
    poses: np.ndarray, anchors: np.ndarray, relative: np.ndarray, frame_poses: dict[int, np.ndarray] | Any,
) -> np.ndarray:
    """The frame-smoothed poses: row i is ``frame_poses[anchors[i]] ∘ relative[i]`` (the pose
    relative to the newest landmark frame of its time, at that frame's estimate in
    ``frame_poses``, e.g. the final one), or ``poses[i]`` unchanged where ``anchors[i] < 0``
    (no frame yet, or an old log without the fields). ``frame_poses``: anything indexable by a
    frame index giving world_from_frame (3,)."""
    out = np.array(poses, dtype=np.float64, copy=True).reshape(-1, 3)
    for i, a in enumerate(np.asarray(anchors, dtype=np.int64)):
        if a >= 0:
            out[i] = compose(np.asarray(frame_poses[int(a)], dtype=np.float64), np.asarray(relative[i], dtype=np.float64))
    return out


@dataclass
class LandmarkFrame:
    """A landmark frame: its index in the EKF state, its stored image (image frame ``I_j``,
    rotated by ``psi_rad`` from the frame: ``I_j_from_frame = (0, 0, psi_rad)``) and when it
    was made."""

    index: int
    image: np.ndarray
    psi_rad: float
    t_s: float
    revolution: int
    valid_fraction: float
    # Where the stored image came from: the frame's estimate when it was made (the image's
    # drawn origin), and the revolution and drawn world_from_radar of each scan in it.
    pose_at_creation: np.ndarray | None = None
    scan_revolutions: tuple[int, ...] = ()
    scan_poses: np.ndarray | None = None


@dataclass
class StepResult:
    """What one revolution produced."""

    revolution: int
    t_s: float
    pose: np.ndarray  # EKF world_from_vehicle after the update
    covariance: np.ndarray  # its 3×3
    dead_reckoning: np.ndarray  # dead reckoning alone, same time
    true_pose: np.ndarray | None
    matches: list[dict[str, Any]]
    new_frame: int | None
    skipped: str | None  # why the revolution was not imaged/matched (prediction only)
    # The pose relative to the newest landmark frame of this step (after its update and any
    # frame it created): ``anchor`` = that frame's EKF index (None before the first frame),
    # ``relative`` = frame_from_vehicle = inverse(world_from_frame) ∘ world_from_vehicle, both
    # estimates taken right after this revolution; ``relative_covariance`` its 3×3 from the
    # joint 6×6 (vehicle, frame) block of the filter's covariance. A global rotation of the
    # whole estimate does not change it, so no compass-bias "consider" term enters. Re-placed
    # at the frame's final estimate this is the frame-smoothed trajectory
    # (:meth:`ScanSlam.smoothed_trajectory`).
    anchor: int | None = None
    relative: np.ndarray | None = None
    relative_covariance: np.ndarray | None = None
    # The same relative to the gauge, the vehicle's pose at the revolution that made landmark
    # frame 0 (the run's first frame; ``ScanSlam.gauge_index``: an exact clone of that pose in
    # the state, since frame 0 itself is its image's pose, off the vehicle's by the image's
    # registration error), for the gauge-fixed NEES (``report.json`` ``metrics.nees_gauge_fixed``):
    # ``gauge_relative`` = gauge_from_vehicle, ``gauge_covariance`` its 3×3 from the joint
    # (vehicle, gauge) block. None before frame 0 exists.
    gauge_relative: np.ndarray | None = None
    gauge_covariance: np.ndarray | None = None


class ScanSlam:
    """The Scan-SLAM pipeline over a stream of revolutions (simulator ``Revolution`` or
    :class:`k2pi.recording.RecordedRevolution`). Call :meth:`step` per revolution or
    :meth:`run` over an iterable; read :attr:`results`, :attr:`events`, :meth:`global_map`.

    Per-revolution results: by default :attr:`results` is a list of every
    :class:`StepResult` (for scripts and short runs). ``step_log=PATH`` also appends each
    result to a JSON-lines file as it is produced (:mod:`k2pi.step_log`, flushed every
    revolution: a run stopped at any point leaves every result on disk). With a step log,
    ``keep_results=N`` keeps only the last ``N`` in :attr:`results` (a ``deque``) so memory
    stays bounded over any run length (what ``k2pi process`` / ``k2pi live`` do);
    :meth:`trajectory`, :meth:`result_arrays`, :meth:`all_results` and the map still cover
    the whole run (read back from the log). :attr:`n_results` counts every result.
    """

    def __init__(
        self,
        radar: RadarConfig,
        config: PipelineConfig | None = None,
        *,
        initial_pose: tuple[float, float, float] | None = None,
        step_log: str | os.PathLike[str] | None = None,
        keep_results: int | None = None,
    ) -> None:
        if keep_results is not None:
            if isinstance(keep_results, bool) or not isinstance(keep_results, int) or keep_results < 0:
                raise InvalidInputError(f"keep_results must be None or an integer ≥ 0, got {keep_results!r}")
            if step_log is None:
                raise InvalidInputError(
                    "keep_results needs a step_log: the results older than the window would be lost "
                    "(the trajectory and the outputs are read back from the log)"
                )
        self.radar = radar
        self.config = config or PipelineConfig()
        c = self.config
        self.processor = RangeProcessor(radar, c.range.window, c.range.zero_pad_factor)
        self.range_m = np.ascontiguousarray(self.processor.range_axis_m, dtype=np.float64)
        self._initial_pose = initial_pose
        self.ekf: TrajectoryEkf | None = None
        self.dr: DeadReckoner | None = None
        self.frames: list[LandmarkFrame] = []
        # EKF index of the gauge: an exact clone of the vehicle pose at frame 0's revolution,
        # made with frame 0 and never measured. Frame 0 itself is its image's pose, which the
        # registration error (frames.registration_*) moves off the vehicle's; the gauge-fixed
        # NEES compares with the true pose of that revolution, so it must be taken against the
        # vehicle's pose there, not the image's (docs/pipeline.md, "Session 11").
        self._gauge_index: int | None = None
        self.results: list[StepResult] | deque[StepResult] = [] if keep_results is None else deque(maxlen=keep_results)
        self.n_results = 0  # every result produced (results may hold only the last ones)
        self._recent: deque[StepResult] = deque(maxlen=2)  # what the pipeline itself reads back
        self._xy_lo = np.full(2, np.inf)  # running bounds of the estimated positions (the map's extent)
        self._xy_hi = np.full(2, -np.inf)
        self._step_log: StepLogWriter | None = None
        if step_log is not None:
            self._step_log = StepLogWriter(step_log)
        self.events: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {}
        self.timings_s: dict[str, float] = {}
        self._scans: deque[ScanImage] = deque(maxlen=max(c.imaging.integrate_scans, c.imaging.match_scans))
        # Per scan in _scans: (landmark frame index, frame_from_radar) or None (imaging.anchor_scans).
        self._scan_anchors: deque[tuple[int, np.ndarray] | None] = deque(maxlen=self._scans.maxlen)
        # Per scan in _scans with frames.clone_scan_poses: (EKF frame slot holding the scan's
        # vehicle pose, vehicle_from_radar) or None; slots of scans that left are reused.
        self._scan_clones: deque[tuple[int, np.ndarray] | None] = deque(maxlen=self._scans.maxlen)
        self._free_clone_slots: list[int] = []
        self._scan_revs: deque[int] = deque(maxlen=self._scans.maxlen)
        n_az = radar.azimuths_per_revolution
        self._plan = CartesianPlan(
            self.range_m, np.arange(n_az) * (2 * math.pi / n_az), c.imaging.width_px, c.imaging.cell_m,
            frame="world", gate_min_m=c.imaging.gate_min_m,
            max_azimuth_gap_rad=math.radians(c.imaging.max_azimuth_gap_deg),
        )
        self._prev_t: float | None = None
        self._prev_tref = 0.0
        self._compass_travel_m = 0.0
        self._start_xy = np.zeros(2)
        self._prev_image: tuple[np.ndarray, float] | None = None
        self._odo_searcher: Any = None
        self._prev_dr: np.ndarray | None = None
        self._last_odo_t: float | None = None
        self._last_heading: float | None = None
        self._compass_offset = 0.0
        self._compass_hist_t = np.zeros(0)
        self._compass_hist_h = np.zeros(0)
        # |centred − one-sided| heading fit where a kink was detected (ekf.kink_inflation_ratio).
        self._kink_t = np.zeros(0)
        self._kink_dev = np.zeros(0)
        self._kink_prev_rad = 0.0
        self._rate_radps = 0.0  # the predicted yaw rate of the revolution being matched
        self._searchers: dict[int, Any] = {}
        self._searcher_order: deque[int] = deque()
        w = c.imaging.width_px
        self._mount = np.array([radar.mount_x_m, radar.mount_y_m, 0.0])
        self._half_extent_m = 0.5 * w * c.imaging.cell_m
        self._last_match_ok = True
        self._odo_silent = False
        self._img_anchor: tuple[float, float, float] | None = None
        self._yaw_t = np.zeros(0)
        self._yaw_y = np.zeros(0)
        self._post_hist: deque[tuple[float, float]] = deque(maxlen=2)  # (t_end, posterior yaw)

    # ---- bookkeeping ------------------------------------------------------------------

    def _count(self, key: str, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    def _event(self, kind: str, revolution: int, t_s: float, detail: str) -> None:
        self._count(kind)
        if len(self.events) < 2000:
            self.events.append({"kind": kind, "revolution": revolution, "t_s": round(t_s, 3), "detail": detail})

    def _timed(self, stage: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.timings_s[stage] = self.timings_s.get(stage, 0.0) + (t1 - t0)
        return t1

    # ---- sensors ----------------------------------------------------------------------

    def _start(self, rev: Any, t_first: float) -> None:
        c = self.config.ekf
        if self._initial_pose is not None:
            pose = np.asarray(self._initial_pose, dtype=np.float64)
        else:
            pose = None
            tp = getattr(rev, "true_pose", None)
            if tp is not None and len(tp) and np.all(np.isfinite(tp[0])):
                # Simulated/surveyed start: the position is known; the yaw comes from the compass.
                pose = np.array(tp[0], dtype=np.float64)
            if pose is None:
                pose = np.zeros(3)
            comp = _structured(rev, "compass")
            if len(comp):
                pose[2] = wrap(np.pi / 2 - float(self._headings_rad(comp)[0]))
        cov = np.diag([c.initial_position_std_m**2, c.initial_position_std_m**2, math.radians(c.initial_yaw_std_deg) ** 2])
        cov = cov + np.eye(3) * 1e-12
        self._start_xy = np.array(pose[:2], dtype=np.float64)
        fcov = cov.copy()
        if not c.compass_update:
            # Without heading observations the filter runs in its own frame, the one its
            # initial yaw defines: nothing it observes can see a rotation of the whole
            # estimate, and a large global-yaw variance inside an EKF makes its linearised
            # relative updates inconsistent (spurious information; measured on park seed 0:
            # 3x the ATE, gated matches). The initial yaw error is reported instead, as a
            # rotation about the start (_reported_covariance).
            fcov[2, 2] = 1e-12
        if c.estimate_odometer_scale:
            # State: pose, then κ (true distance = κ · odometer distance), prior 1 ± σ.
            self.ekf = TrajectoryEkf(
                tuple(float(v) for v in pose), fcov, params=[1.0], params_covariance=np.array([[c.odometer_scale_std**2 + 1e-12]])
            )
        else:
            self.ekf = TrajectoryEkf(tuple(float(v) for v in pose), fcov)
        self.ekf.gate_mahalanobis2 = c.gate_mahalanobis2
        self.dr = DeadReckoner(
            t0_s=float(t_first),
            initial_pose=(float(pose[0]), float(pose[1]), float(pose[2])),
            initial_covariance=cov,
            odometer_noise_frac=c.odometer_noise_frac,
            odometer_noise_m=c.odometer_noise_m,
            compass_noise_rad=math.radians(c.yaw_increment_std_deg) / math.sqrt(2.0),
        )
        self._prev_t = float(t_first)
        self._prev_dr = pose.copy()
        self._last_odo_t = float(t_first)

    def _push_sensors(self, rev: Any, index: int, t_end: float) -> None:
        assert self.dr is not None
        odo = _structured(rev, "odometer")
        comp = _structured(rev, "compass")
        span0, span1 = self.dr.span_s
        # Messages must be in time order and after what the reckoner has; drop the rest.
        if len(odo):
            t = np.asarray(odo["t_s"], dtype=np.float64)
            d = np.asarray(odo["distance_m"], dtype=np.float64)
            ok = np.isfinite(t) & np.isfinite(d) & (t >= span1) & (np.abs(d) < 50.0)
            if not ok.all():
                self._event("odometer_message_dropped", index, float(span1), f"{int((~ok).sum())} odometer messages out of order or invalid")
            t, d = t[ok], d[ok]
            order = np.argsort(t, kind="stable")
            t, d = t[order], d[order]
            keep = np.concatenate([[True], np.diff(t) > 0]) if len(t) else np.zeros(0, bool)
            t, d = t[keep], d[keep]
        else:
            t = d = np.zeros(0)
        if len(comp):
            tc = np.asarray(comp["t_s"], dtype=np.float64)
            h = self._headings_rad(comp)
            ok = np.isfinite(tc) & np.isfinite(h) & (tc >= span1)
            tc, h = tc[ok], h[ok]
            order = np.argsort(tc, kind="stable")
            tc, h = tc[order], h[order]
            keep = np.concatenate([[True], np.diff(tc) > 0]) if len(tc) else np.zeros(0, bool)
            tc, h = tc[keep], h[keep]
            h = self._dejump(h, tc, index)
            h = self._smooth_compass(tc, h)
            self._track_yaw(tc, h)
        else:
            tc = h = np.zeros(0)
        coasting = False
        if len(t) == 0 and self._last_odo_t is not None and t_end - self._last_odo_t > self.config.ekf.odometer_timeout_s:
            # Odometer silent: coast at the radar-estimated speed so that the images can still
            # be placed; the matches correct the speed, the next revolution coasts at that.
            v = min(self._radar_speed_mps(), self.config.ekf.max_speed_mps)
            t_from = max(self._last_odo_t, span1)
            t = np.arange(t_from + 0.02, t_end + 1e-9, 0.02)
            d = np.full(len(t), v * 0.02)
            coasting = True
        if len(t) or len(tc):
            self.dr.push_streams(
                np.ascontiguousarray(t), np.ascontiguousarray(d), np.ascontiguousarray(tc), np.ascontiguousarray(h)
            )
        if len(t) and not coasting:
            self._last_odo_t = float(t[-1])

    def _smooth_compass(self, t: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Local linear fit of the heading over ``ekf.compass_smoothing`` readings on each side
        (this revolution's and the previous ones; one-sided at the end of the revolution): the
        white noise of one reading would otherwise rotate the whole image. A straight-line fit
        has no lag at a constant turn rate."""
        k = self.config.ekf.compass_smoothing
        if k <= 0 or len(h) == 0:
            return h
        prev_t = self._compass_hist_t
        prev_h = self._compass_hist_h
        # Unwrap across the history and this batch.
        all_t = np.concatenate([prev_t, t])
        raw = np.concatenate([prev_h, h])
        u = np.unwrap(raw)
        out = np.empty(len(h))
        n0 = len(prev_t)
        kink = self.config.ekf.compass_kink_ratio
        infl = self.config.ekf.kink_inflation_ratio
        dev = np.zeros(len(h))
        for i in range(len(h)):
            c = n0 + i
            a = max(0, c - k)
            b = min(len(u), c + k + 1)
            fit = _line_fit(all_t[a:b] - all_t[c], u[a:b])
            if fit is None:
                out[i] = u[c]
                continue
            out[i] = fit[0]
            if infl > 0 or kink > 0:
                # A turn starting or ending inside the window (a kink in the heading): a line
                # through it is off at the centre by ≈ ω·h/4 (3° for a 24°/s turn starting at
                # the reading, h = 0.6 s; measured: +2.5-3.3° at each turn onset of park). The
                # one-sided fit on the straight side tells it: an F-test of the centred fit's
                # residual variance against the better side's, at each option's ratio.
                sides = [f for f in (_line_fit(all_t[a:c + 1] - all_t[c], u[a:c + 1], 4), _line_fit(all_t[c:b] - all_t[c], u[c:b], 4)) if f is not None]
                if sides:
                    best = min(sides, key=lambda f: f[1])
                    if infl > 0 and fit[1] > infl * max(best[1], 1e-12):
                        dev[i] = abs(fit[0] - best[0])  # ekf.kink_inflation_ratio: the variance
                    if kink > 0 and fit[1] > kink * max(best[1], 1e-12):
                        out[i] = best[0]  # ekf.compass_kink_ratio: take the one-sided fit
        self._compass_hist_t = all_t[-k:].copy()
        self._compass_hist_h = raw[-k:].copy()
        if infl > 0:
            self._kink_t = np.concatenate([self._kink_t, t])[-64:]
            self._kink_dev = np.concatenate([self._kink_dev, dev])[-64:]
        return np.mod(out, 2 * np.pi)

    def _headings_rad(self, comp: np.ndarray) -> np.ndarray:
        """The compass messages' headings (rad, clockwise from north) as the pipeline uses
        them: each plus ``ekf.compass_offset_deg`` (declination and mounting offset)."""
        return np.asarray(comp["heading_rad"], dtype=np.float64) + math.radians(self.config.ekf.compass_offset_deg)

    def _dejump(self, h: np.ndarray, t: np.ndarray, index: int) -> np.ndarray:
        """Removes compass jumps: a step between consecutive readings above
        ``ekf.compass_jump_deg`` is taken as a disturbance, not motion, and is subtracted
        from every later reading (an offset that two opposite jumps cancel)."""
        thr = math.radians(self.config.ekf.compass_jump_deg)
        out = np.empty_like(h)
        for i, hi in enumerate(h):
            if self._last_heading is not None:
                step = float(wrap(hi - self._last_heading))
                if abs(step) > thr:
                    self._compass_offset = float(wrap(self._compass_offset + step))
                    self._event(
                        "compass_jump", index, float(t[i]),
                        f"heading stepped {math.degrees(step):+.1f} deg between readings; offset now {math.degrees(self._compass_offset):+.1f} deg",
                    )
            self._last_heading = float(hi)
            out[i] = (hi - self._compass_offset) % (2 * np.pi)
        return out

    def _track_yaw(self, t: np.ndarray, h: np.ndarray) -> None:
        """Keeps the (filtered) compass yaw readings for :meth:`_yaw_at`."""
        if len(t) == 0:
            return
        y = np.pi / 2 - np.asarray(h, dtype=np.float64)
        prev = self._yaw_y[-1:] if len(self._yaw_y) else y[:1]
        y = np.unwrap(np.concatenate([prev, y]))[1:]
        self._yaw_t = np.concatenate([self._yaw_t, np.asarray(t, dtype=np.float64)])[-64:]
        self._yaw_y = np.concatenate([self._yaw_y, y])[-64:]

    def _yaw_at(self, t: np.ndarray) -> np.ndarray | None:
        """The compass yaw at the times ``t``, linearly interpolated between readings and
        extrapolated (≤ 0.15 s) at the rate of the last two. The reckoner holds the last
        reading until the next one: at the 24°/s of a tight turn a 10 Hz compass is then up
        to 2.4° stale, which rotates the scan images and the predicted increment."""
        ty, yy = self._yaw_t, self._yaw_y
        if len(ty) == 0:
            return None
        t = np.asarray(t, dtype=np.float64)
        out = np.interp(t, ty, yy)
        if len(ty) >= 2 and ty[-1] > ty[-2]:
            rate = (yy[-1] - yy[-2]) / (ty[-1] - ty[-2])
            late = t > ty[-1]
            out[late] = yy[-1] + rate * np.minimum(t[late] - ty[-1], 0.15)
        return wrap(out)

    def _reckoned_poses(self, t: np.ndarray) -> np.ndarray:
        """Dead-reckoned poses (odometer + compass) at the times ``t`` (clamped to its span),
        the yaw interpolated between compass readings (:meth:`_yaw_at`)."""
        assert self.dr is not None
        s0, s1 = self.dr.span_s
        tt = np.clip(np.ascontiguousarray(t, dtype=np.float64), s0, s1)
        p = self.dr.poses_at(np.ascontiguousarray(tt))[0]
        if self.config.ekf.interpolate_compass:
            y = self._yaw_at(np.asarray(t, dtype=np.float64))
            if y is not None:
                p = p.copy()
                p[:, 2] = y
        return p

    def _dr_poses(self, t: np.ndarray) -> np.ndarray:
        """The poses the scan images are built with: the dead-reckoned positions, and, when
        ``imaging.yaw_profile = "radar"``, a yaw that turns at a constant rate through the
        revolution, anchored at the dead-reckoned yaw at its end. The compass's white noise
        (0.5° per reading) would otherwise rotate the scan about its mid time relative to the
        end of the revolution by ≈ 0.5°, an error no later match can see."""
        p = self._reckoned_poses(t)
        a = self._img_anchor
        if a is not None:
            t_end, yaw_end, rate = a
            p = p.copy()
            p[:, 2] = wrap(yaw_end + rate * (np.asarray(t, dtype=np.float64) - t_end))
        return p

    # ---- one revolution ---------------------------------------------------------------

    def step(self, rev: Any) -> StepResult:
        """Processes one revolution; never raises on bad data inside it (it is skipped and
        logged), only on a programming error."""
        c = self.config
        index = int(getattr(rev, "index", self.n_results))
        t_az = np.asarray(getattr(rev, "t_s"), dtype=np.float64)
        t0 = time.perf_counter()
        if t_az.size == 0 or not np.all(np.isfinite(t_az)):
            t_end = (self._prev_t or 0.0) + 1.0 / self.radar.rotation_rate_hz
        else:
            t_end = float(t_az[-1])
        # The filter's time: the middle of the revolution (default) or its end. At the middle,
        # an error in the yaw rate used for motion compensation twists the scan symmetrically
        # instead of rotating it about the end.
        half = 0.5 / self.radar.rotation_rate_hz
        if c.ekf.state_time == "mid":
            t_ref = 0.5 * (float(t_az[0]) + t_end) if t_az.size and np.all(np.isfinite(t_az)) else t_end - half
        else:
            t_ref = t_end
        if self.ekf is None:
            self._start(rev, float(t_az[0]) if t_az.size else 0.0)
            self._prev_tref = float(t_az[0]) if t_az.size else 0.0
        assert self.ekf is not None and self.dr is not None
        if self._prev_t is not None and t_end <= self._prev_t:
            self._event("revolution_out_of_order", index, t_end, f"ends at {t_end:.3f} s, not after {self._prev_t:.3f} s")
            return self._result(index, self._prev_t, [], None, "out of order")
        gap = t_end - (self._prev_t or t_end) - 1.0 / self.radar.rotation_rate_hz
        gap_s = 0.0
        if self.n_results and gap > 0.5 / self.radar.rotation_rate_hz:
            self._event("recording_gap", index, t_end, f"{gap:.2f} s of data missing before this revolution: prediction with inflated covariance")
            self._scans.clear()
            self._scan_anchors.clear()
            self._free_clone_slots.extend(c[0] for c in self._scan_clones if c is not None)
            self._scan_clones.clear()
            self._scan_revs.clear()
            self._prev_image = None
            gap_s = gap

        # 1. sensors and prediction
        self._push_sensors(rev, index, t_end)
        silent = t_end - (self._last_odo_t if self._last_odo_t is not None else t_end)
        odo_silent = silent > c.ekf.odometer_timeout_s
        if odo_silent and not self._odo_silent:
            self._event(
                "odometer_silent", index, t_end,
                f"no odometer message for {silent:.2f} s: coasting at the radar-estimated speed "
                f"{self._radar_speed_mps():.2f} m/s with inflated covariance",
            )
        if odo_silent:
            self._count("revolutions_odometer_silent")
        self._odo_silent = odo_silent
        self._img_anchor = None
        dr_end = self._reckoned_poses(np.array([t_ref]))[0]
        # Bounded memory on long runs: every later dead-reckoning query is inside this or a
        # later revolution, so the reckoner's older history (one record per sensor message)
        # is dropped, keeping DR_HISTORY_S seconds of margin.
        if math.isfinite(t_ref):
            self.dr.forget_before(t_ref - DR_HISTORY_S)
        assert self._prev_dr is not None
        u = compose(inverse(self._prev_dr), dr_end)
        # With the odometer's scale correction κ in the state, the increment's translation is
        # κ̂ times the odometer's, and ∂u/∂κ is the odometer's translation (none while coasting:
        # that distance is the radar's speed, not the odometer's).
        u_jac: np.ndarray | None = None
        if self.ekf.num_params:
            u_jac = np.zeros((1, 3))
            if not odo_silent:
                k = float(self.ekf.params[0])
                u_jac[0, :2] = u[:2]
                u = np.array([k * u[0], k * u[1], u[2]])
        dt = max(t_ref - self._prev_tref, 0.0)
        q = self._motion_covariance(u, dt, odo_silent)
        self._rate_radps = float(u[2]) / dt if dt > 0 else 0.0
        if c.ekf.kink_inflation_ratio > 0:
            # The heading fit through a turn's onset is off by ≈ ω·h/4 at the kink: the yaw
            # increment carries this revolution's fit error minus the previous one's.
            near = np.abs(self._kink_t - t_ref) <= 0.1
            dev_now = float(np.max(self._kink_dev[near])) if near.any() else 0.0
            q = q.copy()
            q[2, 2] += dev_now**2 + self._kink_prev_rad**2
            self._kink_prev_rad = dev_now
            if dev_now > 0:
                self._count("kink_inflations")
        if gap_s > 0:
            # The odometer's increments over the gap are lost with it: any motion up to the
            # top speed is possible.
            q = q + np.diag([(c.ekf.max_speed_mps * gap_s) ** 2, (0.3 * c.ekf.max_speed_mps * gap_s) ** 2, math.radians(5.0) ** 2])
        x_last = np.array(self.ekf.vehicle_pose)
        self._prev_dr = dr_end
        self._prev_t = t_end
        self._prev_tref = t_ref
        self._compass_travel_m += float(math.hypot(u[0], u[1]))
        has_compass = len(_structured(rev, "compass")) > 0
        t0 = self._timed("sensors_predict", t0)

        # 2. range processing
        skip = self._check_revolution(rev, t_az)
        if skip is not None:
            self._predict(u, q, u_jac, dr_end, has_compass, index, t_end)
            self._prev_image = None
            self._event("revolution_skipped", index, t_end, skip)
            return self._result(index, t_ref, [], None, skip, dr_end, rev)
        power, az, t_used = self._range_process(rev, t_az)
        t0 = self._timed("range_processing", t0)
        if self._flat(power):
            why = "no signal: every range bin of every azimuth has the same power (dead front end?)"
            self._predict(u, q, u_jac, dr_end, has_compass, index, t_end)
            self._prev_image = None
            self._event("revolution_skipped", index, t_end, why)
            return self._result(index, t_ref, [], None, why, dr_end, rev)

        # 3. imaging
        self._img_anchor = self._yaw_profile(t_ref, dr_end, u, dt)
        scan = self._scan_image(t_used, az, power)
        wfr_dr = np.array(scan.world_from_radar)
        self._img_anchor = None
        # The image is built at the dead-reckoned prior; its rotation psi_k is only a label
        # (the measurement formula uses it), so it need not be the final prior.
        x_prior = compose(x_last, u)
        if c.imaging.register_with_estimate:
            # The scan is placed at the filter's pose (its within-revolution offset from dead
            # reckoning): older scans then sit at their radar-corrected poses, and the image
            # is not smeared by the compass error accumulated along the integration length.
            self._scans.append(scan.moved(compose(x_prior, compose(inverse(dr_end), wfr_dr))))
            img_ref = x_prior
        else:
            self._scans.append(scan)
            img_ref = dr_end
        self._scan_anchors.append(None)
        if len(self._scan_clones) == self._scan_clones.maxlen and self._scan_clones[0] is not None:
            self._free_clone_slots.append(self._scan_clones[0][0])
        self._scan_clones.append(None)
        self._scan_revs.append(index)
        psi_k = float(x_prior[2])
        image, valid = self._integrated_image(img_ref, psi_k, c.imaging.match_scans)
        self._last_image, self._last_psi = image, psi_k
        t0 = self._timed("imaging", t0)

        # Prediction: the radar's own increment from the previous revolution's image (scan-to-
        # scan odometry) when it matches, fused with the odometer's distance; else dead reckoning.
        if c.ekf.radar_odometry and self._prev_image is not None and valid >= 0.05:
            u, q, gain = self._radar_increment(image, psi_k, u, q, index, t_end)
            if u_jac is not None:
                u_jac = np.array([[*small_linalg.matmul(gain, u_jac[0, :2]), 0.0]])
        self._prev_image = (image, psi_k)
        self._predict(u, q, u_jac, dr_end, has_compass, index, t_end)
        if c.imaging.register_with_estimate:
            x_pred = np.array(self.ekf.vehicle_pose)
            self._scans[-1] = scan.moved(compose(x_pred, compose(inverse(x_prior), np.array(self._scans[-1].world_from_radar))))
            x_prior = x_pred
        t0 = self._timed("odometry_predict", t0)

        # 4-5. matching and updates
        matches = self._match_and_update(image, valid, psi_k, index, t_end)
        t0 = self._timed("matching_update", t0)
        accepted = any(m["accepted"] for m in matches)
        if matches:
            self._last_match_ok = accepted
        x_post = np.array(self.ekf.vehicle_pose)
        self._post_hist.append((t_ref, float(x_post[2])))
        if c.imaging.register_with_estimate:
            # Re-place this revolution's scan at the updated pose for the later images.
            self._scans[-1] = scan.moved(compose(x_post, compose(inverse(x_prior), np.array(self._scans[-1].world_from_radar))))
            img_ref = x_post
            if c.imaging.anchor_scans and self.frames:
                # Until it leaves the integration window the scan follows the newest frame:
                # a loop closure moves the vehicle and, through their correlation, the recent
                # frames by metres; scans left at their old world poses would be stored in
                # the next frame's image that far from where the frame says (measured: the
                # frame after the closure registered 0.5-1.9 m off on park seeds 0-3).
                a = self.frames[-1].index
                self._scan_anchors[-1] = (a, compose(inverse(np.array(self.ekf.frame_pose(a))), np.array(self._scans[-1].world_from_radar)))
            if c.frames.clone_scan_poses:
                slot = self._clone_vehicle(self._free_clone_slots.pop() if self._free_clone_slots else None)
                self._scan_clones[-1] = (slot, compose(inverse(x_post), np.array(self._scans[-1].world_from_radar)))

        # 6. landmark frames
        new_frame = None
        if self._needs_frame() and (not c.frames.require_match or accepted or not self.frames or not matches):
            try:
                stored, psi_j = image, psi_k
                placed: list[tuple[int, np.ndarray]] = []
                if c.imaging.integrate_scans != c.imaging.match_scans or c.imaging.register_with_estimate:
                    psi_j = float(x_post[2]) if c.imaging.register_with_estimate else psi_k
                    stored, valid = self._integrated_image(img_ref, psi_j, c.imaging.integrate_scans, placed)
                fc = c.frames
                if not placed:
                    # The matched image was stored as it is: its scans are where they were drawn.
                    n_m = c.imaging.match_scans
                    placed = [(int(r), np.array(sc.world_from_radar)) for r, sc in zip(list(self._scan_revs)[-n_m:], list(self._scans)[-n_m:])]
                reg = self._registration_covariance(len(placed), float(x_post[2]))
                clones = [cl[0] for cl in list(self._scan_clones)[-c.imaging.integrate_scans:] if cl is not None] if fc.clone_scan_poses else []
                if clones:
                    j = self._augment_from_clones(clones, x_post, reg)
                elif np.any(np.diag(reg) > 0):
                    j = self.ekf.augment(reg)
                else:
                    j = self.ekf.augment()
                if self._gauge_index is None:
                    self._gauge_index = int(self.ekf.augment())
                self.frames.append(LandmarkFrame(
                    j, stored, psi_j, t_ref, index, valid, pose_at_creation=np.array(self.ekf.frame_pose(j)),
                    scan_revolutions=tuple(r for r, _ in placed), scan_poses=np.array([q for _, q in placed]),
                ))
                new_frame = j
            except K2piError as exc:
                self._event("augment_failed", index, t_end, str(exc))
        self._timed("frames", t0)
        return self._result(index, t_ref, matches, new_frame, None, dr_end, rev)

    def _result(
        self, index: int, t_s: float, matches: list[dict[str, Any]], new_frame: int | None,
        skipped: str | None, dr: np.ndarray | None = None, rev: Any = None,
    ) -> StepResult:
        assert self.ekf is not None
        tp = None
        if rev is not None:
            p = getattr(rev, "true_pose", None)
            ta = np.asarray(getattr(rev, "t_s", np.zeros(0)), dtype=np.float64)
            if p is not None and len(p):
                # The true pose at the filter's time (the azimuth nearest it).
                k = int(np.argmin(np.abs(ta - t_s))) if ta.shape == (len(p),) and np.all(np.isfinite(ta)) else len(p) - 1
                if np.all(np.isfinite(p[k])):
                    tp = np.array(p[k], dtype=np.float64)
        pose = np.array(self.ekf.vehicle_pose)
        anchor = rel = rel_cov = g_rel = g_cov = None
        if self.frames:
            anchor = int(self.frames[-1].index)
            rel, rel_cov = relative_pose(self.ekf, anchor)
            assert self._gauge_index is not None  # made with frame 0
            g0 = self._gauge_index
            g_rel, g_cov = (rel, rel_cov) if anchor == g0 else relative_pose(self.ekf, g0)
        r = StepResult(
            revolution=index,
            t_s=t_s,
            pose=pose,
            covariance=self._reported_covariance(),
            dead_reckoning=np.array(dr if dr is not None else self._prev_dr),
            true_pose=tp,
            matches=matches,
            new_frame=new_frame,
            skipped=skipped,
            anchor=anchor,
            relative=rel,
            relative_covariance=rel_cov,
            gauge_relative=g_rel,
            gauge_covariance=g_cov,
        )
        if skipped is None or skipped != "out of order":
            self._keep(r)
        return r

    def _keep(self, r: StepResult) -> None:
        """Stores one result: the window (or list) of :attr:`results`, the last two for the
        pipeline's own use, the step log, the running bounds of the trajectory."""
        self.results.append(r)
        self._recent.append(r)
        self.n_results += 1
        xy = np.asarray(r.pose, dtype=np.float64)[:2]
        self._xy_lo = np.minimum(self._xy_lo, xy)
        self._xy_hi = np.maximum(self._xy_hi, xy)
        if self._step_log is not None:
            self._step_log.write(r)

    def _last_result(self, back: int = 1) -> StepResult | None:
        """The ``back``-th most recent result (1 = the last), or None (at most 2 are kept
        for this, whatever :attr:`results` holds)."""
        return self._recent[-back] if len(self._recent) >= back else None

    def last_result(self) -> StepResult | None:
        """The most recent result (None before the first)."""
        return self._last_result()

    def odometer_scale(self) -> dict[str, float] | None:
        """The filter's estimate of the odometer's scale (``ekf.estimate_odometer_scale``):
        ``correction`` κ (true distance = κ · odometer distance) and its σ ``correction_std``,
        and ``reads_long_pct`` = 100·(1/κ − 1), how much longer than the truth the odometer
        measures. None without the estimate or before the first revolution."""
        if self.ekf is None or not self.ekf.num_params:
            return None
        k = float(self.ekf.params[0])
        return {"correction": k, "correction_std": float(math.sqrt(max(float(self.ekf.params_covariance[0, 0]), 0.0))), "reads_long_pct": 100.0 * (1.0 / k - 1.0)}

    def _yaw_profile(self, t_end: float, dr_end: np.ndarray, u: np.ndarray, dt: float) -> tuple[float, float, float] | None:
        """(t_end, yaw at t_end, yaw rate) of the scan image's yaw profile, or None (the
        dead-reckoned yaw). The rate is the filter's over the previous revolution (radar-
        corrected), unless this revolution's compass increment disagrees with it by more
        than ``imaging.turn_change_deg`` (a turn starts or ends: the compass rate is used)."""
        ci = self.config.imaging
        if ci.yaw_profile != "radar" or dt <= 0:
            return None
        rate_c = float(u[2]) / dt
        if len(self._post_hist) < 2:
            return (t_end, float(dr_end[2]), rate_c)
        (ta, ya), (tb, yb) = self._post_hist[0], self._post_hist[-1]
        if tb - ta <= 0 or t_end - tb > 1.5 * dt + 1e-9:
            return (t_end, float(dr_end[2]), rate_c)
        rate_r = float(wrap(yb - ya)) / (tb - ta)
        rate = rate_r if abs(rate_c - rate_r) * dt <= math.radians(ci.turn_change_deg) else rate_c
        return (t_end, float(dr_end[2]), rate)

    def _predict(self, u: np.ndarray, q: np.ndarray, u_jac: np.ndarray | None, dr_end: np.ndarray, has_compass: bool, index: int, t_end: float) -> None:
        """EKF prediction by ``u`` (vehicle frame) with covariance ``q`` (and ``u_jac`` =
        ∂u/∂κ when the filter carries the odometer's scale correction κ), then the compass."""
        assert self.ekf is not None
        c = self.config
        try:
            if u_jac is None:
                self.ekf.predict(tuple(float(v) for v in u), q)
            else:
                drift = c.ekf.odometer_scale_drift_per_sqrt_m**2 * float(math.hypot(u[0], u[1]))
                self.ekf.predict(tuple(float(v) for v in u), q, u_jac, [drift])
        except K2piError as exc:
            self._event("prediction_failed", index, t_end, str(exc))
        if c.ekf.compass_update and has_compass and self._compass_travel_m >= c.ekf.compass_update_distance_m:
            # The compass error is bias + a disturbance correlated over ~25 m + white noise.
            # The bias is the same in every reading: the filter runs in the compass's frame
            # (bias 0) and reports the bias as a rotation of the whole estimate
            # (_reported_covariance). The disturbance is only independent between readings far
            # apart: one observation every compass_update_distance_m of travel.
            self._compass_travel_m = 0.0
            try:
                out = self.ekf.update_heading(float(dr_end[2]), math.radians(c.ekf.compass_std_deg) ** 2)
                self._count("compass_updates" if out.accepted else "compass_updates_gated")
            except K2piError as exc:
                self._event("compass_update_failed", index, t_end, str(exc))

    def _radar_increment(self, image: np.ndarray, psi_k: float, u_dr: np.ndarray, q_dr: np.ndarray, index: int, t_end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The increment ``vehicle_prev_from_vehicle`` measured by matching this revolution's
        image against the previous one's, its yaw from the radar, its translation the
        inverse-variance mean of the radar's and the odometer's; ``(u_dr, q_dr)`` when the
        match is rejected or far from dead reckoning (gate ``ekf.gate_mahalanobis2``). The
        third value is the 2×2 weight of the odometer's translation in the result (I for
        ``u_dr``): the odometer-scale Jacobian passes through it."""
        keep = (u_dr, q_dr, np.eye(2))
        assert self._prev_image is not None
        m = self.config.matching
        cell = self.config.imaging.cell_m
        prev, psi_p = self._prev_image
        if self._odo_searcher is None:
            self._odo_searcher = RotationSearch(
                prev.shape[0], prev.shape[1], mode=m.mode, window=m.window, min_psr=m.min_psr,
                covariance_scale=m.covariance_scale, refine_steps=m.refine_steps, downsample=m.downsample,
                **self._search_options(),
            )
        s = self._odo_searcher
        rho_pred = float(wrap(psi_p + u_dr[2] - psi_k))
        half = math.radians(m.rotation_range_deg)
        step = math.radians(m.rotation_step_deg)
        n = max(1, int(round(2 * half / step)) + 1)
        cand = [rho_pred + (i - (n - 1) / 2) * step for i in range(n)] if n > 1 else [rho_pred]
        try:
            s.set_reference(prev)
            res = s.match(image, cand)
            (mx, my, myaw), mcov = res.reference_from_current(cell)
        except K2piError as exc:
            self._event("odometry_match_failed", index, t_end, str(exc))
            return keep
        if not res.accepted:
            self._count("odometry_rejected_psr")
            return keep
        z = compose(compose(np.array([0.0, 0.0, -psi_p]), np.array([mx, my, myaw])), np.array([0.0, 0.0, psi_k]))
        j = _rot3(-psi_p)
        r = small_linalg.sandwich(j, mcov)
        e = self.config.ekf
        sy = math.radians(e.odometry_min_yaw_std_deg)
        r[:2, :2] += np.eye(2) * e.odometry_min_translation_std_m**2
        r[2, 2] += sy * sy
        r = 0.5 * (r + r.T)
        nu = z - u_dr
        nu[2] = float(wrap(nu[2]))
        try:
            d2 = float(small_linalg.matmul(nu, small_linalg.solve(r + q_dr, nu)))
        except np.linalg.LinAlgError:
            d2 = math.inf
        if not math.isfinite(d2) or d2 > e.gate_mahalanobis2:
            self._count("odometry_gated")
            return keep
        # Fuse: the odometer constrains the translation (the DR yaw, a compass increment, is
        # dropped): information-weighted mean of the two translations.
        mm = small_linalg.matmul
        try:
            wr = small_linalg.inv2(r[:2, :2])
            wd = small_linalg.inv2(q_dr[:2, :2])
            qt = small_linalg.inv2(wr + wd)
        except np.linalg.LinAlgError as exc:
            self._event("odometry_match_failed", index, t_end, f"singular fusion: {exc}")
            return keep
        t = mm(qt, mm(wr, z[:2]) + mm(wd, u_dr[:2]))
        u = np.array([t[0], t[1], z[2]])
        q = np.zeros((3, 3))
        q[:2, :2] = qt
        q[2, 2] = r[2, 2]
        # The radar's yaw/translation correlation, scaled onto the fused translation.
        q[:2, 2] = q[2, :2] = mm(mm(qt, wr), r[:2, 2])
        q = 0.5 * (q + q.T) + np.eye(3) * 1e-12
        self._count("odometry_radar")
        return u, q, mm(qt, wd)

    def _reported_covariance(self) -> np.ndarray:
        """The vehicle's 3×3 covariance in the world frame: the filter's (in the compass's
        frame, bias 0) plus the compass bias b ~ N(0, σ_b²) as a "consider" parameter. The
        bias rotates the whole estimate about the start (whose position is known), which
        nothing the filter observes can see: ∂pose/∂b = (−(y − y₀), x − x₀, 1)."""
        assert self.ekf is not None
        p = np.array(self.ekf.vehicle_covariance)
        e = self.config.ekf
        var = math.radians(e.compass_bias_std_deg) ** 2
        if not e.compass_update:
            var += math.radians(e.initial_yaw_std_deg) ** 2
        sb = math.sqrt(var)
        if sb > 0:
            x, y, _ = self.ekf.vehicle_pose
            dx, dy = x - self._start_xy[0], y - self._start_xy[1]
            # A rotation φ about the start moves the pose by (R(φ) − I)(p − p₀) ≈ Jφ + ½Kφ²:
            # the second-order (radial) term is not negligible far from the start (0.5 m at
            # 160 m for 4.6°); for φ ~ N(0, σ²) its variance is ½σ⁴ K Kᵀ.
            j = np.array([-dy, dx, 1.0])
            k = np.array([-dx, -dy, 0.0])
            p = p + sb * sb * np.outer(j, j) + 0.5 * sb**4 * np.outer(k, k)
        return p

    def _radar_speed_mps(self) -> float:
        """Speed of the EKF estimate over the last revolution (radar-corrected)."""
        a, b = self._last_result(2), self._last_result()
        if a is None or b is None:
            return 0.0
        dt = b.t_s - a.t_s
        return float(math.hypot(*(b.pose[:2] - a.pose[:2])) / dt) if dt > 0 else 0.0

    def _motion_covariance(self, u: np.ndarray, dt: float, odo_silent: bool) -> np.ndarray:
        c = self.config.ekf
        d = float(math.hypot(u[0], u[1]))
        sd2 = (c.odometer_noise_frac * d) ** 2 + c.odometer_noise_m_per_sqrt_m**2 * d + c.odometer_noise_m**2
        sl2 = (c.lateral_noise_frac * d) ** 2 + (0.1 * c.odometer_noise_m) ** 2
        if odo_silent:
            # Coasting: the speed may have changed by up to ~1 m/s² since it was measured.
            sd2 += (0.3 * d + 1.0 * dt) ** 2
            sl2 += (0.1 * d + 0.3 * dt) ** 2
        sy2 = math.radians(c.yaw_increment_std_deg) ** 2
        return np.diag([sd2, sl2, sy2])

    def _check_revolution(self, rev: Any, t_az: np.ndarray) -> str | None:
        spectra = getattr(rev, "spectra", None)
        beats = getattr(rev, "beats", None)
        n_expected = self.radar.azimuths_per_revolution
        if spectra is not None and len(spectra):
            n = int(np.asarray(spectra).shape[0])
        elif beats is not None and np.asarray(beats).ndim == 3 and np.asarray(beats).shape[0] > 0:
            b = np.asarray(beats)
            if b.shape[1:] != (2, self.radar.samples_per_ramp):
                return f"beats have shape {b.shape}, expected (azimuths, 2, {self.radar.samples_per_ramp})"
            n = b.shape[0]
            if t_az.shape != (n,):
                return f"t_s has shape {t_az.shape}, beats {b.shape}"
        else:
            return "no beat frames or spectra"
        if n < self.config.imaging.min_azimuth_fraction * n_expected:
            return f"only {n} of {n_expected} azimuths"
        if not np.all(np.isfinite(t_az)) or np.any(np.diff(t_az) < 0):
            return "azimuth times not finite and increasing"
        enc = np.asarray(getattr(rev, "encoder_angle_rad", np.zeros(0)), dtype=np.float64)
        if (spectra is None or not len(spectra)) and (enc.shape != t_az.shape or not np.all(np.isfinite(enc))):
            return "encoder angles missing or not finite"
        return None

    def _range_process(self, rev: Any, t_az: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        spectra = getattr(rev, "spectra", None)
        rax = getattr(rev, "range_axis_m", None)
        if spectra is not None and len(spectra) and rax is not None and np.array_equal(np.asarray(rax), self.range_m):
            # The recording holds the range spectra already (the radar's own processing).
            return (
                np.ascontiguousarray(spectra, dtype=np.float32),
                np.ascontiguousarray(rev.spectrum_azimuth_rad, dtype=np.float64),
                np.ascontiguousarray(rev.spectrum_t_s, dtype=np.float64),
            )
        beats = np.ascontiguousarray(rev.beats)
        az = np.ascontiguousarray(rev.encoder_angle_rad, dtype=np.float64)
        v_r = None
        if self.config.range.doppler_correction and self.n_results > 0:
            speed = self._speed_mps()
            v_r = np.ascontiguousarray(-speed * np.cos(az))
        power = self.processor.process(beats, v_r)
        return power, az, np.ascontiguousarray(t_az)

    @staticmethod
    def _flat(power: np.ndarray) -> bool:
        """A revolution without signal (constant samples: a dead or saturated front end)."""
        finite = power[np.isfinite(power)]
        return finite.size == 0 or float(np.std(finite)) < 1e-3

    def _speed_mps(self) -> float:
        r = self._last_result()
        if r is None or self._prev_dr is None:
            return 0.0
        dt = self._prev_tref - r.t_s
        if dt <= 0:
            return 0.0
        return float(math.hypot(*(self._prev_dr[:2] - r.dead_reckoning[:2])) / dt)

    def _image_stage_plan(self) -> ImageStage:
        """The Rust image stage (``k2pi._core.ImageStage``), planned on first use."""
        stage = getattr(self, "_image_stage", None)
        if stage is None:
            ci = self.config.imaging
            stage = ImageStage(
                self.range_m, self.radar.azimuths_per_revolution, ci.width_px, ci.cell_m,
                gate_min_m=ci.gate_min_m, max_azimuth_gap_rad=math.radians(ci.max_azimuth_gap_deg),
                # The radar measures slant range to echoes ~target_height_m high; the image is of the ground plane.
                height_difference_m=self.radar.mount_height_m - ci.target_height_m,
                motion_compensation=ci.motion_compensation, normalise=ci.normalise,
                highpass_sigma_m=ci.highpass_m, floor_db=ci.floor_db,
            )
            self._image_stage = stage
        return stage

    def _scan_image(self, t_s: np.ndarray, az: np.ndarray, power: np.ndarray) -> ScanImage:
        """One scan as a Cartesian image in the radar frame at its mid time (x right, y up),
        motion-compensated: each output azimuth is resampled in polar from where the radar was
        when it looked that way (dead-reckoned pose of that azimuth's time), slant → ground
        range, optional ring normalisation, one fixed Cartesian plan (Rust,
        ``k2pi._core.ImageStage``). Returns a ``ScanImage`` (linear power, 0 = empty, and
        ``world_from_radar`` at the mid time)."""
        stage = self._image_stage_plan()
        az = np.ascontiguousarray(az, dtype=np.float64)
        t_mid, t_rows = stage.row_times(np.ascontiguousarray(t_s, dtype=np.float64), az)
        wfv = self._dr_poses(np.concatenate([[t_mid], t_rows]))
        wfr = compose(wfv, self._mount[None, :])
        return stage.scan_image(az, np.ascontiguousarray(power, dtype=np.float32), wfr[0], np.ascontiguousarray(wfr[1:]))

    def _warp(self, img: np.ndarray, b_from_a: np.ndarray) -> np.ndarray:
        """``img`` drawn in frame A resampled into frame B (both map-view images of this
        size and cell, frame origin at the centre), bilinear, 0 outside (blending with that 0
        at the border, as OpenCV's ``BORDER_CONSTANT``)."""
        return warp_rigid(np.ascontiguousarray(img, dtype=np.float32), self.config.imaging.cell_m, np.asarray(b_from_a, dtype=np.float64))

    def _integrated_image(self, dr_end: np.ndarray, psi_k: float, n_scans: int, placed: list[tuple[int, np.ndarray]] | None = None) -> tuple[np.ndarray, float]:
        """The north-up (by ``psi_k``) integrated image in the image frame ``I_k`` from the
        last ``n_scans`` scans (each warped from its own frame by dead reckoning), averaged
        in linear power, high-passed and floored (Rust, ``ImageStage.integrate``); returns it
        (dB, NaN = empty) and its valid-cell fraction. ``placed``, if given, receives each
        scan's (revolution, world_from_radar where it was drawn)."""
        i_from_world = compose(np.array([0.0, 0.0, psi_k]), inverse(dr_end))
        scans = list(self._scans)[-n_scans:]
        if self.ekf is not None:
            # Each scan at its clone's current estimate (frames.clone_scan_poses), else at its
            # anchor frame's (imaging.anchor_scans), else where it was placed.
            placements = [cl or a for cl, a in zip(list(self._scan_clones)[-n_scans:], list(self._scan_anchors)[-n_scans:])]
            if len(placements) == len(scans):
                scans = [s if p is None else s.moved(compose(np.array(self.ekf.frame_pose(p[0])), p[1])) for s, p in zip(scans, placements)]
        if placed is not None:
            revs = list(self._scan_revs)[-n_scans:]
            placed.extend((int(r), np.array(s.world_from_radar)) for r, s in zip(revs, scans))
        return self._image_stage_plan().integrate(scans, i_from_world)

    def _clone_vehicle(self, slot: int | None) -> int:
        """The current vehicle pose cloned into EKF frame ``slot`` (its old content, a scan
        that left the window, marginalised) or into a new frame; returns the slot."""
        assert self.ekf is not None
        if slot is None:
            return int(self.ekf.augment())
        self.ekf.clone_vehicle_into(slot)
        return slot

    def _augment_from_clones(self, slots: list[int], x_ref: np.ndarray, reg: np.ndarray) -> int:
        """A new frame for an image drawn with each scan at its clone's estimate ``T̂_i``: the
        image's origin is truly at ``mean_i(T_i ∘ C_i)``, ``C_i = T̂_i⁻¹ ∘ x_ref`` (so its
        estimate is ``x_ref``), with ``∂/∂T_i = J_a(T̂_i, C_i) / n`` (the Jacobian of a
        composition ``a ∘ b`` in ``a``) and ``reg`` an error of its own."""
        assert self.ekf is not None
        jac = np.zeros((len(slots), 3, 3))
        for i, slot in enumerate(slots):
            t = np.array(self.ekf.frame_pose(slot))
            b = compose(inverse(t), x_ref)
            cs, sn = math.cos(t[2]), math.sin(t[2])
            jac[i] = np.array([[1.0, 0.0, -sn * b[0] - cs * b[1]], [0.0, 1.0, cs * b[0] - sn * b[1]], [0.0, 0.0, 1.0]]) / len(slots)
        return int(self.ekf.augment_combination(slots, jac, tuple(float(v) for v in x_ref), reg))

    def _search_options(self) -> dict[str, Any]:
        """``RotationSearch``'s angle-score and joint-step settings from ``[matching]``: the
        step on with ``rotation_newton``, else the search's own default (on with a
        ``downsample`` > 1)."""
        m = self.config.matching
        return {
            "subcell_score": m.subcell_score,
            "rotation_newton": True if m.rotation_newton else None,
            "newton_rotation_variance_scale": m.newton_yaw_variance_scale,
            "newton_translation_scale": m.newton_translation_variance_scale,
        }

    def _searcher(self, frame: LandmarkFrame) -> Any:
        s = self._searchers.get(frame.index)
        if s is not None:
            return s
        m = self.config.matching
        w = self.config.imaging.width_px
        if m.method == "fourier_mellin":
            s = FourierMellin(w, min_psr=m.min_psr, covariance_scale=m.covariance_scale)
        else:
            s = RotationSearch(
                w, w, mode=m.mode, window=m.window, min_psr=m.min_psr, covariance_scale=m.covariance_scale,
                refine_steps=m.refine_steps, downsample=m.downsample,
                **self._search_options(),
            )
        s.set_reference(frame.image)
        self._searchers[frame.index] = s
        self._searcher_order.append(frame.index)
        while len(self._searcher_order) > 2 * m.max_frames + 2:
            old = self._searcher_order.popleft()
            self._searchers.pop(old, None)
        return s

    def _candidate_frames(self) -> list[LandmarkFrame]:
        assert self.ekf is not None
        m = self.config.matching
        p = np.array(self.ekf.vehicle_pose)
        scored = []
        for f in self.frames:
            q = self.ekf.frame_pose(f.index)
            d = math.hypot(q[0] - p[0], q[1] - p[1])
            if d <= m.overlap_distance_m:
                scored.append((d, f))
        scored.sort(key=lambda x: x[0])
        chosen = [f for _, f in scored[: m.max_frames]]
        # Always try the newest frame too (continuity), if it overlaps.
        if self.frames and self.frames[-1] not in chosen and any(f is self.frames[-1] for _, f in scored):
            chosen[-1:] = [self.frames[-1]]
        return chosen

    def _match_and_update(
        self, image: np.ndarray, valid: float, psi_k: float, index: int, t_s: float, frames: list[LandmarkFrame] | None = None,
    ) -> list[dict[str, Any]]:
        """Matches this revolution's image against the candidate frames, all with the prior
        state (the rotation prior and candidate grid of one match do not depend on the update
        made with another: one path less by which the last bits of one match move the
        next), then updates the EKF with each accepted match in turn."""
        assert self.ekf is not None
        m = self.config.matching
        cell = self.config.imaging.cell_m
        out: list[dict[str, Any]] = []
        if valid < 0.05:
            self._event("image_empty", index, t_s, f"only {100 * valid:.1f} % of the image has data")
            return out
        pending: list[tuple[dict[str, Any], LandmarkFrame, np.ndarray, np.ndarray]] = []
        for f in self._candidate_frames() if frames is None else frames:
            rec: dict[str, Any] = {"frame": f.index, "accepted": False}
            out.append(rec)
            # Predicted image rotation: rho = psi_j + dtheta - psi_k with dtheta = theta_c - theta_j.
            zp = np.array(self.ekf.predicted_measurement(f.index))
            rho_pred = float(wrap(f.psi_rad + zp[2] - psi_k))
            try:
                s = self._searcher(f)
                if m.method == "fourier_mellin":
                    res = s.match(image, prior_theta_rad=rho_pred)
                else:
                    half = math.radians(m.rotation_range_deg)
                    step = math.radians(m.rotation_step_deg)
                    n = max(1, int(round(2 * half / step)) + 1)
                    cand = [rho_pred + (i - (n - 1) / 2) * step for i in range(n)] if n > 1 else [rho_pred]
                    res = s.match(image, cand)
                (mx, my, myaw), mcov = res.reference_from_current(cell)
            except K2piError as exc:
                self._event("match_failed", index, t_s, f"frame {f.index}: {exc}")
                rec["reason"] = "match failed"
                continue
            rec["psr"] = float(res.psr)
            # frame_from_vehicle = (0,0,-psi_j) ∘ M ∘ (0,0,psi_k)
            z = compose(compose(np.array([0.0, 0.0, -f.psi_rad]), np.array([mx, my, myaw])), np.array([0.0, 0.0, psi_k]))
            j = _rot3(-f.psi_rad)
            r_peak = small_linalg.sandwich(j, mcov)
            # Floors: the peak shape knows nothing of the compass error inside each image; a
            # rotation error σ_ψ of the image moves the shift τ sideways by |τ|·σ_ψ.
            r = r_peak + _rotation_floor(z, math.radians(m.min_yaw_std_deg))
            r[:2, :2] += np.eye(2) * m.min_translation_std_m**2
            rec["z"] = [float(v) for v in z]
            rec["z_predicted"] = [float(v) for v in zp]
            if not res.accepted:
                ridge = None
                if m.ambiguous == "ridge" and math.isfinite(res.psr) and res.psr >= m.ridge_min_psr:
                    ridge = ridge_covariance(r, r_peak, m.ridge_along_std_m, m.ridge_min_anisotropy)
                if ridge is None:
                    self._count("match_rejected_psr")
                    rec["reason"] = f"psr {res.psr:.1f} < {m.min_psr}"
                    # Kept for diagnostics (scripts/park_sweep.py --log): what the match said.
                    rec["r"] = [[float(v) for v in row] for row in 0.5 * (r + r.T)]
                    continue
                self._count("match_ridge")
                rec["ridge"] = True
                r = ridge
            pending.append((rec, f, z, r))
        shared = self._turn_image_covariance()
        for rec, f, z, r in pending:
            if shared is not None:
                r = r + shared_error_covariance(z, shared, len(pending))
            r = 0.5 * (r + r.T)
            rec["r"] = [[float(v) for v in row] for row in r]
            try:
                # The EKF refuses a covariance that is not finite, symmetric and positive
                # definite (an error value naming it; the state is left as it was).
                outcome = self.ekf.update_relative(f.index, tuple(float(v) for v in z), r)
            except (K2piError, ValueError) as exc:
                self._event("update_failed", index, t_s, f"frame {f.index}: {exc}")
                rec["reason"] = "ill-conditioned update"
                continue
            rec["mahalanobis2"] = float(outcome.mahalanobis2)
            if outcome.accepted:
                rec["accepted"] = True
                self._count("updates_accepted")
                if f.index != self.frames[-1].index and index - f.revolution > 30:
                    self._count("loop_closures")
            else:
                self._count("updates_gated")
                rec["reason"] = f"gated: d² = {outcome.mahalanobis2:.1f}"
        if not out:
            self._count("revolutions_without_overlap")
        return out

    def _turn_image_covariance(self) -> np.ndarray | None:
        """The current image's own error in a turn (vehicle frame: forward, lateral, yaw), or
        None on the straight or when ``matching.turn_image_*`` are 0. Measured on park seeds
        0-3 (docs/pipeline.md, Session 5): matches of one revolution turning faster than 3°/s
        share a forward error of 0.09-0.14 m and 0.2-0.27° of yaw (cross-moment between
        matches against different frames)."""
        m = self.config.matching
        if (m.turn_image_std_m <= 0 and m.turn_image_yaw_std_deg <= 0) or abs(self._rate_radps) <= math.radians(m.turn_rate_deg_s):
            return None
        return np.diag([m.turn_image_std_m**2, 0.0, math.radians(m.turn_image_yaw_std_deg) ** 2])

    def _registration_covariance(self, n_scans: int, yaw_rad: float) -> np.ndarray:
        """The stored image's registration error to its frame (world x, y, yaw), shared by
        every later match against it. An image integrated over several scans placed at the
        filter's poses: ``frames.registration_*`` (measured on park seed 0: ≈ 0.35° per frame).
        An image of one scan has no placement error, only its own noise, which the integration
        would have averaged: ``frames.single_scan_registration_*`` (forward, lateral of the
        vehicle at ``yaw_rad``; measured on park: docs/pipeline.md, "Session 11")."""
        fc = self.config.frames
        if n_scans == 1:
            # l²·I + (f² − l²)·d dᵀ, d the forward axis: exactly symmetric, and exactly l²·I
            # when the two σ are equal.
            f2, l2 = fc.single_scan_registration_forward_std_m**2, fc.single_scan_registration_lateral_std_m**2
            d = np.array([math.cos(yaw_rad), math.sin(yaw_rad)])
            out = np.diag([l2, l2, math.radians(fc.single_scan_registration_yaw_std_deg) ** 2])
            out[:2, :2] += (f2 - l2) * np.outer(d, d)
            return out
        return np.diag([fc.registration_std_m**2, fc.registration_std_m**2, math.radians(fc.registration_yaw_std_deg) ** 2])

    def _needs_frame(self) -> bool:
        assert self.ekf is not None
        if not self.frames:
            return True
        p = self.ekf.vehicle_pose
        dmin = min(math.hypot(self.ekf.frame_pose(f.index)[0] - p[0], self.ekf.frame_pose(f.index)[1] - p[1]) for f in self.frames)
        return dmin >= self.config.frames.new_frame_distance_m

    # ---- whole runs -------------------------------------------------------------------

    def run(self, revolutions: Iterable[Any], progress: Any = None) -> list[StepResult] | deque[StepResult]:
        """Steps through ``revolutions``; returns :attr:`results` (every result, or the last
        ``keep_results`` of them: :meth:`all_results` for the whole run)."""
        for rev in revolutions:
            self.step(rev)
            if progress is not None:
                progress(self)
        return self.results

    @property
    def results_complete(self) -> bool:
        """True when :attr:`results` holds every result of the run (no window)."""
        return len(self.results) == self.n_results

    @property
    def gauge_index(self) -> int | None:
        """EKF frame index of the gauge (None before frame 0): the vehicle's pose at frame 0's
        revolution, cloned exactly and never measured, against which ``gauge_relative`` and
        ``gauge_covariance`` are taken. It is not a landmark frame (no image, not in
        :attr:`frames`)."""
        return self._gauge_index

    @property
    def step_log_path(self) -> Any:
        """The step log's path (``pathlib.Path``), or None."""
        return None if self._step_log is None else self._step_log.path

    def all_results(self) -> Iterator[StepResult]:
        """Every result of the run, in order: from :attr:`results` when it holds them all,
        else read back from the step log (one at a time)."""
        if self.results_complete:
            return iter(list(self.results))
        assert self._step_log is not None
        return read_step_log(self._step_log.path)

    def result_arrays(self) -> StepArrays:
        """The numeric columns of every result (:class:`k2pi.step_log.StepArrays`: times,
        poses, covariances, dead reckoning, true poses, accepted matches), from memory or,
        with a window, from the step log without building the result objects."""
        if self.results_complete:
            return step_arrays(self.results)
        assert self._step_log is not None
        return step_arrays(self._step_log.path)

    def close(self) -> None:
        """Closes the step log (every line is already flushed; results stay readable)."""
        if self._step_log is not None:
            self._step_log.close()

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_s (n,), poses (n, 3)) of the estimate, one per processed revolution (the whole
        run, also with a ``keep_results`` window: then read back from the step log)."""
        if self.n_results == 0:
            return np.zeros(0), np.zeros((0, 3))
        if not self.results_complete:
            a = self.result_arrays()
            return a.t_s, a.pose
        return np.array([r.t_s for r in self.results]), np.array([r.pose for r in self.results])

    def trajectory_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(min (2,), max (2,)) of the estimated positions so far (kept as it goes), or None."""
        if self.n_results == 0:
            return None
        return self._xy_lo.copy(), self._xy_hi.copy()

    def smoothed_trajectory(self, arrays: StepArrays | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(t_s (n,), poses (n, 3)) of the frame-smoothed estimate, one per processed
        revolution: each revolution's pose relative to the newest landmark frame of its time
        (``StepResult.relative``, taken right after its update) re-placed at that frame's
        *final* estimate, so the corrections of later loop closures, which move the frames
        (they are in the state), reach back to every pose anchored to them. Poses before the
        first frame are the filter's. Not causal: it is the run's final estimate, for output
        after the run; :meth:`trajectory` is the causal (online) filter's. From the step log
        when a window is kept (``arrays``: the run's :class:`StepArrays` if already read)."""
        if self.n_results == 0 and arrays is None:
            return np.zeros(0), np.zeros((0, 3))
        a = self.result_arrays() if arrays is None else arrays
        return a.t_s, anchored_poses(a.pose, a.anchor, a.relative, _FramePoses(self.ekf))

    def smoothed_frame_poses(self) -> np.ndarray:
        assert self.ekf is not None
        return np.array([self.ekf.frame_pose(f.index) for f in self.frames]) if self.frames else np.zeros((0, 3))

    def global_map(self, cell_m: float | None = None, margin_m: float | None = None) -> dict[str, Any]:
        """The global map: every landmark frame's stored image mosaicked at the frame's final
        estimated pose, averaged in linear power. Returns ``mean_db`` (float32, NaN = empty,
        row 0 = north edge), ``counts``, ``origin_xy_m`` (world x, y of the lower-left corner
        of the lower-left cell), ``cell_m``."""
        oc = self.config.output
        cell = float(cell_m or oc.map_cell_m)
        margin = float(oc.map_margin_m if margin_m is None else margin_m)
        # The extent: every estimated position (running bounds, the same min / max as over
        # the whole trajectory) and every frame.
        bounds = self.trajectory_bounds()
        fposes = self.smoothed_frame_poses()
        parts = [fposes[:, :2]] if len(fposes) else []
        if bounds is not None:
            parts += [bounds[0][None, :], bounds[1][None, :]]
        pts = np.concatenate(parts) if parts else np.zeros((1, 2))
        ext = self._half_extent_m if self.frames else 0.0
        x0, y0 = pts.min(axis=0) - ext - margin
        x1, y1 = pts.max(axis=0) + ext + margin
        nx = max(2, min(8000, int(math.ceil((x1 - x0) / cell))))
        ny = max(2, min(8000, int(math.ceil((y1 - y0) / cell))))
        # Each frame's image bilinear in linear power at every map cell it covers (all four
        # taps valid), summed with counts; the mean in dB (Rust, k2pi-core mosaic.rs).
        mosaic = Mosaic(nx, ny, cell, float(x0), float(y1))
        cell_img = self.config.imaging.cell_m
        for f, fp in zip(self.frames, fposes):
            # world_from_I_j = world_from_frame ∘ (0, 0, -psi_j)
            wfi = compose(fp, np.array([0.0, 0.0, -f.psi_rad]))
            mosaic.add_image_db(np.ascontiguousarray(f.image, dtype=np.float32), cell_img, wfi)
        mean_db, cnt = mosaic.mean_db(), mosaic.counts()
        return {"mean_db": mean_db, "counts": cnt, "origin_xy_m": (float(x0), float(y1 - ny * cell)), "cell_m": cell}


class _FramePoses:
    """frame index → its current world_from_frame in ``ekf`` (looked up once each)."""

    def __init__(self, ekf: Any) -> None:
        self._ekf = ekf
        self._cache: dict[int, np.ndarray] = {}

    def __getitem__(self, j: int) -> np.ndarray:
        p = self._cache.get(j)
        if p is None:
            if self._ekf is None or not 0 <= j < int(self._ekf.num_frames):
                raise InvalidInputError(f"landmark frame {j} is not in the filter's state (the step log does not belong to this run?)")
            p = self._cache[j] = np.array(self._ekf.frame_pose(j), dtype=np.float64)
        return p


def _structured(rev: Any, name: str) -> np.ndarray:
    a = getattr(rev, name, None)
    if a is None:
        return np.zeros(0, dtype=[("t_s", "f8")])
    return np.asarray(a)


def iter_limited(revs: Iterable[Any], duration_s: float | None) -> Iterator[Any]:
    """Stops a revolution stream after ``duration_s`` seconds of run time."""
    for rev in revs:
        if duration_s is not None:
            t = np.asarray(rev.t_s)
            if t.size and float(t[0]) >= duration_s:
                return
        yield rev


__all__ = [
    "PipelineConfig",
    "RangeStage",
    "ImagingStage",
    "MatchingStage",
    "FramesStage",
    "EkfStage",
    "OutputStage",
    "ScanSlam",
    "StepResult",
    "LandmarkFrame",
    "compose",
    "inverse",
    "wrap",
    "iter_limited",
]
