"""scripts/gauge_yaw_structure.py on synthetic logs with a planted structure: straight drives whose
gauge-fixed yaw error is a per-run offset (0.3-0.8° either way) plus white noise (0.2°), with
position errors of the σ given (0.1 m); three runs with no offset and little error of any kind,
whose NEES falls under the lower bound.
Checked against the planted values and a direct numpy computation. Plus the CLI and its
missing-file error."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from _scripts import load_script

N = 200  # revolutions per run
RUNS = 24
QUIET = (3, 11, 17)  # runs with no offset and 0.02° of noise


def _module():
    return load_script("gauge_yaw_structure")


def _plant(logs: Path) -> np.ndarray:
    """Writes the runs; returns their yaw errors (deg, RUNS × (N − 1): revolutions 1 … N − 1)."""
    rng = np.random.default_rng(5)
    sd = math.hypot(0.5, 0.2)
    truth = np.column_stack([3.0 * np.arange(N), np.zeros(N), np.zeros(N)])
    errs = []
    offsets = np.linspace(0.3, 0.8, RUNS) * np.where(np.arange(RUNS) % 2, 1.0, -1.0)
    for s in range(RUNS):
        e = np.zeros(N)
        quiet = s in QUIET
        e[1:] = rng.normal(0.0, 0.02, N - 1) if quiet else offsets[s] + rng.normal(0.0, 0.2, N - 1)
        exy = rng.normal(0.0, 0.002 if quiet else 0.1, (N, 2))
        rel = truth - truth[0]
        gauge_relative = rel.copy()
        gauge_relative[:, :2] += exy
        gauge_relative[:, 2] += np.radians(e)
        gauge_relative[0] = np.nan  # frame 0's own revolution: not counted
        cov = np.tile(np.diag([0.01, 0.01, math.radians(sd) ** 2]), (N, 1, 1))
        nees = (e / sd) ** 2 + np.sum(exy**2, axis=1) / 0.01
        nees[0] = np.nan
        new_frame = np.full(N, -1)
        new_frame[0] = 0
        np.savez(
            logs / f"park_seed{s}_trajectory.npz", truth=truth, new_frame=new_frame, gauge_relative=gauge_relative,
            gauge_covariance=cov, nees_gauge_fixed=nees,
        )
        errs.append(e[1:])
    return np.array(errs)


def test_offsets_revolutions_and_failures_are_the_planted_ones(tmp_path: Path) -> None:
    m = _module()
    errs = _plant(tmp_path)
    runs = m.load(tmp_path, "park", list(range(RUNS)), [0.0])
    assert [r["err_deg"].size for r in runs] == [N - 1] * RUNS
    np.testing.assert_allclose(np.array([r["err_deg"] for r in runs]), errs, atol=1e-9)
    o = m.offsets(runs)
    means = errs.mean(axis=1)
    assert o["runs"] == RUNS
    assert o["offset_std_deg"] == pytest.approx(means.std(), abs=1e-9)
    assert o["within_run_rms_deg"] == pytest.approx(np.sqrt(np.mean((errs - means[:, None]) ** 2)), abs=1e-9)
    loud = [s for s in range(RUNS) if s not in QUIET]
    assert 0.15 < np.sqrt(np.mean((errs[loud] - means[loud, None]) ** 2)) < 0.25  # the planted 0.2°
    assert o["filter_std_deg"] == pytest.approx(math.hypot(0.5, 0.2), abs=1e-9)
    rows = m.by_revolution(runs, [0, 1, 50, 199, 400])
    assert [b["revolution"] for b in rows] == [1, 50, 199]  # 0 and 400 are not counted by any run
    for b in rows:
        assert b["runs"] == RUNS
        assert b["rms_deg"] == pytest.approx(np.sqrt(np.mean(errs[:, b["revolution"] - 1] ** 2)), abs=1e-9)
    z = m.z2_by_tenth(runs, 0.9)
    assert z["failing_below"]["runs"] == [f"park_seed{s}" for s in QUIET]
    assert max(z["failing_below"]["z2_by_tenth"]) < 0.01
    assert all(0.5 < v < 1.6 for v in z["others"]["z2_by_tenth"])
    text = m.report({"offsets": o, "by_revolution": rows, "z2_by_tenth": z})
    assert "failing below: park_seed3, park_seed11, park_seed17" in text


def test_cli_writes_json_and_names_a_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = _module()
    _plant(tmp_path)
    out = tmp_path / "g.json"
    assert m.main(["--logs", str(tmp_path), "--seeds", *map(str, range(RUNS)), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["offsets"]["runs"] == RUNS and len(res["z2_by_tenth"]["failing_below"]["runs"]) == len(QUIET)
    assert "RMS over runs" in capsys.readouterr().out
    assert m.main(["--logs", str(tmp_path), "--seeds", "0", "99"]) == 2
    assert "park_seed99_trajectory.npz is missing" in capsys.readouterr().err
