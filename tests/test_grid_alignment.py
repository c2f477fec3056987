"""scripts/grid_alignment.py on synthetic logs with a planted structure: runs whose estimated
frame is turned by a known φ from the truth, three of them within 1° of the scene's axes
(one of them at 89.6°, i.e. aligned with the other axis) with matches half as wrong, and the
NEES planted so that the aligned runs fail. Checked against the planted values and a direct
numpy computation. Plus the folding of angles onto the axes, the CLI and its missing-file
error."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from _scripts import load_script

N = 120  # revolutions per run
PHI_DEG = [0.3, -2.4, 89.6, 3.1, -0.2, -4.7]
ALIGNED = {0, 2, 4}


def _module():
    return load_script("grid_alignment")


def _plant(logs: Path, scenario: str = "park") -> dict[int, np.ndarray]:
    """Writes the runs; returns each run's planted match errors (M × 3: x, y m, yaw rad)."""
    rng = np.random.default_rng(11)
    errors = {}
    for s, phi in enumerate(PHI_DEG):
        aligned = s in ALIGNED
        truth = np.column_stack([2.0 * np.arange(N), np.zeros(N), np.full(N, 0.3)])
        pose = truth.copy()
        pose[:, 2] += np.radians(phi) + rng.normal(0.0, 0.0005, N)
        pose[5] = np.nan  # a revolution without an estimate is not counted
        inside = 0.5 if aligned else 0.95
        nees = np.where(rng.uniform(size=N) < inside, 2.5, 0.05)
        nees[0] = np.nan
        np.savez(logs / f"{scenario}_seed{s}_trajectory.npz", pose=pose, truth=truth, nees_plain=nees, nees_gauge_fixed=nees[::-1].copy())
        scale = 0.5 if aligned else 1.0
        e = rng.normal(0.0, 1.0, (200, 3)) * np.array([0.08, 0.14, math.radians(0.4)]) * scale
        matches = [{"revolution": i, "frame": 0, "accepted": True, "error": list(map(float, e[i])), "mahalanobis2": 0.6 * scale + 0.3,
                    "error_nees": 1.5 * scale} for i in range(len(e))]
        matches.append({"revolution": 7, "frame": 1, "accepted": False, "reason": "psr"})  # rejected: not counted
        (logs / f"{scenario}_seed{s}_matches.json").write_text(json.dumps({"matches": matches, "frames": [], "counts": {}}))
        errors[s] = e
    return errors


def test_axis_distance_folds_onto_the_nearest_axis() -> None:
    m = _module()
    assert m.axis_distance_deg(0.3) == pytest.approx(0.3)
    assert m.axis_distance_deg(-0.3) == pytest.approx(0.3)
    assert m.axis_distance_deg(89.6) == pytest.approx(0.4)
    assert m.axis_distance_deg(46.0) == pytest.approx(44.0)
    assert m.axis_distance_deg(-135.5) == pytest.approx(44.5)
    assert m.axis_distance_deg(9.2, scene_axes_deg=10.0) == pytest.approx(0.8)


def test_runs_and_groups_are_the_planted_ones(tmp_path: Path) -> None:
    m = _module()
    errors = _plant(tmp_path)
    runs = m.load(tmp_path, "park", list(range(len(PHI_DEG))), [0.0])
    for s, r in enumerate(runs):
        assert r["name"] == f"park_seed{s}"
        assert r["phi_deg"] == pytest.approx(PHI_DEG[s], abs=0.01)
        assert r["matches"] == 200
        rms = np.sqrt(np.mean(errors[s] ** 2, axis=0))
        np.testing.assert_allclose(r["match_rms"], [rms[0], rms[1], math.degrees(rms[2])], rtol=1e-12)
        with np.load(tmp_path / f"park_seed{s}_trajectory.npz") as f:
            n = f["nees_plain"][1:]
        assert r["plain_inside"] == pytest.approx(np.mean((n >= 0.2158) & (n <= 9.3484)))
    g = m.group_means(runs, 1.0)
    assert g["aligned"]["runs"] == 3 and g["others"]["runs"] == 3
    al = [errors[s] for s in sorted(ALIGNED)]
    want = np.mean([np.sqrt(np.mean(e[:, 2] ** 2)) for e in al])
    assert g["aligned"]["match_rms"][2] == pytest.approx(math.degrees(want), rel=1e-12)
    assert g["aligned"]["nis_mean"] == pytest.approx(0.6, abs=1e-12)
    assert g["others"]["nis_mean"] == pytest.approx(0.9, abs=1e-12)
    # Planted: the aligned runs' matches are half as wrong, and they fail the per-run test.
    assert g["aligned"]["match_rms"][2] < 0.7 * g["others"]["match_rms"][2]
    assert g["aligned"]["plain_runs_passing"] == 0 and g["others"]["plain_runs_passing"] == 3
    text = m.report(runs, g, 1.0)
    assert "| aligned | 3 |" in text and "| park_seed2 | +89.60° | 0.40° |" in text


def test_cli_writes_json_and_names_a_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = _module()
    _plant(tmp_path, "park_rot10")
    out = tmp_path / "g.json"
    args = ["--logs", str(tmp_path), "--scenario", "park_rot10", "--seeds", *map(str, range(len(PHI_DEG)))]
    assert m.main([*args, "--scene-axes-deg", "10", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    # Axes at 10°: the run at +0.3° is now 9.7° from them, none is aligned any more.
    assert res["groups"]["aligned"]["runs"] == 0 and res["groups"]["others"]["runs"] == len(PHI_DEG)
    assert "from the axes" in capsys.readouterr().out
    assert m.main(["--logs", str(tmp_path), "--scenario", "park_rot10", "--seeds", "0", "99"]) == 2
    assert "park_rot10_seed99_trajectory.npz is missing" in capsys.readouterr().err
