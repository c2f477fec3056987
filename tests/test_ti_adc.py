"""Real data: raw complex IQ beat captures of a TI 77 GHz mmWave radar (OpenRadar tutorial
assets; see the data folder's README). They go through the per-ramp complex path of
RangeProcessor and are checked against an independent numpy computation."""

from __future__ import annotations

import numpy as np
import pytest

import k2pi

C = 299_792_458.0
FS_HZ = 2.5e6
SLOPE_HZ_PER_S = 60e12  # 60 MHz/µs
RAMP_S = 62e-6  # ramp end time
SAMPLES = 128


def ti_config(range_min_m=0.1, range_max_m=6.0):
    # The convention of RadarConfig is (sweep bandwidth, ramp duration): slope = B / Tr.
    return k2pi.RadarConfig(
        carrier_frequency_hz=77.4201e9,
        sweep_bandwidth_hz=SLOPE_HZ_PER_S * RAMP_S,
        ramp_duration_s=RAMP_S,
        sample_rate_hz=FS_HZ,
        samples_per_ramp=SAMPLES,
        receiver="iq",
        range_min_m=range_min_m,
        range_max_m=range_max_m,
    )


def load_iq(path):
    """Complex values whose parts are unsigned 16-bit → signed int16 → complex64."""
    v = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, dtype=complex)
    wrap = lambda u: ((u.astype(np.int64) + 32768) % 65536) - 32768  # noqa: E731
    re, im = wrap(np.real(v)), wrap(np.imag(v))
    assert np.abs(re).max() < 32768 and np.abs(im).max() < 32768
    return (re + 1j * im).astype(np.complex64)


def numpy_range_db(z, lo, hi):
    """Mean removal, periodic Hann, complex FFT, power calibrated by (1/Σw)², in dB."""
    n = z.shape[-1]
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)
    z = z.astype(np.complex128)
    X = np.fft.fft((z - z.mean(axis=-1, keepdims=True)) * w, axis=-1)
    return 10 * np.log10(np.abs(X[..., lo:hi]) ** 2 / w.sum() ** 2 + 1e-12)


@pytest.fixture(scope="module")
def ti_dir(shared_data):
    d = shared_data / "openradar-ti-mmwave-adc"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    return d


@pytest.mark.parametrize("name", ["chirp.txt", "simple_frame_1.npy", "doppler_example_1.npy"])
def test_ti_range_profiles_match_numpy(ti_dir, name):
    z = load_iq(ti_dir / name)
    rows = z.reshape(-1, SAMPLES)
    cfg = ti_config()
    rp = k2pi.RangeProcessor(cfg)
    # Range axis: bin k ↔ k·fs/N Hz ↔ c·f/(2·slope) m, 0.0488 m per bin (the README's figure).
    assert rp.bin_m == pytest.approx(C / (2 * SLOPE_HZ_PER_S * SAMPLES / FS_HZ), rel=1e-9)
    assert rp.bin_m == pytest.approx(0.0488, abs=1e-4)
    got = rp.process_ramps(rows)
    want = numpy_range_db(rows, rp.gate_lo, rp.gate_lo + rp.bins)
    strong = want > want.max() - 60
    assert np.abs(got - want)[strong].max() < 0.05
    # Peaks: the local maxima more than 10 dB above each profile's median are the same bins.
    def peaks(p):
        loc = (p[:, 1:-1] > p[:, :-2]) & (p[:, 1:-1] >= p[:, 2:])
        loc &= p[:, 1:-1] > np.median(p, axis=1, keepdims=True) + 10
        return np.argwhere(loc)

    pk_got, pk_want = peaks(got), peaks(want)
    assert len(pk_want) > 0
    np.testing.assert_array_equal(pk_got, pk_want)


def test_ti_frame_shows_the_described_reflectors(ti_dir):
    """The tutorial describes a strong static reflector near range bin ~115 (of 128) and a
    moving object near bin ~40; the mean range profile of the frame has its main peaks there."""
    z = load_iq(ti_dir / "simple_frame_1.npy")
    cfg = ti_config(range_min_m=0.5)
    rp = k2pi.RangeProcessor(cfg)
    mean_db = 10 * np.log10((10 ** (rp.process_ramps(z) / 10)).mean(axis=0))
    bins = np.arange(rp.gate_lo, rp.gate_lo + rp.bins)
    top = bins[np.argsort(mean_db)[::-1][:12]]
    assert np.any(np.abs(top - 40) <= 3)
    assert np.any(np.abs(top - 110) <= 6)
    # And it is far above the noise floor (the README: peak/median ≈ 13 in amplitude ≥ 20 dB).
    assert mean_db.max() - np.median(mean_db) > 20


def test_ti_real_input_refused_beyond_nyquist(ti_dir):
    """An IQ configuration whose gate goes past fs/2 cannot take real samples: an error, not a
    silently aliased spectrum."""
    rp = k2pi.RangeProcessor(ti_config())
    with pytest.raises(k2pi.InvalidInputError, match="real samples cannot reach"):
        rp.process_ramps(np.zeros((2, SAMPLES), np.float32))
