"""Peer comparison: the trajectory EKF (WORKLOADS.md `ekf_predict/k`, `ekf_update/k`,
`ekf_step/k`, k ∈ {10, 100, 300}).

Inputs exactly as WORKLOADS.md defines them (`slam_inputs.ekf_inputs`,
`numpy.random.default_rng(20240611)`). Every implementation keeps its filter state across
calls (a live filter). Check: the first `ekf_step` from x0, P0 matches the dense textbook EKF
to a relative 1e-8 in x and P. Single thread (OMP/BLAS threads = 1), medians, one run.

    python benches/peers/ekf.py [--ks 10 100 300] [--repeats 20]
"""

from __future__ import annotations

import argparse
import os

for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(v, "1")

import numpy as np
from scipy.linalg.blas import dgemm

from _timing import median_ms, table
from slam_inputs import DenseEkf, ekf_inputs, h, wrap


class StructuredEkf:
    """O(n²) numpy EKF: the predict touches 3 rows and 3 columns, the update is a rank-3
    downdate P −= (P Hᵀ) S⁻¹ (P Hᵀ)ᵀ with P Hᵀ from the 6 columns involved."""

    def __init__(self, x0, p0, q, r, blas: bool = False):
        self.x = x0.copy()
        self.p = np.asfortranarray(p0.copy())
        self.q, self.r, self.blas = q, r, blas

    def predict(self, u):
        v, om = u
        th = self.x[2]
        f02, f12 = -v * np.sin(th), v * np.cos(th)
        p = self.p
        p[0, :] += f02 * p[2, :]
        p[1, :] += f12 * p[2, :]
        p[:, 0] += f02 * p[:, 2]
        p[:, 1] += f12 * p[:, 2]
        p[:3, :3] += self.q
        self.x[0] += v * np.cos(th)
        self.x[1] += v * np.sin(th)
        self.x[2] = wrap(th + om)

    def update(self, z, j):
        o = 3 + 3 * j
        x = self.x
        c, s = np.cos(x[o + 2]), np.sin(x[o + 2])
        dx, dy = x[0] - x[o], x[1] - x[o + 1]
        hc = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
        hj = np.array([[-c, -s, -s * dx + c * dy], [s, -c, -c * dx - s * dy], [0, 0, -1.0]])
        pht = self.p[:, 0:3] @ hc.T + self.p[:, o : o + 3] @ hj.T
        s_m = hc @ pht[0:3] + hj @ pht[o : o + 3] + self.r
        nu = z - h(x, j)
        nu[2] = wrap(nu[2])
        l_c = np.linalg.cholesky(s_m)
        w = np.linalg.solve(l_c, pht.T).T  # P Hᵀ L⁻ᵀ
        self.x = x + pht @ np.linalg.solve(s_m, nu)
        self.x[2::3] = wrap(self.x[2::3])
        if self.blas:
            dgemm(-1.0, w, w, beta=1.0, c=self.p, trans_b=True, overwrite_c=True)
        else:
            self.p -= w @ w.T


def filterpy_ekf(x0, p0, q, r):
    from filterpy.kalman import ExtendedKalmanFilter

    n = len(x0)

    class Ekf(ExtendedKalmanFilter):
        def predict_x(self, u=0):
            v, om = u
            th = self.x[2, 0]
            self.x[0, 0] += v * np.cos(th)
            self.x[1, 0] += v * np.sin(th)
            self.x[2, 0] = wrap(th + om)

    f = Ekf(dim_x=n, dim_z=3)
    f.x = x0.reshape(-1, 1).copy()
    f.P = p0.copy()
    qf = np.zeros((n, n))
    qf[:3, :3] = q
    f.Q = qf
    f.R = r.copy()

    def predict(u):
        th = f.x[2, 0]
        fm = np.eye(n)
        fm[0, 2] = -u[0] * np.sin(th)
        fm[1, 2] = u[0] * np.cos(th)
        f.F = fm
        f.predict(u)

    def update(z, j):
        from slam_inputs import h_jacobian

        def residual(a, b):
            d = a - b
            d[2] = wrap(d[2])
            return d

        f.update(
            z.reshape(-1, 1),
            lambda xx: h_jacobian(xx.ravel(), j),
            lambda xx: h(xx.ravel(), j).reshape(-1, 1),
            residual=residual,
        )

    return f, predict, update


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ks", type=int, nargs="+", default=[10, 100, 300])
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    import k2pi

    for k in args.ks:
        x0, p0, u, q, r, (zs, js), (zl, jl) = ekf_inputs(k)
        ref = DenseEkf(x0, p0, q, r)
        ref.predict(u)
        ref.update(zs, js)
        ref.update(zl, jl)

        def rel_check(x, p) -> str:
            dx = x - ref.x
            dx[2::3] = wrap(dx[2::3])  # angles are equal modulo 2π (filterpy does not wrap)
            ex = np.max(np.abs(dx)) / np.max(np.abs(ref.x))
            ep = np.max(np.abs(p - ref.p)) / np.max(np.abs(ref.p))
            return f"{'ok' if max(ex, ep) <= 1e-8 else 'FAIL'} (rel x {ex:.1e}, P {ep:.1e})"

        def k2pi_filter():
            f = k2pi.TrajectoryEkf.from_state(x0, p0)
            f.gate_mahalanobis2 = float("inf")
            return f

        u3 = (u[0], 0.0, u[1])
        rows: dict[str, list[tuple[str, float, str]]] = {"predict": [], "update": [], "step": []}
        f = k2pi_filter()
        f.predict(u3, q)
        f.update_relative(js, zs, r)
        f.update_relative(jl, zl, r)
        chk = rel_check(f.state, f.covariance)
        reps = args.repeats
        f = k2pi_filter()
        rows["predict"].append(("k2pi TrajectoryEkf", median_ms(lambda: f.predict(u3, q), reps)[0], ""))
        f = k2pi_filter()
        rows["update"].append(("k2pi TrajectoryEkf", median_ms(lambda: f.update_relative(js, zs, r), reps)[0], ""))
        f = k2pi_filter()

        def k2pi_step():
            f.predict(u3, q)
            f.update_relative(js, zs, r)
            f.update_relative(jl, zl, r)

        rows["step"].append(("k2pi TrajectoryEkf", median_ms(k2pi_step, reps)[0], chk))

        for name, blas in (("structured numpy (rank-3 downdate)", False), ("structured numpy + in-place dgemm", True)):
            g = StructuredEkf(x0, p0, q, r, blas)
            g.predict(u)
            g.update(zs, js)
            g.update(zl, jl)
            chk = rel_check(g.x, g.p)
            g = StructuredEkf(x0, p0, q, r, blas)
            rows["predict"].append((name, median_ms(lambda: g.predict(u), reps)[0], ""))
            g = StructuredEkf(x0, p0, q, r, blas)
            rows["update"].append((name, median_ms(lambda: g.update(zs, js), reps)[0], ""))
            g = StructuredEkf(x0, p0, q, r, blas)
            rows["step"].append((name, median_ms(lambda: (g.predict(u), g.update(zs, js), g.update(zl, jl)), reps)[0], chk))

        slow_reps = max(3, reps // 5) if k <= 100 else 3
        d = DenseEkf(x0, p0, q, r)
        rows["predict"].append(("dense textbook numpy", median_ms(lambda: d.predict(u), slow_reps, 1)[0], ""))
        d = DenseEkf(x0, p0, q, r)
        rows["update"].append(("dense textbook numpy", median_ms(lambda: d.update(zs, js), slow_reps, 1)[0], ""))
        d = DenseEkf(x0, p0, q, r)
        rows["step"].append(("dense textbook numpy", median_ms(lambda: (d.predict(u), d.update(zs, js), d.update(zl, jl)), slow_reps, 1)[0], "reference"))

        fp, fpred, fupd = filterpy_ekf(x0, p0, q, r)
        fpred(u)
        fupd(zs, js)
        fupd(zl, jl)
        chk = rel_check(fp.x.ravel(), fp.P)
        fp, fpred, fupd = filterpy_ekf(x0, p0, q, r)
        ms = median_ms(lambda: (fpred(u), fupd(zs, js), fupd(zl, jl)), slow_reps, 1)[0]
        rows["step"].append(("filterpy ExtendedKalmanFilter (Joseph)", ms, chk))
        for kind in ("predict", "update", "step"):
            table(f"ekf_{kind}/k={k} (n = {3 + 3 * k})", rows[kind], rows[kind][0][1])


if __name__ == "__main__":
    main()
