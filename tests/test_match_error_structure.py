"""scripts/match_error_structure.py on synthetic match logs with a planted structure: known
calibration ratios, a known share of error common to the matches of one revolution, a known
dependence on the prior, and frames whose older scans were drawn displaced by a known vector
(the image-offset prediction must then explain the frames' mean match errors)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from _scripts import SCRIPTS, load_script

SCRIPT = SCRIPTS / "match_error_structure.py"


def _module():
    return load_script("match_error_structure")


def _write_run(logs: Path, seed: int, rng: np.random.Generator, *, std_true: np.ndarray, std_reported: np.ndarray,
               shared: float, prior_slope: float, displace: np.ndarray | None, n_rev: int = 200) -> None:
    """A straight drive along x (3 m per revolution), a frame every 5 revolutions from the
    scans of its last 5 revolutions, 3 matches per revolution against the 3 newest frames.
    Match error = offset of its frame's image (when ``displace``: the 4 older scans drawn
    ``displace`` off in the world, so the image origin is ``−0.8·displace`` off and the match
    error ``+0.8·displace``) + σ·(√shared·s_rev + √(1−shared)·u) + prior_slope·prior error."""

    truth = np.array([[3.0 * r, 0.0, 0.0] for r in range(n_rev)])
    frames, matches = [], []
    for k in range(0, n_rev, 5):
        scans = []
        for r in range(max(0, k - 4), k + 1):
            p = truth[r].copy()
            if displace is not None and r < k:
                p[:2] += displace
            scans.append({"revolution": r, "pose": p.tolist()})
        frames.append({"index": len(frames), "revolution": k, "pose": truth[k].tolist(), "scans": scans})
    for r in range(6, n_rev):
        s_rev = rng.normal(size=3)
        cands = [f for f in frames if f["revolution"] < r][-3:]
        for f in cands:
            z_true = np.array([3.0 * (r - f["revolution"]), 0.0, 0.0])
            n_scans = len(f["scans"])
            offset = np.zeros(3) if displace is None or n_scans < 2 else np.array([*(displace * (n_scans - 1) / n_scans), 0.0])
            prior = rng.normal(size=3) * std_true
            err = offset + std_true * (math.sqrt(shared) * s_rev + math.sqrt(1 - shared) * rng.normal(size=3)) + prior_slope * prior
            matches.append({
                "revolution": r, "frame": f["index"], "accepted": True, "age_revolutions": r - f["revolution"],
                "z": (z_true + err).tolist(), "z_true": z_true.tolist(), "error": err.tolist(),
                "std": std_reported.tolist(), "predicted_error": prior.tolist(),
            })
    (logs / f"park_seed{seed}_matches.json").write_text(json.dumps({"frames": frames, "matches": matches, "counts": {}}))
    np.savez(logs / f"park_seed{seed}_trajectory.npz", revolution=np.arange(n_rev), truth=truth)


def test_planted_calibration_correlation_and_prior_dependence_are_recovered(tmp_path: Path) -> None:
    mod = _module()
    rng = np.random.default_rng(7)
    std_true = np.array([0.05, 0.1, math.radians(0.3)])
    for seed in (0, 1):
        _write_run(tmp_path, seed, rng, std_true=std_true, std_reported=2 * std_true, shared=0.5, prior_slope=0.0, displace=None, n_rev=800)
    runs = mod.load_runs(tmp_path, "park", [0, 1], all_runs=False)
    assert [r["name"] for r in runs] == ["park_seed0", "park_seed1"]
    cal = mod.calibration(runs)["all"]
    # (σ_true / σ_reported)² = 0.25 on every axis.
    np.testing.assert_allclose(cal["mean_normalised_sq"], 0.25, rtol=0.08)
    np.testing.assert_allclose(cal["rms_error"], std_true, rtol=0.05)
    cor = mod.correlations(runs)
    np.testing.assert_allclose(cor["same_revolution_two_frames"]["corr"], 0.5, atol=0.05)
    np.testing.assert_allclose(cor["next_revolution_other_frame"]["corr"], 0.0, atol=0.05)
    pd = mod.prior_dependence(runs)
    np.testing.assert_allclose(pd["corr"], 0.0, atol=0.05)
    # No displaced scans: the predicted image offsets are all zero, nothing to explain.
    assert mod.offset_explains(runs)["rms_predicted"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)


def test_planted_prior_dependence_and_image_offsets_are_recovered(tmp_path: Path) -> None:
    mod = _module()
    rng = np.random.default_rng(8)
    std_true = np.array([0.02, 0.02, math.radians(0.1)])
    for seed in (0, 1, 2):
        # Each frame's older scans displaced by its own random vector: a different offset per frame.
        _write_run(tmp_path, seed, rng, std_true=std_true, std_reported=std_true, shared=0.0, prior_slope=0.5, displace=None, n_rev=800)
    runs = mod.load_runs(tmp_path, "park", [0, 1, 2], all_runs=False)
    # error = u + 0.5·prior with var(u) = var(prior): slope 0.5, corr 0.5/√1.25.
    pd = mod.prior_dependence(runs)
    np.testing.assert_allclose(pd["slope"], 0.5, atol=0.05)
    np.testing.assert_allclose(pd["corr"], 0.5 / math.sqrt(1.25), atol=0.05)

    logs = tmp_path / "offsets"
    logs.mkdir()
    for seed in range(3):
        _write_run(logs, seed, rng, std_true=std_true, std_reported=std_true, shared=0.0, prior_slope=0.0, displace=rng.normal(size=2) * 0.2)
    oe = mod.offset_explains(mod.load_runs(logs, "park", [0, 1, 2], all_runs=False))
    # The frames' mean errors are the planted offsets (up to the averaged noise): the
    # prediction from the scan placements explains them, slope 1, in x and y.
    assert oe["frames"] > 100
    np.testing.assert_allclose(oe["slope"][:2], 1.0, atol=0.03)
    assert min(oe["corr"][:2]) > 0.98
    assert max(oe["rms_after"][:2]) < 0.2 * min(oe["rms_frame_mean_error"][:2])


def test_the_command_line_prints_the_report_and_fails_clearly_without_logs(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    std = np.array([0.05, 0.1, 0.005])
    _write_run(tmp_path, 4, rng, std_true=std, std_reported=std, shared=0.0, prior_slope=0.0, displace=np.array([0.1, 0.0]))
    out = subprocess.run([sys.executable, str(SCRIPT), "--logs", str(tmp_path), "--seeds", "4", "--json", str(tmp_path / "s.json")],
                         capture_output=True, text=True, check=True).stdout
    assert "## 1. Calibration" in out and "## 4." in out and "park_seed4" in out
    assert json.loads((tmp_path / "s.json").read_text())["runs"] == ["park_seed4"]
    bad = subprocess.run([sys.executable, str(SCRIPT), "--logs", str(tmp_path), "--seeds", "99"], capture_output=True, text=True)
    assert bad.returncode == 2 and "no park_seedN_matches.json for seeds [99]" in bad.stderr
