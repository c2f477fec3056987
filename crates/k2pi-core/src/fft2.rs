//! A planned 2-D real FFT of `f32` images (realfft along rows, rustfft along columns), built
//! once and reused, with the pieces exposed so that callers can fuse their own work into it
//! (a window applied while a row is loaded, a per-column operation between the forward and
//! the inverse column transforms, an inverse that produces only some rows).
//!
//! Conventions:
//! - Images are row-major (`height` rows × `width` columns, `width` even).
//! - The half spectrum is stored **transposed**: `spec[kx * height + ky]` for `kx` in
//!   `0..width/2+1` and `ky` in `0..height`, so that every column is contiguous.
//! - The forward transform is unnormalised; [`Fft2Plan::inverse`] divides by `H·W`
//!   (numpy's convention), the other inverse entry points do not.
//!
//! Speed: the row transforms run **two rows at a time** as one complex FFT (`z = x₁ + i·x₂`,
//! split afterwards by Hermitian symmetry: `X₁[k] = (Z[k] + conj Z[W−k])/2`,
//! `X₂[k] = (Z[k] − conj Z[W−k])/(2i)`; the inverse packs two half spectra the same way), in
//! blocks of [`ROW_BLOCK`] rows whose spectra are written into the transposed layout one block
//! at a time (every column receives `ROW_BLOCK` consecutive values, i.e. whole cache lines),
//! so the transpose costs no separate pass and none of the cache-set conflicts of a
//! power-of-two stride; the split is fused into that scatter. A `W`-point complex FFT of a
//! pair costs about half of two `W`-point real FFTs (realfft's post-processing is scalar).
//! Row and column transforms are rustfft's (AVX when the CPU has it, detected at run time).
//! The values agree with a real FFT to rounding (tested against an f64 DFT).

use std::sync::Arc;

use realfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

use crate::error::{K2piError, Result};

/// Rows transformed together before their spectra are scattered into columns.
pub const ROW_BLOCK: usize = 64;

/// A planned 2-D real FFT of `height × width` `f32` images, built once and reused.
///
/// The spectrum is stored **transposed**: `spec[kx * height + ky]` for `kx` in
/// `0..width/2+1` and `ky` in `0..height`, so that column FFTs are contiguous.
pub struct Fft2Plan {
    height: usize,
    width: usize,
    wc: usize,
    /// Complex `width`-point transforms of a pair of real rows.
    row_fwd: Arc<dyn Fft<f32>>,
    row_inv: Arc<dyn Fft<f32>>,
    col_fwd: Arc<dyn Fft<f32>>,
    col_inv: Arc<dyn Fft<f32>>,
    /// `ROW_BLOCK / 2` pair spectra (`width` used of each `bs`), row-major.
    block: Vec<Complex32>,
    /// Row stride of `block`: `width` rounded up to an odd number of cache lines, so that the
    /// block's rows fall in different cache sets (a stride near 4 KiB would alias).
    bs: usize,
    /// Two real rows (inputs of a forward pair transform, outputs of an inverse one).
    row_buf: Vec<f32>,
    row_buf2: Vec<f32>,
    row_scratch: Vec<Complex32>,
    col_scratch: Vec<Complex32>,
}

impl std::fmt::Debug for Fft2Plan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fft2Plan").field("height", &self.height).field("width", &self.width).finish()
    }
}

impl Fft2Plan {
    /// Plans the FFTs; `height`, `width` ≥ 4 and `width` even.
    pub fn new(height: usize, width: usize) -> Result<Self> {
        if height < 4 || width < 4 || !width.is_multiple_of(2) {
            return Err(K2piError::invalid(
                "image size",
                format!("height and width must be ≥ 4 and width even, got {height}×{width}"),
            ));
        }
        let mut cp = FftPlanner::<f32>::new();
        let row_fwd = cp.plan_fft_forward(width);
        let row_inv = cp.plan_fft_inverse(width);
        let col_fwd = cp.plan_fft_forward(height);
        let col_inv = cp.plan_fft_inverse(height);
        let wc = width / 2 + 1;
        let mut bs = width.div_ceil(8) * 8;
        if (bs / 8).is_multiple_of(2) {
            bs += 8;
        }
        let row_scratch_len = row_fwd.get_inplace_scratch_len().max(row_inv.get_inplace_scratch_len());
        let col_scratch_len = col_fwd.get_inplace_scratch_len().max(col_inv.get_inplace_scratch_len());
        Ok(Self {
            height,
            width,
            wc,
            row_fwd,
            row_inv,
            col_fwd,
            col_inv,
            block: vec![Complex32::default(); ROW_BLOCK / 2 * bs],
            bs,
            row_buf: vec![0.0; width],
            row_buf2: vec![0.0; width],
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

    /// Number of spectrum columns, `width/2 + 1`.
    pub fn spectrum_width(&self) -> usize {
        self.wc
    }

    /// Number of stored spectrum values: `(width/2 + 1) · height`.
    pub fn spectrum_len(&self) -> usize {
        self.wc * self.height
    }

    fn check_spec(&self, what: &str, spec: &[Complex32]) -> Result<()> {
        if spec.len() != self.height * self.wc {
            return Err(K2piError::shape(what, (self.height * self.wc).to_string(), spec.len().to_string()));
        }
        Ok(())
    }

    /// Forward transform. `image` (H·W) is used as scratch and destroyed; `spec` receives
    /// the transposed half spectrum.
    pub fn forward(&mut self, image: &mut [f32], spec: &mut [Complex32]) -> Result<()> {
        let (h, w) = (self.height, self.width);
        if image.len() != h * w {
            return Err(K2piError::shape("fft2 image", (h * w).to_string(), image.len().to_string()));
        }
        // The split-and-scatter at the CPU's level (bit-identical on every level).
        crate::simd::dispatch_inline(
            #[inline(always)]
            || self.forward_rows(|r, row| row.copy_from_slice(&image[r * w..(r + 1) * w]), spec),
        )?;
        self.forward_columns(spec)
    }

    /// The row half of the forward transform: `fill(r, row)` writes image row `r` (`width`
    /// values) into `row`; the rows' half spectra land in `spec` (transposed layout), not
    /// yet transformed along the columns (see [`Self::forward_columns`] /
    /// [`Self::forward_column`]).
    ///
    /// `#[inline(always)]`: the split-and-scatter loop (and `fill`) are compiled into the
    /// caller, so a caller inside [`crate::simd::dispatch`] gets them at its level.
    #[inline(always)]
    pub fn forward_rows<F: FnMut(usize, &mut [f32])>(&mut self, mut fill: F, spec: &mut [Complex32]) -> Result<()> {
        self.check_spec("fft2 spectrum", spec)?;
        let (h, w, bs) = (self.height, self.width, self.bs);
        let mut r0 = 0;
        while r0 < h {
            let nb = ROW_BLOCK.min(h - r0);
            let np = nb.div_ceil(2);
            for p in 0..np {
                // Rows r0 + 2p (real part) and r0 + 2p + 1 (imaginary part; zero past the end).
                fill(r0 + 2 * p, &mut self.row_buf);
                let z = &mut self.block[p * bs..p * bs + w];
                if 2 * p + 1 < nb {
                    fill(r0 + 2 * p + 1, &mut self.row_buf2);
                    for ((zz, &a), &b) in z.iter_mut().zip(&self.row_buf).zip(&self.row_buf2) {
                        *zz = Complex32::new(a, b);
                    }
                } else {
                    for (zz, &a) in z.iter_mut().zip(&self.row_buf) {
                        *zz = Complex32::new(a, 0.0);
                    }
                }
                self.row_fwd.process_with_scratch(z, &mut self.row_scratch);
            }
            // Split each pair and scatter the block: every column receives `nb` consecutive values.
            let pairs = nb / 2;
            for (kx, col) in spec.chunks_exact_mut(h).enumerate() {
                let kn = (w - kx) % w;
                let dst = &mut col[r0..r0 + nb];
                for (p, d) in dst.chunks_exact_mut(2).enumerate().take(pairs) {
                    let (a, c) = (self.block[p * bs + kx], self.block[p * bs + kn]);
                    d[0] = Complex32::new(0.5 * (a.re + c.re), 0.5 * (a.im - c.im));
                    d[1] = Complex32::new(0.5 * (a.im + c.im), 0.5 * (c.re - a.re));
                }
                if nb % 2 == 1 {
                    let p = pairs;
                    let (a, c) = (self.block[p * bs + kx], self.block[p * bs + kn]);
                    dst[nb - 1] = Complex32::new(0.5 * (a.re + c.re), 0.5 * (a.im - c.im));
                }
            }
            r0 += nb;
        }
        Ok(())
    }

    /// Forward FFT of every column of `spec` (after [`Self::forward_rows`]).
    pub fn forward_columns(&mut self, spec: &mut [Complex32]) -> Result<()> {
        self.check_spec("fft2 spectrum", spec)?;
        self.col_fwd.process_with_scratch(spec, &mut self.col_scratch);
        Ok(())
    }

    /// Forward FFT of one column (`height` values).
    pub fn forward_column(&mut self, column: &mut [Complex32]) -> Result<()> {
        if column.len() != self.height {
            return Err(K2piError::shape("fft2 column", self.height.to_string(), column.len().to_string()));
        }
        self.col_fwd.process_with_scratch(column, &mut self.col_scratch);
        Ok(())
    }

    /// Inverse FFT of one column (`height` values), unnormalised.
    pub fn inverse_column(&mut self, column: &mut [Complex32]) -> Result<()> {
        if column.len() != self.height {
            return Err(K2piError::shape("fft2 column", self.height.to_string(), column.len().to_string()));
        }
        self.col_inv.process_with_scratch(column, &mut self.col_scratch);
        Ok(())
    }

    /// Inverse FFT of every column of `spec`, unnormalised.
    pub fn inverse_columns(&mut self, spec: &mut [Complex32]) -> Result<()> {
        self.check_spec("ifft2 spectrum", spec)?;
        self.col_inv.process_with_scratch(spec, &mut self.col_scratch);
        Ok(())
    }

    /// The row half of the inverse transform, for the image rows listed in `rows` only
    /// (any order, each `< height`): `spec` must already be inverse-transformed along the
    /// columns ([`Self::inverse_columns`]); `sink(r, row)` receives image row `r`
    /// (`width` values, unnormalised). `spec` is not modified.
    #[inline(always)]
    pub fn inverse_rows<F: FnMut(usize, &[f32])>(&mut self, spec: &[Complex32], rows: &[usize], sink: F) -> Result<()> {
        self.inverse_rows_impl(spec, rows, None, sink)
    }

    /// [`Self::inverse_rows`] writing each row straight into its place in `image` (H·W,
    /// row-major; the other rows are left as they are), then calling `after(r, row)` with
    /// the written row: the same values bit for bit, without the copy out of a row buffer.
    #[inline(always)]
    pub fn inverse_rows_into<F: FnMut(usize, &[f32])>(&mut self, spec: &[Complex32], rows: &[usize], image: &mut [f32], after: F) -> Result<()> {
        let (h, w) = (self.height, self.width);
        if image.len() != h * w {
            return Err(K2piError::shape("ifft2 image", (h * w).to_string(), image.len().to_string()));
        }
        self.inverse_rows_impl(spec, rows, Some(image), after)
    }

    #[inline(always)]
    fn inverse_rows_impl<F: FnMut(usize, &[f32])>(&mut self, spec: &[Complex32], rows: &[usize], mut image: Option<&mut [f32]>, mut sink: F) -> Result<()> {
        self.check_spec("ifft2 spectrum", spec)?;
        let h = self.height;
        if let Some(&bad) = rows.iter().find(|&&r| r >= h) {
            return Err(K2piError::out_of_range("row", bad as f64, format!("< {h}")));
        }
        // Rows are always transformed in the pairs (2j, 2j + 1) (the last row of an odd height
        // with zero), whichever rows are asked for, so that a row's values do not depend on
        // which other rows are computed (a windowed search equals the full one bit for bit).
        // A group: (pair base row, want the even row, want the odd row).
        let mut group = [(0usize, false, false); ROW_BLOCK / 2];
        let mut ng = 0;
        for &r in rows {
            let base = r & !1;
            let odd = r & 1 == 1;
            if let Some(g) = group[..ng].iter_mut().find(|g| g.0 == base) {
                if odd { g.2 = true } else { g.1 = true }
                continue;
            }
            if ng == group.len() {
                self.inverse_pairs(spec, &group[..ng], image.as_deref_mut(), &mut sink);
                ng = 0;
            }
            group[ng] = (base, !odd, odd);
            ng += 1;
        }
        if ng > 0 {
            self.inverse_pairs(spec, &group[..ng], image, &mut sink);
        }
        Ok(())
    }

    /// The row inverse of the pairs `(base, want_even, want_odd)` (at most `ROW_BLOCK / 2`).
    #[inline(always)]
    fn inverse_pairs<F: FnMut(usize, &[f32])>(&mut self, spec: &[Complex32], group: &[(usize, bool, bool)], image: Option<&mut [f32]>, sink: &mut F) {
        let (h, w, wc, bs) = (self.height, self.width, self.wc, self.bs);
        let np = group.len();
        let b0 = group[0].0;
        // Consecutive pairs with both rows inside the image: one contiguous slice per column.
        let contiguous = group.iter().enumerate().all(|(p, g)| g.0 == b0 + 2 * p) && b0 + 2 * np <= h;
        // Gather the pairs' row spectra from the columns, two rows per complex row:
        // Z[k] = Y₁[k] + i·Y₂[k], Z[W−k] = conj Y₁[k] + i·conj Y₂[k]. A real signal has real DC
        // and Nyquist bins (rounding leaves a tiny imaginary part: dropped).
        for (kx, col) in spec.chunks_exact(h).enumerate() {
            let kn = (w - kx) % w;
            let edge = kx == 0 || kx == wc - 1;
            let block = &mut self.block;
            let mut put = |p: usize, y1: Complex32, y2: Complex32| {
                let (y1, y2) = if edge { (Complex32::new(y1.re, 0.0), Complex32::new(y2.re, 0.0)) } else { (y1, y2) };
                block[p * bs + kx] = Complex32::new(y1.re - y2.im, y1.im + y2.re);
                block[p * bs + kn] = Complex32::new(y1.re + y2.im, y2.re - y1.im);
            };
            if contiguous {
                for (p, y) in col[b0..b0 + 2 * np].chunks_exact(2).enumerate() {
                    put(p, y[0], y[1]);
                }
            } else {
                for (p, g) in group.iter().enumerate() {
                    let y2 = if g.0 + 1 < h { col[g.0 + 1] } else { Complex32::default() };
                    put(p, col[g.0], y2);
                }
            }
        }
        let mut image = image;
        for (p, g) in group.iter().enumerate() {
            let z = &mut self.block[p * bs..p * bs + w];
            self.row_inv.process_with_scratch(z, &mut self.row_scratch);
            let odd = g.2 && g.0 + 1 < h;
            if let Some(img) = image.as_deref_mut() {
                // Straight into the image rows (both in one pass when both are wanted).
                let (even_row, odd_row) = img[g.0 * w..].split_at_mut(w);
                match (g.1, odd) {
                    (true, true) => {
                        for ((a, b), v) in even_row.iter_mut().zip(odd_row[..w].iter_mut()).zip(z.iter()) {
                            *a = v.re;
                            *b = v.im;
                        }
                    }
                    (true, false) => even_row.iter_mut().zip(z.iter()).for_each(|(a, v)| *a = v.re),
                    (false, true) => odd_row[..w].iter_mut().zip(z.iter()).for_each(|(b, v)| *b = v.im),
                    (false, false) => {}
                }
                if g.1 {
                    sink(g.0, &img[g.0 * w..(g.0 + 1) * w]);
                }
                if odd {
                    sink(g.0 + 1, &img[(g.0 + 1) * w..(g.0 + 2) * w]);
                }
                continue;
            }
            for ((a, b), v) in self.row_buf.iter_mut().zip(self.row_buf2.iter_mut()).zip(z.iter()) {
                *a = v.re;
                *b = v.im;
            }
            if g.1 {
                sink(g.0, &self.row_buf);
            }
            if odd {
                sink(g.0 + 1, &self.row_buf2);
            }
        }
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
        let (h, w) = (self.height, self.width);
        if image.len() != h * w {
            return Err(K2piError::shape("ifft2 image", (h * w).to_string(), image.len().to_string()));
        }
        self.inverse_columns(spec)?;
        self.inverse_all_rows(spec, image, norm)
    }

    /// The row half of the inverse for every row, written into `image`, scaled by `norm`.
    pub fn inverse_all_rows(&mut self, spec: &[Complex32], image: &mut [f32], norm: f32) -> Result<()> {
        let (h, w) = (self.height, self.width);
        if image.len() != h * w {
            return Err(K2piError::shape("ifft2 image", (h * w).to_string(), image.len().to_string()));
        }
        crate::simd::dispatch_inline(
            #[inline(always)]
            || self.inverse_all_rows_kernel(spec, image, norm),
        )
    }

    #[inline(always)]
    fn inverse_all_rows_kernel(&mut self, spec: &[Complex32], image: &mut [f32], norm: f32) -> Result<()> {
        let (h, w) = (self.height, self.width);
        let mut r0 = 0;
        let mut rows = [0usize; ROW_BLOCK];
        while r0 < h {
            let nb = ROW_BLOCK.min(h - r0);
            for (i, r) in rows.iter_mut().take(nb).enumerate() {
                *r = r0 + i;
            }
            self.inverse_rows(spec, &rows[..nb], |r, row| {
                let out = &mut image[r * w..(r + 1) * w];
                if norm == 1.0 {
                    out.copy_from_slice(row);
                } else {
                    for (o, &v) in out.iter_mut().zip(row) {
                        *o = v * norm;
                    }
                }
            })?;
            r0 += nb;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn naive(img: &[f32], h: usize, w: usize, ky: usize, kx: usize) -> (f64, f64) {
        let (mut re, mut im) = (0.0f64, 0.0f64);
        for r in 0..h {
            for c in 0..w {
                let ph = -std::f64::consts::TAU * (ky as f64 * r as f64 / h as f64 + kx as f64 * c as f64 / w as f64);
                re += img[r * w + c] as f64 * ph.cos();
                im += img[r * w + c] as f64 * ph.sin();
            }
        }
        (re, im)
    }

    #[test]
    fn forward_matches_naive_dft_and_round_trips() {
        // Sizes that exercise partial row blocks (h not a multiple of ROW_BLOCK).
        for &(h, w) in &[(6usize, 8usize), (20, 14), (37, 10)] {
            let mut rng = Rng::new(3 + h as u64);
            let img: Vec<f32> = (0..h * w).map(|_| rng.normal() as f32).collect();
            let mut plan = Fft2Plan::new(h, w).unwrap();
            let mut spec = vec![Complex32::default(); plan.spectrum_len()];
            let mut buf = img.clone();
            plan.forward(&mut buf, &mut spec).unwrap();
            for ky in 0..h {
                for kx in 0..w / 2 + 1 {
                    let (re, im) = naive(&img, h, w, ky, kx);
                    let got = spec[kx * h + ky];
                    assert!((got.re as f64 - re).abs() < 1e-3 && (got.im as f64 - im).abs() < 1e-3, "{h}×{w} ({ky},{kx})");
                }
            }
            let mut back = vec![0.0f32; h * w];
            let mut s2 = spec.clone();
            plan.inverse(&mut s2, &mut back).unwrap();
            for (a, b) in img.iter().zip(&back) {
                assert!((a - b).abs() < 1e-5);
            }
            // A subset of rows, in any order, equals the same rows of the full inverse.
            let mut s3 = spec.clone();
            plan.inverse_columns(&mut s3).unwrap();
            let rows = [h - 1, 0, 2, 1];
            let n = (h * w) as f32;
            plan.inverse_rows(&s3, &rows, |r, row| {
                for c in 0..w {
                    assert!((row[c] / n - img[r * w + c]).abs() < 1e-5);
                }
            })
            .unwrap();
        }
    }

    /// The 2-D DFT in f64, separable (rows then columns), transposed half spectrum.
    fn dft2_f64(img: &[f32], h: usize, w: usize) -> Vec<(f64, f64)> {
        let wc = w / 2 + 1;
        let mut rows = vec![(0.0f64, 0.0f64); h * wc];
        for r in 0..h {
            for kx in 0..wc {
                let (mut re, mut im) = (0.0, 0.0);
                for c in 0..w {
                    let ph = -std::f64::consts::TAU * ((kx * c) % w) as f64 / w as f64;
                    re += img[r * w + c] as f64 * ph.cos();
                    im += img[r * w + c] as f64 * ph.sin();
                }
                rows[r * wc + kx] = (re, im);
            }
        }
        let mut out = vec![(0.0f64, 0.0f64); h * wc];
        for kx in 0..wc {
            for ky in 0..h {
                let (mut re, mut im) = (0.0, 0.0);
                for r in 0..h {
                    let ph = -std::f64::consts::TAU * ((ky * r) % h) as f64 / h as f64;
                    let (a, b) = rows[r * wc + kx];
                    re += a * ph.cos() - b * ph.sin();
                    im += a * ph.sin() + b * ph.cos();
                }
                out[kx * h + ky] = (re, im);
            }
        }
        out
    }

    #[test]
    fn paired_row_transforms_match_an_f64_dft() {
        // The rows run two at a time as one complex FFT, split by Hermitian symmetry (the
        // inverse packs two half spectra): against an f64 DFT, the error is f32 rounding
        // (≤ 1e-5 of the spectrum's RMS; measured ≈ 1e-7). Sizes with several row blocks, an
        // odd last block (a row paired with zero) and a non-power-of-two width.
        for &(h, w) in &[(131usize, 48usize), (64, 256), (7, 10)] {
            let mut rng = Rng::new(40 + h as u64);
            let img: Vec<f32> = (0..h * w).map(|_| (rng.normal() + 0.3) as f32).collect();
            let mut plan = Fft2Plan::new(h, w).unwrap();
            let mut spec = vec![Complex32::default(); plan.spectrum_len()];
            let mut buf = img.clone();
            plan.forward(&mut buf, &mut spec).unwrap();
            let want = dft2_f64(&img, h, w);
            let rms = (want.iter().map(|&(a, b)| a * a + b * b).sum::<f64>() / want.len() as f64).sqrt();
            let err = spec.iter().zip(&want).map(|(g, &(a, b))| (g.re as f64 - a).hypot(g.im as f64 - b)).fold(0.0, f64::max);
            assert!(err <= 1e-5 * rms, "{h}×{w}: forward error {err} (rms {rms})");
            // The inverse against the f64 image, and any subset of rows (any order, repeats)
            // bit for bit equal to the same rows of the full inverse.
            let mut back = vec![0.0f32; h * w];
            let mut s2 = spec.clone();
            plan.inverse(&mut s2, &mut back).unwrap();
            let scale = (img.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / (h * w) as f64).sqrt();
            let err = img.iter().zip(&back).map(|(&a, &b)| (a as f64 - b as f64).abs()).fold(0.0, f64::max);
            assert!(err <= 1e-5 * scale, "{h}×{w}: inverse error {err}");
            let mut cols = spec.clone();
            plan.inverse_columns(&mut cols).unwrap();
            let mut full = vec![0.0f32; h * w];
            plan.inverse_all_rows(&cols, &mut full, 1.0).unwrap();
            let subset = [h - 1, 3, 2, 0, 3, h / 2 + 1];
            let mut seen = 0;
            plan.inverse_rows(&cols, &subset, |r, row| {
                seen += 1;
                for c in 0..w {
                    assert_eq!(row[c].to_bits(), full[r * w + c].to_bits(), "{h}×{w} row {r}");
                }
            })
            .unwrap();
            assert_eq!(seen, 5, "each requested row once");
            // Straight into an image: the same rows bit for bit, the others untouched.
            let mut img = vec![-7.0f32; h * w];
            let mut seen = 0;
            plan.inverse_rows_into(&cols, &subset, &mut img, |r, row| {
                seen += 1;
                assert!(row.iter().zip(&full[r * w..(r + 1) * w]).all(|(a, b)| a.to_bits() == b.to_bits()), "{h}×{w} row {r}");
            })
            .unwrap();
            assert_eq!(seen, 5);
            for r in 0..h {
                let asked = subset.contains(&r);
                let row = &img[r * w..(r + 1) * w];
                assert!(row.iter().zip(&full[r * w..(r + 1) * w]).all(|(a, b)| if asked { a.to_bits() == b.to_bits() } else { *a == -7.0 }), "{h}×{w} row {r}");
            }
        }
    }

    #[test]
    fn bad_sizes_are_errors() {
        assert!(Fft2Plan::new(8, 7).is_err());
        assert!(Fft2Plan::new(2, 8).is_err());
        let mut p = Fft2Plan::new(8, 8).unwrap();
        let mut spec = vec![Complex32::default(); 3];
        assert!(p.forward(&mut [0.0; 64], &mut spec).is_err());
        let spec = vec![Complex32::default(); p.spectrum_len()];
        assert!(p.inverse_rows(&spec, &[8], |_, _| {}).is_err());
    }
}
