"""The Monte-Carlo NEES test (``k2pi.evaluation.monte_carlo_nees``; Bar-Shalom, Li &
Kirubarajan §5.4.2) and its χ² quantiles.

Independent truths: scipy.stats.chi2 for the quantiles and distribution function (the library
computes them itself, without scipy); errors drawn from known covariances with fixed seeds,
where the fraction of times whose run-averaged NEES falls inside the bounds is known exactly —
≈ 95 % for a filter that reports the true covariance, and for one that reports it scaled by s,
P(lo·M/s ≤ χ²_{nM} ≤ hi·M/s) from scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from k2pi import InvalidInputError
from k2pi.cli.process import CHI2_2_HI, CHI2_2_LO, CHI2_3_HI, CHI2_3_LO, nees_stats, pose_nees
from k2pi.evaluation import chi2_cdf, chi2_quantile, monte_carlo_nees, nees, nees_bounds


@pytest.mark.parametrize("dof", [1, 2, 3, 5, 6, 12, 24, 45, 48, 99, 300])
def test_chi2_quantile_and_cdf_match_scipy(dof: int) -> None:
    for p in (1e-6, 1e-3, 0.025, 0.05, 0.3, 0.5, 0.9, 0.975, 0.999, 1 - 1e-6):
        q = chi2_quantile(p, dof)
        assert q == pytest.approx(chi2.ppf(p, dof), rel=1e-10, abs=1e-12)
        assert chi2_cdf(q, dof) == pytest.approx(p, rel=1e-10, abs=1e-14)
    for x in (0.0, 0.01, 0.7 * dof, dof, dof + 1.0, 1.5 * dof + 3.0, 5.0 * dof + 20.0):
        assert chi2_cdf(x, dof) == pytest.approx(chi2.cdf(x, dof), rel=1e-11, abs=1e-15)


def test_bounds_are_the_chi2_region_of_the_run_average() -> None:
    # Single run: the per-run NEES's constants (now computed by nees_bounds) are the printed
    # tables' values and scipy's.
    assert (CHI2_3_LO, CHI2_3_HI) == nees_bounds(3) == pytest.approx((0.2158, 9.348), abs=1e-3)
    assert (CHI2_2_LO, CHI2_2_HI) == nees_bounds(2) == pytest.approx((0.0506, 7.378), abs=1e-3)
    assert nees_bounds(3) == pytest.approx((chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)), rel=1e-10)
    # M runs: χ²_{nM}(α/2) / M, χ²_{nM}(1 − α/2) / M (8 runs of a 3-DoF pose: 1.55, 4.92).
    for m in (2, 8, 16):
        lo, hi = nees_bounds(3, m)
        assert lo == pytest.approx(chi2.ppf(0.025, 3 * m) / m, rel=1e-10)
        assert hi == pytest.approx(chi2.ppf(0.975, 3 * m) / m, rel=1e-10)
    assert nees_bounds(3, 8) == pytest.approx((1.550, 4.921), abs=1e-3)
    lo99, hi99 = nees_bounds(3, 8, confidence=0.99)
    assert lo99 < 1.55 and hi99 > 4.93
    for bad in (dict(dof=0), dict(dof=3, runs=0), dict(dof=3, confidence=1.0), dict(dof=2.5)):
        with pytest.raises(InvalidInputError):
            nees_bounds(**bad)
    with pytest.raises(InvalidInputError, match="p must be"):
        chi2_quantile(0.0, 3)


def _draws(runs: int, times: int, scale: float, seed: int) -> np.ndarray:
    """(runs, times) NEES of a 3-DoF filter that reports ``scale`` × the covariance its errors
    are drawn from; every run and time has its own random SPD covariance (as a filter's does)."""
    rng = np.random.default_rng(seed)
    out = np.empty((runs, times))
    for i in range(runs):
        a = rng.normal(size=(times, 3, 3)) * np.array([0.3, 0.1, 0.01])[:, None]
        cov = a @ np.swapaxes(a, 1, 2) + np.diag([1e-3, 1e-3, 1e-6])
        e = np.einsum("kij,kj->ki", np.linalg.cholesky(cov), rng.normal(size=(times, 3)))
        out[i] = nees(e, scale * cov)
    return out


def _expected_within(runs: int, scale: float) -> float:
    lo, hi = nees_bounds(3, runs)
    return float(chi2.cdf(hi * runs * scale, 3 * runs) - chi2.cdf(lo * runs * scale, 3 * runs))


@pytest.mark.parametrize("runs", [1, 8, 16])
def test_a_consistent_filter_is_inside_on_95_percent_of_times(runs: int) -> None:
    t = monte_carlo_nees(_draws(runs, 3000, 1.0, seed=runs), 3)
    # Binomial standard deviation of the fraction over 3000 independent times: 0.004.
    assert t["within"] == pytest.approx(0.95, abs=0.015)
    assert t["below_fraction"] == pytest.approx(0.025, abs=0.012)
    assert t["above_fraction"] == pytest.approx(0.025, abs=0.012)
    assert t["mean"] == pytest.approx(3.0, abs=0.1)
    assert t["n_times"] == 3000 and t["runs_max"] == runs
    assert np.all(t["runs"] == runs)
    assert t["bounds"] == pytest.approx(list(nees_bounds(3, runs)))
    assert np.array_equal(t["inside"] | t["below"] | t["above"], np.ones(3000, bool))


@pytest.mark.parametrize(("scale", "side"), [(2.0, "below"), (0.5, "above")])
def test_a_covariance_scaled_by_2_or_half_fails_over_8_runs(scale: float, side: str) -> None:
    """Reporting 2 × the true covariance (conservative) puts the run average under the lower
    bound, 0.5 × (over-confident) over the upper one; both fail the 90 % criterion over 8 runs
    (inside on ≈ 42 % / 28 % of times). On ONE run the same 2 × scaling stays inside on 93 % of
    times: the single-run test cannot see it, the Monte-Carlo one can."""
    t8 = monte_carlo_nees(_draws(8, 3000, scale, seed=20), 3)
    assert t8["within"] == pytest.approx(_expected_within(8, scale), abs=0.03)
    assert t8["within"] < 0.6
    assert t8[f"{side}_fraction"] > 0.4
    assert t8["mean"] == pytest.approx(3.0 / scale, rel=0.05)
    t1 = monte_carlo_nees(_draws(1, 3000, scale, seed=21), 3)
    assert t1["within"] == pytest.approx(_expected_within(1, scale), abs=0.02)
    if scale == 2.0:
        assert t1["within"] > 0.9  # the single-run 95 % test passes a 2× conservative filter


def test_missing_values_and_singular_covariances() -> None:
    a = np.array([[1.0, np.nan, 3.0, 0.1], [2.0, np.nan, np.nan, 0.1], [3.0, np.nan, 4.0, math.inf]])
    t = monte_carlo_nees(a, 3)
    assert list(t["runs"]) == [3, 0, 2, 3]
    assert t["anees"][0] == pytest.approx(2.0) and np.isnan(t["anees"][1]) and t["anees"][2] == pytest.approx(3.5)
    lo3, hi3 = nees_bounds(3, 3)
    lo2, hi2 = nees_bounds(3, 2)
    assert t["lower"][0] == pytest.approx(lo3) and t["upper"][2] == pytest.approx(hi2)
    assert np.isnan(t["lower"][1])
    assert t["n_times"] == 3  # the time with no run is not tested
    assert list(t["inside"]) == [True, False, True, False] and bool(t["above"][3])
    assert t["within"] == pytest.approx(2 / 3) and t["above_fraction"] == pytest.approx(1 / 3)
    with pytest.raises(InvalidInputError, match="runs, times"):
        monte_carlo_nees(np.ones(5), 3)
    with pytest.raises(InvalidInputError, match="negative"):
        monte_carlo_nees(-np.ones((2, 5)), 3)


def test_nees_against_an_explicit_inverse_and_the_pose_nees() -> None:
    rng = np.random.default_rng(5)
    a = rng.normal(size=(50, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(3)
    e = rng.normal(size=(50, 3))
    ref = np.array([ei @ np.linalg.inv(ci) @ ei for ei, ci in zip(e, cov)])
    assert np.allclose(nees(e, cov), ref, rtol=1e-10)
    e2 = e.copy()
    e2[3] = np.nan
    cov2 = cov.copy()
    cov2[7] = 0.0
    got = nees(e2, cov2)
    assert np.isnan(got[3]) and got[7] == math.inf and np.allclose(np.delete(got, [3, 7]), np.delete(ref, [3, 7]))
    with pytest.raises(InvalidInputError, match="errors must be"):
        nees(e, cov[:, :2, :2])
    # Poses: the yaw error wraps; the per-run statistics are the per-pose NEES counted.
    truth = rng.normal(size=(50, 3))
    est = truth + e * [1, 1, 0.01]
    est[0, 2] = truth[0, 2] + 2 * math.pi + 0.01 * e[0, 2]
    cov_p = cov * np.array([1, 1, 0.01])[:, None] * np.array([1, 1, 0.01])[None, :]
    n3, n2 = pose_nees(est, cov_p, truth)
    assert np.allclose(n3, ref, rtol=1e-8)
    assert np.allclose(n2, [ei[:2] @ np.linalg.solve(ci[:2, :2], ei[:2]) for ei, ci in zip(e, cov)], rtol=1e-8)
    st = nees_stats(est, cov_p, truth)
    assert st["within_95_3dof"] == pytest.approx(np.mean((ref >= CHI2_3_LO) & (ref <= CHI2_3_HI)))
