"""Peer comparison: the whole SLAM step of one revolution (WORKLOADS.md `pipeline N=1024,
1024², k=300`; issue 4 §5), the same step as `benches/slam_step.rs` on the same inputs.

Inputs: `park` seed 1 simulated with the WORKLOADS radar geometry at N = 1024 (fs = N kHz,
N/2 bins over 128 m, gate 3–100 m: 360 azimuths × 389 bins); revolutions 0..=11 simulated and
dead-reckoned once (k2pi.DeadReckoner); the stored landmark frame is the integrated image of
revolutions 5–7, the timed revolution is 11 with revolutions 9 and 10 as its previous scans.
Images 1024² × 0.2 m (±102.4 m), 4 m Gaussian high-pass; rotation search ±1° in 0.5° steps;
EKF with k = 300 frames (the WORKLOADS `ekf_step` state, in-place BLAS structured peer).

Stages (each timed alone, then the whole step):
1. range: both ramps, Hann, power, gate, dB (k2pi also removes the ego-Doppler per azimuth;
   the peer does not: it only makes the peer cheaper);
2. scan image: per-azimuth dead-reckoned poses, motion-compensated polar resampling, slant →
   ground range, polar → Cartesian (peer: numpy geometry + cv2.remap with per-call maps,
   then cv2.remap with precomputed maps — the best polar2cart peer);
3. integration of 3 scans: rigid warps of power and mask (peer: cv2.warpAffine), mean in
   linear power, normalised Gaussian high-pass (peer: cv2.GaussianBlur), floor;
4. matching with rotation against the stored frame (k2pi: `RotationSearch(downsample=4)`, as
   `benches/slam_step.rs`): peer A = 5 candidates × (cv2.warpAffine
   derotation + pyFFTW phase correlation with the cached reference spectrum), parabolic
   refinement over the angle; peer B = cv2 Fourier–Mellin (the `rotsearch` peer);
5. EKF predict + 2 updates, k = 300 (peer: `ekf.StructuredEkf(blas=True)`).

The "best peers" line sums the fastest peer of each stage. Single thread, medians, one run.

    python benches/peers/pipeline.py [--repeats 15] [--clock cpu]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(v, "1")

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _timing import median_ms, set_clock  # noqa: E402
from ekf import StructuredEkf  # noqa: E402
from phasecorr import _subpixel  # noqa: E402
from range_fft import workload_config  # noqa: E402
from rotsearch import cv2_fourier_mellin  # noqa: E402
from slam_inputs import ekf_inputs  # noqa: E402

W = 1024
CELL_M = 0.2
HIGHPASS_M = 4.0
TARGET_HEIGHT_M = 1.5
K = 300
STORED, TIMED = 7, 11


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    out[..., 1] = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    out[..., 2] = (a[..., 2] + b[..., 2] + np.pi) % (2 * np.pi) - np.pi
    return out


def inverse(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.empty_like(a)
    out[..., 0] = -c * a[..., 0] - s * a[..., 1]
    out[..., 1] = s * a[..., 0] - c * a[..., 1]
    out[..., 2] = (-a[..., 2] + np.pi) % (2 * np.pi) - np.pi
    return out


class Inputs:
    """The simulated revolutions, their dead reckoning and the geometry."""

    def __init__(self) -> None:
        import k2pi

        self.cfg = workload_config(1024)
        sim = k2pi.Simulator("park", seed=1, config=self.cfg)
        self.revs = [sim.next_revolution() for _ in range(TIMED + 1)]
        r0 = self.revs[0]
        yaw0 = math.pi / 2 - float(r0.compass["heading_rad"][0])
        self.dr = k2pi.DeadReckoner(float(r0.t_s[0]), (float(r0.true_pose[0][0]), float(r0.true_pose[0][1]), yaw0), np.eye(3) * 1e-4)
        for rev in self.revs:
            o, c = rev.odometer, rev.compass
            self.dr.push_streams(np.ascontiguousarray(o["t_s"]), np.ascontiguousarray(o["distance_m"]),
                                 np.ascontiguousarray(c["t_s"]), np.ascontiguousarray(c["heading_rad"]))
        self.rp = k2pi.RangeProcessor(self.cfg, "hann")
        self.range_m = np.ascontiguousarray(self.rp.range_axis_m, dtype=np.float64)
        self.mount = np.array([self.cfg.mount_x_m, self.cfg.mount_y_m, 0.0])
        self.dh = self.cfg.mount_height_m - TARGET_HEIGHT_M
        self.n_az = self.cfg.azimuths_per_revolution
        # A dense dead-reckoning table for the peers (np.interp inside the timed step).
        t0, t1 = self.dr.span_s
        self.tab_t = np.linspace(t0, t1, int((t1 - t0) * 200) + 2)
        self.tab_p = self.dr.poses_at(self.tab_t)[0]
        self.tab_p[:, 2] = np.unwrap(self.tab_p[:, 2])

    def t_end(self, k: int) -> float:
        return float(self.revs[k].t_s[-1])

    def speed(self, k: int) -> float:
        a = self.pose(self.t_end(k - 1))
        b = self.pose(self.t_end(k))
        return float(math.hypot(b[0] - a[0], b[1] - a[1]) / (self.t_end(k) - self.t_end(k - 1)))

    def poses(self, t: np.ndarray) -> np.ndarray:
        """Dead-reckoned poses, times clamped to the reckoner's span (as the pipeline does)."""
        s0, s1 = self.dr.span_s
        return self.dr.poses_at(np.ascontiguousarray(np.clip(t, s0, s1)))[0]

    def pose(self, t: float) -> np.ndarray:
        return self.poses(np.array([t]))[0]

    def table_poses(self, t: np.ndarray) -> np.ndarray:
        out = np.empty((len(t), 3))
        for i in range(3):
            out[:, i] = np.interp(t, self.tab_t, self.tab_p[:, i])
        return out


# ---- k2pi through its Python API ---------------------------------------------------------


class K2piStep:
    def __init__(self, inp: Inputs) -> None:
        import k2pi
        from k2pi._core import ImageStage

        self.inp = inp
        self.stage = ImageStage(inp.range_m, inp.n_az, W, CELL_M, gate_min_m=4.0, height_difference_m=inp.dh,
                                highpass_sigma_m=HIGHPASS_M, floor_db=0.0)
        # The same matcher as benches/slam_step.rs: coarse to fine (angle search on 4×4 block
        # averages, one full-resolution derotation + windowed phase correlation + joint Newton).
        self.search = k2pi.RotationSearch(
            W, W, mode="phase", window=True, min_psr=25.0, covariance_scale=10.0, refine_steps=2, downsample=4
        )
        x0, p0, _u, q, r, _zs, _zl = ekf_inputs(K)
        self.q, self.r = q, r
        self.ekf = k2pi.TrajectoryEkf.from_state(x0, p0)
        self.ekf.gate_mahalanobis2 = float("inf")
        self.scans: dict[int, object] = {}

    def range(self, k: int) -> np.ndarray:
        rev = self.inp.revs[k]
        v_r = np.ascontiguousarray(-self.inp.speed(k) * np.cos(rev.encoder_angle_rad))
        return self.inp.rp.process(rev.beats, v_r)

    def scan_image(self, k: int, power: np.ndarray) -> object:
        rev = self.inp.revs[k]
        az = np.ascontiguousarray(rev.encoder_angle_rad, dtype=np.float64)
        t_mid, t_rows = self.stage.row_times(np.ascontiguousarray(rev.t_s, dtype=np.float64), az)
        wfv = self.inp.poses(np.concatenate([[t_mid], t_rows]))
        wfr = compose(wfv, self.inp.mount[None, :])
        return self.stage.scan_image(az, power, wfr[0], np.ascontiguousarray(wfr[1:]))

    def integrate(self, k: int, scans: list) -> tuple[np.ndarray, float, np.ndarray]:
        end = self.inp.pose(self.inp.t_end(k))
        i_from_world = compose(np.array([0.0, 0.0, end[2]]), inverse(end))
        img, _valid = self.stage.integrate(scans, i_from_world)
        return img, float(end[2]), end

    def match(self, img: np.ndarray, rho: float):
        cands = [rho + (i - 2) * math.radians(0.5) for i in range(5)]
        return self.search.match(img, cands)

    def ekf_step(self) -> None:
        self.ekf.predict((1.0, 0.0, 0.02), self.q)
        zs = np.array(self.ekf.predicted_measurement(K - 1)) + [0.05, -0.02, 0.003]
        self.ekf.update_relative(K - 1, tuple(zs), self.r)
        zl = np.array(self.ekf.predicted_measurement(0)) + [-0.08, 0.04, -0.004]
        self.ekf.update_relative(0, tuple(zl), self.r)


# ---- the best Python peers ----------------------------------------------------------------


class PeerStep:
    def __init__(self, inp: Inputs) -> None:
        import cv2
        import pyfftw

        self.cv2 = cv2
        self.inp = inp
        cfg = inp.cfg
        n = cfg.samples_per_ramp
        self.lo, self.hi = inp.rp.gate_lo, inp.rp.gate_lo + inp.rp.bins
        self.cal_db = np.float32(inp.rp.calibration_db())  # k2pi's absolute power scale
        self.win = (0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)).astype(np.float32)
        self.fin = pyfftw.empty_aligned((2 * inp.n_az, n), dtype="float32")
        self.fout = pyfftw.empty_aligned((2 * inp.n_az, n // 2 + 1), dtype="complex64")
        self.fft = pyfftw.FFTW(self.fin, self.fout, axes=(1,), threads=1, flags=("FFTW_MEASURE",))
        # Polar → Cartesian maps (precomputed, the best polar2cart peer): image x = radar x.
        cc = (W - 1) / 2.0
        jj, ii = np.meshgrid(np.arange(W), np.arange(W))
        x, y = (jj - cc) * CELL_M, (cc - ii) * CELL_M
        r = np.hypot(x, y)
        self.step = 2 * np.pi / inp.n_az
        self.map_g = ((r - inp.range_m[0]) / (inp.range_m[1] - inp.range_m[0])).astype(np.float32)
        self.map_a = (np.mod(np.arctan2(y, x), 2 * np.pi) / self.step).astype(np.float32)
        self.outside = (r < 4.0) | (r > inp.range_m[-1])
        self.map_g[self.outside] = -10.0
        theta = np.arange(inp.n_az) * self.step
        self.px = inp.range_m[None, :] * np.cos(theta)[:, None]
        self.py = inp.range_m[None, :] * np.sin(theta)[:, None]
        self.hann2 = cv2.createHanningWindow((W, W), cv2.CV_32F)
        # pyFFTW phase correlation with a cached reference spectrum.
        self.src = pyfftw.empty_aligned((W, W), dtype="float32")
        self.spec = pyfftw.empty_aligned((W, W // 2 + 1), dtype="complex64")
        self.corr = pyfftw.empty_aligned((W, W), dtype="float32")
        self.fwd2 = pyfftw.FFTW(self.src, self.spec, axes=(0, 1), threads=1, flags=("FFTW_MEASURE",))
        self.inv2 = pyfftw.FFTW(self.spec, self.corr, axes=(0, 1), direction="FFTW_BACKWARD", threads=1, flags=("FFTW_MEASURE",))
        self.ref_conj: np.ndarray | None = None
        self.ref_img: np.ndarray | None = None
        x0, p0, _u, q, r_, _zs, _zl = ekf_inputs(K)
        self.ekf = StructuredEkf(x0, p0, q, r_, blas=True)

    def range(self, k: int) -> np.ndarray:
        rev = self.inp.revs[k]
        b = rev.beats.reshape(2 * self.inp.n_az, -1)
        np.multiply(b, self.win, out=self.fin)
        self.fft()
        s = self.fout[:, self.lo : self.hi]
        p = (s.real**2 + s.imag**2).reshape(self.inp.n_az, 2, -1).mean(axis=1)
        return (10 * np.log10(p + 1e-12) + self.cal_db).astype(np.float32)

    def scan_image(self, k: int, power: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cv2, inp = self.cv2, self.inp
        rev = inp.revs[k]
        n_az = inp.n_az
        rows = np.round(np.mod(rev.encoder_angle_rad, 2 * np.pi) / self.step).astype(np.int64) % n_az
        full = np.full((n_az + 1, power.shape[1]), np.nan, dtype=np.float32)
        full[rows] = power
        full[n_az] = full[0]  # azimuth wrap for remap
        t_rows = np.interp(np.arange(n_az), np.sort(rows), rev.t_s[np.argsort(rows)])
        t_mid = 0.5 * (rev.t_s[0] + rev.t_s[-1])
        wfr = compose(inp.table_poses(np.concatenate([[t_mid], t_rows])), inp.mount[None, :])
        kfr = inverse(compose(inverse(wfr[0])[None, :], wfr[1:]))
        c, s_ = np.cos(kfr[:, 2])[:, None], np.sin(kfr[:, 2])[:, None]
        qx = kfr[:, 0:1] + c * self.px - s_ * self.py
        qy = kfr[:, 1:2] + s_ * self.px + c * self.py
        rs = np.sqrt(qx * qx + qy * qy + inp.dh * inp.dh)
        ts = np.mod(np.arctan2(qy, qx), 2 * np.pi) / self.step
        gmap = ((rs - inp.range_m[0]) / (inp.range_m[1] - inp.range_m[0])).astype(np.float32)
        comp = cv2.remap(full, gmap, ts.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
        comp = np.concatenate([comp, comp[:1]])
        img = cv2.remap(comp, self.map_g, self.map_a, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
        valid = np.isfinite(img)
        lin = np.where(valid, np.power(10.0, np.where(valid, img, 0.0) / 10.0), 0.0).astype(np.float32)
        return lin, valid.astype(np.float32), wfr[0]

    def _warp(self, img: np.ndarray, b_from_a: np.ndarray) -> np.ndarray:
        cv2 = self.cv2
        a_from_b = inverse(b_from_a)
        cth, sth = math.cos(a_from_b[2]), math.sin(a_from_b[2])
        a2 = np.array([[cth, sth], [-sth, cth]])
        cc = np.array([(W - 1) / 2.0, (W - 1) / 2.0])
        b = cc + np.array([a_from_b[0], -a_from_b[1]]) / CELL_M - a2 @ cc
        m = np.hstack([a2, b[:, None]])
        return cv2.warpAffine(img, m, (W, W), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    def integrate(self, k: int, scans: list) -> tuple[np.ndarray, float, np.ndarray]:
        cv2 = self.cv2
        end = self.inp.table_poses(np.array([self.inp.t_end(k)]))[0]
        i_from_world = compose(np.array([0.0, 0.0, end[2]]), inverse(end))
        acc = cnt = None
        for lin, mask, wfr in scans:
            b_from_a = compose(i_from_world, wfr)
            a, m = self._warp(lin, b_from_a), self._warp(mask, b_from_a)
            acc = a if acc is None else acc + a
            cnt = m if cnt is None else cnt + m
        ok = cnt > 0.5
        with np.errstate(divide="ignore", invalid="ignore"):
            img = np.where(ok, 10.0 * np.log10(np.maximum(acc, 1e-30) / np.maximum(cnt, 1e-6)), np.nan).astype(np.float32)
        sig = HIGHPASS_M / CELL_M
        bf = cv2.GaussianBlur(np.where(ok, img, 0.0).astype(np.float32), (0, 0), sig)
        bw = cv2.GaussianBlur(ok.astype(np.float32), (0, 0), sig)
        img = np.where(ok, np.maximum(img - bf / np.maximum(bw, 1e-6), 0.0), np.nan).astype(np.float32)
        return img, float(end[2]), end

    def _prep(self, img: np.ndarray) -> np.ndarray:
        z = np.nan_to_num(img, nan=0.0)
        return (z - z.mean()) * self.hann2

    def set_reference(self, img: np.ndarray) -> None:
        self.ref_img = self._prep(img)
        self.src[:] = self.ref_img
        self.fwd2()
        self.ref_conj = np.conj(self.spec).copy()

    def match_bruteforce(self, img: np.ndarray, rho: float) -> tuple[float, float, float]:
        cv2 = self.cv2
        z = np.nan_to_num(img, nan=0.0)
        c = ((W - 1) / 2.0, (W - 1) / 2.0)
        cands = [rho + (i - 2) * math.radians(0.5) for i in range(5)]
        peaks = []
        for th in cands:
            # derotate by θ (k2pi convention: θ > 0 = clockwise on screen; cv2: counter-clockwise)
            rot = cv2.warpAffine(z, cv2.getRotationMatrix2D(c, math.degrees(th), 1.0), (W, W), flags=cv2.INTER_LINEAR)
            self.src[:] = (rot - rot.mean()) * self.hann2
            self.fwd2()
            np.multiply(self.spec, self.ref_conj, out=self.spec)
            np.divide(self.spec, np.abs(self.spec) + 1e-20, out=self.spec)
            self.inv2()
            peaks.append((float(self.corr.max()), _subpixel(self.corr)))
        vals = np.array([p[0] for p in peaks])
        i = int(np.argmax(vals))
        frac = 0.0
        if 0 < i < 4:
            d = vals[i - 1] - 2 * vals[i] + vals[i + 1]
            frac = 0.5 * (vals[i - 1] - vals[i + 1]) / d if d < 0 else 0.0
        dy, dx = peaks[i][1]
        return cands[i] + frac * math.radians(0.5), dy, dx

    def match_fourier_mellin(self, img: np.ndarray) -> tuple[float, float, float]:
        assert self.ref_img is not None
        return cv2_fourier_mellin(self.ref_img, self._prep(img))

    def ekf_step(self) -> None:
        x0, _p0, u, _q, _r, (zs, js), (zl, jl) = ekf_inputs(K) if not hasattr(self, "_z") else self._z
        self._z = (x0, None, u, None, None, (zs, js), (zl, jl))
        self.ekf.predict(u)
        self.ekf.update(zs, js)
        self.ekf.update(zl, jl)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall", help="wall time or thread CPU time")
    args = ap.parse_args()
    print(set_clock(args.clock))
    rep = args.repeats
    inp = Inputs()
    ks, ps = K2piStep(inp), PeerStep(inp)
    # Warm state: scans 5..7 → stored frame; scans 9, 10 = the previous scans of the timed revolution.
    k_scans = {k: ks.scan_image(k, ks.range(k)) for k in (5, 6, 7, 9, 10)}
    p_scans = {k: ps.scan_image(k, ps.range(k)) for k in (5, 6, 7, 9, 10)}
    k_ref, psi_j, end_j = ks.integrate(STORED, [k_scans[5], k_scans[6], k_scans[7]])
    ks.search.set_reference(k_ref)
    p_ref, _pj, _ej = ps.integrate(STORED, [p_scans[5], p_scans[6], p_scans[7]])
    ps.set_reference(p_ref)

    def rho(end: np.ndarray, psi_k: float) -> float:
        return float(psi_j + (end[2] - end_j[2]) - psi_k)

    # k2pi stages
    k_pow = ks.range(TIMED)
    t_k_range, _ = median_ms(lambda: ks.range(TIMED), rep)
    t_k_scan, k_cur = median_ms(lambda: ks.scan_image(TIMED, k_pow), rep)
    k_list = [k_scans[9], k_scans[10], k_cur]
    t_k_int, (k_img, k_psi, k_end) = median_ms(lambda: ks.integrate(TIMED, k_list), rep)
    t_k_match, k_m = median_ms(lambda: ks.match(k_img, rho(k_end, k_psi)), rep)
    t_k_ekf, _ = median_ms(ks.ekf_step, rep)

    def k_whole() -> None:
        p = ks.range(TIMED)
        s = ks.scan_image(TIMED, p)
        img, psi, end = ks.integrate(TIMED, [k_scans[9], k_scans[10], s])
        ks.match(img, rho(end, psi))
        ks.ekf_step()

    t_k_whole, _ = median_ms(k_whole, rep)
    # peers
    p_pow = ps.range(TIMED)
    t_p_range, _ = median_ms(lambda: ps.range(TIMED), rep)
    t_p_scan, p_cur = median_ms(lambda: ps.scan_image(TIMED, p_pow), rep)
    p_list = [p_scans[9], p_scans[10], p_cur]
    t_p_int, (p_img, p_psi, p_end) = median_ms(lambda: ps.integrate(TIMED, p_list), rep)
    t_p_bf, p_bf = median_ms(lambda: ps.match_bruteforce(p_img, rho(p_end, p_psi)), max(3, rep // 3))
    t_p_fm, p_fm = median_ms(lambda: ps.match_fourier_mellin(p_img), max(3, rep // 3))
    t_p_ekf, _ = median_ms(ps.ekf_step, rep)
    best_match = min(t_p_bf, t_p_fm)

    def p_whole() -> None:
        p = ps.range(TIMED)
        s = ps.scan_image(TIMED, p)
        img, psi, end = ps.integrate(TIMED, [p_scans[9], p_scans[10], s])
        if t_p_bf <= t_p_fm:
            ps.match_bruteforce(img, rho(end, psi))
        else:
            ps.match_fourier_mellin(img)
        ps.ekf_step()

    t_p_whole, _ = median_ms(p_whole, max(3, rep // 3))

    # Checks: the scan images agree; both matches find the same shift (px) and rotation.
    k_lin = k_cur.linear_power()
    both = (k_lin > 0) & (p_cur[1] > 0.5)
    d_db = 10 * np.log10(k_lin[both]) - 10 * np.log10(p_cur[0][both])
    scan_err = float(np.median(np.abs(d_db)))
    km = (math.degrees(k_m.theta_rad), k_m.dy_px, k_m.dx_px)
    bf = (math.degrees(p_bf[0]), p_bf[1], p_bf[2])
    print(f"\npipeline N=1024, 1024² × {CELL_M} m, k={K}: park seed 1, revolution {TIMED} against the frame of revolution {STORED}")
    print(f"scan image k2pi vs peer: median |Δ| {scan_err:.3f} dB over {both.mean() * 100:.0f} % of the cells (peer: no Doppler correction, cv2 fixed-point weights)")
    print(f"match k2pi (θ°, dy, dx) = ({km[0]:.2f}, {km[1]:.2f}, {km[2]:.2f}) PSR {k_m.psr:.0f} accepted {k_m.accepted}; "
          f"peer brute force ({bf[0]:.2f}, {bf[1]:.2f}, {bf[2]:.2f}); cv2 Fourier–Mellin θ = {p_fm[0]:.2f}°")
    rows = [
        ("1 range, both ramps (N=1024)", t_k_range, t_p_range, "pyFFTW rfft + numpy dB (no Doppler)"),
        ("2 motion-compensated scan image", t_k_scan, t_p_scan, "numpy + cv2.remap ×2"),
        ("3 integrate 3 scans + high-pass", t_k_int, t_p_int, "cv2.warpAffine ×6 + cv2.GaussianBlur ×2"),
        ("4 match with rotation (5 candidates)", t_k_match, t_p_bf, "cv2.warpAffine + pyFFTW phase corr ×5 (k2pi: coarse to fine, f=4)"),
        ("4' (cv2 Fourier–Mellin)", float("nan"), t_p_fm, "cv2 Fourier–Mellin"),
        ("5 EKF predict + 2 updates (k=300)", t_k_ekf, t_p_ekf, "structured numpy EKF, in-place dgemm"),
    ]
    print(f"\n{'stage':<40} {'k2pi ms':>9} {'peer ms':>9} {'ratio':>7}  peer")
    for name, tk, tp, peer in rows:
        print(f"{name:<40} {tk:9.2f} {tp:9.2f} {tp / tk if tk == tk else float('nan'):7.2f}  {peer}")
    best_sum = t_p_range + t_p_scan + t_p_int + best_match + t_p_ekf
    k_sum = t_k_range + t_k_scan + t_k_int + t_k_match + t_k_ekf
    print(f"{'sum of stages':<40} {k_sum:9.2f} {best_sum:9.2f} {best_sum / k_sum:7.2f}  best peer per stage")
    print(f"{'whole step, one call':<40} {t_k_whole:9.2f} {t_p_whole:9.2f} {t_p_whole / t_k_whole:7.2f}  (k2pi: Python-level step over the Rust stages)")
    print(f"load average: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")


if __name__ == "__main__":
    main()
