"""Peer comparison: polar → Cartesian resampling (WORKLOADS.md `polar2cart/W=512,c=0.4` and
`polar2cart/W=1024,c=0.2`), plus the Oxford-sized scan (400 × 3768 → 1024²) for reference.

Inputs exactly as WORKLOADS.md defines them: the polar image is the reference output of
`range_fft/N=1024`, generated here in numpy from the synthetic ADC signal with
`numpy.random.default_rng(20240611 + 0)`. Azimuths in the workload are clockwise from north;
k2pi's plan takes CCW-from-east angles, so its rows are given as θ = π/2 − a·1° in a
north-up ("world") grid, which is the same cell layout as the workload's. Single thread,
medians of repeated calls, one run.

    python benches/peers/polar2cart.py [--repeats 30] [--clock cpu]

``--clock cpu`` times with the calling thread's CPU time (``time.thread_time``) instead of
wall time: on a shared, loaded machine wall time mostly measures the other jobs. Every
implementation here runs single-threaded on the calling thread (cv2 with setNumThreads(1),
k2pi releases the GIL but computes on the same thread), so the ratios stay comparable.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

SEED = 20240611


def range_fft_reference(n: int = 1024) -> np.ndarray:
    """`range_fft/N=1024` input and its float64 reference output, (360, 389) dB."""
    rng = np.random.default_rng(SEED + 0)
    k = 400
    r = rng.uniform(3.0, 100.0, k)
    az = rng.uniform(0.0, 360.0, k)
    amp = rng.uniform(20.0, 600.0, k)
    phase = rng.uniform(0.0, 2 * np.pi, k)
    rows = np.arange(360, dtype=np.float64)
    off = (rows[:, None] - az[None, :] + 180.0) % 360.0 - 180.0  # (360, k) degrees
    gain = np.exp(-0.5 * (off / 0.75) ** 2) * (np.abs(off) <= 2.0)
    t = np.arange(n, dtype=np.float64)
    # Bin spacing dr = 256/N m: a reflector at R sits at bin R·N/256, i.e. R/256 cycles/sample.
    tones = np.cos(2 * np.pi * (r[:, None] / 256.0) * t[None, :] + phase[:, None])  # (k, n)
    sig = (gain * amp[None, :]) @ tones + 2048.0 + rng.normal(0.0, 6.0, (360, n))
    adc = np.clip(np.round(sig), 0, 4095).astype(np.int16)
    x = adc.astype(np.float32)
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)
    spec = np.fft.rfft(x.astype(np.float64) * w, axis=1)
    lo, hi = 12, 401
    return (10 * np.log10(np.abs(spec[:, lo:hi]) ** 2 + 1e-12)).astype(np.float32)


def geometry(w: int, c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a_f, g_f, inside) of every cell, float64, per WORKLOADS."""
    j, i = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(w, dtype=np.float64))
    x = (j - (w - 1) / 2) * c
    y = ((w - 1) / 2 - i) * c
    r = np.hypot(x, y)
    phi = np.degrees(np.arctan2(x, y)) % 360.0
    g_f = (r - 3.0) / 0.25
    return phi, g_f, (g_f >= 0) & (g_f <= 388)


def reference(polar: np.ndarray, w: int, c: float) -> np.ndarray:
    a_f, g_f, inside = geometry(w, c)
    p = polar.astype(np.float64)
    a0 = np.floor(a_f).astype(int) % 360
    a1 = (a0 + 1) % 360
    wa = a_f - np.floor(a_f)
    g0 = np.clip(np.floor(g_f).astype(int), 0, 387)
    wr = np.clip(g_f - g0, 0, 1)
    lo = p[a0, g0] * (1 - wr) + p[a0, g0 + 1] * wr
    hi = p[a1, g0] * (1 - wr) + p[a1, g0 + 1] * wr
    return np.where(inside, lo * (1 - wa) + hi * wa, 0.0)


def check(out: np.ndarray, ref: np.ndarray) -> str:
    err = np.abs(out.astype(np.float64) - ref)
    span = float(ref.max() - ref.min())
    mean, mx = float(err.mean()), float(err.max())
    verdict = "ok" if mean <= 0.02 and mx <= 0.03 * span else ("approx" if mean <= 0.5 else "FAIL")
    return f"{verdict} (mean {mean:.4f} dB, max {100 * mx / span:.2f}% of span)"


CLOCK = time.perf_counter


def timeit(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = CLOCK()
        fn()
        ts.append(CLOCK() - t0)
    return float(np.median(ts)) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall", help="wall time or thread CPU time")
    args = ap.parse_args()
    global CLOCK
    CLOCK = time.thread_time if args.clock == "cpu" else time.perf_counter
    print(f"clock: {'thread CPU time' if args.clock == 'cpu' else 'wall time'}; load average {os.getloadavg()}")
    import cv2

    cv2.setNumThreads(1)
    from k2pi import CartesianPlan

    polar = np.ascontiguousarray(range_fft_reference())
    rows = []
    for w, c in [(512, 0.4), (1024, 0.2)]:
        name = f"polar2cart/W={w},c={c}"
        ref = reference(polar, w, c)
        # k2pi: plan built once (outside the timed call); apply into a preallocated image.
        theta = np.pi / 2 - np.radians(np.arange(360, dtype=np.float64))
        rng_m = 3.0 + 0.25 * np.arange(389, dtype=np.float64)
        plan = CartesianPlan(rng_m, theta, w, c, frame="world", fill=0.0)
        out = np.empty((w, w), np.float32)
        t_k2pi = timeit(lambda: plan.apply(polar, out=out), args.repeats)
        res_k2pi = check(plan.apply(polar), ref)

        # cv2.remap with precomputed float maps; the polar copied per call into a buffer with
        # the wrap row (row 360 = row 0) and a zero column (outside the gate maps there).
        a_f, g_f, inside = geometry(w, c)
        map_x = np.where(inside, g_f, 389.0).astype(np.float32)
        map_y = a_f.astype(np.float32)
        ext = np.zeros((361, 390), np.float32)
        dst = np.empty((w, w), np.float32)

        def cv2_pre() -> np.ndarray:
            ext[:360, :389] = polar
            ext[360, :389] = polar[0]
            return cv2.remap(ext, map_x, map_y, cv2.INTER_LINEAR, dst=dst, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

        t_cv2 = timeit(cv2_pre, args.repeats)
        res_cv2 = check(cv2_pre(), ref)

        # Maps per call, as the Oxford SDK's radar_polar_to_cartesian does (meshgrid, sqrt,
        # arctan2, then cv2.remap).
        def cv2_per_call() -> np.ndarray:
            coords = (np.arange(w, dtype=np.float32) - (w - 1) / 2) * c
            xx, yy = np.meshgrid(coords, -coords)
            rr = np.sqrt(xx * xx + yy * yy)
            ph = np.arctan2(xx, yy)
            ph = np.where(ph < 0, ph + 2 * np.pi, ph)
            mx = (rr - 3.0) / 0.25
            my = ph / np.radians(1.0)
            e = np.concatenate([polar, polar[:1]], axis=0)
            img = cv2.remap(e, mx.astype(np.float32), my.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            img[(mx < 0) | (mx > 388)] = 0
            return img

        t_pc = timeit(cv2_per_call, max(5, args.repeats // 3))
        res_pc = check(cv2_per_call(), ref)

        # scipy.ndimage.map_coordinates (order 1) with precomputed coordinates.
        from scipy import ndimage

        coords = np.stack([np.where(inside, a_f, 0.0), np.where(inside, g_f, 0.0)]).astype(np.float32)
        ext2 = np.concatenate([polar, polar[:1]], axis=0)

        def scipy_mc() -> np.ndarray:
            img = ndimage.map_coordinates(ext2, coords, order=1, mode="constant", cval=0.0, prefilter=False)
            img[~inside] = 0
            return img

        t_sc = timeit(scipy_mc, max(5, args.repeats // 3))
        res_sc = check(scipy_mc(), ref)
        for impl, t, res in [
            ("k2pi CartesianPlan.apply", t_k2pi, res_k2pi),
            ("cv2.remap, precomputed maps", t_cv2, res_cv2),
            ("cv2.remap, maps per call (Oxford SDK style)", t_pc, res_pc),
            ("scipy map_coordinates, precomputed", t_sc, res_sc),
        ]:
            rows.append((name, impl, t, t / t_k2pi, res))

    # Oxford-sized scan (400 clockwise azimuths × 3768 bins of 0.0438 m) → 1024² of 0.3 m.
    rng = np.random.default_rng(SEED + 1)
    ox = rng.uniform(0, 255, (400, 3768)).astype(np.float32)
    theta = -(13 + 14 * np.arange(400, dtype=np.float64)) * 2 * np.pi / 5600
    plan = CartesianPlan(0.0438 * np.arange(3768, dtype=np.float64), theta, 1024, 0.3)
    out = np.empty((1024, 1024), np.float32)
    t_ox = timeit(lambda: plan.apply(ox, out=out), args.repeats)
    rows.append(("oxford 400x3768 -> 1024^2, c=0.3", "k2pi CartesianPlan.apply", t_ox, 1.0, "n/c"))

    print(f"{'workload':34s} {'implementation':46s} {'median ms':>10s} {'÷ k2pi':>8s}  check")
    for name, impl, t, ratio, res in rows:
        print(f"{name:34s} {impl:46s} {t:10.3f} {ratio:8.2f}  {res}")


if __name__ == "__main__":
    main()
