"""Windows: measured side-lobe level and ENBW against textbook values (harris 1978),
coherent gain, calibration of the range power whatever the window, bad names."""

from __future__ import annotations

import math

import numpy as np
import pytest

import k2pi

N = 512

# name, peak side-lobe (dB), ENBW (bins), coherent gain; harris (1978) Table 1.
TEXTBOOK = [
    ("rect", -13.26, 1.00, 1.0, 0.1),
    ("hann", -31.47, 1.50, 0.5, 0.1),
    ("hamming", -42.68, 1.36, 0.54, 0.2),
    ("blackman", -58.11, 1.73, 0.42, 0.2),
    ("blackman-harris", -92.0, 2.00, 0.35875, 0.3),
    (f"kaiser:{2 * math.pi}", -46.0, 1.50, None, 0.8),
    (f"kaiser:{3 * math.pi}", -69.0, 1.80, None, 0.8),
]


@pytest.mark.parametrize(("name", "psl_db", "enbw", "cg", "tol_db"), TEXTBOOK)
def test_textbook_figures(name, psl_db, enbw, cg, tol_db):
    info = k2pi.window_info(name, N)
    assert info["peak_sidelobe_db"] == pytest.approx(psl_db, abs=tol_db)
    assert info["enbw_bins"] == pytest.approx(enbw, abs=0.01)
    if cg is not None:
        assert info["coherent_gain"] == pytest.approx(cg, abs=1e-9)


def test_measured_independently_in_numpy():
    """The side-lobe level measured here from the coefficients with numpy agrees."""
    for name, psl_db, *_ in TEXTBOOK:
        w = k2pi.Window(name).coefficients(N)
        mag = np.abs(np.fft.rfft(w, 64 * N))
        k = 1
        while mag[k + 1] <= mag[k]:
            k += 1
        psl = 20 * np.log10(mag[k:].max() / mag[0])
        assert psl == pytest.approx(psl_db, abs=0.8), name


def test_periodic_hann_is_the_documented_formula():
    w = k2pi.Window("hann").coefficients(16)
    n = np.arange(16)
    np.testing.assert_allclose(w, 0.5 - 0.5 * np.cos(2 * np.pi * n / 16), atol=1e-15)
    s = k2pi.Window("hann").symmetric(16)
    np.testing.assert_allclose(s, np.hanning(16), atol=1e-15)


@pytest.mark.parametrize("name", ["rect", "hann", "hamming", "blackman", "bh4", "kaiser:8.6"])
def test_power_calibration_independent_of_window(name):
    """An on-bin sine of amplitude A reads 20·log10(A) dB; noise reads 10·log10(4σ²·ENBW/N)."""
    cfg = k2pi.RadarConfig()
    rp = k2pi.RangeProcessor(cfg, window=name)
    n = cfg.samples_per_ramp
    k = 50
    x = (300.0 * np.cos(2 * np.pi * k * np.arange(n) / n + 0.7)).astype(np.float32)
    p = rp.process_ramps(x[None, :])
    assert p[0, k - rp.gate_lo] == pytest.approx(20 * np.log10(300.0), abs=0.01)
    rng = np.random.default_rng(5)
    sigma = 2.0
    noise = rng.normal(0, sigma, (2000, n)).astype(np.float32)
    mean_lin = (10 ** (rp.process_ramps(noise) / 10)).mean()
    enbw = k2pi.window_info(name, n)["enbw_bins"]
    assert 10 * np.log10(mean_lin) == pytest.approx(10 * np.log10(4 * sigma**2 * enbw / n), abs=0.1)


@pytest.mark.parametrize("bad", ["hannn", "kaiser", "kaiser:abc", "kaiser:-2", "kaiser:99", ""])
def test_bad_window_names(bad):
    with pytest.raises(k2pi.InvalidInputError, match="window|beta"):
        k2pi.Window(bad)
    with pytest.raises(k2pi.InvalidInputError, match="window|beta"):
        k2pi.RangeProcessor(k2pi.RadarConfig(), window=bad)


def test_bad_window_length():
    with pytest.raises(k2pi.InvalidInputError, match="n = 0"):
        k2pi.window_info("hann", 0)
