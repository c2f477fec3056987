//! Beat-signal synthesis of one azimuth (an up ramp then a down ramp), following
//! `spec/radar-model.md` "Beat signal of one ramp":
//!
//! ```text
//! s_up(t)   = Σ_i A_i·|H(f_up,i)|  ·cos(2π·f_up,i·t   + 4π·F0·R_i/c      + φ_i + ∠H(f_up,i))
//! s_down(t) = Σ_i A_i·|H(f_down,i)|·cos(2π·f_down,i·t − 4π·F0·R'_i/c    − φ_i + ∠H(f_down,i))
//!           + leakage + noise, then ADC
//! ```
//! with t = n/fs from the start of each ramp, f_up = f_R + f_D, f_down = f_R − f_D,
//! f_R = 2·S·R/c, f_D = 2·v_r/λ (v_r > 0 moving away), R'_i = R_i + v_r·Tr the range at
//! the start of the down ramp (the phase term of a falling sweep has the opposite sign,
//! which is what makes the Doppler appear as −f_D there). A_i is the amplitude (LSB) of
//! the echo before the front-end filter (see [`crate::sim::beam`] for the radar
//! equation and the antenna pattern).
//!
//! Receiver model, in signal order:
//! 1. Front-end filter H(f): a Butterworth high-pass of `highpass_order` (0 = none) with
//!    its corner at the beat frequency of `highpass_corner_m`: order 2 rises 40 dB per
//!    decade and so flattens the R⁻⁴ law below the corner (the usual "R² compensation"
//!    of FMCW front ends), which keeps near targets from clipping the ADC. Its gain is
//!    1 in the pass band; it is applied to each tone exactly (complex gain at the tone
//!    frequency).
//! 2. Leakage: one tone at the beat frequency of the leakage path (`leakage_range_m`,
//!    a few hundred hertz, inside the first FFT bin) whose power at the ADC is
//!    `leakage_power_dbm` referred to the antenna port through the pass-band gain (i.e.
//!    the residual the filter lets through), same phase on every ramp.
//! 3. Thermal noise, white Gaussian, kT0·F·(fs/2) referred to the antenna port; the gain
//!    staging maps it to `adc_noise_rms_lsb` LSB rms at the ADC, so a tone of received
//!    power P has the amplitude `adc_noise_rms_lsb·√(2P/N)` LSB in the pass band.
//! 4. ADC: rounding to the nearest code and clipping to the signed `adc_bits` range
//!    [−2^(b−1), 2^(b−1) − 1]; clipped samples are counted.
//!
//! Synthesis uses a phasor recurrence, not a cosine per sample: each tone is
//! Re(Z_b·p_l) on blocks of 8 samples, p_l = e^{jωl} (f32 lanes, vectorised), and
//! the block phasor Z_{b+1} = Z_b·e^{j8ω} in f64, so the error does not grow.

use super::scenario::FrontendSpec;
use crate::config::{RadarConfig, Receiver};
use crate::error::{K2piError, Result};
use crate::physics::{BOLTZMANN_J_PER_K, REFERENCE_TEMPERATURE_K, SPEED_OF_LIGHT_MPS, db_to_linear, dbm_to_w};
use crate::rng::Rng;
use std::f64::consts::{PI, TAU};

/// One echo as seen by one azimuth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Echo {
    /// Amplitude at the ADC before the front-end filter (LSB).
    pub amp_lsb: f64,
    /// Range from the antenna at the start of the up ramp (m).
    pub range_m: f64,
    /// Radial velocity, positive moving away (m/s).
    pub radial_velocity_mps: f64,
    /// Constant phase of the scatterer (rad).
    pub phase_rad: f64,
}

/// The synthesiser: plan once per configuration, then `synthesize` per azimuth
/// (allocates nothing).
#[derive(Debug, Clone)]
pub struct BeatSynth {
    n: usize,
    fs_hz: f64,
    ramp_s: f64,
    beat_hz_per_m: f64,
    doppler_hz_per_mps: f64,
    four_pi_f0_over_c: f64,
    hp_order: u32,
    hp_corner_hz: f64,
    /// Butterworth poles (re, im) of the normalised high-pass, `hp_order` of them.
    hp_poles: Vec<(f64, f64)>,
    lsb_per_sqrt_w: f64,
    noise_rms_lsb: f64,
    adc_min: f32,
    adc_max: f32,
    /// Leakage waveform of one ramp pair (2n), added to every azimuth.
    leakage: Vec<f32>,
    acc: Vec<f32>,
}

impl BeatSynth {
    /// Plans the synthesis for `config` and the front end `frontend`; `leak_phase_rad`
    /// is the (fixed) phase of the leakage tone.
    pub fn new(config: &RadarConfig, frontend: &FrontendSpec, leak_phase_rad: f64) -> Result<Self> {
        config.validate()?;
        if config.receiver != Receiver::Real {
            return Err(K2piError::invalid(
                "config.receiver",
                "the simulator models the K2Pi's real (homodyne) receiver only; use receiver = \"real\"",
            ));
        }
        let n = config.samples_per_ramp;
        let noise_w = BOLTZMANN_J_PER_K
            * REFERENCE_TEMPERATURE_K
            * db_to_linear(config.noise_figure_db)
            * (config.sample_rate_hz / 2.0);
        let lsb_per_sqrt_w = config.adc_noise_rms_lsb * (2.0 / noise_w).sqrt();
        let full = (1i64 << (config.adc_bits - 1)) as f32;
        let mut s = Self {
            n,
            fs_hz: config.sample_rate_hz,
            ramp_s: config.ramp_duration_s,
            beat_hz_per_m: config.beat_hz_per_m(),
            doppler_hz_per_mps: config.doppler_hz_per_mps(),
            four_pi_f0_over_c: 4.0 * PI * config.carrier_frequency_hz / SPEED_OF_LIGHT_MPS,
            hp_order: frontend.highpass_order,
            hp_corner_hz: frontend.highpass_corner_m * config.beat_hz_per_m(),
            hp_poles: (0..frontend.highpass_order)
                .map(|k| {
                    let n = frontend.highpass_order;
                    let theta = PI * (2 * k + n + 1) as f64 / (2 * n) as f64;
                    (theta.cos(), theta.sin())
                })
                .collect(),
            lsb_per_sqrt_w,
            noise_rms_lsb: config.adc_noise_rms_lsb,
            adc_min: -full,
            adc_max: full - 1.0,
            leakage: vec![0.0; 2 * n],
            acc: vec![0.0; 2 * n],
        };
        let leak_amp = lsb_per_sqrt_w * dbm_to_w(config.leakage_power_dbm).sqrt();
        let leak_f = frontend.leakage_range_m * s.beat_hz_per_m;
        let fs = s.fs_hz;
        let mut leak = vec![0.0f32; 2 * n];
        add_tone(&mut leak[..n], leak_amp, leak_f, leak_phase_rad, fs);
        add_tone(&mut leak[n..], leak_amp, leak_f, leak_phase_rad, fs);
        s.leakage = leak;
        Ok(s)
    }

    /// Amplitude (LSB) of a tone whose received power at the antenna port is 1 W, in
    /// the pass band: A = this·√P.
    pub fn lsb_per_sqrt_w(&self) -> f64 {
        self.lsb_per_sqrt_w
    }

    /// Complex gain of the front-end filter at beat frequency `f_hz` (negative
    /// frequencies give the conjugate): (|H|, ∠H).
    pub fn frontend_gain(&self, f_hz: f64) -> (f64, f64) {
        if self.hp_order == 0 {
            return (1.0, 0.0);
        }
        // H(s) = sⁿ / Π (s − p_k), s = j·f/fc, Butterworth poles on the left half circle.
        let w = f_hz / self.hp_corner_hz;
        let (mut num_re, mut num_im) = (1.0f64, 0.0f64);
        let (mut den_re, mut den_im) = (1.0f64, 0.0f64);
        for &(pr, pi) in &self.hp_poles {
            // numerator × s = j·w
            let a = -num_im * w;
            num_im = num_re * w;
            num_re = a;
            // denominator × (s − p_k) = (−pr) + j(w − pi)
            let (cr, ci) = (-pr, w - pi);
            let a = den_re * cr - den_im * ci;
            den_im = den_re * ci + den_im * cr;
            den_re = a;
        }
        let den2 = den_re * den_re + den_im * den_im;
        let hr = (num_re * den_re + num_im * den_im) / den2;
        let hi = (num_im * den_re - num_re * den_im) / den2;
        ((hr * hr + hi * hi).sqrt(), hi.atan2(hr))
    }

    /// Samples per ramp.
    pub fn samples_per_ramp(&self) -> usize {
        self.n
    }

    /// Synthesises the two ramps of one azimuth into `out` (2·n int16: up then down);
    /// returns the number of clipped samples.
    pub fn synthesize(&mut self, echoes: &[Echo], rng: &mut Rng, out: &mut [i16]) -> usize {
        let n = self.n;
        self.acc.copy_from_slice(&self.leakage);
        let fs = self.fs_hz;
        for e in echoes {
            let f_r = self.beat_hz_per_m * e.range_m;
            let f_d = self.doppler_hz_per_mps * e.radial_velocity_mps;
            let f_up = f_r + f_d;
            let f_down = f_r - f_d;
            let (g_up, ph_up) = self.frontend_gain(f_up);
            let (g_dn, ph_dn) = self.frontend_gain(f_down);
            let phase_up = reduce(self.four_pi_f0_over_c * e.range_m) + e.phase_rad + ph_up;
            let r_down = e.range_m + e.radial_velocity_mps * self.ramp_s;
            let phase_dn = -(reduce(self.four_pi_f0_over_c * r_down) + e.phase_rad) + ph_dn;
            let (up, down) = self.acc.split_at_mut(n);
            add_tone(up, e.amp_lsb * g_up, f_up, phase_up, fs);
            add_tone(down, e.amp_lsb * g_dn, f_down, phase_dn, fs);
        }
        let mut clipped = 0usize;
        let sigma = self.noise_rms_lsb;
        for (o, &a) in out.iter_mut().zip(self.acc.iter()) {
            let v = (a as f64 + sigma * rng.normal()).round() as f32;
            let q = if v < self.adc_min {
                clipped += 1;
                self.adc_min
            } else if v > self.adc_max {
                clipped += 1;
                self.adc_max
            } else {
                v
            };
            *o = q as i16;
        }
        clipped
    }
}

/// x modulo 2π (in [0, 2π) up to rounding), cheaper than `rem_euclid`.
#[inline]
fn reduce(x: f64) -> f64 {
    x - (x * (1.0 / TAU)).floor() * TAU
}

/// Adds amp·cos(2π·f·n/fs + phase) for n = 0..acc.len() to `acc` (phasor recurrence).
pub fn add_tone(acc: &mut [f32], amp: f64, f_hz: f64, phase_rad: f64, fs_hz: f64) {
    let w = TAU * f_hz / fs_hz;
    let (s1, c1) = w.sin_cos();
    // Lane phasors p_l = e^{jωl}, l = 0..8, by recurrence in f64; p_8 steps the blocks.
    let mut pr = [0f32; 8];
    let mut pi = [0f32; 8];
    let (mut qr, mut qi) = (1.0f64, 0.0f64);
    for l in 0..8 {
        pr[l] = qr as f32;
        pi[l] = qi as f32;
        let a = qr * c1 - qi * s1;
        qi = qr * s1 + qi * c1;
        qr = a;
    }
    let (c8, s8) = (qr, qi);
    let (sp, cp) = phase_rad.sin_cos();
    let (mut zr, mut zi) = (amp * cp, amp * sp);
    let (blocks, rest) = acc.as_chunks_mut::<8>();
    for blk in blocks.iter_mut() {
        let (a, b) = (zr as f32, zi as f32);
        for l in 0..8 {
            blk[l] += a * pr[l] - b * pi[l];
        }
        let t = zr * c8 - zi * s8;
        zi = zr * s8 + zi * c8;
        zr = t;
    }
    let (a, b) = (zr as f32, zi as f32);
    for (l, v) in rest.iter_mut().enumerate() {
        *v += a * pr[l] - b * pi[l];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tone_matches_direct_cosine() {
        for &n in &[512usize, 100, 13] {
            let mut acc = vec![0f32; n];
            let (f, ph, fs) = (73_456.7, 1.234, 512e3);
            add_tone(&mut acc, 1000.0, f, ph, fs);
            for (i, &v) in acc.iter().enumerate() {
                let want = 1000.0 * (TAU * f * i as f64 / fs + ph).cos();
                assert!((v as f64 - want).abs() < 2e-3, "n={n} i={i}: {v} vs {want}");
            }
        }
    }

    #[test]
    fn butterworth_gain() {
        let cfg = RadarConfig::k2pi();
        let fe = FrontendSpec { highpass_order: 2, highpass_corner_m: 40.0, leakage_range_m: 0.3 };
        let s = BeatSynth::new(&cfg, &fe, 0.0).unwrap();
        let fc = 40.0 * cfg.beat_hz_per_m();
        let (g, _) = s.frontend_gain(fc);
        assert!((g - 0.5f64.sqrt()).abs() < 1e-9, "{g}");
        let (g, _) = s.frontend_gain(fc / 10.0);
        assert!((20.0 * g.log10() + 40.0).abs() < 0.01, "{g}");
        let (g, _) = s.frontend_gain(fc * 100.0);
        assert!((g - 1.0).abs() < 1e-6);
        let (g1, p1) = s.frontend_gain(fc * 0.7);
        let (g2, p2) = s.frontend_gain(-fc * 0.7);
        assert!((g1 - g2).abs() < 1e-12 && (p1 + p2).abs() < 1e-12);
    }

    #[test]
    fn noise_is_calibrated() {
        let cfg = RadarConfig::k2pi();
        let fe = FrontendSpec { highpass_order: 0, highpass_corner_m: 40.0, leakage_range_m: 0.3 };
        let cfg = RadarConfig { leakage_power_dbm: -300.0, ..cfg };
        let mut s = BeatSynth::new(&cfg, &fe, 0.0).unwrap();
        let mut rng = Rng::new(9);
        let mut out = vec![0i16; 1024];
        let mut sum2 = 0.0;
        for _ in 0..50 {
            s.synthesize(&[], &mut rng, &mut out);
            sum2 += out.iter().map(|&v| (v as f64).powi(2)).sum::<f64>();
        }
        let rms = (sum2 / (50.0 * 1024.0)).sqrt();
        // Rounding adds 1/12 LSB² of variance.
        let want = (1.5f64.powi(2) + 1.0 / 12.0).sqrt();
        assert!((rms - want).abs() < 0.03, "{rms} vs {want}");
    }
}
