"""Trajectory metrics against analytic cases and an independent computation (scipy)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from k2pi import InvalidInputError
from k2pi.cli import main
from k2pi.evaluation import ate, evaluate_files, kitti_drift, read_tum, rpe, se2_to_se3, umeyama, write_tum


def _drive(n: int = 600, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A wiggly planar drive with ~1.5 m steps: (t_s, (N, 3) x, y, yaw)."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.03, n)) + 0.3
    step = 1.5 + 0.2 * np.sin(np.arange(n) / 20)
    x = np.concatenate([[0.0], np.cumsum(step[:-1] * np.cos(yaw[:-1]))])
    y = np.concatenate([[0.0], np.cumsum(step[:-1] * np.sin(yaw[:-1]))])
    return np.arange(n) * 0.25, np.stack([x, y, yaw], 1)


def test_ate_is_zero_for_a_rigidly_moved_copy_and_matches_least_squares() -> None:
    t, p = _drive()
    gt = se2_to_se3(*p.T)
    rng = np.random.default_rng(1)
    # est = a rigid 3-D motion of gt plus noise
    rot = Rotation.from_euler("zyx", [0.7, 0.05, -0.03])
    moved = gt.copy()
    moved[:, :3, 3] = rot.apply(gt[:, :3, 3]) + [5.0, -3.0, 1.0]
    assert ate(moved, gt)["rmse_m"] < 1e-9
    noisy = moved.copy()
    noisy[:, :3, 3] += rng.normal(0, 0.3, (len(t), 3))
    got = ate(noisy, gt)["rmse_m"]

    # independent: nonlinear least squares over a rotation vector and a translation
    def resid(v: np.ndarray) -> np.ndarray:
        return (Rotation.from_rotvec(v[:3]).apply(noisy[:, :3, 3]) + v[3:] - gt[:, :3, 3]).ravel()

    x0 = np.concatenate([(rot.inv()).as_rotvec() * 0.9, [0, 0, 0]])
    sol = least_squares(resid, x0, xtol=1e-12, ftol=1e-12)
    ref = np.sqrt(np.mean(np.sum(sol.fun.reshape(-1, 3) ** 2, 1)))
    assert got == pytest.approx(ref, rel=1e-6)
    assert 0.45 < got < 0.6  # ≈ √3·0.3 less the 6 fitted dof


def test_se2_alignment_and_umeyama_rotation() -> None:
    _, p = _drive(200)
    gt = se2_to_se3(*p.T)
    est = se2_to_se3(p[:, 0] * np.cos(1.0) - p[:, 1] * np.sin(1.0) + 3, p[:, 0] * np.sin(1.0) + p[:, 1] * np.cos(1.0), p[:, 2] + 1.0)
    assert ate(est, gt, "se2")["rmse_m"] < 1e-9
    assert ate(est, gt, "none")["rmse_m"] > 10
    r, _, s = umeyama(est[:, :2, 3], gt[:, :2, 3])
    assert np.arctan2(r[1, 0], r[0, 0]) == pytest.approx(-1.0) and s == 1.0


def test_kitti_drift_analytic_scale_error_on_a_straight_line() -> None:
    n = 1200
    x = np.arange(n) * 1.0  # 1 m steps
    gt = se2_to_se3(x, np.zeros(n), np.zeros(n))
    est = se2_to_se3(1.02 * x, np.zeros(n), np.zeros(n))
    k = kitti_drift(est, gt)
    # a segment from frame f of length L ends at the first frame beyond L: f + L + 1, with an
    # error of 2 % of L + 1 m, divided by L; it exists while f + L + 1 ≤ n − 1.
    per_seg = [0.02 * (L + 1) / L for f in range(0, n, 10) for L in range(100, 801, 100) if f + L + 1 <= n - 1]
    assert k["n_segments"] == len(per_seg)
    assert k["translation_pct"] == pytest.approx(100 * np.mean(per_seg), rel=1e-9)
    assert k["rotation_deg_per_m"] == pytest.approx(0.0, abs=1e-9)


def test_kitti_drift_matches_an_independent_loop_with_scipy() -> None:
    t, p = _drive(900, seed=3)
    gt = se2_to_se3(*p.T)
    rng = np.random.default_rng(4)
    # perturb increments: a yaw-rate bias and noise
    inc_yaw = np.diff(p[:, 2]) + 0.0003 + rng.normal(0, 0.0005, len(p) - 1)
    steps = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) * 1.01
    yaw = np.concatenate([[p[0, 2]], p[0, 2] + np.cumsum(inc_yaw)])
    xs = np.concatenate([[0.0], np.cumsum(steps * np.cos(yaw[:-1]))])
    ys = np.concatenate([[0.0], np.cumsum(steps * np.sin(yaw[:-1]))])
    est = se2_to_se3(xs, ys, yaw)
    got = kitti_drift(est, gt)

    # independent: planar relative poses with explicit angles, scipy for nothing but the check
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))])
    te, re = [], []
    for first in range(0, len(p), 10):
        for L in range(100, 801, 100):
            idx = np.argmax(dist > dist[first] + L)
            if dist[idx] <= dist[first] + L:
                continue

            def rel(q: np.ndarray, i: int, j: int) -> np.ndarray:
                c, s = np.cos(q[i, 2]), np.sin(q[i, 2])
                d = q[j, :2] - q[i, :2]
                return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], q[j, 2] - q[i, 2]])

            g, e = rel(p, first, idx), rel(np.stack([xs, ys, yaw], 1), first, idx)
            c, s = np.cos(e[2]), np.sin(e[2])
            d = g[:2] - e[:2]
            te.append(np.hypot(c * d[0] + s * d[1], -s * d[0] + c * d[1]) / L)
            re.append(abs(np.angle(np.exp(1j * (g[2] - e[2])))) / L)
    assert got["n_segments"] == len(te)
    assert got["translation_pct"] == pytest.approx(100 * np.mean(te), rel=1e-9)
    assert got["rotation_deg_per_m"] == pytest.approx(np.rad2deg(np.mean(re)), rel=1e-9)
    assert 0.5 < got["translation_pct"] < 20


def test_rpe_analytic() -> None:
    _, p = _drive(100)
    gt = se2_to_se3(*p.T)
    est = gt.copy()
    est[:, 0, 3] += 0.1 * np.arange(100)  # world-x drift of 0.1 m per frame
    r = rpe(est, gt, 1)
    assert r["translation_rmse_m"] == pytest.approx(0.1, rel=1e-9)
    assert r["rotation_rmse_deg"] == pytest.approx(0.0, abs=1e-6)


def test_tum_round_trip_and_cli(tmp_path) -> None:
    t, p = _drive(500, seed=7)
    gt = se2_to_se3(*p.T)
    est = gt.copy()
    est[:, :3, 3] += np.random.default_rng(2).normal(0, 0.1, (500, 3))
    write_tum(tmp_path / "gt.tum", t, gt)
    write_tum(tmp_path / "est.tum", t + 0.001, est)
    t2, gt2 = read_tum(tmp_path / "gt.tum")
    np.testing.assert_allclose(gt2, gt, atol=1e-6)
    m = evaluate_files(tmp_path / "est.tum", tmp_path / "gt.tum")
    assert m["associated"] == 500 and 0.1 < m["ate"]["rmse_m"] < 0.2
    out = tmp_path / "m.json"
    assert main(["eval", str(tmp_path / "est.tum"), str(tmp_path / "gt.tum"), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["ate"]["rmse_m"] == pytest.approx(m["ate"]["rmse_m"])
    (tmp_path / "bad.tum").write_text("0 1 2\n")
    assert main(["eval", str(tmp_path / "bad.tum"), str(tmp_path / "gt.tum")]) == 2
    with pytest.raises(InvalidInputError, match="8 values"):
        read_tum(tmp_path / "bad.tum")
