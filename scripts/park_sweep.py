#!/usr/bin/env python3
"""Runs the Scan-SLAM pipeline on simulated drives (several seeds in parallel processes) and
prints the issue 4 §4 table: ATE of SLAM and of dead reckoning, their ratio, the NEES in-bounds
fraction, the loop (end-point) error, plus per-match statistics against the simulator's truth.

    python scripts/park_sweep.py --seeds 0 1 2 3 --jobs 2
    python scripts/park_sweep.py --seeds 4 5 6 7 --jobs 2 --cache /tmp/k2pi_sim_cache
    python scripts/park_sweep.py --scenario street --seeds 0
    python scripts/park_sweep.py --seeds 0 --set matching.min_psr=20 --log /tmp/logs

Each worker runs at ``nice`` +5. ``--cache DIR`` stores each simulated drive (the revolutions
the simulator produced, beats included: ≈ 240 MB per park seed) and reuses it on the next run
(the simulation is ≈ 30 % of a run's CPU time); the pipeline sees the same data either way.
``--log DIR`` writes ``SCENARIO_seedN_matches.json``: every match attempted, with the error of
the measured ``frame_from_vehicle`` against the true relative pose, its NEES against the
reported covariance, PSR, the gate's d² and the decision, plus every landmark frame with the
scans its stored image was drawn from (revolution and drawn pose: what
``scripts/match_error_structure.py`` needs for the image offsets); and
``SCENARIO_seedN_trajectory.npz``: the per-revolution poses, truth, covariances and the NEES
series (plain and gauge-fixed) that ``scripts/nees_monte_carlo.py`` averages over runs.

The metrics are those of ``k2pi demo``'s ``report.json`` (``k2pi.cli.process.metrics``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

_FIELDS = ("index", "t_s", "encoder_angle_rad", "beats", "true_pose", "odometer", "compass", "gps", "truth")


def _revolutions(scenario: str, seed: int, cache: str | None) -> tuple[Any, list[Any]]:
    """The radar configuration and the drive's revolutions (simulated, or from the cache)."""
    from k2pi import Simulator

    sim = Simulator(scenario, seed=seed)
    path = Path(cache) / f"{Path(scenario).stem}_seed{seed}.npz" if cache else None
    if path is not None and path.exists():
        with np.load(path, allow_pickle=False) as z:
            n = int(z["n"])
            revs = [SimpleNamespace(**{f: (int(z[f"{i}_{f}"]) if f == "index" else z[f"{i}_{f}"]) for f in _FIELDS}) for i in range(n)]
        return sim.config, revs
    revs = []
    while (r := sim.next_revolution()) is not None:
        revs.append(SimpleNamespace(**{f: getattr(r, f) for f in _FIELDS}))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {"n": np.array(len(revs))}
        for i, r in enumerate(revs):
            for f in _FIELDS:
                arrays[f"{i}_{f}"] = np.asarray(getattr(r, f))
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")  # two workers may simulate one seed
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    return sim.config, revs


def _parse_set(items: list[str]) -> dict[str, dict[str, Any]]:
    import tomllib

    out: dict[str, dict[str, Any]] = {}
    for it in items:
        key, _, val = it.partition("=")
        table, _, name = key.partition(".")
        if not table or not name or not _:
            raise SystemExit(f"--set {it!r}: expected table.key=value")
        out.setdefault(table, {})[name] = tomllib.loads(f"v = {val}")["v"]
    return out


def _match_log(slam: Any) -> list[dict[str, Any]]:
    """Every match attempted, against the true relative pose ``frame_from_vehicle``."""
    from k2pi.pipeline import compose, inverse, wrap

    truth_at = {r.revolution: r.true_pose for r in slam.results}
    frame_rev = {f.index: f.revolution for f in slam.frames}
    out = []
    for r in slam.results:
        for m in r.matches:
            rec = {"revolution": r.revolution, "t_s": round(r.t_s, 3), **{k: m[k] for k in ("frame", "accepted", "psr", "mahalanobis2", "reason", "ridge") if k in m}}
            fr = frame_rev.get(m["frame"])
            rec["age_revolutions"] = None if fr is None else r.revolution - fr
            tf = truth_at.get(fr) if fr is not None else None
            if "z" in m and tf is not None and r.true_pose is not None:
                zt = compose(inverse(tf), r.true_pose)
                e = np.asarray(m["z"]) - zt
                e[2] = float(wrap(e[2]))
                cov = np.asarray(m["r"])
                rec["z"] = m["z"]
                rec["z_true"] = [float(v) for v in zt]
                rec["error"] = [float(v) for v in e]
                rec["error_nees"] = float(e @ np.linalg.solve(cov, e))
                rec["std"] = [float(math.sqrt(cov[i, i])) for i in range(3)]
                rec["r"] = m["r"]
                ep = np.asarray(m["z_predicted"]) - zt
                ep[2] = float(wrap(ep[2]))
                rec["predicted_error"] = [float(v) for v in ep]
            out.append(rec)
    return out


def _summary(log: list[dict[str, Any]]) -> dict[str, Any]:
    with_e = [m for m in log if "error" in m]
    acc = [m for m in with_e if m["accepted"]]
    # PSR-rejected matches carry z and r too (diagnostics): not "gated".
    gated = [m for m in with_e if not m["accepted"] and not str(m.get("reason", "")).startswith("psr")]
    ridge = [m for m in with_e if m.get("ridge")]
    e = np.array([m["error"] for m in acc]) if acc else np.zeros((0, 3))
    nees = np.array([m["error_nees"] for m in acc]) if acc else np.zeros(0)
    return {
        "attempted": len(log),
        "psr_rejected": sum(1 for m in log if str(m.get("reason", "")).startswith("psr")),
        "accepted": len(acc),
        "gated": len(gated),
        # A match is wrong when its error is far outside its own covariance (3-DoF NEES > χ²₃ 99.9 %).
        "accepted_wrong": int(np.sum(nees > 16.27)),
        "gated_right": sum(1 for m in gated if m["error_nees"] <= 9.35),
        "accepted_error_rms": [float(v) for v in (np.sqrt(np.mean(e**2, axis=0)) if len(e) else [math.nan] * 3)],
        "accepted_nees_mean": float(np.mean(nees)) if len(nees) else math.nan,
        "ridge_attempted": len(ridge), "ridge_accepted": sum(1 for m in ridge if m["accepted"]),
        "loop_matches_accepted": sum(1 for m in acc if (m["age_revolutions"] or 0) > 30),
    }


def _perturbed(revs: list[Any], eps_rad: float) -> list[Any]:
    """The drive with every compass heading turned by ``eps_rad`` (a chaos probe: a global
    rotation far below any sensor error should not change the result)."""
    out = []
    for r in revs:
        c = np.array(r.compass, copy=True)
        c["heading_rad"] = c["heading_rad"] + eps_rad
        out.append(SimpleNamespace(**{**vars(r), "compass": c}))
    return out


def _smoothed_ate(slam: Any, anchors: list[tuple[int, int, np.ndarray]]) -> float:
    """ATE (SE(2)-aligned RMSE) of an independent recomputation of the frame-smoothed
    trajectory: each revolution's pose re-expressed relative to the newest landmark frame of
    its time (recorded here, outside the pipeline, from the filter after each step), at that
    frame's FINAL estimate. A cross-check of the pipeline's own
    ``ScanSlam.smoothed_trajectory`` (``report.json`` ``metrics.smoothed``): the two agree to
    rounding."""
    from k2pi.evaluation import evaluate, se2_to_se3
    from k2pi.pipeline import compose, inverse

    by_rev = {a[0]: a for a in anchors}
    rs = [r for r in slam.results if r.true_pose is not None and r.revolution in by_rev]
    if len(rs) < 3:
        return math.nan
    est = np.array([compose(np.array(slam.ekf.frame_pose(by_rev[r.revolution][1])), compose(inverse(by_rev[r.revolution][2]), r.pose)) for r in rs])
    gt = np.array([r.true_pose for r in rs])
    t = np.array([r.t_s for r in rs])
    to3 = lambda p: se2_to_se3(p[:, 0], p[:, 1], p[:, 2])  # noqa: E731
    return float(evaluate(t, to3(est), t, to3(gt), align_mode="se2")["ate"]["rmse_m"])


def log_stem(scenario: str, seed: int, perturb_rad: float = 0.0) -> str:
    """The file-name stem of one run's ``--log`` files: ``SCENARIO_seedN`` (SCENARIO the
    scenario's name or its file's stem), plus ``_pε`` for ``--perturb`` ε ≠ 0."""
    return f"{Path(scenario).stem}_seed{seed}{'_p%g' % perturb_rad if perturb_rad else ''}"


def add_log_arguments(ap: argparse.ArgumentParser) -> None:
    """The arguments by which the analysis scripts find this script's ``--log`` outputs:
    ``--logs``, ``--seeds``, ``--scenario`` and ``--perturb`` (the realizations to pool)."""
    ap.add_argument("--logs", type=Path, required=True, help="park_sweep.py --log directory")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--scenario", default="park")
    ap.add_argument("--perturb", type=float, nargs="+", default=[0.0], help="the realizations to pool (park_sweep.py --perturb); 0 = unperturbed")


def load_logged_runs(load: Any, a: argparse.Namespace) -> list[Any] | None:
    """``load(a.logs, a.scenario, a.seeds, a.perturb)`` (an analysis script's loader), or None
    after printing which file is missing."""
    try:
        return load(a.logs, a.scenario, a.seeds, a.perturb)
    except FileNotFoundError as exc:
        print(str(exc), file=sys.stderr)
        return None


def gauge_truth(truth: np.ndarray, new_frame: np.ndarray, gauge_relative: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the gauge-fixed measure counts and what it compares with: the revolutions after
    the run's first landmark frame (the first with a ``new_frame``, whatever its EKF index)
    that have a relative pose (bool mask), and there the true ``gauge_from_vehicle`` (the
    truth relative to the true pose at frame 0's revolution)."""
    from k2pi.cli.process import gauge_truth_relative

    k = np.zeros(len(truth), dtype=bool)
    made = np.nonzero(np.asarray(new_frame) >= 0)[0]
    if len(made):
        i0 = int(made[0])
        k = np.all(np.isfinite(gauge_relative), axis=1) & (np.arange(len(truth)) > i0)
        if k.any():
            return k, gauge_truth_relative(truth[i0], truth[k])
    return k, np.zeros((0, 3))


def nees_series(
    pose: np.ndarray, cov: np.ndarray, truth: np.ndarray, new_frame: np.ndarray, gauge_relative: np.ndarray, gauge_covariance: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One run's per-revolution 3-DoF NEES, plain (world frame, reported covariance) and
    gauge-fixed (relative to the gauge, the vehicle's pose at the revolution that made landmark
    frame 0 — the run's first, whatever its EKF index — against the truth relative to the true pose at frame 0's revolution; NaN up to and including that revolution and where the filter has no
    relative pose): the values ``report.json``'s ``nees`` and ``nees_gauge_fixed`` count."""
    from k2pi.cli.process import pose_nees

    plain = pose_nees(pose, cov, truth)[0]
    gauge = np.full(len(pose), math.nan)
    k, rel_true = gauge_truth(truth, new_frame, gauge_relative)
    if k.any():
        gauge[k] = pose_nees(gauge_relative[k], gauge_covariance[k], rel_true)[0]
    return plain, gauge


def run_one(scenario: str, seed: int, overrides: dict[str, dict[str, Any]], cache: str | None, log_dir: str | None, config: str | None, perturb_rad: float = 0.0) -> dict[str, Any]:
    try:
        os.nice(5)
    except OSError:
        pass
    from k2pi.cli.process import load_pipeline_config, metrics
    from k2pi.pipeline import ScanSlam

    cfg = load_pipeline_config(config)
    if overrides:
        cfg = cfg.with_overrides(**overrides)
    radar, revs = _revolutions(scenario, seed, cache)
    if perturb_rad:
        revs = _perturbed(revs, perturb_rad)
    t0 = time.process_time()
    slam = ScanSlam(radar, cfg)
    priors: dict[int, list[float]] = {}
    if log_dir:
        # The pose before each revolution's updates (the correction the matches made).
        inner = slam._match_and_update

        def logged(image: Any, valid: float, psi_k: float, index: int, t_s: float, *rest: Any) -> Any:
            priors.setdefault(index, list(slam.ekf.vehicle_pose))
            return inner(image, valid, psi_k, index, t_s, *rest)

        slam._match_and_update = logged  # type: ignore[method-assign]
    anchors: list[tuple[int, int, np.ndarray]] = []  # (revolution, newest frame, its pose then)
    for rev in revs:
        r = slam.step(rev)
        if slam.frames and slam.ekf is not None:
            f = slam.frames[-1].index
            anchors.append((r.revolution, f, np.array(slam.ekf.frame_pose(f))))
    cpu = time.process_time() - t0
    m = metrics(slam)
    smoothed = _smoothed_ate(slam, anchors)
    log = _match_log(slam)
    if log_dir:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        frames = [
            {
                "index": f.index, "revolution": f.revolution,
                "pose": None if f.pose_at_creation is None else [float(v) for v in f.pose_at_creation],
                "scans": [{"revolution": int(r), "pose": [float(v) for v in q]} for r, q in zip(f.scan_revolutions, f.scan_poses if f.scan_poses is not None else [])],
            }
            for f in slam.frames
        ]
        stem = log_stem(scenario, seed, perturb_rad)
        Path(log_dir, f"{stem}_matches.json").write_text(json.dumps({"frames": frames, "matches": log, "counts": slam.counts}))
        rs = [r for r in slam.results if r.true_pose is not None]
        cols = {
            "pose": np.array([r.pose for r in rs]), "covariance": np.array([r.covariance for r in rs]),
            "truth": np.array([r.true_pose for r in rs]),
            "new_frame": np.array([-1 if r.new_frame is None else r.new_frame for r in rs]),
            "gauge_relative": np.array([np.full(3, math.nan) if r.gauge_relative is None else r.gauge_relative for r in rs]),
            "gauge_covariance": np.array([np.full((3, 3), math.nan) if r.gauge_covariance is None else r.gauge_covariance for r in rs]),
        }
        nees_plain, nees_gauge = nees_series(*(cols[k] for k in ("pose", "covariance", "truth", "new_frame", "gauge_relative", "gauge_covariance")))
        np.savez(
            Path(log_dir, f"{stem}_trajectory.npz"),
            revolution=np.array([r.revolution for r in rs]), t_s=np.array([r.t_s for r in rs]),
            dead_reckoning=np.array([r.dead_reckoning for r in rs]),
            prior=np.array([priors.get(r.revolution, [math.nan] * 3) for r in rs]),
            **cols,
            nees_plain=nees_plain, nees_gauge_fixed=nees_gauge,
        )
    assert m is not None
    return {
        "scenario": Path(scenario).stem, "seed": seed, "perturb_rad": perturb_rad, "cpu_s": cpu,
        "ate": m["slam"]["ate"]["rmse_m"], "ate_dr": m["dead_reckoning"]["ate"]["rmse_m"],
        "ratio": m["ate_ratio_dead_reckoning_over_slam"], "ate_smoothed_check": smoothed,
        "ate_smoothed": m["smoothed"]["slam"]["ate"]["rmse_m"], "ratio_smoothed": m["smoothed"]["ate_ratio_dead_reckoning_over_slam"],
        "loop_pct_smoothed": m["smoothed"]["final_position_error_started_together_pct"],
        "rpe_smoothed": m["smoothed"]["slam"]["rpe"], "kitti_smoothed": m["smoothed"]["slam"]["kitti"],
        "rpe": m["slam"]["rpe"], "kitti": m["slam"]["kitti"], "nees_in": m["nees"]["within_95_3dof"],
        "nees_mean": m["nees"]["mean_3dof"], "nees_above": m["nees"]["above_95_3dof"],
        "nees_below": m["nees"]["below_95_3dof"],
        "gnees": m["nees_gauge_fixed"],
        "loop_pct": m["final_position_error_started_together_pct"], "frames": len(slam.frames),
        "loop_closures": slam.counts.get("loop_closures", 0), "matches": _summary(log),
    }


def _g(g: dict[str, Any] | None) -> str:
    if not g:
        return "-"
    return f"{100 * g['within_95_3dof']:.1f} % ({g['mean_3dof']:.2f}, {100 * g['below_95_3dof']:.1f} %, {100 * g['above_95_3dof']:.1f} %)"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="park")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--set", action="append", default=[], help="override table.key=value (TOML value), repeatable")
    p.add_argument("--config", help="pipeline TOML (see k2pi dump-config)")
    p.add_argument("--cache", help="folder for simulated drives (reused when present)")
    p.add_argument("--log", help="folder for per-match logs")
    p.add_argument("--json", help="write the rows to this JSON file")
    p.add_argument(
        "--perturb", type=float, nargs="+", default=[0.0],
        help="also run each seed with every compass heading turned by these angles (rad), e.g. 0 1e-6 2e-6: "
        "the spread of the results is how chaotic the pipeline is",
    )
    a = p.parse_args(argv)
    overrides = _parse_set(a.set)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, a.jobs)) as ex:
        futs = [ex.submit(run_one, a.scenario, s, overrides, a.cache, a.log, a.config, e) for s in a.seeds for e in a.perturb]
        rows = [f.result() for f in futs]
    wall = time.perf_counter() - t0
    print(f"# {a.scenario}, overrides {a.set or 'none'}; wall {wall:.0f} s; load average {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f} {os.getloadavg()[2]:.1f}")
    print("| run | ATE smoothed (check) | ratio smoothed | ATE causal | ATE DR | ratio causal | NEES in bounds, causal (mean, below, above) | gauge-fixed NEES in bounds (mean, below, above) | loop causal / smoothed | frames | matches acc/gated/psr-rej | wrong acc | gated right | acc. err RMS x,y m / yaw deg | CPU s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        mm = r["matches"]
        ex_, ey_, eyaw = mm["accepted_error_rms"]
        print(
            f"| {r['scenario']} seed {r['seed']}{' ε=%g' % r['perturb_rad'] if r['perturb_rad'] else ''} | {r['ate_smoothed']:.3f} m ({r['ate_smoothed_check']:.3f}) | "
            f"{r['ratio_smoothed']:.1f}x | {r['ate']:.3f} m | {r['ate_dr']:.3f} m | {r['ratio']:.1f}x | "
            f"{100 * r['nees_in']:.1f} % ({r['nees_mean']:.2f}, {100 * r['nees_below']:.1f} %, {100 * r['nees_above']:.1f} %) | {_g(r['gnees'])} | {r['loop_pct']:.3f} / {r['loop_pct_smoothed']:.3f} % | {r['frames']} | "
            f"{mm['accepted']}/{mm['gated']}/{mm['psr_rejected']}{' (ridge %d/%d)' % (mm['ridge_accepted'], mm['ridge_attempted']) if mm['ridge_attempted'] else ''} | {mm['accepted_wrong']} | {mm['gated_right']} | "
            f"{ex_:.3f}, {ey_:.3f} / {math.degrees(eyaw):.2f} | {r['cpu_s']:.0f} |"
        )
    print("\n| run | KITTI drift causal / smoothed (% , deg/m) | RPE per revolution causal / smoothed (m, deg RMS) |")
    print("|---|---|---|")
    for r in rows:
        kc, ks, rc, rs = r["kitti"], r["kitti_smoothed"], r["rpe"], r["rpe_smoothed"]
        print(
            f"| {r['scenario']} seed {r['seed']}{' ε=%g' % r['perturb_rad'] if r['perturb_rad'] else ''} | "
            f"{kc.get('translation_pct', math.nan):.3f} / {ks.get('translation_pct', math.nan):.3f} %, "
            f"{kc.get('rotation_deg_per_m', math.nan):.4f} / {ks.get('rotation_deg_per_m', math.nan):.4f} | "
            f"{rc['translation_rmse_m']:.3f} / {rs['translation_rmse_m']:.3f} m, {rc['rotation_rmse_deg']:.2f} / {rs['rotation_rmse_deg']:.2f}° |"
        )
    if len(a.perturb) > 1:
        print("\nper seed over the perturbations: ATE causal / smoothed mean [min, max]; NEES in bounds [min, max]")
        for seed in a.seeds:
            rr = [r for r in rows if r["seed"] == seed]
            at = [r["ate"] for r in rr]
            st = [r["ate_smoothed"] for r in rr]
            nn = [100 * r["nees_in"] for r in rr]
            print(f"  seed {seed}: ATE {np.mean(at):.3f} m [{min(at):.3f}, {max(at):.3f}] / {np.mean(st):.3f} m [{min(st):.3f}, {max(st):.3f}]  NEES [{min(nn):.1f}, {max(nn):.1f}] %")
    at = [r["ate"] for r in rows]
    st = [r["ate_smoothed"] for r in rows]
    print(f"\n  all: ATE causal mean {np.mean(at):.3f} m, max {max(at):.3f} m; smoothed mean {np.mean(st):.3f} m, max {max(st):.3f} m")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
