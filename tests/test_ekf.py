"""TrajectoryEkf against the dense textbook EKF on the WORKLOADS ``ekf_*`` inputs, and its
invariants (symmetric positive definite covariance over long random runs, errors not panics)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import k2pi
from _slam_helpers import slam_inputs as si


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("k", [10, 100])
def test_step_matches_dense_textbook_ekf(k: int) -> None:
    x0, p0, u, q, r, (z_seq, j_seq), (z_loop, j_loop) = si.ekf_inputs(k)
    ref = si.DenseEkf(x0, p0, q, r)
    f = k2pi.TrajectoryEkf.from_state(x0, p0)
    f.gate_mahalanobis2 = 1e12
    for step in range(3):  # the first call is the workload's check; two more stay close
        ref.predict(u)
        f.predict((u[0], 0.0, u[1]), q)
        assert _rel(f.state, ref.x) < 1e-8
        assert _rel(f.covariance, ref.p) < 1e-8
        ref.update(z_seq, j_seq)
        f.update_relative(j_seq, z_seq, r)
        ref.update(z_loop, j_loop)
        out = f.update_relative(j_loop, z_loop, r)
        assert out.accepted
        assert _rel(f.state, ref.x) < 1e-8, step
        assert _rel(f.covariance, ref.p) < 1e-8, step
        np.testing.assert_array_equal(f.covariance, f.covariance.T)


def test_heading_update_matches_dense() -> None:
    x0, p0, *_ = si.ekf_inputs(5)
    f = k2pi.TrajectoryEkf.from_state(x0, p0)
    yaw, var = x0[2] + 0.01, 0.02**2
    f.update_heading(yaw, var)
    hm = np.zeros((1, len(x0)))
    hm[0, 2] = 1.0
    s = hm @ p0 @ hm.T + var
    k = p0 @ hm.T / s
    x = x0 + (k * (yaw - x0[2])).ravel()
    p = p0 - k @ hm @ p0
    assert _rel(f.state, x) < 1e-10 and _rel(f.covariance, p) < 1e-10


def test_augment_copies_the_vehicle_pose_and_correlations() -> None:
    f = k2pi.TrajectoryEkf((1.0, 2.0, 0.3), np.diag([0.1, 0.2, 0.01]))
    f.predict((1.0, 0.0, 0.1), np.diag([0.01, 0.01, 0.001]))
    j = f.augment()
    assert j == 0 and f.num_frames == 1 and f.dim == 6
    assert f.frame_pose(0) == pytest.approx(f.vehicle_pose)
    p = f.covariance
    np.testing.assert_array_equal(p[3:, 3:], p[:3, :3])
    np.testing.assert_array_equal(p[:3, 3:], p[:3, :3])
    assert f.predicted_measurement(0) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_gate_rejects_an_outlier_and_leaves_the_filter_unchanged() -> None:
    f = k2pi.TrajectoryEkf((0.0, 0.0, 0.0), np.diag([1e-4, 1e-4, 1e-6]))
    f.augment()
    f.predict((2.0, 0.0, 0.0), np.diag([0.01, 0.01, 1e-4]))
    x, p = f.state, f.covariance
    out = f.update_relative(0, (12.0, 5.0, 0.0), np.diag([0.01, 0.01, 1e-4]))
    assert not out.accepted and out.mahalanobis2 > 1000
    np.testing.assert_array_equal(f.state, x)
    np.testing.assert_array_equal(f.covariance, p)
    out = f.update_relative(0, (2.05, 0.0, 0.0), np.diag([0.01, 0.01, 1e-4]))
    assert out.accepted and out.innovation[0] == pytest.approx(0.05)


def test_angle_innovation_is_wrapped() -> None:
    f = k2pi.TrajectoryEkf((0.0, 0.0, np.pi - 0.01), np.diag([1e-4, 1e-4, 1e-4]))
    f.augment()
    f.predict((0.0, 0.0, 0.0), np.diag([1e-6, 1e-6, 1e-6]))
    out = f.update_relative(0, (0.0, 0.0, 0.0), np.diag([0.01, 0.01, 1e-4]))
    assert abs(out.innovation[2]) < 1e-9
    f2 = k2pi.TrajectoryEkf((0.0, 0.0, 0.0), np.diag([1e-4, 1e-4, 1e-4]))
    out = f2.update_heading(2 * np.pi + 0.001, 1e-4)
    assert out.innovation[2] == pytest.approx(0.001)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), every=st.integers(1, 8))
def test_long_random_runs_keep_p_symmetric_positive_definite(seed: int, every: int) -> None:
    rng = np.random.default_rng(seed)
    f = k2pi.TrajectoryEkf((0.0, 0.0, 0.0), np.diag([1e-6, 1e-6, 1e-8]))
    f.augment()
    q = np.diag([0.02**2, 0.01**2, np.deg2rad(0.3) ** 2])
    r = np.diag([0.05**2, 0.05**2, np.deg2rad(0.2) ** 2])
    for step in range(80):
        f.predict((rng.uniform(0, 2), rng.normal(0, 0.05), rng.normal(0, 0.1)), q)
        if step % every == 0:
            f.augment()
        for _ in range(2):
            j = int(rng.integers(f.num_frames))
            zh = np.array(f.predicted_measurement(j))
            f.update_relative(j, zh + rng.normal(0, [0.05, 0.05, 0.003]), r)
    f.predict((1.0, 0.0, 0.0), q)
    p = f.covariance
    np.testing.assert_array_equal(p, p.T)
    np.linalg.cholesky(p)  # raises if not positive definite
    assert f.is_positive_definite()


def test_bad_input_is_a_clear_error() -> None:
    f = k2pi.TrajectoryEkf((0.0, 0.0, 0.0), np.eye(3) * 0.01)
    with pytest.raises(k2pi.InvalidInputError, match="frame"):
        f.update_relative(0, (0.0, 0.0, 0.0), np.eye(3))
    f.augment()
    with pytest.raises(k2pi.InvalidInputError, match="positive definite"):
        f.update_relative(0, (0.0, 0.0, 0.0), -np.eye(3))
    with pytest.raises(k2pi.InvalidInputError, match="non-finite"):
        f.update_relative(0, (np.nan, 0.0, 0.0), np.eye(3))
    with pytest.raises(TypeError, match="covariance"):
        f.update_relative(0, (0.0, 0.0, 0.0), np.eye(3, dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        f.predict((1.0, 0.0, 0.0), np.eye(2))
    with pytest.raises(ValueError, match="increment"):
        f.predict((1.0, 0.0), np.eye(3))
    with pytest.raises(k2pi.InvalidInputError, match="symmetric"):
        k2pi.TrajectoryEkf.from_state(np.zeros(6), np.triu(np.ones((6, 6))))


def test_motion_model_parameters_match_a_dense_numpy_reference() -> None:
    """A filter with one motion-model parameter (the odometer's scale correction κ): predict
    with ∂u/∂κ and an update through a frame against the dense textbook EKF written here."""
    x0 = np.array([2.0, -1.0, 0.4, 0.99])  # pose, κ
    p0 = np.diag([0.01, 0.02, 1e-4, 4e-4])
    f = k2pi.TrajectoryEkf(tuple(x0[:3]), p0[:3, :3].copy(), params=[0.99], params_covariance=np.array([[4e-4]]))
    assert f.num_params == 1 and f.dim == 4
    u_odo = np.array([3.0, 0.1, 0.02])  # the odometer's increment
    q = np.diag([0.02**2, 0.03**2, np.radians(0.5) ** 2])
    u = np.array([0.99 * u_odo[0], 0.99 * u_odo[1], u_odo[2]])
    f.predict(tuple(u), q, np.array([[u_odo[0], u_odo[1], 0.0]]), [1e-8])
    # Dense reference: x' = x ∘ (κ·t_odo, dyaw); F = ∂x'/∂(x, κ), G = ∂x'/∂u.
    c, s = np.cos(x0[2]), np.sin(x0[2])
    rot = np.array([[c, -s], [s, c]])
    fm = np.eye(4)
    fm[0, 2], fm[1, 2] = -s * u[0] - c * u[1], c * u[0] - s * u[1]
    fm[:2, 3] = rot @ u_odo[:2]
    g = np.zeros((4, 3))
    g[:2, :2], g[2, 2] = rot, 1.0
    p1 = fm @ p0 @ fm.T + g @ q @ g.T
    p1[3, 3] += 1e-8
    x1 = x0.copy()
    x1[:2] += rot @ u[:2]
    x1[2] += u[2]
    np.testing.assert_allclose(f.state, x1, rtol=0, atol=1e-14)
    np.testing.assert_allclose(f.covariance, p1, rtol=0, atol=1e-14)
    # A frame, more motion, then a measurement that says the vehicle went farther: κ rises.
    j = f.augment()
    f.predict((2.97, 0.0, 0.0), q, np.array([[3.0, 0.0, 0.0]]), [0.0])
    k_before = float(f.params[0])
    z = np.array(f.predicted_measurement(j)) + np.array([0.1, 0.0, 0.0])
    assert f.update_relative(j, tuple(z), np.diag([0.01**2, 0.01**2, 1e-6])).accepted
    assert f.params[0] > k_before
    assert f.params_covariance.shape == (1, 1) and 0 < f.params_covariance[0, 0] < 4e-4
    # Round trip through the full state.
    g2 = k2pi.TrajectoryEkf.from_state(f.state, f.covariance, num_params=1)
    assert g2.num_frames == 1 and g2.frame_pose(0) == f.frame_pose(0)


def test_gauss_markov_parameter_matches_a_dense_numpy_reference() -> None:
    """A parameter that relaxes towards 0 (``params_decay`` a: b' = a·b + w, a first-order
    Gauss–Markov process), here a yaw-rate bias b with ∂u/∂b = (0, 0, −d): with a frame in the
    state, the prediction is the dense x' = f(x), P' = F P Fᵀ + Q with a on b's diagonal,
    so b's cross-covariance with the frame shrinks by a; a = 1 is the random walk exactly."""
    x0 = np.array([1.0, 2.0, -0.3, 0.002])  # pose, b (rad/m)
    p0 = np.diag([0.01, 0.02, 1e-4, 1e-6])
    f = k2pi.TrajectoryEkf(tuple(x0[:3]), p0[:3, :3].copy(), params=[0.002], params_covariance=np.array([[1e-6]]))
    q = np.diag([0.02**2, 0.01**2, np.radians(0.3) ** 2])
    f.predict((3.0, 0.0, 0.05), q, np.array([[0.0, 0.0, -3.0]]), [1e-8])  # b now moves the pose …
    f.augment()  # … and the frame made here is correlated with b
    x1, p1 = f.state.copy(), f.covariance.copy()
    twin = k2pi.TrajectoryEkf.from_state(x1, p1, num_params=1)
    d, a, w = 2.5, 0.9, 3e-7
    u = np.array([d, 0.0, 0.01 - x1[3] * d])
    f.predict(tuple(u), q, np.array([[0.0, 0.0, -d]]), [w], [a])
    c, s = np.cos(x1[2]), np.sin(x1[2])
    n = len(x1)
    fm = np.eye(n)
    fm[0, 2], fm[1, 2] = -s * u[0] - c * u[1], c * u[0] - s * u[1]
    fm[2, 3] = -d
    fm[3, 3] = a
    g = np.zeros((n, 3))
    g[:2, :2], g[2, 2] = np.array([[c, -s], [s, c]]), 1.0
    p2 = fm @ p1 @ fm.T + g @ q @ g.T
    p2[3, 3] += w
    x2 = x1.copy()
    x2[0] += c * u[0] - s * u[1]
    x2[1] += s * u[0] + c * u[1]
    x2[2] += u[2]
    x2[3] *= a
    np.testing.assert_allclose(f.state, x2, rtol=0, atol=1e-14)
    np.testing.assert_allclose(f.covariance, p2, rtol=0, atol=1e-14)
    np.testing.assert_allclose(f.covariance[3, 4:], a * p1[3, 4:], rtol=1e-12)
    assert p1[3, 6] != 0.0  # b and the frame's yaw
    # a = 1 is predict without params_decay, to the bit.
    t1, t2 = k2pi.TrajectoryEkf.from_state(x1, p1, num_params=1), twin
    t1.predict(tuple(u), q, np.array([[0.0, 0.0, -d]]), [w], [1.0])
    t2.predict(tuple(u), q, np.array([[0.0, 0.0, -d]]), [w])
    np.testing.assert_array_equal(t1.covariance, t2.covariance)
    np.testing.assert_array_equal(t1.state, t2.state)
    with pytest.raises(k2pi.InvalidInputError, match="decay"):
        t1.predict(tuple(u), q, np.array([[0.0, 0.0, -d]]), [w], [1.2])
    with pytest.raises(k2pi.InvalidInputError, match="decay"):
        t1.predict(tuple(u), q, np.array([[0.0, 0.0, -d]]), [w], [0.5, 0.5])
    np.testing.assert_array_equal(t1.state, t2.state)


def test_bad_motion_model_parameters_are_clear_errors() -> None:
    c = np.eye(3) * 0.01
    with pytest.raises(ValueError, match="give both"):
        k2pi.TrajectoryEkf((0.0, 0.0, 0.0), c, params=[1.0])
    with pytest.raises(ValueError, match="params_covariance must have shape"):
        k2pi.TrajectoryEkf((0.0, 0.0, 0.0), c, params=[1.0], params_covariance=np.eye(2))
    with pytest.raises(k2pi.InvalidInputError, match="number of motion-model parameters"):
        k2pi.TrajectoryEkf((0.0, 0.0, 0.0), c, params=[1.0] * 4, params_covariance=np.eye(4))
    with pytest.raises(k2pi.InvalidInputError, match="positive semi-definite"):
        k2pi.TrajectoryEkf((0.0, 0.0, 0.0), c, params=[1.0], params_covariance=-np.eye(1))
    f = k2pi.TrajectoryEkf((0.0, 0.0, 0.0), c, params=[1.0], params_covariance=np.eye(1) * 1e-4)
    with pytest.raises(ValueError, match="params_jacobian must have shape"):
        f.predict((1.0, 0.0, 0.0), c, np.zeros((2, 3)))
    with pytest.raises(k2pi.InvalidInputError, match="drift"):
        f.predict((1.0, 0.0, 0.0), c, np.zeros((1, 3)), [-1.0])
    with pytest.raises(k2pi.InvalidInputError, match="state"):
        k2pi.TrajectoryEkf.from_state(np.zeros(6), np.eye(6), num_params=1)
    np.testing.assert_array_equal(f.state, [0.0, 0.0, 0.0, 1.0])


def test_clone_and_combination_match_a_dense_numpy_reference() -> None:
    """``clone_vehicle_into`` is x' = A x, P' = A P Aᵀ (frame j's rows select the vehicle);
    ``augment_combination`` appends f = Σ J_i frame_i linearised: [[P, P Hᵀ], [H P, H P Hᵀ + Q]]."""
    x0, p0, *_ = si.ekf_inputs(6)
    n = len(x0)
    f = k2pi.TrajectoryEkf.from_state(x0, p0)
    f.clone_vehicle_into(2)
    a = np.eye(n)
    a[9:12, 9:12] = 0.0
    a[9:12, 0:3] = np.eye(3)
    assert _rel(f.state, a @ x0) < 1e-15 and _rel(f.covariance, a @ p0 @ a.T) < 1e-15
    x1, p1 = f.state, f.covariance
    rng = np.random.default_rng(12)
    jac = rng.normal(size=(2, 3, 3)) * 0.5
    q = np.diag([0.03**2, 0.02**2, 0.001**2])
    j = f.augment_combination([2, 4], jac, (1.0, -2.0, 0.25), q)
    assert j == 6 and f.num_frames == 7
    h = np.zeros((3, n))
    h[:, 9:12] += jac[0]
    h[:, 15:18] += jac[1]
    ref = np.block([[p1, p1 @ h.T], [h @ p1, h @ p1 @ h.T + q]])
    assert _rel(f.covariance, ref) < 1e-12
    np.testing.assert_allclose(f.state[:n], x1, rtol=0, atol=0)
    assert f.frame_pose(6) == pytest.approx((1.0, -2.0, 0.25))


def test_bad_clone_and_combination_input_is_a_clear_error() -> None:
    f = k2pi.TrajectoryEkf((0.0, 0.0, 0.0), np.eye(3) * 0.01)
    f.augment()
    with pytest.raises(k2pi.K2piError, match="frame"):
        f.clone_vehicle_into(1)
    with pytest.raises(ValueError, match=r"shape \(1, 3, 3\)"):
        f.augment_combination([0], np.zeros((2, 3, 3)), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="float64"):
        f.augment_combination([0], [[1, 0, 0]], (0.0, 0.0, 0.0))
    with pytest.raises(k2pi.K2piError, match="at least one"):
        f.augment_combination([], np.zeros((0, 3, 3)), (0.0, 0.0, 0.0))
    with pytest.raises(k2pi.K2piError, match="semi-definite"):
        f.augment_combination([0], np.eye(3)[None], (0.0, 0.0, 0.0), -np.eye(3))
    assert f.num_frames == 1 and f.dim == 6
