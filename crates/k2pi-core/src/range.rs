//! Range processing: beat samples → windowed FFT per ramp → calibrated power spectrum in
//! dB, gated to the configured range band (3–100 m by default).
//!
//! [`RangeProcessor`] is planned once from a [`RadarConfig`] (window coefficients, FFT
//! plans, gate); every call takes caller-owned output and a caller-owned
//! [`RangeScratch`], and allocates nothing.
//!
//! # Conventions
//! - Input layout: a revolution is `(azimuths, 2, samples)` row-major, ramp 0 = up,
//!   ramp 1 = down; the per-ramp API takes `(ramps, samples)`. Samples are `i16`, `f32`
//!   (real homodyne receiver) or complex `f32` (IQ receiver).
//! - FFT length `M = samples · zero_pad_factor`; bin `k` has the beat frequency
//!   `f_k = k·fs/M` and the range `r_k = f_k / (2·S/c)` (`S` = sweep slope). Real input
//!   uses the bins `0..=M/2`; complex input uses `0..M` as `0..fs` (an IQ mixer's beats are
//!   positive; this is TI's convention too). Zero padding refines the grid, not the
//!   resolution.
//! - Gate: the bins with `range_min_m ≤ r_k ≤ range_max_m` (both inclusive, with a 1e-9
//!   relative tolerance), `gate_lo..gate_hi`; [`RangeProcessor::range_axis_m`] is `r_k`
//!   of those bins.
//! - DC / leakage removal: with [`DcRemoval::Mean`] (default) the mean of each ramp is
//!   subtracted before windowing (this removes the ADC offset and the constant part of
//!   the circulator leakage); every bin below the gate (which holds the rest of the
//!   near-zero-frequency leakage) is dropped by the gate.
//! - Calibration ("dB re unit amplitude"): `power_db = 10·log10(c·|X_k|² + 1e-12)` with
//!   `X = FFT(w·x)` unnormalised and `c = (2/Σw)²` for real input, `(1/Σw)²` for complex
//!   input (`Σw = N·coherent gain`). So an on-bin real sinusoid `A·cos(2πf t + φ)` (or a
//!   complex exponential `A·e^{j2πft}`) reads `20·log10(A)` whatever the window; a
//!   full-scale 12-bit sine (A = 2047 LSB) reads 66.2 dB. White noise of variance σ² per
//!   sample reads, on average, `10·log10(4σ²·ENBW/N)` (real) or `10·log10(σ²·ENBW/N)`
//!   (complex). [`RangeProcessor::calibration_db`] is `10·log10(c)`.
//! - Both ramps: for a revolution, the stationary-scatterer radial velocity `v_s` of each
//!   azimuth (`−v·cos θ` for a forward speed v) gives the Doppler `f_D = 2·v_s/λ`; the up
//!   ramp is shifted by `−f_D` and the down ramp by `+f_D` (multiplication by a complex
//!   exponential before a complex FFT: an exact shift, not an interpolation), then the two
//!   linear power spectra are averaged. A stationary scatterer is then at its true range
//!   (`f_up = f_R + f_D`, `f_down = f_R − f_D`). Without velocities (or where `f_D = 0`)
//!   the two real FFT spectra are averaged unshifted.

use std::sync::Arc;

use realfft::{RealFftPlanner, RealToComplex};
use rustfft::num_complex::{Complex, Complex32};
use rustfft::{Fft, FftPlanner};

use crate::config::RadarConfig;
use crate::error::{K2piError, Result};
use crate::window::Window;

/// The additive floor inside the logarithm (calibrated units: −120 dB re unit amplitude).
pub const POWER_FLOOR: f32 = 1e-12;

/// How the DC / leakage component is removed before the FFT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DcRemoval {
    /// Nothing is subtracted (bins below the gate are still dropped).
    None,
    /// The mean of each ramp is subtracted before windowing.
    Mean,
}

impl DcRemoval {
    /// Parses "mean" or "none".
    pub fn parse(text: &str) -> Result<Self> {
        match text.trim().to_ascii_lowercase().as_str() {
            "mean" => Ok(Self::Mean),
            "none" => Ok(Self::None),
            other => Err(K2piError::invalid("dc_removal", format!("'{other}' is not one of: mean, none"))),
        }
    }
}

/// Options of a [`RangeProcessor`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeOptions {
    /// Window applied to each ramp.
    pub window: Window,
    /// FFT length = samples · this (1..=64).
    pub zero_pad_factor: usize,
    /// DC / leakage removal.
    pub dc_removal: DcRemoval,
}

impl Default for RangeOptions {
    fn default() -> Self {
        Self {
            window: Window::Hann,
            zero_pad_factor: 1,
            dc_removal: DcRemoval::Mean,
        }
    }
}

/// A borrowed block of beat samples (row-major; the shape is given beside it).
#[derive(Debug, Clone, Copy)]
pub enum Beats<'a> {
    /// Real int16 ADC samples.
    I16(&'a [i16]),
    /// Real float32 samples.
    F32(&'a [f32]),
    /// Complex IQ samples.
    C32(&'a [Complex32]),
}

impl<'a> Beats<'a> {
    /// Number of samples.
    pub fn len(&self) -> usize {
        match self {
            Beats::I16(x) => x.len(),
            Beats::F32(x) => x.len(),
            Beats::C32(x) => x.len(),
        }
    }
    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// True for IQ samples.
    pub fn is_complex(&self) -> bool {
        matches!(self, Beats::C32(_))
    }
    /// Samples `start..start+n`.
    fn slice(&self, start: usize, n: usize) -> Beats<'a> {
        match *self {
            Beats::I16(x) => Beats::I16(&x[start..start + n]),
            Beats::F32(x) => Beats::F32(&x[start..start + n]),
            Beats::C32(x) => Beats::C32(&x[start..start + n]),
        }
    }
}

/// Working memory of a [`RangeProcessor`] (made by [`RangeProcessor::make_scratch`]).
#[derive(Debug)]
pub struct RangeScratch {
    real_in: Vec<f32>,
    spec: Vec<Complex32>,
    cbuf: Vec<Complex32>,
    fft_scratch: Vec<Complex32>,
    /// `e^{2πi·f·n/fs}` for the samples `n` of a ramp: the frequency shift of the current azimuth.
    phasor: Vec<Complex32>,
    /// Windowed, de-meaned samples of the current ramp (for the detector's refinement).
    pub(crate) ywin: Vec<Complex32>,
    pub(crate) band: Vec<f32>,
}

/// The plan of the range FFT (see the module documentation for every convention).
pub struct RangeProcessor {
    config: RadarConfig,
    options: RangeOptions,
    n: usize,
    m: usize,
    window: Vec<f32>,
    window_sum: f64,
    r2c: Arc<dyn RealToComplex<f32>>,
    c2c: Arc<dyn Fft<f32>>,
    gate_lo: usize,
    gate_hi: usize,
    scale_real: f32,
    scale_complex: f32,
}

impl std::fmt::Debug for RangeProcessor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RangeProcessor")
            .field("options", &self.options)
            .field("samples", &self.n)
            .field("fft_len", &self.m)
            .field("gate", &(self.gate_lo..self.gate_hi))
            .finish()
    }
}

impl RangeProcessor {
    /// Plans the processing of `config`'s ramps.
    pub fn new(config: &RadarConfig, options: RangeOptions) -> Result<Self> {
        config.validate()?;
        if !(1..=64).contains(&options.zero_pad_factor) {
            return Err(K2piError::out_of_range(
                "zero_pad_factor",
                options.zero_pad_factor,
                "must be an integer in [1, 64]",
            ));
        }
        if let Window::Kaiser { beta } = options.window {
            Window::kaiser(beta)?;
        }
        let n = config.samples_per_ramp;
        let m = n * options.zero_pad_factor;
        let w64 = options.window.coefficients(n);
        let window_sum: f64 = w64.iter().sum();
        let window: Vec<f32> = w64.iter().map(|&v| v as f32).collect();
        let r2c = RealFftPlanner::<f32>::new().plan_fft_forward(m);
        let c2c = FftPlanner::<f32>::new().plan_fft_forward(m);
        let bins_per_m = config.beat_hz_per_m() * m as f64 / config.sample_rate_hz;
        let lo = (config.range_min_m * bins_per_m * (1.0 - 1e-9)).ceil() as usize;
        let hi = (config.range_max_m * bins_per_m * (1.0 + 1e-9)).floor() as usize + 1;
        let hi = hi.min(m);
        if lo >= hi {
            return Err(K2piError::invalid(
                "range gate",
                format!("no FFT bin in [{}, {}] m", config.range_min_m, config.range_max_m),
            ));
        }
        Ok(Self {
            config: config.clone(),
            options,
            n,
            m,
            window,
            window_sum,
            r2c,
            c2c,
            gate_lo: lo,
            gate_hi: hi,
            scale_real: (2.0 / window_sum).powi(2) as f32,
            scale_complex: (1.0 / window_sum).powi(2) as f32,
        })
    }

    /// Working memory for the calls of this plan.
    pub fn make_scratch(&self) -> RangeScratch {
        let s = self.r2c.get_scratch_len().max(self.c2c.get_inplace_scratch_len());
        RangeScratch {
            real_in: vec![0.0; self.m],
            spec: vec![Complex32::new(0.0, 0.0); self.m / 2 + 1],
            cbuf: vec![Complex32::new(0.0, 0.0); self.m],
            fft_scratch: vec![Complex32::new(0.0, 0.0); s],
            phasor: vec![Complex32::new(0.0, 0.0); self.n],
            ywin: vec![Complex32::new(0.0, 0.0); self.n],
            band: vec![0.0; self.m],
        }
    }

    /// The configuration this plan was made for.
    pub fn config(&self) -> &RadarConfig {
        &self.config
    }
    /// The options of this plan.
    pub fn options(&self) -> &RangeOptions {
        &self.options
    }
    /// Samples per ramp N.
    pub fn samples(&self) -> usize {
        self.n
    }
    /// FFT length M = N · zero_pad_factor.
    pub fn fft_len(&self) -> usize {
        self.m
    }
    /// First gated bin.
    pub fn gate_lo(&self) -> usize {
        self.gate_lo
    }
    /// One past the last gated bin.
    pub fn gate_hi(&self) -> usize {
        self.gate_hi
    }
    /// Number of gated bins (the width of every output row).
    pub fn bins(&self) -> usize {
        self.gate_hi - self.gate_lo
    }
    /// Frequency spacing of the FFT grid, fs/M (Hz).
    pub fn bin_hz(&self) -> f64 {
        self.config.sample_rate_hz / self.m as f64
    }
    /// Range spacing of the FFT grid (m).
    pub fn bin_m(&self) -> f64 {
        self.bin_hz() / self.config.beat_hz_per_m()
    }
    /// Range of each gated bin (m).
    pub fn range_axis_m(&self) -> Vec<f64> {
        (self.gate_lo..self.gate_hi).map(|k| k as f64 * self.bin_m()).collect()
    }
    /// `10·log10(c)`: what the calibration adds to `10·log10(|X|²)` (real or complex input).
    pub fn calibration_db(&self, complex: bool) -> f64 {
        let c = if complex { self.scale_complex } else { self.scale_real };
        10.0 * (c as f64).log10()
    }
    /// Σw of the window over the N samples.
    pub fn window_sum(&self) -> f64 {
        self.window_sum
    }
    /// The window coefficients (periodic, length N).
    pub fn window_coefficients(&self) -> &[f32] {
        &self.window
    }

    fn check_len(&self, what: &str, beats: &Beats<'_>, rows: usize, per_row: usize, shape: &str) -> Result<()> {
        if rows == 0 {
            return Err(K2piError::Empty { what: what.into() });
        }
        if beats.len() != rows * per_row {
            return Err(K2piError::shape(
                what,
                shape.to_string(),
                format!("{} samples", beats.len()),
            ));
        }
        if !beats.is_complex() && self.gate_hi > self.m / 2 + 1 {
            return Err(K2piError::invalid(
                what,
                format!(
                    "real samples cannot reach range_max_m = {} m (beyond fs/2); give complex IQ samples",
                    self.config.range_max_m
                ),
            ));
        }
        Ok(())
    }

    /// Range spectra of a revolution: `beats` is `(azimuths, 2, N)`, `out` is
    /// `(azimuths, bins)` power dB (see the module documentation). `stationary_radial_velocity_mps`
    /// (one per azimuth) removes the ego-Doppler before the two ramps are combined.
    pub fn process(
        &self,
        beats: Beats<'_>,
        azimuths: usize,
        stationary_radial_velocity_mps: Option<&[f64]>,
        out: &mut [f32],
        scratch: &mut RangeScratch,
    ) -> Result<()> {
        let n = self.n;
        self.check_len("beats", &beats, azimuths, 2 * n, &format!("(azimuths, 2, {n})"))?;
        self.check_out(out, azimuths)?;
        if let Some(v) = stationary_radial_velocity_mps {
            if v.len() != azimuths {
                return Err(K2piError::shape(
                    "stationary_radial_velocity_mps",
                    format!("({azimuths},)"),
                    format!("({},)", v.len()),
                ));
            }
            crate::error::check_finite_f64("stationary_radial_velocity_mps", v)?;
        }
        // The per-azimuth loop runs compiled for the CPU's widest level (crate::simd).
        crate::simd::dispatch_inline(#[inline(always)] || self.process_at_level(beats, azimuths, stationary_radial_velocity_mps, out, scratch))
    }

    /// Per-ramp spectra (any radar, e.g. a sawtooth): `beats` is `(ramps, N)`, `out` is
    /// `(ramps, bins)` power dB; no Doppler handling.
    pub fn process_ramps(&self, beats: Beats<'_>, ramps: usize, out: &mut [f32], scratch: &mut RangeScratch) -> Result<()> {
        let n = self.n;
        self.check_len("beats", &beats, ramps, n, &format!("(ramps, {n})"))?;
        self.check_out(out, ramps)?;
        crate::simd::dispatch_inline(#[inline(always)] || self.process_ramps_at_level(beats, ramps, out, scratch))
    }

    fn check_out(&self, out: &[f32], rows: usize) -> Result<()> {
        if out.len() != rows * self.bins() {
            return Err(K2piError::shape(
                "out",
                format!("({rows}, {})", self.bins()),
                format!("{} values", out.len()),
            ));
        }
        Ok(())
    }

    /// Calibrated linear power of one ramp at bins `lo..hi` into `scratch.band[..hi-lo]`
    /// (no frequency shift), keeping the windowed, de-meaned samples in `scratch.ywin` (for
    /// the detector's refinement). Errors (NonFinite with the index in the ramp) on NaN/inf.
    pub(crate) fn ramp_power(&self, x: Beats<'_>, lo: usize, hi: usize, s: &mut RangeScratch) -> Result<()> {
        let (in_cbuf, scale) = self.transform(x, Shift::None, true, s)?;
        let spec = if in_cbuf { &s.cbuf[..] } else { &s.spec[..] };
        let mut ok = true;
        for (o, c) in s.band[..hi - lo].iter_mut().zip(&spec[lo..hi]) {
            *o = (c.re * c.re + c.im * c.im) * scale;
            ok &= o.is_finite();
        }
        if !ok {
            return Err(locate_non_finite(&x, 0, self.n));
        }
        Ok(())
    }

    /// Windowed (de-meaned) FFT of one ramp, multiplied first by the phasor table
    /// `s.phasor` (or its conjugate) when `shift` says so: a frequency shift (real input then
    /// takes the complex FFT). Returns which buffer holds the spectrum and the calibration
    /// factor. With `keep_samples` the windowed samples are left in `s.ywin`.
    #[inline(always)]
    fn transform(&self, x: Beats<'_>, shift: Shift, keep_samples: bool, s: &mut RangeScratch) -> Result<(bool, f32)> {
        let n = self.n;
        let remove = self.options.dc_removal == DcRemoval::Mean;
        let w = &self.window[..];
        match x {
            Beats::I16(v) => {
                let mean = if remove { sum_i16(v) as f32 / n as f32 } else { 0.0 };
                window_real(v.iter().map(|&q| f32::from(q)), mean, w, &mut s.real_in[..n]);
            }
            Beats::F32(v) => {
                // A non-finite sample makes the mean (and every bin) non-finite: the callers
                // check the power and then locate the sample.
                let mean = if remove { sum_f32(v) / n as f32 } else { 0.0 };
                window_real(v.iter().copied(), mean, w, &mut s.real_in[..n]);
            }
            Beats::C32(v) => {
                let mut sum = Complex::<f64>::new(0.0, 0.0);
                for z in v {
                    sum.re += z.re as f64;
                    sum.im += z.im as f64;
                }
                let mean = if remove {
                    Complex32::new((sum.re / n as f64) as f32, (sum.im / n as f64) as f32)
                } else {
                    Complex32::new(0.0, 0.0)
                };
                for ((y, z), &wk) in s.ywin.iter_mut().zip(v).zip(w) {
                    *y = (*z - mean) * wk;
                }
            }
        }
        if !x.is_complex() && keep_samples {
            for (y, &r) in s.ywin.iter_mut().zip(&s.real_in[..n]) {
                *y = Complex32::new(r, 0.0);
            }
        }
        let scale = if x.is_complex() { self.scale_complex } else { self.scale_real };
        let (c, ph) = (&mut s.cbuf[..n], &s.phasor[..n]);
        match (shift, x.is_complex()) {
            (Shift::None, false) => {
                s.real_in[n..].fill(0.0);
                self.r2c
                    .process_with_scratch(&mut s.real_in, &mut s.spec, &mut s.fft_scratch)
                    .map_err(|e| K2piError::numerical("real FFT", e.to_string()))?;
                return Ok((false, scale));
            }
            (Shift::None, true) => c.copy_from_slice(&s.ywin[..n]),
            (Shift::Phasor { conjugate: false }, true) => c.iter_mut().zip(&s.ywin[..n]).zip(ph).for_each(|((c, y), p)| *c = *y * *p),
            (Shift::Phasor { conjugate: true }, true) => c.iter_mut().zip(&s.ywin[..n]).zip(ph).for_each(|((c, y), p)| *c = *y * p.conj()),
            // Real samples times a phasor: two products, not a complex multiplication.
            (Shift::Phasor { conjugate: false }, false) => c.iter_mut().zip(&s.real_in[..n]).zip(ph).for_each(|((c, &r), p)| *c = Complex32::new(r * p.re, r * p.im)),
            (Shift::Phasor { conjugate: true }, false) => c.iter_mut().zip(&s.real_in[..n]).zip(ph).for_each(|((c, &r), p)| *c = Complex32::new(r * p.re, -(r * p.im))),
        }
        s.cbuf[n..].fill(Complex32::new(0.0, 0.0));
        self.c2c.process_with_scratch(&mut s.cbuf, &mut s.fft_scratch);
        Ok((true, scale))
    }

    /// The fast single-ramp workload (WORKLOADS `range_fft`): real f32 rows → power dB of
    /// the gated bins, real FFT only, window and conversion fused. Same output as
    /// [`RangeProcessor::process_ramps`] with `Beats::F32`.
    pub fn process_ramps_f32(&self, x: &[f32], ramps: usize, out: &mut [f32], s: &mut RangeScratch) -> Result<()> {
        self.process_ramps(Beats::F32(x), ramps, out, s)
    }
}

/// The frequency shift of one ramp's samples before its FFT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Shift {
    /// None: a real input takes the real FFT.
    None,
    /// Multiply by `RangeScratch::phasor` (its conjugate: the opposite shift).
    Phasor { conjugate: bool },
}

impl RangeProcessor {
    /// The per-azimuth loop of [`RangeProcessor::process`] (inputs already checked),
    /// inlined into each level's version of the dispatch ([`crate::simd`]).
    #[inline(always)]
    fn process_at_level(
        &self,
        beats: Beats<'_>,
        azimuths: usize,
        stationary_radial_velocity_mps: Option<&[f64]>,
        out: &mut [f32],
        scratch: &mut RangeScratch,
    ) -> Result<()> {
        let (n, g) = (self.n, self.bins());
        let hz_per_mps = self.config.doppler_hz_per_mps();
        for a in 0..azimuths {
            let f_d = stationary_radial_velocity_mps.map_or(0.0, |v| v[a] * hz_per_mps);
            let row = &mut out[a * g..(a + 1) * g];
            // Up ramp: f_up = f_R + f_D → shift by −f_D; down ramp by +f_D, the conjugate
            // phasor: one table per azimuth serves both.
            if f_d != 0.0 {
                fill_phasor(-f_d / self.config.sample_rate_hz, &mut scratch.phasor[..n]);
            }
            for ramp in 0..2 {
                let x = beats.slice((2 * a + ramp) * n, n);
                let shift = if f_d == 0.0 { Shift::None } else { Shift::Phasor { conjugate: ramp == 1 } };
                let (in_cbuf, scale) = self.transform(x, shift, false, scratch)?;
                let spec = if in_cbuf { &scratch.cbuf[..] } else { &scratch.spec[..] };
                let spec = &spec[self.gate_lo..self.gate_hi];
                if ramp == 0 {
                    power_into(spec, 0.5 * scale, row);
                } else {
                    for (o, c) in row.iter_mut().zip(spec) {
                        *o += (c.re * c.re + c.im * c.im) * (0.5 * scale);
                    }
                }
            }
            check_power_finite(row).map_err(|_| locate_non_finite(&beats, 2 * a * n, 2 * n))?;
            to_db_in_place(row);
        }
        Ok(())
    }

    /// The per-ramp loop of [`RangeProcessor::process_ramps`] (inputs already checked).
    #[inline(always)]
    fn process_ramps_at_level(&self, beats: Beats<'_>, ramps: usize, out: &mut [f32], scratch: &mut RangeScratch) -> Result<()> {
        let (n, g) = (self.n, self.bins());
        for r in 0..ramps {
            let x = beats.slice(r * n, n);
            let (in_cbuf, scale) = self.transform(x, Shift::None, false, scratch)?;
            let spec = if in_cbuf { &scratch.cbuf[..] } else { &scratch.spec[..] };
            let row = &mut out[r * g..(r + 1) * g];
            let ok = power_db_into(&spec[self.gate_lo..self.gate_hi], scale, row);
            if !ok {
                return Err(locate_non_finite(&beats, r * n, n));
            }
        }
        Ok(())
    }
}

/// `out[n] = e^{2πi·cycles_per_sample·n}`. Blocks of [`PHASOR_BLOCK`] samples are the block's
/// first phasor times a fixed table of the block's steps, so the products are independent
/// (they pipeline and vectorise; a running product `ph *= step` is one long dependency
/// chain) and the chain is `n / PHASOR_BLOCK` long. In f64, then rounded to f32: the phase
/// error after 4096 samples is ≈ 1e-14 rad.
#[inline(always)]
fn fill_phasor(cycles_per_sample: f64, out: &mut [Complex32]) {
    let step = Complex::<f64>::from_polar(1.0, std::f64::consts::TAU * cycles_per_sample);
    let mut table = [Complex::<f64>::new(1.0, 0.0); PHASOR_BLOCK];
    for k in 1..PHASOR_BLOCK {
        table[k] = table[k - 1] * step;
    }
    let block_step = table[PHASOR_BLOCK - 1] * step;
    let mut base = Complex::<f64>::new(1.0, 0.0);
    for chunk in out.chunks_mut(PHASOR_BLOCK) {
        for (o, t) in chunk.iter_mut().zip(&table) {
            let z = base * t;
            *o = Complex32::new(z.re as f32, z.im as f32);
        }
        base *= block_step;
    }
}

/// Samples per block of [`fill_phasor`].
const PHASOR_BLOCK: usize = 16;

#[inline(always)]
fn window_real(x: impl Iterator<Item = f32>, mean: f32, w: &[f32], dst: &mut [f32]) {
    for ((d, v), &wk) in dst.iter_mut().zip(x).zip(w) {
        *d = (v - mean) * wk;
    }
}

#[inline(always)]
fn sum_i16(v: &[i16]) -> i64 {
    let mut acc = [0i32; 16];
    let mut chunks = v.chunks_exact(16);
    let mut total: i64 = 0;
    for (i, c) in chunks.by_ref().enumerate() {
        for (a, &q) in acc.iter_mut().zip(c) {
            *a += i32::from(q);
        }
        // 16 lanes of at most 2^15 each: flush well before i32 overflow.
        if i % 4096 == 4095 {
            total += acc.iter().map(|&a| a as i64).sum::<i64>();
            acc = [0; 16];
        }
    }
    total += acc.iter().map(|&a| a as i64).sum::<i64>();
    total + chunks.remainder().iter().map(|&q| q as i64).sum::<i64>()
}

#[inline(always)]
fn sum_f32(v: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let mut chunks = v.chunks_exact(16);
    for c in chunks.by_ref() {
        for (a, &q) in acc.iter_mut().zip(c) {
            *a += q;
        }
    }
    acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>()
}

/// The first non-finite sample of `beats[start..start+len]` as a `NonFinite` error.
fn locate_non_finite(beats: &Beats<'_>, start: usize, len: usize) -> K2piError {
    let index = match beats.slice(start, len) {
        Beats::F32(v) => v.iter().position(|q| !q.is_finite()),
        Beats::C32(v) => v.iter().position(|q| !(q.re.is_finite() && q.im.is_finite())),
        Beats::I16(_) => None,
    };
    match index {
        Some(i) => K2piError::NonFinite {
            what: "beats".into(),
            index: start + i,
        },
        // Finite input but a non-finite spectrum: samples so large that |X|² overflows f32.
        None => K2piError::invalid("beats", "samples too large: the power spectrum overflows float32"),
    }
}

/// Err(()) if any value is not finite.
#[inline(always)]
fn check_power_finite(x: &[f32]) -> std::result::Result<(), ()> {
    if x.iter().fold(true, |ok, v| ok & v.is_finite()) { Ok(()) } else { Err(()) }
}

/// Calibrated power in dB straight from the spectrum (fused); false if any power is not finite.
#[inline(always)]
fn power_db_into(spec: &[Complex32], scale: f32, out: &mut [f32]) -> bool {
    let mut ok = true;
    for (o, c) in out.iter_mut().zip(spec) {
        let p = (c.re * c.re + c.im * c.im) * scale;
        ok &= p.is_finite();
        *o = fast_db(p + POWER_FLOOR);
    }
    ok
}

#[inline(always)]
fn power_into(spec: &[Complex32], scale: f32, out: &mut [f32]) {
    for (o, c) in out.iter_mut().zip(spec) {
        *o = (c.re * c.re + c.im * c.im) * scale;
    }
}

/// `10·log10(p + POWER_FLOOR)` in place, with [`fast_db`].
#[inline(always)]
pub fn to_db_in_place(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = fast_db(*v + POWER_FLOOR);
    }
}

/// `10·log10(p)` for a positive normal `p`, to within 2e-4 dB: the exponent from the bits,
/// `log2(1 + u)` of the mantissa (u ∈ [0, 1)) from a degree-5 polynomial `u·q(u)` (least
/// squares on Chebyshev nodes, exact at u = 0). No division, no branch: it vectorizes.
#[inline(always)]
pub fn fast_db(p: f32) -> f32 {
    const DB_PER_LOG2: f32 = 3.010_3; // 10·log10(2) = 3.0102999566
    let bits = p.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let u = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000) - 1.0;
    let q = 1.442_615_7 + u * (-0.717_063_9 + u * (0.442_274_2 + u * (-0.227_712_6 + u * 0.059_945_59)));
    (e as f32 + u * q) * DB_PER_LOG2
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn naive_dft_power_db(x: &[f64], w: &[f64], m: usize, bins: std::ops::Range<usize>, scale: f64) -> Vec<f64> {
        let n = x.len();
        let mean = x.iter().sum::<f64>() / n as f64;
        bins.map(|k| {
            let (mut re, mut im) = (0.0, 0.0);
            for i in 0..n {
                let a = -std::f64::consts::TAU * (k * i) as f64 / m as f64;
                let v = (x[i] - mean) * w[i];
                re += v * a.cos();
                im += v * a.sin();
            }
            10.0 * ((re * re + im * im) * scale + 1e-12).log10()
        })
        .collect()
    }

    #[test]
    fn fast_db_accuracy() {
        let mut worst = 0f64;
        let mut p = 1e-12f32;
        while p < 1e12 {
            let err = (fast_db(p) as f64 - 10.0 * (p as f64).log10()).abs();
            worst = worst.max(err);
            p *= 1.000_37;
        }
        assert!(worst < 3e-4, "worst fast_db error {worst} dB");
    }

    #[test]
    fn matches_naive_dft_real_and_complex() {
        let cfg = RadarConfig::k2pi();
        let mut rng = Rng::new(7);
        for (window, zpf) in [(Window::Hann, 1), (Window::Blackman, 2), (Window::Kaiser { beta: 6.0 }, 3)] {
            let p = RangeProcessor::new(&cfg, RangeOptions { window, zero_pad_factor: zpf, dc_removal: DcRemoval::Mean }).unwrap();
            let mut s = p.make_scratch();
            let n = p.samples();
            let x: Vec<i16> = (0..2 * n).map(|_| (rng.normal() * 300.0 + 100.0) as i16).collect();
            let mut out = vec![0f32; 2 * p.bins()];
            p.process_ramps(Beats::I16(&x), 2, &mut out, &mut s).unwrap();
            let w: Vec<f64> = window.coefficients(n);
            let scale = (2.0 / p.window_sum()).powi(2);
            for r in 0..2 {
                let xr: Vec<f64> = x[r * n..(r + 1) * n].iter().map(|&v| v as f64).collect();
                let want = naive_dft_power_db(&xr, &w, p.fft_len(), p.gate_lo()..p.gate_hi(), scale);
                for (g, (&got, &want)) in out[r * p.bins()..(r + 1) * p.bins()].iter().zip(&want).enumerate() {
                    assert!((got as f64 - want).abs() < 0.01, "{window} zpf {zpf} ramp {r} bin {g}: {got} vs {want}");
                }
            }
            // Complex input: the same real samples as complex give the real result minus 6.02 dB
            // (scale (1/Σw)² instead of (2/Σw)²).
            let z: Vec<Complex32> = x[..n].iter().map(|&v| Complex32::new(v as f32, 0.0)).collect();
            let mut outc = vec![0f32; p.bins()];
            p.process_ramps(Beats::C32(&z), 1, &mut outc, &mut s).unwrap();
            for (a, b) in outc.iter().zip(&out[..p.bins()]) {
                assert!((a - (b - 6.0206)).abs() < 0.01, "{a} vs {b}");
            }
        }
    }

    /// Both ramps of a revolution with per-azimuth Doppler shifts (real and complex input,
    /// zero padding, a zero velocity among them) against an f64 DFT of the de-meaned,
    /// windowed samples times `e^{∓2πi·f_D·n/fs}`, the two linear powers averaged.
    #[test]
    fn shifted_ramps_match_the_naive_shifted_dft() {
        let cfg = RadarConfig::k2pi();
        let mut rng = Rng::new(11);
        let p = RangeProcessor::new(&cfg, RangeOptions { zero_pad_factor: 2, ..Default::default() }).unwrap();
        let mut s = p.make_scratch();
        let (n, m, g) = (p.samples(), p.fft_len(), p.bins());
        let w = Window::Hann.coefficients(n);
        let v_mps = [4.1667, -2.5, 0.0, 13.9];
        let az = v_mps.len();
        let x: Vec<i16> = (0..az * 2 * n).map(|_| (rng.normal() * 300.0 + 100.0) as i16).collect();
        let z: Vec<Complex32> = x.iter().map(|&v| Complex32::new(v as f32, (0.5 * v as f32).round())).collect();
        let naive = |row: &[Complex<f64>], shift_hz: f64, scale: f64| -> Vec<f64> {
            let mean = row.iter().sum::<Complex<f64>>() / n as f64;
            let y: Vec<Complex<f64>> = (0..n)
                .map(|i| (row[i] - mean) * w[i] * Complex::from_polar(1.0, std::f64::consts::TAU * shift_hz * i as f64 / cfg.sample_rate_hz))
                .collect();
            (p.gate_lo()..p.gate_hi())
                .map(|k| {
                    let c: Complex<f64> = (0..n).map(|i| y[i] * Complex::from_polar(1.0, -std::f64::consts::TAU * (k * i) as f64 / m as f64)).sum();
                    0.5 * c.norm_sqr() * scale
                })
                .collect()
        };
        for complex in [false, true] {
            let mut out = vec![0f32; az * g];
            let beats = if complex { Beats::C32(&z) } else { Beats::I16(&x) };
            p.process(beats, az, Some(&v_mps), &mut out, &mut s).unwrap();
            let scale = if complex { (1.0 / p.window_sum()).powi(2) } else { (2.0 / p.window_sum()).powi(2) };
            for (a, &v) in v_mps.iter().enumerate() {
                let f_d = v * cfg.doppler_hz_per_mps();
                let ramp = |r: usize| -> Vec<Complex<f64>> {
                    let o = (2 * a + r) * n;
                    (0..n).map(|i| if complex { Complex::new(z[o + i].re as f64, z[o + i].im as f64) } else { Complex::new(x[o + i] as f64, 0.0) }).collect()
                };
                let (up, down) = (naive(&ramp(0), -f_d, scale), naive(&ramp(1), f_d, scale));
                for k in 0..g {
                    let want = 10.0 * (up[k] + down[k] + 1e-12).log10();
                    let got = out[a * g + k] as f64;
                    assert!((got - want).abs() < 0.01, "complex {complex} azimuth {a} (v {v} m/s) bin {k}: {got} vs {want} dB");
                }
            }
        }
    }

    #[test]
    fn calibration_and_gate() {
        let cfg = RadarConfig::k2pi();
        let p = RangeProcessor::new(&cfg, RangeOptions::default()).unwrap();
        let axis = p.range_axis_m();
        assert!(axis[0] >= 3.0 && axis[0] - 3.0 < p.bin_m());
        assert!(*axis.last().unwrap() <= 100.0 && 100.0 - axis.last().unwrap() < p.bin_m());
        // An on-bin sine of amplitude 1000 reads 60 dB for every window.
        let n = p.samples();
        let k = 40usize;
        let x: Vec<f32> = (0..n).map(|i| 1000.0 * (std::f64::consts::TAU * (k * i) as f64 / n as f64 + 0.3).cos() as f32).collect();
        for window in [Window::Rectangular, Window::Hann, Window::BlackmanHarris, Window::Kaiser { beta: 9.0 }] {
            let p = RangeProcessor::new(&cfg, RangeOptions { window, ..Default::default() }).unwrap();
            let mut s = p.make_scratch();
            let mut out = vec![0f32; p.bins()];
            p.process_ramps(Beats::F32(&x), 1, &mut out, &mut s).unwrap();
            let got = out[k - p.gate_lo()];
            assert!((got - 60.0).abs() < 0.01, "{window}: {got}");
        }
    }

    #[test]
    fn doppler_shift_is_removed() {
        let cfg = RadarConfig::k2pi();
        let p = RangeProcessor::new(&cfg, RangeOptions { zero_pad_factor: 8, ..Default::default() }).unwrap();
        let mut s = p.make_scratch();
        let n = p.samples();
        let fs = cfg.sample_rate_hz;
        let r_m = 40.3;
        let v = -4.1667; // 15 km/h towards the target
        let f_r = r_m * cfg.beat_hz_per_m();
        let f_d = v * cfg.doppler_hz_per_mps();
        let mut x = vec![0f32; 2 * n];
        for i in 0..n {
            let t = i as f64 / fs;
            x[i] = (1000.0 * (std::f64::consts::TAU * (f_r + f_d) * t).cos()) as f32;
            x[n + i] = (1000.0 * (std::f64::consts::TAU * (f_r - f_d) * t + 1.0).cos()) as f32;
        }
        let mut out = vec![0f32; p.bins()];
        let axis = p.range_axis_m();
        let peak = |out: &[f32]| {
            let k = out.iter().enumerate().fold(0, |b, (i, &v)| if v > out[b] { i } else { b });
            axis[k]
        };
        p.process(Beats::F32(&x), 1, Some(&[v]), &mut out, &mut s).unwrap();
        assert!((peak(&out) - r_m).abs() < p.bin_m(), "corrected peak at {}", peak(&out));
        // Single up ramp is biased by f_D / (beat per metre) ≈ −0.67 m.
        let mut one = vec![0f32; p.bins()];
        p.process_ramps(Beats::F32(&x[..n]), 1, &mut one, &mut s).unwrap();
        assert!((peak(&one) - (r_m + f_d / cfg.beat_hz_per_m())).abs() < p.bin_m());
    }

    #[test]
    fn every_simd_level_gives_the_same_bits() {
        use crate::simd::{SimdLevel, with_max_level};
        let cfg = RadarConfig::k2pi();
        let p = RangeProcessor::new(&cfg, RangeOptions::default()).unwrap();
        let (n, azimuths) = (p.samples(), 24);
        let mut rng = Rng::new(77);
        let fs = cfg.sample_rate_hz;
        // Three targets and receiver noise, the two ramps of each azimuth; ego-Doppler varies.
        let f32s: Vec<f32> = (0..azimuths * 2 * n)
            .map(|i| {
                let t = (i % n) as f64 / fs;
                let tone = |r: f64, a: f64| a * (std::f64::consts::TAU * r * cfg.beat_hz_per_m() * t).cos();
                (tone(12.3, 900.0) + tone(47.0, 300.0) + tone(88.8, 60.0) + 20.0 * rng.normal()) as f32
            })
            .collect();
        let i16s: Vec<i16> = f32s.iter().map(|&v| v.round() as i16).collect();
        let v: Vec<f64> = (0..azimuths).map(|a| -4.0 * (a as f64 * 0.26).cos()).collect();
        let run = |level: SimdLevel| {
            with_max_level(level, || {
                let mut s = p.make_scratch();
                let mut outs = Vec::new();
                for (beats, vel) in [(Beats::I16(&i16s), Some(&v[..])), (Beats::F32(&f32s), Some(&v[..])), (Beats::F32(&f32s), None)] {
                    let mut out = vec![0f32; azimuths * p.bins()];
                    p.process(beats, azimuths, vel, &mut out, &mut s).unwrap();
                    outs.push(out);
                }
                let mut out = vec![0f32; 2 * azimuths * p.bins()];
                p.process_ramps(Beats::F32(&f32s), 2 * azimuths, &mut out, &mut s).unwrap();
                outs.push(out);
                let mut bad = f32s.clone();
                bad[5 * n + 17] = f32::NAN;
                let mut out = vec![0f32; azimuths * p.bins()];
                let err = p.process(Beats::F32(&bad), azimuths, None, &mut out, &mut s).unwrap_err();
                (outs, err)
            })
        };
        let (reference, ref_err) = run(SimdLevel::Baseline);
        assert!(matches!(ref_err, K2piError::NonFinite { index, .. } if index == 5 * n + 17));
        let (got, err) = run(SimdLevel::detected());
        assert_eq!(err, ref_err);
        for (g, r) in got.iter().zip(&reference) {
            assert!(g.iter().zip(r).all(|(a, b)| a.to_bits() == b.to_bits()), "level {} differs", SimdLevel::detected());
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let cfg = RadarConfig::k2pi();
        let p = RangeProcessor::new(&cfg, RangeOptions::default()).unwrap();
        let mut s = p.make_scratch();
        let n = p.samples();
        let mut out = vec![0f32; p.bins()];
        assert!(matches!(p.process(Beats::F32(&[]), 0, None, &mut [], &mut s), Err(K2piError::Empty { .. })));
        assert!(matches!(p.process(Beats::F32(&vec![0.0; n]), 1, None, &mut out, &mut s), Err(K2piError::Shape { .. })));
        let mut x = vec![0f32; 2 * n];
        x[n + 5] = f32::NAN;
        match p.process(Beats::F32(&x), 1, None, &mut out, &mut s) {
            Err(K2piError::NonFinite { index, .. }) => assert_eq!(index, n + 5),
            other => panic!("{other:?}"),
        }
        assert!(p.process(Beats::F32(&vec![0.0; 2 * n]), 1, Some(&[f64::INFINITY]), &mut out, &mut s).is_err());
        assert!(RangeProcessor::new(&cfg, RangeOptions { zero_pad_factor: 0, ..Default::default() }).is_err());
    }
}
