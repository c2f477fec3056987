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
//! 3. Thermal noise, white Gaussian (polar method), kT0·F·(fs/2) referred to the antenna port; the gain
//!    staging maps it to `adc_noise_rms_lsb` LSB rms at the ADC, so a tone of received
//!    power P has the amplitude `adc_noise_rms_lsb·√(2P/N)` LSB in the pass band.
//! 4. ADC: rounding to the nearest code and clipping to the signed `adc_bits` range
//!    [−2^(b−1), 2^(b−1) − 1]; clipped samples are counted.
//!
//! Synthesis never evaluates a cosine per sample. With few echoes each tone is a phasor
//! recurrence, Re(Z_b·p_l) on blocks of 8 samples, p_l = e^{jωl} (f32 lanes,
//! vectorised), and the block phasor Z_{b+1} = Z_b·e^{j8ω} in f64, so the error does not
//! grow. With more than [`DIRECT_MAX_ECHOES`] echoes the tones are gridded
//! ([`crate::sim::grid`]) and each ramp costs one inverse FFT.

use super::grid::Gridder;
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
    /// Block phasors of the two tones being added (scratch, 4 × blocks).
    blocks: Vec<f32>,
    grid_up: Gridder,
    grid_down: Gridder,
}

/// Up to this many echoes an azimuth is synthesised tone by tone (exact phasor
/// recurrence); above, by Gaussian gridding and one inverse FFT per ramp ([`Gridder`],
/// ≈ −100 dB of the strongest echo), which costs ≈ 12 grid updates per echo instead of N.
pub const DIRECT_MAX_ECHOES: usize = 24;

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
            blocks: vec![0.0; 4 * n.div_ceil(8)],
            grid_up: Gridder::new(n),
            grid_down: Gridder::new(n),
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
    #[inline(always)]
    pub fn frontend_gain(&self, f_hz: f64) -> (f64, f64) {
        let (hr, hi) = self.frontend_response(f_hz);
        ((hr * hr + hi * hi).sqrt(), hi.atan2(hr))
    }

    /// Complex gain H(f) = (re, im) of the front-end filter at beat frequency `f_hz`.
    #[inline(always)]
    pub fn frontend_response(&self, f_hz: f64) -> (f64, f64) {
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
        (
            (num_re * den_re + num_im * den_im) / den2,
            (num_im * den_re - num_re * den_im) / den2,
        )
    }

    /// Samples per ramp.
    pub fn samples_per_ramp(&self) -> usize {
        self.n
    }

    /// Synthesises the two ramps of one azimuth into `out` (2·n int16: up then down);
    /// returns the number of clipped samples.
    pub fn synthesize(&mut self, echoes: &[Echo], rng: &mut Rng, out: &mut [i16]) -> usize {
        // Compiled for the CPU's widest instruction set (crate::simd); the same bits on every level.
        crate::simd::dispatch_inline(
            #[inline(always)]
            || self.synthesize_at_level(echoes, rng, out),
        )
    }

    #[inline(always)]
    fn synthesize_at_level(&mut self, echoes: &[Echo], rng: &mut Rng, out: &mut [i16]) -> usize {
        let n = self.n;
        self.acc.copy_from_slice(&self.leakage);
        let fs = self.fs_hz;
        let gridded = echoes.len() > DIRECT_MAX_ECHOES;
        if gridded {
            self.grid_up.clear();
            self.grid_down.clear();
        }
        for e in echoes {
            let f_r = self.beat_hz_per_m * e.range_m;
            let f_d = self.doppler_hz_per_mps * e.radial_velocity_mps;
            let f_up = f_r + f_d;
            let f_down = f_r - f_d;
            let geo_up = reduce(self.four_pi_f0_over_c * e.range_m) + e.phase_rad;
            let r_down = e.range_m + e.radial_velocity_mps * self.ramp_s;
            let geo_dn = -(reduce(self.four_pi_f0_over_c * r_down) + e.phase_rad);
            if gridded {
                // z = amp·e^{jφ}·H(f): no angle of H needed.
                let (hr, hi) = self.frontend_response(f_up);
                let (s_, c_) = geo_up.sin_cos();
                let (zr, zi) = (e.amp_lsb * (c_ * hr - s_ * hi), e.amp_lsb * (c_ * hi + s_ * hr));
                self.grid_up.add_complex(zr, zi, TAU * f_up / fs);
                let (hr, hi) = self.frontend_response(f_down);
                let (s_, c_) = geo_dn.sin_cos();
                let (zr, zi) = (e.amp_lsb * (c_ * hr - s_ * hi), e.amp_lsb * (c_ * hi + s_ * hr));
                self.grid_down.add_complex(zr, zi, TAU * f_down / fs);
            } else {
                let (g_up, ph_up) = self.frontend_gain(f_up);
                let (g_dn, ph_dn) = self.frontend_gain(f_down);
                let (up, down) = self.acc.split_at_mut(n);
                add_tone_pair(
                    [up, down],
                    [e.amp_lsb * g_up, e.amp_lsb * g_dn],
                    [f_up, f_down],
                    [geo_up + ph_up, geo_dn + ph_dn],
                    fs,
                    &mut self.blocks,
                );
            }
        }
        if gridded {
            let (up, down) = self.acc.split_at_mut(n);
            self.grid_up.finish_into(up);
            self.grid_down.finish_into(down);
        }
        let mut clipped = 0usize;
        let sigma = self.noise_rms_lsb;
        let mut spare: Option<f64> = None;
        for (o, &a) in out.iter_mut().zip(self.acc.iter()) {
            let z = match spare.take() {
                Some(z) => z,
                None => {
                    let (z0, z1) = polar_normals(rng);
                    spare = Some(z1);
                    z0
                }
            };
            let v = (a as f64 + sigma * z).round() as f32;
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

/// Two independent standard normal deviates (Marsaglia's polar method: no
/// trigonometric call, unlike Box–Muller).
#[inline(always)]
fn polar_normals(rng: &mut Rng) -> (f64, f64) {
    loop {
        let u = 2.0 * rng.uniform() - 1.0;
        let v = 2.0 * rng.uniform() - 1.0;
        let s = u * u + v * v;
        if s > 0.0 && s < 1.0 {
            let f = (-2.0 * s.ln() / s).sqrt();
            return (u * f, v * f);
        }
    }
}

/// x modulo 2π (in [0, 2π) up to rounding), cheaper than `rem_euclid`.
#[inline(always)]
fn reduce(x: f64) -> f64 {
    x - (x * (1.0 / TAU)).floor() * TAU
}

/// Lane phasors p_l = e^{jωl}, l = 0..8 (f32), and e^{j8ω} (f64), by recurrence in f64.
#[inline(always)]
fn lanes(w: f64) -> ([f32; 8], [f32; 8], f64, f64) {
    let (s1, c1) = w.sin_cos();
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
    (pr, pi, qr, qi)
}

/// Two tones at once (the up and the down ramp of one echo): [`add_tone`] for each,
/// with the two block-phasor recurrences interleaved (independent chains) into
/// `blocks`, then the lane loops free of any dependency.
#[inline(always)]
pub fn add_tone_pair(
    acc: [&mut [f32]; 2],
    amp: [f64; 2],
    f_hz: [f64; 2],
    phase_rad: [f64; 2],
    fs_hz: f64,
    blocks: &mut [f32],
) {
    let n = acc[0].len();
    let nb = n.div_ceil(8);
    if acc[1].len() != n || blocks.len() < 4 * nb {
        // Not the planned shape: fall back to the one-tone path.
        let [a0, a1] = acc;
        add_tone(a0, amp[0], f_hz[0], phase_rad[0], fs_hz);
        add_tone(a1, amp[1], f_hz[1], phase_rad[1], fs_hz);
        return;
    }
    let (pr0, pi0, c0, s0) = lanes(TAU * f_hz[0] / fs_hz);
    let (pr1, pi1, c1, s1) = lanes(TAU * f_hz[1] / fs_hz);
    let (sp0, cp0) = phase_rad[0].sin_cos();
    let (sp1, cp1) = phase_rad[1].sin_cos();
    let (mut zr0, mut zi0) = (amp[0] * cp0, amp[0] * sp0);
    let (mut zr1, mut zi1) = (amp[1] * cp1, amp[1] * sp1);
    let (b0, rest) = blocks.split_at_mut(2 * nb);
    let (b1, _) = rest.split_at_mut(2 * nb);
    for (q0, q1) in b0.chunks_exact_mut(2).zip(b1.chunks_exact_mut(2)) {
        q0[0] = zr0 as f32;
        q0[1] = zi0 as f32;
        q1[0] = zr1 as f32;
        q1[1] = zi1 as f32;
        let t0 = zr0 * c0 - zi0 * s0;
        zi0 = zr0 * s0 + zi0 * c0;
        zr0 = t0;
        let t1 = zr1 * c1 - zi1 * s1;
        zi1 = zr1 * s1 + zi1 * c1;
        zr1 = t1;
    }
    let [a0, a1] = acc;
    lane_loop(a0, b0, &pr0, &pi0);
    lane_loop(a1, b1, &pr1, &pi1);
}

/// acc[8b + l] += Re(Z_b·p_l) with Z_b = (blocks[2b], blocks[2b+1]).
#[inline(always)]
fn lane_loop(acc: &mut [f32], blocks: &[f32], pr: &[f32; 8], pi: &[f32; 8]) {
    let (full, rest) = acc.as_chunks_mut::<8>();
    let (zs, _) = blocks.as_chunks::<2>();
    for (blk, z) in full.iter_mut().zip(zs.iter()) {
        let (a, b) = (z[0], z[1]);
        for l in 0..8 {
            blk[l] += a * pr[l] - b * pi[l];
        }
    }
    if let Some(z) = zs.get(full.len()) {
        for (l, v) in rest.iter_mut().enumerate() {
            *v += z[0] * pr[l] - z[1] * pi[l];
        }
    }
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
    fn tone_pair_matches_direct_cosine() {
        for &n in &[512usize, 100, 13] {
            let mut a = vec![0f32; n];
            let mut b = vec![0f32; n];
            let mut blocks = vec![0f32; 4 * n.div_ceil(8)];
            let fs = 512e3;
            add_tone_pair([&mut a, &mut b], [1000.0, 20.0], [73_456.7, -812.5], [1.234, -3.0], fs, &mut blocks);
            for i in 0..n {
                let t = i as f64 / fs;
                let wa = 1000.0 * (TAU * 73_456.7 * t + 1.234).cos();
                let wb = 20.0 * (TAU * -812.5 * t - 3.0).cos();
                assert!((a[i] as f64 - wa).abs() < 2e-3 && (b[i] as f64 - wb).abs() < 1e-4, "n={n} i={i}");
            }
        }
    }

    /// `n` echoes at 1–110 m, ±5 m/s, random phase, amplitudes uniform in `amp_lsb`.
    fn random_echoes(rng: &mut Rng, n: usize, amp_lsb: (f64, f64)) -> Vec<Echo> {
        (0..n)
            .map(|_| Echo {
                amp_lsb: rng.uniform_range(amp_lsb.0, amp_lsb.1),
                range_m: rng.uniform_range(1.0, 110.0),
                radial_velocity_mps: rng.uniform_range(-5.0, 5.0),
                phase_rad: rng.uniform() * TAU,
            })
            .collect()
    }

    #[test]
    fn every_simd_level_gives_the_same_beats() {
        use crate::simd::{SimdLevel, with_max_level};
        let cfg = RadarConfig::k2pi();
        let fe = FrontendSpec { highpass_order: 2, highpass_corner_m: 80.0, leakage_range_m: 0.3 };
        let echoes = random_echoes(&mut Rng::new(9), 300, (0.5, 400.0));
        // Both paths: direct sums (few echoes) and Gaussian gridding (many), with noise and clipping.
        let run = |level: SimdLevel| {
            with_max_level(level, || {
                let mut s = BeatSynth::new(&cfg, &fe, 0.4).unwrap();
                let mut noise = Rng::new(1);
                let n = s.samples_per_ramp();
                let mut out = Vec::new();
                for k in [0usize, 3, DIRECT_MAX_ECHOES, 300] {
                    let mut beats = vec![0i16; 2 * n];
                    let clipped = s.synthesize(&echoes[..k], &mut noise, &mut beats);
                    out.push((beats, clipped));
                }
                out
            })
        };
        assert_eq!(run(SimdLevel::detected()), run(SimdLevel::Baseline), "level {}", SimdLevel::detected());
    }

    #[test]
    fn gridded_and_direct_paths_agree() {
        let cfg = RadarConfig { leakage_power_dbm: -300.0, adc_noise_rms_lsb: 0.01, ..RadarConfig::k2pi() };
        let fe = FrontendSpec { highpass_order: 2, highpass_corner_m: 80.0, leakage_range_m: 0.3 };
        let mut s = BeatSynth::new(&cfg, &fe, 0.0).unwrap();
        let echoes = random_echoes(&mut Rng::new(3), 100, (1.0, 20.0));
        // The gridded sum of all 100, against the direct sums of 4 groups of 25... of 24.
        let mut grid_out = vec![0i16; 1024];
        s.synthesize(&echoes, &mut Rng::new(1), &mut grid_out);
        let mut direct = vec![0f32; 1024];
        for chunk in echoes.chunks(20) {
            s.acc.fill(0.0);
            let mut tmp = vec![0i16; 1024];
            s.leakage.fill(0.0);
            s.noise_rms_lsb = 0.0;
            s.synthesize(chunk, &mut Rng::new(1), &mut tmp);
            for (d, &a) in direct.iter_mut().zip(s.acc.iter()) {
                *d += a;
            }
        }
        for (i, (&g, &d)) in grid_out.iter().zip(direct.iter()).enumerate() {
            assert!((g as f32 - d).abs() <= 1.0, "sample {i}: gridded {g} direct {d}");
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
