"""Inputs of the slam workloads of ``shared/bench/WORKLOADS.md`` (``phasecorr``, ``rotsearch``,
``ekf_*``), generated exactly as defined there. Shared by the peer scripts and the tests.

Pixel conventions are the workload's: x = column, y = row (down); B(p) ≈ A(p − t).
"""

from __future__ import annotations

import numpy as np

SEED = 20240611


def _scene_points(rng: np.random.Generator, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Point reflectors and wall points over the world −0.15W..1.15W: ((N, 2) as (x, y), amp)."""
    lo, hi = -0.15 * w, 1.15 * w
    n_pts = int(round((hi - lo) ** 2 / 300.0))
    pts = rng.uniform(lo, hi, size=(n_pts, 2))
    amp = rng.lognormal(0.0, 0.7, size=n_pts)
    walls = []
    for _ in range(w // 12):
        start = rng.uniform(lo, hi, size=2)
        length = rng.uniform(10.0, w / 5.0)
        ang = rng.uniform(0.0, np.pi)
        s = np.arange(0.0, length, 0.7)
        walls.append(start + s[:, None] * np.array([np.cos(ang), np.sin(ang)]))
    wall_pts = np.concatenate(walls)
    pts = np.concatenate([pts, wall_pts])
    amp = np.concatenate([amp, np.full(len(wall_pts), 0.5)])
    return pts, amp


def render(pts_xy: np.ndarray, amp: np.ndarray, w: int, sigma_px: float = 1.2) -> np.ndarray:
    """Gaussian blobs (σ = 1.2 px, 8×8 support) on a W×W float32 image."""
    img = np.zeros((w, w), np.float64)
    x0 = np.floor(pts_xy[:, 0]).astype(np.int64) - 3
    y0 = np.floor(pts_xy[:, 1]).astype(np.int64) - 3
    for oy in range(8):
        for ox in range(8):
            xi = x0 + ox
            yi = y0 + oy
            ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < w)
            d2 = (xi - pts_xy[:, 0]) ** 2 + (yi - pts_xy[:, 1]) ** 2
            np.add.at(img, (yi[ok], xi[ok]), (amp * np.exp(-d2 / (2 * sigma_px**2)))[ok])
    return img


def speckle(rng: np.random.Generator, w: int) -> np.ndarray:
    return rng.exponential(0.05, size=(w, w))


def phasecorr_pair(w: int, t=(9.35, -14.62), offset: int = 0, rng=None):
    """(A, B, t): B(p) ≈ A(p − t), t = (dy, dx) px."""
    rng = np.random.default_rng(SEED + offset) if rng is None else rng
    pts, amp = _scene_points(rng, w)
    a = render(pts, amp, w) + speckle(rng, w)
    moved = pts + np.array([t[1], t[0]])
    b = render(moved, amp, w) + speckle(rng, w)
    return a.astype(np.float32), b.astype(np.float32), t


def rotsearch_pair(w: int, theta_deg: float = 3.7, t=(4.4, -6.2), offset: int = 0, rng=None):
    """(A, B, theta_deg, t): B's points are c + R(θ)(p − c) + t (θ clockwise on screen)."""
    rng = np.random.default_rng(SEED + offset) if rng is None else rng
    pts, amp = _scene_points(rng, w)
    a = render(pts, amp, w) + speckle(rng, w)
    c = (w - 1) / 2.0
    th = np.deg2rad(theta_deg)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = (pts - c) @ rot.T + c + np.array([t[1], t[0]])
    b = render(moved, amp, w) + speckle(rng, w)
    return a.astype(np.float32), b.astype(np.float32), theta_deg, t


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def ekf_inputs(k: int, offset: int = 0):
    """x0 (n,), P0 (n, n), u, Q, R, (z_seq, j_seq), (z_loop, j_loop) of ``ekf_*/k``."""
    n = 3 + 3 * k
    rng = np.random.default_rng(SEED + offset)
    x0 = np.zeros(n)
    j = np.arange(k)
    x0[3::3] = j
    x0[4::3] = 0.3 * np.sin(0.2 * j)
    x0[5::3] = wrap(0.02 * j)
    x0[0:3] = (k + 0.1, 0.3 * np.sin(0.2 * k), wrap(0.02 * k))
    g = rng.standard_normal((n, n))
    p0 = 0.01 * g @ g.T / n + 1e-4 * np.eye(n)
    u = (1.0, 0.02)
    q = np.diag([0.05**2, 0.05**2, np.deg2rad(0.5) ** 2])
    r = np.diag([0.1**2, 0.1**2, np.deg2rad(0.5) ** 2])
    z_seq = h(x0, k - 1) + np.array([0.05, -0.02, 0.003])
    z_loop = h(x0, 0) + np.array([-0.08, 0.04, -0.004])
    return x0, p0, u, q, r, (z_seq, k - 1), (z_loop, 0)


def h(x: np.ndarray, j: int) -> np.ndarray:
    """frame_from_vehicle of frame j: [R(θ_j)ᵀ(p_c − p_j); wrap(θ_c − θ_j)]."""
    o = 3 + 3 * j
    c, s = np.cos(x[o + 2]), np.sin(x[o + 2])
    dx, dy = x[0] - x[o], x[1] - x[o + 1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap(x[2] - x[o + 2])])


def h_jacobian(x: np.ndarray, j: int) -> np.ndarray:
    """Dense 3×n Jacobian of h."""
    n = len(x)
    o = 3 + 3 * j
    c, s = np.cos(x[o + 2]), np.sin(x[o + 2])
    dx, dy = x[0] - x[o], x[1] - x[o + 1]
    hm = np.zeros((3, n))
    hm[:, 0:3] = [[c, s, 0], [-s, c, 0], [0, 0, 1]]
    hm[:, o : o + 3] = [[-c, -s, -s * dx + c * dy], [s, -c, -c * dx - s * dy], [0, 0, -1]]
    return hm


class DenseEkf:
    """The textbook dense EKF (n×n F, Q and H; standard covariance form)."""

    def __init__(self, x0, p0, q, r):
        self.x = x0.copy()
        self.p = p0.copy()
        self.q = q
        self.r = r

    def predict(self, u):
        v, om = u
        n = len(self.x)
        th = self.x[2]
        f = np.eye(n)
        f[0, 2] = -v * np.sin(th)
        f[1, 2] = v * np.cos(th)
        self.x[0] += v * np.cos(th)
        self.x[1] += v * np.sin(th)
        self.x[2] = wrap(th + om)
        qf = np.zeros((n, n))
        qf[:3, :3] = self.q
        self.p = f @ self.p @ f.T + qf

    def update(self, z, j):
        hm = h_jacobian(self.x, j)
        nu = z - h(self.x, j)
        nu[2] = wrap(nu[2])
        s = hm @ self.p @ hm.T + self.r
        k = self.p @ hm.T @ np.linalg.inv(s)
        self.x = self.x + k @ nu
        self.x[2::3] = wrap(self.x[2::3])
        self.p = self.p - k @ hm @ self.p
