//! Scan matching by FFT correlation: a [`Correlator`] with a cached reference spectrum,
//! sub-cell peak interpolation, a peak-shape covariance and a peak-to-sidelobe quality; and
//! a brute-force rotation search ([`RotationSearch`]). The 2-D FFT is [`crate::fft2`].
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
//!
//! Speed (one match = one forward and one inverse FFT): the mean removal and window are
//! applied while each row is loaded into the row FFT; the column FFT of the current image,
//! the cross-power spectrum and the inverse column FFT run column by column while the
//! column is in cache; the peak-to-sidelobe statistics take the surface's sum and sum of
//! squares from the spectrum (Parseval), so a **windowed search**
//! ([`Correlator::match_image_near`]) inverts only the rows it searches.

use nalgebra::{Matrix2, Matrix3};
use realfft::num_complex::Complex32;

use crate::error::{K2piError, Result};
use crate::fft2::ROW_BLOCK;
pub use crate::fft2::Fft2Plan;

/// A joint (rotation, translation) Newton step: `(δ_rad, dy'_px, dx'_px, covariance of the three)`.
type JointStep = (f64, f64, f64, Matrix3<f64>);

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

/// Where the peak is searched: the whole surface, or a box of shifts around a prior.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SearchRegion {
    /// Every shift (the surface is periodic: shifts up to ±H/2, ±W/2).
    Full,
    /// Integer shifts within `±max_shift_px` of the rounded prior `(dy_px, dx_px)`; only the
    /// surface rows this needs are computed.
    Near {
        /// Prior row shift (px).
        dy_px: f64,
        /// Prior column shift (px).
        dx_px: f64,
        /// Half-size of the searched box (px).
        max_shift_px: usize,
    },
}

/// FFT correlation of a current image against a stored reference whose spectrum is cached.
/// Plans and buffers are allocated once in [`Correlator::new`]; `match_image` allocates nothing.
pub struct Correlator {
    cfg: CorrelatorConfig,
    plan: Fft2Plan,
    win_rows: Vec<f32>,
    win_cols: Vec<f32>,
    ref_spec: Vec<Complex32>,
    ref_energy: f64,
    ref_valid: usize,
    has_reference: bool,
    cur_spec: Vec<Complex32>,
    cur_energy: f64,
    cur_valid: usize,
    /// The (whitened) cross-power spectrum, inverse-transformed along the columns in place.
    work_spec: Vec<Complex32>,
    /// `conj(ref)·cur` of the last match, real and imaginary parts (for the sub-cell Taylor
    /// expansion; split so that its reduction vectorises).
    cross_re: Vec<f32>,
    cross_im: Vec<f32>,
    /// Sum and sum of squares of the whole correlation surface of the last match (from the
    /// spectrum, Parseval).
    surface_sum: f64,
    surface_sum2: f64,
    surface: Vec<f32>,
    /// Which rows of `surface` hold the last match's values (the others are NaN).
    row_valid: Vec<bool>,
    row_want: Vec<bool>,
    rows: Vec<usize>,
    phasor_x: Vec<(f32, f32)>,
    omega_y: Vec<f32>,
    phasor_y_re: Vec<f32>,
    phasor_y_im: Vec<f32>,
    /// Spectra of the reference's first and second angular derivatives `D A`, `D² A` (the
    /// rotation about the image centre), computed on demand by
    /// [`Self::rotation_terms`]; empty until then, stale when `has_rot` is false.
    rot_spec: Vec<Complex32>,
    rot2_spec: Vec<Complex32>,
    /// The same, planar (re, im of `D A`, then of `D² A`), for the vectorised pass.
    rot_planar: [Vec<f32>; 4],
    has_rot: bool,
    /// Gradient (∂c/∂dy, ∂c/∂dx) of the cross-correlation at the last full match's shift.
    last_gradient: (f64, f64),
}

impl std::fmt::Debug for Correlator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Correlator")
            .field("height", &self.plan.height())
            .field("width", &self.plan.width())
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

/// `dst[c] = (src[c] − mean)·wr·wcol[c]`, 0 where `src` is NaN; returns `Σ dst²`: the
/// squares of the whole chunks of 8 summed in 8 f32 lanes (lane l: the values ≡ l mod 8, in
/// order), the lanes in f64, then the remainder's squares in f64, in order.
///
/// Two passes over the row (it is in L1): the element-wise values, then the lane sum of their
/// squares with one accumulator ([`lane_sum_squares`]); fused in one loop the compiler kept
/// the lanes scalar.
#[inline(always)]
fn fill_row(src: &[f32], wr: f32, wcol: &[f32], mean: f32, dst: &mut [f32]) -> f64 {
    let n = dst.len().min(src.len()).min(wcol.len());
    let (src, wcol, dst) = (&src[..n], &wcol[..n], &mut dst[..n]);
    for ((d, &v), &w) in dst.iter_mut().zip(src).zip(wcol) {
        let o = (v - mean) * (wr * w);
        *d = if v.is_nan() { 0.0 } else { o };
    }
    lane_sum_squares(dst)
}

/// [`fill_row`] in place (`row[c] = (row[c] − mean)·wr·wcol[c]`, 0 where NaN); returns
/// (`Σ row²` as [`fill_row`]'s, number of non-NaN cells).
#[inline(always)]
fn prepare_row_in_place(row: &mut [f32], wr: f32, wcol: &[f32], mean: f32) -> (f64, usize) {
    let n = row.len().min(wcol.len());
    let (row, wcol) = (&mut row[..n], &wcol[..n]);
    let mut k = 0u32;
    for (d, &w) in row.iter_mut().zip(wcol) {
        let v = *d;
        let ok = !v.is_nan();
        let o = (v - mean) * (wr * w);
        *d = if ok { o } else { 0.0 };
        k += u32::from(ok);
    }
    (lane_sum_squares(row), k as usize)
}

/// `Σ v²` of [`fill_row`]: whole chunks of 8 in 8 f32 lanes, the lanes summed in f64, then
/// the remainder in f64, in order.
#[inline(always)]
fn lane_sum_squares(v: &[f32]) -> f64 {
    const L: usize = 8;
    let mut acc = [0.0f32; L];
    let (chunks, rem) = v.as_chunks::<L>();
    for c in chunks {
        for l in 0..L {
            acc[l] += c[l] * c[l];
        }
    }
    let mut e: f64 = acc.iter().map(|&v| v as f64).sum();
    for &o in rem {
        e += (o as f64) * (o as f64);
    }
    e
}

/// Reads one value per 64-byte cache line of `v`, in order (brings it into cache).
#[inline(always)]
fn touch(v: &[f32]) -> f32 {
    let mut acc = 0.0f32;
    for x in v.iter().step_by(16) {
        acc += *x;
    }
    acc
}

/// Maximum of a slice (−∞ for an empty one; NaN values are skipped).
#[inline(always)]
fn slice_max(v: &[f32]) -> f32 {
    const L: usize = 8;
    let mut mx = [f32::NEG_INFINITY; L];
    let ch = v.chunks_exact(L);
    let rem = ch.remainder();
    for c in ch {
        for l in 0..L {
            mx[l] = if c[l] > mx[l] { c[l] } else { mx[l] };
        }
    }
    let mut m = mx.iter().fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    for &x in rem {
        m = if x > m { x } else { m };
    }
    m
}

/// Lanes of the spectral reductions: lane `l` of a column sum runs over the elements
/// `i ≡ l (mod TAYLOR_LANES)` in order; the caller sums the lanes in f64 afterwards.
const TAYLOR_LANES: usize = 8;

/// Elements per block of the lane kernels (a multiple of `TAYLOR_LANES`, so that an element
/// stays in its lane; the blocks' temporaries stay in L1).
const LANE_BLOCK: usize = 256;

/// `acc[l] += a[i]` over the lanes (`a.len()` a multiple of `TAYLOR_LANES`).
#[inline(always)]
fn lanes_add(acc: &mut [f32; TAYLOR_LANES], a: &[f32]) {
    for a8 in a.as_chunks::<TAYLOR_LANES>().0 {
        for l in 0..TAYLOR_LANES {
            acc[l] += a8[l];
        }
    }
}

/// `acc[l] += o[i]·a[i]` over the lanes.
#[inline(always)]
fn lanes_add_mul(acc: &mut [f32; TAYLOR_LANES], o: &[f32], a: &[f32]) {
    for (o8, a8) in o.as_chunks::<TAYLOR_LANES>().0.iter().zip(a.as_chunks::<TAYLOR_LANES>().0) {
        for l in 0..TAYLOR_LANES {
            acc[l] += o8[l] * a8[l];
        }
    }
}

/// `acc[l] += o[i]·(o[i]·a[i])` over the lanes.
#[inline(always)]
fn lanes_add_mul2(acc: &mut [f32; TAYLOR_LANES], o: &[f32], a: &[f32]) {
    for (o8, a8) in o.as_chunks::<TAYLOR_LANES>().0.iter().zip(a.as_chunks::<TAYLOR_LANES>().0) {
        for l in 0..TAYLOR_LANES {
            acc[l] += o8[l] * (o8[l] * a8[l]);
        }
    }
}

/// The column reduction of [`Correlator::spectral_taylor`]: with `u = x·p` (complex,
/// `x = xr + i·xi`, `p = pr + i·pi`) and `o = om`, per lane
/// `[Σ u.re, Σ u.im, Σ o·u.re, Σ o·u.im, Σ o·(o·u.re), Σ o·(o·u.im)]` over the whole chunks
/// of `TAYLOR_LANES` (the caller handles the remainder).
///
/// Speed: `u` is formed for a block of elements first (an element-wise loop, which the
/// compiler vectorises), then each sum runs as its own lane reduction over the block: one
/// 8-lane accumulator at a time is what the compiler vectorises across the lanes (six at
/// once, it packed across the six sums with scalar loads, the largest cost of a 1024² phase
/// correlation). Same operations on the same lanes in the same order as the one-pass
/// definition ([`taylor_lanes_scalar`], tested bit for bit).
#[inline(always)]
fn taylor_lanes(xr: &[f32], xi: &[f32], pr: &[f32], pi: &[f32], om: &[f32]) -> [[f32; TAYLOR_LANES]; 6] {
    let n = xr.len().min(xi.len()).min(pr.len()).min(pi.len()).min(om.len()) / TAYLOR_LANES * TAYLOR_LANES;
    let mut acc = [[0.0f32; TAYLOR_LANES]; 6];
    let (mut ur, mut ui) = ([0.0f32; LANE_BLOCK], [0.0f32; LANE_BLOCK]);
    let mut i0 = 0;
    while i0 < n {
        let m = LANE_BLOCK.min(n - i0);
        let span = i0..i0 + m;
        let (ur, ui) = (&mut ur[..m], &mut ui[..m]);
        for ((((r, i), &x), &y), (&p, &q)) in
            ur.iter_mut().zip(ui.iter_mut()).zip(&xr[span.clone()]).zip(&xi[span.clone()]).zip(pr[span.clone()].iter().zip(&pi[span.clone()]))
        {
            *r = x * p - y * q;
            *i = x * q + y * p;
        }
        let o = &om[span];
        let [a0, a1, a2, a3, a4, a5] = &mut acc;
        lanes_add(a0, ur);
        lanes_add(a1, ui);
        lanes_add_mul(a2, o, ur);
        lanes_add_mul(a3, o, ui);
        lanes_add_mul2(a4, o, ur);
        lanes_add_mul2(a5, o, ui);
        i0 += m;
    }
    acc
}

/// The column reduction of [`Correlator::rotation_terms`]: with `β = b·p` (complex), per lane
/// `[Σ Re(conj g₁·β), Σ Im(conj g₁·β), Σ o·Re(conj g₁·β), Σ o·Im(conj g₁·β), Σ Re(conj g₂·β),
/// Σ Im(conj g₂·β)]` (`g₁ = g[0] + i·g[1]`, `g₂ = g[2] + i·g[3]`, `p = q[0] + i·q[1]`,
/// `o = q[2]`) over the whole chunks of `TAYLOR_LANES`; blocked as [`taylor_lanes`]
/// (definition: [`rotation_lanes_scalar`], tested bit for bit).
#[inline(always)]
fn rotation_lanes(b: &[Complex32], g: [&[f32]; 4], q: [&[f32]; 3]) -> [[f32; TAYLOR_LANES]; 6] {
    let [g1r, g1i, g2r, g2i] = g;
    let [pr, pi, om] = q;
    let n = [g1r.len(), g1i.len(), g2r.len(), g2i.len(), pr.len(), pi.len(), om.len()].into_iter().fold(b.len(), usize::min);
    let n = n / TAYLOR_LANES * TAYLOR_LANES;
    let mut acc = [[0.0f32; TAYLOR_LANES]; 6];
    let mut t = [[0.0f32; LANE_BLOCK]; 4];
    let mut i0 = 0;
    while i0 < n {
        let m = LANE_BLOCK.min(n - i0);
        let span = i0..i0 + m;
        let [ur, ui, vr, vi] = &mut t;
        let (ur, ui, vr, vi) = (&mut ur[..m], &mut ui[..m], &mut vr[..m], &mut vi[..m]);
        let pq = pr[span.clone()].iter().zip(&pi[span.clone()]);
        let g1 = g1r[span.clone()].iter().zip(&g1i[span.clone()]);
        let g2 = g2r[span.clone()].iter().zip(&g2i[span.clone()]);
        for (((((r, i), (r2, i2)), bb), (&p, &s)), ((&ar, &ai), (&cr, &ci))) in ur
            .iter_mut()
            .zip(ui.iter_mut())
            .zip(vr.iter_mut().zip(vi.iter_mut()))
            .zip(&b[span.clone()])
            .zip(pq)
            .zip(g1.zip(g2))
        {
            let (re, im) = (bb.re, bb.im);
            let br = re * p - im * s;
            let bi = re * s + im * p;
            *r = ar * br + ai * bi;
            *i = ar * bi - ai * br;
            *r2 = cr * br + ci * bi;
            *i2 = cr * bi - ci * br;
        }
        let o = &om[span];
        let [a0, a1, a2, a3, a4, a5] = &mut acc;
        lanes_add(a0, ur);
        lanes_add(a1, ui);
        lanes_add_mul(a2, o, ur);
        lanes_add_mul(a3, o, ui);
        lanes_add(a4, vr);
        lanes_add(a5, vi);
        i0 += m;
    }
    acc
}

/// The one-pass definition of [`taylor_lanes`] (the reference of its test).
#[cfg(test)]
fn taylor_lanes_scalar(xr: &[f32], xi: &[f32], pr: &[f32], pi: &[f32], om: &[f32]) -> [[f32; TAYLOR_LANES]; 6] {
    const L: usize = TAYLOR_LANES;
    let mut acc = [[0.0f32; L]; 6];
    let n = xr.len() / L * L;
    for i in 0..n {
        let l = i % L;
        let ur = xr[i] * pr[i] - xi[i] * pi[i];
        let ui = xr[i] * pi[i] + xi[i] * pr[i];
        let our = om[i] * ur;
        let oui = om[i] * ui;
        acc[0][l] += ur;
        acc[1][l] += ui;
        acc[2][l] += our;
        acc[3][l] += oui;
        acc[4][l] += om[i] * our;
        acc[5][l] += om[i] * oui;
    }
    acc
}

/// The one-pass definition of [`rotation_lanes`] (the reference of its test).
#[cfg(test)]
fn rotation_lanes_scalar(b: &[Complex32], g: [&[f32]; 4], q: [&[f32]; 3]) -> [[f32; TAYLOR_LANES]; 6] {
    const L: usize = TAYLOR_LANES;
    let [g1r, g1i, g2r, g2i] = g;
    let [pr, pi, om] = q;
    let mut acc = [[0.0f32; L]; 6];
    let n = b.len() / L * L;
    for i in 0..n {
        let l = i % L;
        let (re, im) = (b[i].re, b[i].im);
        let br = re * pr[i] - im * pi[i];
        let bi = re * pi[i] + im * pr[i];
        let ur = g1r[i] * br + g1i[i] * bi;
        let ui = g1r[i] * bi - g1i[i] * br;
        acc[0][l] += ur;
        acc[1][l] += ui;
        acc[2][l] += om[i] * ur;
        acc[3][l] += om[i] * ui;
        acc[4][l] += g2r[i] * br + g2i[i] * bi;
        acc[5][l] += g2r[i] * bi - g2i[i] * br;
    }
    acc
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
            ref_spec: vec![Complex32::default(); ns],
            ref_energy: 0.0,
            ref_valid: 0,
            has_reference: false,
            cur_spec: vec![Complex32::default(); ns],
            cur_energy: 0.0,
            cur_valid: 0,
            work_spec: vec![Complex32::default(); ns],
            cross_re: vec![0.0; ns],
            cross_im: vec![0.0; ns],
            surface_sum: 0.0,
            surface_sum2: 0.0,
            surface: vec![f32::NAN; n],
            row_valid: vec![false; height],
            row_want: vec![false; height],
            rows: Vec::with_capacity(height),
            phasor_x: vec![(0.0, 0.0); width / 2 + 1],
            phasor_y_re: vec![0.0; height],
            phasor_y_im: vec![0.0; height],
            omega_y: (0..height)
                .map(|k| (std::f64::consts::TAU / height as f64 * signed_bin(k, height)) as f32)
                .collect(),
            rot_spec: Vec::new(),
            rot2_spec: Vec::new(),
            rot_planar: [Vec::new(), Vec::new(), Vec::new(), Vec::new()],
            has_rot: false,
            last_gradient: (0.0, 0.0),
            plan,
        })
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.plan.height()
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.plan.width()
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
    /// After a windowed match ([`Self::match_image_near`]) only the searched rows hold values;
    /// the others are NaN.
    pub fn surface(&self) -> &[f32] {
        &self.surface
    }

    /// Mean removal over valid cells, NaN → 0 and the window, fused into the row FFTs;
    /// `spec` receives the rows' spectra (columns not transformed yet). Returns
    /// (energy Σ v², number of valid cells).
    fn load_rows(
        plan: &mut Fft2Plan,
        win_rows: &[f32],
        win_cols: &[f32],
        image: &[f32],
        what: &str,
        spec: &mut [Complex32],
    ) -> Result<(f64, usize)> {
        let (h, w) = (plan.height(), plan.width());
        if image.len() != h * w {
            return Err(K2piError::shape(what, format!("{h}×{w} = {} values", h * w), image.len().to_string()));
        }
        // The valid mean, the window and the row FFTs' split and scatter at the CPU's level.
        crate::simd::dispatch_inline(
            #[inline(always)]
            || {
                let (mean, valid) = valid_mean_kernel(image, what)?;
                let mut energy = 0.0f64;
                plan.forward_rows(
                    #[inline(always)]
                    |r, row| {
                        let wr = win_rows.get(r).copied().unwrap_or(0.0);
                        energy += fill_row(&image[r * w..(r + 1) * w], wr, win_cols, mean, row);
                    },
                    spec,
                )?;
                Ok((energy, valid))
            },
        )
    }

    /// Stores `image` as the reference and caches its spectrum.
    pub fn set_reference(&mut self, image: &[f32]) -> Result<()> {
        let (e, v) = Self::load_rows(&mut self.plan, &self.win_rows, &self.win_cols, image, "reference", &mut self.ref_spec)?;
        self.plan.forward_columns(&mut self.ref_spec)?;
        self.ref_energy = e;
        self.ref_valid = v;
        self.has_reference = true;
        self.has_rot = false;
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
        self.cur_valid = 0;
        self.has_reference = true;
        self.has_rot = false;
        Ok(())
    }

    /// Matches `image` against the stored reference, searching every shift.
    pub fn match_image(&mut self, image: &[f32]) -> Result<TranslationMatch> {
        self.match_image_in(image, SearchRegion::Full)
    }

    /// Matches `image` searching only integer shifts within `±max_shift_px` of the prior
    /// `(prior_dy_px, prior_dx_px)` (rounded): the fast path when the motion is bounded. Only
    /// the surface rows of that box (plus the sidelobe exclusion margin) are inverse
    /// transformed; the PSR statistics are those of the whole surface (from the spectrum),
    /// so the result equals [`Self::match_image`]'s whenever the full-surface peak lies in the
    /// box. A true peak outside the box is not seen: the box's own maximum is returned and
    /// its PSR is what says whether it is a match.
    pub fn match_image_near(&mut self, image: &[f32], prior_dy_px: f64, prior_dx_px: f64, max_shift_px: usize) -> Result<TranslationMatch> {
        self.match_image_in(image, SearchRegion::Near { dy_px: prior_dy_px, dx_px: prior_dx_px, max_shift_px })
    }

    /// Matches `image` against the stored reference in a [`SearchRegion`].
    pub fn match_image_in(&mut self, image: &[f32], region: SearchRegion) -> Result<TranslationMatch> {
        self.match_internal(image, region, true)
    }

    /// The match; `full` = false stops after the integer peak and its 3-point fit (no Newton
    /// step, no covariance): the candidate score of a rotation search in phase mode.
    pub(crate) fn match_internal(&mut self, image: &[f32], region: SearchRegion, full: bool) -> Result<TranslationMatch> {
        if !self.has_reference {
            return Err(K2piError::invalid("Correlator.match", "no reference image is set"));
        }
        if let SearchRegion::Near { dy_px, dx_px, .. } = region
            && !(dy_px.is_finite() && dx_px.is_finite()) {
            return Err(K2piError::NonFinite { what: "prior shift".into(), index: 0 });
        }
        let (e, v) = Self::load_rows(&mut self.plan, &self.win_rows, &self.win_cols, image, "current", &mut self.cur_spec)?;
        self.cur_energy = e;
        self.cur_valid = v;
        self.correlate_columns()?;
        let (py, px, rect) = self.invert_rows(region)?;
        self.analyse_surface(py, px, rect, full)
    }

    /// [`Self::match_internal`] of `image` rotated by `theta_rad` ([`rotate_bilinear_with`]'s
    /// convention and values), the rotation fused into the row loading (no rotated image is
    /// stored). One difference: the mean removed is that of `image`'s valid cells, not of the
    /// rotated image's (the cells that leave the image are the window's corners).
    /// `image_mean`: `valid_mean(image)`'s mean when the caller has it (a rotation search
    /// evaluates the same image at several angles), else computed here.
    pub(crate) fn match_rotated(
        &mut self,
        image: &[f32],
        theta_rad: f64,
        region: SearchRegion,
        full: bool,
        scratch: &mut RotateScratch,
        image_mean: Option<f32>,
    ) -> Result<TranslationMatch> {
        if !self.has_reference {
            return Err(K2piError::invalid("Correlator.match", "no reference image is set"));
        }
        let (h, w) = (self.plan.height(), self.plan.width());
        if image.len() != h * w {
            return Err(K2piError::shape("current", format!("{h}×{w} = {} values", h * w), image.len().to_string()));
        }
        if !theta_rad.is_finite() {
            return Err(K2piError::NonFinite { what: "theta_rad".into(), index: 0 });
        }
        if h * w >= 1 << 23 || h.max(w) >= 1 << 20 {
            let mut rotated = vec![0.0f32; h * w];
            rotate_bilinear_with(image, h, w, theta_rad, &mut rotated, scratch)?;
            return self.match_internal(&rotated, region, full);
        }
        if let SearchRegion::Near { dy_px, dx_px, .. } = region
            && !(dy_px.is_finite() && dx_px.is_finite()) {
            return Err(K2piError::NonFinite { what: "prior shift".into(), index: 0 });
        }
        let mean = match image_mean {
            Some(m) => m,
            None => valid_mean(image, "current")?.0,
        };
        let sc = theta_rad.sin_cos();
        let (win_rows, win_cols) = (&self.win_rows, &self.win_cols);
        let mut energy = 0.0f64;
        let mut valid = 0usize;
        // The source rows a block of output rows reads (their centre row ± the slant).
        let (cy, cx) = ((h as f64 - 1.0) / 2.0, (w as f64 - 1.0) / 2.0);
        let slant = sc.0.abs() * cx + 2.0;
        let mut touched = 0usize;
        let plan = &mut self.plan;
        let cur_spec = &mut self.cur_spec;
        // The derotation, window and row FFTs' split and scatter at the CPU's level.
        crate::simd::dispatch_inline(
            #[inline(always)]
            || {
                plan.forward_rows(
                    #[inline(always)]
                    |r, row| {
                        if r % ROW_BLOCK == 0 {
                            // A rotated row reads short pieces of many source rows, which the hardware
                            // prefetcher does not follow; reading the block's source rows in order
                            // first (one value per cache line) brings them into cache at streaming speed.
                            let ys = [r as f64, (r + ROW_BLOCK) as f64].map(|y| cy + sc.1 * (y - cy));
                            let lo = (ys[0].min(ys[1]) - slant).floor().clamp(0.0, h as f64) as usize;
                            let hi = (ys[0].max(ys[1]) + slant).ceil().clamp(0.0, h as f64) as usize;
                            let lo = if sc.1 > 0.0 { lo.max(touched) } else { lo };
                            if hi > lo {
                                std::hint::black_box(touch(&image[lo * w..hi * w]));
                                touched = hi;
                            }
                        }
                        rotate_row(image, h, w, sc, r, row, scratch);
                        let wr = win_rows.get(r).copied().unwrap_or(0.0);
                        let (e, n) = prepare_row_in_place(row, wr, win_cols, mean);
                        energy += e;
                        valid += n;
                    },
                    cur_spec,
                )
            },
        )?;
        if valid == 0 {
            return Err(K2piError::Empty { what: "current (every cell is empty/NaN after the rotation)".into() });
        }
        self.cur_energy = energy;
        self.cur_valid = valid;
        self.correlate_columns()?;
        let (py, px, rect) = self.invert_rows(region)?;
        self.analyse_surface(py, px, rect, full)
    }

    /// Column FFT of the current spectrum, cross-power spectrum and inverse column FFT, one
    /// column at a time; also the surface's sum and sum of squares (Parseval).
    fn correlate_columns(&mut self) -> Result<()> {
        crate::simd::dispatch_inline(
            #[inline(always)]
            || self.correlate_columns_kernel(),
        )
    }

    #[inline(always)]
    fn correlate_columns_kernel(&mut self) -> Result<()> {
        let phase = self.cfg.mode == CorrelationMode::Phase;
        let (h, w) = (self.plan.height(), self.plan.width());
        let wc = self.plan.spectrum_width();
        let inv_n = 1.0 / (h * w) as f32;
        let mut sum2 = 0.0f64;
        let mut dc = 0.0f64;
        for kx in 0..wc {
            let span = kx * h..(kx + 1) * h;
            let cur = &mut self.cur_spec[span.clone()];
            self.plan.forward_column(cur)?;
            let cur = &self.cur_spec[span.clone()];
            let refc = &self.ref_spec[span.clone()];
            let work = &mut self.work_spec[span.clone()];
            let xr = &mut self.cross_re[span.clone()];
            let xi = &mut self.cross_im[span.clone()];
            // The sum of |whitened|² in L lanes (lane l: the elements ≡ l mod L, in order).
            const L: usize = 8;
            let mut lanes = [0.0f32; L];
            let n8 = h / L * L;
            let whiten = |re: f32, im: f32| -> f32 {
                let m2 = re * re + im * im;
                if phase {
                    let s = inv_n / m2.sqrt();
                    if m2 > 1e-30 { s } else { 0.0 }
                } else {
                    inv_n
                }
            };
            // Blocks: an element-wise loop (cross power, whitening; the compiler vectorises
            // it, the select without a branch), then the lane reduction of the block's
            // |whitened|² on its own (one accumulator: vectorised across the lanes).
            let mut e2 = [0.0f32; LANE_BLOCK];
            let mut i0 = 0;
            while i0 < n8 {
                let m = LANE_BLOCK.min(n8 - i0);
                let span = i0..i0 + m;
                let e2 = &mut e2[..m];
                for (((((a, b), o), r), i), e) in refc[span.clone()]
                    .iter()
                    .zip(&cur[span.clone()])
                    .zip(work[span.clone()].iter_mut())
                    .zip(xr[span.clone()].iter_mut())
                    .zip(xi[span.clone()].iter_mut())
                    .zip(e2.iter_mut())
                {
                    // conj(a)·b
                    let re = a.re * b.re + a.im * b.im;
                    let im = a.re * b.im - a.im * b.re;
                    *r = re;
                    *i = im;
                    let s = whiten(re, im);
                    let (or, oi) = (re * s, im * s);
                    *o = Complex32::new(or, oi);
                    *e = or * or + oi * oi;
                }
                lanes_add(&mut lanes, e2);
                i0 += m;
            }
            let mut acc: f32 = lanes.iter().sum();
            for i in n8..h {
                let (a, b) = (refc[i], cur[i]);
                let re = a.re * b.re + a.im * b.im;
                let im = a.re * b.im - a.im * b.re;
                xr[i] = re;
                xi[i] = im;
                let s = whiten(re, im);
                let o = Complex32::new(re * s, im * s);
                acc += o.re * o.re + o.im * o.im;
                work[i] = o;
            }
            if kx == 0 {
                dc = work[0].re as f64;
            }
            let weight = if kx == 0 || kx == w / 2 { 1.0 } else { 2.0 };
            sum2 += weight * acc as f64;
            self.plan.inverse_column(&mut self.work_spec[span])?;
        }
        let n = (h * w) as f64;
        self.surface_sum = n * dc;
        self.surface_sum2 = n * sum2;
        Ok(())
    }

    /// The row inverse for the rows `region` needs, into `surface`; returns the integer
    /// argmax (row, column) and the searched box (rows, columns as (start, length), wrapped).
    #[allow(clippy::type_complexity)]
    fn invert_rows(&mut self, region: SearchRegion) -> Result<(usize, usize, ((usize, usize), (usize, usize)))> {
        crate::simd::dispatch_inline(
            #[inline(always)]
            || self.invert_rows_kernel(region),
        )
    }

    #[allow(clippy::type_complexity)]
    #[inline(always)]
    fn invert_rows_kernel(&mut self, region: SearchRegion) -> Result<(usize, usize, ((usize, usize), (usize, usize)))> {
        let (h, w) = (self.plan.height(), self.plan.width());
        let e = self.cfg.sidelobe_exclusion_px.min(h / 4).min(w / 4) + 1;
        // Searched box: rows/columns as (start, length) modulo the size.
        let (rs, cs) = match region {
            SearchRegion::Full => ((0usize, h), (0usize, w)),
            SearchRegion::Near { dy_px, dx_px, max_shift_px } => {
                let s = max_shift_px;
                let span = |prior: f64, n: usize| -> (usize, usize) {
                    let len = 2 * s + 1;
                    if len + 2 * e >= n {
                        (0, n)
                    } else {
                        let c = (prior.round() as i64).rem_euclid(n as i64) as usize;
                        ((c + n - s % n) % n, len)
                    }
                };
                (span(dy_px, h), span(dx_px, w))
            }
        };
        self.rows.clear();
        if rs.1 == h {
            self.rows.extend(0..h);
        } else {
            // The box rows and the exclusion margin around them.
            let start = (rs.0 + h - e) % h;
            self.rows.extend((0..rs.1 + 2 * e).map(|i| (start + i) % h));
        }
        // Rows computed by the previous match but not now become NaN.
        let mut want = std::mem::take(&mut self.row_want);
        want.fill(false);
        for &r in &self.rows {
            want[r] = true;
        }
        for (r, (&valid, &wanted)) in self.row_valid.iter().zip(&want).enumerate().take(h) {
            if valid && !wanted {
                self.surface[r * w..(r + 1) * w].fill(f32::NAN);
            }
        }
        self.row_want = std::mem::replace(&mut self.row_valid, want);
        let surface = &mut self.surface;
        // Arg-max over the box: for the whole surface, fused into the row inverse while each
        // row is in L1 (the rows arrive in increasing order, so the first maximum in
        // row-major order wins as in the separate scan below, which a box uses).
        let whole = rs == (0, h) && cs == (0, w);
        let mut best_v = f32::NEG_INFINITY;
        let mut best = (0usize, 0usize);
        let mut finite = true;
        self.plan.inverse_rows_into(&self.work_spec, &self.rows, surface, |r, row| {
            if whole {
                // `slice_max` is never NaN: −∞ means the row holds no number.
                let m = slice_max(row);
                if m > best_v {
                    if let Some(j) = row.iter().position(|&x| x == m) {
                        best_v = m;
                        best = (r, j);
                    }
                } else if m == f32::NEG_INFINITY {
                    finite = false;
                }
            }
        })?;
        let box_rows = if whole { 0 } else { rs.1 };
        for i in 0..box_rows {
            let r = (rs.0 + i) % h;
            let row = &self.surface[r * w..(r + 1) * w];
            let segs: [(usize, usize); 2] = if cs.0 + cs.1 <= w {
                [(cs.0, cs.1), (0, 0)]
            } else {
                [(cs.0, w - cs.0), (0, cs.0 + cs.1 - w)]
            };
            for (c0, len) in segs {
                if len == 0 {
                    continue;
                }
                let seg = &row[c0..c0 + len];
                let m = slice_max(seg);
                if m > best_v {
                    // Located only in a row whose maximum beats the best so far.
                    if let Some(j) = seg.iter().position(|&x| x == m) {
                        best_v = m;
                        best = (r, c0 + j);
                    }
                } else if !(m > f32::NEG_INFINITY) {
                    finite = false;
                }
            }
        }
        if !(finite && best_v.is_finite() && self.surface_sum.is_finite() && self.surface_sum2.is_finite()) {
            return Err(K2piError::numerical("correlation", "the correlation surface is not finite"));
        }
        Ok((best.0, best.1, (rs, cs)))
    }

    fn analyse_surface(
        &mut self,
        py: usize,
        px: usize,
        _rect: ((usize, usize), (usize, usize)),
        full: bool,
    ) -> Result<TranslationMatch> {
        let (h, w) = (self.plan.height(), self.plan.width());
        let s = &self.surface;
        let best_v = s[py * w + px];
        let at = |r: isize, c: isize| -> f64 {
            let rr = r.rem_euclid(h as isize) as usize;
            let cc = c.rem_euclid(w as isize) as usize;
            s[rr * w + cc] as f64
        };
        // Sidelobe statistics outside the exclusion box (whole-surface sums from Parseval).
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
        let mean = (self.surface_sum - box_sum) / n_side;
        let var = ((self.surface_sum2 - box_sum2) / n_side - mean * mean).max(1e-30);
        let psr = (best_v as f64 - mean) / var.sqrt();

        // Sub-cell peak, one axis at a time.
        let c0 = best_v as f64;
        let phase = self.cfg.mode == CorrelationMode::Phase;
        let sub = |m1: f64, p1: f64| -> f64 {
            if phase {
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
        if !full {
            return Ok(TranslationMatch {
                dy_px: dy,
                dx_px: dx,
                peak: c0,
                psr,
                accepted: psr >= self.cfg.min_psr,
                cross_at_peak: f64::NAN,
                residual_var: f64::NAN,
                information: [[f64::NAN; 2]; 2],
                covariance_px2: [[f64::NAN; 2]; 2],
            });
        }

        // Newton steps on the cross-correlation c(t) (evaluated exactly from the spectra):
        // the sub-cell maximum of the likelihood, free of the interpolation bias of a 3-point fit.
        let (iy, ix) = (signed_bin(py, h), signed_bin(px, w));
        let mut taylor = self.spectral_taylor(dy, dx);
        let mut taylor_at = (dy, dx);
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
            taylor_at = (dy, dx);
            cross = taylor.0;
        }
        let (_, gy0, gx0, hyy, hxx, hxy) = taylor;
        // The gradient at the returned shift (second-order expansion from the last evaluation).
        let (ey, ex) = (dy - taylor_at.0, dx - taylor_at.1);
        self.last_gradient = (gy0 + hyy * ey + hxy * ex, gx0 + hxy * ey + hxx * ex);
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

    /// `out = FFT(D f)` for the image `f` whose spectrum is `spec`, where
    /// `D f = (y − c_y)·∂f/∂x − (x − c_x)·∂f/∂y` is the derivative of `f` rotated by `δ` about
    /// the centre (`f_δ(q) = f(c + R(−δ)(q − c))`) at `δ = 0`; the partial derivatives are
    /// spectral (`iω`; the Nyquist bins, whose derivative is not real, are dropped).
    #[inline(always)]
    fn angular_derivative(plan: &mut Fft2Plan, spec: &[Complex32], out: &mut [Complex32]) -> Result<()> {
        let (h, w) = (plan.height(), plan.width());
        let wc = plan.spectrum_width();
        let mut tmp = vec![Complex32::default(); spec.len()];
        let mut fx = vec![0.0f32; h * w];
        let mut fy = vec![0.0f32; h * w];
        let tx = std::f64::consts::TAU / w as f64;
        let ty = std::f64::consts::TAU / h as f64;
        let i_omega = |v: Complex32, om: f32| Complex32::new(-v.im * om, v.re * om);
        for kx in 0..wc {
            let om = if 2 * kx == w { 0.0 } else { (tx * kx as f64) as f32 };
            for ky in 0..h {
                tmp[kx * h + ky] = i_omega(spec[kx * h + ky], om);
            }
        }
        plan.inverse(&mut tmp, &mut fx)?;
        for kx in 0..wc {
            for ky in 0..h {
                let om = if 2 * ky == h { 0.0 } else { (ty * signed_bin(ky, h)) as f32 };
                tmp[kx * h + ky] = i_omega(spec[kx * h + ky], om);
            }
        }
        plan.inverse(&mut tmp, &mut fy)?;
        let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
        for r in 0..h {
            let yy = r as f32 - cy;
            for c in 0..w {
                let i = r * w + c;
                fx[i] = yy * fx[i] - (c as f32 - cx) * fy[i];
            }
        }
        plan.forward(&mut fx, out)
    }

    /// The terms of the joint rotation + translation Newton step at the sub-cell shift
    /// `(dy, dx)`, from the spectra of the last match (no FFT): with `A` the preprocessed
    /// reference, `B` the preprocessed current image and `S(δ, t) = Σ_q A_δ(q) B(q + t)` (`A`
    /// rotated by `δ` about the centre), returns `(∂S/∂δ, ∂²S/∂δ∂t_y, ∂²S/∂δ∂t_x, ∂²S/∂δ²)`
    /// at `δ = 0`: the cross-correlations of `D A` and `D² A` with `B`. The spectra of `D A`
    /// and `D² A` are computed once per reference (six FFTs) on the first call.
    pub(crate) fn rotation_terms(&mut self, dy: f64, dx: f64) -> Result<(f64, f64, f64, f64)> {
        crate::simd::dispatch_inline(
            #[inline(always)]
            || self.rotation_terms_kernel(dy, dx),
        )
    }

    #[inline(always)]
    fn rotation_terms_kernel(&mut self, dy: f64, dx: f64) -> Result<(f64, f64, f64, f64)> {
        if !self.has_reference || self.cur_valid == 0 {
            return Err(K2piError::invalid("rotation_terms", "needs a reference and a matched current image"));
        }
        let (h, w) = (self.plan.height(), self.plan.width());
        let wc = self.plan.spectrum_width();
        if !self.has_rot {
            let ns = self.plan.spectrum_len();
            self.rot_spec.resize(ns, Complex32::default());
            self.rot2_spec.resize(ns, Complex32::default());
            Self::angular_derivative(&mut self.plan, &self.ref_spec, &mut self.rot_spec)?;
            Self::angular_derivative(&mut self.plan, &self.rot_spec, &mut self.rot2_spec)?;
            let [g1r, g1i, g2r, g2i] = &mut self.rot_planar;
            *g1r = self.rot_spec.iter().map(|v| v.re).collect();
            *g1i = self.rot_spec.iter().map(|v| v.im).collect();
            *g2r = self.rot2_spec.iter().map(|v| v.re).collect();
            *g2i = self.rot2_spec.iter().map(|v| v.im).collect();
            self.has_rot = true;
        }
        let ty = std::f64::consts::TAU / h as f64;
        let tx = std::f64::consts::TAU / w as f64;
        for k in 0..h {
            let (s, c) = (ty * signed_bin(k, h) * dy).sin_cos();
            self.phasor_y_re[k] = c as f32;
            self.phasor_y_im[k] = s as f32;
        }
        let (mut s1, mut s1y, mut s1x, mut s2) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        const L: usize = TAYLOR_LANES;
        let chunks = h / L;
        for kx in 0..wc {
            let weight = if kx == 0 || (w % 2 == 0 && kx == w / 2) { 1.0 } else { 2.0 };
            let ox = tx * kx as f64;
            let (sx, cx) = (ox * dx).sin_cos();
            let span = kx * h..(kx + 1) * h;
            let g1 = &self.rot_spec[span.clone()];
            let g2 = &self.rot2_spec[span.clone()];
            let (g1r, g1i) = (&self.rot_planar[0][span.clone()], &self.rot_planar[1][span.clone()]);
            let (g2r, g2i) = (&self.rot_planar[2][span.clone()], &self.rot_planar[3][span.clone()]);
            let b = &self.cur_spec[span];
            // Z = Σ_ky conj(G)·B·e^{iω_y t_y} (and ω_y-weighted for ∂/∂t_y), in L lanes.
            let n8 = chunks * L;
            let acc = rotation_lanes(
                &b[..n8],
                [&g1r[..n8], &g1i[..n8], &g2r[..n8], &g2i[..n8]],
                [&self.phasor_y_re[..n8], &self.phasor_y_im[..n8], &self.omega_y[..n8]],
            );
            let mut z = [0.0f64; 6];
            for (zi, lanes) in z.iter_mut().zip(&acc) {
                *zi = lanes.iter().map(|&v| v as f64).sum();
            }
            for i in chunks * L..h {
                let (pr, pi) = (self.phasor_y_re[i] as f64, self.phasor_y_im[i] as f64);
                let bb = b[i];
                let (br, bi) = (bb.re as f64 * pr - bb.im as f64 * pi, bb.re as f64 * pi + bb.im as f64 * pr);
                let (a, a2) = (g1[i], g2[i]);
                let ur = a.re as f64 * br + a.im as f64 * bi;
                let ui = a.re as f64 * bi - a.im as f64 * br;
                let oy = self.omega_y[i] as f64;
                z[0] += ur;
                z[1] += ui;
                z[2] += oy * ur;
                z[3] += oy * ui;
                z[4] += a2.re as f64 * br + a2.im as f64 * bi;
                z[5] += a2.re as f64 * bi - a2.im as f64 * br;
            }
            // Column phasor e^{iω_x t_x}; Re and Im of the products.
            let re = |r: f64, i: f64| r * cx - i * sx;
            let im = |r: f64, i: f64| r * sx + i * cx;
            s1 += weight * re(z[0], z[1]);
            s1x -= weight * ox * im(z[0], z[1]);
            s1y -= weight * im(z[2], z[3]);
            s2 += weight * re(z[4], z[5]);
        }
        let n = (h * w) as f64;
        Ok((s1 / n, s1y / n, s1x / n, s2 / n))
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
        crate::simd::dispatch_inline(
            #[inline(always)]
            || self.spectral_taylor_kernel(dy, dx),
        )
    }

    #[inline(always)]
    fn spectral_taylor_kernel(&mut self, dy: f64, dx: f64) -> (f64, f64, f64, f64, f64, f64) {
        let (h, w) = (self.plan.height(), self.plan.width());
        let wc = w / 2 + 1;
        let ty = std::f64::consts::TAU / h as f64;
        let tx = std::f64::consts::TAU / w as f64;
        for k in 0..h {
            let (s, c) = (ty * signed_bin(k, h) * dy).sin_cos();
            self.phasor_y_re[k] = c as f32;
            self.phasor_y_im[k] = s as f32;
        }
        for (k, p) in self.phasor_x.iter_mut().enumerate() {
            let (s, c) = (tx * k as f64 * dx).sin_cos();
            *p = (c as f32, s as f32);
        }
        let mut c_sum = 0.0f64;
        let mut hyy = 0.0f64;
        let mut hxx = 0.0f64;
        let mut hxy = 0.0f64;
        let mut gy = 0.0f64;
        let mut gx = 0.0f64;
        const L: usize = TAYLOR_LANES;
        let chunks = h / L;
        let (pr_all, pi_all, om_all) = (&self.phasor_y_re[..chunks * L], &self.phasor_y_im[..chunks * L], &self.omega_y[..chunks * L]);
        for kx in 0..wc {
            // Hermitian weight: bins 1..W/2 (exclusive of Nyquist) stand for two bins.
            let weight = if kx == 0 || (w % 2 == 0 && kx == w / 2) { 1.0 } else { 2.0 };
            let ox = tx * kx as f64;
            let (pxr, pxi) = self.phasor_x[kx];
            let xr_col = &self.cross_re[kx * h..(kx + 1) * h];
            let xi_col = &self.cross_im[kx * h..(kx + 1) * h];
            // Column sums Z_m = Σ_ky ω_yᵐ · X · e^{iω_y t_y} (m = 0, 1, 2), in L lanes so that
            // the reduction vectorises; the column's e^{iω_x t_x} is applied once afterwards.
            let acc = taylor_lanes(&xr_col[..chunks * L], &xi_col[..chunks * L], pr_all, pi_all, om_all);
            let mut z = [0.0f64; 6];
            for (zi, lanes) in z.iter_mut().zip(&acc) {
                *zi = lanes.iter().map(|&v| v as f64).sum();
            }
            for ky in chunks * L..h {
                let (xr, xi) = (xr_col[ky], xi_col[ky]);
                let (pyr, pyi) = (self.phasor_y_re[ky], self.phasor_y_im[ky]);
                let ur = (xr * pyr - xi * pyi) as f64;
                let ui = (xr * pyi + xi * pyr) as f64;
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
    let mut taps = RotateScratch::default();
    rotate_bilinear_with(src, height, width, theta_rad, dst, &mut taps)
}

/// Per-row scratch of [`rotate_bilinear_with`]: kept in the signatures so that callers reuse
/// one; the taps are now computed in registers ([`RotateTaps::row_segment`]) and need none.
#[derive(Debug, Default, Clone)]
pub struct RotateScratch {
    _private: (),
}

/// [`rotate_bilinear`] with caller-owned scratch. The source coordinates are computed in f32
/// 8 columns at a time (floor and cell index by the 2²³ rounding trick, exact below 2²³
/// cells; larger images take an f64 path), and the bilinear taps of those 8 columns from
/// contiguous loads of the (at most three) source rows they touch.
pub fn rotate_bilinear_with(
    src: &[f32],
    height: usize,
    width: usize,
    theta_rad: f64,
    dst: &mut [f32],
    scratch: &mut RotateScratch,
) -> Result<()> {
    let _ = scratch;
    if src.len() != height * width || dst.len() != height * width {
        return Err(K2piError::shape(
            "rotate buffers",
            format!("{} values", height * width),
            format!("{} and {}", src.len(), dst.len()),
        ));
    }
    if height < 2 || width < 2 {
        return Err(K2piError::invalid("rotate", format!("need at least 2×2 cells, got {height}×{width}")));
    }
    if !theta_rad.is_finite() {
        return Err(K2piError::NonFinite { what: "theta_rad".into(), index: 0 });
    }
    if height * width >= 1 << 23 || height.max(width) >= 1 << 20 {
        rotate_bilinear_f64(src, height, width, theta_rad, dst);
        return Ok(());
    }
    // dst(q) = src(c + R(−θ)(q − c))
    let geom = RotateTaps::new(height, width, theta_rad.sin_cos());
    // Tiles of TILE_R rows × TILE_C columns: a rotated row reads a slanted line across many
    // source rows (one cache line and one page each); a tile's source footprint stays in L1.
    const TILE_R: usize = 16;
    const TILE_C: usize = 64;
    crate::simd::dispatch_inline(
        #[inline(always)]
        || {
            for r0 in (0..height).step_by(TILE_R) {
                for c0 in (0..width).step_by(TILE_C) {
                    let c1 = (c0 + TILE_C).min(width);
                    for r in r0..(r0 + TILE_R).min(height) {
                        geom.row_segment(src, r, c0, &mut dst[r * width + c0..r * width + c1]);
                    }
                }
            }
        },
    );
    Ok(())
}

/// The f32 source coordinates of a rotation about the image centre, shared by
/// [`rotate_bilinear_with`] and [`rotate_row`] so that both compute the same taps.
/// dst(q) = src(c + R(−θ)(q − c)): src x = cx + c·qx + s·qy, src y = cy − s·qx + c·qy, with
/// qx = col − cx, qy = row − cy. Valid for images below 2²³ cells and 2²⁰ per side.
#[derive(Clone, Copy)]
struct RotateTaps {
    cx: f64,
    cy: f64,
    s: f64,
    c: f64,
    sf: f32,
    cf: f32,
    hm: f32,
    wm: f32,
    xmax: f32,
    ymax: f32,
    wf: f32,
    width: usize,
}

impl RotateTaps {
    #[inline(always)]
    fn new(height: usize, width: usize, (s, c): (f64, f64)) -> Self {
        RotateTaps {
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            s,
            c,
            sf: s as f32,
            cf: c as f32,
            hm: (height - 1) as f32,
            wm: (width - 1) as f32,
            xmax: (width - 2) as f32,
            ymax: (height - 2) as f32,
            wf: width as f32,
            width,
        }
    }

    /// The f32 row origin (`base_x`, `base_y`) of output row `r`: the source point of column 0.
    #[inline(always)]
    fn base(&self, r: usize) -> (f32, f32) {
        let qy = r as f64 - self.cy;
        ((self.cx + self.s * qy - self.c * self.cx) as f32, (self.cy + self.c * qy + self.s * self.cx) as f32)
    }

    /// The tap of output column `col` of a row whose origin is `(base_x, base_y)`: the
    /// top-left source cell (x0, y0) of the 2×2 (clamped into the image so that every tap
    /// index is valid), the weights (fx, fy), the cell index, and whether the source point
    /// lies inside the image. (The reference the register kernel is tested against.)
    #[cfg(test)]
    fn tap(&self, base_x: f32, base_y: f32, col: usize) -> (f32, f32, f32, f32, u32, bool) {
        // x + ROUND − ROUND rounds x to an integer (|x| < 2²²); the low 23 mantissa bits of
        // n + 2²³ are the integer n (0 ≤ n < 2²³).
        const ROUND: f32 = 12_582_912.0; // 1.5·2²³
        const TWO23: f32 = 8_388_608.0;
        let colf = col as f32;
        let sx = base_x + self.cf * colf;
        let sy = base_y - self.sf * colf;
        let ok = sx >= 0.0 && sy >= 0.0 && sx <= self.wm && sy <= self.hm;
        // floor (an integer coordinate may round down by one: then the weight is 1),
        // clamped into the image so that every tap index is valid.
        let x0 = ((sx - 0.5) + ROUND) - ROUND;
        let y0 = ((sy - 0.5) + ROUND) - ROUND;
        let x0 = if x0 > 0.0 { x0 } else { 0.0 };
        let x0 = if x0 < self.xmax { x0 } else { self.xmax };
        let y0 = if y0 > 0.0 { y0 } else { 0.0 };
        let y0 = if y0 < self.ymax { y0 } else { self.ymax };
        let idx = ((y0 * self.wf + x0) + TWO23).to_bits() & 0x007F_FFFF;
        (x0, y0, sx - x0, sy - y0, idx, ok)
    }

    /// Output row `r`, columns `c0..c0 + out.len()` (`src` is the H×W source), straight
    /// into `out` with no scratch, [`COORD_BLOCK`] columns at a time in two passes: first the
    /// taps of every column of the block (source cell, weights, inside flag: branch-free lane
    /// loops over stack arrays, which vectorise without spilling), then the values **run by
    /// run**: a run is a stretch of columns whose top-left source cells are consecutive along
    /// one source row (a rotation by θ changes the source row every `1/|sin θ|` columns, so
    /// runs are 20–60 columns long at the pipeline's 1–3°), and its values are an element-wise
    /// loop over contiguous slices of two source rows, which the compiler vectorises (the
    /// previous 8-column chunks with per-lane row selects stayed scalar code at every level);
    /// a stretch of columns outside the image is filled with NaN. Every column does the same
    /// arithmetic as the scalar [`Self::tap`] and bilinear formula, so the values are those
    /// bit for bit (NaN where the source point is outside the image).
    #[inline(always)]
    fn row_segment(&self, src: &[f32], r: usize, c0: usize, out: &mut [f32]) {
        const B: usize = COORD_BLOCK;
        let width = self.width;
        let (base_x, base_y) = self.base(r);
        const ROUND: f32 = 12_582_912.0; // 1.5·2²³ (see `tap`)
        const TWO23: f32 = 8_388_608.0;
        let (cf, sf, wm, hm, xmax, ymax, wf) = (self.cf, self.sf, self.wm, self.hm, self.xmax, self.ymax, self.wf);
        let mut lane = [0.0f32; B];
        for (l, v) in lane.iter_mut().enumerate() {
            *v = l as f32;
        }
        let mut x0 = [0.0f32; B];
        let mut y0 = [0.0f32; B];
        let mut fx = [0.0f32; B];
        let mut fy = [0.0f32; B];
        let mut ok = [false; B];
        for (bi, ob) in out.chunks_mut(B).enumerate() {
            let col_b = c0 + bi * B;
            // Pass 1: `tap` for B columns ((col + l) as f32 is exact, as is col + l in f32).
            let colf0 = col_b as f32;
            for l in 0..B {
                let colf = colf0 + lane[l];
                let sx = base_x + cf * colf;
                let sy = base_y - sf * colf;
                let inside = sx >= 0.0 && sy >= 0.0 && sx <= wm && sy <= hm;
                let a = ((sx - 0.5) + ROUND) - ROUND;
                let b = ((sy - 0.5) + ROUND) - ROUND;
                let a = if a > 0.0 { a } else { 0.0 };
                let a = if a < xmax { a } else { xmax };
                let b = if b > 0.0 { b } else { 0.0 };
                let b = if b < ymax { b } else { ymax };
                x0[l] = a;
                y0[l] = b;
                fx[l] = sx - a;
                fy[l] = sy - b;
                ok[l] = inside;
            }
            let m = ob.len();
            // Pass 2 in sub-blocks: the whole block when it fits the contiguous-rows case below,
            // else pieces of 16 columns (which fit it up to ~7°).
            let step = if block_fits(&x0[..m], &y0[..m], &lane[..m]).is_some() { m } else { 16 };
            let mut lo = 0;
            while lo < m {
                let hi = (lo + step).min(m);
                let n = hi - lo;
                // The common case (a small rotation, away from the image's edges): the piece's
                // top-left cells are consecutive along the row and span at most three source
                // rows; every column's 2×2 comes from contiguous slices of the (at most four)
                // rows and a per-column row select: one element-wise loop, vectorised.
                if let Some((xa, ya, yb)) = block_fits(&x0[lo..hi], &y0[lo..hi], &lane[..n]) {
                    let i0 = (((ya * wf + xa) + TWO23).to_bits() & 0x007F_FFFF) as usize;
                    // Source rows ya .. ya + span + 1; a row no column can select (the span is
                    // below 2 or 1) is an alias of one that exists.
                    let j2 = if yb - ya >= 1.0 { 2 } else { 1 };
                    let j3 = if yb - ya >= 2.0 { 3 } else { j2 };
                    let row = |j: usize| src.get(i0 + j * width..i0 + j * width + n + 1);
                    if let (Some(r0), Some(r1), Some(r2), Some(r3)) = (row(0), row(1), row(j2), row(j3)) {
                        let (r0, r1, r2, r3) = (&r0[..n + 1], &r1[..n + 1], &r2[..n + 1], &r3[..n + 1]);
                        let (y0p, fxp, fyp, okp, op) = (&y0[lo..hi], &fx[lo..hi], &fy[lo..hi], &ok[lo..hi], &mut ob[lo..hi]);
                        for l in 0..n {
                            let d = y0p[l] - ya;
                            // Bitwise selects of loaded values (an `if` between slices became
                            // a select of pointers and a scalar load per column).
                            let m1 = 0u32.wrapping_sub(u32::from(d >= 1.0));
                            let m2 = 0u32.wrapping_sub(u32::from(d >= 2.0));
                            let pick = |a: f32, b: f32, c: f32| f32::from_bits((a.to_bits() & !m1) | (b.to_bits() & m1 & !m2) | (c.to_bits() & m2));
                            let (v00, v01) = (pick(r0[l], r1[l], r2[l]), pick(r0[l + 1], r1[l + 1], r2[l + 1]));
                            let (v10, v11) = (pick(r1[l], r2[l], r3[l]), pick(r1[l + 1], r2[l + 1], r3[l + 1]));
                            let top = v00 + fxp[l] * (v01 - v00);
                            let bot = v10 + fxp[l] * (v11 - v10);
                            let v = top + fyp[l] * (bot - top);
                            op[l] = if okp[l] { v } else { f32::NAN };
                        }
                        lo = hi;
                        continue;
                    }
                }
                // Otherwise: the values run by run.
                let mut k = lo;
                while k < hi {
                    let mut e = k + 1;
                    if !ok[k] {
                        while e < hi && !ok[e] {
                            e += 1;
                        }
                        ob[k..e].fill(f32::NAN);
                        k = e;
                        continue;
                    }
                    let (xa, ya) = (x0[k], y0[k]);
                    while e < hi && ok[e] && y0[e] == ya && x0[e] == xa + (e - k) as f32 {
                        e += 1;
                    }
                    let len = e - k;
                    let i0 = (((ya * wf + xa) + TWO23).to_bits() & 0x007F_FFFF) as usize;
                    // The run's two source rows (x0 ≤ W − 2 and y0 ≤ H − 2 after the clamp: in range).
                    if let (Some(top_row), Some(bot_row)) = (src.get(i0..i0 + len + 1), src.get(i0 + width..i0 + width + len + 1)) {
                        let (t0, t1, b0, b1) = (&top_row[..len], &top_row[1..], &bot_row[..len], &bot_row[1..]);
                        let (fxr, fyr) = (&fx[k..e], &fy[k..e]);
                        for (t, o) in ob[k..e].iter_mut().enumerate() {
                            let top = t0[t] + fxr[t] * (t1[t] - t0[t]);
                            let bot = b0[t] + fxr[t] * (b1[t] - b0[t]);
                            *o = top + fyr[t] * (bot - top);
                        }
                    } else {
                        ob[k..e].fill(f32::NAN);
                    }
                    k = e;
                }
                lo = hi;
            }
        }
    }
}

/// For a piece of a row's taps (`x0`, `y0`, `lane` = 0, 1, 2, …): `(x0[0], min y0, max y0)`
/// when the top-left cells are consecutive along the row and span at most three source rows
/// (y0 is monotonic along a row, either way).
#[inline(always)]
fn block_fits(x0: &[f32], y0: &[f32], lane: &[f32]) -> Option<(f32, f32, f32)> {
    let (&first, &last) = (y0.first()?, y0.last()?);
    let xa = *x0.first()?;
    let (ya, yb) = if last < first { (last, first) } else { (first, last) };
    let mut consecutive = true;
    for (&x, &l) in x0.iter().zip(lane) {
        consecutive &= x == xa + l;
    }
    (consecutive && x0.len() <= lane.len() && yb - ya <= 2.0).then_some((xa, ya, yb))
}

/// Columns whose taps [`RotateTaps::row_segment`] computes together.
const COORD_BLOCK: usize = 64;

/// Row `r` of [`rotate_bilinear_with`]'s output (`theta_rad` as there; same arithmetic, so the
/// same values), written into `out` (`width` values); returns whether the f32 path applied
/// (false: the image is too large for it and nothing was written).
#[inline(always)]
fn rotate_row(src: &[f32], height: usize, width: usize, sin_cos: (f64, f64), r: usize, out: &mut [f32], scratch: &mut RotateScratch) -> bool {
    let _ = scratch;
    if height * width >= 1 << 23 || height.max(width) >= 1 << 20 || height < 2 || width < 2 || out.len() < width || src.len() != height * width {
        return false;
    }
    RotateTaps::new(height, width, sin_cos).row_segment(src, r, 0, &mut out[..width]);
    true
}

/// The f64 path of [`rotate_bilinear_with`] for images of 2²⁴ cells or more.
fn rotate_bilinear_f64(src: &[f32], height: usize, width: usize, theta_rad: f64, dst: &mut [f32]) {
    let cx = (width as f64 - 1.0) / 2.0;
    let cy = (height as f64 - 1.0) / 2.0;
    let (s, c) = theta_rad.sin_cos();
    let (hm, wm) = (height as f64 - 1.0, width as f64 - 1.0);
    for r in 0..height {
        let qy = r as f64 - cy;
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
            let x0 = (sx as usize).min(width - 2);
            let y0 = (sy as usize).min(height - 2);
            let fx = (sx - x0 as f64) as f32;
            let fy = (sy - y0 as f64) as f32;
            let i = y0 * width + x0;
            let top = src[i] + fx * (src[i + 1] - src[i]);
            let bot = src[i + width] + fx * (src[i + width + 1] - src[i + width]);
            *out = top + fy * (bot - top);
        }
    }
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
/// phase-correlate it with the cached reference; keep the candidate whose score (phase peak
/// height; the cross-correlation at the peak in cross mode) is the largest, then refine on a
/// finer grid around it and fit a parabola. The rotation variance is
/// `scale · σ² / (−∂²s/∂θ²)` from that parabola.
///
/// Speed: candidate scores in phase mode stop at the integer peak (no Newton step, no
/// covariance); the coarse candidates search every shift, the refinement and the final
/// evaluation only shifts within [`RotationSearch::refine_window_px`] of the best coarse
/// candidate's peak (the peak moves by `|t|·Δθ` between nearby angles); all buffers are
/// reused. With [`RotationSearch::with_downsample`] the angle search runs on images averaged
/// over `f × f` blocks and only the final translation at full resolution.
pub struct RotationSearch {
    correlator: Correlator,
    rotated: Vec<f32>,
    rot_scratch: RotateScratch,
    /// The angle search on block-averaged images (`downsample` > 1), and the averaged image.
    coarse: Option<Box<RotationSearch>>,
    small: Vec<f32>,
    downsample: usize,
    /// Refinement iterations (three-point fits with a step shrinking by 3) after the coarse
    /// search (0 = a single fit).
    pub refine_steps: usize,
    /// Extra factor on the rotation variance on top of `covariance_scale`: the model
    /// (white residual) ignores that a derotated image is blurred by the interpolation;
    /// calibrated on synthetic speckled scenes (see `docs/slam.md`).
    pub rotation_variance_scale: f64,
    /// The same for the translation measured on the derotated (interpolated) image.
    pub derotated_translation_scale: f64,
    /// Half-size (px) of the shift box searched around the best coarse candidate's peak by
    /// the refinement and final evaluations (default 8; `usize::MAX` = every shift).
    pub refine_window_px: usize,
    /// After the final evaluation, one joint Newton step on (θ, t) at this level's
    /// resolution, from the spectra of the reference's angular derivatives (cached per
    /// reference) and of the final derotated image: the angle then comes from the full
    /// resolution even when the search ran on a coarse level, and the 3×3 covariance from the
    /// joint information (θ–t correlation included). Default: on with a downsample, off
    /// without (see `docs/slam.md`).
    pub rotation_newton: bool,
    /// Factor on the θ variance of the joint Newton step (on top of `covariance_scale`);
    /// calibrated on simulated speckled scenes (see `docs/slam.md`).
    pub newton_rotation_variance_scale: f64,
    /// The same for the translation block of the joint step (replaces
    /// `derotated_translation_scale` when the joint step is made).
    pub newton_translation_scale: f64,
    /// With the joint step and a downsample, the coarse level's refinement iterations (at most
    /// `refine_steps`): the joint steps take over the refinement (default 0: one three-point
    /// fit at half the candidate step).
    pub newton_coarse_refine_steps: usize,
    /// Score each candidate angle (phase mode) by the peak's amplitude at its sub-cell shift
    /// ([`subcell_peak_amplitude`]) instead of the surface's value at the integer peak. That
    /// value drops by up to 60 % as the shift moves off a cell centre, which pulls the angle
    /// towards the ones whose shift lands on whole cells: on a scene whose lines run along
    /// the grid, a lock of the rotation onto the grid (docs/pipeline.md, *Session 14*).
    /// Default off.
    pub subcell_score: bool,
    /// Derotate inside the row loading of the FFT ([`Correlator::match_rotated`]: the mean
    /// removed is the unrotated image's). On for the coarse level of a downsampled search.
    fused_derotation: bool,
    /// The valid mean of the image being searched (set for the duration of one
    /// `search_theta` with fused derotation: every candidate derotates the same image).
    image_mean: Option<f32>,
}

impl std::fmt::Debug for RotationSearch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RotationSearch")
            .field("correlator", &self.correlator)
            .field("refine_steps", &self.refine_steps)
            .field("downsample", &self.downsample)
            .finish()
    }
}

/// Result of the angle search on one level.
struct ThetaFit {
    theta: f64,
    var_theta: f64,
    /// The full evaluation (Newton step, covariance) at `theta`.
    m: TranslationMatch,
}

/// Averages `src` (H×W) over `f × f` blocks into `dst` ((H/f)×(W/f)); a block with an empty
/// (NaN) cell is empty.
pub(crate) fn block_average(src: &[f32], height: usize, width: usize, f: usize, dst: &mut [f32]) {
    crate::simd::dispatch_inline(
        #[inline(always)]
        || block_average_kernel(src, height, width, f, dst),
    )
}

/// [`block_average`] without the dispatch (for callers already inside one).
#[inline(always)]
fn block_average_kernel(src: &[f32], height: usize, width: usize, f: usize, dst: &mut [f32]) {
    let (hs, ws) = (height / f, width / f);
    let norm = 1.0 / (f * f) as f32;
    for (rs, out_row) in dst.chunks_exact_mut(ws).enumerate().take(hs) {
        out_row.fill(0.0);
        for r in rs * f..rs * f + f {
            let row = &src[r * width..r * width + ws * f];
            if f == 4 {
                // The pipeline's factor, with a constant block length (the same sums in the
                // same order as the general loop, unrolled).
                for (o, blk) in out_row.iter_mut().zip(row.chunks_exact(4)) {
                    *o += ((blk[0] + blk[1]) + blk[2]) + blk[3];
                }
                continue;
            }
            for (o, blk) in out_row.iter_mut().zip(row.chunks_exact(f)) {
                *o += blk.iter().sum::<f32>();
            }
        }
        for o in out_row.iter_mut() {
            *o *= norm;
        }
    }
}

impl RotationSearch {
    /// A search for `height × width` images.
    pub fn new(height: usize, width: usize, cfg: CorrelatorConfig) -> Result<Self> {
        Ok(Self {
            correlator: Correlator::new(height, width, cfg)?,
            rotated: vec![0.0; height * width],
            rot_scratch: RotateScratch::default(),
            coarse: None,
            small: Vec::new(),
            downsample: 1,
            refine_steps: 2,
            rotation_variance_scale: 10.0,
            derotated_translation_scale: 5.0,
            refine_window_px: 8,
            rotation_newton: false,
            newton_rotation_variance_scale: 60.0,
            newton_translation_scale: 1.5,
            newton_coarse_refine_steps: 0,
            subcell_score: false,
            fused_derotation: false,
            image_mean: None,
        })
    }

    /// A search whose angle search runs on images averaged over `factor × factor` blocks
    /// (`height`, `width` divisible by `factor`, `width/factor` even and ≥ 4); the final
    /// translation is matched at full resolution within `2·factor + 4` px of the coarse
    /// estimate. `factor` = 1 is [`Self::new`]. The rotation variance is the coarse level's
    /// (its calibration factors are those of [`Self::new`]; see `docs/slam.md`).
    pub fn with_downsample(height: usize, width: usize, cfg: CorrelatorConfig, factor: usize) -> Result<Self> {
        if factor == 0 {
            return Err(K2piError::out_of_range("downsample", factor, "≥ 1"));
        }
        let mut s = Self::new(height, width, cfg)?;
        if factor > 1 {
            if !height.is_multiple_of(factor) || !width.is_multiple_of(factor) {
                return Err(K2piError::invalid(
                    "downsample",
                    format!("the image size {height}×{width} must be divisible by the factor {factor}"),
                ));
            }
            let mut coarse = Self::new(height / factor, width / factor, cfg)?;
            coarse.fused_derotation = true;
            s.small = vec![0.0; (height / factor) * (width / factor)];
            s.coarse = Some(Box::new(coarse));
            s.downsample = factor;
            s.rotation_newton = true;
        }
        Ok(s)
    }

    /// Sets the joint Newton step's variance factors ([`Self::newton_rotation_variance_scale`],
    /// [`Self::newton_translation_scale`]); each must be finite and > 0 (an error naming it
    /// otherwise, and nothing is changed).
    pub fn set_newton_scales(&mut self, rotation_variance_scale: f64, translation_scale: f64) -> Result<()> {
        for (name, v) in [("newton_rotation_variance_scale", rotation_variance_scale), ("newton_translation_scale", translation_scale)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(K2piError::out_of_range(name, v, "finite and > 0"));
            }
        }
        self.newton_rotation_variance_scale = rotation_variance_scale;
        self.newton_translation_scale = translation_scale;
        Ok(())
    }

    /// The inner translation correlator (full resolution).
    pub fn correlator(&self) -> &Correlator {
        &self.correlator
    }

    /// The block-averaging factor of the angle search (1 = full resolution).
    pub fn downsample(&self) -> usize {
        self.downsample
    }

    /// Stores the reference (spectrum cached; also its block average with a downsample).
    pub fn set_reference(&mut self, image: &[f32]) -> Result<()> {
        self.correlator.set_reference(image)?;
        if let Some(c) = self.coarse.as_mut() {
            block_average(image, self.correlator.height(), self.correlator.width(), self.downsample, &mut self.small);
            c.correlator.set_reference(&self.small)?;
        }
        Ok(())
    }

    /// The likelihood proxy of a candidate: the phase-correlation peak height in phase mode
    /// (a sharp function of θ), the cross-correlation at the peak in cross mode.
    fn score(&self, m: &TranslationMatch) -> f64 {
        match self.correlator.cfg.mode {
            CorrelationMode::Phase if self.subcell_score => {
                subcell_peak_amplitude(self.correlator.surface(), self.correlator.height(), self.correlator.width(), m.dy_px, m.dx_px)
            }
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

    /// Derotates `image` by `theta` and matches it; `full` = false is a score-only evaluation
    /// (phase mode only: cross mode needs the Newton step for its score).
    fn eval(&mut self, image: &[f32], theta: f64, region: SearchRegion, full: bool) -> Result<TranslationMatch> {
        let full = full || self.correlator.cfg.mode == CorrelationMode::Cross;
        if self.fused_derotation {
            return self.correlator.match_rotated(image, -theta, region, full, &mut self.rot_scratch, self.image_mean);
        }
        let (h, w) = (self.correlator.height(), self.correlator.width());
        rotate_bilinear_with(image, h, w, -theta, &mut self.rotated, &mut self.rot_scratch)?;
        let rotated = std::mem::take(&mut self.rotated);
        let r = self.correlator.match_internal(&rotated, region, full);
        self.rotated = rotated;
        r
    }

    fn check_candidates(candidates_rad: &[f64]) -> Result<()> {
        if candidates_rad.is_empty() {
            return Err(K2piError::Empty { what: "candidates_rad".into() });
        }
        if let Some(i) = candidates_rad.iter().position(|v| !v.is_finite()) {
            return Err(K2piError::NonFinite { what: "candidates_rad".into(), index: i });
        }
        Ok(())
    }

    /// The angle search on this level's images.
    fn search_theta(&mut self, image: &[f32], candidates_rad: &[f64]) -> Result<ThetaFit> {
        self.image_mean = if self.fused_derotation { Some(valid_mean(image, "current")?.0) } else { None };
        let fit = self.search_theta_inner(image, candidates_rad);
        self.image_mean = None;
        fit
    }

    fn search_theta_inner(&mut self, image: &[f32], candidates_rad: &[f64]) -> Result<ThetaFit> {
        let mut best_i = 0;
        let mut best_score = f64::NEG_INFINITY;
        let mut best_peak = (0.0, 0.0);
        for (i, &th) in candidates_rad.iter().enumerate() {
            let m = self.eval(image, th, SearchRegion::Full, false)?;
            let sc = self.score(&m);
            if sc > best_score {
                best_score = sc;
                best_i = i;
                best_peak = (m.dy_px, m.dx_px);
            }
        }
        let near = SearchRegion::Near { dy_px: best_peak.0, dx_px: best_peak.1, max_shift_px: self.refine_window_px.min(1 << 20) };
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
        // After a move, the side moved away from is the previous centre: its score is known
        // (`known` = that angle and score, on the side of the flag `true` = below).
        let mut known: Option<(bool, f64, f64)> = None;
        while h > 0.0 && iters < self.refine_steps + 4 {
            iters += 1;
            let (tm, sm) = match known {
                Some((true, t, sc)) => (t, sc),
                _ => {
                    let t = theta - h;
                    (t, self.eval(image, t, near, false).map(|m| self.score(&m))?)
                }
            };
            let (tp, sp) = match known {
                Some((false, t, sc)) => (t, sc),
                _ => {
                    let t = theta + h;
                    (t, self.eval(image, t, near, false).map(|m| self.score(&m))?)
                }
            };
            known = None;
            if sm > s0 || sp > s0 {
                // Not bracketed: move towards the better side, keep the step.
                if sm > sp {
                    known = Some((false, theta, s0));
                    theta = tm;
                    s0 = sm;
                } else {
                    known = Some((true, theta, s0));
                    theta = tp;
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
            let mc = self.eval(image, theta, near, false)?;
            s0 = self.score(&mc);
            h /= 3.0;
        }
        let grid = [candidates_rad[0], candidates_rad[candidates_rad.len() - 1]];
        let m = self.eval(image, theta, near, true)?;
        let var_theta = if curvature.is_finite() && curvature < 0.0 {
            self.rotation_variance_scale * self.correlator.cfg.covariance_scale * self.score_noise(&m) / (-curvature)
        } else {
            // The peak is at the edge of the searched range or flat: as wide as the range.
            let span = (grid[1] - grid[0]).abs().max(step.abs()).max(1e-3);
            span * span
        };
        Ok(ThetaFit { theta, var_theta, m })
    }

    /// Searches `candidates_rad` (sorted, uniformly spaced, ≥ 1 value) for the rotation of
    /// `image` relative to the reference.
    pub fn match_image(&mut self, image: &[f32], candidates_rad: &[f64]) -> Result<RigidMatch> {
        Self::check_candidates(candidates_rad)?;
        let (h, w) = (self.correlator.height(), self.correlator.width());
        if image.len() != h * w {
            return Err(K2piError::shape("current", format!("{h}×{w} = {} values", h * w), image.len().to_string()));
        }
        let (theta, var_theta, m) = if let Some(coarse) = self.coarse.as_mut() {
            let f = self.downsample;
            // The angle search runs on the coarse level with this search's settings.
            coarse.refine_steps = if self.rotation_newton { self.newton_coarse_refine_steps.min(self.refine_steps) } else { self.refine_steps };
            coarse.refine_window_px = self.refine_window_px;
            coarse.rotation_variance_scale = self.rotation_variance_scale;
            coarse.newton_rotation_variance_scale = self.newton_rotation_variance_scale;
            coarse.newton_translation_scale = self.newton_translation_scale;
            coarse.subcell_score = self.subcell_score;
            // The full image's mean (for the final derotated match) in the same pass.
            let (mean, _) = block_average_and_mean(image, h, w, f, &mut self.small, "current")?;
            let fit = coarse.search_theta(&self.small, candidates_rad)?;
            // With the joint step: first on the coarse level (cheap), so that the full-resolution
            // step starts close (its linearisation error grows with the square of its step).
            let (theta_c, dy_c, dx_c) = match if self.rotation_newton { coarse.joint_newton(&fit.m)? } else { None } {
                Some((d, dy, dx, _)) => (fit.theta + d, dy, dx),
                None => (fit.theta, fit.m.dy_px, fit.m.dx_px),
            };
            let ff = f as f64;
            let near = SearchRegion::Near { dy_px: dy_c * ff, dx_px: dx_c * ff, max_shift_px: 2 * f + 4 };
            // (The translation Newton iterations stay: one joint step from the three-point fit
            // instead was measured less accurate, 0.02 px and 0.003° on the 1024² workload.)
            let m = self.correlator.match_rotated(image, -theta_c, near, true, &mut self.rot_scratch, Some(mean))?;
            (theta_c, fit.var_theta, m)
        } else {
            let fit = self.search_theta(image, candidates_rad)?;
            (fit.theta, fit.var_theta, fit.m)
        };
        if self.rotation_newton
            && let Some(j) = self.joint_newton(&m)? {
            return Ok(self.rigid(theta, j.0, j.1, j.2, j.3, &m));
        }
        // Translation measured after derotation: t' = R(−θ)·t  →  t = R(θ)·t'.
        let cp = Matrix2::new(
            m.covariance_px2[0][0],
            m.covariance_px2[0][1],
            m.covariance_px2[1][0],
            m.covariance_px2[1][1],
        ) * self.derotated_translation_scale;
        let cov = Matrix3::new(var_theta, 0.0, 0.0, 0.0, cp[(0, 0)], cp[(0, 1)], 0.0, cp[(1, 0)], cp[(1, 1)]);
        Ok(self.rigid(theta, 0.0, m.dy_px, m.dx_px, cov, &m))
    }

    /// The result for an image derotated by `theta` whose match is `(θ − theta = dtheta,
    /// t' = (dy', dx'))` with covariance `cov` of (dθ, dy', dx'): `t = R(theta)·t'`.
    fn rigid(&self, theta: f64, dtheta: f64, dy_d: f64, dx_d: f64, cov: Matrix3<f64>, m: &TranslationMatch) -> RigidMatch {
        let (s, c) = theta.sin_cos();
        let (tx, ty) = (c * dx_d - s * dy_d, s * dx_d + c * dy_d);
        // (dθ, dy', dx') → (θ, dy, dx): the translation block rotated into the un-derotated axes.
        let t = Matrix3::new(1.0, 0.0, 0.0, 0.0, c, s, 0.0, -s, c);
        let cv = t * cov * t.transpose();
        RigidMatch {
            theta_rad: theta + dtheta,
            dy_px: ty,
            dx_px: tx,
            psr: m.psr,
            accepted: m.accepted,
            covariance: [
                [cv[(0, 0)], cv[(0, 1)], cv[(0, 2)]],
                [cv[(1, 0)], cv[(1, 1)], cv[(1, 2)]],
                [cv[(2, 0)], cv[(2, 1)], cv[(2, 2)]],
            ],
        }
    }

    /// The joint Newton step on `S(δ, t) = Σ A_δ(q) B(q + t)` at the last (derotated) match
    /// `m` (`∂S/∂t` is the correlator's gradient at `m`'s shift, ≈ 0 after its Newton
    /// iterations): returns
    /// `(δ, dy', dx', covariance of (δ, dy', dx'))`, or None when the joint information is
    /// not positive definite or the step is larger than two cells at the image's edge (the
    /// linearisation does not hold: the caller keeps the search's own estimate).
    fn joint_newton(&mut self, m: &TranslationMatch) -> Result<Option<JointStep>> {
        if !(m.residual_var.is_finite() && m.information[0][0].is_finite()) {
            return Ok(None);
        }
        let (s1, s1y, s1x, s2) = self.correlator.rotation_terms(m.dy_px, m.dx_px)?;
        let i2 = m.information;
        let info = Matrix3::new(-s2, -s1y, -s1x, -s1y, i2[0][0], i2[0][1], -s1x, i2[1][0], i2[1][1]);
        let Some(chol) = info.cholesky() else { return Ok(None) };
        let inv = chol.inverse();
        let (gy, gx) = self.correlator.last_gradient;
        let step = inv * nalgebra::Vector3::new(s1, gy, gx);
        let radius = 0.5 * (self.correlator.height().max(self.correlator.width())) as f64;
        if !(step.iter().all(|v| v.is_finite()) && step[0].abs() * radius <= 2.0 && step[1].abs() <= 2.0 && step[2].abs() <= 2.0) {
            return Ok(None);
        }
        let mut cov = inv * (m.residual_var * self.correlator.cfg.covariance_scale);
        let d = [self.newton_rotation_variance_scale.sqrt(), self.newton_translation_scale.sqrt(), self.newton_translation_scale.sqrt()];
        for r in 0..3 {
            for k in 0..3 {
                cov[(r, k)] *= d[r] * d[k];
            }
        }
        Ok(Some((step[0], m.dy_px + step[1], m.dx_px + step[2], cov)))
    }
}

/// The amplitude of a phase-correlation peak at the sub-cell shift `(dy_px, dx_px)` (the
/// searched surface, row-major `h × w`, periodic): the energy of the 3 × 3 cells around the
/// integer peak divided by what a unit peak shifted by the same fraction puts there — the
/// Dirichlet kernel's `E(f) = Σ_{k=−1..1} sinc²(k − f)` per axis — square-rooted. For an ideal
/// peak it does not depend on the fraction (the integer cell's value alone falls to 0.41 at
/// half a cell in both axes). Non-finite cells (rows not computed) count as 0.
pub(crate) fn subcell_peak_amplitude(surface: &[f32], h: usize, w: usize, dy_px: f64, dx_px: f64) -> f64 {
    let (ry, rx) = (dy_px.round(), dx_px.round());
    let sinc = |x: f64| if x.abs() < 1e-12 { 1.0 } else { (std::f64::consts::PI * x).sin() / (std::f64::consts::PI * x) };
    let e1 = |f: f64| (-1..=1).map(|k| sinc(k as f64 - f).powi(2)).sum::<f64>();
    let mut e = 0.0;
    for dr in -1..=1isize {
        for dc in -1..=1isize {
            let r = (ry as isize + dr).rem_euclid(h as isize) as usize;
            let c = (rx as isize + dc).rem_euclid(w as isize) as usize;
            let v = surface[r * w + c] as f64;
            if v.is_finite() {
                e += v * v;
            }
        }
    }
    (e / (e1(dy_px - ry) * e1(dx_px - rx))).sqrt()
}

/// Mean of the valid (non-NaN) cells of an image and their number. NaN marks an empty
/// cell; an infinity is an error naming its index, and an image with no valid cell is
/// `Empty`. Shared by the correlator and the Fourier–Mellin estimator.
pub(crate) fn valid_mean(image: &[f32], what: &str) -> Result<(f32, usize)> {
    crate::simd::dispatch_inline(
        #[inline(always)]
        || valid_mean_kernel(image, what),
    )
}

/// [`valid_mean`] without the dispatch (for callers already inside one).
#[inline(always)]
fn valid_mean_kernel(image: &[f32], what: &str) -> Result<(f32, usize)> {
    let mut acc = MeanAcc::default();
    for block in image.chunks(MEAN_BLOCK) {
        acc.add(block);
    }
    acc.finish(image, what)
}

/// Values per f32 partial sum of [`valid_mean`] (f64 across blocks).
const MEAN_BLOCK: usize = 1024;

/// The running sums of [`valid_mean`], fed block by block in order ([`MEAN_BLOCK`] values
/// each, the last one shorter), so that a caller walking the image for another reason
/// (`block_average_and_mean`) gets the same mean bit for bit.
#[derive(Default)]
struct MeanAcc {
    sum: f64,
    valid: usize,
    any_inf: bool,
}

impl MeanAcc {
    /// Adds one block (f32 lanes, vectorised): the sum in 8 lanes (lane l: the values ≡ l mod
    /// 8, in order), then the NaN and ±∞ counts from the bit patterns in a second pass over the
    /// block (in L1; integer counts vectorise in any order, and one f32 accumulator per pass
    /// is what the compiler vectorises across the lanes).
    #[inline(always)]
    fn add(&mut self, block: &[f32]) {
        const L: usize = 8;
        let mut s = [0.0f32; L];
        let (chunks, rem) = block.as_chunks::<L>();
        for c in chunks {
            for l in 0..L {
                let v = c[l];
                s[l] += if v.is_nan() { 0.0 } else { v };
            }
        }
        let whole = &block[..chunks.len() * L];
        let (mut nan, mut inf) = (0u32, 0u32);
        for &v in whole {
            let a = v.to_bits() & 0x7fff_ffff;
            nan += u32::from(a > 0x7f80_0000);
            inf += u32::from(a == 0x7f80_0000);
        }
        let mut bs: f64 = s.iter().map(|&v| v as f64).sum();
        let mut bn: usize = whole.len() - nan as usize;
        for &v in rem {
            if !v.is_nan() {
                bs += v as f64;
                bn += 1;
                self.any_inf |= v.is_infinite();
            }
        }
        self.any_inf |= inf > 0;
        self.sum += bs;
        self.valid += bn;
    }

    /// The mean and the number of valid cells of `image` (the blocks added), or the error.
    fn finish(&self, image: &[f32], what: &str) -> Result<(f32, usize)> {
        if self.any_inf {
            let i = image.iter().position(|v| v.is_infinite()).unwrap_or(0);
            return Err(K2piError::NonFinite { what: what.to_string(), index: i });
        }
        if self.valid == 0 {
            return Err(K2piError::Empty { what: format!("{what} (every cell is empty/NaN)") });
        }
        Ok(((self.sum / self.valid as f64) as f32, self.valid))
    }
}

/// [`block_average`] and [`valid_mean`] of `src` in one pass over it (the same values as the
/// two calls: the mean's blocks are added in the same order while the block rows are in
/// cache) when `f · width` is a multiple of the mean's block, else the two calls.
pub(crate) fn block_average_and_mean(src: &[f32], height: usize, width: usize, f: usize, dst: &mut [f32], what: &str) -> Result<(f32, usize)> {
    crate::simd::dispatch_inline(
        #[inline(always)]
        || block_average_and_mean_kernel(src, height, width, f, dst, what),
    )
}

#[inline(always)]
fn block_average_and_mean_kernel(src: &[f32], height: usize, width: usize, f: usize, dst: &mut [f32], what: &str) -> Result<(f32, usize)> {
    let group = f * width;
    if !group.is_multiple_of(MEAN_BLOCK) || f == 0 || !height.is_multiple_of(f) || src.len() != height * width {
        let m = valid_mean_kernel(src, what)?;
        block_average_kernel(src, height, width, f, dst);
        return Ok(m);
    }
    let ws = width / f;
    let mut acc = MeanAcc::default();
    for (rs, rows) in src.chunks_exact(group).enumerate() {
        for block in rows.chunks_exact(MEAN_BLOCK) {
            acc.add(block);
        }
        if let Some(out) = dst.get_mut(rs * ws..(rs + 1) * ws) {
            block_average_kernel(rows, f, width, f, out);
        }
    }
    acc.finish(src, what)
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
    fn subcell_amplitude_of_an_ideal_peak_does_not_depend_on_the_shift() {
        // The surface of a pure sub-cell shift under phase correlation: the periodic Dirichlet
        // kernel D_n(k − f) in each axis (the inverse DFT of a unit phase ramp), peak 1.
        let (h, w) = (64usize, 96usize);
        let dirichlet = |k: f64, n: usize| {
            let x = std::f64::consts::PI * k;
            if (x / n as f64).sin().abs() < 1e-12 { 1.0 } else { x.sin() / (n as f64 * (x / n as f64).sin()) }
        };
        for &(y0, x0) in &[(3.0, -7.0), (3.25, -7.1), (-12.5, 20.5), (0.4, 0.3), (30.0, 47.45)] {
            let mut surf = vec![0.0f32; h * w];
            for r in 0..h {
                for c in 0..w {
                    surf[r * w + c] = (dirichlet(signed_bin(r, h) - y0, h) * dirichlet(signed_bin(c, w) - x0, w)) as f32;
                }
            }
            let a = subcell_peak_amplitude(&surf, h, w, y0, x0);
            assert!((a - 1.0).abs() < 0.03, "shift ({y0}, {x0}): amplitude {a}");
            // The integer cell's value is what the default score takes.
            let (r, c) = ((y0.round() as isize).rem_euclid(h as isize) as usize, (x0.round() as isize).rem_euclid(w as isize) as usize);
            let frac = (y0 - y0.round()).abs().max((x0 - x0.round()).abs());
            if frac >= 0.4 {
                assert!(surf[r * w + c] < 0.8, "{}", surf[r * w + c]);
            }
        }
        // Rows not computed (NaN) count as nothing.
        let mut surf = vec![f32::NAN; h * w];
        surf[5 * w + 7] = 0.5;
        assert!((subcell_peak_amplitude(&surf, h, w, 5.0, 7.0) - 0.5).abs() < 1e-6);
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
    fn fast_rotation_matches_the_f64_reference() {
        let (h, w) = (70, 96);
        let mut rng = Rng::new(8);
        let img: Vec<f32> = (0..h * w).map(|_| rng.normal() as f32).collect();
        let mut fast = vec![0.0f32; h * w];
        let mut slow = vec![0.0f32; h * w];
        let mut scratch = RotateScratch::default();
        for &th in &[0.0f64, 0.013, -0.4, 1.3, std::f64::consts::PI / 2.0, 3.0] {
            rotate_bilinear_with(&img, h, w, th, &mut fast, &mut scratch).unwrap();
            rotate_bilinear_f64(&img, h, w, th, &mut slow);
            let mut n_valid = 0;
            for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
                if b.is_nan() || a.is_nan() {
                    // Only cells exactly on the image border may differ in validity (f32 vs f64).
                    if a.is_nan() != b.is_nan() {
                        let (r, c) = (i / w, i % w);
                        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
                        let (sn, cs) = th.sin_cos();
                        let (qx, qy) = (c as f64 - cx, r as f64 - cy);
                        let (sx, sy) = (cx + cs * qx + sn * qy, cy - sn * qx + cs * qy);
                        let d = sx.min(sy).abs().min((sx - (w - 1) as f64).abs()).min((sy - (h - 1) as f64).abs());
                        assert!(d < 1e-3, "{th} ({r},{c}) {a} {b}");
                    }
                    continue;
                }
                n_valid += 1;
                assert!((a - b).abs() < 2e-4, "{th}: {a} vs {b} at {i}");
            }
            assert!(n_valid > h * w / 3);
        }
        assert!(rotate_bilinear(&img, h, w, f64::NAN, &mut fast).is_err());
        assert!(rotate_bilinear(&img[..10], h, w, 0.1, &mut fast).is_err());
    }

    #[test]
    fn register_taps_equal_the_scalar_bilinear_bit_for_bit() {
        // The run kernel (contiguous runs along a source row, NaN stretches outside) against
        // one scalar tap per pixel, for small angles (runs that end inside a block), exact
        // integer coordinates (θ = 0, ±π/2: ties of the rounding trick), large angles (runs of
        // one column), and widths that leave a partial block.
        for &(h, w) in &[(37usize, 53usize), (64, 64), (9, 131)] {
            let mut rng = Rng::new(31 + w as u64);
            let mut src: Vec<f32> = (0..h * w).map(|_| rng.normal() as f32).collect();
            src[3 * w + 7] = f32::NAN;
            for &th in &[0.0f64, 1e-3, -0.0174, 0.03, -0.11, 0.5, -1.2, std::f64::consts::FRAC_PI_2, 3.0, -std::f64::consts::PI] {
                let geom = RotateTaps::new(h, w, th.sin_cos());
                let mut out = vec![0.0f32; w];
                for r in 0..h {
                    for c0 in [0usize, 5] {
                        let seg = &mut out[c0..];
                        geom.row_segment(&src, r, c0, seg);
                        let (bx, by) = geom.base(r);
                        for (k, &got) in seg.iter().enumerate() {
                            let (_, _, fx, fy, idx, ok) = geom.tap(bx, by, c0 + k);
                            let i = idx as usize;
                            let top = src[i] + fx * (src[i + 1] - src[i]);
                            let bot = src[i + w] + fx * (src[i + w + 1] - src[i + w]);
                            let v = top + fy * (bot - top);
                            let want = if ok { v } else { f32::NAN };
                            assert!(got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()), "{h}×{w} θ={th} ({r},{}) {got} vs {want}", c0 + k);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn windowed_search_equals_the_full_search_near_the_peak() {
        let (h, w) = (96, 128);
        let mut rng = Rng::new(12);
        let bl = blobs(&mut rng, 200, h, w);
        let a = scene(h, w, &bl, 0.0, 0.0);
        let b = scene(h, w, &bl, 7.3, -11.6);
        let mut c = Correlator::new(h, w, CorrelatorConfig::default()).unwrap();
        c.set_reference(&a).unwrap();
        let full = c.match_image(&b).unwrap();
        // Direct surface statistics of the full search agree with the Parseval ones.
        let s = c.surface();
        let sum: f64 = s.iter().map(|&v| v as f64).sum();
        let sum2: f64 = s.iter().map(|&v| (v as f64) * (v as f64)).sum();
        assert!((sum - c.surface_sum).abs() < 1e-4 && (sum2 - c.surface_sum2).abs() < 1e-4 * sum2, "{sum} {sum2}");
        for &(py, px, r) in &[(6.0, -10.0, 4usize), (8.6, -12.2, 2), (0.0, 0.0, 20)] {
            let near = c.match_image_near(&b, py, px, r).unwrap();
            assert!((near.dy_px - full.dy_px).abs() < 1e-9 && (near.dx_px - full.dx_px).abs() < 1e-9, "{near:?} {full:?}");
            assert!((near.psr - full.psr).abs() < 1e-6 * full.psr);
            assert_eq!(near.accepted, full.accepted);
            let nan_rows = c.surface().chunks_exact(w).filter(|row| row[0].is_nan()).count();
            assert!(nan_rows > 0, "a windowed search computes only some rows");
        }
        // A window that misses the true peak finds no match.
        let off = c.match_image_near(&b, -30.0, 40.0, 5).unwrap();
        assert!(!off.accepted, "{off:?}");
        assert!(c.match_image_near(&b, f64::NAN, 0.0, 5).is_err());
        // Back to a full search: every row is valid again.
        c.match_image(&b).unwrap();
        assert!(c.surface().iter().all(|v| v.is_finite()));
    }

    #[test]
    fn downsampled_rotation_search_recovers_rotation() {
        let (h, w) = (256, 256);
        let mut rng = Rng::new(22);
        let bl = blobs(&mut rng, 1200, h, w);
        let a = scene(h, w, &bl, 0.0, 0.0);
        let theta = -1.7f64.to_radians();
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let (s, c) = theta.sin_cos();
        let moved: Vec<(f64, f64, f64)> = bl
            .iter()
            .map(|&(y, x, amp)| {
                let (px, py) = (x - cx, y - cy);
                (cy + s * px + c * py - 5.0, cx + c * px - s * py + 7.5, amp)
            })
            .collect();
        let b = scene(h, w, &moved, 0.0, 0.0);
        let cands: Vec<f64> = (-6..=6).map(|d| (d as f64 * 0.5).to_radians()).collect();
        for f in [1usize, 2, 4] {
            let mut rs = RotationSearch::with_downsample(h, w, CorrelatorConfig::default(), f).unwrap();
            rs.set_reference(&a).unwrap();
            let m = rs.match_image(&b, &cands).unwrap();
            assert!((m.theta_rad - theta).abs() < 0.15f64.to_radians(), "f={f} {m:?}");
            assert!((m.dy_px + 5.0).abs() < 0.3 && (m.dx_px - 7.5).abs() < 0.3, "f={f} {m:?}");
            assert!(m.accepted && m.covariance[0][0] > 0.0);
        }
        assert!(RotationSearch::with_downsample(h, w, CorrelatorConfig::default(), 3).is_err());
        assert!(RotationSearch::with_downsample(h, w, CorrelatorConfig::default(), 0).is_err());
    }

    #[test]
    fn fused_block_average_and_mean_equal_the_two_passes_bit_for_bit() {
        // 512 × 8 (f·W = 2048: the fused pass) and 36 × 20 (not a multiple: the two calls).
        for &(h, w, f) in &[(8usize, 512usize, 4usize), (36, 20, 2), (16, 1024, 4)] {
            let mut rng = Rng::new(70 + w as u64);
            let mut img: Vec<f32> = (0..h * w).map(|_| (rng.normal() * 3.0 + 1.0) as f32).collect();
            img[5] = f32::NAN;
            img[h * w - 3] = f32::NAN;
            let (mut a, mut b) = (vec![0.0f32; h * w / (f * f)], vec![0.0f32; h * w / (f * f)]);
            let fused = block_average_and_mean(&img, h, w, f, &mut a, "x").unwrap();
            let mean = valid_mean(&img, "x").unwrap();
            block_average(&img, h, w, f, &mut b);
            assert_eq!((fused.0.to_bits(), fused.1), (mean.0.to_bits(), mean.1), "{h}×{w}");
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "{h}×{w}");
            img[7] = f32::INFINITY;
            assert!(matches!(block_average_and_mean(&img, h, w, f, &mut a, "x"), Err(K2piError::NonFinite { index: 7, .. })));
        }
    }

    #[test]
    fn lane_kernels_equal_their_scalar_definition() {
        // The blocked kernels of the Newton and rotation-term passes against their one-pass
        // definitions, bit for bit: lengths below, at and across the block size, and with a
        // remainder that is not a whole chunk (ignored by both).
        let mut rng = Rng::new(77);
        for &n in &[8usize, 24, LANE_BLOCK, LANE_BLOCK + 8, 3 * LANE_BLOCK + 13, 1030] {
            let mut v = |s: f64| -> Vec<f32> { (0..n).map(|_| (s * rng.normal()) as f32).collect() };
            let (xr, xi, pr, pi, om) = (v(300.0), v(300.0), v(1.0), v(1.0), v(3.0));
            let (g1r, g1i, g2r, g2i) = (v(50.0), v(50.0), v(900.0), v(900.0));
            let b: Vec<Complex32> = xr.iter().zip(&xi).map(|(&r, &i)| Complex32::new(r, i)).collect();
            let bits = |a: [[f32; TAYLOR_LANES]; 6]| a.map(|r| r.map(f32::to_bits));
            assert_eq!(bits(taylor_lanes(&xr, &xi, &pr, &pi, &om)), bits(taylor_lanes_scalar(&xr, &xi, &pr, &pi, &om)), "taylor n={n}");
            let (g, q) = ([&g1r[..], &g1i, &g2r, &g2i], [&pr[..], &pi, &om]);
            assert_eq!(bits(rotation_lanes(&b, g, q)), bits(rotation_lanes_scalar(&b, g, q)), "rotation n={n}");
        }
    }

    #[test]
    fn valid_mean_equals_its_lane_definition_with_nan_and_inf() {
        // The per-block lane sums (lane l: the values ≡ l mod 8 of a block, in order; f64
        // across lanes and blocks; the remainder in f64), NaN excluded and counted out, ±∞ an
        // error: against that definition written out, bit for bit.
        let mut rng = Rng::new(91);
        let n = 3 * MEAN_BLOCK + 37;
        let mut img: Vec<f32> = (0..n).map(|_| (2.0 + rng.normal()) as f32).collect();
        for i in (0..n).step_by(13) {
            img[i] = f32::NAN;
        }
        let mut sum = 0.0f64;
        let mut valid = 0usize;
        for block in img.chunks(MEAN_BLOCK) {
            let whole = block.len() / 8 * 8;
            let mut lanes = [0.0f32; 8];
            for (i, &v) in block[..whole].iter().enumerate() {
                lanes[i % 8] += if v.is_nan() { 0.0 } else { v };
            }
            let mut bs: f64 = lanes.iter().map(|&v| v as f64).sum();
            for &v in &block[whole..] {
                if !v.is_nan() {
                    bs += v as f64;
                }
            }
            sum += bs;
            valid += block.iter().filter(|v| !v.is_nan()).count();
        }
        let (mean, count) = valid_mean(&img, "img").unwrap();
        assert_eq!(count, valid);
        assert_eq!(mean.to_bits(), ((sum / valid as f64) as f32).to_bits());
        for pos in [5usize, MEAN_BLOCK + 8, n - 2] {
            let mut bad = img.clone();
            bad[pos] = if pos % 2 == 0 { f32::NEG_INFINITY } else { f32::INFINITY };
            assert!(matches!(valid_mean(&bad, "img"), Err(K2piError::NonFinite { index, .. }) if index == pos), "inf at {pos}");
        }
        assert!(matches!(valid_mean(&[f32::NAN; 20], "img"), Err(K2piError::Empty { .. })));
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
