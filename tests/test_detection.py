"""Detection: CFAR + sub-bin refinement + ramp pairing. Accuracy at the SNR the radar
equation gives a 1 m² target at 100 m (noise model in _signal_synth / docs)."""

from __future__ import annotations

import numpy as np
import pytest

import k2pi
from _signal_synth import amplitude_lsb, snr_per_sample_db, synth_beats

CFG = k2pi.RadarConfig()
N = CFG.samples_per_ramp
KMH15 = 15 / 3.6
A100 = amplitude_lsb(CFG, 100.0, 1.0)  # ≈ 23.4 LSB: 20.8 dB per-sample SNR over σ = 1.5 LSB


def revolution(rng, ranges, v_target, v_s, offset_lsb=0.0):
    targets = [
        [(r, vs + vt, A100, rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi))]
        for r, vt, vs in zip(ranges, v_target, v_s)
    ]
    return synth_beats(CFG, targets, rng, offset_lsb=offset_lsb)


def one_per_azimuth(det, az):
    assert det.dtype.names == ("azimuth", "range_m", "radial_velocity_mps", "power_db")
    counts = np.bincount(det["azimuth"], minlength=az)
    assert (counts == 1).all(), f"azimuths without exactly one target: {np.flatnonzero(counts != 1)}"
    return det[np.argsort(det["azimuth"], kind="stable")]


@pytest.mark.parametrize("method", ["ca", "os"])
def test_range_within_2cm_and_velocity_within_0p1(method):
    """360 azimuths, one canonical target each, uniform in 3–100 m, at the 100 m SNR; the
    vehicle drives at 15 km/h (a stationary target's radial velocity is −v·cos θ); every
    other target also moves (±5 m/s). Quantised int16 with an ADC offset."""
    assert snr_per_sample_db(CFG, 100.0) == pytest.approx(20.85, abs=0.05)
    rng = np.random.default_rng(20240611)
    az = 360
    theta = np.deg2rad(np.arange(az))
    v_s = -KMH15 * np.cos(theta)
    ranges = rng.uniform(3.5, 99.5, az)
    v_own = np.where(np.arange(az) % 2 == 0, 0.0, rng.uniform(-5, 5, az))
    beats = revolution(rng, ranges, v_own, v_s, offset_lsb=17.0)
    rp = k2pi.RangeProcessor(CFG)
    det = one_per_azimuth(rp.detect(beats, stationary_radial_velocity_mps=v_s, method=method), az)
    err_r = det["range_m"] - ranges
    err_v = det["radial_velocity_mps"] - (v_s + v_own)
    assert np.abs(err_r).max() < 0.02, (err_r.mean(), err_r.std(), np.abs(err_r).max())
    assert np.abs(err_v).max() < 0.1, (err_v.mean(), err_v.std(), np.abs(err_v).max())
    # The estimator is unbiased: the mean error is well inside its standard error.
    assert abs(err_r.mean()) < 4 * err_r.std() / np.sqrt(az) + 1e-4
    # Power: the peak reads 20·log10(A) (no scalloping loss), within the noise.
    assert np.median(det["power_db"]) == pytest.approx(20 * np.log10(A100), abs=0.3)


def test_two_targets_on_one_azimuth_are_paired_correctly():
    rng = np.random.default_rng(8)
    v_s = np.array([-KMH15])
    targets = [[(30.2, v_s[0], 200.0, 0.1, 1.0), (34.7, v_s[0] + 3.0, 120.0, 2.0, 0.5), (71.05, v_s[0], 80.0, 1.0, 4.0)]]
    beats = synth_beats(CFG, targets, rng)
    rp = k2pi.RangeProcessor(CFG)
    # Ordered statistic: a strong neighbour 4.5 bins away inside the training cells masks the
    # weaker target for cell averaging (the classic CA weakness), not for OS.
    assert rp.detect(beats, v_s, method="ca").size == 2
    det = rp.detect(beats, v_s, method="os")
    det = det[np.argsort(det["range_m"])]
    np.testing.assert_allclose(det["range_m"], [30.2, 34.7, 71.05], atol=0.02)
    np.testing.assert_allclose(det["radial_velocity_mps"], [v_s[0], v_s[0] + 3.0, v_s[0]], atol=0.1)
    np.testing.assert_allclose(det["power_db"], 20 * np.log10([200.0, 120.0, 80.0]), atol=0.5)


def test_noise_only_gives_few_false_alarms():
    rng = np.random.default_rng(9)
    beats = synth_beats(CFG, [[] for _ in range(360)], rng)
    rp = k2pi.RangeProcessor(CFG)
    for method in ("ca", "os"):
        det = rp.detect(beats, method=method, pfa=1e-6)
        assert det.size <= 3, det
    # A 0 dB offset threshold must fire on noise: the detector really thresholds.
    assert rp.detect(beats, threshold_db=0.0).size > 100


def test_threshold_separates_weak_from_strong():
    rng = np.random.default_rng(10)
    targets = [[(50.0, 0.0, 300.0, 0.0, 0.0)], [(50.0, 0.0, 2.0, 0.0, 0.0)]]
    beats = synth_beats(CFG, targets, rng, quantise=False)
    det = k2pi.RangeProcessor(CFG).detect(beats, threshold_db=30.0)
    assert list(det["azimuth"]) == [0]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "go"}, "method must be 'ca' or 'os'"),
        ({"pfa": 0.0}, "pfa"),
        ({"pfa": 1.5}, "pfa"),
        ({"threshold_db": -3.0}, "threshold_db"),
        ({"training_cells": 0}, "training_cells"),
        ({"guard_cells": -1}, "guard_cells"),
        ({"method": "os", "os_rank": 0.0}, "os_rank"),
        ({"max_radial_velocity_mps": -1.0}, "max_radial_velocity_mps"),
    ],
)
def test_bad_detector_parameters(kwargs, match):
    rp = k2pi.RangeProcessor(CFG)
    with pytest.raises(k2pi.InvalidInputError, match=match):
        rp.detect(np.zeros((1, 2, N), np.int16), **kwargs)
