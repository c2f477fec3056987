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
    assert rep["odometer_scale"] is None  # not estimated by default
    # --duration processes a prefix only.
    out2 = tmp_path / "out2"
    assert main(["process", str(rec), "--out", str(out2), "--quiet", "--duration", "5"]) == 0
    assert json.loads((out2 / "report.json").read_text())["revolutions"] == 5
    # With ekf.estimate_odometer_scale the report carries the learnt scale: park's odometer
    # reads 1 % long (κ = 1/1.01), the prior is 1 ± 3 %.
    cfg = tmp_path / "scale.toml"
    cfg.write_text("[ekf]\nestimate_odometer_scale = true\n")
    out3 = tmp_path / "out3"
    assert main(["process", str(rec), "--out", str(out3), "--quiet", "--config", str(cfg)]) == 0
    sc = check_outputs(out3, revolutions_expected=12)["odometer_scale"]
    assert 0 < sc["correction_std"] < 0.03
    assert abs(sc["correction"] - 1 / 1.01) <= 3 * sc["correction_std"]
    assert sc["reads_long_pct"] == pytest.approx(100 * (1 / sc["correction"] - 1))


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
