"""The full ``park`` evaluation (issue 4 §4) on a seed the pipeline was not tuned on
(development used seeds 0-3; this is held-out seed 4). Slow: one ≈1 km, ≈330 s drive simulated
and processed.

What is asserted strictly: the issue's ATE targets (≤ 0.5 m and ≥ 5× below dead reckoning) and
the loop (≤ 0.3 %) on the frame-smoothed trajectory (``trajectory_smoothed.tum``,
``metrics.smoothed``; with session 9's default 0.168 m, 16.0× on this seed, 0.11-0.35 m and 7.7-39× on
seeds 0-15); the
filter's NEES inside the two-sided 95 % χ²₃ bounds on ≥ 90 % of poses (the causal filter's
covariance, the issue's target; 99.4 % measured, and 97.5 % for the gauge-fixed NEES relative
to landmark frame 0 that the target is judged on); and, on the causal trajectory
(``trajectory.tum``), the loop and a regression guard (ATE ≤ 1 m, ≥ 3×: 0.543 m, 4.9× on this
seed, 0.23-1.79 m on seeds 0-15, so the ATE targets are not met robustly by the causal filter;
docs/pipeline.md, "Session 3")."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from k2pi.cli import main

from test_pipeline_bad_input import check_outputs

SEED = 4

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def park_report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out: Path = tmp_path_factory.mktemp("park") / "demo"
    assert main(["demo", "--out", str(out), "--seed", str(SEED), "--quiet"]) == 0
    return check_outputs(out)


def test_park_loop_closes_and_beats_dead_reckoning(park_report: dict[str, Any]) -> None:
    m = park_report["metrics"]
    assert m["path_length_m"] > 900
    assert m["final_position_error_started_together_pct"] <= 0.3
    # The causal filter (trajectory.tum): a regression guard looser than the issue's ATE targets
    # (seeds 0-15, session 9's default: 0.23-1.79 m, 1.5-17x; this seed 0.543 m, 4.9x).
    assert m["slam"]["ate"]["rmse_m"] <= 1.0
    assert m["ate_ratio_dead_reckoning_over_slam"] >= 3.0
    # The issue's NEES target, strictly (the causal filter's covariance), both ways: the plain
    # world-frame NEES (99.4 % on this seed) and the gauge-fixed one, relative to landmark
    # frame 0 (97.5 %; the one the target is judged on, docs/pipeline.md).
    assert m["nees"]["within_95_3dof"] >= 0.9
    assert m["nees_gauge_fixed"]["within_95_3dof"] >= 0.9
    assert park_report["counts"]["loop_closures"] >= 1
    assert park_report["landmark_frames"] >= 40


def test_park_issue_targets_on_the_smoothed_trajectory(park_report: dict[str, Any]) -> None:
    m = park_report["metrics"]
    sm = m["smoothed"]
    assert sm["anchored_fraction"] >= 0.99
    assert sm["slam"]["ate"]["rmse_m"] <= 0.5
    assert sm["ate_ratio_dead_reckoning_over_slam"] >= 5.0
    assert sm["final_position_error_started_together_pct"] <= 0.3
    # The smoothing uses every later loop closure: it should not be worse than the causal filter.
    assert sm["slam"]["ate"]["rmse_m"] <= m["slam"]["ate"]["rmse_m"]
