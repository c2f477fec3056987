"""Beat signals synthesised in numpy straight from ``spec/radar-model.md`` (independent of
the simulator), and the radar-equation / noise model the signal-chain tests use.

Noise model (stated in docs/signal-processing.md): thermal noise kT0·F over the real
receiver's noise bandwidth fs/2 at the antenna port; the receiver gain is set so that this
noise reads ``adc_noise_rms_lsb`` rms at the ADC (``RadarConfig`` gain staging). A received
power Pr therefore gives a beat sinusoid of amplitude ``A = σ·sqrt(2·Pr/(kT0·F·fs/2))`` LSB
(its power A²/2 is Pr in the same LSB² units as the noise σ²).
"""

from __future__ import annotations

import math

import numpy as np

BOLTZMANN = 1.380649e-23
T0_K = 290.0


def received_power_w(cfg, range_m: float, rcs_m2: float = 1.0) -> float:
    """Radar equation, Pt·G²·λ²·σ / ((4π)³·R⁴)."""
    pt_w = 10 ** ((cfg.transmit_power_dbm - 30.0) / 10.0)
    g = 10 ** (cfg.antenna_gain_db / 10.0)
    lam = cfg.wavelength_m
    return pt_w * g * g * lam**2 * rcs_m2 / ((4 * math.pi) ** 3 * range_m**4)


def noise_power_w(cfg) -> float:
    """kT0·F·fs/2 (real receiver)."""
    return BOLTZMANN * T0_K * 10 ** (cfg.noise_figure_db / 10.0) * cfg.sample_rate_hz / 2.0


def amplitude_lsb(cfg, range_m: float, rcs_m2: float = 1.0) -> float:
    """Beat amplitude at the ADC (LSB) of a point target."""
    return cfg.adc_noise_rms_lsb * math.sqrt(2.0 * received_power_w(cfg, range_m, rcs_m2) / noise_power_w(cfg))


def snr_per_sample_db(cfg, range_m: float, rcs_m2: float = 1.0) -> float:
    return 10 * math.log10(received_power_w(cfg, range_m, rcs_m2) / noise_power_w(cfg))


def synth_beats(
    cfg,
    targets_per_azimuth,
    rng: np.random.Generator,
    noise_lsb: float | None = None,
    offset_lsb: float = 0.0,
    quantise: bool = True,
    samples: int | None = None,
):
    """(azimuths, 2, N) beats. ``targets_per_azimuth[a]`` is a list of
    (range_m, radial_velocity_mps, amplitude_lsb, phase_up_rad, phase_down_rad).
    f_up = f_R + f_D, f_down = f_R − f_D with f_R = 2·S·R/c, f_D = 2·v_r/λ."""
    n = samples or cfg.samples_per_ramp
    t = np.arange(n) / cfg.sample_rate_hz
    az = len(targets_per_azimuth)
    x = np.zeros((az, 2, n))
    for a, targets in enumerate(targets_per_azimuth):
        for r_m, v, amp, ph_u, ph_d in targets:
            f_r = r_m * cfg.beat_hz_per_m
            f_d = v * cfg.doppler_hz_per_mps
            x[a, 0] += amp * np.cos(2 * np.pi * (f_r + f_d) * t + ph_u)
            x[a, 1] += amp * np.cos(2 * np.pi * (f_r - f_d) * t + ph_d)
    sigma = cfg.adc_noise_rms_lsb if noise_lsb is None else noise_lsb
    if sigma > 0:
        x += rng.normal(0.0, sigma, x.shape)
    x += offset_lsb
    if quantise:
        full = 2 ** (cfg.adc_bits - 1)
        return np.clip(np.round(x), -full, full - 1).astype(np.int16)
    return x.astype(np.float32)
