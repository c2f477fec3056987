"""The full ``park`` evaluation (issue 4 §4) on a seed the pipeline was not tuned on
(development used seeds 0-3; this is held-out seed 4). Slow: one ≈1 km, ≈330 s drive simulated
and processed.

What is asserted strictly: the loop closes to ≤ 0.3 % of the distance, the SLAM ATE is ≤ 1 m
and ≥ 3× below dead reckoning (a regression guard), and the filter's NEES is inside the
two-sided 95 % χ²₃ bounds on ≥ 90 % of poses (the issue's target; 99.1 / 99.4 % measured on
this seed without and with the 1-µrad chaos probe of scripts/park_sweep.py).

The issue's ATE targets (≤ 0.5 m and ≥ 5× below dead reckoning) stay a non-strict xfail: met on
this seed (0.47 / 0.40 m, 5.7 / 6.7×) but not robustly on held-out seeds 5-7 (0.49-1.30 m), and the
result is chaotic in the matcher's last bits (docs/pipeline.md, "Session 3")."""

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
    # A regression guard looser than the issue's ATE targets below (held-out seeds 4-7 measured
    # 0.40-1.30 m, 2.1-6.7x; this seed 0.47 / 0.40 m).
    assert m["slam"]["ate"]["rmse_m"] <= 1.0
    assert m["ate_ratio_dead_reckoning_over_slam"] >= 3.0
    # The issue's NEES target, strictly.
    assert m["nees"]["within_95_3dof"] >= 0.9
    assert park_report["counts"]["loop_closures"] >= 1
    assert park_report["landmark_frames"] >= 40


@pytest.mark.xfail(strict=False, reason="issue 4 §4 ATE targets not met robustly: held-out seeds 4-7 gave 0.40-0.47 / 0.51-0.56 / 1.09-1.30 / 0.49-0.89 m (docs/pipeline.md, Session 3)")
def test_park_issue_targets(park_report: dict[str, Any]) -> None:
    m = park_report["metrics"]
    assert m["slam"]["ate"]["rmse_m"] <= 0.5
    assert m["ate_ratio_dead_reckoning_over_slam"] >= 5.0
    assert m["nees"]["within_95_3dof"] >= 0.9
