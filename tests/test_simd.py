"""The core's kernels run compiled for the CPU's widest instruction set (``k2pi-core``
``simd`` module); ``K2PI_SIMD`` caps it. The results must be the same bits on every level:
a whole simulated SLAM run (range processing, imaging, integration, matching with the
rotation search, the EKF, the global map) is run in two fresh processes, one capped at
baseline x86-64, and every number compared bit for bit."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import k2pi

LEVELS = ("baseline", "v3", "v4")

CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    import k2pi
    from k2pi.pipeline import ScanSlam

    sim = k2pi.Simulator("park", seed=23)
    slam = ScanSlam(sim.config)
    for rev in sim:
        if rev.t_s[0] >= 12.0:
            break
        slam.step(rev)
    res = slam.results
    assert sum(len(r.matches) for r in res) >= 3, "the run must exercise the matcher"
    gm = slam.global_map()
    np.savez(
        sys.argv[1],
        level=np.array(k2pi.simd_level()),
        poses=np.array([r.pose for r in res]),
        covariances=np.array([r.covariance for r in res]),
        matches=np.array([[m[k] for k in sorted(m) if isinstance(m[k], float)] for r in res for m in r.matches]),
        state=np.array(slam.ekf.state),
        joint_covariance=np.array(slam.ekf.covariance),
        map_db=gm["mean_db"],
        map_counts=gm["counts"],
    )
    """
)


def _run(tmp_path: Path, level: str | None) -> dict[str, np.ndarray]:
    env = dict(os.environ)
    env.pop("K2PI_SIMD", None)
    if level is not None:
        env["K2PI_SIMD"] = level
    out = tmp_path / f"{level or 'default'}.npz"
    subprocess.run([sys.executable, "-c", CHILD, str(out)], check=True, env=env, timeout=300)
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def test_levels_are_named_and_the_active_one_is_supported() -> None:
    assert k2pi.simd_detected() in LEVELS
    assert k2pi.simd_level() in LEVELS
    assert LEVELS.index(k2pi.simd_level()) <= LEVELS.index(k2pi.simd_detected())


def test_a_whole_slam_run_is_the_same_bits_at_baseline_and_at_the_detected_level(tmp_path: Path) -> None:
    if k2pi.simd_detected() == "baseline":
        pytest.skip("this CPU has no wider level than baseline to compare with")
    base = _run(tmp_path, "baseline")
    wide = _run(tmp_path, None)
    assert str(base["level"]) == "baseline"
    assert str(wide["level"]) == k2pi.simd_detected()
    assert base.keys() == wide.keys()
    for key in base:
        if key == "level":
            continue
        a, b = base[key], wide[key]
        assert a.shape == b.shape, key
        assert a.size > 0, key
        # Bit for bit: NaN (empty map cells) compares equal to NaN of the same bits.
        assert a.tobytes() == b.tobytes(), f"{key} differs between baseline and {wide['level']}"


def test_an_unknown_k2pi_simd_value_warns_and_is_ignored() -> None:
    env = dict(os.environ, K2PI_SIMD="avx9000")
    code = "import warnings, k2pi; print(k2pi.simd_level())"
    proc = subprocess.run([sys.executable, "-W", "always", "-c", code], env=env, capture_output=True, text=True, check=True, timeout=60)
    assert "K2PI_SIMD = 'avx9000' is not one of baseline, v3, v4" in proc.stderr
    assert proc.stdout.strip() == k2pi.simd_detected()
