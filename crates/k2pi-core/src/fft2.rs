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
//! Speed: the row transforms run in blocks of [`ROW_BLOCK`] rows whose spectra are written
//! into the transposed layout one block at a time (every column receives `ROW_BLOCK`
//! consecutive values, i.e. whole cache lines), so the transpose costs no separate pass and
//! none of the cache-set conflicts of a power-of-two stride; the column transforms are
//! rustfft's (AVX when the CPU has it, detected at run time).

use std::sync::Arc;

use realfft::num_complex::Complex32;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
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
    row_fwd: Arc<dyn RealToComplex<f32>>,
    row_inv: Arc<dyn ComplexToReal<f32>>,
    col_fwd: Arc<dyn Fft<f32>>,
    col_inv: Arc<dyn Fft<f32>>,
    /// `ROW_BLOCK` row spectra (`wc` used of each `bs`), row-major.
    block: Vec<Complex32>,
    /// Row stride of `block`: `wc` rounded up to an odd number of cache lines, so that the
    /// block's rows fall in different cache sets (a stride near 4 KiB would alias).
    bs: usize,
    /// One real row (input of a forward row transform, output of an inverse one).
    row_buf: Vec<f32>,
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
        let mut bs = wc.div_ceil(8) * 8;
        if (bs / 8) % 2 == 0 {
            bs += 8;
        }
        let row_scratch_len = row_fwd.get_scratch_len().max(row_inv.get_scratch_len());
        let col_scratch_len = col_fwd.get_inplace_scratch_len().max(col_inv.get_inplace_scratch_len());
        Ok(Self {
            height,
            width,
            wc,
            row_fwd,
            row_inv,
            col_fwd,
            col_inv,
            block: vec![Complex32::default(); ROW_BLOCK * bs],
            bs,
            row_buf: vec![0.0; width],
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
        self.forward_rows(|r, row| row.copy_from_slice(&image[r * w..(r + 1) * w]), spec)?;
        self.forward_columns(spec)
    }

    /// The row half of the forward transform: `fill(r, row)` writes image row `r` (`width`
    /// values) into `row`; the rows' half spectra land in `spec` (transposed layout), not
    /// yet transformed along the columns (see [`Self::forward_columns`] /
    /// [`Self::forward_column`]).
    pub fn forward_rows<F: FnMut(usize, &mut [f32])>(&mut self, mut fill: F, spec: &mut [Complex32]) -> Result<()> {
        self.check_spec("fft2 spectrum", spec)?;
        let (h, wc, bs) = (self.height, self.wc, self.bs);
        let mut r0 = 0;
        while r0 < h {
            let nb = ROW_BLOCK.min(h - r0);
            for i in 0..nb {
                fill(r0 + i, &mut self.row_buf);
                self.row_fwd
                    .process_with_scratch(&mut self.row_buf, &mut self.block[i * bs..i * bs + wc], &mut self.row_scratch)
                    .map_err(|e| K2piError::numerical("row rfft", e.to_string()))?;
            }
            // Scatter the block: every column receives `nb` consecutive values.
            for (kx, col) in spec.chunks_exact_mut(h).enumerate() {
                let dst = &mut col[r0..r0 + nb];
                for (i, d) in dst.iter_mut().enumerate() {
                    *d = self.block[i * bs + kx];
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
    pub fn inverse_rows<F: FnMut(usize, &[f32])>(&mut self, spec: &[Complex32], rows: &[usize], mut sink: F) -> Result<()> {
        self.check_spec("ifft2 spectrum", spec)?;
        let (h, wc, bs) = (self.height, self.wc, self.bs);
        if let Some(&bad) = rows.iter().find(|&&r| r >= h) {
            return Err(K2piError::out_of_range("row", bad as f64, format!("< {h}")));
        }
        for chunk in rows.chunks(ROW_BLOCK) {
            let nb = chunk.len();
            let contiguous = chunk.windows(2).all(|p| p[1] == p[0] + 1);
            // Gather the block's row spectra from the columns.
            for (kx, col) in spec.chunks_exact(h).enumerate() {
                if contiguous {
                    let src = &col[chunk[0]..chunk[0] + nb];
                    for (i, &v) in src.iter().enumerate() {
                        self.block[i * bs + kx] = v;
                    }
                } else {
                    for (i, &r) in chunk.iter().enumerate() {
                        self.block[i * bs + kx] = col[r];
                    }
                }
            }
            for (i, &r) in chunk.iter().enumerate() {
                let row_spec = &mut self.block[i * bs..i * bs + wc];
                // A real signal has real DC and Nyquist bins; rounding leaves a tiny imaginary part.
                row_spec[0].im = 0.0;
                row_spec[wc - 1].im = 0.0;
                self.row_inv
                    .process_with_scratch(row_spec, &mut self.row_buf, &mut self.row_scratch)
                    .map_err(|e| K2piError::numerical("row irfft", e.to_string()))?;
                sink(r, &self.row_buf);
            }
        }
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
