"""Peer comparison: translation by phase correlation (WORKLOADS.md `phasecorr/W={512,1024}`).

Inputs exactly as WORKLOADS.md defines them (`slam_inputs.phasecorr_pair`,
`numpy.random.default_rng(20240611)`): B(p) ≈ A(p − t), t = (dy, dx) = (9.35, −14.62) px.
All "cached" variants reuse A's spectrum (one forward + one inverse FFT per call). Single
thread, medians, one run.

    python benches/peers/phasecorr.py [--sizes 512 1024] [--repeats 15] [--clock cpu]

The k2pi rows: the full search (every shift, as the peers), and the windowed search
(`max_shift_px=64` around a prior 3 px off the truth: the fast path when the motion is
bounded; only those surface rows are inverse-transformed).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from _timing import median_ms, set_clock, table
from slam_inputs import phasecorr_pair


def _subpixel(surf: np.ndarray) -> tuple[float, float]:
    """argmax + 3-point parabolic fit per axis, wrapped to signed shifts."""
    h, w = surf.shape
    i = int(np.argmax(surf))
    py, px = divmod(i, w)

    def fit(m1: float, c0: float, p1: float) -> float:
        d = m1 - 2 * c0 + p1
        return 0.5 * (m1 - p1) / d if d < 0 else 0.0

    fy = fit(surf[(py - 1) % h, px], surf[py, px], surf[(py + 1) % h, px])
    fx = fit(surf[py, (px - 1) % w], surf[py, px], surf[py, (px + 1) % w])
    dy = py - h if py > h // 2 else py
    dx = px - w if px > w // 2 else px
    return dy + fy, dx + fx


def numpy_recipe(a: np.ndarray):
    fa = np.conj(np.fft.rfft2(a))

    def run(b: np.ndarray):
        x = fa * np.fft.rfft2(b)
        x /= np.abs(x) + 1e-20
        return _subpixel(np.fft.irfft2(x, s=b.shape))

    return run


def pyfftw_recipe(a: np.ndarray):
    import pyfftw

    h, w = a.shape
    src = pyfftw.empty_aligned((h, w), dtype="float32")
    spec = pyfftw.empty_aligned((h, w // 2 + 1), dtype="complex64")
    out = pyfftw.empty_aligned((h, w), dtype="float32")
    fwd = pyfftw.FFTW(src, spec, axes=(0, 1), threads=1, flags=("FFTW_MEASURE",))
    inv = pyfftw.FFTW(spec, out, axes=(0, 1), direction="FFTW_BACKWARD", threads=1, flags=("FFTW_MEASURE",))
    src[:] = a
    fwd()
    fa = np.conj(spec).copy()

    def run(b: np.ndarray):
        src[:] = b
        fwd()
        np.multiply(spec, fa, out=spec)
        np.divide(spec, np.abs(spec) + 1e-20, out=spec)
        inv()
        return _subpixel(out)

    return run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall", help="wall time or thread CPU time")
    args = ap.parse_args()
    print(set_clock(args.clock))
    import cv2

    import k2pi

    cv2.setNumThreads(1)
    for w in args.sizes:
        a, b, t = phasecorr_pair(w)

        def check(dy: float, dx: float, tol: float = 0.25) -> str:
            e = max(abs(dy - t[0]), abs(dx - t[1]))
            return f"{'ok' if e <= tol else 'FAIL'} (err {e:.3f} px)"

        corr = k2pi.Correlator(w, w)
        corr.set_reference(a)
        k_ms, m = median_ms(lambda: corr.match(b), args.repeats)
        rows = [("k2pi Correlator (phase, cached ref, Newton sub-cell)", k_ms, check(m.dy_px, m.dx_px))]
        prior = (round(t[0]) + 3.0, round(t[1]) + 3.0)
        ms, m = median_ms(lambda: corr.match(b, prior_shift_px=prior, max_shift_px=64), args.repeats)
        rows.append(("k2pi Correlator, windowed ±64 px", ms, check(m.dy_px, m.dx_px)))
        f = pyfftw_recipe(a)
        ms, (dy, dx) = median_ms(lambda: f(b), args.repeats)
        rows.append(("pyFFTW recipe, cached ref spectrum", ms, check(dy, dx)))
        f = numpy_recipe(a)
        ms, (dy, dx) = median_ms(lambda: f(b), max(3, args.repeats // 3))
        rows.append(("numpy.fft recipe, cached ref spectrum", ms, check(dy, dx)))
        win = cv2.createHanningWindow((w, w), cv2.CV_32F)
        ms, ((dx, dy), _) = median_ms(lambda: cv2.phaseCorrelate(a, b, win), args.repeats)
        rows.append(("cv2.phaseCorrelate (Hann window)", ms, check(dy, dx)))
        from skimage.registration import phase_cross_correlation

        ms, res = median_ms(lambda: phase_cross_correlation(a, b, upsample_factor=10, normalization="phase"), 3, 1)
        # skimage returns the shift that registers B to A: −t
        rows.append(("skimage phase_cross_correlation up=10", ms, check(-res[0][0], -res[0][1])))
        table(f"phasecorr/W={w}  (truth dy={t[0]}, dx={t[1]})", rows, k_ms)


if __name__ == "__main__":
    main()
