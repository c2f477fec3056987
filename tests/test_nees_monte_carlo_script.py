"""scripts/nees_monte_carlo.py on synthetic trajectory logs with a known truth: a consistent
filter (errors drawn from the reported covariance) in one realization and one that reports
twice its real covariance in another; ``--perturb`` must test each realization and say so.
The gauge frame is found as the first new frame whatever its EKF index (scan clones may take
index 0)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from _scripts import load_script
from _synthetic_logs import write_straight_run


def _module():
    return load_script("nees_monte_carlo")


def _write(logs: Path, seed: int, suffix: str, rng: np.random.Generator, reported_over_true: float, gauge_index: int) -> None:
    """A straight drive (1 m per revolution, 200 revolutions), the first landmark frame made at
    revolution 0 with EKF index ``gauge_index``; errors N(0, C) with C = diag(0.04², 0.03², 0.5°²),
    the covariance reported as ``reported_over_true`` · C (world and gauge-relative alike)."""
    n = 200
    c = np.diag([0.04**2, 0.03**2, math.radians(0.5) ** 2])
    err = rng.multivariate_normal(np.zeros(3), c, size=n)
    err[0] = 0.0
    write_straight_run(logs, f"park_seed{seed}{suffix}", err, reported_over_true * c, gauge_index)


def test_each_realization_is_tested_and_a_doubled_covariance_is_caught(tmp_path: Path, capsys) -> None:
    mod = _module()
    rng = np.random.default_rng(11)
    seeds = list(range(8))
    for s in seeds:
        _write(tmp_path, s, "", rng, 1.0, gauge_index=3)  # index 3: clones took 0-2
        _write(tmp_path, s, "_p1e-06", rng, 2.0, gauge_index=3)
    rows = mod.realizations(tmp_path, "park", seeds, [0.0, 1e-6])
    consistent, doubled = rows
    # A consistent filter over 8 runs: inside on ≈ 95 % of revolutions; twice the covariance
    # halves the mean NEES (≈ 1.5 < the lower bound 1.55 for 8 runs): mostly below.
    for name in ("plain", "gauge-fixed"):
        assert consistent[name]["within"] > 0.88 and abs(consistent[name]["mean"] - 3.0) < 0.3
        assert doubled[name]["below"] > 0.4 and abs(doubled[name]["mean"] - 1.5) < 0.2
    assert mod.main(["--logs", str(tmp_path), "--seeds", *map(str, seeds), "--perturb", "0", "1e-6"]) == 0
    out = capsys.readouterr().out
    assert "gauge (frame 0) made at revolution(s) [0]" in out
    assert "### The test in 2 realizations (8 seeds each)" in out and "| 1e-06 |" in out and "| mean (lowest) |" in out


def test_a_missing_realization_is_named(tmp_path: Path) -> None:
    mod = _module()
    rng = np.random.default_rng(12)
    for s in (0, 1):
        _write(tmp_path, s, "", rng, 1.0, gauge_index=0)
    try:
        mod.main(["--logs", str(tmp_path), "--seeds", "0", "1", "--perturb", "0", "2e-6"])
    except SystemExit as exc:
        assert "no log for seeds [0, 1]" in str(exc) and "2e-06" in str(exc)
    else:
        raise AssertionError("a missing realization must stop the script")
