"""scripts/nees_per_run_reference.py on synthetic trajectory logs whose errors have a known
time structure: independent errors (a consistent run almost never falls under 90 %), one error
shared by each whole run (a run is all in or all out: it passes with the per-pose 95 %), and a
first-order autoregressive error, checked against a direct simulation of that process (the
naive reference), for one run and for the Monte-Carlo test's sets of runs. Plus the CLI: its
tables, its JSON, and the errors for a missing log and bad arguments."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from _scripts import load_script
from _synthetic_logs import write_straight_run

N_REV = 240
COV = np.diag([0.05**2, 0.03**2, math.radians(0.4) ** 2])


def _module():
    return load_script("nees_per_run_reference")


def _ar1(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    """(n, 3) unit-variance first-order autoregressive series, one per axis."""
    z = np.zeros((n, 3))
    z[0] = rng.standard_normal(3)
    for t in range(1, n):
        z[t] = rho * z[t - 1] + math.sqrt(1 - rho**2) * rng.standard_normal(3)
    return z


def _write(logs: Path, seed: int, z: np.ndarray, suffix: str = "") -> None:
    """A straight drive (1 m per revolution) whose errors are ``L z_t`` with ``L Lᵀ`` the
    reported covariance (world and gauge-relative alike); frame 0 made at revolution 0, at its
    true pose exactly."""
    write_straight_run(logs, f"park_seed{seed}{suffix}", z @ np.linalg.cholesky(COV).T, COV)


def _pass_rate_direct(rho: float, runs: int, n: int, rng: np.random.Generator) -> float:
    """The naive reference: simulate the process itself and count the runs at ≥ 90 %."""
    lo, hi = 0.2157952826, 9.3484036045
    z = np.zeros((runs, n, 3))
    z[:, 0] = rng.standard_normal((runs, 3))
    for t in range(1, n):
        z[:, t] = rho * z[:, t - 1] + math.sqrt(1 - rho**2) * rng.standard_normal((runs, 3))
    q = np.sum(z**2, axis=2)
    return float(np.mean(np.mean((q > lo) & (q < hi), axis=1) >= 0.9))


def test_whitened_errors_are_the_nees(tmp_path: Path) -> None:
    mod = _module()
    rng = np.random.default_rng(3)
    z = rng.standard_normal((N_REV, 3))
    _write(tmp_path, 0, z)
    names, w = mod.load(tmp_path, "park", [0], [0.0])
    assert names == ["park_seed0"]
    np.testing.assert_allclose(w["plain"][0], z, atol=1e-9)
    assert np.all(np.isnan(w["gauge-fixed"][0][0])) and np.allclose(w["gauge-fixed"][0][1:], z[1:], atol=1e-9)


def test_independent_errors_almost_always_pass(tmp_path: Path) -> None:
    mod = _module()
    rng = np.random.default_rng(5)
    for s in range(20):
        _write(tmp_path, s, rng.standard_normal((N_REV, 3)))
    _, z = mod.load(tmp_path, "park", list(range(20)), [0.0])
    r = mod.reference(z["plain"], draws=4000, seed=1)
    assert all(abs(v) < 0.1 for v in r["acf_lags"]["1"])
    # Binomial(240, 0.95) is under 90 % with probability ≈ 4·10⁻⁴.
    assert r["reference_p_pass"] > 0.99
    assert r["observed_runs_passing"] >= 19
    assert abs(r["reference_mean_fraction"] - 0.95) < 0.005


def test_an_error_shared_by_each_run_passes_at_the_per_pose_rate(tmp_path: Path) -> None:
    mod = _module()
    rng = np.random.default_rng(7)
    for s in range(30):
        _write(tmp_path, s, np.repeat(rng.standard_normal((1, 3)), N_REV, axis=0))
    _, z = mod.load(tmp_path, "park", list(range(30)), [0.0])
    r = mod.reference(z["gauge-fixed"], draws=20000, seed=2)
    np.testing.assert_allclose(r["acf_lags"]["60"], 1.0, atol=1e-9)
    # All in or all out: the run passes exactly when its one NEES is inside, P = 0.95.
    assert abs(r["reference_p_pass"] - 0.95) < 0.01
    assert r["reference_p10_fraction"] in (0.0, 1.0)


@pytest.mark.parametrize("rho", [0.9, 0.98])
def test_an_autoregressive_error_matches_a_direct_simulation(tmp_path: Path, rho: float) -> None:
    mod = _module()
    rng = np.random.default_rng(11)
    for s in range(60):
        _write(tmp_path, s, _ar1(rng, N_REV, rho))
    _, z = mod.load(tmp_path, "park", list(range(60)), [0.0])
    r = mod.reference(z["plain"], draws=20000, seed=3)
    direct = _pass_rate_direct(rho, 20000, N_REV, np.random.default_rng(13))
    np.testing.assert_allclose(r["acf_lags"]["1"], rho, atol=0.02)
    assert abs(r["reference_p_pass"] - direct) < 0.03, (r["reference_p_pass"], direct)
    # The correlated process fails more runs than independent errors would.
    assert direct < 0.99


def test_cli_prints_the_table_and_json_and_names_a_missing_log(tmp_path: Path, capsys) -> None:
    mod = _module()
    rng = np.random.default_rng(17)
    for s in range(4):
        _write(tmp_path, s, _ar1(rng, N_REV, 0.95))
        _write(tmp_path, s, _ar1(rng, N_REV, 0.95), suffix="_p1e-06")
    out_json = tmp_path / "ref.json"
    args = ["--logs", str(tmp_path), "--seeds", "0", "1", "2", "3", "--perturb", "0", "1e-6", "--draws", "500", "--json", str(out_json)]
    assert mod.main(args) == 0
    out = capsys.readouterr().out
    assert "8 runs (park_seed0 … park_seed3_p1e-06)" in out
    assert "| plain |" in out and "| gauge-fixed |" in out
    assert "The textbook Monte-Carlo test (the NEES averaged over the 4 runs of each realization" in out
    doc = json.loads(out_json.read_text())
    assert len(doc["measures"]["gauge-fixed"]["monte_carlo_observed"]) == 2
    assert doc["measures"]["plain"]["runs"] == 8 and len(doc["runs"]) == 8
    assert mod.main(["--logs", str(tmp_path), "--seeds", "0", "9"]) == 2
    assert "park_seed9_trajectory.npz is missing" in capsys.readouterr().err
    assert mod.main(["--logs", str(tmp_path), "--seeds", "0", "--draws", "5"]) == 2
    assert "--draws 5" in capsys.readouterr().err
    assert mod.main(["--logs", str(tmp_path), "--seeds", "0", "--mc-sets", "5"]) == 2
    assert "--mc-sets 5" in capsys.readouterr().err


def test_monte_carlo_part_matches_the_library_test_and_a_direct_simulation(tmp_path: Path) -> None:
    """The observed fraction of each realization is k2pi.evaluation.monte_carlo_nees's; the
    reference's distribution of that fraction for M consistent AR(1) runs matches sets of M
    runs of the process simulated directly; a filter reporting twice its covariance lies far
    under the reference."""
    from k2pi.evaluation import monte_carlo_nees

    mod = _module()
    rng = np.random.default_rng(19)
    m, rho = 8, 0.97
    for s in range(m):
        _write(tmp_path, s, _ar1(rng, N_REV, rho))
        _write(tmp_path, s, _ar1(rng, N_REV, rho) / math.sqrt(2.0), suffix="_p1e-06")  # errors half the variance reported
    _, z = mod.load(tmp_path, "park", list(range(m)), [0.0, 1e-6])
    groups = [np.arange(0, m), np.arange(m, 2 * m)]
    r = mod.reference(z["plain"], draws=2000, seed=4, groups=groups, mc_sets=3000)
    for g, obs in zip(groups, r["monte_carlo_observed"]):
        assert obs == pytest.approx(monte_carlo_nees(np.sum(z["plain"][g] ** 2, axis=2), dof=3)["within"], abs=1e-12)
    assert r["monte_carlo_runs_per_realization"] == m
    assert abs(r["monte_carlo_reference_mean"] - 0.95) < 0.01
    # The naive reference: sets of M directly simulated runs, the same test.
    from k2pi.evaluation import nees_bounds

    lo, hi = nees_bounds(3, runs=m)
    drng = np.random.default_rng(23)
    fr = []
    for _ in range(400):
        zz = np.stack([_ar1(drng, N_REV, rho) for _ in range(m)])
        avg = np.mean(np.sum(zz**2, axis=2), axis=0)
        fr.append(np.mean((avg > lo) & (avg < hi)))
    assert abs(np.percentile(fr, 10) - r["monte_carlo_reference_p10"]) < 0.04, (np.percentile(fr, 10), r["monte_carlo_reference_p10"])
    # The realization with a doubled covariance: mean NEES 1.5, far under the χ²₂₄/8 bound 1.73.
    assert r["monte_carlo_observed"][1] < r["monte_carlo_reference_p10"] - 0.3


def test_seed_mean_statistic_finds_an_error_every_run_shares(tmp_path: Path) -> None:
    mod = _module()
    rng = np.random.default_rng(29)
    m = 12
    shared = np.zeros((N_REV, 3))
    shared[N_REV // 2 :, 0] = 1.5  # the second half: every run off by 1.5 σ in x
    for s in range(m):
        _write(tmp_path, s, rng.standard_normal((N_REV, 3)) + shared)
    _, z = mod.load(tmp_path, "park", list(range(m)), [0.0])
    st = mod.seed_mean_statistic(z["plain"], [np.arange(m)])
    assert len(st) == 10
    # Each tenth is 24 revolutions of a χ²₃-like statistic: noisy one by one, 3 on average.
    assert all(1.8 < v < 4.5 for v in st[:5]) and abs(np.mean(st[:5]) - 3.0) < 0.4, st
    # M·1.5²/(1 + 1.5²) ≈ 8.3 from x, plus ≈ 2 from y and yaw.
    assert all(v > 7.5 for v in st[5:]), st


def test_removing_the_seed_mean_takes_out_a_shared_error_s_correlation(tmp_path: Path) -> None:
    """Independent errors plus one error every run shares over the whole drive: the shared part
    is perfectly correlated in time; removed, what is left is white."""
    mod = _module()
    rng = np.random.default_rng(31)
    m = 10
    shared = np.repeat(np.array([[1.0, -1.0, 1.0]]), N_REV, axis=0)  # half of each axis' variance
    for s in range(m):
        _write(tmp_path, s, (rng.standard_normal((N_REV, 3)) + shared) / math.sqrt(2.0))
    _, z = mod.load(tmp_path, "park", list(range(m)), [0.0])
    groups = [np.arange(m)]
    kept = mod.reference(z["plain"], draws=500, seed=1, groups=groups, mc_sets=200)
    removed = mod.reference(z["plain"], draws=500, seed=1, groups=groups, mc_sets=200, remove_seed_mean=True)
    assert all(0.35 < v < 0.65 for v in kept["acf_lags"]["60"])
    assert all(abs(v) < 0.1 for v in removed["acf_lags"]["60"])
