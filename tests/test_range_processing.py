"""Range processing: against a naive DFT, calibration, Doppler-free combination of the two
ramps, DC/leakage removal, two-target resolution over every relative phase, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import k2pi
from _signal_synth import amplitude_lsb, synth_beats

CFG = k2pi.RadarConfig()
N = CFG.samples_per_ramp
KMH15 = 15 / 3.6


def naive_power_db(x, window, zpf, bins, complex_input=False):
    """10·log10(c·|Σ (x−mean)·w·e^{−j2πkn/M}|² + 1e-12), float64, by the definition."""
    n = x.shape[-1]
    m = n * zpf
    w = k2pi.Window(window).coefficients(n)
    y = (x - x.mean(axis=-1, keepdims=True)) * w
    k = np.asarray(bins)[:, None]
    e = np.exp(-2j * np.pi * k * np.arange(n)[None, :] / m)
    X = y @ e.T
    c = (1.0 if complex_input else 2.0) ** 2 / w.sum() ** 2
    return 10 * np.log10(c * np.abs(X) ** 2 + 1e-12)


@pytest.mark.parametrize(("window", "zpf"), [("hann", 1), ("blackman-harris", 2), ("kaiser:7", 4), ("rect", 3)])
def test_against_naive_dft(window, zpf):
    rng = np.random.default_rng(1)
    rp = k2pi.RangeProcessor(CFG, window=window, zero_pad_factor=zpf)
    bins = np.arange(rp.gate_lo, rp.gate_lo + rp.bins)
    np.testing.assert_allclose(rp.range_axis_m, bins * CFG.sample_rate_hz / (N * zpf) / CFG.beat_hz_per_m)
    x = rng.normal(100, 300, (4, N)).round().astype(np.int16)
    got = rp.process_ramps(x)
    want = naive_power_db(x.astype(np.float64), window, zpf, bins)
    np.testing.assert_allclose(got, want, atol=0.01)
    z = (rng.normal(0, 300, (3, N)) + 1j * rng.normal(0, 300, (3, N))).astype(np.complex64)
    got = rp.process_ramps(z)
    want = naive_power_db(z.astype(np.complex128), window, zpf, bins, complex_input=True)
    np.testing.assert_allclose(got, want, atol=0.01)
    # process_ramps_into writes the same values in place.
    out = np.empty((3, rp.bins), np.float32)
    rp.process_ramps_into(z, out)
    np.testing.assert_array_equal(out, got)


def test_revolution_without_velocity_averages_the_ramps():
    rng = np.random.default_rng(2)
    rp = k2pi.RangeProcessor(CFG)
    beats = rng.normal(0, 50, (360, 2, N)).astype(np.float32)
    img = rp.process(beats)
    assert img.shape == (360, rp.bins) and img.dtype == np.float32
    per_ramp = rp.process_ramps(beats.reshape(720, N)).reshape(360, 2, -1)
    want = 10 * np.log10(0.5 * (10 ** (per_ramp[:, 0] / 10) + 10 ** (per_ramp[:, 1] / 10)))
    np.testing.assert_allclose(img, want, atol=1e-3)
    assert np.array_equal(rp.process(beats.astype(np.int16)), rp.process(beats.astype(np.int16)))


def peak_range(spectrum_db, axis):
    """Gaussian-interpolated peak of a finely zero-padded spectrum."""
    k = int(np.argmax(spectrum_db))
    lo, c, hi = spectrum_db[k - 1 : k + 2] * np.log(10) / 10
    d = 0.5 * (lo - hi) / (lo - 2 * c + hi)
    return axis[k] + d * (axis[1] - axis[0])


def test_stationary_scatterer_unbiased_at_15_kmh():
    """At 15 km/h, one ramp alone is off by up to ≈0.67 m; the combination given the ego
    radial velocity puts a stationary scatterer at its range (within 2 cm)."""
    rng = np.random.default_rng(3)
    rp = k2pi.RangeProcessor(CFG, zero_pad_factor=16)
    theta = np.deg2rad(np.arange(0, 360, 10))
    v_s = -KMH15 * np.cos(theta)  # a stationary scatterer's radial velocity
    ranges = rng.uniform(5, 95, theta.size)
    targets = [[(r, v, 500.0, rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi))] for r, v in zip(ranges, v_s)]
    beats = synth_beats(CFG, targets, rng, noise_lsb=1.5)
    axis = rp.range_axis_m
    img = rp.process(beats, stationary_radial_velocity_mps=v_s)
    err = np.array([peak_range(img[a], axis) - ranges[a] for a in range(theta.size)])
    assert np.abs(err).max() < 0.02, err
    up = rp.process_ramps(np.ascontiguousarray(beats[:, 0]))
    err_up = np.array([peak_range(up[a], axis) - ranges[a] for a in range(theta.size)])
    bias = v_s * CFG.doppler_hz_per_mps / CFG.beat_hz_per_m
    np.testing.assert_allclose(err_up, bias, atol=0.02)
    assert np.abs(err_up).max() > 0.6


def test_dc_offset_and_leakage_removed():
    """A 2048 LSB offset and circulator leakage (at the config's leakage power, near zero
    beat frequency) leave a 20 m target's bins untouched; without mean removal they do not."""
    rng = np.random.default_rng(4)
    sigma = CFG.adc_noise_rms_lsb
    from _signal_synth import noise_power_w

    a_leak = sigma * np.sqrt(2 * 10 ** ((CFG.leakage_power_dbm - 30) / 10) / noise_power_w(CFG))
    amp = amplitude_lsb(CFG, 20.0)
    t = np.arange(N) / CFG.sample_rate_hz
    leak = a_leak * np.cos(2 * np.pi * 0.15 * CFG.beat_hz_per_m * t + 0.3)
    x = amp * np.cos(2 * np.pi * 20.0 * CFG.beat_hz_per_m * t) + rng.normal(0, sigma, N)
    clean = k2pi.RangeProcessor(CFG).process_ramps(x[None, :].astype(np.float32))
    dirty = (x + leak + 2048.0)[None, :].astype(np.float32)
    got = k2pi.RangeProcessor(CFG).process_ramps(dirty)
    k20 = int(np.argmin(np.abs(k2pi.RangeProcessor(CFG).range_axis_m - 20.0)))
    assert got[0, k20] == pytest.approx(clean[0, k20], abs=0.1)
    # On the unpadded grid a periodic window confines a pure offset to bins 0–1; with zero
    # padding and slowly decaying side lobes (rectangular) it spreads: mean removal is for that.
    offset_only = (x + 2048.3)[None, :].astype(np.float32)
    rect = k2pi.RangeProcessor(CFG, window="rect", zero_pad_factor=4).process_ramps(offset_only)
    rect_none = k2pi.RangeProcessor(CFG, window="rect", zero_pad_factor=4, dc_removal="none").process_ramps(offset_only)
    rect_clean = k2pi.RangeProcessor(CFG, window="rect", zero_pad_factor=4).process_ramps(x[None, :].astype(np.float32))
    np.testing.assert_allclose(rect, rect_clean, atol=0.05)
    assert (rect_none[0, :8] - rect_clean[0, :8]).max() > 10


def dip_db(spectrum_db, axis, r1, r2):
    """Depth of the valley between the two peaks (0 if they merged into one)."""
    mid = 0.5 * (r1 + r2)
    d = r2 - r1
    left = (axis >= r1 - d / 2) & (axis < mid)
    right = (axis >= mid) & (axis <= r2 + d / 2)
    il = np.flatnonzero(left)[np.argmax(spectrum_db[left])]
    ir = np.flatnonzero(right)[np.argmax(spectrum_db[right])]
    if ir - il < 2:
        return 0.0
    valley = spectrum_db[il : ir + 1].min()
    return float(min(spectrum_db[il], spectrum_db[ir]) - valley)


def worst_dip_db(window, separation_m, phases=16, offsets=4):
    """Worst dip over relative phases (and positions on the bin grid), noise-free, zpf 16."""
    rp = k2pi.RangeProcessor(CFG, window=window, zero_pad_factor=16)
    t = np.arange(N) / CFG.sample_rate_hz
    rows, cases = [], []
    for off in np.arange(offsets) / offsets:
        r1 = 40.0 + off * 0.9993
        r2 = r1 + separation_m
        for ph in np.arange(phases) * 2 * np.pi / phases:
            rows.append(np.cos(2 * np.pi * r1 * CFG.beat_hz_per_m * t) + np.cos(2 * np.pi * r2 * CFG.beat_hz_per_m * t + ph))
            cases.append((r1, r2))
    spec = rp.process_ramps((1000 * np.array(rows)).astype(np.float32))
    return min(dip_db(s, rp.range_axis_m, *c) for s, c in zip(spec, cases))


def test_resolution_hann_3m_rect_2m_whatever_the_phase():
    assert worst_dip_db("hann", 3.0) >= 3.0
    assert worst_dip_db("rect", 2.0) >= 3.0
    # And the measurement can fail: Hann does not resolve 1.5 m at every phase.
    assert worst_dip_db("hann", 1.5) < 3.0


def beats_of(shape, dtype):
    return np.zeros(shape, dtype)


@pytest.mark.parametrize(
    ("beats", "exc", "match"),
    [
        (np.zeros((4, 2, N), np.float64), TypeError, "beats must have dtype"),
        (np.zeros((4, 2, N), np.int32), TypeError, "beats must have dtype"),
        ([[0.0] * N] * 2, TypeError, "beats must be a numpy array"),
        (np.zeros((4, 3, N), np.float32), k2pi.InvalidInputError, r"beats: expected shape \(azimuths, 2, 512\)"),
        (np.zeros((4, 2, 256), np.int16), k2pi.InvalidInputError, "beats: expected shape"),
        (np.zeros((2, N), np.float32), k2pi.InvalidInputError, "beats: expected shape"),
        (np.zeros((0, 2, N), np.int16), k2pi.InvalidInputError, "beats is empty"),
        (np.zeros((4, 2, 2 * N), np.float32)[:, :, ::2], ValueError, "C-contiguous"),
    ],
)
def test_bad_beats(beats, exc, match):
    rp = k2pi.RangeProcessor(CFG)
    with pytest.raises(exc, match=match):
        rp.process(beats)
    with pytest.raises(exc, match=match):
        rp.detect(beats)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_samples_are_named(bad):
    rp = k2pi.RangeProcessor(CFG)
    x = np.zeros((3, 2, N), np.float32)
    x[1, 1, 7] = bad
    with pytest.raises(k2pi.InvalidInputError, match=f"beats: non-finite value at index {(1 * 2 + 1) * N + 7}"):
        rp.process(x)
    with pytest.raises(k2pi.InvalidInputError, match="beats: non-finite"):
        rp.detect(x)
    z = np.zeros((2, N), np.complex64)
    z[1, 3] = complex(0, bad)
    with pytest.raises(k2pi.InvalidInputError, match=f"index {N + 3}"):
        rp.process_ramps(z)


def test_bad_velocities_and_options():
    rp = k2pi.RangeProcessor(CFG)
    x = np.zeros((3, 2, N), np.int16)
    with pytest.raises(k2pi.InvalidInputError, match=r"stationary_radial_velocity_mps: expected shape \(3,\)"):
        rp.process(x, np.zeros(4))
    with pytest.raises(TypeError, match="stationary_radial_velocity_mps must be a float64"):
        rp.process(x, np.zeros(3, np.float32))
    with pytest.raises(k2pi.InvalidInputError, match="stationary_radial_velocity_mps: non-finite"):
        rp.process(x, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(k2pi.InvalidInputError, match="zero_pad_factor"):
        k2pi.RangeProcessor(CFG, zero_pad_factor=0)
    with pytest.raises(k2pi.InvalidInputError, match="dc_removal"):
        k2pi.RangeProcessor(CFG, dc_removal="median")
    with pytest.raises(TypeError, match="config must be a k2pi.RadarConfig"):
        k2pi.RangeProcessor({"samples_per_ramp": 512})
    with pytest.raises(k2pi.InvalidInputError, match="out: expected shape"):
        rp.process_ramps_into(np.zeros((2, N), np.float32), np.zeros((2, 5), np.float32))
    with pytest.raises(TypeError, match="out must be a float32"):
        rp.process_ramps_into(np.zeros((2, N), np.float32), np.zeros((2, rp.bins)))
