"""The gauge-fixed NEES (``report.json`` ``metrics.nees_gauge_fixed``,
``k2pi.cli.process.gauge_fixed_nees_stats``): each pose relative to landmark frame 0 with the
covariance J P Jᵀ of the joint (vehicle, frame 0) block (``TrajectoryEkf.relative_pose``).

Independent truths, with the real EKF and no simulator: (1) a rotation of the whole estimate
about the start — what the compass's bias and first reading do, and what the plain NEES sees —
leaves it unchanged (two filters started at yaws 0.1-2 rad apart, fed the same increments and
relative measurements), while the plain NEES changes; (2) with frame 0 known exactly (at its
true pose, zero covariance and cross-covariance) it is the plain NEES; (3) true states drawn
from the filter's own joint Gaussian give it the χ²₃ distribution (the relative pose computed
exactly, not linearised: 95 % inside the two-sided bounds, mean 3), and dropping the
cross-covariances would not; (4) the step log carries the fields."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import k2pi
from k2pi.cli.process import CHI2_3_HI, CHI2_3_LO, gauge_fixed_nees_stats, nees_stats
from k2pi.pipeline import StepResult, compose, inverse, relative_pose, wrap
from k2pi.step_log import StepLogWriter, encode_result, read_step_log, step_arrays

pytestmark = pytest.mark.skipif(not hasattr(k2pi, "TrajectoryEkf"), reason="needs the EKF built in")

Q = np.diag([0.03**2, 0.01**2, math.radians(0.4) ** 2])
REG = np.diag([0.05**2, 0.05**2, math.radians(0.3) ** 2])
R = np.diag([0.08**2, 0.12**2, math.radians(0.5) ** 2])


def _rotated_about(p: np.ndarray, centre: np.ndarray, phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    d = np.asarray(p[:2]) - centre
    return np.array([centre[0] + c * d[0] - s * d[1], centre[1] + s * d[0] + c * d[1], wrap(p[2] + phi)])


def _run(initial: tuple[float, float, float], n: int = 60, seed: int = 3) -> tuple[list[StepResult], k2pi.TrajectoryEkf]:
    """A filter driven along a curve with a frame every 6 steps and noisy relative measurements
    against the two newest frames (and frame 0 at the end: a loop closure); the same draws for
    every ``initial`` pose (the increments and measurements are relative, so a filter started
    rotated stays exactly rotated)."""
    rng = np.random.default_rng(seed)
    ekf = k2pi.TrajectoryEkf(initial, np.diag([1e-4, 1e-4, 1e-12]))
    out: list[StepResult] = []
    for i in range(n):
        ekf.predict((1.0 + 0.1 * math.sin(0.2 * i), 0.02 * rng.standard_normal(), 0.1 + 0.01 * rng.standard_normal()), Q)
        nf = ekf.augment(REG) if i % 6 == 0 else None
        frames = list(range(ekf.num_frames))
        targets = frames[-2:] + ([0] if i >= n - 5 else [])
        for j in dict.fromkeys(targets):
            z = np.array(ekf.predicted_measurement(j)) + rng.normal(0.0, np.sqrt(np.diag(R)))
            ekf.update_relative(j, tuple(z), R)
        rel, cov = relative_pose(ekf, 0)
        out.append(StepResult(
            revolution=i, t_s=float(i), pose=np.array(ekf.vehicle_pose), covariance=np.array(ekf.vehicle_covariance),
            dead_reckoning=np.array(ekf.vehicle_pose), true_pose=None, matches=[], new_frame=nf, skipped=None,
            anchor=frames[-1], relative=None, relative_covariance=None, gauge_relative=rel, gauge_covariance=cov,
        ))
    return out, ekf


def test_invariant_to_a_rotation_of_the_whole_estimate_about_the_start() -> None:
    start = np.array([3.0, -1.0, 0.4])
    base, _ = _run(tuple(start))
    # A "truth" near the estimate; the truth's frame 0 is the truth at the revolution that made it.
    rng = np.random.default_rng(11)
    truth = np.array([r.pose for r in base]) + rng.normal(0.0, [0.2, 0.2, 0.01], (len(base), 3))
    g0 = truth[0]
    ref = gauge_fixed_nees_stats(
        np.array([r.gauge_relative for r in base]), np.array([r.gauge_covariance for r in base]), g0, truth
    )
    plain_ref = nees_stats(np.array([r.pose for r in base]), np.array([r.covariance for r in base]), truth)
    for phi in (0.1, -0.4, 2.0):
        rot, _ = _run(tuple(_rotated_about(start, start[:2], phi)))
        # The whole estimate is rotated about the start (checks the construction) ...
        est_r = np.array([r.pose for r in rot])
        want = np.array([_rotated_about(r.pose, start[:2], phi) for r in base])
        assert np.max(np.abs(wrap(est_r - want))) < 1e-9
        got = gauge_fixed_nees_stats(
            np.array([r.gauge_relative for r in rot]), np.array([r.gauge_covariance for r in rot]), g0, truth
        )
        # ... the gauge-fixed NEES is not moved by it ...
        for k in ("mean_3dof", "within_95_3dof", "above_95_3dof", "below_95_3dof", "mean_position"):
            assert got[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-12), k
        # ... the plain one is (it compares world-frame poses).
        plain = nees_stats(est_r, np.array([r.covariance for r in rot]), truth)
        assert plain["mean_3dof"] > 2 * plain_ref["mean_3dof"]


def test_equals_the_plain_nees_when_the_gauge_is_known_exactly() -> None:
    # Frame 0 at the true origin with (numerically) zero covariance and no cross-covariance
    # (the filter keeps variances > 0): the pose relative to it is the world pose, its
    # covariance the vehicle block.
    x = [4.0, 2.0, 0.3, 0.0, 0.0, 0.0]
    p = np.eye(6) * 1e-16
    p[:3, :3] = [[0.04, 0.01, 0.0005], [0.01, 0.09, -0.0008], [0.0005, -0.0008, 1e-4]]
    ekf = k2pi.TrajectoryEkf.from_state(np.array(x), p)
    rng = np.random.default_rng(5)
    rel, cov, est, pv = [], [], [], []
    for _ in range(25):
        ekf.predict((0.7, 0.01, 0.05), Q)
        z = np.array(ekf.predicted_measurement(0)) + rng.normal(0.0, np.sqrt(np.diag(R)))
        ekf.update_relative(0, tuple(z), R)
        r, c = relative_pose(ekf, 0)
        rel.append(r)
        cov.append(c)
        est.append(ekf.vehicle_pose)
        pv.append(np.array(ekf.vehicle_covariance))
    assert np.max(np.abs(ekf.frame_pose(0))) < 1e-10 and np.max(np.abs(ekf.frame_covariance(0))) < 1e-15
    truth = np.array(est) + rng.normal(0.0, [0.2, 0.3, 0.01], (25, 3))
    g = gauge_fixed_nees_stats(np.array(rel), np.array(cov), np.zeros(3), truth)
    plain = nees_stats(np.array(est), np.array(pv), truth)
    for k in ("mean_3dof", "within_95_3dof", "mean_position", "within_95_position"):
        assert g[k] == pytest.approx(plain[k], rel=1e-7), k


def test_chi2_distributed_on_states_drawn_from_the_filters_own_gaussian() -> None:
    _, ekf = _run((0.0, 0.0, 0.0), n=40, seed=8)
    p = np.asarray(ekf.covariance)
    idx = np.r_[0:3, 3:6]  # vehicle, frame 0
    blk = p[np.ix_(idx, idx)]
    v_hat, f_hat = np.array(ekf.vehicle_pose), np.array(ekf.frame_pose(0))
    rel, cov = relative_pose(ekf, 0)
    assert np.linalg.norm(rel[:2]) > 10.0  # far from frame 0: the cross-covariances matter
    rng = np.random.default_rng(2024)
    draws = rng.multivariate_normal(np.r_[v_hat, f_hat], blk, size=6000)
    # The exact (non-linearised) true relative pose of each drawn state.
    nees = gauge_fixed_nees_stats(np.tile(rel, (len(draws), 1)), np.tile(cov, (len(draws), 1, 1)), draws[:, 3:], draws[:, :3])
    assert nees["n"] == 6000
    assert nees["within_95_3dof"] == pytest.approx(0.95, abs=0.012)
    assert nees["mean_3dof"] == pytest.approx(3.0, abs=0.15)
    # Without the cross-covariances (vehicle and frame taken as independent) it is far off.
    blk_ind = blk.copy()
    blk_ind[:3, 3:] = blk_ind[3:, :3] = 0.0
    c_ind = np.asarray(k2pi.TrajectoryEkf.from_state(np.r_[v_hat, f_hat], blk_ind).relative_pose(0)[1])
    bad = gauge_fixed_nees_stats(np.tile(rel, (len(draws), 1)), np.tile(c_ind, (len(draws), 1, 1)), draws[:, 3:], draws[:, :3])
    assert abs(bad["mean_3dof"] - 3.0) > 1.0
    assert CHI2_3_LO < 0.22 < 9.3 < CHI2_3_HI


def test_step_log_carries_the_gauge_fields(tmp_path: Path) -> None:
    results, _ = _run((0.0, 0.0, 0.0), n=12)
    results[0].gauge_relative = results[0].gauge_covariance = None  # as before frame 0 exists
    path = tmp_path / "steps.jsonl"
    with StepLogWriter(path) as w:
        for r in results:
            w.write(r)
    back = list(read_step_log(path))
    for a, b in zip(results, back):
        for f in ("gauge_relative", "gauge_covariance"):
            x, y = getattr(a, f), getattr(b, f)
            assert (x is None) == (y is None)
            if x is not None:
                assert np.array_equal(x, y)
    arr = step_arrays(path)
    assert np.all(np.isnan(arr.gauge_relative[0])) and np.array_equal(arr.gauge_relative[1:], np.array([r.gauge_relative for r in results[1:]]))
    old = tmp_path / "old.jsonl"
    with open(old, "w", encoding="utf-8") as fh:
        for r in results:
            d = json.loads(encode_result(r))
            d.pop("gauge_relative")
            d.pop("gauge_covariance")
            fh.write(json.dumps(d) + "\n")
    assert all(r.gauge_relative is None for r in read_step_log(old))
    assert np.all(np.isnan(step_arrays(old).gauge_covariance))


def test_relative_pose_binding_is_the_pose_algebra() -> None:
    results, ekf = _run((1.0, 2.0, -0.5), n=20)
    for j in range(ekf.num_frames):
        z, _ = ekf.relative_pose(j)
        want = compose(inverse(np.array(ekf.frame_pose(j))), np.array(ekf.vehicle_pose))
        assert np.max(np.abs(wrap(np.array(z) - want))) < 1e-12
    with pytest.raises((IndexError, ValueError, k2pi.K2piError)):
        ekf.relative_pose(ekf.num_frames)


def test_ridge_covariance_loosens_only_the_ridge_direction() -> None:
    """``matching.ambiguous = "ridge"``: an ambiguous match's covariance gets ``along_std_m``²
    along the major axis of its peak-shape covariance, nothing across it or on the rotation;
    a round peak is still rejected (None)."""
    from k2pi.pipeline import ridge_covariance

    ang = 0.6  # the ridge direction
    d = np.array([math.cos(ang), math.sin(ang)])
    n = np.array([-d[1], d[0]])
    peak = np.zeros((3, 3))
    peak[:2, :2] = 0.5**2 * np.outer(d, d) + 0.1**2 * np.outer(n, n)
    peak[2, 2] = 1e-5
    r = peak + np.diag([0.08**2, 0.08**2, math.radians(0.5) ** 2])
    out = ridge_covariance(r, peak, 10.0, 2.0)
    assert out is not None
    assert d @ (out - r)[:2, :2] @ d == pytest.approx(100.0)
    assert n @ (out - r)[:2, :2] @ n == pytest.approx(0.0, abs=1e-12)
    assert np.array_equal(out[2], r[2]) and np.array_equal(out[:, 2], r[:, 2])
    assert np.array_equal(out, out.T)
    round_peak = np.diag([0.2**2, 0.15**2, 1e-5])
    assert ridge_covariance(r, round_peak, 10.0, 2.0) is None
    assert ridge_covariance(r, np.full((3, 3), np.nan), 10.0, 2.0) is None


@pytest.mark.parametrize("ratio, max_err_deg", [(0.0, None), (6.0, 0.8)])
def test_compass_fit_follows_the_onset_of_a_turn(ratio: float, max_err_deg: float | None) -> None:
    """``ekf.compass_kink_ratio``: the heading's local line fit at a turn's onset (straight,
    then 24°/s from t = 5 s; 10 Hz readings, 0.5° noise, fixed seed). The centred line through
    the kink is off by ≈ ω·h/4 ≈ 3° at the onset; the one-sided fit chosen by the residual test
    follows it, and on the straight parts it keeps the centred fit's accuracy."""
    from k2pi.pipeline import PipelineConfig, ScanSlam

    cfg = PipelineConfig().with_overrides(ekf={"compass_kink_ratio": ratio})
    slam = ScanSlam(k2pi.RadarConfig(), cfg)
    t = np.arange(0.0, 10.0, 0.1)
    true = np.where(t < 5.0, 1.0, 1.0 + math.radians(24.0) * (t - 5.0))
    rng = np.random.default_rng(17)
    h = true + rng.normal(0.0, math.radians(0.5), len(t))
    out = slam._smooth_compass(t, h)
    err = np.degrees(wrap(out - true))
    onset = np.abs(t - 5.0) < 0.25
    straight = (np.abs(t - 5.0) > 1.0) & (t > 1.0) & (t < 9.0)
    if max_err_deg is None:
        assert np.max(np.abs(err[onset])) > 2.0  # the plain fit's bias at the kink
    else:
        assert np.max(np.abs(err[onset])) < max_err_deg
    assert np.sqrt(np.mean(err[straight] ** 2)) < 0.3  # 0.5° readings, 13-point fits


def test_kink_inflation_reports_the_fit_error_at_a_turn_onset_without_moving_the_estimate() -> None:
    """``ekf.kink_inflation_ratio`` (off by default): the same turn onset as above. Where the
    F-test finds the kink it records |centred − one-sided fit|, which the yaw increment's
    variance then gets; it is about the centred fit's actual error there (≈ 3°), zero on
    nearly every reading of the straight parts, and the heading estimate is the plain fit's."""
    from k2pi.pipeline import PipelineConfig, ScanSlam

    t = np.arange(0.0, 10.0, 0.1)
    true = np.where(t < 5.0, 1.0, 1.0 + math.radians(24.0) * (t - 5.0))
    h = true + np.random.default_rng(17).normal(0.0, math.radians(0.5), len(t))
    plain = ScanSlam(k2pi.RadarConfig(), PipelineConfig())._smooth_compass(t, h)
    slam = ScanSlam(k2pi.RadarConfig(), PipelineConfig().with_overrides(ekf={"kink_inflation_ratio": 6.0}))
    out = slam._smooth_compass(t, h)
    assert np.array_equal(out, plain)
    err = np.abs(np.degrees(wrap(out - true)))
    dev = np.degrees(slam._kink_dev)
    assert np.array_equal(slam._kink_t, t[-64:])
    onset = np.abs(t[-64:] - 5.0) < 0.15
    e_on = err[-64:][onset]
    assert np.max(e_on) > 2.0
    # At the onset the recorded deviation is the fit's error to within its noise.
    assert np.all(np.abs(dev[onset] - e_on) < 0.8)
    straight = (np.abs(t[-64:] - 5.0) > 1.0) & (t[-64:] < 9.0)
    assert np.mean(dev[straight] == 0.0) > 0.9


def test_shared_image_error_counted_once_by_sequential_updates() -> None:
    """``matching.turn_image_*`` (on by default since session 9): n matches of one revolution share the
    current image's error w ~ N(0, Σ) (vehicle frame). (1) The mapping: z ∘ w − z ≈ A w with
    A = blockdiag(R(z_yaw), 1), checked by composing small draws. (2) A linear Kalman update
    with the n measurements stacked and their true joint covariance (R_i + Σ on the diagonal
    blocks, Σ off it) gives the same posterior as n sequential independent updates with
    R + shared_error_covariance(z, Σ, n) each (equal R_i: exact)."""
    from k2pi.pipeline import PipelineConfig, ScanSlam, shared_error_covariance

    z = np.array([12.0, -4.0, 0.7])
    sig = np.diag([0.13**2, 0.02**2, math.radians(0.22) ** 2])
    rng = np.random.default_rng(3)
    w = rng.multivariate_normal(np.zeros(3), sig, 20000)
    d = np.array([compose(z, wi) - z for wi in w])
    d[:, 2] = wrap(d[:, 2])
    # z ∘ w is linear in w for a planar pose: the spread of the composed draws is A Σ̂ Aᵀ of
    # the draws' own Σ̂, to rounding.
    assert np.allclose(d.T @ d / len(d), shared_error_covariance(z, w.T @ w / len(w), 1), rtol=1e-9, atol=1e-15)
    assert not np.allclose(shared_error_covariance(z, sig, 1), sig, rtol=0.1)  # the frame's rotation matters
    assert np.allclose(shared_error_covariance(z, sig, 3), 3 * shared_error_covariance(z, sig, 1))
    # (2) x: the vehicle pose in frame coordinates, measured directly (H = I) n times.
    n = 3
    p0 = np.diag([1.0, 1.0, 0.01])
    r = np.diag([0.1**2, 0.2**2, math.radians(0.5) ** 2])
    s = shared_error_covariance(z, sig, 1)
    h = np.vstack([np.eye(3)] * n)
    rj = np.kron(np.eye(n), r) + np.kron(np.ones((n, n)), s)
    joint = np.linalg.inv(np.linalg.inv(p0) + h.T @ np.linalg.solve(rj, h))
    p = p0.copy()
    ri = r + shared_error_covariance(z, sig, n)
    for _ in range(n):
        k = p @ np.linalg.inv(p + ri)
        p = (np.eye(3) - k) @ p
    assert np.allclose(p, joint, rtol=1e-9, atol=1e-15)
    # Without the inflation the sequential updates would be over-confident.
    p_naive = np.linalg.inv(np.linalg.inv(p0) + n * np.linalg.inv(r + s))
    assert np.all(np.linalg.eigvalsh(joint - p_naive) > 0)
    # The pipeline applies it only in a turn, and only when configured.
    slam = ScanSlam(k2pi.RadarConfig(), PipelineConfig().with_overrides(matching={"turn_image_std_m": 0.13, "turn_image_yaw_std_deg": 0.22}))
    slam._rate_radps = math.radians(2.0)
    assert slam._turn_image_covariance() is None
    slam._rate_radps = -math.radians(10.0)
    assert np.allclose(slam._turn_image_covariance(), np.diag([0.13**2, 0.0, math.radians(0.22) ** 2]))
    off = ScanSlam(k2pi.RadarConfig(), PipelineConfig().with_overrides(matching={"turn_image_std_m": 0.0, "turn_image_yaw_std_deg": 0.0}))
    off._rate_radps = math.radians(20.0)
    assert off._turn_image_covariance() is None
    # On by default since session 9, with session 5's measured values.
    default = ScanSlam(k2pi.RadarConfig(), PipelineConfig())
    default._rate_radps = math.radians(20.0)
    assert np.allclose(default._turn_image_covariance(), np.diag([0.12**2, 0.0, math.radians(0.25) ** 2]))


def test_gauge_is_the_vehicle_pose_at_frame_0_not_its_image() -> None:
    """(5) The gauge is an exact clone of the vehicle's pose at frame 0's revolution: there the
    gauge-fixed covariance is zero, while frame 0 itself (its image's pose) sits off the vehicle
    by the single-scan registration error, the σ's asked for, in the vehicle's axes."""
    from k2pi.pipeline import FramesStage, PipelineConfig, ScanSlam

    sim = k2pi.Simulator("park", seed=23)
    f, l, y = 0.21, 0.07, 0.4
    cfg = PipelineConfig(frames=FramesStage(
        single_scan_registration_forward_std_m=f, single_scan_registration_lateral_std_m=l, single_scan_registration_yaw_std_deg=y,
    ))
    slam = ScanSlam(sim.config, config=cfg)
    for rev in sim:
        if rev.t_s[0] >= 4.0:
            break
        slam.step(rev)
    f0 = slam.frames[0]
    assert slam.frames[0].scan_poses.shape[0] == 1  # frame 0's image is one scan
    g0 = slam.gauge_index
    assert g0 is not None and g0 != f0.index
    at = next(r for r in slam.results if r.new_frame == f0.index)
    np.testing.assert_allclose(at.gauge_relative, 0.0, atol=1e-12)
    np.testing.assert_allclose(at.gauge_covariance, 0.0, atol=1e-15)
    # Frame 0 = vehicle ∘ registration error: relative to it, the vehicle has exactly that
    # covariance, diagonal in the frame's (= the vehicle's) axes.
    np.testing.assert_allclose(at.relative_covariance, np.diag([f**2, l**2, math.radians(y) ** 2]), rtol=1e-9, atol=1e-15)
