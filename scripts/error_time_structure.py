#!/usr/bin/env python3
"""Where along a drive the Scan-SLAM filter's errors and its model part ways, from
``scripts/park_sweep.py --log`` outputs (``SCENARIO_seedN[_pε]_trajectory.npz`` and
``…_matches.json``; every run found for the seeds and realizations given is pooled).

1. **NEES by tenth of the drive**: the mean plain and gauge-fixed NEES over the runs and the
   revolutions of each tenth (3 for a consistent filter).
2. **The predicted yaw increment** (``prior_k − pose_{k−1}``, the motion model's step from the
   previous posterior) against the true one, by motion: straight (true turn < 0.5° per
   revolution), onset (0.5–3°: a turn starts or ends inside the revolution), turn (> 3°); RMS
   and mean, beside the model's ``ekf.yaw_increment_std_deg`` (``--yaw-std-deg``).
3. **Matches by the frame's image**: RMS error and mean (error/σ)² of the accepted matches
   against frame 0 (its image is the first revolution's single scan) and against the others.
4. **The current image's own error** shared by the matches of one revolution against different
   frames (their cross-moment, vehicle axes: forward, lateral, yaw), by motion: straight steady,
   straight accelerating or braking (true speed change > 0.1 m per revolution between the
   revolutions either side), turn.

5. **The stored images' offsets** (``match_error_structure.image_offset``: where each frame's
   image truly has its origin, from the scans it was drawn from), RMS per axis, for frames whose
   integration window was straight (every true step < 3° per revolution) and for those with a
   turn in it, beside ``frames.registration_*``.

Motion classes come from the true poses at the filter's times.

    python scripts/error_time_structure.py --logs L --seeds 0 … 15 --perturb 0 1e-6 2e-6
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from park_sweep import add_log_arguments, load_logged_runs, log_stem  # noqa: E402  (the scripts' folder, for the logs' names and arguments)


def load(logs: Path, scenario: str, seeds: list[int], perturbs: list[float]) -> list[dict[str, Any]]:
    """The runs: their trajectory arrays and accepted matches. Raises FileNotFoundError naming
    the first missing file."""
    runs = []
    for eps in perturbs:
        for s in seeds:
            stem = log_stem(scenario, s, eps)
            traj, mat = logs / f"{stem}_trajectory.npz", logs / f"{stem}_matches.json"
            for p in (traj, mat):
                if not p.exists():
                    raise FileNotFoundError(f"{p} is missing: run scripts/park_sweep.py --log {logs}")
            with np.load(traj) as f:
                run = {k: f[k] for k in f.files}
            run["name"] = stem
            log = json.loads(mat.read_text())
            run["matches"] = [m for m in log["matches"] if m.get("accepted")]
            run["frames"] = log.get("frames", [])
            runs.append(run)
    return runs


def nees_by_tenth(runs: list[dict[str, Any]], parts: int = 10) -> dict[str, list[float]]:
    out = {}
    for key, name in (("nees_plain", "plain"), ("nees_gauge_fixed", "gauge-fixed")):
        a = np.array([r[key] for r in runs], dtype=np.float64)
        edges = np.linspace(0, a.shape[1], parts + 1).astype(int)
        out[name] = [float(np.nanmean(a[:, i:j])) if np.any(np.isfinite(a[:, i:j])) else math.nan for i, j in zip(edges[:-1], edges[1:])]
    return out


def _true_rates_deg(truth: np.ndarray) -> np.ndarray:
    from k2pi.pipeline import wrap

    return np.degrees(np.abs(wrap(np.diff(truth[:, 2]))))


def yaw_increments(runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    from k2pi.pipeline import wrap

    err, rate = [], []
    for r in runs:
        du = wrap(r["prior"][1:, 2] - r["pose"][:-1, 2])
        dt = wrap(np.diff(r["truth"][:, 2]))
        err.append(np.degrees(wrap(du - dt)))
        rate.append(_true_rates_deg(r["truth"]))
    e, w = np.concatenate(err), np.concatenate(rate)
    out = {}
    for name, m in (("straight", w < 0.5), ("onset", (w >= 0.5) & (w < 3.0)), ("turn", w >= 3.0)):
        if m.any():
            out[name] = {"n": int(m.sum()), "rms_deg": float(np.sqrt(np.mean(e[m] ** 2))), "mean_deg": float(np.mean(e[m]))}
    return out


def matches_by_frame(runs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    groups: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {"frame 0": [], "later frames": []}
    for r in runs:
        first = int(np.nonzero(np.asarray(r["new_frame"]) >= 0)[0][0]) if np.any(np.asarray(r["new_frame"]) >= 0) else None
        f0 = int(r["new_frame"][first]) if first is not None else None
        for m in r["matches"]:
            groups["frame 0" if m["frame"] == f0 else "later frames"].append((np.asarray(m["error"], dtype=float), np.asarray(m["std"], dtype=float)))
    out = {}
    for k, v in groups.items():
        if not v:
            continue
        e = np.array([a for a, _ in v])
        s = np.array([b for _, b in v])
        out[k] = {"n": len(v), "rms": np.sqrt(np.mean(e**2, axis=0)).tolist(), "mean_e2_over_var": np.mean((e / s) ** 2, axis=0).tolist()}
    return out


def shared_image_error(runs: list[dict[str, Any]], accel_m_per_rev: float = 0.1) -> dict[str, dict[str, Any]]:
    from k2pi.pipeline import wrap

    pairs: dict[str, list[np.ndarray]] = {}
    revs: dict[str, int] = {}
    for r in runs:
        idx = {int(k): i for i, k in enumerate(r["revolution"])}
        tr = r["truth"]
        by: dict[int, list[tuple[int, np.ndarray]]] = {}
        for m in r["matches"]:
            e = np.asarray(m["error"], dtype=float)
            c, s = math.cos(m["z_true"][2]), math.sin(m["z_true"][2])
            by.setdefault(int(m["revolution"]), []).append((int(m["frame"]), np.array([c * e[0] + s * e[1], -s * e[0] + c * e[1], e[2]])))
        for k, lst in by.items():
            i = idx.get(k)
            if i is None or i == 0 or i + 1 >= len(tr):
                continue
            v1 = math.hypot(*(tr[i, :2] - tr[i - 1, :2]))
            v2 = math.hypot(*(tr[i + 1, :2] - tr[i, :2]))
            turn = abs(math.degrees(wrap(tr[i + 1, 2] - tr[i - 1, 2]))) / 2 > 3.0
            cls = "turn" if turn else ("straight, speed changing" if abs(v2 - v1) > accel_m_per_rev else "straight, steady")
            revs[cls] = revs.get(cls, 0) + 1
            for a in range(len(lst)):
                for b in range(a + 1, len(lst)):
                    if lst[a][0] != lst[b][0]:
                        pairs.setdefault(cls, []).append(lst[a][1] * lst[b][1])
    out = {}
    for cls, p in pairs.items():
        cm = np.mean(np.array(p), axis=0)
        root = np.sign(cm) * np.sqrt(np.abs(cm))
        out[cls] = {"revolutions": revs[cls], "pairs": len(p), "signed_root_cross_moment": [float(root[0]), float(root[1]), float(math.degrees(root[2]))]}
    return out


def image_offsets(runs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    from match_error_structure import image_offset

    from k2pi.pipeline import wrap

    groups: dict[str, list[np.ndarray]] = {}
    for r in runs:
        truth = {int(k): t for k, t in zip(r["revolution"], r["truth"])}
        frames = r.get("frames") or []
        first = min((f["index"] for f in frames), default=None)
        for f in frames:
            if f["index"] == first or not f.get("scans"):
                continue
            d = image_offset(f, truth)
            if d is None:
                continue
            revs = [s["revolution"] for s in f["scans"]]
            p = np.array([truth[k] for k in range(min(revs), max(revs) + 1) if k in truth])
            turned = len(p) > 1 and float(np.max(np.degrees(np.abs(wrap(np.diff(p[:, 2])))))) >= 3.0
            groups.setdefault("window with a turn" if turned else "straight window", []).append(d)
    return {k: {"frames": len(v), "rms": np.sqrt(np.mean(np.array(v) ** 2, axis=0)).tolist()} for k, v in sorted(groups.items())}


def report(runs: list[dict[str, Any]], res: dict[str, Any], yaw_std_deg: float) -> str:
    lines = [f"{len(runs)} runs ({runs[0]['name']} … {runs[-1]['name']})", "", "1. Mean NEES by tenth of the drive (3 if consistent):", ""]
    lines += ["| measure | " + " | ".join(f"{10 * i}–{10 * (i + 1)} %" for i in range(10)) + " |", "|---|" + "---|" * 10]
    for m, v in res["nees_by_tenth"].items():
        lines.append(f"| {m} | " + " | ".join(f"{x:.2f}" for x in v) + " |")
    lines += ["", f"2. Predicted yaw increment minus the true one (the model's σ: {yaw_std_deg:g}°):", "", "| motion | revolutions | RMS | mean |", "|---|---|---|---|"]
    for k, v in res["yaw_increments"].items():
        lines.append(f"| {k} | {v['n']} | {v['rms_deg']:.3f}° | {v['mean_deg']:+.3f}° |")
    lines += ["", "3. Accepted matches by the frame's image (x, y in the frame's axes, yaw):", "", "| frame | matches | RMS error x / y / yaw | mean (error/σ)² x / y / yaw |", "|---|---|---|---|"]
    for k, v in res["matches_by_frame"].items():
        lines.append(f"| {k} | {v['n']} | {v['rms'][0]:.3f} / {v['rms'][1]:.3f} m / {math.degrees(v['rms'][2]):.3f}° | " + " / ".join(f"{x:.2f}" for x in v["mean_e2_over_var"]) + " |")
    lines += ["", "4. The current image's error shared by a revolution's matches against different frames (signed √ of the cross-moment):", "", "| motion | revolutions | pairs | forward / lateral / yaw |", "|---|---|---|---|"]
    for k, v in sorted(res["shared_image_error"].items()):
        s = v["signed_root_cross_moment"]
        lines.append(f"| {k} | {v['revolutions']} | {v['pairs']} | {s[0]:.3f} / {s[1]:.3f} m / {s[2]:.3f}° |")
    if res.get("image_offsets"):
        lines += ["", "5. The stored images' offsets (frame 0 excluded):", "", "| window | frames | RMS x / y / yaw |", "|---|---|---|"]
        for k, v in res["image_offsets"].items():
            lines.append(f"| {k} | {v['frames']} | {v['rms'][0]:.3f} / {v['rms'][1]:.3f} m / {math.degrees(v['rms'][2]):.3f}° |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_log_arguments(ap)
    ap.add_argument("--yaw-std-deg", type=float, default=None, help="the model's yaw increment σ to print beside (default: the pipeline's default)")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    runs = load_logged_runs(load, a)
    if runs is None:
        return 2
    if a.yaw_std_deg is None:
        from k2pi.pipeline import PipelineConfig

        a.yaw_std_deg = PipelineConfig().ekf.yaw_increment_std_deg
    res = {
        "nees_by_tenth": nees_by_tenth(runs),
        "yaw_increments": yaw_increments(runs),
        "matches_by_frame": matches_by_frame(runs),
        "shared_image_error": shared_image_error(runs),
        "image_offsets": image_offsets(runs),
    }
    print(report(runs, res, a.yaw_std_deg))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
