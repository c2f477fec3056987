"""Peer comparison: windowed range FFT, power in dB, range gate (WORKLOADS.md
`range_fft/N={512,1024,2048,4096}`), k2pi against numpy.fft, scipy.fft and pyFFTW in one run.

Inputs exactly as WORKLOADS.md defines them (`numpy.random.default_rng(20240611 + 0)`: 400
reflectors uniform in 3–100 m and azimuth, U(20, 600) LSB through a Gaussian beam σ = 0.75°
cut at ±2°, 2048 LSB offset, N(0, 6 LSB) noise, 12-bit ADC, float32 (360, N)); periodic Hann;
out = 10·log10(|X_k|² + 1e-12) for k in [lo, hi). Check: max |dB error| ≤ 0.05 dB over the
bins within 60 dB of the maximum, against float64 numpy.

k2pi's spectra are calibrated (dB re unit amplitude, see docs/signal-processing.md), i.e. the
workload's value plus the constant `RangeProcessor.calibration_db()`; the check subtracts it.
k2pi also removes each ramp's mean first (its default; with the periodic Hann window this
changes no gated bin). The k2pi call is `process_ramps_into` (no allocation; the GIL is
released). Single thread everywhere, medians of repeated calls.

    python benches/peers/range_fft.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

SEED = 20240611
GATES = {512: (6, 201), 1024: (12, 401), 2048: (24, 801), 4096: (48, 1601)}
C = 299_792_458.0


def workload_input(n: int) -> np.ndarray:
    rng = np.random.default_rng(SEED + 0)
    k = 400
    r = rng.uniform(3.0, 100.0, k)
    az = rng.uniform(0.0, 360.0, k)
    amp = rng.uniform(20.0, 600.0, k)
    phase = rng.uniform(0.0, 2 * np.pi, k)
    rows = np.arange(360, dtype=np.float64)
    off = (rows[:, None] - az[None, :] + 180.0) % 360.0 - 180.0
    gain = np.exp(-0.5 * (off / 0.75) ** 2) * (np.abs(off) <= 2.0)
    t = np.arange(n, dtype=np.float64)
    # dr = 256/N m: a reflector at R sits at bin R·N/256, i.e. R/256 cycles per sample.
    tones = np.cos(2 * np.pi * (r[:, None] / 256.0) * t[None, :] + phase[:, None])
    sig = (gain * amp[None, :]) @ tones + 2048.0 + rng.normal(0.0, 6.0, (360, n))
    adc = np.clip(np.round(sig), 0, 4095).astype(np.int16)
    return np.ascontiguousarray(adc.astype(np.float32))


def hann(n: int) -> np.ndarray:
    return (0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)).astype(np.float32)


def reference(x: np.ndarray, lo: int, hi: int) -> np.ndarray:
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(x.shape[1]) / x.shape[1])
    spec = np.fft.rfft(x.astype(np.float64) * w, axis=1)[:, lo:hi]
    return 10 * np.log10(np.abs(spec) ** 2 + 1e-12)


def check(out: np.ndarray, ref: np.ndarray) -> str:
    strong = ref > ref.max() - 60.0
    err = float(np.abs(out.astype(np.float64) - ref)[strong].max())
    return f"{'ok' if err <= 0.05 else 'FAIL'} (max {err:.4f} dB)"


def timeit(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1e3


def workload_config(n: int):
    """A RadarConfig with the workload's geometry: fs = N kHz (Tobs = 1 ms), N/2 bins over
    128 m (1000·N/256 Hz per metre), gate 3–100 m."""
    import k2pi

    hz_per_m = 1000.0 * n / 256.0
    return k2pi.RadarConfig(
        samples_per_ramp=n,
        sample_rate_hz=1000.0 * n,
        sweep_bandwidth_hz=hz_per_m * C / 2.0 * 1e-3,
        ramp_duration_s=1e-3,
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--sizes", type=int, nargs="*", default=[512, 1024, 2048, 4096])
    args = ap.parse_args()
    import pyfftw
    import scipy.fft

    import k2pi

    rows = []
    for n in args.sizes:
        lo, hi = GATES[n]
        name = f"range_fft/N={n}"
        x = workload_input(n)
        ref = reference(x, lo, hi)
        w = hann(n)

        rp = k2pi.RangeProcessor(workload_config(n), window="hann")
        assert (rp.gate_lo, rp.gate_lo + rp.bins) == (lo, hi), (rp.gate_lo, rp.bins)
        out = np.empty((360, rp.bins), np.float32)
        t_k = timeit(lambda: rp.process_ramps_into(x, out), args.repeats)
        rp.process_ramps_into(x, out)
        res_k = check(out - np.float32(rp.calibration_db()), ref)
        rows.append((name, "k2pi RangeProcessor.process_ramps_into", t_k, res_k))

        def numpy_peer() -> np.ndarray:
            s = np.fft.rfft(x * w, axis=1)[:, lo:hi]
            return 10 * np.log10(s.real**2 + s.imag**2 + 1e-12)

        rows.append((name, "numpy.fft.rfft + numpy dB", timeit(numpy_peer, args.repeats), check(numpy_peer(), ref)))

        def scipy_peer() -> np.ndarray:
            s = scipy.fft.rfft(x * w, axis=1, workers=1)[:, lo:hi]
            return 10 * np.log10(s.real**2 + s.imag**2 + 1e-12)

        rows.append((name, "scipy.fft.rfft (float32) + numpy dB", timeit(scipy_peer, args.repeats), check(scipy_peer(), ref)))

        a = pyfftw.empty_aligned((360, n), dtype="float32")
        fft = pyfftw.builders.rfft(a, axis=1, threads=1, planner_effort="FFTW_MEASURE", avoid_copy=True)
        p = np.empty((360, hi - lo), np.float32)
        q = np.empty((360, hi - lo), np.float32)

        def pyfftw_peer() -> np.ndarray:
            np.multiply(x, w, out=a)
            s = fft()[:, lo:hi]
            np.multiply(s.real, s.real, out=p)
            np.multiply(s.imag, s.imag, out=q)
            np.add(p, q, out=p)
            np.add(p, np.float32(1e-12), out=p)
            np.log10(p, out=p)
            np.multiply(p, np.float32(10.0), out=p)
            return p

        rows.append((name, "pyFFTW (MEASURE, in place) + numpy dB", timeit(pyfftw_peer, args.repeats), check(pyfftw_peer(), ref)))

    print(f"{'workload':18s} {'implementation':42s} {'median ms':>10s} {'÷ k2pi':>8s}  check")
    for name in dict.fromkeys(r[0] for r in rows):
        group = [r for r in rows if r[0] == name]
        t_k = group[0][2]
        best_peer = min(r[2] for r in group[1:])
        for _, impl, t, res in group:
            print(f"{name:18s} {impl:42s} {t:10.3f} {t / t_k:8.2f}  {res}")
        print(f"{name:18s} {'best peer / k2pi':42s} {'':10s} {best_peer / t_k:8.2f}")


if __name__ == "__main__":
    main()
