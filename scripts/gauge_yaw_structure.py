#!/usr/bin/env python3
"""The structure of the gauge-fixed yaw error over runs, from ``scripts/park_sweep.py --log``
outputs (``SCENARIO_seedN[_pε]_trajectory.npz``; every run found for the seeds and realizations
given is pooled). The gauge-fixed yaw error is the estimate's ``gauge_from_vehicle`` yaw against
the truth relative to the true pose at landmark frame 0's revolution (``park_sweep.gauge_truth``),
its σ the filter's (``gauge_covariance``).

1. **Offsets per run**: each run's mean gauge-fixed yaw error (its offset) and the RMS of the
   error about it; across runs the offsets' σ, the within-run RMS and the filter's mean σ. With
   errors as correlated in time as a SLAM filter's, a run is mostly one draw of its offset.
2. **By revolution**: the RMS over the runs of the gauge-fixed yaw error against the mean σ at
   that revolution (a consistent filter: equal).
3. **The per-run test by its failures**: the runs with fewer than ``--threshold`` of their
   gauge-fixed NEES inside the χ²₃ 95 % bounds, failing *below* (more poses under the lower
   bound than over the upper one), against all others: the mean yaw ``e²/σ²`` by tenth of the
   drive (1 for a consistent filter).

    python scripts/gauge_yaw_structure.py --logs L --seeds 0 … 47 --perturb 0 1e-6 2e-6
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
from park_sweep import add_log_arguments, load_logged_runs, gauge_truth, log_stem  # noqa: E402  (the scripts' folder)

CHI2_3_95 = nees_bounds(3)  # two-sided 95 % bounds of χ²₃, as report.json counts them


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def load(logs: Path, scenario: str, seeds: list[int], perturbs: list[float]) -> list[dict[str, Any]]:
    """Per run: ``name``, the revolutions counted (``k``, bool), the gauge-fixed yaw error and σ
    there (deg) and the gauge-fixed NEES there. Raises FileNotFoundError naming the first
    missing file."""
    runs = []
    for eps in perturbs:
        for s in seeds:
            stem = log_stem(scenario, s, eps)
            path = logs / f"{stem}_trajectory.npz"
            if not path.exists():
                raise FileNotFoundError(f"{path} is missing: run scripts/park_sweep.py --log {logs}")
            with np.load(path) as f:
                t = {key: f[key] for key in ("truth", "new_frame", "gauge_relative", "gauge_covariance", "nees_gauge_fixed")}
            k, rel = gauge_truth(t["truth"], t["new_frame"], t["gauge_relative"])
            e = np.degrees(_wrap(t["gauge_relative"][k][:, 2] - rel[:, 2]))
            sd = np.degrees(np.sqrt(t["gauge_covariance"][k][:, 2, 2]))
            runs.append({"name": stem, "k": k, "err_deg": e, "std_deg": sd, "nees": np.asarray(t["nees_gauge_fixed"])[k]})
    return runs


def offsets(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Item 1: the offsets' σ across runs, the within-run RMS about them, the filter's mean σ."""
    means = np.array([r["err_deg"].mean() for r in runs])
    within = np.sqrt(np.mean(np.concatenate([(r["err_deg"] - r["err_deg"].mean()) ** 2 for r in runs])))
    return {
        "runs": len(runs),
        "offset_mean_deg": float(means.mean()),
        "offset_std_deg": float(means.std()),
        "within_run_rms_deg": float(within),
        "filter_std_deg": float(np.mean(np.concatenate([r["std_deg"] for r in runs]))),
        "per_run_offset_deg": {r["name"]: float(m) for r, m in zip(runs, means)},
    }


def by_revolution(runs: list[dict[str, Any]], revolutions: list[int]) -> list[dict[str, float]]:
    """Item 2 at the given revolutions (those that every run counts)."""
    out = []
    for rev in revolutions:
        e, s = [], []
        for r in runs:
            if rev < len(r["k"]) and r["k"][rev]:
                i = int(np.count_nonzero(r["k"][:rev]))
                e.append(r["err_deg"][i])
                s.append(r["std_deg"][i])
        if e:
            out.append({"revolution": rev, "runs": len(e), "rms_deg": float(np.sqrt(np.mean(np.square(e)))), "std_deg": float(np.mean(s))})
    return out


def failing_below(run: dict[str, Any], threshold: float) -> bool:
    """Fewer than ``threshold`` of the run's gauge-fixed NEES inside the bounds, more under the
    lower bound than over the upper one."""
    n = run["nees"][np.isfinite(run["nees"])]
    lo, hi = CHI2_3_95
    inside = np.mean((n >= lo) & (n <= hi)) if n.size else math.nan
    return bool(inside < threshold and np.sum(n < lo) > np.sum(n > hi))


def z2_by_tenth(runs: list[dict[str, Any]], threshold: float, parts: int = 10) -> dict[str, Any]:
    """Item 3: mean yaw (e/σ)² by tenth of each run's counted revolutions, pooled over the runs
    failing below and over the others."""
    groups: dict[str, list[list[float]]] = {"failing_below": [[] for _ in range(parts)], "others": [[] for _ in range(parts)]}
    names: dict[str, list[str]] = {"failing_below": [], "others": []}
    for r in runs:
        g = "failing_below" if failing_below(r, threshold) else "others"
        names[g].append(r["name"])
        z2 = (r["err_deg"] / r["std_deg"]) ** 2
        tenth = np.minimum((parts * np.arange(len(z2))) // max(len(z2), 1), parts - 1)
        for i in range(parts):
            groups[g][i].extend(z2[tenth == i].tolist())
    return {
        g: {"runs": names[g], "z2_by_tenth": [float(np.mean(v)) if v else math.nan for v in groups[g]]}
        for g in groups
    }


def report(res: dict[str, Any]) -> str:
    o = res["offsets"]
    lines = [
        f"{o['runs']} runs. Gauge-fixed yaw error: the runs' offsets (run means) {o['offset_mean_deg']:+.3f}° ± {o['offset_std_deg']:.3f}° across runs; "
        f"within a run {o['within_run_rms_deg']:.3f}° RMS about its offset; the filter's σ {o['filter_std_deg']:.3f}° in the mean.",
        "",
        "| revolution | runs | RMS over runs | filter's σ |",
        "|---|---|---|---|",
    ]
    lines += [f"| {b['revolution']} | {b['runs']} | {b['rms_deg']:.3f}° | {b['std_deg']:.3f}° |" for b in res["by_revolution"]]
    lines += ["", "Mean yaw (e/σ)² by tenth of the drive:", "", "| runs | " + " | ".join(f"{10 * i}–{10 * i + 10} %" for i in range(10)) + " |", "|---" * 11 + "|"]
    for g, v in res["z2_by_tenth"].items():
        lines.append(f"| {g.replace('_', ' ')} ({len(v['runs'])}) | " + " | ".join(f"{x:.2f}" for x in v["z2_by_tenth"]) + " |")
    lines.append("")
    lines.append("failing below: " + (", ".join(res["z2_by_tenth"]["failing_below"]["runs"]) or "none"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_log_arguments(ap)
    ap.add_argument("--revolutions", type=int, nargs="+", default=[1, 2, 5, 10, 20, 40, 80, 120, 160, 200, 240, 280, 300])
    ap.add_argument("--threshold", type=float, default=0.9, help="the fraction of poses a run must have inside")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    runs = load_logged_runs(load, a)
    if runs is None:
        return 2
    runs = [r for r in runs if r["err_deg"].size]
    if not runs:
        print("no run has a gauge-fixed pose (no landmark frame made?)", file=sys.stderr)
        return 2
    res = {"offsets": offsets(runs), "by_revolution": by_revolution(runs, a.revolutions), "z2_by_tenth": z2_by_tenth(runs, a.threshold)}
    print(report(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
