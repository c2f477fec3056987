//! Fast synthesis of a sum of many tones on N uniform samples by Gaussian gridding (a
//! non-uniform FFT), exact to ≈ −100 dB of the strongest tone:
//!
//! ```text
//! x[n] = Re Σ_e c_e·e^{jω_e·n},   n = 0..N
//! ```
//!
//! Times are centred, n' = n − N/2 ∈ [−N/2, N/2), by folding e^{jω·N/2} into c_e. With
//! a grid of M = 2N frequencies ν_k = k·h, h = 2π/M, and the Gaussian
//! φ(ξ) = exp(−ξ²/(4τ)) whose transform is Φ(t) = √(4πτ)·e^{−τt²},
//! Σ_k φ(ω − ν_k)·e^{jν_k n'} = (1/h)·e^{jωn'}·Φ(n') up to aliasing terms of relative size
//! e^{−2τN²} (the nearest alias sits at |n' ± M| ≥ 3N/2). Truncating φ to ±`SPREAD`
//! grid points costs e^{−(SPREAD·h)²/(4τ)}; τ = SPREAD·π/(2√2·N²) balances the two at
//! e^{−SPREAD·π/√2} ≈ 1.6e−6 for SPREAD = 6, amplified at most e^{SPREAD·π/(8√2)} ≈ 5×
//! by the deconvolution at the window edges. So: spread each tone on 2·SPREAD grid
//! points (Greengard–Lee fast Gaussian gridding: 3 exponentials per tone), one inverse
//! FFT of size M, multiply by h/Φ(n'). Cost per tone ≈ 12 complex multiply–adds instead
//! of N.

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};
use std::f64::consts::{PI, TAU};
use std::sync::Arc;

/// Grid points used on each side of a tone.
pub const SPREAD: usize = 6;

/// A planned gridder for N samples (allocates only at construction).
#[derive(Clone)]
pub struct Gridder {
    n: usize,
    m: usize,
    h: f64,
    inv_4tau: f64,
    /// exp(−(j·h)²/(4τ)) for j = −SPREAD+1 ..= SPREAD.
    e3: Vec<f64>,
    /// h/Φ(n') for n = 0..N.
    deconv: Vec<f64>,
    fft: Arc<dyn Fft<f64>>,
    grid: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

impl std::fmt::Debug for Gridder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gridder").field("n", &self.n).field("m", &self.m).finish()
    }
}

impl Gridder {
    /// Plans the gridding of tones on `n` samples (n ≥ 1).
    pub fn new(n: usize) -> Self {
        let n = n.max(1);
        let m = 2 * n;
        let h = TAU / m as f64;
        let nf = n as f64;
        let tau = SPREAD as f64 * PI / (2.0 * std::f64::consts::SQRT_2 * nf * nf);
        let inv_4tau = 1.0 / (4.0 * tau);
        let e3 = (0..2 * SPREAD)
            .map(|i| {
                let j = i as f64 - (SPREAD as f64 - 1.0);
                (-(j * h) * (j * h) * inv_4tau).exp()
            })
            .collect();
        let half = (n / 2) as f64;
        let deconv = (0..n)
            .map(|i| {
                let t = i as f64 - half;
                h / ((4.0 * PI * tau).sqrt() * (-tau * t * t).exp())
            })
            .collect();
        let fft = FftPlanner::<f64>::new().plan_fft_inverse(m);
        let scratch = vec![Complex::new(0.0, 0.0); fft.get_inplace_scratch_len()];
        Self {
            n,
            m,
            h,
            inv_4tau,
            e3,
            deconv,
            fft,
            grid: vec![Complex::new(0.0, 0.0); m],
            scratch,
        }
    }

    /// Empties the grid.
    pub fn clear(&mut self) {
        self.grid.fill(Complex::new(0.0, 0.0));
    }

    /// Adds the tone amp·cos(ω·n + phase) (ω in rad/sample, any real).
    #[inline]
    pub fn add(&mut self, amp: f64, omega: f64, phase_rad: f64) {
        let (s, c) = phase_rad.sin_cos();
        self.add_complex(amp * c, amp * s, omega);
    }

    /// Adds the tone Re(z·e^{jω·n}) with z = (re, im).
    #[inline(always)]
    pub fn add_complex(&mut self, re: f64, im: f64, omega: f64) {
        let x = omega - (omega * (1.0 / TAU)).floor() * TAU; // [0, 2π)
        // Centre the time axis: z·e^{jω·N/2}.
        let (s, c) = (omega * (self.n / 2) as f64).sin_cos();
        let (cr, ci) = (re * c - im * s, re * s + im * c);
        let k0f = (x / self.h).floor();
        let x0 = x - k0f * self.h; // [0, h)
        let k0 = k0f as isize;
        // φ(x0 − j·h) = E1·E2^j·E3_j with E1 = e^{−x0²/4τ}, E2 = e^{2·x0·h/4τ};
        // start at j = −SPREAD+1 with E1·E2^j in one exponential.
        let a = 2.0 * x0 * self.h * self.inv_4tau;
        let e2 = a.exp();
        let mut w12 = (-x0 * x0 * self.inv_4tau - (SPREAD as f64 - 1.0) * a).exp();
        let m = self.m as isize;
        let mut k = (k0 - (SPREAD as isize - 1)).rem_euclid(m) as usize;
        for &e3 in &self.e3 {
            let w = w12 * e3;
            let g = &mut self.grid[k];
            g.re += cr * w;
            g.im += ci * w;
            w12 *= e2;
            k += 1;
            if k == self.m {
                k = 0;
            }
        }
    }

    /// Adds Re of the gridded tones to `acc` (length N).
    #[inline(always)]
    pub fn finish_into(&mut self, acc: &mut [f32]) {
        self.fft.process_with_scratch(&mut self.grid, &mut self.scratch);
        let half = self.n / 2;
        for (i, (a, d)) in acc.iter_mut().zip(self.deconv.iter()).enumerate() {
            // n' = i − N/2 ↔ grid index (i − N/2) mod M.
            let idx = if i >= half { i - half } else { i + self.m - half };
            *a += (self.grid[idx].re * d) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn matches_direct_sum_to_minus_100_db() {
        for &n in &[512usize, 333, 64] {
            let mut g = Gridder::new(n);
            let mut rng = Rng::new(4);
            let tones: Vec<(f64, f64, f64)> = (0..200)
                .map(|_| (rng.uniform_range(0.1, 100.0), rng.uniform_range(-7.0, 7.0), rng.uniform() * TAU))
                .collect();
            g.clear();
            for &(a, w, p) in &tones {
                g.add(a, w, p);
            }
            let mut acc = vec![0f32; n];
            g.finish_into(&mut acc);
            let amp_sum: f64 = tones.iter().map(|t| t.0).sum();
            let mut err_max = 0.0f64;
            for (i, &v) in acc.iter().enumerate() {
                let want: f64 = tones.iter().map(|&(a, w, p)| a * (w * i as f64 + p).cos()).sum();
                err_max = err_max.max((v as f64 - want).abs());
            }
            // Relative to the sum of amplitudes (the largest possible sample).
            assert!(err_max / amp_sum < 1e-5, "n={n}: {err_max} vs {amp_sum}");
        }
    }
}
