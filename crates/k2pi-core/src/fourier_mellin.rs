//! Rotation + translation by the Fourier–Mellin method: the magnitude of a 2-D FFT does not
//! depend on translation, and a rotation of the image rotates it; resampled on a log-polar
//! grid, the rotation becomes a shift along the angle axis, found by phase correlation.
//! The image is then derotated and phase-correlated with the reference for the translation.
//!
//! Conventions are those of [`crate::correlate`] (pixel x = column, y = row down; a positive
//! θ moves the content clockwise on screen about the centre; the result is a
//! [`RigidMatch`]). `|FFT|` is symmetric under `k → −k`, so the angle axis spans [0, π) and θ
//! is found modulo π: the value closest to the caller's prior is returned.

use realfft::num_complex::Complex32;

use crate::correlate::{
    CorrelationMode, Correlator, CorrelatorConfig, Fft2Plan, RigidMatch, RotateScratch, rotate_bilinear_with,
};
use crate::error::{K2piError, Result};
use crate::pose::wrap_angle;

/// Settings of [`FourierMellin`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FourierMellinConfig {
    /// Angle samples over [0, π) (even, ≥ 8). Default 360 (0.5°).
    pub n_angles: usize,
    /// Log-spaced radius samples (even, ≥ 8). Default: half the width of the (block-averaged)
    /// image whose spectrum is resampled.
    pub n_radii: usize,
    /// Smallest radius, as a fraction of the Nyquist radius (skips the windowed DC blob).
    pub min_radius_frac: f64,
    /// Largest radius, as a fraction of the Nyquist radius.
    pub max_radius_frac: f64,
    /// The rotation is estimated from the spectrum of the image averaged over
    /// `downsample × downsample` blocks (a rotation does not depend on scale; the block
    /// average keeps the low frequencies, where most of the image's energy is). Default: the
    /// largest power of two that brings the width to ≥ 256 and divides it. The translation is
    /// always matched at full resolution.
    pub downsample: usize,
    /// Settings of the final translation correlator.
    pub translation: CorrelatorConfig,
}

impl FourierMellinConfig {
    /// Defaults for an image `width` wide.
    pub fn for_width(width: usize) -> Self {
        let mut f = 1;
        while width.is_multiple_of(2 * f) && width / (2 * f) >= 256 && (width / (2 * f)).is_multiple_of(2) {
            f *= 2;
        }
        Self {
            n_angles: 360,
            n_radii: (width / f / 2).max(8) & !1,
            min_radius_frac: 0.02,
            max_radius_frac: 0.9,
            downsample: f,
            translation: CorrelatorConfig::default(),
        }
    }
}

/// `ln(y)` for finite `y ≥ 1`, to ≈ 2·10⁻⁵ (exponent bits + the atanh series of the
/// mantissa); branch-free, so a loop over it vectorises.
#[inline(always)]
fn ln_ge1(y: f32) -> f32 {
    let bits = y.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    let t = (m - 1.0) / (m + 1.0); // [0, 1/3)
    let t2 = t * t;
    let series = 2.0 * t * (1.0 + t2 * (1.0 / 3.0 + t2 * (0.2 + t2 * (1.0 / 7.0 + t2 * (1.0 / 9.0)))));
    e as f32 * std::f32::consts::LN_2 + series
}

/// A planned Fourier–Mellin matcher for `size × size` images (square).
pub struct FourierMellin {
    size: usize,
    cfg: FourierMellinConfig,
    /// Side of the block-averaged image whose spectrum is resampled.
    small_n: usize,
    plan: Fft2Plan,
    hann: Vec<f32>,
    small: Vec<f32>,
    spec: Vec<Complex32>,
    mag: Vec<f32>,
    /// The spectrum bins the taps read (sorted, unique): only those magnitudes are computed.
    bins: Vec<u32>,
    /// Per log-polar sample: 4 spectrum indices and bilinear weights.
    taps: Vec<([u32; 4], [f32; 4])>,
    lp_buf: Vec<f32>,
    lp_corr: Correlator,
    translation: Correlator,
    rotated: Vec<f32>,
    rot_scratch: RotateScratch,
}

impl std::fmt::Debug for FourierMellin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FourierMellin").field("size", &self.size).field("cfg", &self.cfg).finish()
    }
}

impl FourierMellin {
    /// Plans a matcher for `height × width` images (`height == width`, even).
    pub fn new(height: usize, width: usize, cfg: FourierMellinConfig) -> Result<Self> {
        if height != width {
            return Err(K2piError::invalid("image size", format!("Fourier–Mellin needs square images, got {height}×{width}")));
        }
        if cfg.n_angles < 8 || !cfg.n_angles.is_multiple_of(2) || cfg.n_radii < 8 || !cfg.n_radii.is_multiple_of(2) {
            return Err(K2piError::invalid("FourierMellinConfig", "n_angles and n_radii must be even and ≥ 8"));
        }
        if !(cfg.min_radius_frac > 0.0 && cfg.min_radius_frac < cfg.max_radius_frac && cfg.max_radius_frac <= 1.0) {
            return Err(K2piError::invalid("FourierMellinConfig", "need 0 < min_radius_frac < max_radius_frac ≤ 1"));
        }
        let f = cfg.downsample;
        if f == 0 || !width.is_multiple_of(f) || !(width / f).is_multiple_of(2) || width / f < 8 {
            return Err(K2piError::invalid(
                "FourierMellinConfig.downsample",
                format!("{f} must divide the size {width} into an even side ≥ 8"),
            ));
        }
        let n = width / f;
        let plan = Fft2Plan::new(n, n)?;
        let hann: Vec<f32> = (0..n)
            .map(|i| (0.5 - 0.5 * (std::f64::consts::TAU * (i as f64 + 0.5) / n as f64).cos()) as f32)
            .collect();
        let nyq = n as f64 / 2.0;
        let (r0, r1) = (cfg.min_radius_frac * nyq, cfg.max_radius_frac * nyq);
        let mut taps = Vec::with_capacity(cfg.n_angles * cfg.n_radii);
        let h = n;
        for a in 0..cfg.n_angles {
            let phi = std::f64::consts::PI * a as f64 / cfg.n_angles as f64;
            let (s, c) = phi.sin_cos();
            for ri in 0..cfg.n_radii {
                let rho = r0 * (r1 / r0).powf(ri as f64 / (cfg.n_radii - 1) as f64);
                let (mut kx, mut ky) = (rho * c, rho * s);
                if kx < 0.0 {
                    kx = -kx;
                    ky = -ky;
                }
                let kx0 = (kx.floor() as usize).min(n / 2 - 1);
                let fx = (kx - kx0 as f64) as f32;
                let ky0f = ky.floor();
                let fy = (ky - ky0f) as f32;
                let ky0 = (ky0f as i64).rem_euclid(h as i64) as usize;
                let ky1 = (ky0 + 1) % h;
                let idx = |kx: usize, ky: usize| (kx * h + ky) as u32;
                taps.push((
                    [idx(kx0, ky0), idx(kx0 + 1, ky0), idx(kx0, ky1), idx(kx0 + 1, ky1)],
                    [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy],
                ));
            }
        }
        let mut bins: Vec<u32> = taps.iter().flat_map(|(i, _)| i.iter().copied()).collect();
        bins.sort_unstable();
        bins.dedup();
        let lp_cfg = CorrelatorConfig { mode: CorrelationMode::Phase, window: false, ..CorrelatorConfig::default() };
        Ok(Self {
            size: width,
            small_n: n,
            lp_corr: Correlator::new(cfg.n_angles, cfg.n_radii, lp_cfg)?,
            translation: Correlator::new(width, width, cfg.translation)?,
            cfg,
            small: vec![0.0; n * n],
            spec: vec![Complex32::default(); plan.spectrum_len()],
            mag: vec![0.0; plan.spectrum_len()],
            plan,
            hann,
            bins,
            taps,
            lp_buf: vec![0.0; cfg.n_angles * cfg.n_radii],
            rotated: vec![0.0; width * width],
            rot_scratch: RotateScratch::default(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &FourierMellinConfig {
        &self.cfg
    }

    /// The log-polar magnitude spectrum of `image` into `lp_buf`.
    fn log_polar(&mut self, image: &[f32], what: &str) -> Result<()> {
        let n = self.size;
        if image.len() != n * n {
            return Err(K2piError::shape(what, format!("{n}×{n} = {} values", n * n), image.len().to_string()));
        }
        // Checks the full image (±∞ is an error, all-empty is an error) before averaging.
        let (mean_full, _valid) = crate::correlate::valid_mean(image, what)?;
        let f = self.cfg.downsample;
        let ns = self.small_n;
        let mean = if f > 1 {
            crate::correlate::block_average(image, n, n, f, &mut self.small);
            // Blocks with an empty cell are empty; if every block is, use the full mean.
            match crate::correlate::valid_mean(&self.small, what) {
                Ok((m, _)) => m,
                Err(_) => {
                    self.small.copy_from_slice(&vec![mean_full; ns * ns]);
                    mean_full
                }
            }
        } else {
            mean_full
        };
        let src: &[f32] = if f > 1 { &self.small } else { image };
        let (hann, plan, spec) = (&self.hann, &mut self.plan, &mut self.spec);
        let (bins, mag, taps, lp_buf) = (&self.bins, &mut self.mag, &self.taps, &mut self.lp_buf);
        // The window, the row FFTs' split and scatter, the magnitudes and the log-polar taps at
        // the CPU's level (the same values on every level).
        crate::simd::dispatch_inline(
            #[inline(always)]
            || {
                plan.forward_rows(
                    #[inline(always)]
                    |r, row| {
                        let wr = hann[r];
                        for ((o, &v), &wc) in row.iter_mut().zip(&src[r * ns..(r + 1) * ns]).zip(hann) {
                            let x = (v - mean) * (wr * wc);
                            *o = if v.is_nan() { 0.0 } else { x };
                        }
                    },
                    spec,
                )?;
                plan.forward_columns(spec)?;
                for &b in bins {
                    let s = spec[b as usize];
                    let m = (s.re * s.re + s.im * s.im).sqrt();
                    mag[b as usize] = if m.is_finite() { ln_ge1(1.0 + m) } else { f32::INFINITY };
                }
                for (o, (idx, wt)) in lp_buf.iter_mut().zip(taps) {
                    *o = mag[idx[0] as usize] * wt[0] + mag[idx[1] as usize] * wt[1] + mag[idx[2] as usize] * wt[2] + mag[idx[3] as usize] * wt[3];
                }
                Ok(())
            },
        )
    }

    /// Stores the reference: its log-polar spectrum and its translation spectrum are cached.
    pub fn set_reference(&mut self, image: &[f32]) -> Result<()> {
        self.log_polar(image, "reference")?;
        let lp = std::mem::take(&mut self.lp_buf);
        let r = self.lp_corr.set_reference(&lp);
        self.lp_buf = lp;
        r?;
        self.translation.set_reference(image)
    }

    /// Rotation and translation of `image` relative to the reference; of the two rotations
    /// that `|FFT|` cannot tell apart (θ and θ + π) the one closer to `prior_theta_rad` wins.
    pub fn match_image(&mut self, image: &[f32], prior_theta_rad: f64) -> Result<RigidMatch> {
        if !prior_theta_rad.is_finite() {
            return Err(K2piError::NonFinite { what: "prior_theta_rad".into(), index: 0 });
        }
        if !self.translation.has_reference() {
            return Err(K2piError::invalid("FourierMellin.match", "no reference image is set"));
        }
        self.log_polar(image, "current")?;
        let lp = std::mem::take(&mut self.lp_buf);
        let lm = self.lp_corr.match_image(&lp);
        self.lp_buf = lp;
        let lm = lm?;
        let dphi = std::f64::consts::PI / self.cfg.n_angles as f64;
        let theta0 = lm.dy_px * dphi;
        let theta = if wrap_angle(theta0 - prior_theta_rad).abs() <= std::f64::consts::FRAC_PI_2 {
            wrap_angle(theta0)
        } else {
            wrap_angle(theta0 + std::f64::consts::PI)
        };
        let n = self.size;
        rotate_bilinear_with(image, n, n, -theta, &mut self.rotated, &mut self.rot_scratch)?;
        let rot = std::mem::take(&mut self.rotated);
        let m = self.translation.match_image(&rot);
        self.rotated = rot;
        let m = m?;
        let (s, c) = theta.sin_cos();
        let (tx, ty) = (c * m.dx_px - s * m.dy_px, s * m.dx_px + c * m.dy_px);
        // Rotation variance from the log-polar peak (rows = angle), in rad².
        let var_theta = (lm.covariance_px2[0][0] * dphi * dphi).max((0.02 * dphi).powi(2));
        let cp = &m.covariance_px2;
        // Rotate the translation covariance back: (dy, dx) = Rt·(dy', dx'), Rt = [[c, s], [−s, c]].
        let (a, b, d) = (cp[0][0], cp[0][1], cp[1][1]);
        let cyy = c * c * a + 2.0 * c * s * b + s * s * d;
        let cyx = -c * s * a + (c * c - s * s) * b + c * s * d;
        let cxx = s * s * a - 2.0 * c * s * b + c * c * d;
        Ok(RigidMatch {
            theta_rad: theta,
            dy_px: ty,
            dx_px: tx,
            psr: m.psr,
            accepted: m.accepted && lm.accepted,
            covariance: [[var_theta, 0.0, 0.0], [0.0, cyy, cyx], [0.0, cyx, cxx]],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn recovers_rotation_and_translation() {
        let n = 256;
        let mut rng = Rng::new(4);
        let (cx, cy) = ((n as f64 - 1.0) / 2.0, (n as f64 - 1.0) / 2.0);
        let pts: Vec<(f64, f64, f64)> = (0..900)
            .map(|_| (rng.uniform_range(-40.0, n as f64 + 40.0), rng.uniform_range(-40.0, n as f64 + 40.0), rng.uniform_range(0.3, 2.0)))
            .collect();
        let theta = 3.7f64.to_radians();
        let (s, c) = theta.sin_cos();
        let render = |pts: &[(f64, f64, f64)]| {
            let mut img = vec![0.0f32; n * n];
            for &(x, y, a) in pts {
                let (x0, y0) = (x.round() as i64, y.round() as i64);
                for r in (y0 - 4)..=(y0 + 4) {
                    for col in (x0 - 4)..=(x0 + 4) {
                        if r >= 0 && col >= 0 && (r as usize) < n && (col as usize) < n {
                            let d2 = (r as f64 - y).powi(2) + (col as f64 - x).powi(2);
                            img[r as usize * n + col as usize] += (a * (-d2 / 2.88).exp()) as f32;
                        }
                    }
                }
            }
            img
        };
        let a = render(&pts);
        let moved: Vec<_> = pts
            .iter()
            .map(|&(x, y, amp)| (cx + c * (x - cx) - s * (y - cy) - 6.2, cy + s * (x - cx) + c * (y - cy) + 4.4, amp))
            .collect();
        let b = render(&moved);
        let mut fm = FourierMellin::new(n, n, FourierMellinConfig::for_width(n)).unwrap();
        fm.set_reference(&a).unwrap();
        let m = fm.match_image(&b, 0.0).unwrap();
        assert!((m.theta_rad - theta).abs() < 0.3f64.to_radians(), "{m:?}");
        assert!((m.dy_px - 4.4).abs() < 0.6 && (m.dx_px + 6.2).abs() < 0.6, "{m:?}");
        assert!(m.accepted);
        assert!(FourierMellin::new(10, 12, FourierMellinConfig::for_width(12)).is_err());
        // The same on a 2×2 block average (the rotation from a coarser spectrum).
        let mut cfg = FourierMellinConfig::for_width(n);
        cfg.downsample = 2;
        cfg.n_radii = n / 4;
        let mut fm = FourierMellin::new(n, n, cfg).unwrap();
        fm.set_reference(&a).unwrap();
        let m = fm.match_image(&b, 0.0).unwrap();
        assert!((m.theta_rad - theta).abs() < 0.3f64.to_radians(), "{m:?}");
        assert!((m.dy_px - 4.4).abs() < 0.6 && (m.dx_px + 6.2).abs() < 0.6, "{m:?}");
        cfg.downsample = 3;
        assert!(FourierMellin::new(n, n, cfg).is_err());
    }

    #[test]
    fn fast_log_matches_libm() {
        let mut y = 1.0f32;
        while y < 1e30 {
            let got = ln_ge1(y) as f64;
            let want = (y as f64).ln();
            assert!((got - want).abs() < 3e-5 * (1.0 + want.abs() * 1e-1), "{y}: {got} vs {want}");
            y *= 1.0137;
        }
        assert_eq!(ln_ge1(1.0), 0.0);
    }

    #[test]
    fn default_downsample_brings_the_spectrum_to_about_256() {
        assert_eq!(FourierMellinConfig::for_width(256).downsample, 1);
        assert_eq!(FourierMellinConfig::for_width(512).downsample, 2);
        assert_eq!(FourierMellinConfig::for_width(1024).downsample, 4);
        assert_eq!(FourierMellinConfig::for_width(1000).downsample, 2);
        assert_eq!(FourierMellinConfig::for_width(300).downsample, 1);
        assert_eq!(FourierMellinConfig::for_width(1024).n_radii, 128);
    }
}
