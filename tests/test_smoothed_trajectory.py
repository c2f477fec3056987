"""The frame-smoothed trajectory (``ScanSlam.smoothed_trajectory``) on constructed cases, with
the real EKF and no simulator: each pose is stored relative to the newest landmark frame of its
time (``StepResult.anchor`` / ``relative`` / ``relative_covariance``) and re-placed at that
frame's final estimate.

Independent truths: (1) frames that never move after a pose was anchored give back the
causal poses; (2) frames moved by known rigid corrections C_j (world_from_frame → C_j ∘
world_from_frame) move every pose anchored to them by exactly C_j; (3) the relative covariance
equals J P Jᵀ with J by central finite differences; (4) the step log carries the fields bit for
bit, and a log written before they existed reads back unanchored."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import k2pi
from k2pi.pipeline import StepResult, _FramePoses, anchored_poses, compose, inverse, relative_pose, wrap
from k2pi.step_log import StepLogWriter, encode_result, read_step_log, step_arrays

pytestmark = pytest.mark.skipif(not hasattr(k2pi, "TrajectoryEkf"), reason="needs the EKF built in")

Q = np.diag([0.02**2, 0.01**2, math.radians(0.3) ** 2])
REG = np.diag([0.05**2, 0.05**2, math.radians(0.3) ** 2])


def _drive(n: int = 40, frame_every: int = 7) -> tuple[k2pi.TrajectoryEkf, list[StepResult]]:
    """A filter predicted along a curve, a frame every ``frame_every`` steps, no updates; the
    results as the pipeline records them (anchor = newest frame after the step)."""
    ekf = k2pi.TrajectoryEkf((1.0, -2.0, 0.3), np.diag([1e-4, 1e-4, 1e-6]))
    out: list[StepResult] = []
    newest: int | None = None
    for i in range(n):
        ekf.predict((0.8, 0.02 * math.sin(i), 0.05 * math.cos(0.3 * i)), Q)
        nf = None
        if i % frame_every == 2:
            nf = newest = ekf.augment(REG)
        rel = cov = None
        if newest is not None:
            rel, cov = relative_pose(ekf, newest)
        out.append(StepResult(
            revolution=i, t_s=0.5 * i, pose=np.array(ekf.vehicle_pose), covariance=np.array(ekf.vehicle_covariance),
            dead_reckoning=np.array(ekf.vehicle_pose), true_pose=None, matches=[], new_frame=nf, skipped=None,
            anchor=newest, relative=rel, relative_covariance=cov,
        ))
    return ekf, out


def _wrapped_close(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    d = np.asarray(a) - np.asarray(b)
    d[..., 2] = wrap(d[..., 2])
    return bool(np.max(np.abs(d)) <= tol)


def test_frames_that_never_move_give_the_causal_poses() -> None:
    ekf, results = _drive()
    a = step_arrays(results)
    assert a.anchor[0] == -1 and a.anchor[-1] == ekf.num_frames - 1
    sm = anchored_poses(a.pose, a.anchor, a.relative, _FramePoses(ekf))
    # Unanchored rows are copied as they are; anchored ones are F ∘ (F⁻¹ ∘ V) = V (to rounding).
    assert np.array_equal(sm[a.anchor < 0], a.pose[a.anchor < 0])
    assert _wrapped_close(sm, a.pose, 1e-12)


def test_frames_moved_by_rigid_corrections_move_their_poses_by_exactly_those() -> None:
    ekf, results = _drive()
    a = step_arrays(results)
    nf = ekf.num_frames
    rng = np.random.default_rng(3)
    corr = [np.array([rng.normal(0, 2.0), rng.normal(0, 2.0), rng.normal(0, 0.05)]) for _ in range(nf)]
    state = np.array(ekf.state)
    for j in range(nf):
        o = 3 + 3 * j
        state[o:o + 3] = compose(corr[j], state[o:o + 3])
    moved = k2pi.TrajectoryEkf.from_state(state, np.array(ekf.covariance))
    sm = anchored_poses(a.pose, a.anchor, a.relative, _FramePoses(moved))
    for i in range(len(a)):
        j = int(a.anchor[i])
        expect = a.pose[i] if j < 0 else compose(corr[j], a.pose[i])
        assert _wrapped_close(sm[i], expect, 1e-10), i
    # And every anchored pose really moved (the corrections are metres).
    k = a.anchor >= 0
    assert np.all(np.hypot(*(sm[k, :2] - a.pose[k, :2]).T) > 1e-3)


def test_relative_covariance_is_j_p_jt_with_a_numerical_jacobian() -> None:
    ekf, _ = _drive(n=12)
    j = ekf.num_frames - 1
    ekf.predict((3.0, 1.0, 0.4), Q)  # far from the frame: the yaw lever arm matters
    z, cov = relative_pose(ekf, j)
    v, f = np.array(ekf.vehicle_pose), np.array(ekf.frame_pose(j))
    assert _wrapped_close(z, compose(inverse(f), v), 1e-12)
    x0 = np.concatenate([v, f])
    h = 1e-6
    jac = np.zeros((3, 6))
    for k in range(6):
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        d = compose(inverse(xp[3:]), xp[:3]) - compose(inverse(xm[3:]), xm[:3])
        d[2] = wrap(d[2])
        jac[:, k] = d / (2 * h)
    p = np.array(ekf.covariance)
    idx = np.r_[0:3, 3 + 3 * j:6 + 3 * j]
    ref = jac @ p[np.ix_(idx, idx)] @ jac.T
    assert np.allclose(cov, ref, rtol=1e-6, atol=1e-12)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_step_log_round_trip_of_the_anchor_fields(tmp_path: Path) -> None:
    _, results = _drive(n=15)
    path = tmp_path / "steps.jsonl"
    with StepLogWriter(path) as w:
        for r in results:
            w.write(r)
    back = list(read_step_log(path))
    assert len(back) == len(results)
    for a, b in zip(results, back):
        assert a.anchor == b.anchor
        for f in ("relative", "relative_covariance"):
            x, y = getattr(a, f), getattr(b, f)
            assert (x is None) == (y is None)
            if x is not None:
                assert np.array_equal(x, y) and y.dtype == np.float64
    arr_mem, arr_log = step_arrays(results), step_arrays(path)
    for f in ("anchor", "relative", "relative_covariance"):
        assert np.array_equal(getattr(arr_mem, f), getattr(arr_log, f), equal_nan=True), f
    # A log written before the fields existed: the same lines without the three keys.
    old = tmp_path / "old.jsonl"
    with open(old, "w", encoding="utf-8") as fh:
        for r in results:
            d = json.loads(encode_result(r))
            for k in ("anchor", "relative", "relative_covariance"):
                d.pop(k)
            fh.write(json.dumps(d) + "\n")
    olds = list(read_step_log(old))
    assert all(r.anchor is None and r.relative is None and r.relative_covariance is None for r in olds)
    a = step_arrays(old)
    assert np.all(a.anchor == -1) and np.all(np.isnan(a.relative))
    # Unanchored poses stay the filter's, whatever the frames.
    assert np.array_equal(anchored_poses(a.pose, a.anchor, a.relative, {}), a.pose)


def test_a_log_that_names_a_frame_the_filter_does_not_have_is_an_error() -> None:
    ekf, results = _drive(n=10)
    a = step_arrays(results)
    a.anchor[-1] = ekf.num_frames + 5
    with pytest.raises(k2pi.InvalidInputError, match="landmark frame"):
        anchored_poses(a.pose, a.anchor, a.relative, _FramePoses(ekf))
