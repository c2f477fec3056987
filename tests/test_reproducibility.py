"""The pipeline's results do not depend on the machine's instruction set or BLAS kernels.

numpy's OpenBLAS chooses its kernels at run time from the CPU (``DYNAMIC_ARCH``: Nehalem,
Haswell, SkylakeX, Zen, …), and they round differently. The causal filter is chaotic in those
last bits: before the estimate path was made BLAS-free (``k2pi.small_linalg``), the demo's park
seed 1 gave a causal ATE of 0.716, 1.541 or 1.381 m on one machine under
``OPENBLAS_CORETYPE=Nehalem``, ``Haswell`` and ``SkylakeX`` (docs/pipeline.md, "Session 12"),
and 40 revolutions were enough for the vehicle's y to differ by 5 cm.

The test runs the first revolutions of a park drive in fresh interpreters, each with the software
stack of another machine, and asks for the same poses, covariances and match records, bit for
bit:
- OpenBLAS's kernels for Nehalem (SSE4.2), Haswell (AVX2, FMA), and SkylakeX (AVX-512) where the
  CPU has it;
- an x86-64-v2 machine's whole stack: OpenBLAS's Nehalem kernels, numpy's run-time dispatch
  capped at its baseline (``NPY_DISABLE_CPU_FEATURES``) and k2pi's own kernels at baseline
  (``K2PI_SIMD=baseline``).
Each child reports what it ran with (OpenBLAS names its core, numpy and k2pi their levels), so a
setting that was silently ignored fails the test instead of passing it.

Not covered: rustfft picks its AVX or SSE code by the CPU (no switch), and libm and numpy's
versions must match; see docs/pipeline.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from k2pi import K2piError, TrajectoryEkf, small_linalg

# The child: simulate and process the first revolutions of park seed 1, print a digest of every
# number the pipeline produced (the bytes of the float64 arrays, so a last-bit change shows)
# and the instruction-set levels it ran at.
_CHILD = r"""
import hashlib, json, sys
import numpy as np
try:
    from numpy._core._multiarray_umath import __cpu_dispatch__ as targets, __cpu_features__ as feats
except ImportError:  # numpy < 2
    from numpy.core._multiarray_umath import __cpu_dispatch__ as targets, __cpu_features__ as feats
import k2pi
from k2pi.pipeline import ScanSlam
sim = k2pi.Simulator("park", seed=1)
slam = ScanSlam(sim.config)
h = hashlib.sha256()
for _ in range(int(sys.argv[1])):
    rev = sim.next_revolution()
    r = slam.step(rev)
    h.update(np.ascontiguousarray(r.pose, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(r.covariance, dtype=np.float64).tobytes())
    for m in r.matches:
        for key in ("z", "r"):
            if m.get(key) is not None:
                h.update(np.asarray(m[key], dtype=np.float64).tobytes())
print(json.dumps({"digest": h.hexdigest(), "pose": [float(v) for v in slam.ekf.vehicle_pose],
                  "numpy_dispatch": sorted(t for t in targets if feats.get(t)), "k2pi_simd": k2pi.simd_level()}))
"""


def _numpy_dispatch_targets() -> list[str]:
    """The instruction sets numpy's build dispatches to above its baseline (numpy 2.4 on
    x86-64: X86_V3, X86_V4, AVX512_ICL, AVX512_SPR; its baseline is X86_V2)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__ as targets
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__ as targets
    return list(targets)


def _openblas() -> bool:
    try:
        cfg = np.show_config(mode="dicts")
    except TypeError:  # numpy < 2: no mode argument
        return False
    blas = cfg.get("Build Dependencies", {}).get("blas", {})
    return "openblas" in str(blas.get("name", "")).lower()


def _cpu_has(*flags: str) -> bool:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    have = set(line.split())
    return all(f in have for f in flags)


def _run(env: dict[str, str], revolutions: int) -> dict[str, object]:
    full = dict(os.environ, OPENBLAS_VERBOSE="2", **env)
    for key in ("K2PI_SIMD", "NPY_DISABLE_CPU_FEATURES"):
        if key not in env:
            full.pop(key, None)
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(revolutions)], env=full, capture_output=True, text=True, timeout=600, check=False
    )
    assert out.returncode == 0, out.stderr
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    core = env.get("OPENBLAS_CORETYPE")
    # OPENBLAS_VERBOSE=2 makes a DYNAMIC_ARCH OpenBLAS (numpy's wheels) name the kernel set it
    # chose: check it took the one asked. An OpenBLAS built for one CPU names none and cannot
    # switch, so there is nothing to compare.
    if core is not None and "core:" not in out.stderr.lower():
        pytest.skip(f"this OpenBLAS does not report a kernel set (not DYNAMIC_ARCH?): cannot force {core}")
    assert core is None or f"core: {core.lower()}" in out.stderr.lower(), f"OpenBLAS did not take core {core}: {out.stderr[-500:]}"
    return rec


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="OpenBLAS core types are x86-64's")
@pytest.mark.skipif(not _openblas(), reason="numpy is not built against OpenBLAS here (no OPENBLAS_CORETYPE to vary)")
@pytest.mark.skipif(not _cpu_has("avx2", "fma"), reason="the Haswell kernels need AVX2 and FMA")
def test_results_do_not_depend_on_the_machine() -> None:
    stacks: dict[str, dict[str, str]] = {
        "openblas nehalem": {"OPENBLAS_CORETYPE": "Nehalem"},
        "openblas haswell": {"OPENBLAS_CORETYPE": "Haswell"},
        "x86-64-v2 stack": {"OPENBLAS_CORETYPE": "Nehalem", "NPY_DISABLE_CPU_FEATURES": " ".join(_numpy_dispatch_targets()), "K2PI_SIMD": "baseline"},
    }
    if _cpu_has("avx512f", "avx512dq", "avx512bw", "avx512vl", "avx512cd"):
        stacks["openblas skylakex"] = {"OPENBLAS_CORETYPE": "SkylakeX"}
    runs = {name: _run(env, 40) for name, env in stacks.items()}
    for rec in runs.values():
        # A child that printed no digest or a non-finite pose cannot pass.
        assert len(rec["digest"]) == 64 and all(np.isfinite(rec["pose"]))
        assert rec["digest"] != hashlib.sha256().hexdigest()
    v2 = runs["x86-64-v2 stack"]
    assert v2["numpy_dispatch"] == [] and v2["k2pi_simd"] == "baseline", v2
    assert runs["openblas haswell"]["numpy_dispatch"] != [], runs["openblas haswell"]
    assert len({r["digest"] for r in runs.values()}) == 1, runs


# ---- the small linear algebra itself, against numpy's -------------------------------------


def test_matmul_and_sandwich_agree_with_numpy() -> None:
    rng = np.random.default_rng(12)
    for shape_a, shape_b in (((3, 3), (3, 3)), ((2, 2), (2,)), ((3,), (3, 3)), ((1, 2), (2, 3)), ((3, 3), (3,))):
        a = rng.normal(size=shape_a)
        b = rng.normal(size=shape_b)
        np.testing.assert_allclose(small_linalg.matmul(a, b), a @ b, rtol=1e-13, atol=1e-14)
    j = rng.normal(size=(3, 3))
    m = rng.normal(size=(3, 3))
    np.testing.assert_allclose(small_linalg.sandwich(j, m), j @ m @ j.T, rtol=1e-13, atol=1e-14)


def test_matmul_sums_in_a_fixed_order() -> None:
    # Σ_k a_k b_k left to right, each product and sum rounded once: (1e16 + 1) − 1e16 = 0 in
    # float64, where a compensated or reordered sum would give 1.
    a = np.array([[1e16, 1.0, -1e16]])
    b = np.ones((3, 1))
    assert small_linalg.matmul(a, b)[0, 0] == (1e16 + 1.0) - 1e16


def test_inverse_and_solve_agree_with_numpy() -> None:
    rng = np.random.default_rng(13)
    for _ in range(50):
        g = rng.normal(size=(3, 3))
        spd = g @ g.T + 0.1 * np.eye(3)
        v = rng.normal(size=3)
        np.testing.assert_allclose(small_linalg.solve(spd, v), np.linalg.solve(spd, v), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(small_linalg.inv2(spd[:2, :2]), np.linalg.inv(spd[:2, :2]), rtol=1e-10, atol=1e-12)
        # The pipeline leaves the positive-definite test of a match covariance to the EKF:
        # it takes this one and refuses it shifted below zero (an error value).
        assert _ekf_takes(spd)
        assert not _ekf_takes(spd - (np.linalg.eigvalsh(spd)[0] + 1e-3) * np.eye(3))
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        small_linalg.solve(np.array([[1.0, 2.0], [2.0, 4.0]]), np.ones(2))
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        small_linalg.inv2(np.array([[1.0, 2.0], [2.0, 4.0]]))


def _ekf_takes(r: np.ndarray) -> bool:
    """Whether a trajectory EKF with one frame takes ``r`` as a relative update's covariance."""
    ekf = TrajectoryEkf((0.0, 0.0, 0.0), np.eye(3) * 0.01)
    j = ekf.augment()
    ekf.predict((1.0, 0.0, 0.0), np.eye(3) * 0.01)
    try:
        ekf.update_relative(j, (1.0, 0.0, 0.0), 0.5 * (r + r.T))
    except K2piError:
        return False
    return True


def test_eigh2_agrees_with_numpy() -> None:
    rng = np.random.default_rng(14)
    cases = [rng.normal(size=(2, 2)) for _ in range(50)] + [np.eye(2), np.diag([3.0, 1.0]), np.diag([1.0, 3.0])]
    for g in cases:
        t = g @ g.T if g.shape == (2, 2) and not np.allclose(g, np.diag(np.diag(g))) else g
        w, v = small_linalg.eigh2(t)
        w_ref = np.linalg.eigvalsh(t)
        np.testing.assert_allclose(w, w_ref, rtol=1e-10, atol=1e-12)
        assert w[0] <= w[1]
        np.testing.assert_allclose(v.T @ v, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(t @ v, v * w, atol=1e-10 * max(1.0, abs(w).max()))


def test_line_fit_agrees_with_polyfit() -> None:
    rng = np.random.default_rng(15)
    for n in (3, 4, 13, 40):
        t = np.sort(rng.uniform(-2.0, 2.0, n))
        y = 0.3 - 1.7 * t + rng.normal(0.0, 0.05, n)
        a, b, rss = small_linalg.line_fit(t, y)
        coef, res, *_ = np.polyfit(t, y, 1, full=True)
        assert a == pytest.approx(coef[1], rel=1e-10, abs=1e-12)
        assert b == pytest.approx(coef[0], rel=1e-10, abs=1e-12)
        assert rss == pytest.approx(float(res[0]) if len(res) else 0.0, rel=1e-8, abs=1e-14)
    with pytest.raises(ValueError, match="at least 2"):
        small_linalg.line_fit(np.array([1.0]), np.array([1.0]))
    with pytest.raises(ValueError, match="same time"):
        small_linalg.line_fit(np.ones(3), np.arange(3.0))
