#!/usr/bin/env python3
"""What a *consistent* filter would score on the per-run NEES test of a drive.

Issue 4's target counts, in one run, the poses whose 3-DoF NEES lies inside the χ²₃ 95 %
bounds [0.216, 9.35], and asks for at least 90 %. A consistent filter is inside on 95 % of
poses on average over runs, but the fraction of *one* run varies with how correlated in time
its errors are: with independent errors a run of 300 poses is almost never under 90 %; with
one error shared by the whole run it is all in or all out. A SLAM filter's errors sit between
(a loop's worth of matches drifts together; the compass's rotation about the start is one draw
per run), so the per-run test has a failure rate of its own even for a perfect filter.

This script measures that rate for the drive at hand, from ``scripts/park_sweep.py --log``
outputs (``SCENARIO_seedN[_pε]_trajectory.npz``):

1. For each run and each pose, the whitened error ``z_t = L_t⁻¹ e_t`` (``L_t L_tᵀ`` the reported
   covariance, Cholesky; ``|z_t|²`` is the NEES), for both measures: plain (world frame) and
   gauge-fixed (relative to the gauge, the vehicle's pose at landmark frame 0's revolution, as
   ``park_sweep.py`` and ``report.json`` count it).
2. The autocorrelation of each whitened axis over lags of 0 … T−1 revolutions, pooled over the
   runs and over time (a stationary model): the mean product of the pairs ``k`` apart over the
   mean square (the unbiased form: an error shared by a whole run keeps correlation 1 at every
   lag), its Toeplitz matrix clipped to be positive semi-definite.
3. ``--draws`` synthetic runs of a consistent filter with exactly that time correlation:
   ``z_t`` Gaussian, N(0, I) at every pose (that is consistency), each axis with the measured
   autocorrelation, the axes independent. Their per-run fractions inside the bounds give the
   probability that a consistent filter's run reaches 90 %, to set beside the observed count.
4. The same for the textbook Monte-Carlo test (``scripts/nees_monte_carlo.py``): sets of M
   synthetic runs (M = the seeds of one realization), their NEES averaged at each revolution
   against the χ²₃ₘ/M bounds. The fraction of revolutions inside is 95 % on average for a
   consistent filter, but the average of M runs is as correlated in time as one run, so that
   fraction varies from one set of M runs to the next; the observed fraction of each
   realization is set beside its distribution.
5. Whether the M runs are Monte-Carlo runs of the filter's error model at all: at every
   revolution, ``M·|z̄_t|² / mean(z_t²)`` per axis summed (z̄_t the mean over the M runs of a
   realization), by tenth of the drive. It is ≈ 3 when the runs' errors are independent and
   zero-mean; an error the runs share (a sensor bias the simulator fixed for every seed, a
   manoeuvre the filter gets wrong the same way each time) makes it larger.

``--remove-seed-mean`` measures the autocorrelation after subtracting each realization's mean
over its runs (item 5's shared part, which a consistent filter would not have), to see whether
that part makes the reference more lenient.

The reference keeps the runs' time structure and replaces their per-pose statistics with the
ideal ones, so an observed count far below the reference is the filter's inconsistency, and a
count at the reference is what any consistent filter would show on this drive.

    python scripts/park_sweep.py --seeds 0 … 15 --perturb 0 1e-6 2e-6 --jobs 2 --cache C --log L
    python scripts/nees_per_run_reference.py --logs L --seeds 0 … 15 --perturb 0 1e-6 2e-6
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
from park_sweep import log_stem  # noqa: E402  (the scripts' folder, for the logs' names)

MEASURES = ("plain", "gauge-fixed")


def _bounds(runs: int = 1) -> tuple[float, float]:
    """The two-sided 95 % bounds of the 3-DoF NEES averaged over ``runs`` runs (χ²₃ₘ/M)."""
    from k2pi.evaluation import nees_bounds

    return nees_bounds(3, runs=runs)


def _whiten(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``L⁻¹ e`` per row (``L`` the Cholesky factor of ``cov``), NaN where the error or the
    covariance is not finite or the covariance is not positive definite."""
    z = np.full(err.shape, math.nan)
    for i, (e, c) in enumerate(zip(err, cov)):
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(c))):
            continue
        try:
            low = np.linalg.cholesky(0.5 * (c + c.T))
        except np.linalg.LinAlgError:
            continue
        z[i] = np.linalg.solve(low, e)
    return z


def whitened_errors(run: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """One run's whitened errors ``z_t`` (T, 3) for both measures. Gauge-fixed: relative to
    the run's first landmark frame (the first revolution with a ``new_frame``), against the
    truth relative to the true pose of that revolution; NaN up to and including it."""
    from park_sweep import gauge_truth

    from k2pi.pipeline import wrap

    e = np.asarray(run["pose"], dtype=np.float64) - np.asarray(run["truth"], dtype=np.float64)
    e[:, 2] = wrap(e[:, 2])
    out = {"plain": _whiten(e, np.asarray(run["covariance"], dtype=np.float64))}
    g = np.full(e.shape, math.nan)
    rel = np.asarray(run["gauge_relative"], dtype=np.float64)
    k, rel_true = gauge_truth(np.asarray(run["truth"], dtype=np.float64), run["new_frame"], rel)
    if k.any():
        eg = rel[k] - rel_true
        eg[:, 2] = wrap(eg[:, 2])
        g[k] = _whiten(eg, np.asarray(run["gauge_covariance"], dtype=np.float64)[k])
    out["gauge-fixed"] = g
    return out


def autocorrelation(z: np.ndarray) -> np.ndarray:
    """Per whitened axis, the autocorrelation at lags 0 … T−1 of runs ``z`` (R, T, 3), pooled
    over runs and time: the mean of z_t z_{t+k} over the pairs present, over the mean of z_t²
    over all present (1 at lag 0; 0 at a lag with no pair). Returns (3, T)."""
    _, t, d = z.shape
    acf = np.zeros((d, t))
    for a in range(d):
        x = z[:, :, a]
        ok = np.isfinite(x)
        x0 = np.where(ok, x, 0.0)
        var = float(np.sum(x0**2)) / max(int(ok.sum()), 1)
        if var <= 0:
            acf[a, 0] = 1.0
            continue
        for k in range(t):
            pairs = int(np.sum(ok[:, : t - k] & ok[:, k:]))
            acf[a, k] = float(np.sum(x0[:, : t - k] * x0[:, k:])) / pairs / var if pairs else 0.0
    return acf


def _factor(acf_axis: np.ndarray) -> np.ndarray:
    """A square root ``B`` (``B Bᵀ`` = the correlation matrix) of the Toeplitz matrix of one
    axis' autocorrelation, made positive semi-definite with unit diagonal."""
    t = len(acf_axis)
    idx = np.abs(np.arange(t)[:, None] - np.arange(t)[None, :])
    m = acf_axis[idx]
    w, v = np.linalg.eigh(m)
    m = (v * np.clip(w, 0.0, None)) @ v.T
    d = np.sqrt(np.clip(np.diag(m), 1e-12, None))
    m = m / np.outer(d, d)
    w, v = np.linalg.eigh(m)
    return v * np.sqrt(np.clip(w, 0.0, None))


def consistent_nees(acf: np.ndarray, draws: int, rng: np.random.Generator) -> np.ndarray:
    """The NEES (draws, T) of ``draws`` synthetic runs of a consistent filter whose whitened
    errors have the autocorrelation ``acf`` (3, T): z_t ~ N(0, I) at every pose."""
    d, t = acf.shape
    nees = np.zeros((draws, t))
    for a in range(d):
        b = _factor(acf[a])
        nees += (rng.standard_normal((draws, t)) @ b.T) ** 2
    return nees


def consistent_fractions(acf: np.ndarray, draws: int, rng: np.random.Generator, bounds: tuple[float, float] | None = None) -> np.ndarray:
    """Per-run fractions inside ``bounds`` (default: one run's χ²₃ 95 %) of ``draws``
    synthetic consistent runs with the autocorrelation ``acf``."""
    lo, hi = bounds or _bounds()
    nees = consistent_nees(acf, draws, rng)
    return np.mean((nees > lo) & (nees < hi), axis=1)


def consistent_monte_carlo_fractions(acf: np.ndarray, m: int, sets: int, rng: np.random.Generator) -> np.ndarray:
    """The textbook test's fraction of revolutions inside the χ²₃ₘ/M bounds for ``sets``
    sets of ``m`` synthetic consistent runs with the autocorrelation ``acf``."""
    lo, hi = _bounds(m)
    out = np.empty(sets)
    chunk = max(1, 4000 // m)
    for i in range(0, sets, chunk):
        k = min(chunk, sets - i)
        avg = consistent_nees(acf, k * m, rng).reshape(k, m, -1).mean(axis=1)
        out[i : i + k] = np.mean((avg > lo) & (avg < hi), axis=1)
    return out


def observed_fraction(z: np.ndarray, bounds: tuple[float, float] | None = None) -> float:
    """One run's fraction of poses (with a finite ``z``) whose NEES ``|z|²`` is inside
    ``bounds`` (default: one run's χ²₃ 95 %)."""
    ok = np.all(np.isfinite(z), axis=1)
    q = np.sum(z[ok] ** 2, axis=1)
    lo, hi = bounds or _bounds()
    return float(np.mean((q > lo) & (q < hi))) if len(q) else math.nan


def load(logs: Path, scenario: str, seeds: list[int], perturbs: list[float]) -> tuple[list[str], dict[str, np.ndarray]]:
    """The runs' names and whitened errors per measure, (R, T, 3) each, every run cut to the
    shortest; realization by realization (``perturbs``), seed by seed within one. Raises
    FileNotFoundError naming the first missing log."""
    names, per = [], {m: [] for m in MEASURES}
    for eps in perturbs:
        for s in seeds:
            path = logs / f"{log_stem(scenario, s, eps)}_trajectory.npz"
            if not path.exists():
                raise FileNotFoundError(f"{path} is missing: run scripts/park_sweep.py --scenario {scenario} --seeds {s}{f' --perturb {eps:g}' if eps else ''} --log {logs}")
            with np.load(path) as f:
                run = {k: f[k] for k in ("pose", "truth", "covariance", "new_frame", "gauge_relative", "gauge_covariance")}
            names.append(path.name[: -len("_trajectory.npz")])
            for m, z in whitened_errors(run).items():
                per[m].append(z)
    t = min(len(z) for z in per["plain"])
    return names, {m: np.array([z[:t] for z in zs]) for m, zs in per.items()}


def observed_monte_carlo_fraction(z: np.ndarray) -> float:
    """The textbook test on runs ``z`` (M, T, 3) of one realization: the fraction of
    revolutions (where every run has a NEES) whose NEES averaged over the M runs is inside
    the χ²₃ₘ/M bounds."""
    ok = np.all(np.isfinite(z), axis=(0, 2))
    avg = np.mean(np.sum(z[:, ok] ** 2, axis=2), axis=0)
    lo, hi = _bounds(len(z))
    return float(np.mean((avg > lo) & (avg < hi))) if len(avg) else math.nan


def reference(
    z: np.ndarray, draws: int, seed: int, threshold: float = 0.9, groups: list[np.ndarray] | None = None, mc_sets: int = 2000,
    remove_seed_mean: bool = False,
) -> dict[str, Any]:
    """Observed against the consistent reference for one measure's runs ``z`` (R, T, 3); with
    ``groups`` (the run indices of each realization, M runs each), the Monte-Carlo test too;
    ``remove_seed_mean``: the autocorrelation of the errors less each group's mean."""
    # Drop the leading poses where every run is undefined (the gauge frame's revolution).
    keep = np.any(np.all(np.isfinite(z), axis=2), axis=0)
    first = int(np.argmax(keep)) if keep.any() else 0
    z = z[:, first:]
    obs = np.array([observed_fraction(r) for r in z])
    if remove_seed_mean and groups:
        d = z.copy()
        for g in groups:
            with np.errstate(invalid="ignore"):
                d[g] = z[g] - np.nanmean(z[g], axis=0)
        acf = autocorrelation(d)
    else:
        acf = autocorrelation(z)
    sim = consistent_fractions(acf, draws, np.random.default_rng(seed))
    p = float(np.mean(sim >= threshold))
    n = len(obs)
    return {
        "runs": n,
        "poses_per_run": int(z.shape[1]),
        "observed_runs_passing": int(np.sum(obs >= threshold)),
        "observed_mean_fraction": float(np.nanmean(obs)),
        "reference_p_pass": p,
        "reference_expected_passing": p * n,
        # Binomial spread of that count for independent runs (runs of one seed are not: a floor).
        "reference_sd_passing": math.sqrt(n * p * (1 - p)),
        "reference_mean_fraction": float(np.mean(sim)),
        "reference_p10_fraction": float(np.percentile(sim, 10)),
        "acf_lags": {str(k): [float(v) for v in acf[:, k]] for k in (1, 10, 30, 60, 120) if k < acf.shape[1]},
    } | _monte_carlo(z, acf, groups, mc_sets, threshold, np.random.default_rng(seed + 1))


def seed_mean_statistic(z: np.ndarray, groups: list[np.ndarray], parts: int = 10) -> list[float]:
    """Per ``parts`` of the drive, the mean over its revolutions (and the realizations
    ``groups``) of ``Σ_axes M·z̄² / mean(z²)`` — 3 for independent zero-mean errors."""
    stats = []
    for g in groups:
        zz = z[g]
        m = len(zz)
        with np.errstate(invalid="ignore", divide="ignore"):
            zbar = np.nanmean(zz, axis=0)
            var = np.nanmean(zz**2, axis=0)
            stats.append(np.sum(m * zbar**2 / var, axis=1))
    st = np.nanmean(np.array(stats), axis=0)
    edges = np.linspace(0, len(st), parts + 1).astype(int)
    return [float(np.nanmean(st[a:b])) if np.any(np.isfinite(st[a:b])) else math.nan for a, b in zip(edges[:-1], edges[1:])]


def _monte_carlo(z: np.ndarray, acf: np.ndarray, groups: list[np.ndarray] | None, sets: int, threshold: float, rng: np.random.Generator) -> dict[str, Any]:
    if not groups or min(len(g) for g in groups) < 2 or len({len(g) for g in groups}) != 1:
        return {}
    m = len(groups[0])
    sim = consistent_monte_carlo_fractions(acf, m, sets, rng)
    return {
        "monte_carlo_runs_per_realization": m,
        "monte_carlo_observed": [observed_monte_carlo_fraction(z[g]) for g in groups],
        "monte_carlo_reference_mean": float(np.mean(sim)),
        "monte_carlo_reference_p10": float(np.percentile(sim, 10)),
        "monte_carlo_reference_p_pass": float(np.mean(sim >= threshold)),
        "seed_mean_statistic_by_tenth": seed_mean_statistic(z, groups),
    }


def report(names: list[str], rows: dict[str, dict[str, Any]], threshold: float) -> str:
    lines = [
        f"{len(names)} runs ({names[0]} … {names[-1]}); a run passes with ≥ {100 * threshold:.0f} % of poses inside the χ²₃ 95 % bounds",
        "",
        "| measure | observed: runs passing, mean fraction | consistent filter, same time correlation: P(pass), expected runs (± binomial sd), mean fraction, 10th percentile | whitened-error autocorrelation at lags 1 / 10 / 30 / 60 revolutions (axes 1, 2, 3) |",
        "|---|---|---|---|",
    ]
    for m, r in rows.items():
        lags = " ; ".join("/".join(f"{v:.2f}" for v in r["acf_lags"][k]) for k in ("1", "10", "30", "60") if k in r["acf_lags"])
        lines.append(
            f"| {m} | {r['observed_runs_passing']} of {r['runs']}, {100 * r['observed_mean_fraction']:.1f} % | "
            f"{r['reference_p_pass']:.3f}, {r['reference_expected_passing']:.1f} (± {r['reference_sd_passing']:.1f}), "
            f"{100 * r['reference_mean_fraction']:.1f} %, {100 * r['reference_p10_fraction']:.1f} % | {lags} |"
        )
    mc = {m: r for m, r in rows.items() if "monte_carlo_observed" in r}
    if mc:
        r0 = next(iter(mc.values()))
        lines += [
            "",
            f"The textbook Monte-Carlo test (the NEES averaged over the {r0['monte_carlo_runs_per_realization']} runs of each realization at every revolution, χ²₃ₘ/M 95 % bounds):",
            "",
            "| measure | observed % of revolutions inside, per realization | consistent filter, same time correlation: mean, 10th percentile, P(≥ threshold) |",
            "|---|---|---|",
        ]
        for m, r in mc.items():
            obs = " / ".join(f"{100 * v:.1f}" for v in r["monte_carlo_observed"])
            lines.append(f"| {m} | {obs} | {100 * r['monte_carlo_reference_mean']:.1f} %, {100 * r['monte_carlo_reference_p10']:.1f} %, {r['monte_carlo_reference_p_pass']:.3f} |")
        lines += [
            "",
            "Are the runs of a realization independent zero-mean draws? M·|z̄|²/mean(z²), axes summed, by tenth of the drive (≈ 3 if so):",
            "",
            "| measure | " + " | ".join(f"{10 * i}–{10 * (i + 1)} %" for i in range(10)) + " |",
            "|---|" + "---|" * 10,
        ]
        for m, r in mc.items():
            lines.append(f"| {m} | " + " | ".join(f"{v:.1f}" for v in r["seed_mean_statistic_by_tenth"]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=Path, required=True, help="park_sweep.py --log directory")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--scenario", default="park")
    ap.add_argument("--perturb", type=float, nargs="+", default=[0.0], help="the realizations to pool (park_sweep.py --perturb); 0 = unperturbed")
    ap.add_argument("--draws", type=int, default=20000, help="synthetic consistent runs")
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic runs")
    ap.add_argument("--threshold", type=float, default=0.9, help="the fraction of poses a run must have inside")
    ap.add_argument("--mc-sets", type=int, default=2000, help="synthetic sets of M runs for the Monte-Carlo test's reference")
    ap.add_argument("--remove-seed-mean", action="store_true", help="measure the time correlation after subtracting each realization's mean error over its runs")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    if a.mc_sets < 100:
        print(f"--mc-sets {a.mc_sets}: at least 100 synthetic sets are needed", file=sys.stderr)
        return 2
    if a.draws < 100:
        print(f"--draws {a.draws}: at least 100 synthetic runs are needed", file=sys.stderr)
        return 2
    if not 0.0 < a.threshold <= 1.0:
        print(f"--threshold {a.threshold}: must be in (0, 1]", file=sys.stderr)
        return 2
    try:
        names, z = load(a.logs, a.scenario, a.seeds, a.perturb)
    except FileNotFoundError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    n = len(a.seeds)
    groups = [np.arange(i * n, (i + 1) * n) for i in range(len(a.perturb))]
    rows = {m: reference(z[m], a.draws, a.seed, a.threshold, groups, a.mc_sets, a.remove_seed_mean) for m in MEASURES}
    print(report(names, rows, a.threshold))
    if a.json:
        a.json.write_text(json.dumps({"runs": names, "threshold": a.threshold, "measures": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
