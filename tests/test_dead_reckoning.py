"""DeadReckoner: analytic trajectories, interpolation, covariance against Monte Carlo, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from k2pi import DeadReckoner, InvalidInputError


def test_circle_matches_analytic() -> None:
    # Drive a circle of radius 20 m at 2 m/s, odometer at 50 Hz, compass at 10 Hz (noise-free).
    r, v = 20.0, 2.0
    w = v / r
    t_odo = np.arange(1, 2001) * 0.02
    t_cmp = np.arange(0, 401) * 0.1
    yaw = lambda t: w * t  # start facing east, turning left (CCW)
    heading = np.pi / 2 - yaw(t_cmp)  # clockwise from north
    dr = DeadReckoner(0.0, (0.0, 0.0, 0.0))
    dr.push_streams(t_odo, np.full(t_odo.size, v * 0.02), t_cmp, heading)
    pose, cov = dr.pose_at(40.0)
    truth = np.array([r * np.sin(w * 40.0), r * (1 - np.cos(w * 40.0))])
    # The compass holds a 10 Hz yaw for 5 odometer steps: the error is O(v·ω·Δt/2) per metre.
    assert np.hypot(*(pose[:2] - truth)) < 0.6
    assert abs(np.angle(np.exp(1j * (pose[2] - yaw(40.0))))) < 1e-9
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > -1e-12)
    t, poses, covs = dr.history()
    assert t.size == 1 + t_odo.size + t_cmp.size and np.all(np.diff(t) >= 0)


def test_interpolation_and_span() -> None:
    dr = DeadReckoner(10.0, (1.0, 2.0, 0.0))
    dr.push_compass(10.0, 0.0)  # north
    dr.push_odometer(11.0, 3.0)
    p, _ = dr.pose_at(10.5)
    assert np.allclose(p, [1.0, 3.5, np.pi / 2])
    poses, covs = dr.poses_at(np.array([10.0, 11.0]))
    assert poses.shape == (2, 3) and covs.shape == (2, 3, 3)
    assert dr.span_s == (10.0, 11.0)
    with pytest.raises(InvalidInputError, match="outside the dead-reckoned span"):
        dr.pose_at(11.5)
    with pytest.raises(InvalidInputError, match="outside"):
        dr.poses_at(np.array([10.0, 9.0]))


def test_non_monotonic_and_bad_values() -> None:
    dr = DeadReckoner()
    dr.push_odometer(1.0, 0.5)
    with pytest.raises(InvalidInputError, match="older"):
        dr.push_compass(0.5, 0.0)
    with pytest.raises(InvalidInputError, match="backwards"):
        DeadReckoner().push_streams(np.array([0.1, 0.05]), np.array([1.0, 1.0]), np.array([0.0]), np.array([0.0]))
    with pytest.raises(InvalidInputError, match="odometer_scale"):
        DeadReckoner(odometer_scale=0.0)
    with pytest.raises(InvalidInputError, match="compass_noise_rad"):
        DeadReckoner(compass_noise_rad=-1.0)
    with pytest.raises(TypeError, match="float64"):
        DeadReckoner().push_streams(np.array([1], np.float32), np.array([1.0]), np.array([0.0]), np.array([0.0]))


def test_covariance_matches_monte_carlo() -> None:
    cfg = dict(odometer_noise_frac=0.03, odometer_noise_m=0.01, compass_noise_rad=np.radians(2.0), compass_bias_std_rad=np.radians(2.0))
    rng = np.random.default_rng(3)
    steps, d = 50, 0.4
    h_true = np.radians(30.0) + 0.01 * np.arange(steps)
    finals = []
    for run in range(1500):
        bias = rng.normal(0, cfg["compass_bias_std_rad"])
        dr = DeadReckoner(**cfg)
        for k in range(steps):
            dr.push_compass(0.1 * k, h_true[k] + bias + rng.normal(0, cfg["compass_noise_rad"]))
            sd = np.sqrt((cfg["odometer_noise_frac"] * d) ** 2 + cfg["odometer_noise_m"] ** 2)
            dr.push_odometer(0.1 * k + 0.05, d + rng.normal(0, sd))
        finals.append(dr.pose_at(0.1 * (steps - 1) + 0.05)[0])
    # The propagated covariance, linearised along the noise-free trajectory.
    dr = DeadReckoner(**cfg)
    for k in range(steps):
        dr.push_compass(0.1 * k, h_true[k])
        dr.push_odometer(0.1 * k + 0.05, d)
    pred = dr.pose_at(0.1 * (steps - 1) + 0.05)[1]
    yaw = np.pi / 2 - h_true
    truth = np.array([np.sum(d * np.cos(yaw)), np.sum(d * np.sin(yaw)), yaw[-1]])
    err = np.array(finals) - truth
    err[:, 2] = np.angle(np.exp(1j * err[:, 2]))
    emp = err.T @ err / len(finals)
    sd = np.sqrt(np.diag(pred))
    assert np.all(np.abs(emp - pred) < 0.15 * np.outer(sd, sd)), (emp, pred)


def test_increments_for_slam() -> None:
    dr = DeadReckoner(odometer_scale=1.02)
    dr.push_compass(0.0, np.pi / 2)  # east
    dr.push_odometer(0.1, 1.0)
    t, dist, var, yaw = dr.increments()
    assert np.allclose(dist, [1.02]) and np.allclose(yaw, [0.0]) and var[0] > 0
    assert np.allclose(dr.pose_at(0.1)[0], [1.02, 0.0, 0.0])
