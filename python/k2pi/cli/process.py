"""``k2pi process RUN.mcap --out DIR``: Scan-SLAM over a recording (docs/pipeline.md).

Writes to ``DIR`` (every file written whole, to a temporary name then renamed, and written
even when the run stops early on bad data, so the folder is always complete and valid):

- ``trajectory.tum``, ``trajectory.kitti`` + ``trajectory_times.txt``: the SLAM estimate of
  the causal (online) filter, one pose per revolution as estimated right after that
  revolution (``world_from_vehicle``; see ``k2pi.trajectory_io``) — what ``k2pi live``
  streams while it runs;
- ``trajectory_smoothed.tum``, ``trajectory_smoothed.kitti`` (same times): the run's final,
  frame-smoothed estimate — each pose relative to the newest landmark frame of its time,
  re-placed at that frame's final estimate, so later loop closures correct it
  (``ScanSlam.smoothed_trajectory``);
- ``dead_reckoning.tum``: odometer + compass alone, same times; ``ground_truth.tum`` when
  the recording has the true pose;
- ``map.png`` (the global radar map, north up), ``map.pgm`` + ``map.yaml`` (ROS map_server:
  dark = strong echo, 205 = unknown), ``fig5.png`` (the paper's Fig. 5: the map with the
  estimated pose every second, and the GPS / true track beside it);
- ``report.json``: metrics (ATE/RPE/KITTI of the causal SLAM estimate, of the smoothed one
  under ``metrics.smoothed``, and of dead reckoning; the NEES of the causal filter's
  covariance; end-point error) when a ground truth exists, per-stage timings, counts and the log of everything
  skipped and why, the odometer scale the filter learnt (``odometer_scale``, null when
  ``ekf.estimate_odometer_scale`` is off), the configuration used;
- ``steps.jsonl``: every revolution's result (pose, covariance, dead reckoning, true pose,
  match records), one JSON line each, appended and flushed as the run goes
  (``k2pi.step_log``): the pipeline keeps only the last ``KEEP_RESULTS`` in memory, so a run
  of any length stays in bounded memory, and a run killed part-way leaves every revolution
  computed so far on disk. The files above are written from it at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from k2pi._core import simd_level
from k2pi.errors import InvalidInputError
from k2pi.evaluation import nees_bounds

CHI2_3_LO, CHI2_3_HI = nees_bounds(3)  # two-sided 95 % bounds of χ²₃ (0.2158, 9.348)
CHI2_2_LO, CHI2_2_HI = nees_bounds(2)  # two-sided 95 % bounds of χ²₂ (0.0506, 7.378)
#: Results kept in memory by ``k2pi process`` / ``k2pi live`` (the rest are in ``steps.jsonl``).
KEEP_RESULTS = 10
STEP_LOG = "steps.jsonl"


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="Scan-SLAM over a recording: trajectory, radar map, report")
    p.add_argument("run", help="a k2pi recording (.mcap)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--config", help="TOML with pipeline tables ([range], [imaging], [matching], [frames], [ekf], [output])")
    p.add_argument("--duration", type=float, default=None, help="process only the first S seconds")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def load_pipeline_config(path: str | None) -> Any:
    from k2pi.pipeline import PipelineConfig

    if path is None:
        return PipelineConfig()
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InvalidInputError(f"cannot read configuration file {path}: {exc}") from exc
    try:
        return PipelineConfig.from_toml(text)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{path}: {exc}") from exc


class Progress:
    """A progress line on stderr (every ~2 s): revolutions, run time covered, speed."""

    def __init__(self, total_s: float | None, quiet: bool = False) -> None:
        self.total_s = total_s
        self.quiet = quiet
        self.t0 = time.perf_counter()
        self.last = self.t0

    def __call__(self, slam: Any) -> None:
        if self.quiet:
            return
        now = time.perf_counter()
        if now - self.last < 2.0:
            return
        self.last = now
        r = slam.last_result()
        if r is None:
            return
        t_run = r.t_s
        speed = t_run / max(now - self.t0, 1e-9)
        tot = f" / {self.total_s:.0f}" if self.total_s else ""
        print(
            f"\r  {slam.n_results} revolutions, {t_run:.0f}{tot} s of run, {speed:.1f}x real time, "
            f"{len(slam.frames)} landmark frames, {slam.counts.get('updates_accepted', 0)} updates",
            end="", file=sys.stderr, flush=True,
        )

    def done(self) -> None:
        if not self.quiet and self.last != self.t0:
            print(file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from k2pi.pipeline import ScanSlam, iter_limited
    from k2pi.recording import Recording

    cfg = load_pipeline_config(args.config)
    path = Path(args.run)
    if not path.is_file():
        raise InvalidInputError(f"recording {path} does not exist")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_wall = time.perf_counter()
    with Recording(path) as rec:
        from k2pi.errors import RecordingError

        note = None
        try:
            radar = rec.config
        except RecordingError as exc:
            from k2pi import RadarConfig

            radar = RadarConfig()
            note = f"{exc}; the default k2pi radar configuration is assumed"
        slam = ScanSlam(radar, cfg, step_log=out / STEP_LOG, keep_results=KEEP_RESULTS)
        if note:
            slam._event("no_radar_config", -1, 0.0, note)
        gps = _SpoolRows()  # the GPS track for Fig. 5, on disk as it comes (bounded memory)
        progress = Progress(None, args.quiet)
        error: str | None = None

        def revs():
            for r in iter_limited(rec.revolutions(), args.duration):
                g = getattr(r, "gps", None)
                if g is not None and len(g):
                    gps.append(g)
                yield r

        try:
            slam.run(revs(), progress)
        except Exception as exc:  # noqa: BLE001 - the outputs must still be written
            error = f"{type(exc).__name__}: {exc}"
        finally:
            slam.close()
        progress.done()
        problems = [str(p) for p in rec.problems][:100]
    wall = time.perf_counter() - t_wall
    report = write_outputs(slam, out, gps=gps.read(), source=str(path), wall_s=wall, error=error, extra={"recording_problems": problems})
    print_summary(report, out)
    return 0 if error is None else 1


class _SpoolRows:
    """Rows of one structured dtype appended to an anonymous temporary file (deleted when
    closed or at exit) and read back whole at the end: a per-revolution series kept on disk,
    not in memory. ``read()`` is the concatenation of what was appended (None if nothing)."""

    def __init__(self) -> None:
        import tempfile

        self._f = tempfile.TemporaryFile()  # noqa: SIM115
        self._dtype: np.dtype | None = None

    def append(self, rows: Any) -> None:
        a = np.asarray(rows)
        if self._dtype is None:
            self._dtype = a.dtype
        elif a.dtype != self._dtype:
            a = a.astype(self._dtype)
        self._f.write(np.ascontiguousarray(a).tobytes())

    def read(self) -> np.ndarray | None:
        if self._dtype is None:
            self._f.close()
            return None
        self._f.seek(0)
        out = np.frombuffer(self._f.read(), dtype=self._dtype).copy()
        self._f.close()
        return out


# --------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------


def _atomic(path: Path, write: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _traj(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    from k2pi.trajectory_io import TRAJECTORY_DTYPE

    a = np.empty(len(t), dtype=TRAJECTORY_DTYPE)
    a["t_s"] = t
    if len(t):
        a["x_m"], a["y_m"], a["yaw_rad"] = p[:, 0], p[:, 1], p[:, 2]
    return a


def pose_nees(est: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The NEES of each pose against the truth: ``(3-DoF (N,), 2-DoF position part (N,))``;
    ``est``, ``truth`` (N, 3) (x_m, y_m, yaw_rad; the yaw error is wrapped), ``cov`` (N, 3, 3).
    A singular covariance gives +inf in both (``k2pi.evaluation.nees``)."""
    from k2pi.evaluation import nees
    from k2pi.pipeline import wrap

    e = np.asarray(est, dtype=np.float64).reshape(-1, 3) - np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    e[:, 2] = wrap(e[:, 2])
    c = np.asarray(cov, dtype=np.float64).reshape(-1, 3, 3)
    a3 = nees(e, c)
    a2 = nees(e[:, :2], c[:, :2, :2])
    a2[np.isinf(a3)] = math.inf
    return a3, a2


def nees_stats(est: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> dict[str, Any]:
    """Normalised estimation error squared of each pose against the truth (3-DoF and the
    2-DoF position part, :func:`pose_nees`) and the fraction inside the two-sided 95 % χ²
    bounds of one run (the Monte-Carlo test over runs: ``k2pi.evaluation.monte_carlo_nees``)."""
    a3, a2 = pose_nees(est, cov, truth)
    return {
        "n": len(a3),
        "mean_3dof": float(np.mean(a3)) if len(a3) else math.nan,
        "within_95_3dof": float(np.mean((a3 >= CHI2_3_LO) & (a3 <= CHI2_3_HI))) if len(a3) else math.nan,
        "above_95_3dof": float(np.mean(a3 > CHI2_3_HI)) if len(a3) else math.nan,
        "below_95_3dof": float(np.mean(a3 < CHI2_3_LO)) if len(a3) else math.nan,
        "mean_position": float(np.mean(a2)) if len(a2) else math.nan,
        "within_95_position": float(np.mean((a2 >= CHI2_2_LO) & (a2 <= CHI2_2_HI))) if len(a2) else math.nan,
        "bounds_3dof": [CHI2_3_LO, CHI2_3_HI],
    }


def gauge_fixed_nees_stats(
    rel: np.ndarray, rel_cov: np.ndarray, gauge_truth: np.ndarray, truth: np.ndarray
) -> dict[str, Any]:
    """The gauge-fixed NEES: :func:`nees_stats` of each pose *relative to the gauge*, the
    vehicle's pose at the revolution that made landmark frame 0 (``ScanSlam.gauge_index``: a
    clone of it in the state; not frame 0 itself, whose pose is its image's and carries the
    image's registration error). ``rel`` (N, 3): the estimated ``gauge_from_vehicle``; ``rel_cov``
    (N, 3, 3): its covariance J P Jᵀ over the joint (vehicle, gauge) block, cross-covariances
    included; ``gauge_truth`` (3,) or (N, 3): the true ``world_from_gauge`` (the true vehicle
    pose at the revolution that made frame 0); ``truth`` (N, 3): the true ``world_from_vehicle``. The
    error is ``rel − inverse(gauge_truth) ∘ truth`` (yaw wrapped). Nothing here depends on where
    the filter's world frame is: a rigid motion of the whole estimate (the unobservable
    rotation about the start that the compass's bias and first reading cause) changes neither
    the estimate nor the covariance, and equally the truth's frame does not matter. With the
    gauge known exactly (frame 0 at its true pose, zero covariance and cross-covariance) it is
    the plain NEES."""
    return nees_stats(np.asarray(rel, dtype=np.float64).reshape(-1, 3), np.asarray(rel_cov, dtype=np.float64).reshape(-1, 3, 3), gauge_truth_relative(gauge_truth, truth))


def gauge_truth_relative(gauge_truth: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The true ``gauge_from_vehicle`` = ``inverse(gauge_truth) ∘ truth`` of each pose:
    ``gauge_truth`` (3,) or (N, 3), ``truth`` (N, 3) → (N, 3)."""
    from k2pi.pipeline import compose, inverse

    tr = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    g = np.broadcast_to(np.asarray(gauge_truth, dtype=np.float64), tr.shape)
    return np.array([compose(inverse(gi), ti) for gi, ti in zip(g, tr)]).reshape(-1, 3)


def _gauge_fixed_nees(a: Any) -> dict[str, Any] | None:
    """:func:`gauge_fixed_nees_stats` over a run's columns (``StepArrays``): every pose after
    the revolution that made frame 0 (whose relative pose is the identity by construction),
    with the truth; None without frame 0 or its truth. Frame 0 is the run's first landmark
    frame, the first revolution with a ``new_frame`` (its EKF index is not 0 when scan clones,
    ``frames.clone_scan_poses``, took the first slots)."""
    made = np.nonzero(a.new_frame >= 0)[0]
    if len(made) == 0 or not a.has_truth[made[0]]:
        return None
    i0 = int(made[0])
    k = a.has_truth & np.all(np.isfinite(a.gauge_relative), axis=1) & (np.arange(len(a)) > i0)
    if not k.any():
        return None
    out = gauge_fixed_nees_stats(a.gauge_relative[k], a.gauge_covariance[k], a.true_pose[i0], a.true_pose[k])
    out["gauge"] = f"landmark frame 0's revolution {int(a.revolution[i0])}: the vehicle's pose there"
    return out


def metrics(slam: Any, arrays: Any = None) -> dict[str, Any] | None:
    """SLAM and dead-reckoning metrics against the per-revolution true poses (if any);
    ``arrays``: the run's :class:`k2pi.step_log.StepArrays` if already read."""
    from k2pi.evaluation import evaluate, se2_to_se3

    a = slam.result_arrays() if arrays is None else arrays
    k = a.has_truth
    if int(k.sum()) < 3:
        return None
    t, est, dr, gt, cov = a.t_s[k], a.pose[k], a.dead_reckoning[k], a.true_pose[k], a.covariance[k]
    to3 = lambda p: se2_to_se3(p[:, 0], p[:, 1], p[:, 2])  # noqa: E731
    m_slam = evaluate(t, to3(est), t, to3(gt), align_mode="se2")
    m_dr = evaluate(t, to3(dr), t, to3(gt), align_mode="se2")
    path = m_slam["path_length_m"]
    fe = float(np.hypot(*(est[-1, :2] - gt[-1, :2])))
    smoothed = None
    if hasattr(slam, "smoothed_trajectory"):
        sm = slam.smoothed_trajectory(a)[1][k]
        m_sm = evaluate(t, to3(sm), t, to3(gt), align_mode="se2")
        fs = float(np.hypot(*(sm[-1, :2] - gt[-1, :2])))
        smoothed = {
            "trajectory": "frame-smoothed: each pose relative to the newest landmark frame of its time, at that frame's final estimate (trajectory_smoothed.tum)",
            "slam": m_sm,
            "ate_ratio_dead_reckoning_over_slam": float(m_dr["ate"]["rmse_m"] / max(m_sm["ate"]["rmse_m"], 1e-12)),
            "final_position_error_m": fs,
            "final_position_error_pct_of_distance": float(100 * fs / path) if path > 0 else math.nan,
            "final_position_error_started_together_pct": float(100 * m_sm["final_position_error_m"] / path) if path > 0 else math.nan,
            "anchored_fraction": float(np.mean(a.anchor[k] >= 0)),
        }
    return {
        "trajectory": "causal filter: each pose as estimated right after its revolution (trajectory.tum); the NEES is this filter's, with its reported covariance",
        "slam": m_slam,
        "dead_reckoning": m_dr,
        "ate_ratio_dead_reckoning_over_slam": float(m_dr["ate"]["rmse_m"] / max(m_slam["ate"]["rmse_m"], 1e-12)),
        # Plain NEES: world-frame error against the reported covariance (with the compass's
        # consider rotation about the start). Gauge-fixed NEES: relative to the vehicle's pose at
        # landmark frame 0's revolution, invariant to that rotation — the issue's consistency target is judged on it
        # (docs/pipeline.md, "NEES: which one, and why").
        "nees": nees_stats(est, cov, gt),
        "nees_gauge_fixed": _gauge_fixed_nees(a),
        "final_position_error_m": fe,
        "final_position_error_pct_of_distance": float(100 * fe / path) if path > 0 else math.nan,
        "final_position_error_started_together_pct": float(100 * m_slam["final_position_error_m"] / path) if path > 0 else math.nan,
        "path_length_m": path,
        "smoothed": smoothed,
    }


def write_outputs(
    slam: Any, out: Path, *, gps: np.ndarray | None = None, source: str = "", wall_s: float = math.nan,
    error: str | None = None, extra: dict[str, Any] | None = None, scene: np.ndarray | None = None,
) -> dict[str, Any]:
    """Writes every output file of a run into ``out`` (see the module doc) and returns the
    report. Each file is complete even for an empty or aborted run."""
    from k2pi.trajectory_io import write_kitti, write_tum

    out.mkdir(parents=True, exist_ok=True)
    # Every result of the run, as columns (from memory, or read back from the step log when
    # the pipeline kept only a window of them).
    arrays = slam.result_arrays()
    t, est, dr = arrays.t_s, arrays.pose, arrays.dead_reckoning
    has_truth = arrays.has_truth
    _atomic(out / "trajectory.tum", lambda p: write_tum(p, _traj(t, est), comment="k2pi Scan-SLAM estimate"))

    def kitti(p: Path) -> None:
        times = out / "trajectory_times.txt.tmp2"
        write_kitti(p, _traj(t, est), times_path=times)
        os.replace(times, out / "trajectory_times.txt")

    _atomic(out / "trajectory.kitti", kitti)
    sm = slam.smoothed_trajectory(arrays)[1] if hasattr(slam, "smoothed_trajectory") else est
    _atomic(
        out / "trajectory_smoothed.tum",
        lambda p: write_tum(p, _traj(t, sm), comment="k2pi Scan-SLAM final estimate, frame-smoothed (poses re-placed at their landmark frame's final estimate)"),
    )
    _atomic(out / "trajectory_smoothed.kitti", lambda p: write_kitti(p, _traj(t, sm)))
    _atomic(out / "dead_reckoning.tum", lambda p: write_tum(p, _traj(t, dr), comment="k2pi dead reckoning (odometer + compass)"))
    if has_truth.any():
        _atomic(
            out / "ground_truth.tum",
            lambda p: write_tum(p, _traj(t[has_truth], arrays.true_pose[has_truth]), comment="true pose"),
        )
    t_map = time.perf_counter()
    gmap = slam.global_map()
    map_s = time.perf_counter() - t_map
    _write_map(out, gmap)
    try:
        write_fig5(out / "fig5.png", slam, gmap, gps=gps, scene=scene, arrays=arrays, smoothed=sm)
        fig_ok: str | None = None
    except Exception as exc:  # noqa: BLE001 - a figure must not lose the report
        fig_ok = f"{type(exc).__name__}: {exc}"
    n = len(arrays)
    run_s = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    timings = {k: round(v, 4) for k, v in slam.timings_s.items()}
    timings["global_map"] = round(map_s, 4)
    per_rev = {k: round(1000 * v / max(n, 1), 3) for k, v in slam.timings_s.items()}
    report: dict[str, Any] = {
        "source": source,
        "complete": error is None,
        "gps_fixes": 0 if gps is None else len(gps),
        "error": error,
        "revolutions": n,
        "run_duration_s": run_s,
        "landmark_frames": len(slam.frames),
        "wall_time_s": round(wall_s, 3),
        "speed_x_real_time": round(run_s / wall_s, 2) if wall_s and wall_s > 0 else None,
        "timings_s": timings,
        "timings_ms_per_revolution": per_rev,
        "simd_level": simd_level(),
        "counts": dict(sorted(slam.counts.items())),
        "skipped": _skipped_summary(slam, arrays),
        "events": slam.events[:500],
        "metrics": metrics(slam, arrays),
        "odometer_scale": slam.odometer_scale(),
        "figure_error": fig_ok,
        "config": slam.config.to_dict(),
        "files": sorted(p.name for p in out.iterdir() if not p.name.endswith(".tmp")) + ["report.json"],
    }
    if extra:
        report.update(extra)
    report["files"] = sorted(set(report["files"]))
    _atomic(out / "report.json", lambda p: p.write_text(json.dumps(_jsonable(report), indent=2, allow_nan=False) + "\n"))
    return report


def _skipped_summary(slam: Any, arrays: Any) -> dict[str, Any]:
    kinds = (
        "revolution_skipped", "recording_gap", "compass_jump", "odometer_silent", "revolutions_odometer_silent",
        "match_rejected_psr", "updates_gated", "update_failed", "match_failed", "image_empty",
        "revolutions_without_overlap", "prediction_failed", "revolution_out_of_order", "odometer_message_dropped",
    )
    matched = int(arrays.accepted.sum())
    return {
        "revolutions_prediction_only": len(arrays) - matched,
        **{k: slam.counts.get(k, 0) for k in kinds if slam.counts.get(k, 0)},
    }


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def _map_u8(mean_db: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    finite = np.isfinite(mean_db)
    if finite.any():
        lo, hi = np.percentile(mean_db[finite], [5.0, 99.7])
        if not hi > lo:
            hi = lo + 1.0
        v = np.clip((np.nan_to_num(mean_db, nan=lo) - lo) / (hi - lo), 0.0, 1.0)
    else:
        v = np.zeros(mean_db.shape)
    return (255 * v).astype(np.uint8), finite


def _write_map(out: Path, gmap: dict[str, Any]) -> None:
    from PIL import Image

    u8, finite = _map_u8(gmap["mean_db"])
    _atomic(out / "map.png", lambda p: Image.fromarray(np.where(finite, u8, 0).astype(np.uint8)).save(p, format="PNG"))
    # ROS map_server: occupancy p = (255 − v)/255 (negate 0); strong echo → dark → occupied.
    pgm = np.where(finite, 254 - (u8.astype(np.int32) * 254) // 255, 205).astype(np.uint8)

    def write_pgm(p: Path) -> None:
        h, w = pgm.shape
        with open(p, "wb") as fh:
            fh.write(f"P5\n# k2pi radar map\n{w} {h}\n255\n".encode())
            fh.write(pgm.tobytes())

    _atomic(out / "map.pgm", write_pgm)
    ox, oy = gmap["origin_xy_m"]
    yaml = (
        "image: map.pgm\n"
        f"resolution: {gmap['cell_m']:.6f}\n"
        f"origin: [{ox:.4f}, {oy:.4f}, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
        "mode: trinary\n"
    )
    _atomic(out / "map.yaml", lambda p: p.write_text(yaml))


def write_fig5(
    path: Path, slam: Any, gmap: dict[str, Any], *, gps: np.ndarray | None = None, scene: np.ndarray | None = None,
    arrays: Any = None, smoothed: np.ndarray | None = None,
) -> None:
    """The paper's Fig. 5: (a) the SLAM radar map with a white cross at the estimated pose
    every ``output.pose_marker_interval_s`` — the final, frame-smoothed estimate (``smoothed``,
    the rows of ``arrays``; the causal filter's poses when not given); (b) the GPS fixes and
    the true track (when known) with the smoothed and the causal estimates, on the same axes."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    a = slam.result_arrays() if arrays is None else arrays
    t, causal = a.t_s, a.pose
    est = causal if smoothed is None else np.asarray(smoothed)
    mean_db = gmap["mean_db"]
    cell = gmap["cell_m"]
    ox, oy = gmap["origin_xy_m"]
    h, w = mean_db.shape
    extent = (ox, ox + w * cell, oy, oy + h * cell)
    fig, axes = plt.subplots(1, 2, figsize=(15, 7))
    ax = axes[0]
    u8, finite = _map_u8(mean_db)
    shown = np.where(finite, u8, np.nan)
    ax.imshow(shown, cmap="gray", extent=extent, origin="upper", interpolation="nearest")
    ax.set_facecolor("black")
    step = slam.config.output.pose_marker_interval_s
    if len(t):
        keep = [0]
        for i in range(1, len(t)):
            if t[i] - t[keep[-1]] >= step - 1e-6:
                keep.append(i)
        ax.plot(est[keep, 0], est[keep, 1], "+", color="white", ms=4, mew=0.8, label=("SLAM pose (smoothed), every %g s" if smoothed is not None else "SLAM pose, every %g s") % step)
    ax.set_title(f"(a) radar map by Scan-SLAM ({len(slam.frames)} landmark frames)")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_aspect("equal")
    ax2 = axes[1]
    if scene is not None and len(scene):
        ax2.scatter(scene["x_m"], scene["y_m"], s=0.2, c="0.75", label="scene scatterers")
    if a.has_truth.any():
        tp = a.true_pose[a.has_truth]
        ax2.plot(tp[:, 0], tp[:, 1], "-", color="tab:green", lw=1.5, label="true track")
    if gps is not None and len(gps):
        ax2.plot(gps["x_m"], gps["y_m"], "+", color="tab:red", ms=4, label="GPS (1 Hz)")
    if len(t):
        if smoothed is not None:
            ax2.plot(causal[:, 0], causal[:, 1], "-", color="tab:purple", lw=0.6, alpha=0.6, label="SLAM, causal filter (online)")
        ax2.plot(est[:, 0], est[:, 1], "-", color="tab:blue", lw=1.0, label="SLAM estimate (smoothed)" if smoothed is not None else "SLAM estimate")
        dr = a.dead_reckoning
        ax2.plot(dr[:, 0], dr[:, 1], ":", color="tab:orange", lw=1.0, label="dead reckoning")
    ax2.set_xlim(extent[0], extent[1])
    ax2.set_ylim(extent[2], extent[3])
    ax2.set_aspect("equal")
    ax2.set_title("(b) GPS, true track, estimates and dead reckoning")
    ax2.set_xlabel("east (m)")
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    _atomic(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


def print_summary(report: dict[str, Any], out: Path) -> None:
    print(
        f"{report['revolutions']} revolutions ({report['run_duration_s']:.0f} s of run) in {report['wall_time_s']:.1f} s"
        + (f" = {report['speed_x_real_time']:.1f}x real time" if report.get("speed_x_real_time") else "")
        + f"; {report['landmark_frames']} landmark frames"
    )
    m = report.get("metrics")
    if m:
        s, d = m["slam"], m["dead_reckoning"]
        print(
            f"ATE RMSE  SLAM (causal filter) {s['ate']['rmse_m']:.3f} m   dead reckoning {d['ate']['rmse_m']:.3f} m"
            f"   ({m['ate_ratio_dead_reckoning_over_slam']:.1f}x lower)"
        )
        print(
            f"end point {m['final_position_error_m']:.3f} m = {m['final_position_error_pct_of_distance']:.3f} % of "
            f"{m['path_length_m']:.0f} m;  NEES within 95 % bounds on {100 * m['nees']['within_95_3dof']:.1f} % of poses"
            + (f" (gauge-fixed, relative to the start: {100 * m['nees_gauge_fixed']['within_95_3dof']:.1f} %)" if m.get("nees_gauge_fixed") else "")
        )
        sm = m.get("smoothed")
        if sm:
            print(
                f"ATE RMSE  SLAM smoothed {sm['slam']['ate']['rmse_m']:.3f} m ({sm['ate_ratio_dead_reckoning_over_slam']:.1f}x lower);"
                f" the first line is the causal filter's"
            )
        k = s["kitti"]
        if k.get("n_segments"):
            print(f"KITTI drift {k['translation_pct']:.3f} %  {k['rotation_deg_per_m']:.5f} deg/m")
    sk = report.get("skipped", {})
    if sk:
        print("skipped: " + ", ".join(f"{k} {v}" for k, v in sk.items()))
    if report.get("error"):
        print(f"stopped early: {report['error']}")
    print(f"written to {out}/: " + ", ".join(report["files"]))
