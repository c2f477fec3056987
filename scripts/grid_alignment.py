#!/usr/bin/env python3
"""How a run's results depend on the alignment of its estimated frame with the scene's axes,
from ``scripts/park_sweep.py --log`` outputs (``SCENARIO_seedN[_pε]_trajectory.npz`` and
``…_matches.json``; every run found for the seeds and realizations given).

The images are drawn on a grid that is north-up in the *estimated* world frame. The estimate
is rotated from the true frame by φ, the run's yaw error (the compass's error at the start,
which nothing the filter observes corrects). The park scene's walls, rows of trees and roads
run along the true x and y axes, so with φ ≈ 0 (mod 90°) they run along the grid too. Per
run this prints:

- φ, the median over the run of (estimated − true) yaw, and its distance from the scene's
  axes, ``|φ − ψ_s|`` mod 90° folded to [0°, 45°] (``--scene-axes-deg`` ψ_s, 0 for park);
- of the accepted matches: the RMS error against the truth (frame axes x, y, and yaw), the
  mean Mahalanobis d² of the update (the NIS, what the filter sees of its own consistency)
  and the mean NEES of the match against its reported covariance;
- the plain and gauge-fixed NEES's fraction of poses inside the χ²₃ 95 % bounds;

then the same means over the runs *aligned* (distance < ``--aligned-deg``) and the others.

    python scripts/grid_alignment.py --logs L --seeds 0 … 47
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from k2pi.evaluation import nees_bounds

sys.path.insert(0, str(Path(__file__).resolve().parent))
from error_time_structure import load as load_logs  # noqa: E402  (the scripts' folder)
from park_sweep import add_log_arguments, load_logged_runs  # noqa: E402

CHI2_3_95 = nees_bounds(3)  # two-sided 95 % bounds of χ²₃, as report.json counts them


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _inside(nees: np.ndarray) -> float:
    n = np.asarray(nees, dtype=np.float64)
    n = n[np.isfinite(n)]
    lo, hi = CHI2_3_95
    return float(np.mean((n >= lo) & (n <= hi))) if n.size else math.nan


def axis_distance_deg(phi_deg: float, scene_axes_deg: float = 0.0) -> float:
    """Distance of a frame rotated by ``phi_deg`` from a scene whose axes are at
    ``scene_axes_deg`` (mod 90°), in [0, 45]."""
    d = (phi_deg - scene_axes_deg) % 90.0
    return float(min(d, 90.0 - d))


def load(logs: Path, scenario: str, seeds: list[int], perturbs: list[float], scene_axes_deg: float = 0.0) -> list[dict[str, Any]]:
    """One dict per run (see the module's docstring). Raises FileNotFoundError naming the
    first missing file."""
    runs = []
    for run in load_logs(logs, scenario, seeds, perturbs):
        pose, truth = run["pose"], run["truth"]
        plain, gauge = run["nees_plain"], run["nees_gauge_fixed"]
        ok = np.all(np.isfinite(pose), axis=1) & np.all(np.isfinite(truth), axis=1)
        phi = float(np.degrees(np.median(_wrap(pose[ok, 2] - truth[ok, 2])))) if ok.any() else math.nan
        acc = [m for m in run["matches"] if "error" in m]
        err = np.array([m["error"] for m in acc], dtype=np.float64).reshape(-1, 3)
        rms = np.sqrt(np.mean(err**2, axis=0)) if len(acc) else np.full(3, math.nan)
        runs.append({
            "name": run["name"],
            "phi_deg": phi,
            "axis_distance_deg": axis_distance_deg(phi, scene_axes_deg) if math.isfinite(phi) else math.nan,
            "matches": len(acc),
            "match_rms": [float(rms[0]), float(rms[1]), float(np.degrees(rms[2]))],
            "nis_mean": float(np.mean([m["mahalanobis2"] for m in acc])) if acc else math.nan,
            "match_nees_mean": float(np.mean([m["error_nees"] for m in acc])) if acc else math.nan,
            "plain_inside": _inside(plain),
            "gauge_inside": _inside(gauge),
        })
    return runs


def group_means(runs: list[dict[str, Any]], aligned_deg: float) -> dict[str, dict[str, Any]]:
    """The runs' means of each figure, for the aligned runs and the others."""
    out = {}
    for name, sel in (("aligned", [r for r in runs if r["axis_distance_deg"] < aligned_deg]),
                      ("others", [r for r in runs if not r["axis_distance_deg"] < aligned_deg])):
        if not sel:
            out[name] = {"runs": 0}
            continue
        rms = np.array([r["match_rms"] for r in sel])
        out[name] = {
            "runs": len(sel),
            "match_rms": [float(v) for v in rms.mean(axis=0)],
            "nis_mean": float(np.mean([r["nis_mean"] for r in sel])),
            "match_nees_mean": float(np.mean([r["match_nees_mean"] for r in sel])),
            "plain_inside": float(np.mean([r["plain_inside"] for r in sel])),
            "gauge_inside": float(np.mean([r["gauge_inside"] for r in sel])),
            "plain_runs_passing": int(sum(r["plain_inside"] >= 0.9 for r in sel)),
            "gauge_runs_passing": int(sum(r["gauge_inside"] >= 0.9 for r in sel)),
        }
    return out


def report(runs: list[dict[str, Any]], groups: dict[str, dict[str, Any]], aligned_deg: float) -> str:
    lines = [
        "| run | φ | from the axes | matches | RMS x / y / yaw | NIS | match NEES | plain / gauge-fixed inside |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(runs, key=lambda r: r["axis_distance_deg"]):
        x, y, w = r["match_rms"]
        lines.append(
            f"| {r['name']} | {r['phi_deg']:+.2f}° | {r['axis_distance_deg']:.2f}° | {r['matches']} | {x:.3f} / {y:.3f} m / {w:.2f}° | "
            f"{r['nis_mean']:.2f} | {r['match_nees_mean']:.2f} | {100 * r['plain_inside']:.1f} / {100 * r['gauge_inside']:.1f} % |"
        )
    lines += ["", f"Means over the runs (aligned: within {aligned_deg:g}° of the scene's axes):", "",
              "| runs | n | RMS x / y / yaw | NIS | match NEES | plain / gauge-fixed inside | runs ≥ 90 % plain / gauge-fixed |",
              "|---|---|---|---|---|---|---|"]
    for name, g in groups.items():
        if not g["runs"]:
            lines.append(f"| {name} | 0 | | | | | |")
            continue
        x, y, w = g["match_rms"]
        lines.append(
            f"| {name} | {g['runs']} | {x:.3f} / {y:.3f} m / {w:.2f}° | {g['nis_mean']:.2f} | {g['match_nees_mean']:.2f} | "
            f"{100 * g['plain_inside']:.1f} / {100 * g['gauge_inside']:.1f} % | {g['plain_runs_passing']} / {g['gauge_runs_passing']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_log_arguments(ap)
    ap.add_argument("--scene-axes-deg", type=float, default=0.0, help="direction of the scene's axes in the true frame (deg, mod 90)")
    ap.add_argument("--aligned-deg", type=float, default=1.0, help="a run this close to the scene's axes counts as aligned")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    runs = load_logged_runs(lambda logs, sc, seeds, pert: load(logs, sc, seeds, pert, a.scene_axes_deg), a)
    if runs is None:
        return 2
    groups = group_means(runs, a.aligned_deg)
    print(report(runs, groups, a.aligned_deg))
    if a.json:
        a.json.write_text(json.dumps({"runs": runs, "groups": groups}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
