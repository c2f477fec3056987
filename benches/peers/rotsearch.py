"""Peer comparison: rotation + translation (WORKLOADS.md `rotsearch/W={512,1024}`).

Inputs exactly as WORKLOADS.md defines them (`slam_inputs.rotsearch_pair`,
`numpy.random.default_rng(20240611)`): B's points are c + R(θ)(p − c) + t with θ = 3.7°
(clockwise on screen), t = (dy, dx) = (4.4, −6.2) px; candidates −10…10° (21). Check:
|Δθ| ≤ 0.6°, |Δt| ≤ 1.5 px. Single thread, medians, one run.

    python benches/peers/rotsearch.py [--sizes 512 1024] [--repeats 7] [--clock cpu]

Extra k2pi rows: `RotationSearch(downsample=W/256)` over the 21 candidates (the angle search
on block averages, then one full-size derotation, windowed phase correlation and the joint
(θ, t) Newton step), and the pipeline's call (5 candidates ±1° around a prior 0.2° off,
refine_steps=2) at full size and with `downsample=W/256` (the matcher of
`benches/slam_step.rs` at 1024²).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from _timing import median_ms, set_clock, table
from slam_inputs import rotsearch_pair


def cv2_fourier_mellin(a: np.ndarray, b: np.ndarray):
    """Hann window, |FFT|, log-polar (360 angles × W/2 log radii), phase-correlate the first
    180 angle rows for θ, derotate B, phase-correlate for t (the WORKLOADS recipe)."""
    import cv2

    w = a.shape[0]
    win = cv2.createHanningWindow((w, w), cv2.CV_32F)
    c = ((w - 1) / 2.0, (w - 1) / 2.0)

    def logpolar_mag(img: np.ndarray) -> np.ndarray:
        f = np.fft.fftshift(np.abs(np.fft.fft2(img * win))).astype(np.float32)
        lp = cv2.warpPolar(f, (w // 2, 360), (w / 2, w / 2), w / 2, cv2.WARP_POLAR_LOG | cv2.INTER_LINEAR)
        return lp[:180].copy()

    (sx, sy), _ = cv2.phaseCorrelate(logpolar_mag(a), logpolar_mag(b))
    theta = sy * 360.0 / 360.0  # one row per degree
    if theta > 90:
        theta -= 180
    if theta < -90:
        theta += 180
    # derotate B by −θ (cv2 angle is counter-clockwise on screen; content moved clockwise by θ)
    m = cv2.getRotationMatrix2D(c, theta, 1.0)
    bd = cv2.warpAffine(b, m, (w, w), flags=cv2.INTER_LINEAR)
    (dx, dy), _ = cv2.phaseCorrelate(a, bd, win)
    th = np.deg2rad(theta)
    return theta, np.sin(th) * dx + np.cos(th) * dy, np.cos(th) * dx - np.sin(th) * dy


def cv2_bruteforce(a: np.ndarray, b: np.ndarray, cands_deg: np.ndarray):
    import cv2

    w = a.shape[0]
    win = cv2.createHanningWindow((w, w), cv2.CV_32F)
    c = ((w - 1) / 2.0, (w - 1) / 2.0)
    best = (-1.0, 0.0, 0.0, 0.0)
    for th in cands_deg:
        bd = cv2.warpAffine(b, cv2.getRotationMatrix2D(c, float(th), 1.0), (w, w), flags=cv2.INTER_LINEAR)
        (dx, dy), resp = cv2.phaseCorrelate(a, bd, win)
        if resp > best[0]:
            best = (resp, float(th), dx, dy)
    _, th, dx, dy = best
    t = np.deg2rad(th)
    return th, np.sin(t) * dx + np.cos(t) * dy, np.cos(t) * dx - np.sin(t) * dy


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall", help="wall time or thread CPU time")
    args = ap.parse_args()
    print(set_clock(args.clock))
    import cv2

    import k2pi

    cv2.setNumThreads(1)
    cands = np.arange(-10, 11, dtype=np.float64)
    for w in args.sizes:
        a, b, th, t = rotsearch_pair(w)

        def check(theta_deg: float, dy: float, dx: float) -> str:
            et, ed = abs(theta_deg - th), max(abs(dy - t[0]), abs(dx - t[1]))
            ok = et <= 0.6 and ed <= 1.5
            return f"{'ok' if ok else 'FAIL'} (Δθ {et:.3f}°, Δt {ed:.3f} px)"

        fm = k2pi.FourierMellin(w)
        fm.set_reference(a)
        k_ms, m = median_ms(lambda: fm.match(b, 0.0), args.repeats)
        rows = [("k2pi FourierMellin (cached ref)", k_ms, check(np.rad2deg(m.theta_rad), m.dy_px, m.dx_px))]
        rs = k2pi.RotationSearch(w, w)
        rs.set_reference(a)
        cr = list(np.deg2rad(cands))
        ms, m = median_ms(lambda: rs.match(b, cr), 1, 1)
        rows.append(("k2pi RotationSearch (21 cand. + refinement)", ms, check(np.rad2deg(m.theta_rad), m.dy_px, m.dx_px)))
        f = max(1, w // 256)
        rs = k2pi.RotationSearch(w, w, downsample=f)
        rs.set_reference(a)
        ms, m = median_ms(lambda: rs.match(b, cr), 3, 1)
        rows.append((f"k2pi RotationSearch downsample={f} + joint step (21 c.)", ms, check(np.rad2deg(m.theta_rad), m.dy_px, m.dx_px)))
        c5 = list(np.deg2rad(th - 0.2 + np.arange(-1.0, 1.01, 0.5)))
        for ds in sorted({1, f}):
            rs = k2pi.RotationSearch(w, w, downsample=ds, refine_steps=2)
            rs.set_reference(a)
            ms, m = median_ms(lambda: rs.match(b, c5), max(3, args.repeats // 2), 1)
            rows.append((f"k2pi RotationSearch 5 cand., downsample={ds}" + (" + joint" if ds > 1 else ""), ms, check(np.rad2deg(m.theta_rad), m.dy_px, m.dx_px)))
        ms, r = median_ms(lambda: cv2_fourier_mellin(a, b), args.repeats)
        rows.append(("cv2 Fourier–Mellin (warpPolar + phaseCorrelate)", ms, check(*r)))
        ms, r = median_ms(lambda: cv2_bruteforce(a, b, cands), 1, 1)
        rows.append(("cv2 brute force (21 × warpAffine + phaseCorrelate)", ms, check(*r)))
        table(f"rotsearch/W={w}  (truth θ={th}°, dy={t[0]}, dx={t[1]})", rows, k_ms)


if __name__ == "__main__":
    main()
