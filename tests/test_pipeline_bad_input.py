"""Bad input to the pipeline (issue 4 §6): recordings with gaps, a compass that jumps, an
odometer that stops, a scan that matches nothing (open field), a dead front end / an
ill-conditioned update. Each is a real recording (k2pi.RecordingWriter) run through
``k2pi process``: nothing crashes, the filter keeps going on prediction and the report says
so, and every output file is complete and valid."""

from __future__ import annotations

import json
import re
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import k2pi
from k2pi.cli import main
from k2pi.pipeline import ScanSlam
from k2pi.trajectory_io import read_kitti, read_tum

from _pipeline_helpers import (
    revolutions,
    with_compass_jump,
    with_dead_radar,
    with_gaps,
    with_odometer_stop,
    write_recording,
)

DURATION_S = 24.0
SEED = 31


@pytest.fixture(scope="module")
def drive() -> list[Any]:
    """24 s of the park drive (seed 31), kept in memory and reused by every test."""
    return list(revolutions("park", seed=SEED, duration_s=DURATION_S))


def check_outputs(out: Path, revolutions_expected: int | None = None) -> dict[str, Any]:
    """Every output file exists, parses, and agrees with the others."""
    from PIL import Image

    report = json.loads((out / "report.json").read_text())
    n = report["revolutions"]
    if revolutions_expected is not None:
        assert n == revolutions_expected
    tum = read_tum(out / "trajectory.tum")
    kitti = read_kitti(out / "trajectory.kitti", out / "trajectory_times.txt")
    dr = read_tum(out / "dead_reckoning.tum")
    assert len(tum) == len(kitti) == len(dr) == n
    assert np.allclose(tum["x_m"], kitti["x_m"], atol=1e-4)
    assert np.allclose(tum["t_s"], kitti["t_s"], atol=1e-6)
    assert np.all(np.diff(tum["t_s"]) > 0)
    smoothed = read_tum(out / "trajectory_smoothed.tum")
    sk = read_kitti(out / "trajectory_smoothed.kitti", out / "trajectory_times.txt")
    assert len(smoothed) == len(sk) == n
    assert np.array_equal(smoothed["t_s"], tum["t_s"]) and np.allclose(smoothed["x_m"], sk["x_m"], atol=1e-4)
    assert np.all(np.isfinite(smoothed["x_m"]))
    with Image.open(out / "map.png") as im:
        im.load()
        w, h = im.size
    pgm = (out / "map.pgm").read_bytes()
    assert pgm.startswith(b"P5\n")
    header = pgm.split(b"\n", 4)
    assert header[2] == f"{w} {h}".encode() and header[3] == b"255"
    assert len(header[4]) == w * h
    yaml = (out / "map.yaml").read_text()
    for key in ("image: map.pgm", "resolution:", "origin:", "negate:", "occupied_thresh:", "free_thresh:"):
        assert key in yaml
    with Image.open(out / "fig5.png") as im:
        im.load()
    assert report["figure_error"] is None
    assert not list(out.glob("*.tmp"))
    for f in report["files"]:
        assert (out / f).is_file(), f
    return report


def process(tmp_path: Path, revs: Any, name: str) -> dict[str, Any]:
    rec = write_recording(tmp_path / f"{name}.mcap", revs)
    out = tmp_path / f"{name}_out"
    code = main(["process", str(rec), "--out", str(out), "--quiet"])
    assert code == 0
    return check_outputs(out)


def test_recording_with_gaps(tmp_path: Path, drive: list[Any]) -> None:
    rep = process(tmp_path, with_gaps(drive, drop=range(8, 11), thin={14: 120}), "gaps")
    assert rep["complete"]
    assert rep["counts"]["recording_gap"] >= 1
    assert rep["skipped"]["revolution_skipped"] == 1
    kinds = {e["kind"] for e in rep["events"]}
    assert {"recording_gap", "revolution_skipped"} <= kinds
    assert any("only 120 of 360 azimuths" in e["detail"] for e in rep["events"])
    # The filter went on: one pose per revolution present, and still close to the truth.
    assert rep["revolutions"] == len(drive) - 3
    assert rep["metrics"]["slam"]["ate"]["rmse_m"] < 1.0


def test_compass_that_jumps(tmp_path: Path, drive: list[Any]) -> None:
    rep = process(tmp_path, with_compass_jump(drive, t_jump_s=9.05, jump_deg=40.0), "jump")
    assert rep["counts"]["compass_jump"] == 1
    detail = next(e["detail"] for e in rep["events"] if e["kind"] == "compass_jump")
    assert re.search(r"stepped \+(39|40|41)\.\d deg", detail), detail
    # The jump was removed: the estimate does not swing by 40 degrees.
    assert rep["metrics"]["slam"]["ate"]["rmse_m"] < 1.0
    assert rep["metrics"]["slam"]["rpe"]["rotation_rmse_deg"] < 3.0


def test_odometer_that_stops(tmp_path: Path, drive: list[Any]) -> None:
    rep = process(tmp_path, with_odometer_stop(drive, t_stop_s=12.0), "odostop")
    assert rep["counts"]["odometer_silent"] == 1
    assert rep["counts"]["revolutions_odometer_silent"] >= 10
    # The radar keeps the estimate moving with the vehicle (coasting at its own speed
    # estimate, corrected by the matches).
    m = rep["metrics"]
    assert m["slam"]["ate"]["rmse_m"] < 1.0
    assert abs(m["slam"]["path_length_m"] - m["dead_reckoning"]["path_length_m"]) < 1e-6  # same truth
    assert m["slam"]["rpe"]["translation_rmse_m"] < 0.5  # per revolution: not stuck while coasting


def open_field_scenario(tmp_path: Path) -> Path:
    p = tmp_path / "empty.toml"
    p.write_text(
        "[scenario]\nname = 'empty'\nduration_s = 14\n"
        "[trajectory]\nwaypoints = [[0, 0], [200, 0]]\nspeed_kmh = 12\n"
    )
    return p


def test_scan_that_matches_nothing(tmp_path: Path) -> None:
    """Nothing but receiver noise in view: every match is rejected, the filter runs on
    prediction alone (= dead reckoning) and says so."""
    sim = k2pi.Simulator(open_field_scenario(tmp_path), seed=2)
    rep = process(tmp_path, iter(sim), "empty")
    n = rep["revolutions"]
    assert n >= 12
    # At most the first revolutions (vehicle still at rest: zero shift is the truth) match.
    assert rep["counts"].get("updates_accepted", 0) <= 3
    assert rep["skipped"]["revolutions_prediction_only"] >= n - 3
    assert rep["counts"].get("match_rejected_psr", 0) + rep["counts"].get("updates_gated", 0) >= n - 4
    tum = read_tum(tmp_path / "empty_out" / "trajectory.tum")
    dr = read_tum(tmp_path / "empty_out" / "dead_reckoning.tum")
    assert np.max(np.hypot(tum["x_m"] - dr["x_m"], tum["y_m"] - dr["y_m"])) < 0.5


def test_dead_front_end_and_ill_conditioned_updates(tmp_path: Path, drive: list[Any]) -> None:
    """Revolutions of constant samples give a flat image (no correlation peak: a singular
    peak shape); they are skipped with a reason, the rest is matched as usual."""
    bad = set(range(10, 14))
    rep = process(tmp_path, with_dead_radar(drive, bad), "dead")
    assert rep["complete"]
    assert rep["skipped"]["revolution_skipped"] == len(bad)
    assert sum("no signal" in e["detail"] for e in rep["events"]) == len(bad)
    assert rep["metrics"]["slam"]["ate"]["rmse_m"] < 1.0


def test_singular_measurement_covariance_is_refused_not_applied(drive: list[Any]) -> None:
    """An update whose covariance is not positive definite is an error value in the EKF,
    reported by the pipeline, and leaves the state as it was."""
    slam = ScanSlam(k2pi.RadarConfig(), k2pi.pipeline.PipelineConfig().with_overrides(
        matching={"min_translation_std_m": 0.0, "min_yaw_std_deg": 0.0, "covariance_scale": 1e-6}))
    for rev in drive[:4]:
        slam.step(rev)
    ekf = slam.ekf
    assert ekf is not None
    before = ekf.state.copy()
    with pytest.raises(k2pi.K2piError):
        ekf.update_relative(0, (1.0, 0.0, 0.0), np.zeros((3, 3)))
    assert np.array_equal(ekf.state, before)
    assert math.isfinite(float(ekf.vehicle_pose[0]))


def test_empty_and_truncated_recordings_still_give_complete_outputs(tmp_path: Path, drive: list[Any]) -> None:
    rec = write_recording(tmp_path / "short.mcap", drive[:3])
    data = rec.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])  # a recorder killed mid-run: no footer
    out = tmp_path / "cut_out"
    code = main(["process", str(cut), "--out", str(out), "--quiet"])
    assert code in (0, 1)
    check_outputs(out)
    missing = main(["process", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "x")])
    assert missing == 2
