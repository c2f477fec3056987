"""scripts/error_time_structure.py on synthetic logs with a planted structure: a drive that is
straight, then turns at 10° per revolution; predicted yaw increments off by a known amount on
each part; matches against frame 0 twice as noisy as against the later frames; a current-image
error shared by a revolution's matches only in the turn; stored images offset 5× more when their
window saw the turn. Plus the CLI and its missing-file error."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from _scripts import load_script

N = 200  # revolutions: 0-119 straight, 120-199 turning


def _module():
    return load_script("error_time_structure")


def _truth() -> np.ndarray:
    yaw = np.concatenate([np.zeros(120), np.radians(10.0) * np.arange(1, 81)])
    x = np.cumsum(3.0 * np.cos(yaw))
    y = np.cumsum(3.0 * np.sin(yaw))
    return np.column_stack([x, y, yaw])


def _write(logs: Path, seed: int, rng: np.random.Generator) -> None:
    truth = _truth()
    pose = truth + rng.normal(0.0, [0.05, 0.05, 0.002], size=truth.shape)
    # prior_k = pose_{k-1} + true step + a yaw error: 0.3° RMS on the straight, 1.0° + 0.5° mean in the turn.
    step_err = np.where(np.arange(N) >= 121, rng.normal(0.5, 1.0, N), rng.normal(0.0, 0.3, N))
    prior = truth.copy()
    prior[1:, 2] = pose[:-1, 2] + np.diff(truth[:, 2]) + np.radians(step_err[1:])
    new_frame = np.full(N, -1)
    new_frame[0] = 0
    nees = np.full(N, 3.0)
    nees[:100] = 1.5
    np.savez(
        logs / f"park_seed{seed}_trajectory.npz", revolution=np.arange(N), truth=truth, pose=pose, prior=prior,
        new_frame=new_frame, nees_plain=nees, nees_gauge_fixed=nees * 2,
    )
    matches = []
    for k in range(1, N):
        shared = rng.normal(0.0, 0.2) if k >= 121 else 0.0  # forward error of the current image, turn only
        for frame, sd in ((0, 0.10), (k // 10 + 1, 0.05)):
            e = np.array([shared + rng.normal(0.0, sd), rng.normal(0.0, sd), rng.normal(0.0, 0.004)])
            matches.append({"revolution": k, "frame": frame, "accepted": True, "error": e.tolist(), "std": [0.1, 0.1, 0.008], "z_true": [0.0, 0.0, 0.0]})
    # Frames every 10 revolutions, their images drawn from the 5 scans before them at the true
    # poses, the frame's estimate off by δ: 0.02 m / 0.1° when made on the straight, 0.1 m /
    # 0.5° when its window saw the turn (frame 0, the gauge, is left out by the script).
    from k2pi.pipeline import compose

    frames = []
    for j, k in enumerate(range(10, N, 10)):
        turned = k >= 120  # its window 116-120 holds the first turning step
        sd = np.array([0.1, 0.1, math.radians(0.5)]) if turned else np.array([0.02, 0.02, math.radians(0.1)])
        delta = rng.normal(0.0, sd)
        frames.append({"index": j, "revolution": k, "pose": compose(truth[k], delta).tolist(),
                       "scans": [{"revolution": i, "pose": truth[i].tolist()} for i in range(k - 4, k + 1)]})
    (logs / f"park_seed{seed}_matches.json").write_text(json.dumps({"frames": frames, "matches": matches}))


def test_the_planted_structure_is_found(tmp_path: Path) -> None:
    mod = _module()
    rng = np.random.default_rng(3)
    for s in range(4):
        _write(tmp_path, s, rng)
    runs = mod.load(tmp_path, "park", [0, 1, 2, 3], [0.0])
    tenths = mod.nees_by_tenth(runs)
    assert tenths["plain"][:5] == pytest.approx([1.5] * 5) and tenths["plain"][5:] == pytest.approx([3.0] * 5)
    assert tenths["gauge-fixed"][0] == pytest.approx(3.0)
    yaw = mod.yaw_increments(runs)
    assert yaw["straight"]["rms_deg"] == pytest.approx(0.3, rel=0.1)
    assert yaw["turn"]["mean_deg"] == pytest.approx(0.5, abs=0.15)
    assert yaw["turn"]["rms_deg"] == pytest.approx(math.hypot(1.0, 0.5), rel=0.1)
    assert "onset" not in yaw  # the drive goes from 0 to 10° per revolution at once: no partial turn
    byf = mod.matches_by_frame(runs)
    assert byf["frame 0"]["rms"][1] == pytest.approx(0.10, rel=0.1)
    assert byf["later frames"]["rms"][1] == pytest.approx(0.05, rel=0.1)
    assert byf["later frames"]["mean_e2_over_var"][1] == pytest.approx(0.25, rel=0.15)
    shared = mod.shared_image_error(runs)
    assert shared["turn"]["signed_root_cross_moment"][0] == pytest.approx(0.2, rel=0.15)
    assert abs(shared["straight, steady"]["signed_root_cross_moment"][0]) < 0.03
    off = mod.image_offsets(runs)
    assert off["straight window"]["frames"] == 4 * 10  # frames at 20 … 110 (frame 0 at 10 left out)
    assert off["straight window"]["rms"][0] == pytest.approx(0.02, rel=0.35)
    assert off["window with a turn"]["rms"][0] == pytest.approx(0.1, rel=0.35)
    assert math.degrees(off["window with a turn"]["rms"][2]) == pytest.approx(0.5, rel=0.35)


def test_cli_prints_its_tables_and_names_a_missing_file(tmp_path: Path, capsys) -> None:
    mod = _module()
    _write(tmp_path, 0, np.random.default_rng(5))
    out_json = tmp_path / "ts.json"
    assert mod.main(["--logs", str(tmp_path), "--seeds", "0", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "1. Mean NEES by tenth of the drive" in out and "| straight |" in out and "| frame 0 |" in out
    assert set(json.loads(out_json.read_text())) == {"nees_by_tenth", "yaw_increments", "matches_by_frame", "shared_image_error", "image_offsets"}
    assert mod.main(["--logs", str(tmp_path), "--seeds", "0", "1"]) == 2
    assert "park_seed1_trajectory.npz is missing" in capsys.readouterr().err
