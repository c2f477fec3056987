"""Scan matching on the WORKLOADS synthetic scenes (speckle, known shifts/rotations, fixed
seeds): accuracy, covariance consistency (NEES), rejection of unrelated images, the metric
pose convention, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

import k2pi
from _slam_helpers import slam_inputs as si

CHI2_2_95 = 5.991
CHI2_3_95 = 7.815


def test_workload_phasecorr_512_subpixel() -> None:
    a, b, t = si.phasecorr_pair(512)
    for mode in ("phase", "cross"):
        c = k2pi.Correlator(512, 512, mode=mode)
        c.set_reference(a)
        m = c.match(b)
        assert abs(m.dy_px - t[0]) < 0.05 and abs(m.dx_px - t[1]) < 0.05, (mode, m)
        assert m.accepted


def test_promote_current_reuses_the_spectrum() -> None:
    a, b, t = si.phasecorr_pair(128, t=(2.0, 3.0), offset=1)
    c = k2pi.Correlator(128, 128)
    c.set_reference(a)
    c.match(b)
    c.promote_current()
    m = c.match(a)  # a relative to b: the opposite shift
    assert m.dy_px == pytest.approx(-2.0, abs=0.05) and m.dx_px == pytest.approx(-3.0, abs=0.05)


def test_covariance_is_consistent_with_the_errors_over_many_matches() -> None:
    # Seeds 100.. are not the ones the default covariance_scale was calibrated on (seed 5).
    rng = np.random.default_rng(100)
    nees = []
    for _ in range(80):
        t = tuple(rng.uniform(-12, 12, 2))
        a, b, _ = si.phasecorr_pair(192, t=t, rng=rng)
        c = k2pi.Correlator(192, 192)
        c.set_reference(a)
        m = c.match(b)
        assert m.accepted
        e = np.array([m.dy_px - t[0], m.dx_px - t[1]])
        nees.append(e @ np.linalg.solve(m.covariance, e))
    nees = np.array(nees)
    coverage = np.mean(nees <= CHI2_2_95)
    # A consistent 2-dof Gaussian: mean NEES 2, 95 % inside the chi-square bound.
    assert 0.85 <= coverage <= 1.0, (coverage, nees.mean())
    assert 0.7 < nees.mean() < 3.5, nees.mean()


def test_unrelated_images_are_rejected_and_related_ones_accepted() -> None:
    rng = np.random.default_rng(200)
    psr_unrelated, psr_related = [], []
    for _ in range(30):
        a, _, _ = si.phasecorr_pair(192, rng=rng)
        b, b2, _ = si.phasecorr_pair(192, t=(3.0, -4.0), rng=rng)
        c = k2pi.Correlator(192, 192)
        c.set_reference(a)
        m = c.match(b)
        psr_unrelated.append(m.psr)
        assert not m.accepted, m
        c.set_reference(b)
        m = c.match(b2)
        psr_related.append(m.psr)
        assert m.accepted, m
    assert max(psr_unrelated) < min(psr_related)


def test_rotation_search_and_fourier_mellin_on_the_rotsearch_workload() -> None:
    a, b, th, t = si.rotsearch_pair(256)
    cands = list(np.deg2rad(np.arange(-10, 11)))
    rs = k2pi.RotationSearch(256, 256)
    rs.set_reference(a)
    m = rs.match(b, cands)
    assert np.rad2deg(m.theta_rad) == pytest.approx(th, abs=0.1), m
    assert m.dy_px == pytest.approx(t[0], abs=0.3) and m.dx_px == pytest.approx(t[1], abs=0.3), m
    a, b, th, t = si.rotsearch_pair(512)
    fm = k2pi.FourierMellin(512)
    fm.set_reference(a)
    m = fm.match(b, 0.0)
    assert np.rad2deg(m.theta_rad) == pytest.approx(th, abs=0.2), m
    assert m.dy_px == pytest.approx(t[0], abs=0.5) and m.dx_px == pytest.approx(t[1], abs=0.5), m
    assert m.accepted


def test_rotation_search_covariance_consistency() -> None:
    rng = np.random.default_rng(300)
    nees = []
    cands = list(np.deg2rad(np.arange(-4, 5)))
    for _ in range(25):
        th = rng.uniform(-3.5, 3.5)
        t = tuple(rng.uniform(-6, 6, 2))
        a, b, _, _ = si.rotsearch_pair(160, theta_deg=th, t=t, rng=rng)
        rs = k2pi.RotationSearch(160, 160)
        rs.set_reference(a)
        m = rs.match(b, cands)
        e = np.array([m.theta_rad - np.deg2rad(th), m.dy_px - t[0], m.dx_px - t[1]])
        nees.append(e @ np.linalg.solve(m.covariance, e))
    nees = np.array(nees)
    assert np.mean(nees <= CHI2_3_95) >= 0.8, (np.mean(nees <= CHI2_3_95), np.median(nees))


def _render_in_frame(pts: np.ndarray, amp: np.ndarray, pose: tuple[float, float, float], w: int, cell_m: float) -> np.ndarray:
    """Map-view image of world points seen from `pose` (world_from_frame): column = frame x,
    row = −frame y, frame origin at the image centre."""
    x0, y0, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    d = pts - [x0, y0]
    fx, fy = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    ctr = (w - 1) / 2
    pix = np.stack([ctr + fx / cell_m, ctr - fy / cell_m], 1)
    return si.render(pix, amp, w).astype(np.float32) + 0.01


def test_reference_from_current_is_the_frame_pose_in_metres() -> None:
    rng = np.random.default_rng(400)
    w, cell = 256, 0.2
    pts = rng.uniform(-40, 40, (2500, 2))
    amp = rng.lognormal(0, 0.7, 2500)
    ref_pose = (10.0, -4.0, 0.3)
    cur_pose = (12.0, -3.0, 0.3 + np.deg2rad(4.0))
    a = _render_in_frame(pts, amp, ref_pose, w, cell)
    b = _render_in_frame(pts, amp, cur_pose, w, cell)
    rs = k2pi.RotationSearch(w, w)
    rs.set_reference(a)
    m = rs.match(b, list(np.deg2rad(np.arange(-8, 9, 2.0))))
    (x, y, yaw), cov = m.reference_from_current(cell)
    # truth: reference_from_current = inverse(world_from_ref) ∘ world_from_cur
    c, s = np.cos(ref_pose[2]), np.sin(ref_pose[2])
    d = np.array(cur_pose[:2]) - ref_pose[:2]
    truth = (c * d[0] + s * d[1], -s * d[0] + c * d[1], cur_pose[2] - ref_pose[2])
    assert (x, y, yaw) == pytest.approx(truth, abs=0.03)
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_rotate_image_convention() -> None:
    img = np.zeros((65, 65), np.float32)
    img[32, 52] = 1.0  # 20 px right of the centre
    out = k2pi.rotate_image(img, np.pi / 2)  # clockwise on screen: right → down
    assert np.nanargmax(out) == np.ravel_multi_index((52, 32), out.shape)


def test_bad_input_is_a_clear_error() -> None:
    c = k2pi.Correlator(32, 32)
    with pytest.raises(k2pi.InvalidInputError, match="no reference"):
        c.match(np.zeros((32, 32), np.float32))
    with pytest.raises(TypeError, match="float32"):
        c.set_reference(np.zeros((32, 32)))
    with pytest.raises(ValueError, match="shape"):
        c.set_reference(np.zeros((32, 16), np.float32))
    with pytest.raises(ValueError, match="contiguous"):
        c.set_reference(np.zeros((32, 64), np.float32)[:, ::2])
    with pytest.raises(k2pi.InvalidInputError, match="empty"):
        c.set_reference(np.full((32, 32), np.nan, np.float32))
    with pytest.raises(k2pi.InvalidInputError):
        k2pi.Correlator(32, 31)
    with pytest.raises(k2pi.InvalidInputError, match="mode"):
        k2pi.Correlator(32, 32, mode="bogus")
    with pytest.raises(k2pi.InvalidInputError):
        k2pi.FourierMellin(5)


def test_windowed_match_equals_the_full_search_and_misses_outside_the_box() -> None:
    a, b, t = si.phasecorr_pair(256, t=(9.35, -14.62), offset=2)
    c = k2pi.Correlator(256, 256)
    c.set_reference(a)
    full = c.match(b)
    near = c.match(b, prior_shift_px=(8.0, -13.0), max_shift_px=4)
    assert (near.dy_px, near.dx_px) == pytest.approx((full.dy_px, full.dx_px), abs=1e-9)
    assert near.psr == pytest.approx(full.psr, rel=1e-6) and near.accepted
    assert np.isnan(c.surface()).any()  # only the searched rows were computed
    # A box that does not contain the true shift: no match (the PSR says so).
    off = c.match(b, prior_shift_px=(-40.0, 30.0), max_shift_px=6)
    assert not off.accepted, off
    with pytest.raises(k2pi.InvalidInputError, match="max_shift_px"):
        c.match(b, prior_shift_px=(1.0, 2.0))


def test_downsampled_rotation_search_on_the_rotsearch_workload() -> None:
    a, b, th, t = si.rotsearch_pair(512)
    cands = list(np.deg2rad(np.arange(-10, 11)))
    rs = k2pi.RotationSearch(512, 512, downsample=4)
    assert rs.downsample == 4
    rs.set_reference(a)
    m = rs.match(b, cands)
    assert np.rad2deg(m.theta_rad) == pytest.approx(th, abs=0.15), m
    assert m.dy_px == pytest.approx(t[0], abs=0.3) and m.dx_px == pytest.approx(t[1], abs=0.3), m
    assert m.accepted
    with pytest.raises(k2pi.InvalidInputError, match="divisible"):
        k2pi.RotationSearch(510, 510, downsample=4)


def test_coarse_to_fine_rotation_newton_is_accurate_and_consistent() -> None:
    # The matcher of `matching.downsample` (and of benches/slam_step.rs): the angle search on
    # 4×4 block averages, then one full-resolution joint (θ, t) Newton step. Its variance
    # factors were calibrated on 1024² pairs (seed 400); these seeds and this size were not used.
    rng = np.random.default_rng(410)
    w = 512
    nees, err_deg, err_px = [], [], []
    for _ in range(25):
        th = rng.uniform(-0.9, 0.9)
        t = tuple(rng.uniform(-20, 20, 2))
        a, b, _, _ = si.rotsearch_pair(w, theta_deg=th, t=t, rng=rng)
        rho = np.deg2rad(th + rng.uniform(-0.3, 0.3))  # the heading prior's error
        rs = k2pi.RotationSearch(w, w, downsample=4)
        assert rs.rotation_newton
        rs.set_reference(a)
        m = rs.match(b, [rho + np.deg2rad(0.5) * (i - 2) for i in range(5)])
        assert m.accepted
        cov = np.array(m.covariance)
        assert cov[0, 1] != 0.0  # the joint step was made (θ–t correlation)
        e = np.array([m.theta_rad - np.deg2rad(th), m.dy_px - t[0], m.dx_px - t[1]])
        nees.append(e @ np.linalg.solve(cov, e))
        err_deg.append(np.rad2deg(e[0]))
        err_px.append(e[1:])
    nees = np.array(nees)
    # The full-resolution search (5 candidates + 2 refinements) gives θ RMS ≈ 0.02° and
    # t RMS ≈ 0.01 px on such pairs; the coarse search alone (no joint step) ≈ 0.04°.
    assert np.sqrt(np.mean(np.square(err_deg))) < 0.02, err_deg
    assert np.sqrt(np.mean(np.square(err_px))) < 0.015, err_px
    assert np.mean(nees <= CHI2_3_95) >= 0.8, (np.mean(nees <= CHI2_3_95), np.median(nees))
    assert 0.5 < np.median(nees) < 5.0, np.median(nees)


def test_joint_step_variance_factors_scale_only_its_covariance() -> None:
    # `newton_rotation_variance_scale` multiplies the θ variance of the joint step and
    # `newton_translation_scale` its translation block (their product's root the θ–t terms);
    # the estimate is the same.
    a, b, th, t = si.rotsearch_pair(256, theta_deg=0.4, t=(3.3, -7.6), offset=7)
    cands = [np.deg2rad(0.3) + np.deg2rad(0.5) * (i - 2) for i in range(5)]
    res = []
    for scales in ({}, {"newton_rotation_variance_scale": 6.0, "newton_translation_scale": 5.0}):
        rs = k2pi.RotationSearch(256, 256, rotation_newton=True, **scales)
        rs.set_reference(a)
        res.append(rs.match(b, cands))
    m0, m1 = res
    assert (m1.theta_rad, m1.dy_px, m1.dx_px) == (m0.theta_rad, m0.dy_px, m0.dx_px)
    c0, c1 = np.array(m0.covariance), np.array(m1.covariance)
    assert c0[0, 1] != 0.0  # the joint step was made
    assert c1[0, 0] == pytest.approx(c0[0, 0] * 6.0 / 60.0, rel=1e-12)
    assert np.allclose(c1[1:, 1:], c0[1:, 1:] * 5.0 / 1.5, rtol=1e-12, atol=0)
    assert np.allclose(c1[0, 1:], c0[0, 1:] * np.sqrt(6.0 * 5.0 / (60.0 * 1.5)), rtol=1e-12, atol=0)
    assert abs(np.rad2deg(m1.theta_rad) - th) < 0.05 and m1.accepted
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        for key in ("newton_rotation_variance_scale", "newton_translation_scale"):
            with pytest.raises(k2pi.InvalidInputError, match=key):
                k2pi.RotationSearch(64, 64, **{key: bad})


def test_subcell_score_does_not_pull_the_angle_towards_whole_cell_shifts() -> None:
    # The default score of a candidate angle is the phase-correlation surface at the integer
    # peak, which falls as the shift moves off a cell centre: the angle estimate then prefers
    # angles whose shift lands on whole cells. `subcell_score` takes the peak's amplitude at
    # the sub-cell shift. Pairs shifted along one axis by 12-30 px (a vehicle on a straight).
    rng = np.random.default_rng(77)
    err = {False: [], True: []}
    for _ in range(24):
        th = rng.uniform(-0.6, 0.6)
        t = (rng.uniform(-1.0, 1.0), rng.uniform(12.0, 30.0))
        a, b, _, _ = si.rotsearch_pair(256, theta_deg=th, t=t, rng=rng)
        rho = np.deg2rad(th + rng.uniform(-0.3, 0.3))
        for sub in (False, True):
            rs = k2pi.RotationSearch(256, 256, subcell_score=sub)
            rs.set_reference(a)
            m = rs.match(b, [rho + np.deg2rad(0.5) * (i - 2) for i in range(5)])
            assert m.accepted
            err[sub].append(np.rad2deg(m.theta_rad) - th)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    # Measured: 0.086° with the integer cell, 0.032° with the sub-cell amplitude.
    assert rms[True] < 0.05 and rms[True] < 0.6 * rms[False], rms
