"""``k2pi process`` on a real recording file, ``k2pi demo`` on a short drive, and the
pipeline tables of ``k2pi dump-config``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from k2pi.cli import main
from k2pi.pipeline import PipelineConfig

from _pipeline_helpers import revolutions, write_recording
from test_pipeline_bad_input import check_outputs


def test_process_a_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = write_recording(tmp_path / "run.mcap", revolutions("park", seed=41, duration_s=12.0))
    out = tmp_path / "out"
    assert main(["process", str(rec), "--out", str(out), "--quiet"]) == 0
    rep = check_outputs(out, revolutions_expected=12)
    assert rep["complete"] and rep["error"] is None
    assert rep["metrics"]["slam"]["ate"]["rmse_m"] < 1.0
    assert rep["landmark_frames"] >= 2
    for stage in ("sensors_predict", "range_processing", "imaging", "matching_update"):
        assert rep["timings_ms_per_revolution"][stage] > 0
    printed = capsys.readouterr().out
    assert "ATE RMSE" in printed and "written to" in printed
    # The odometer's scale is a state by default: park's odometer reads 1 % long, so the
    # correction (true = κ · odometer distance) is 1/1.01, learnt to within 3σ in 12 s.
    k = rep["odometer_scale"]
    assert k is not None and 0 < k["correction_std"] < 0.01
    assert abs(k["correction"] - 1 / 1.01) < 3 * k["correction_std"]
    # --duration processes a prefix only.
    out2 = tmp_path / "out2"
    assert main(["process", str(rec), "--out", str(out2), "--quiet", "--duration", "5"]) == 0
    assert json.loads((out2 / "report.json").read_text())["revolutions"] == 5
    # The report also gives it as how long the odometer reads.
    assert k["reads_long_pct"] == pytest.approx(100 * (1 / k["correction"] - 1))
    # --config can turn it off (the default before session 11): the report then says null.
    cfg = tmp_path / "noscale.toml"
    cfg.write_text("[ekf]\nestimate_odometer_scale = false\nodometer_noise_frac = 0.02\nodometer_noise_m_per_sqrt_m = 0.0\n")
    out3 = tmp_path / "out3"
    assert main(["process", str(rec), "--out", str(out3), "--quiet", "--config", str(cfg)]) == 0
    rep3 = check_outputs(out3, revolutions_expected=12)
    assert rep3["odometer_scale"] is None and rep3["config"]["ekf"]["estimate_odometer_scale"] is False


def test_demo_short(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--seed", "3", "--duration", "8", "--quiet", "--record"]) == 0
    rep = check_outputs(out, revolutions_expected=8)
    assert rep["scenario"] == "park" and rep["seed"] == 3
    assert (out / "run.mcap").is_file()
    # The recording written by the demo processes to the same trajectory.
    out2 = tmp_path / "again"
    assert main(["process", str(out / "run.mcap"), "--out", str(out2), "--quiet"]) == 0
    a = (out / "trajectory.tum").read_text().splitlines()
    b = (out2 / "trajectory.tum").read_text().splitlines()
    assert [l for l in a if not l.startswith("#")] == [l for l in b if not l.startswith("#")]
    assert "k2pi demo: scenario 'park'" in capsys.readouterr().out


def test_dump_config_prints_the_pipeline_tables(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dump-config"]) == 0
    text = capsys.readouterr().out
    for table in ("[radar]", "[range]", "[imaging]", "[matching]", "[frames]", "[ekf]", "[output]"):
        assert table in text
    # What it prints is a valid configuration file.
    f = tmp_path / "all.toml"
    f.write_text(text)
    assert main(["dump-config", "--config", str(f)]) == 0
    assert capsys.readouterr().out == text
    pipeline_only = tmp_path / "p.toml"
    pipeline_only.write_text("[matching]\nmethod = 'fourier_mellin'\n")
    assert main(["dump-config", "--config", str(pipeline_only)]) == 0
    assert 'method = "fourier_mellin"' in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[frames]\nnew_frame_distance = 3\n")
    assert main(["dump-config", "--config", str(bad)]) == 2
    assert "unknown key 'new_frame_distance' in [frames]" in capsys.readouterr().err
    assert PipelineConfig.from_toml(PipelineConfig().to_toml()) == PipelineConfig()
