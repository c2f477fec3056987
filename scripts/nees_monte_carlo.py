#!/usr/bin/env python3
"""The textbook Monte-Carlo NEES test of the Scan-SLAM filter (Bar-Shalom, Li & Kirubarajan,
*Estimation with Applications to Tracking and Navigation*, §5.4.2) over simulated drives.

The `park` drive is deterministic (crates/k2pi-core/src/sim/trajectory.rs has no randomness;
the seed draws the scene and the sensor noise), so the seeds are Monte-Carlo runs of one drive:
at each revolution k the NEES averaged over the M runs, ε̄_k = (1/M) Σ_i ε_k^i, must lie in
[χ²_{3M}(0.025)/M, χ²_{3M}(0.975)/M] (``k2pi.evaluation.monte_carlo_nees``). This script checks
that the runs really line up (same revolutions, times and true poses, same gauge revolution),
then prints for both measures — plain (world frame, the reported covariance with the compass's
consider rotation) and gauge-fixed (relative to the vehicle's pose at landmark frame 0's revolution) — the per-run single-run
fractions, the Monte-Carlo fraction of revolutions in bounds, and where it fails: which side,
which revolutions, which part of the drive (from the true motion: straight / turn / turn onset /
braking / stopped).

    python scripts/nees_monte_carlo.py --logs /tmp/nees --seeds 8 9 10 11 12 13 14 15 --run --cache /tmp/k2pi_sim_cache
    python scripts/nees_monte_carlo.py --logs /tmp/nees --seeds 0 1 2 3 4 5 6 7 --json mc.json --plot mc.png
    python scripts/nees_monte_carlo.py --logs /tmp/nees --seeds 0 … 15 --perturb 0 1e-6 2e-6

``--perturb ε …`` reads the runs of ``park_sweep.py --perturb`` (the compass turned by ε): the
filter is chaotic in its last bits, so the test is repeated in each realization and the spread
printed (the default's gauge-fixed fraction over 16 park seeds was 78.8 % unperturbed and
43.6 % at ε = 10⁻⁶ rad: docs/pipeline.md, *Session 9*).

``--logs DIR`` holds ``park_sweep.py --log`` outputs (``SCENARIO_seedN_trajectory.npz``);
``--run`` first runs ``park_sweep.py`` (``nice`` +5, ``--jobs``) for the seeds whose file is missing.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def log_name(scenario: str, seed: int, perturb_rad: float = 0.0) -> str:
    """The trajectory log ``park_sweep.py --log`` writes for one run (``--perturb`` ε ≠ 0 adds
    ``_pε``)."""
    from park_sweep import log_stem

    return f"{log_stem(scenario, seed, perturb_rad)}_trajectory.npz"


def load_runs(logs: Path, scenario: str, seeds: list[int], perturb_rad: float = 0.0) -> list[dict[str, np.ndarray]]:
    from park_sweep import nees_series

    runs = []
    for s in seeds:
        with np.load(logs / log_name(scenario, s, perturb_rad)) as z:
            d = {k: z[k] for k in z.files}
        plain, gauge = nees_series(d["pose"], d["covariance"], d["truth"], d["new_frame"], d["gauge_relative"], d["gauge_covariance"])
        if "nees_plain" in d:  # written by park_sweep.py: the same computation
            assert np.allclose(d["nees_plain"], plain, equal_nan=True) and np.allclose(d["nees_gauge_fixed"], gauge, equal_nan=True)
        d["nees_plain"], d["nees_gauge_fixed"], d["seed"] = plain, gauge, np.array(s)
        runs.append(d)
    return runs


def check_alignment(runs: list[dict[str, np.ndarray]]) -> dict[str, Any]:
    """The runs' revolutions, times, true poses and gauge revolution against the first run."""
    ref = runs[0]
    out: dict[str, Any] = {"revolutions": len(ref["revolution"]), "same_revolutions": True, "max_dt_s": 0.0, "max_dpos_m": 0.0, "max_dyaw_rad": 0.0}
    # Landmark frame 0 is the first new frame (its EKF index is not 0 when scan clones come first).
    g0 = [int(r["revolution"][np.nonzero(r["new_frame"] >= 0)[0][0]]) if (r["new_frame"] >= 0).any() else None for r in runs]
    out["gauge_revolutions"] = sorted(set(g0), key=lambda v: -1 if v is None else v)
    for r in runs[1:]:
        if not np.array_equal(r["revolution"], ref["revolution"]):
            out["same_revolutions"] = False
            continue
        out["max_dt_s"] = max(out["max_dt_s"], float(np.max(np.abs(r["t_s"] - ref["t_s"]))))
        out["max_dpos_m"] = max(out["max_dpos_m"], float(np.max(np.abs(r["truth"][:, :2] - ref["truth"][:, :2]))))
        out["max_dyaw_rad"] = max(out["max_dyaw_rad"], float(np.max(np.abs(r["truth"][:, 2] - ref["truth"][:, 2]))))
    out["aligned"] = bool(out["same_revolutions"] and out["max_dt_s"] < 1e-9 and out["max_dpos_m"] < 1e-9 and out["max_dyaw_rad"] < 1e-12 and len(out["gauge_revolutions"]) == 1)
    return out


def drive_parts(t_s: np.ndarray, truth: np.ndarray) -> tuple[list[str], np.ndarray]:
    """A label per revolution from the true motion (central differences between revolutions):
    ``stopped`` (< 0.3 m/s), ``turn onset`` (the first two revolutions turning faster than
    3°/s after a straight), ``turn``, ``braking`` (decelerating by more than 0.15 m/s²), else
    ``straight``; and the distance driven (m) at each revolution."""
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(truth[:, :2], axis=0).T))])
    speed = np.gradient(dist, t_s)
    rate = np.degrees(np.gradient(np.unwrap(truth[:, 2]), t_s))
    acc = np.gradient(speed, t_s)
    turning = np.abs(rate) > 3.0
    labels = []
    for k in range(len(t_s)):
        if speed[k] < 0.3:
            lab = "stopped"
        elif turning[k] and (k < 1 or not turning[k - 1] or (k >= 2 and not turning[k - 2])):
            lab = "turn onset"
        elif turning[k]:
            lab = "turn"
        else:
            lab = "straight"
        if acc[k] < -0.15 and lab != "stopped":
            lab += ", braking"
        labels.append(lab)
    return labels, dist


def stretches(mask: np.ndarray, gap: int = 0) -> list[tuple[int, int]]:
    """Index ranges [a, b] (inclusive) of the runs of True in ``mask``, runs separated by at
    most ``gap`` False entries merged."""
    idx = np.nonzero(mask)[0]
    out: list[tuple[int, int]] = []
    for k in idx:
        if out and k - out[-1][1] <= gap + 1:
            out[-1] = (out[-1][0], int(k))
        else:
            out.append((int(k), int(k)))
    return out


def describe(name: str, test: dict[str, Any], ref: dict[str, np.ndarray], labels: list[str], dist: np.ndarray) -> list[str]:
    rev, t = ref["revolution"], ref["t_s"]
    lines = [
        f"### {name}: Monte-Carlo NEES over {test['runs_max']} runs (bounds [{test['bounds'][0]:.3f}, {test['bounds'][1]:.3f}], χ²_{3 * test['runs_max']}/{test['runs_max']})",
        f"inside on **{100 * test['within']:.1f} %** of {test['n_times']} revolutions, below {100 * test['below_fraction']:.1f} %, above {100 * test['above_fraction']:.1f} %; grand mean NEES {test['mean']:.2f} (3 if consistent)",
    ]
    tested = test["runs"] > 0
    kinds = sorted(set(labels))
    per = []
    for kind in kinds:
        m = tested & np.array([lab == kind for lab in labels])
        if m.any():
            per.append(f"{kind}: {int(m.sum())} rev., in {100 * np.mean(test['inside'][m]):.0f} / below {100 * np.mean(test['below'][m]):.0f} / above {100 * np.mean(test['above'][m]):.0f} %")
    lines.append("by part of the drive: " + "; ".join(per))
    lines.append("")
    lines.append("| side | revolutions (failing / span, gaps ≤ 3 merged) | t (s) | distance (m) | ε̄ range of the failing | parts of the drive (failing) |")
    lines.append("|---|---|---|---|---|---|")
    for side in ("below", "above"):
        for a, b in stretches(test[side], gap=3):
            fail = [k for k in range(a, b + 1) if test[side][k]]
            parts: dict[str, int] = {}
            for k in fail:
                parts[labels[k]] = parts.get(labels[k], 0) + 1
            seg = test["anees"][fail]
            lines.append(
                f"| {side} | {int(rev[a])}–{int(rev[b])} ({len(fail)} / {b - a + 1}) | {t[a]:.0f}–{t[b]:.0f} | {dist[a]:.0f}–{dist[b]:.0f} | "
                f"{np.min(seg):.2f}–{np.max(seg):.2f} | {', '.join(f'{k} {v}' for k, v in parts.items())} |"
            )
    return lines


def realizations(logs: Path, scenario: str, seeds: list[int], perturbs: list[float]) -> list[dict[str, Any]]:
    """The Monte-Carlo test (plain and gauge-fixed) in each realization: the same seeds run with
    the compass turned by each ε (``park_sweep.py --perturb``). The filter is chaotic, so one
    realization's fraction is one draw of a quantity that moves by tens of points."""
    from k2pi.evaluation import monte_carlo_nees

    out = []
    for e in perturbs:
        runs = load_runs(logs, scenario, seeds, e)
        if not check_alignment(runs)["aligned"]:
            raise SystemExit(f"the runs of perturbation {e:g} do not line up")
        row: dict[str, Any] = {"perturb_rad": e}
        for key, name in (("nees_plain", "plain"), ("nees_gauge_fixed", "gauge-fixed")):
            t = monte_carlo_nees(np.array([r[key] for r in runs]), 3)
            row[name] = {"within": t["within"], "below": t["below_fraction"], "above": t["above_fraction"], "mean": t["mean"]}
        out.append(row)
    return out


def describe_realizations(rows: list[dict[str, Any]], n_seeds: int) -> list[str]:
    lines = [
        f"### The test in {len(rows)} realizations ({n_seeds} seeds each): % of revolutions inside / below / above (grand mean NEES)",
        "",
        "| compass turned by (rad) | plain | gauge-fixed |",
        "|---|---|---|",
    ]
    for r in rows:
        cells = [f"{100 * r[n]['within']:.1f} / {100 * r[n]['below']:.1f} / {100 * r[n]['above']:.1f} ({r[n]['mean']:.2f})" for n in ("plain", "gauge-fixed")]
        lines.append(f"| {r['perturb_rad']:g} | {cells[0]} | {cells[1]} |")
    means = [100 * np.mean([r[n]["within"] for r in rows]) for n in ("plain", "gauge-fixed")]
    lows = [100 * min(r[n]["within"] for r in rows) for n in ("plain", "gauge-fixed")]
    lines.append(f"| mean (lowest) | {means[0]:.1f} ({lows[0]:.1f}) | {means[1]:.1f} ({lows[1]:.1f}) |")
    return lines


def main(argv: list[str] | None = None) -> int:
    from k2pi.evaluation import monte_carlo_nees, nees_bounds

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--logs", required=True, help="folder of park_sweep.py --log outputs")
    p.add_argument("--scenario", default="park")
    p.add_argument("--seeds", type=int, nargs="+", required=True)
    p.add_argument("--run", action="store_true", help="run park_sweep.py for the seeds whose log is missing")
    p.add_argument("--cache", help="park_sweep.py --cache (with --run)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--set", action="append", default=[], help="park_sweep.py --set (with --run)")
    p.add_argument(
        "--perturb", type=float, nargs="+", default=[0.0],
        help="realizations: the runs of park_sweep.py --perturb ε for each ε given (0 = unperturbed); "
        "the detail is for the first, then a table of the test in every realization",
    )
    p.add_argument("--json", help="write the per-revolution series and the test to this JSON file")
    p.add_argument("--plot", help="write a PNG of ε̄_k with its bounds")
    a = p.parse_args(argv)
    logs = Path(a.logs)
    missing = sorted({s for s in a.seeds for e in a.perturb if not (logs / log_name(a.scenario, s, e)).exists()})
    if missing:
        if not a.run:
            raise SystemExit(f"no log for seeds {missing} in {logs} (perturbations {a.perturb}; use --run)")
        cmd = [sys.executable, str(Path(__file__).resolve().parent / "park_sweep.py"), "--scenario", a.scenario, "--seeds", *map(str, missing), "--jobs", str(a.jobs), "--log", str(logs)]
        cmd += ["--perturb", *map(str, a.perturb)]
        cmd += ["--cache", a.cache] if a.cache else []
        for s in a.set:
            cmd += ["--set", s]
        subprocess.run(["nice", "-n", "5", *cmd], check=True)
    runs = load_runs(logs, a.scenario, a.seeds, a.perturb[0])
    al = check_alignment(runs)
    print(f"# Monte-Carlo NEES, {a.scenario}, seeds {a.seeds} ({len(runs)} runs{f', perturbation {a.perturb[0]:g} rad' if a.perturb[0] else ''})")
    print(
        f"alignment: {al['revolutions']} revolutions, same in every run: {al['same_revolutions']}; max |Δt| {al['max_dt_s']:.3g} s, "
        f"max |Δ true position| {al['max_dpos_m']:.3g} m, |Δ true yaw| {al['max_dyaw_rad']:.3g} rad; gauge (frame 0) made at revolution(s) {al['gauge_revolutions']}"
    )
    if not al["aligned"]:
        raise SystemExit("the runs do not line up: the Monte-Carlo average over them is not defined")
    ref = runs[0]
    labels, dist = drive_parts(ref["t_s"], ref["truth"])
    lo1, hi1 = nees_bounds(3)
    print("\n| seed | plain: in / below / above (mean) | gauge-fixed: in / below / above (mean) |")
    print("|---|---|---|")
    for r in runs:
        cells = []
        for key in ("nees_plain", "nees_gauge_fixed"):
            v = r[key][~np.isnan(r[key])]
            cells.append(f"{100 * np.mean((v >= lo1) & (v <= hi1)):.1f} / {100 * np.mean(v < lo1):.1f} / {100 * np.mean(v > hi1):.1f} % ({np.mean(v):.2f})")
        print(f"| {int(r['seed'])} | {cells[0]} | {cells[1]} |")
    out: dict[str, Any] = {"scenario": a.scenario, "seeds": a.seeds, "alignment": al, "revolution": ref["revolution"].tolist(), "t_s": ref["t_s"].tolist(), "part": labels, "distance_m": dist.tolist()}
    tests = {}
    for key, name in (("nees_plain", "plain"), ("nees_gauge_fixed", "gauge-fixed")):
        mat = np.array([r[key] for r in runs])
        tests[name] = t = monte_carlo_nees(mat, 3)
        print()
        print("\n".join(describe(name, t, ref, labels, dist)))
        out[name] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in t.items()}
        out[name]["per_run"] = {int(r["seed"]): r[key].tolist() for r in runs}
        # Pooled: every run's every pose against the single-run bounds (not the textbook test).
        v = mat[~np.isnan(mat)]
        out[name]["pooled_single_run_within"] = float(np.mean((v >= lo1) & (v <= hi1)))
        print(f"(pooled: {100 * out[name]['pooled_single_run_within']:.1f} % of all {v.size} run-poses inside the single-run bounds)")
    if len(a.perturb) > 1:
        out["realizations"] = realizations(logs, a.scenario, a.seeds, a.perturb)
        print()
        print("\n".join(describe_realizations(out["realizations"], len(a.seeds))))
    if a.json:
        Path(a.json).write_text(json.dumps(out, allow_nan=True))
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
        for ax, name in zip(axes, ("plain", "gauge-fixed")):
            t = tests[name]
            ax.semilogy(ref["revolution"], t["anees"], "-", lw=1, label=f"ε̄_k over {t['runs_max']} runs")
            ax.plot(ref["revolution"], t["lower"], "k--", lw=0.8)
            ax.plot(ref["revolution"], t["upper"], "k--", lw=0.8, label="95 % bounds")
            for k, lab in enumerate(labels):
                if lab.startswith("turn"):
                    ax.axvspan(ref["revolution"][k] - 0.5, ref["revolution"][k] + 0.5, color="0.9", lw=0)
            ax.set_ylabel(f"{name} NEES")
            ax.set_title(f"{name}: inside on {100 * t['within']:.1f} % of revolutions (grey: turning)")
            ax.legend(loc="upper left", fontsize=8)
        axes[1].set_xlabel("revolution")
        fig.tight_layout()
        fig.savefig(a.plot, dpi=100)
    return 0


if __name__ == "__main__":
    sys.exit(main())
