#!/usr/bin/env python3
"""How the scan matches' errors are structured, from ``scripts/park_sweep.py --log`` outputs:
what the EKF assumes (each match an independent Gaussian with the reported covariance)
against what the simulator's truth shows.

    python scripts/park_sweep.py --seeds 0 1 2 3 4 5 6 7 --jobs 2 --cache /tmp/k2pi_sim_cache --log /tmp/logs
    python scripts/match_error_structure.py --logs /tmp/logs --seeds 0 1 2 3 4 5 6 7

Every figure is over the *accepted* matches of the runs found (``SCENARIO_seedN_matches.json``,
all perturbations ``_p…`` included with ``--all-runs``). A match's error is its measured
``frame_from_vehicle`` minus the true one (the true vehicle pose relative to the true pose at
the frame's revolution), in the frame's axes (x forward at the frame, y left, yaw).

1. **Calibration**: per axis, the mean of (error/σ)² (1 if the reported variance is right) and
   the RMS error, overall and by the frame's age.
2. **Correlation between matches**, of the normalised errors (error/σ) per axis: two matches of
   one revolution (against different frames: the current image's share); consecutive
   revolutions against the same frame, raw and with each frame's mean error removed (its
   registration); consecutive revolutions against different frames. Independent measurements
   would give 0 everywhere.
3. **Dependence on the prior**: the correlation (and regression slope) of the match error on
   the error of the filter's own prediction of that measurement (``predicted_error``, the
   prior's ``frame_from_vehicle`` minus the true one). The EKF update assumes 0. With the
   frames' scans in the log, also both against the true origin of the frame's image (4.).
4. **The stored image's offset** (with the frames' ``scans`` in the log): a frame's image is
   its scans drawn where the filter placed them; scan i, truly at ``T_i``, is drawn at ``P_i``,
   so the image's origin is truly at ``mean_i(T_i ∘ P_i⁻¹ ∘ X̂)`` (``X̂`` the frame's estimate
   at its creation), not at the true pose ``T_k`` of its revolution. The match error this
   offset predicts, averaged over each frame's matches, is compared with the frame's mean match
   error (correlation, slope, RMS before and after).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

# The project's pose algebra (``a ∘ b``, inverse, angle wrap), from the installed package.
from k2pi.pipeline import compose as _compose
from k2pi.pipeline import inverse as _inverse
from k2pi.pipeline import wrap as _wrap


def _r(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation, NaN when either side does not vary."""
    if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y on x, NaN when x does not vary."""
    if len(x) < 3 or np.std(x) == 0:
        return math.nan
    return float(np.polyfit(x, y, 1)[0])


def _fit(x: np.ndarray, y: np.ndarray) -> dict[str, list[float]]:
    """Per axis of (n, 3) arrays: the correlation of y with x and the slope of y on x."""
    return {"corr": [_r(x[:, k], y[:, k]) for k in range(3)], "slope": [_slope(x[:, k], y[:, k]) for k in range(3)]}


def _corr(pairs: list[tuple[np.ndarray, np.ndarray]]) -> list[float]:
    if len(pairs) < 3:
        return [math.nan] * 3
    p = np.array(pairs)
    return [_r(p[:, 0, k], p[:, 1, k]) for k in range(3)]


def load_runs(logs: Path, scenario: str, seeds: list[int], all_runs: bool) -> list[dict[str, Any]]:
    """The runs found: each {"name", "frames", "matches", "truth" (by revolution) or None}."""
    runs = []
    for seed in seeds:
        pattern = f"{scenario}_seed{seed}*_matches.json" if all_runs else f"{scenario}_seed{seed}_matches.json"
        for path in sorted(logs.glob(pattern)):
            stem = path.name[: -len("_matches.json")]
            if not re.fullmatch(rf"{re.escape(scenario)}_seed{seed}(_p[^_]+)?", stem):
                continue
            log = json.loads(path.read_text())
            truth = None
            traj = logs / f"{stem}_trajectory.npz"
            if traj.exists():
                with np.load(traj) as z:
                    truth = {int(r): np.asarray(t, dtype=np.float64) for r, t in zip(z["revolution"], z["truth"])}
            runs.append({"name": stem, "frames": log["frames"], "matches": [m for m in log["matches"] if m.get("accepted")], "truth": truth})
    return runs


def calibration(runs: list[dict[str, Any]]) -> dict[str, Any]:
    e = np.array([m["error"] for r in runs for m in r["matches"]])
    s = np.array([m["std"] for r in runs for m in r["matches"]])
    age = np.array([m["age_revolutions"] for r in runs for m in r["matches"]])
    out: dict[str, Any] = {"n": len(e)}
    bands = [("all", np.ones(len(e), dtype=bool)), ("age 1-2", age < 3), ("age 3-9", (age >= 3) & (age < 10)), ("age 10-49", (age >= 10) & (age < 50)), ("age >= 50", age >= 50)]
    for name, k in bands:
        if k.sum() == 0:
            continue
        out[name] = {
            "n": int(k.sum()),
            "mean_normalised_sq": ((e[k] / s[k]) ** 2).mean(axis=0).tolist(),
            "rms_error": np.sqrt((e[k] ** 2).mean(axis=0)).tolist(),
            "median_std": np.median(s[k], axis=0).tolist(),
        }
    return out


def correlations(runs: list[dict[str, Any]]) -> dict[str, Any]:
    same_rev: list[tuple[np.ndarray, np.ndarray]] = []
    same_frame_raw: list[tuple[np.ndarray, np.ndarray]] = []
    same_frame: list[tuple[np.ndarray, np.ndarray]] = []
    other_frame: list[tuple[np.ndarray, np.ndarray]] = []
    for r in runs:
        by_rev: dict[int, list[dict[str, Any]]] = {}
        by_frame: dict[int, list[np.ndarray]] = {}
        for m in r["matches"]:
            by_rev.setdefault(m["revolution"], []).append(m)
            by_frame.setdefault(m["frame"], []).append(np.array(m["error"]) / np.array(m["std"]))
        mean = {f: np.mean(v, axis=0) for f, v in by_frame.items()}
        for k, ms in by_rev.items():
            u = [np.array(m["error"]) / np.array(m["std"]) for m in ms]
            for i in range(len(u)):
                for j in range(i + 1, len(u)):
                    same_rev.append((u[i], u[j]))
            for a in ms:
                for b in by_rev.get(k + 1, []):
                    ua, ub = np.array(a["error"]) / np.array(a["std"]), np.array(b["error"]) / np.array(b["std"])
                    if a["frame"] == b["frame"]:
                        same_frame_raw.append((ua, ub))
                        same_frame.append((ua - mean[a["frame"]], ub - mean[b["frame"]]))
                    else:
                        other_frame.append((ua, ub))
    return {
        "same_revolution_two_frames": {"n": len(same_rev), "corr": _corr(same_rev)},
        "next_revolution_same_frame_raw": {"n": len(same_frame_raw), "corr": _corr(same_frame_raw)},
        "next_revolution_same_frame_minus_frame_mean": {"n": len(same_frame), "corr": _corr(same_frame)},
        "next_revolution_other_frame": {"n": len(other_frame), "corr": _corr(other_frame)},
    }


def prior_dependence(runs: list[dict[str, Any]]) -> dict[str, Any] | None:
    ms = [m for r in runs for m in r["matches"] if m.get("predicted_error") is not None]
    if len(ms) < 3:
        return None
    e = np.array([m["error"] for m in ms])
    p = np.array([m["predicted_error"] for m in ms])
    return {"n": len(ms), **_fit(p, e)}


def prior_dependence_at_image_origin(runs: list[dict[str, Any]]) -> dict[str, Any] | None:
    """:func:`prior_dependence` with both errors taken against the frame image's *true origin*
    ``T_k ∘ δ`` instead of ``T_k`` (needs the frames' scans): the matcher's own error against
    the prior's error of the same quantity. The image offset δ, shared by the two errors when
    they are measured from ``T_k``, then drops out."""
    e, p = [], []
    for r in runs:
        if r["truth"] is None:
            continue
        delta = {f["index"]: d for f in r["frames"] if (d := image_offset(f, r["truth"])) is not None}
        for m in r["matches"]:
            d = delta.get(m["frame"])
            if d is None or m.get("predicted_error") is None:
                continue
            z_true = np.asarray(m["z_true"], dtype=np.float64)
            z_origin = _compose(_inverse(d), z_true)
            for out, key in ((e, "error"), (p, "predicted_error")):
                v = z_true + np.asarray(m[key], dtype=np.float64) - z_origin
                v[2] = _wrap(v[2])
                out.append(v)
    if len(e) < 3:
        return None
    ea, pa = np.array(e), np.array(p)
    return {"n": len(ea), **_fit(pa, ea), "rms_error": np.sqrt((ea**2).mean(axis=0)).tolist()}


def image_offset(frame: dict[str, Any], truth: dict[int, np.ndarray]) -> np.ndarray | None:
    """δ = T_k⁻¹ ∘ (true origin of the frame's image), averaged over its scans (frame axes), or
    None without the scans or their truth."""
    scans = frame.get("scans")
    k = frame["revolution"]
    if not scans or k not in truth:
        return None
    x_hat = np.asarray(frame["pose"], dtype=np.float64)
    t_k_inv = _inverse(truth[k])
    d = [_compose(t_k_inv, _compose(_compose(truth[s["revolution"]], _inverse(np.asarray(s["pose"], dtype=np.float64))), x_hat)) for s in scans if s["revolution"] in truth]
    if not d:
        return None
    a = np.array(d)
    return np.array([a[:, 0].mean(), a[:, 1].mean(), math.atan2(np.sin(a[:, 2]).mean(), np.cos(a[:, 2]).mean())])


def offset_explains(runs: list[dict[str, Any]], min_matches: int = 3) -> dict[str, Any] | None:
    pred, meas = [], []
    for r in runs:
        if r["truth"] is None:
            continue
        first = min((f["index"] for f in r["frames"]), default=None)
        delta = {f["index"]: d for f in r["frames"] if f["index"] != first and (d := image_offset(f, r["truth"])) is not None}
        by_frame: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        for m in r["matches"]:
            d = delta.get(m["frame"])
            if d is None:
                continue
            z_true = np.asarray(m["z_true"], dtype=np.float64)
            # The match sees the vehicle relative to the image's true origin: z = δ⁻¹ ∘ z_true.
            pe = _compose(_inverse(d), z_true) - z_true
            pe[2] = _wrap(pe[2])
            by_frame.setdefault(m["frame"], []).append((pe, np.asarray(m["error"], dtype=np.float64)))
        for lst in by_frame.values():
            if len(lst) >= min_matches:
                pred.append(np.mean([a for a, _ in lst], axis=0))
                meas.append(np.mean([b for _, b in lst], axis=0))
    if len(pred) < 3:
        return None
    p, m = np.array(pred), np.array(meas)
    return {
        "frames": len(p),
        **_fit(p, m),
        "rms_frame_mean_error": np.sqrt((m**2).mean(axis=0)).tolist(),
        "rms_predicted": np.sqrt((p**2).mean(axis=0)).tolist(),
        "rms_after": np.sqrt(((m - p) ** 2).mean(axis=0)).tolist(),
    }


def _axes(v: list[float], fmt: str = "{:.3f}", yaw_deg: bool = False) -> str:
    vals = [v[0], v[1], math.degrees(v[2]) if yaw_deg else v[2]]
    return " / ".join(fmt.format(x) for x in vals)


def report(runs: list[dict[str, Any]]) -> str:
    lines = [f"# Match-error structure over {len(runs)} run(s): {', '.join(r['name'] for r in runs)}", ""]
    cal = calibration(runs)
    lines += ["## 1. Calibration (x / y m, yaw °; mean (e/σ)² is 1 if the reported variance is right)", "",
              "| matches | n | mean (e/σ)² x / y / yaw | RMS error | median σ |", "|---|---|---|---|---|"]
    for name, v in cal.items():
        if name == "n":
            continue
        lines.append(f"| {name} | {v['n']} | {_axes(v['mean_normalised_sq'], '{:.2f}')} | {_axes(v['rms_error'], yaw_deg=True)} | {_axes(v['median_std'], yaw_deg=True)} |")
    lines += ["", "## 2. Correlation of normalised errors between matches (0 if independent)", "", "| pair | n | x / y / yaw |", "|---|---|---|"]
    for name, v in correlations(runs).items():
        lines.append(f"| {name.replace('_', ' ')} | {v['n']} | {_axes(v['corr'], '{:.2f}')} |")
    pd = prior_dependence(runs)
    lines += ["", "## 3. Dependence on the prior (0 if the match is independent of the filter)", ""]
    lines.append("no predicted errors in the log" if pd is None else f"against the true pose at the frame's revolution: {pd['n']} matches, corr {_axes(pd['corr'], '{:.2f}')}, slope {_axes(pd['slope'], '{:.2f}')}")
    po = prior_dependence_at_image_origin(runs)
    if po is not None:
        lines.append(f"against the true origin of the frame's image: {po['n']} matches, corr {_axes(po['corr'], '{:.2f}')}, slope {_axes(po['slope'], '{:.2f}')}; the matcher's own RMS error {_axes(po['rms_error'], yaw_deg=True)}")
    oe = offset_explains(runs)
    lines += ["", "## 4. Each frame's mean match error against its stored image's offset", ""]
    if oe is None:
        lines.append("no frame scans (or truth) in the logs")
    else:
        lines += [
            f"{oe['frames']} frames (≥ 3 matches each, frame 0 excluded): corr {_axes(oe['corr'], '{:.2f}')}, slope {_axes(oe['slope'], '{:.2f}')}",
            f"RMS of the frame-mean error {_axes(oe['rms_frame_mean_error'], yaw_deg=True)}; predicted {_axes(oe['rms_predicted'], yaw_deg=True)}; after subtracting the prediction {_axes(oe['rms_after'], yaw_deg=True)}",
        ]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=Path, required=True, help="park_sweep.py --log directory")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--scenario", default="park")
    ap.add_argument("--all-runs", action="store_true", help="include the perturbed runs (_p…) of each seed")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    a = ap.parse_args()
    runs = load_runs(a.logs, a.scenario, a.seeds, a.all_runs)
    if not runs:
        print(f"error: no {a.scenario}_seedN_matches.json for seeds {a.seeds} in {a.logs}", file=sys.stderr)
        return 2
    print(report(runs))
    if a.json:
        a.json.write_text(json.dumps({"runs": [r["name"] for r in runs], "calibration": calibration(runs), "correlations": correlations(runs),
                                      "prior_dependence": prior_dependence(runs),
                                      "prior_dependence_at_image_origin": prior_dependence_at_image_origin(runs), "image_offset": offset_explains(runs)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
