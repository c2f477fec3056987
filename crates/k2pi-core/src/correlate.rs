//! Scan matching by FFT correlation: a 2-D real FFT plan, a [`Correlator`] with a cached
//! reference spectrum, sub-cell peak interpolation, a peak-shape covariance and a
//! peak-to-sidelobe quality; and a brute-force rotation search ([`RotationSearch`]).
//!
//! Conventions (fixed here; `docs/slam.md` repeats them):
//! - Images are row-major `f32` (rows = `height`, columns = `width`). Pixel coordinates are
//!   `x` = column, `y` = row (y down). The image centre is `c = ((W−1)/2, (H−1)/2)`.
//! - **Sign of a shift**: a match of `current` against `reference` returns `t = (dy, dx)` such
//!   that `current(p) ≈ reference(p − t)`: the content moved by `+t` from the reference to
//!   the current image.
//! - **Rotation**: `theta_rad` such that every point `p` of the reference appears at
//!   `c + R(θ)(p − c) + t` in the current image, `R(θ) = [[cos, −sin], [sin, cos]]` in (x, y)
//!   pixel coordinates, so a positive θ is clockwise on screen.
//! - Empty cells are NaN (not zero) and are excluded: they count as zero after the mean
//!   of the valid cells is removed. ±∞ is an error.
//! - The FFT is unnormalised forward, and the inverse is divided by `H·W`, so a correlation
//!   surface value is `Σ_p a(p)·b(p + t)` (cross) and ≤ 1 (phase).

use std::sync::Arc;

use nalgebra::{Matrix2, Matrix3};
use realfft::num_complex::Complex32;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::{Fft, FftPlanner};

use crate::error::{K2piError, Result};

/// A planned 2-D real FFT of `height × width` `f32` images, built once and reused.
///
/// The spectrum is stored **transposed**: `spec[kx * height + ky]` for `kx` in
/// `0..width/2+1` and `ky` in `0..height`, so that column FFTs are contiguous.
pub struct Fft2Plan {
    height: usize,
    width: usize,
    wc: usize,
    row_fwd: Arc<dyn RealToComplex<f32>>,
    row_inv: Arc<dyn ComplexToReal<f32>>,
    col_fwd: Arc<dyn Fft<f32>>,
    col_inv: Arc<dyn Fft<f32>>,
    rows_spec: Vec<Complex32>,
    row_scratch: Vec<Complex32>,
    col_scratch: Vec<Complex32>,
}

impl std::fmt::Debug for Fft2Plan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fft2Plan")
            .field("height", &self.height)
            .field("width", &self.width)
            .finish()
    }
}

/// Blocked out-of-place transpose: `dst[c * rows + r] = src[r * cols + c]`.
fn transpose(src: &[Complex32], dst: &mut [Complex32], rows: usize, cols: usize) {
    const B: usize = 32;
    let mut r0 = 0;
    while r0 < rows {
        let r1 = (r0 + B).min(rows);
        let mut c0 = 0;
        while c0 < cols {
            let c1 = (c0 + B).min(cols);
            for r in r0..r1 {
                let srow = &src[r * cols..r * cols + cols];
                for c in c0..c1 {
                    dst[c * rows + r] = srow[c];
                }
            }
            c0 = c1;
        }
        r0 = r1;
    }
}

impl Fft2Plan {
    /// Plans the FFTs; `height`, `width` ≥ 4 and `width` even.
    pub fn new(height: usize, width: usize) -> Result<Self> {
        if height < 4 || width < 4 || width % 2 != 0 {
            return Err(K2piError::invalid(
                "image size",
                format!("height and width must be ≥ 4 and width even, got {height}×{width}"),
            ));
        }
        let mut rp = RealFftPlanner::<f32>::new();
        let row_fwd = rp.plan_fft_forward(width);
        let row_inv = rp.plan_fft_inverse(width);
        let mut cp = FftPlanner::<f32>::new();
        let col_fwd = cp.plan_fft_forward(height);
        let col_inv = cp.plan_fft_inverse(height);
        let wc = width / 2 + 1;
        let row_scratch_len = row_fwd.get_scratch_len().max(row_inv.get_scratch_len());
        let col_scratch_len = col_fwd
            .get_inplace_scratch_len()
            .max(col_inv.get_inplace_scratch_len());
        Ok(Self {
            height,
            width,
            wc,
            row_fwd,
            row_inv,
            col_fwd,
            col_inv,
            rows_spec: vec![Complex32::default(); height * wc],
            row_scratch: vec![Complex32::default(); row_scratch_len],
            col_scratch: vec![Complex32::default(); col_scratch_len],
        })
    }

    /// Image height (rows).
    pub fn height(&self) -> usize {
        self.height
    }

    /// Image width (columns).
    pub fn width(&self) -> usize {
        self.width
    }

    /// Number of stored spectrum values: `(width/2 + 1) · height`.
    pub fn spectrum_len(&self) -> usize {
        self.wc * self.height
    }

    /// Forward transform. `image` (H·W) is used as scratch and destroyed; `spec` receives
    /// the transposed half spectrum.
    pub fn forward(&mut self, image: &mut [f32], spec: &mut [Complex32]) -> Result<()> {
        let (h, w, wc) = (self.height, self.width, self.wc);
        if image.len() != h * w || spec.len() != h * wc {
            return Err(K2piError::shape(
                "fft2 buffers",
                format!("{} and {}", h * w, h * wc),
                format!("{} and {}", image.len(), spec.len()),
            ));
        }
        for (row, out) in image.chunks_exact_mut(w).zip(self.rows_spec.chunks_exact_mut(wc)) {
            self.row_fwd
                .process_with_scratch(row, out, &mut self.row_scratch)
                .map_err(|e| K2piError::numerical("row rfft", e.to_string()))?;
        }
        transpose(&self.rows_spec, spec, h, wc);
        self.col_fwd.process_with_scratch(spec, &mut self.col_scratch);
        Ok(())
    }

    /// Inverse transform, normalised by `1/(H·W)`. `spec` is destroyed.
    pub fn inverse(&mut self, spec: &mut [Complex32], image: &mut [f32]) -> Result<()> {
        self.inverse_scaled(spec, image, 1.0 / (self.height * self.width) as f32)
    }

    /// Inverse transform without normalisation (the caller folded `1/(H·W)` into `spec`).
    pub fn inverse_unnormalised(&mut self, spec: &mut [Complex32], image: &mut [f32]) -> Result<()> {
        self.inverse_scaled(spec, image, 1.0)
    }

    fn inverse_scaled(&mut self, spec: &mut [Complex32], image: &mut [f32], norm: f32) -> Result<()> {
        let (h, w, wc) = (self.height, self.width, self.wc);
        if image.len() != h * w || spec.len() != h * wc {
            return Err(K2piError::shape(
                "ifft2 buffers",
                format!("{} and {}", h * w, h * wc),
                format!("{} and {}", image.len(), spec.len()),
            ));
        }
        self.col_inv.process_with_scratch(spec, &mut self.col_scratch);
        transpose(spec, &mut self.rows_spec, wc, h);
        for (row_spec, out) in self.rows_spec.chunks_exact_mut(wc).zip(image.chunks_exact_mut(w)) {
            // A real signal has real DC and Nyquist bins; rounding leaves a tiny imaginary part.
            row_spec[0].im = 0.0;
            row_spec[wc - 1].im = 0.0;
            self.row_inv
                .process_with_scratch(row_spec, out, &mut self.row_scratch)
                .map_err(|e| K2piError::numerical("row irfft", e.to_string()))?;
            if norm != 1.0 {
                for v in out.iter_mut() {
                    *v *= norm;
                }
            }
        }
        Ok(())
    }
}

/// Which correlation surface is searched for the peak.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CorrelationMode {
    /// Phase correlation: the cross-power spectrum is whitened (`X/|X|`); a sharp peak.
    Phase,
    /// Plain cross-correlation (`Σ a(p) b(p+t)`); a peak as wide as the image content.
    Cross,
}

/// Settings of a [`Correlator`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrelatorConfig {
    /// Phase (default) or plain cross-correlation.
    pub mode: CorrelationMode,
    /// Apodise both images with a separable Hann window (reduces the wrap-around edge).
    pub window: bool,
    /// Half-size (cells) of the box around the peak excluded from the sidelobe statistics.
    pub sidelobe_exclusion_px: usize,
    /// A match whose peak-to-sidelobe ratio is below this is flagged as not a match.
    pub min_psr: f64,
    /// Newton iterations on the cross-correlation around the peak (0 = the 3-point fit only).
    pub newton_steps: usize,
    /// Multiplies the model covariance (`σ²·(−∇²c)⁻¹`); calibrated on simulated speckled
    /// scenes (see `docs/slam.md`).
    pub covariance_scale: f64,
}

impl Default for CorrelatorConfig {
    fn default() -> Self {
        Self {
            mode: CorrelationMode::Phase,
            window: true,
            sidelobe_exclusion_px: 5,
            min_psr: 25.0,
            covariance_scale: 10.0,
            newton_steps: 3,
        }
    }
}

impl CorrelatorConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        if !(self.min_psr.is_finite()) {
            return Err(K2piError::out_of_range("min_psr", self.min_psr, "a finite number"));
        }
        if !(self.covariance_scale.is_finite() && self.covariance_scale > 0.0) {
            return Err(K2piError::out_of_range(
                "covariance_scale",
                self.covariance_scale,
                "a finite number > 0",
            ));
        }
        Ok(())
    }
}

/// The result of one translation match (pixel units, see the module conventions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TranslationMatch {
    /// Row shift of the content from reference to current (px).
    pub dy_px: f64,
    /// Column shift (px).
    pub dx_px: f64,
    /// The searched surface's value at the integer peak.
    pub peak: f64,
    /// Peak-to-sidelobe ratio: `(peak − mean) / std` of the surface outside the peak box.
    pub psr: f64,
    /// `psr ≥ min_psr`.
    pub accepted: bool,
    /// Cross-correlation `Σ a(p) b(p+t)` of the preprocessed images at the sub-cell peak.
    pub cross_at_peak: f64,
    /// Residual variance per cell of `current − shifted reference` at the peak.
    pub residual_var: f64,
    /// Negative Hessian of the cross-correlation at the peak, order (dy, dx).
    pub information: [[f64; 2]; 2],
    /// Covariance of (dy, dx) in px²: `scale · residual_var · information⁻¹`.
    pub covariance_px2: [[f64; 2]; 2],
}

/// FFT correlation of a current image against a stored reference whose spectrum is cached.
/// Plans and buffers are allocated once in [`Correlator::new`]; `match_image` allocates nothing.
pub struct Correlator {
    cfg: CorrelatorConfig,
    plan: Fft2Plan,
    win_rows: Vec<f32>,
    win_cols: Vec<f32>,
    image_buf: Vec<f32>,
    ref_spec: Vec<Complex32>,
    ref_energy: f64,
    ref_valid: usize,
    has_reference: bool,
    cur_spec: Vec<Complex32>,
    cur_energy: f64,
    cur_valid: usize,
    work_spec: Vec<Complex32>,
    /// `conj(ref)·cur` of the last match (for the sub-cell Taylor expansion).
    cross_spec: Vec<Complex32>,
    surface: Vec<f32>,
    phasor_y: Vec<(f32, f32)>,
    phasor_x: Vec<(f32, f32)>,
    omega_y: Vec<f32>,
    phasor_y_re: Vec<f32>,
    phasor_y_im: Vec<f32>,
}

impl std::fmt::Debug for Correlator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Correlator")
            .field("height", &self.plan.height)
            .field("width", &self.plan.width)
            .field("cfg", &self.cfg)
            .field("has_reference", &self.has_reference)
            .finish()
    }
}

fn hann(n: usize) -> Vec<f32> {
    // Symmetric Hann that is zero only one step outside the image.
    (0..n)
        .map(|i| {
            let x = (i as f64 + 1.0) / (n as f64 + 1.0);
            (0.5 - 0.5 * (std::f64::consts::TAU * x).cos()) as f32
        })
        .collect()
}

/// Signed integer frequency of FFT bin `k` of an axis of length `n`.
fn signed_bin(k: usize, n: usize) -> f64 {
    if k <= n / 2 { k as f64 } else { k as f64 - n as f64 }
}

impl Correlator {
    /// A correlator for `height × width` images.
    pub fn new(height: usize, width: usize, cfg: CorrelatorConfig) -> Result<Self> {
        cfg.validate()?;
        let plan = Fft2Plan::new(height, width)?;
        let n = height * width;
        let ns = plan.spectrum_len();
        let (win_rows, win_cols) = if cfg.window {
            (hann(height), hann(width))
        } else {
            (vec![1.0; height], vec![1.0; width])
        };
        Ok(Self {
            cfg,
            win_rows,
            win_cols,
            image_buf: vec![0.0; n],
            ref_spec: vec![Complex32::default(); ns],
            ref_energy: 0.0,
            ref_valid: 0,
            has_reference: false,
            cur_spec: vec![Complex32::default(); ns],
            cur_energy: 0.0,
            cur_valid: 0,
            work_spec: vec![Complex32::default(); ns],
            cross_spec: vec![Complex32::default(); ns],
            surface: vec![0.0; n],
            phasor_y: vec![(0.0, 0.0); height],
            phasor_x: vec![(0.0, 0.0); width / 2 + 1],
            phasor_y_re: vec![0.0; height],
            phasor_y_im: vec![0.0; height],
            omega_y: (0..height)
                .map(|k| (std::f64::consts::TAU / height as f64 * signed_bin(k, height)) as f32)
                .collect(),
            plan,
        })
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.plan.height
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.plan.width
    }

    /// The settings.
    pub fn config(&self) -> &CorrelatorConfig {
        &self.cfg
    }

    /// Whether a reference is stored.
    pub fn has_reference(&self) -> bool {
        self.has_reference
    }

    /// The last correlation surface (H·W, row-major, unshifted: index 0 is shift (0, 0)).
    pub fn surface(&self) -> &[f32] {
        &self.surface
    }

    /// Mean removal over valid cells, NaN → 0, window; into `image_buf`. Returns
    /// (energy Σ v², number of valid cells).
    fn preprocess(&mut self, image: &[f32], what: &str) -> Result<(f64, usize)> {
        let (h, w) = (self.plan.height, self.plan.width);
        if image.len() != h * w {
            return Err(K2piError::shape(what, format!("{h}×{w} = {} values", h * w), image.len().to_string()));
        }
        let (mean, valid) = valid_mean(image, what)?;
        let mut energy = 0.0f64;
        for r in 0..h {
            let wr = self.win_rows[r];
            let src = &image[r * w..(r + 1) * w];
            let dst = &mut self.image_buf[r * w..(r + 1) * w];
            for c in 0..w {
                let v = src[c];
                let o = if v.is_nan() { 0.0 } else { (v - mean) * wr * self.win_cols[c] };
                dst[c] = o;
                energy += (o as f64) * (o as f64);
            }
        }
        Ok((energy, valid))
    }

    /// Stores `image` as the reference and caches its spectrum.
    pub fn set_reference(&mut self, image: &[f32]) -> Result<()> {
        let (e, v) = self.preprocess(image, "reference")?;
        self.plan.forward(&mut self.image_buf, &mut self.ref_spec)?;
        self.ref_energy = e;
        self.ref_valid = v;
        self.has_reference = true;
        Ok(())
    }

    /// Makes the last matched current image the reference (its spectrum is reused, no FFT).
    pub fn promote_current(&mut self) -> Result<()> {
        if self.cur_valid == 0 {
            return Err(K2piError::invalid("promote_current", "no current image has been matched yet"));
        }
        std::mem::swap(&mut self.ref_spec, &mut self.cur_spec);
        self.ref_energy = self.cur_energy;
        self.ref_valid = self.cur_valid;
        self.has_reference = true;
        Ok(())
    }

    /// Matches `image` against the stored reference.
    pub fn match_image(&mut self, image: &[f32]) -> Result<TranslationMatch> {
        if !self.has_reference {
            return Err(K2piError::invalid("Correlator.match", "no reference image is set"));
        }
        let (e, v) = self.preprocess(image, "current")?;
        self.plan.forward(&mut self.image_buf, &mut self.cur_spec)?;
        self.cur_energy = e;
        self.cur_valid = v;
        self.correlate_spectra()
    }

    fn correlate_spectra(&mut self) -> Result<TranslationMatch> {
        let phase = self.cfg.mode == CorrelationMode::Phase;
        let inv_n = 1.0 / (self.plan.height * self.plan.width) as f32;
        for (((o, xs), a), b) in self.work_spec.iter_mut().zip(self.cross_spec.iter_mut()).zip(&self.ref_spec).zip(&self.cur_spec) {
            let x = a.conj() * b;
            *xs = x;
            *o = if phase {
                let m2 = x.re * x.re + x.im * x.im;
                if m2 > 1e-30 { x * (inv_n / m2.sqrt()) } else { Complex32::default() }
            } else {
                x * inv_n
            };
        }
        self.plan.inverse_unnormalised(&mut self.work_spec, &mut self.surface)?;
        self.analyse_surface()
    }

    fn analyse_surface(&mut self) -> Result<TranslationMatch> {
        let (h, w) = (self.plan.height, self.plan.width);
        let s = &self.surface;
        let mut best = 0usize;
        let mut best_v = f32::NEG_INFINITY;
        let mut sum = 0.0f64;
        let mut sum2 = 0.0f64;
        const L: usize = 8;
        for (r, row) in s.chunks_exact(w).enumerate() {
            // Lane-wise max and sums (vectorised); the arg-max is located only in a row whose
            // maximum beats the best so far.
            let mut mx = [f32::NEG_INFINITY; L];
            let mut s1 = [0.0f32; L];
            let mut s2 = [0.0f32; L];
            let chunks = row.chunks_exact(L);
            let rem = chunks.remainder();
            for ch in chunks {
                for l in 0..L {
                    let v = ch[l];
                    mx[l] = if v > mx[l] { v } else { mx[l] };
                    s1[l] += v;
                    s2[l] += v * v;
                }
            }
            let mut row_max = mx.iter().fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
            let mut rs1: f64 = s1.iter().map(|&v| v as f64).sum();
            let mut rs2: f64 = s2.iter().map(|&v| v as f64).sum();
            for &v in rem {
                row_max = if v > row_max { v } else { row_max };
                rs1 += v as f64;
                rs2 += (v as f64) * (v as f64);
            }
            sum += rs1;
            sum2 += rs2;
            if row_max > best_v {
                if let Some(c) = row.iter().position(|&v| v == row_max) {
                    best_v = row_max;
                    best = r * w + c;
                }
            }
        }
        if !(sum.is_finite() && sum2.is_finite()) {
            return Err(K2piError::numerical("correlation", "the correlation surface is not finite"));
        }
        if !best_v.is_finite() {
            return Err(K2piError::numerical("correlation", "the correlation surface is not finite"));
        }
        let (py, px) = (best / w, best % w);
        let at = |r: isize, c: isize| -> f64 {
            let rr = r.rem_euclid(h as isize) as usize;
            let cc = c.rem_euclid(w as isize) as usize;
            s[rr * w + cc] as f64
        };
        // Sidelobe statistics outside the exclusion box.
        let e = self.cfg.sidelobe_exclusion_px.min(h / 4).min(w / 4) as isize;
        let mut box_sum = 0.0;
        let mut box_sum2 = 0.0;
        let mut box_n = 0usize;
        for dr in -e..=e {
            for dc in -e..=e {
                let v = at(py as isize + dr, px as isize + dc);
                box_sum += v;
                box_sum2 += v * v;
                box_n += 1;
            }
        }
        let n_side = (h * w - box_n) as f64;
        let mean = (sum - box_sum) / n_side;
        let var = ((sum2 - box_sum2) / n_side - mean * mean).max(1e-30);
        let psr = (best_v as f64 - mean) / var.sqrt();

        // Sub-cell peak, one axis at a time.
        let c0 = best_v as f64;
        let sub = |m1: f64, p1: f64| -> f64 {
            if self.cfg.mode == CorrelationMode::Phase {
                // Sign-aware ratio fit of a Dirichlet-kernel peak (Foroosh et al.).
                if p1 >= m1 {
                    let d = p1 / (p1 + c0);
                    if p1 > 0.0 && d.is_finite() { d.min(0.5) } else { 0.0 }
                } else {
                    let d = m1 / (m1 + c0);
                    if m1 > 0.0 && d.is_finite() { -(d.min(0.5)) } else { 0.0 }
                }
            } else {
                let den = m1 - 2.0 * c0 + p1;
                if den < 0.0 { (0.5 * (m1 - p1) / den).clamp(-0.5, 0.5) } else { 0.0 }
            }
        };
        let fy = sub(at(py as isize - 1, px as isize), at(py as isize + 1, px as isize));
        let fx = sub(at(py as isize, px as isize - 1), at(py as isize, px as isize + 1));
        let mut dy = signed_bin(py, h) + fy;
        let mut dx = signed_bin(px, w) + fx;

        // Newton steps on the cross-correlation c(t) (evaluated exactly from the spectra):
        // the sub-cell maximum of the likelihood, free of the interpolation bias of a 3-point fit.
        let (iy, ix) = (signed_bin(py, h), signed_bin(px, w));
        let mut taylor = self.spectral_taylor(dy, dx);
        let mut cross = taylor.0;
        for _ in 0..self.cfg.newton_steps {
            let (c0, gy, gx, hyy, hxx, hxy) = taylor;
            let det = hyy * hxx - hxy * hxy;
            if !(hyy < 0.0 && det > 0.0) {
                break;
            }
            let sy = -(hxx * gy - hxy * gx) / det;
            let sx = -(-hxy * gy + hyy * gx) / det;
            let (ny, nx) = (dy + sy, dx + sx);
            if !(ny.is_finite() && nx.is_finite()) || (ny - iy).abs() > 1.0 || (nx - ix).abs() > 1.0 {
                break;
            }
            dy = ny;
            dx = nx;
            if sy.abs() < 0.1 && sx.abs() < 0.1 {
                // Newton converges quadratically: after a step this small the next one is
                // negligible; c at the new point from the second-order expansion, and the
                // Hessian of the last evaluation (it varies little over 0.1 px).
                cross = c0 + 0.5 * (gy * sy + gx * sx);
                break;
            }
            taylor = self.spectral_taylor(dy, dx);
            cross = taylor.0;
        }
        let (_, _, _, hyy, hxx, hxy) = taylor;
        let n_valid = self.ref_valid.min(self.cur_valid).max(1) as f64;
        let residual_var = ((self.ref_energy + self.cur_energy - 2.0 * cross) / n_valid).max(1e-30);
        let info = Matrix2::new(-hyy, -hxy, -hxy, -hxx);
        let (cov, info_ok) = match info.try_inverse() {
            Some(inv) if info[(0, 0)] > 0.0 && info.determinant() > 0.0 => {
                (inv * (residual_var * self.cfg.covariance_scale), true)
            }
            _ => (Matrix2::new(1e6, 0.0, 0.0, 1e6), false),
        };
        Ok(TranslationMatch {
            dy_px: dy,
            dx_px: dx,
            peak: c0,
            psr,
            accepted: info_ok && psr >= self.cfg.min_psr,
            cross_at_peak: cross,
            residual_var,
            information: [[info[(0, 0)], info[(0, 1)]], [info[(1, 0)], info[(1, 1)]]],
            covariance_px2: [[cov[(0, 0)], cov[(0, 1)]], [cov[(1, 0)], cov[(1, 1)]]],
        })
    }

    /// The cross-correlation `c(t) = Σ_p a(p) b(p+t)` of the cached spectra at a sub-cell
    /// shift and its second derivatives (∂²/∂dy², ∂²/∂dx², ∂²/∂dy∂dx), evaluated exactly
    /// from the spectrum in one pass (no extra FFT).
    #[cfg(test)]
    fn spectral_derivatives(&mut self, dy: f64, dx: f64) -> (f64, f64, f64, f64) {
        let (c, _, _, hyy, hxx, hxy) = self.spectral_taylor(dy, dx);
        (c, hyy, hxx, hxy)
    }

    /// `c(t)`, its gradient (∂/∂dy, ∂/∂dx) and its second derivatives (yy, xx, yx).
    fn spectral_taylor(&mut self, dy: f64, dx: f64) -> (f64, f64, f64, f64, f64, f64) {
        let (h, w) = (self.plan.height, self.plan.width);
        let wc = w / 2 + 1;
        let ty = std::f64::consts::TAU / h as f64;
        let tx = std::f64::consts::TAU / w as f64;
        for (k, p) in self.phasor_y.iter_mut().enumerate() {
            let (s, c) = (ty * signed_bin(k, h) * dy).sin_cos();
            *p = (c as f32, s as f32);
        }
        for (k, p) in self.phasor_x.iter_mut().enumerate() {
            let (s, c) = (tx * k as f64 * dx).sin_cos();
            *p = (c as f32, s as f32);
        }
        for (k, &(c, s)) in self.phasor_y.iter().enumerate() {
            self.phasor_y_re[k] = c;
            self.phasor_y_im[k] = s;
        }
        let mut c_sum = 0.0f64;
        let mut hyy = 0.0f64;
        let mut hxx = 0.0f64;
        let mut hxy = 0.0f64;
        let mut gy = 0.0f64;
        let mut gx = 0.0f64;
        const L: usize = 8;
        for kx in 0..wc {
            // Hermitian weight: bins 1..W/2 (exclusive of Nyquist) stand for two bins.
            let weight = if kx == 0 || (w % 2 == 0 && kx == w / 2) { 1.0 } else { 2.0 };
            let ox = tx * kx as f64;
            let (pxr, pxi) = self.phasor_x[kx];
            let xc = &self.cross_spec[kx * h..(kx + 1) * h];
            // Column sums Z_m = Σ_ky ω_yᵐ · X · e^{iω_y t_y} (m = 0, 1, 2), in L lanes so that
            // the reduction vectorises; the column's e^{iω_x t_x} is applied once afterwards.
            let mut acc = [[0.0f32; L]; 6];
            let chunks = h / L;
            for ch in 0..chunks {
                let o = ch * L;
                let xx = &xc[o..o + L];
                let (pr, pi) = (&self.phasor_y_re[o..o + L], &self.phasor_y_im[o..o + L]);
                let om = &self.omega_y[o..o + L];
                for l in 0..L {
                    let (xr, xi) = (xx[l].re, xx[l].im);
                    let ur = xr * pr[l] - xi * pi[l];
                    let ui = xr * pi[l] + xi * pr[l];
                    let oy = om[l];
                    acc[0][l] += ur;
                    acc[1][l] += ui;
                    acc[2][l] += oy * ur;
                    acc[3][l] += oy * ui;
                    acc[4][l] += oy * oy * ur;
                    acc[5][l] += oy * oy * ui;
                }
            }
            let mut z = [0.0f64; 6];
            for (zi, lanes) in z.iter_mut().zip(&acc) {
                *zi = lanes.iter().map(|&v| v as f64).sum();
            }
            for ky in chunks * L..h {
                let x = xc[ky];
                let (pyr, pyi) = (self.phasor_y_re[ky], self.phasor_y_im[ky]);
                let ur = (x.re * pyr - x.im * pyi) as f64;
                let ui = (x.re * pyi + x.im * pyr) as f64;
                let oy = self.omega_y[ky] as f64;
                z[0] += ur;
                z[1] += ui;
                z[2] += oy * ur;
                z[3] += oy * ui;
                z[4] += oy * oy * ur;
                z[5] += oy * oy * ui;
            }
            let (exr, exi) = (pxr as f64, pxi as f64);
            let re = |r: f64, i: f64| r * exr - i * exi;
            let im = |r: f64, i: f64| r * exi + i * exr;
            let s0 = re(z[0], z[1]);
            let i0 = im(z[0], z[1]);
            let s1 = re(z[2], z[3]);
            let i1 = im(z[2], z[3]);
            let s2 = re(z[4], z[5]);
            c_sum += weight * s0;
            hyy -= weight * s2;
            hxx -= weight * ox * ox * s0;
            hxy -= weight * ox * s1;
            gy -= weight * i1;
            gx -= weight * ox * i0;
        }
        let n = (h * w) as f64;
        (c_sum / n, gy / n, gx / n, hyy / n, hxx / n, hxy / n)
    }
}

/// Rotates `src` (H×W) about the image centre by `theta_rad` (module convention: the content
/// point `p` moves to `c + R(θ)(p − c)`), bilinear; cells that fall outside are NaN (empty).
/// NaN input cells propagate as NaN. `dst` must have the same size.
pub fn rotate_bilinear(src: &[f32], height: usize, width: usize, theta_rad: f64, dst: &mut [f32]) -> Result<()> {
    if src.len() != height * width || dst.len() != height * width {
        return Err(K2piError::shape(
            "rotate buffers",
            format!("{} values", height * width),
            format!("{} and {}", src.len(), dst.len()),
        ));
    }
    let cx = (width as f64 - 1.0) / 2.0;
    let cy = (height as f64 - 1.0) / 2.0;
    // dst(q) = src(c + R(−θ)(q − c))
    let (s, c) = theta_rad.sin_cos();
    let (hm, wm) = (height as f64 - 1.0, width as f64 - 1.0);
    for r in 0..height {
        let qy = r as f64 - cy;
        // src x = cx + c·qx + s·qy ; src y = cy − s·qx + c·qy
        let base_x = cx + s * qy;
        let base_y = cy + c * qy;
        let row = &mut dst[r * width..(r + 1) * width];
        for (col, out) in row.iter_mut().enumerate() {
            let qx = col as f64 - cx;
            let sx = base_x + c * qx;
            let sy = base_y - s * qx;
            if !(sx >= 0.0 && sy >= 0.0 && sx <= wm && sy <= hm) {
                *out = f32::NAN;
                continue;
            }
            let x0 = (sx.floor() as usize).min(width - 2);
            let y0 = (sy.floor() as usize).min(height - 2);
            let fx = (sx - x0 as f64) as f32;
            let fy = (sy - y0 as f64) as f32;
            let i = y0 * width + x0;
            let v00 = src[i];
            let v01 = src[i + 1];
            let v10 = src[i + width];
            let v11 = src[i + width + 1];
            let top = v00 + fx * (v01 - v00);
            let bot = v10 + fx * (v11 - v10);
            *out = top + fy * (bot - top);
        }
    }
    Ok(())
}

/// How an image's axes relate to the frame it is drawn in (the frame origin at the centre).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageLayout {
    /// Columns = frame +x, rows = frame −y (north-up map view; `CartesianPlan` `frame="world"`).
    MapView,
    /// Rows = frame −x (forward is up), columns = frame −y (`CartesianPlan` `frame="vehicle"`).
    VehicleUp,
}

/// A rotation + translation match: the result of [`RotationSearch`] or
/// [`crate::fourier_mellin::FourierMellin`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidMatch {
    /// Rotation (rad, module convention: positive = clockwise on screen).
    pub theta_rad: f64,
    /// Translation of the content (px), applied after the rotation about the centre.
    pub dy_px: f64,
    /// Column translation (px).
    pub dx_px: f64,
    /// Peak-to-sidelobe ratio of the final translation match.
    pub psr: f64,
    /// Whether the final translation match passed the PSR gate.
    pub accepted: bool,
    /// Covariance of (theta_rad, dy_px, dx_px).
    pub covariance: [[f64; 3]; 3],
}

impl RigidMatch {
    /// The pose of the current image's frame in the reference image's frame
    /// (`reference_from_current`), for images whose column axis is the frame's x axis and
    /// whose rows run along −y (a map view, the frame origin at the image centre), with
    /// square cells of `cell_size_m`. Returns the pose (x_m, y_m, yaw_rad) and its 3×3
    /// covariance (x, y, yaw).
    ///
    /// Derivation: a point with frame coordinates `p_r` (reference) and `p_c` (current)
    /// is drawn at `c + D p/cell` with `D = diag(1, −1)`, so `p_c = R(−θ) p_r + cell·D t`,
    /// i.e. `p_r = R(θ) p_c − R(θ)·cell·D t`: yaw = θ, translation = −cell·R(θ)(dx, −dy).
    pub fn reference_from_current(&self, cell_size_m: f64) -> ([f64; 3], [[f64; 3]; 3]) {
        self.reference_from_current_in(cell_size_m, ImageLayout::MapView)
    }

    /// [`Self::reference_from_current`] for either image layout.
    pub fn reference_from_current_in(&self, cell_size_m: f64, layout: ImageLayout) -> ([f64; 3], [[f64; 3]; 3]) {
        let (p, c) = self.reference_from_current_map(cell_size_m);
        match layout {
            ImageLayout::MapView => (p, c),
            ImageLayout::VehicleUp => {
                // Map-view axes m = R(π/2)·v (right = −y, up = +x): back with R(−π/2).
                let a = Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
                let cm = Matrix3::from_fn(|r, k| c[r][k]);
                let cv = a * cm * a.transpose();
                (
                    [p[1], -p[0], p[2]],
                    [
                        [cv[(0, 0)], cv[(0, 1)], cv[(0, 2)]],
                        [cv[(1, 0)], cv[(1, 1)], cv[(1, 2)]],
                        [cv[(2, 0)], cv[(2, 1)], cv[(2, 2)]],
                    ],
                )
            }
        }
    }

    fn reference_from_current_map(&self, cell_size_m: f64) -> ([f64; 3], [[f64; 3]; 3]) {
        let (s, c) = self.theta_rad.sin_cos();
        let (u, v) = (self.dx_px, -self.dy_px);
        let x = -cell_size_m * (c * u - s * v);
        let y = -cell_size_m * (s * u + c * v);
        // Jacobian of (x, y, yaw) w.r.t. (theta, dy, dx).
        let j = Matrix3::new(
            -cell_size_m * (-s * u - c * v),
            -cell_size_m * s, // ∂x/∂dy: v = −dy → −cell·(−s·(−1)) = −cell·s
            -cell_size_m * c,
            -cell_size_m * (c * u - s * v),
            cell_size_m * c, // ∂y/∂dy = −cell·(c·(−1)) = cell·c
            -cell_size_m * s,
            1.0,
            0.0,
            0.0,
        );
        let cv = Matrix3::from_fn(|r, k| self.covariance[r][k]);
        let out = j * cv * j.transpose();
        (
            [x, y, self.theta_rad],
            [
                [out[(0, 0)], out[(0, 1)], out[(0, 2)]],
                [out[(1, 0)], out[(1, 1)], out[(1, 2)]],
                [out[(2, 0)], out[(2, 1)], out[(2, 2)]],
            ],
        )
    }
}

/// Rotation by brute force: for each candidate angle, derotate the current image and
/// phase-correlate it with the cached reference; keep the candidate whose cross-correlation
/// at the peak is the largest (the likelihood, see [`TranslationMatch::cross_at_peak`]),
/// then refine on a finer grid around it and fit a parabola. The rotation variance is
/// `scale · σ² / (−∂²c/∂θ²)` from that parabola.
pub struct RotationSearch {
    correlator: Correlator,
    rotated: Vec<f32>,
    /// Refinement iterations (three-point fits with a step shrinking by 3) after the coarse
    /// search (0 = a single fit).
    pub refine_steps: usize,
    /// Extra factor on the rotation variance on top of `covariance_scale`: the model
    /// (white residual) ignores that a derotated image is blurred by the interpolation;
    /// calibrated on synthetic speckled scenes (see `docs/slam.md`).
    pub rotation_variance_scale: f64,
    /// The same for the translation measured on the derotated (interpolated) image.
    pub derotated_translation_scale: f64,
}

impl std::fmt::Debug for RotationSearch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RotationSearch")
            .field("correlator", &self.correlator)
            .field("refine_steps", &self.refine_steps)
            .finish()
    }
}

impl RotationSearch {
    /// A search for `height × width` images.
    pub fn new(height: usize, width: usize, cfg: CorrelatorConfig) -> Result<Self> {
        Ok(Self {
            correlator: Correlator::new(height, width, cfg)?,
            rotated: vec![0.0; height * width],
            refine_steps: 2,
            rotation_variance_scale: 10.0,
            derotated_translation_scale: 5.0,
        })
    }

    /// The inner translation correlator.
    pub fn correlator(&self) -> &Correlator {
        &self.correlator
    }

    /// Stores the reference (spectrum cached).
    pub fn set_reference(&mut self, image: &[f32]) -> Result<()> {
        self.correlator.set_reference(image)
    }

    /// The likelihood proxy of a candidate: the phase-correlation peak height in phase mode
    /// (a sharp function of θ), the cross-correlation at the peak in cross mode.
    fn score(&self, m: &TranslationMatch) -> f64 {
        match self.correlator.cfg.mode {
            CorrelationMode::Phase => m.peak,
            CorrelationMode::Cross => m.cross_at_peak,
        }
    }

    /// Per-cell residual variance in the units of [`Self::score`].
    fn score_noise(&self, m: &TranslationMatch) -> f64 {
        match self.correlator.cfg.mode {
            // Whitened images have unit energy: the residual of the difference per cell.
            CorrelationMode::Phase => {
                let n = (self.correlator.height() * self.correlator.width()) as f64;
                (2.0 * (1.0 - m.peak)).max(1e-9) / n
            }
            CorrelationMode::Cross => m.residual_var,
        }
    }

    fn eval(&mut self, image: &[f32], theta: f64) -> Result<TranslationMatch> {
        let (h, w) = (self.correlator.height(), self.correlator.width());
        rotate_bilinear(image, h, w, -theta, &mut self.rotated)?;
        let rotated = std::mem::take(&mut self.rotated);
        let r = self.correlator.match_image(&rotated);
        self.rotated = rotated;
        r
    }

    /// Searches `candidates_rad` (sorted, uniformly spaced, ≥ 1 value) for the rotation of
    /// `image` relative to the reference.
    pub fn match_image(&mut self, image: &[f32], candidates_rad: &[f64]) -> Result<RigidMatch> {
        if candidates_rad.is_empty() {
            return Err(K2piError::Empty { what: "candidates_rad".into() });
        }
        if let Some(i) = candidates_rad.iter().position(|v| !v.is_finite()) {
            return Err(K2piError::NonFinite { what: "candidates_rad".into(), index: i });
        }
        let mut best_i = 0;
        let mut best_score = f64::NEG_INFINITY;
        let mut scores = Vec::with_capacity(candidates_rad.len());
        for (i, &th) in candidates_rad.iter().enumerate() {
            let m = self.eval(image, th)?;
            let sc = self.score(&m);
            scores.push(sc);
            if sc > best_score {
                best_score = sc;
                best_i = i;
            }
        }
        let step = if candidates_rad.len() > 1 {
            (candidates_rad[candidates_rad.len() - 1] - candidates_rad[0]) / (candidates_rad.len() - 1) as f64
        } else {
            0.0
        };
        // Refinement: three-point fits around the estimate with a shrinking step; a
        // Gaussian (log-parabola) fit for the offset, the raw parabola for the curvature.
        let mut theta = candidates_rad[best_i];
        let mut s0 = best_score;
        let mut h = step / 2.0;
        let mut curvature = f64::NAN;
        let mut iters = 0;
        while h > 0.0 && iters < self.refine_steps + 4 {
            iters += 1;
            let mm = self.eval(image, theta - h)?;
            let sm = self.score(&mm);
            let mp = self.eval(image, theta + h)?;
            let sp = self.score(&mp);
            if sm > s0 || sp > s0 {
                // Not bracketed: move towards the better side, keep the step.
                if sm > sp {
                    theta -= h;
                    s0 = sm;
                } else {
                    theta += h;
                    s0 = sp;
                }
                continue;
            }
            let den = sm - 2.0 * s0 + sp;
            curvature = den / (h * h);
            let off = if sm > 0.0 && s0 > 0.0 && sp > 0.0 {
                let (lm, l0, lp) = (sm.ln(), s0.ln(), sp.ln());
                let d = lm - 2.0 * l0 + lp;
                if d < 0.0 { 0.5 * (lm - lp) / d } else { 0.0 }
            } else if den < 0.0 {
                0.5 * (sm - sp) / den
            } else {
                0.0
            };
            theta += h * off.clamp(-0.5, 0.5);
            if iters > self.refine_steps {
                break;
            }
            let mc = self.eval(image, theta)?;
            s0 = self.score(&mc);
            h /= 3.0;
        }
        let grid = [candidates_rad[0], candidates_rad[candidates_rad.len() - 1]];
        let m = self.eval(image, theta)?;
        // Translation measured after derotation: t' = R(−θ)·t  →  t = R(θ)·t'.
        let (s, c) = theta.sin_cos();
        let (tx, ty) = (c * m.dx_px - s * m.dy_px, s * m.dx_px + c * m.dy_px);
        let var_theta = if curvature.is_finite() && curvature < 0.0 {
            self.rotation_variance_scale * self.correlator.cfg.covariance_scale * self.score_noise(&m) / (-curvature)
        } else {
            // The peak is at the edge of the searched range or flat: as wide as the range.
            let span = (grid[1] - grid[0]).abs().max(step.abs()).max(1e-3);
            span * span
        };
        // Translation covariance rotated into the un-derotated axes (dy, dx order).
        let rt = Matrix2::new(c, s, -s, c); // maps (dy', dx') → (dy, dx)
        let cp = Matrix2::new(
            m.covariance_px2[0][0],
            m.covariance_px2[0][1],
            m.covariance_px2[1][0],
            m.covariance_px2[1][1],
        );
        let ct = rt * cp * rt.transpose() * self.derotated_translation_scale;
        Ok(RigidMatch {
            theta_rad: theta,
            dy_px: ty,
            dx_px: tx,
            psr: m.psr,
            accepted: m.accepted,
            covariance: [
                [var_theta, 0.0, 0.0],
                [0.0, ct[(0, 0)], ct[(0, 1)]],
                [0.0, ct[(1, 0)], ct[(1, 1)]],
            ],
        })
    }
}

/// Mean of the valid (non-NaN) cells of an image and their number. NaN marks an empty
/// cell; an infinity is an error naming its index, and an image with no valid cell is
/// `Empty`. Shared by the correlator and the Fourier–Mellin estimator.
pub(crate) fn valid_mean(image: &[f32], what: &str) -> Result<(f32, usize)> {
    let mut sum = 0.0f64;
    let mut valid = 0usize;
    for (i, &v) in image.iter().enumerate() {
        if v.is_nan() {
            continue;
        }
        if v.is_infinite() {
            return Err(K2piError::NonFinite { what: what.to_string(), index: i });
        }
        sum += v as f64;
        valid += 1;
    }
    if valid == 0 {
        return Err(K2piError::Empty { what: format!("{what} (every cell is empty/NaN)") });
    }
    Ok(((sum / valid as f64) as f32, valid))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A smooth random scene of Gaussian blobs, sampled at p − shift.
    fn scene(h: usize, w: usize, blobs: &[(f64, f64, f64)], dy: f64, dx: f64) -> Vec<f32> {
        let mut img = vec![0.0f32; h * w];
        for r in 0..h {
            for c in 0..w {
                let (y, x) = (r as f64 - dy, c as f64 - dx);
                let mut v = 0.0;
                for &(by, bx, a) in blobs {
                    let d2 = (y - by).powi(2) + (x - bx).powi(2);
                    if d2 < 30.0 {
                        v += a * (-d2 / (2.0 * 1.5 * 1.5)).exp();
                    }
                }
                img[r * w + c] = v as f32;
            }
        }
        img
    }

    fn blobs(rng: &mut Rng, n: usize, h: usize, w: usize) -> Vec<(f64, f64, f64)> {
        (0..n)
            .map(|_| (rng.uniform_range(-10.0, h as f64 + 10.0), rng.uniform_range(-10.0, w as f64 + 10.0), rng.uniform_range(0.5, 2.0)))
            .collect()
    }

    #[test]
    fn fft2_round_trip_and_naive_dft() {
        let (h, w) = (6, 8);
        let mut rng = Rng::new(3);
        let img: Vec<f32> = (0..h * w).map(|_| rng.normal() as f32).collect();
        let mut plan = Fft2Plan::new(h, w).unwrap();
        let mut spec = vec![Complex32::default(); plan.spectrum_len()];
        let mut buf = img.clone();
        plan.forward(&mut buf, &mut spec).unwrap();
        for ky in 0..h {
            for kx in 0..w / 2 + 1 {
                let (mut re, mut im) = (0.0f64, 0.0f64);
                for r in 0..h {
                    for c in 0..w {
                        let ph = -std::f64::consts::TAU * (ky as f64 * r as f64 / h as f64 + kx as f64 * c as f64 / w as f64);
                        re += img[r * w + c] as f64 * ph.cos();
                        im += img[r * w + c] as f64 * ph.sin();
                    }
                }
                let got = spec[kx * h + ky];
                assert!((got.re as f64 - re).abs() < 1e-4 && (got.im as f64 - im).abs() < 1e-4);
            }
        }
        let mut back = vec![0.0f32; h * w];
        plan.inverse(&mut spec, &mut back).unwrap();
        for (a, b) in img.iter().zip(&back) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn recovers_subpixel_shift_both_modes() {
        let (h, w) = (96, 128);
        let mut rng = Rng::new(11);
        let bl = blobs(&mut rng, 150, h, w);
        let a = scene(h, w, &bl, 0.0, 0.0);
        let b = scene(h, w, &bl, 3.3, -5.6);
        for mode in [CorrelationMode::Phase, CorrelationMode::Cross] {
            let mut c = Correlator::new(h, w, CorrelatorConfig { mode, ..Default::default() }).unwrap();
            c.set_reference(&a).unwrap();
            let m = c.match_image(&b).unwrap();
            assert!((m.dy_px - 3.3).abs() < 0.2 && (m.dx_px + 5.6).abs() < 0.2, "{mode:?} {m:?}");
            assert!(m.accepted, "{m:?}");
            assert!(m.covariance_px2[0][0] > 0.0 && m.covariance_px2[1][1] > 0.0);
        }
    }

    #[test]
    fn spectral_cross_matches_direct_sum_at_integer_shift() {
        let (h, w) = (32, 40);
        let mut rng = Rng::new(5);
        let a: Vec<f32> = (0..h * w).map(|_| rng.normal() as f32).collect();
        let b: Vec<f32> = (0..h * w).map(|_| rng.normal() as f32).collect();
        let mut c = Correlator::new(h, w, CorrelatorConfig { window: false, ..Default::default() }).unwrap();
        c.set_reference(&a).unwrap();
        c.match_image(&b).unwrap();
        let ma = a.iter().map(|&v| v as f64).sum::<f64>() / (h * w) as f64;
        let mb = b.iter().map(|&v| v as f64).sum::<f64>() / (h * w) as f64;
        for &(dy, dx) in &[(0i64, 0i64), (3, -2), (-7, 11)] {
            let (cc, ..) = c.spectral_derivatives(dy as f64, dx as f64);
            let mut direct = 0.0;
            for r in 0..h as i64 {
                for col in 0..w as i64 {
                    let rr = (r + dy).rem_euclid(h as i64) as usize;
                    let c2 = (col + dx).rem_euclid(w as i64) as usize;
                    direct += (a[r as usize * w + col as usize] as f64 - ma) * (b[rr * w + c2] as f64 - mb);
                }
            }
            assert!((cc - direct).abs() < 1e-3 * (1.0 + direct.abs()), "{cc} vs {direct}");
        }
    }

    #[test]
    fn unrelated_images_are_rejected() {
        let (h, w) = (128, 128);
        let mut rng = Rng::new(99);
        let a = scene(h, w, &blobs(&mut rng, 200, h, w), 0.0, 0.0);
        let b = scene(h, w, &blobs(&mut rng, 200, h, w), 0.0, 0.0);
        let mut c = Correlator::new(h, w, CorrelatorConfig::default()).unwrap();
        c.set_reference(&a).unwrap();
        let m = c.match_image(&b).unwrap();
        assert!(!m.accepted, "{m:?}");
    }

    #[test]
    fn rotation_search_recovers_rotation() {
        let (h, w) = (128, 128);
        let mut rng = Rng::new(21);
        let bl = blobs(&mut rng, 300, h, w);
        let a = scene(h, w, &bl, 0.0, 0.0);
        let theta = 2.6f64.to_radians();
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let (s, c) = theta.sin_cos();
        let moved: Vec<(f64, f64, f64)> = bl
            .iter()
            .map(|&(y, x, amp)| {
                let (px, py) = (x - cx, y - cy);
                (cy + s * px + c * py + 2.0, cx + c * px - s * py - 3.0, amp)
            })
            .collect();
        let b = scene(h, w, &moved, 0.0, 0.0);
        let mut rs = RotationSearch::new(h, w, CorrelatorConfig::default()).unwrap();
        rs.set_reference(&a).unwrap();
        let cands: Vec<f64> = (-5..=5).map(|d| (d as f64).to_radians()).collect();
        let m = rs.match_image(&b, &cands).unwrap();
        assert!((m.theta_rad - theta).abs() < 0.3f64.to_radians(), "{m:?}");
        assert!((m.dy_px - 2.0).abs() < 0.5 && (m.dx_px + 3.0).abs() < 0.5, "{m:?}");
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut c = Correlator::new(8, 8, CorrelatorConfig::default()).unwrap();
        assert!(c.match_image(&[0.0; 64]).is_err());
        assert!(c.set_reference(&[0.0; 10]).is_err());
        assert!(c.set_reference(&[f32::NAN; 64]).is_err());
        let mut v = vec![1.0f32; 64];
        v[3] = f32::INFINITY;
        assert!(c.set_reference(&v).is_err());
        assert!(Correlator::new(8, 7, CorrelatorConfig::default()).is_err());
    }
}
