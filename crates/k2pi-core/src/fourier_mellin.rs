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
    CorrelationMode, Correlator, CorrelatorConfig, Fft2Plan, RigidMatch, rotate_bilinear,
};
use crate::error::{K2piError, Result};
use crate::pose::wrap_angle;

/// Settings of [`FourierMellin`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FourierMellinConfig {
    /// Angle samples over [0, π) (even, ≥ 8). Default 360 (0.5°).
    pub n_angles: usize,
    /// Log-spaced radius samples (even, ≥ 8). Default: width / 2.
    pub n_radii: usize,
    /// Smallest radius, as a fraction of the Nyquist radius (skips the windowed DC blob).
    pub min_radius_frac: f64,
    /// Largest radius, as a fraction of the Nyquist radius.
    pub max_radius_frac: f64,
    /// Settings of the final translation correlator.
    pub translation: CorrelatorConfig,
}

impl FourierMellinConfig {
    /// Defaults for an image `width` wide.
    pub fn for_width(width: usize) -> Self {
        Self {
            n_angles: 360,
            n_radii: (width / 2).max(8) & !1,
            min_radius_frac: 0.02,
            max_radius_frac: 0.9,
            translation: CorrelatorConfig::default(),
        }
    }
}

/// A planned Fourier–Mellin matcher for `size × size` images (square).
pub struct FourierMellin {
    size: usize,
    cfg: FourierMellinConfig,
    plan: Fft2Plan,
    window: Vec<f32>,
    img_buf: Vec<f32>,
    spec: Vec<Complex32>,
    mag: Vec<f32>,
    /// Per log-polar sample: 4 spectrum indices and bilinear weights.
    taps: Vec<([u32; 4], [f32; 4])>,
    lp_buf: Vec<f32>,
    lp_corr: Correlator,
    translation: Correlator,
    rotated: Vec<f32>,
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
        if cfg.n_angles < 8 || cfg.n_angles % 2 != 0 || cfg.n_radii < 8 || cfg.n_radii % 2 != 0 {
            return Err(K2piError::invalid("FourierMellinConfig", "n_angles and n_radii must be even and ≥ 8"));
        }
        if !(cfg.min_radius_frac > 0.0 && cfg.min_radius_frac < cfg.max_radius_frac && cfg.max_radius_frac <= 1.0) {
            return Err(K2piError::invalid("FourierMellinConfig", "need 0 < min_radius_frac < max_radius_frac ≤ 1"));
        }
        let n = width;
        let plan = Fft2Plan::new(n, n)?;
        let hann: Vec<f32> = (0..n)
            .map(|i| (0.5 - 0.5 * (std::f64::consts::TAU * (i as f64 + 0.5) / n as f64).cos()) as f32)
            .collect();
        let mut window = vec![0.0f32; n * n];
        for r in 0..n {
            for c in 0..n {
                window[r * n + c] = hann[r] * hann[c];
            }
        }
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
        let lp_cfg = CorrelatorConfig { mode: CorrelationMode::Phase, window: false, ..CorrelatorConfig::default() };
        Ok(Self {
            size: n,
            lp_corr: Correlator::new(cfg.n_angles, cfg.n_radii, lp_cfg)?,
            translation: Correlator::new(n, n, cfg.translation)?,
            cfg,
            img_buf: vec![0.0; n * n],
            spec: vec![Complex32::default(); plan.spectrum_len()],
            mag: vec![0.0; plan.spectrum_len()],
            plan,
            window,
            taps,
            lp_buf: vec![0.0; cfg.n_angles * cfg.n_radii],
            rotated: vec![0.0; n * n],
        })
    }

    /// The log-polar magnitude spectrum of `image` into `lp_buf`.
    fn log_polar(&mut self, image: &[f32], what: &str) -> Result<()> {
        let n = self.size;
        if image.len() != n * n {
            return Err(K2piError::shape(what, format!("{n}×{n} = {} values", n * n), image.len().to_string()));
        }
        let (mean, _valid) = crate::correlate::valid_mean(image, what)?;
        for ((o, &v), &w) in self.img_buf.iter_mut().zip(image).zip(&self.window) {
            *o = if v.is_nan() { 0.0 } else { (v - mean) * w };
        }
        self.plan.forward(&mut self.img_buf, &mut self.spec)?;
        for (m, s) in self.mag.iter_mut().zip(&self.spec) {
            *m = (s.re * s.re + s.im * s.im).sqrt().ln_1p();
        }
        for (o, (idx, wt)) in self.lp_buf.iter_mut().zip(&self.taps) {
            *o = self.mag[idx[0] as usize] * wt[0]
                + self.mag[idx[1] as usize] * wt[1]
                + self.mag[idx[2] as usize] * wt[2]
                + self.mag[idx[3] as usize] * wt[3];
        }
        Ok(())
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
        rotate_bilinear(image, n, n, -theta, &mut self.rotated)?;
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
    }
}
