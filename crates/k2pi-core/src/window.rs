//! Spectral-analysis windows: coefficients, coherent gain, equivalent noise bandwidth and
//! measured peak side-lobe level.
//!
//! Conventions:
//! - Coefficients are **periodic** (DFT-even) by default: `w[n]` for `n = 0..N` is the
//!   symmetric window of length `N + 1` without its last sample, e.g. Hann
//!   `w[n] = 0.5 − 0.5·cos(2πn/N)`. This is the form for spectral analysis (its DFT has
//!   exact zeros at integer bins, so the ENBW and side-lobe figures are the textbook ones).
//!   [`Window::symmetric`] gives the filter-design form (`w[0] = w[N−1]`) for reference.
//! - Coherent gain `CG = Σw / N` (1 for the rectangular window): the amplitude of an on-bin
//!   sinusoid is scaled by `CG` relative to the rectangular window.
//! - Equivalent noise bandwidth `ENBW = N·Σw² / (Σw)²`, in bins (1 for rectangular).
//! - Peak side-lobe level: the highest lobe of `|W(f)|` outside the main lobe, in dB
//!   relative to the main-lobe peak, measured on a zero-padded DFT of the coefficients.
//!
//! Parsing ([`Window::parse`], case-insensitive): `"rect"` | `"rectangular"` | `"boxcar"`,
//! `"hann"` | `"hanning"`, `"hamming"`, `"blackman"`, `"blackman-harris"` |
//! `"blackmanharris"` | `"bh4"`, and `"kaiser:BETA"` (e.g. `"kaiser:8.6"`, `0 ≤ β ≤ 50`;
//! `"kaiser"` alone is an error because there is no universal default β).

use std::f64::consts::PI;
use std::fmt;

use realfft::RealFftPlanner;

use crate::error::{K2piError, Result};

/// A window shape (its length is given when coefficients are asked for).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Window {
    /// Boxcar: `w = 1`.
    Rectangular,
    /// Hann: `0.5 − 0.5·cos(2πn/N)`.
    Hann,
    /// Hamming: `0.54 − 0.46·cos(2πn/N)`.
    Hamming,
    /// Classic Blackman: `0.42 − 0.5·cos(2πn/N) + 0.08·cos(4πn/N)`.
    Blackman,
    /// 4-term Blackman–Harris (−92 dB): a0..a3 = 0.35875, 0.48829, 0.14128, 0.01168.
    BlackmanHarris,
    /// Kaiser–Bessel: `I0(β·√(1 − (2n/N − 1)²)) / I0(β)`.
    Kaiser {
        /// Shape parameter β (= π·α in harris's notation).
        beta: f64,
    },
}

/// Accepted spellings, for error messages.
pub const WINDOW_NAMES: &str =
    "rect | rectangular | boxcar, hann | hanning, hamming, blackman, blackman-harris | blackmanharris | bh4, kaiser:BETA (0 <= BETA <= 50, e.g. kaiser:8.6)";

impl Window {
    /// Parses a window name (see the module documentation for the spellings).
    pub fn parse(text: &str) -> Result<Self> {
        let t = text.trim().to_ascii_lowercase();
        let bad = |msg: String| K2piError::invalid("window", msg);
        let w = match t.as_str() {
            "rect" | "rectangular" | "boxcar" => Window::Rectangular,
            "hann" | "hanning" => Window::Hann,
            "hamming" => Window::Hamming,
            "blackman" => Window::Blackman,
            "blackman-harris" | "blackmanharris" | "blackman_harris" | "bh4" => Window::BlackmanHarris,
            "kaiser" => {
                return Err(bad(format!(
                    "'{text}': the Kaiser window needs its beta, e.g. 'kaiser:8.6'; accepted: {WINDOW_NAMES}"
                )));
            }
            s if s.starts_with("kaiser:") || s.starts_with("kaiser(") => {
                let arg = s[7..].trim_end_matches(')').trim();
                let beta: f64 = arg.parse().map_err(|_| {
                    bad(format!("'{text}': Kaiser beta '{arg}' is not a number; accepted: {WINDOW_NAMES}"))
                })?;
                Window::kaiser(beta)?
            }
            _ => {
                return Err(bad(format!("unknown window '{text}'; accepted: {WINDOW_NAMES}")));
            }
        };
        Ok(w)
    }

    /// A Kaiser window, checking `0 ≤ β ≤ 50`.
    pub fn kaiser(beta: f64) -> Result<Self> {
        if !beta.is_finite() || !(0.0..=50.0).contains(&beta) {
            return Err(K2piError::out_of_range("window kaiser beta", beta, "must be in [0, 50]"));
        }
        Ok(Window::Kaiser { beta })
    }

    /// Symmetric window of length `m` evaluated at `n` (0 ≤ n < m), via the generalized
    /// position `x = n/(m−1)` in [0, 1].
    fn eval(&self, x: f64) -> f64 {
        let c = |k: f64| (2.0 * PI * k * x).cos();
        match *self {
            Window::Rectangular => 1.0,
            Window::Hann => 0.5 - 0.5 * c(1.0),
            Window::Hamming => 0.54 - 0.46 * c(1.0),
            Window::Blackman => 0.42 - 0.5 * c(1.0) + 0.08 * c(2.0),
            Window::BlackmanHarris => 0.35875 - 0.48829 * c(1.0) + 0.14128 * c(2.0) - 0.01168 * c(3.0),
            Window::Kaiser { beta } => {
                let t = 2.0 * x - 1.0;
                bessel_i0(beta * (1.0 - t * t).max(0.0).sqrt()) / bessel_i0(beta)
            }
        }
    }

    /// Periodic (DFT-even) coefficients of length `n` (see the module documentation).
    pub fn coefficients(&self, n: usize) -> Vec<f64> {
        (0..n).map(|i| self.eval(i as f64 / n as f64)).collect()
    }

    /// Symmetric coefficients of length `n` (`w[0] = w[n−1]`).
    pub fn symmetric(&self, n: usize) -> Vec<f64> {
        if n <= 1 {
            return vec![1.0; n];
        }
        (0..n).map(|i| self.eval(i as f64 / (n - 1) as f64)).collect()
    }

    /// Coherent gain Σw/N of the periodic window of length `n`.
    pub fn coherent_gain(&self, n: usize) -> f64 {
        let w = self.coefficients(n);
        w.iter().sum::<f64>() / n.max(1) as f64
    }

    /// Equivalent noise bandwidth N·Σw²/(Σw)² in bins of the periodic window of length `n`.
    pub fn enbw_bins(&self, n: usize) -> f64 {
        let w = self.coefficients(n);
        let s1: f64 = w.iter().sum();
        let s2: f64 = w.iter().map(|v| v * v).sum();
        n as f64 * s2 / (s1 * s1)
    }

    /// Measured peak side-lobe level (dB, negative) of the periodic window of length `n`:
    /// `|W(f)|` on a DFT zero-padded 64×, the main lobe ends at the first local minimum
    /// after the peak, the side-lobe level is the highest value beyond it (up to fs/2).
    pub fn peak_sidelobe_db(&self, n: usize) -> f64 {
        let pad = 64;
        let m = n * pad;
        let mut planner = RealFftPlanner::<f64>::new();
        let fft = planner.plan_fft_forward(m);
        let mut input = vec![0.0; m];
        input[..n].copy_from_slice(&self.coefficients(n));
        let mut out = fft.make_output_vec();
        if fft.process(&mut input, &mut out).is_err() {
            return f64::NAN;
        }
        let mag: Vec<f64> = out.iter().map(|c| c.norm()).collect();
        let peak = mag[0];
        let mut k = 1;
        while k + 1 < mag.len() && mag[k + 1] <= mag[k] {
            k += 1;
        }
        let side = mag[k..].iter().cloned().fold(0.0, f64::max);
        20.0 * (side / peak).log10()
    }

    /// The canonical spelling (parses back to the same window).
    pub fn name(&self) -> String {
        match self {
            Window::Rectangular => "rect".into(),
            Window::Hann => "hann".into(),
            Window::Hamming => "hamming".into(),
            Window::Blackman => "blackman".into(),
            Window::BlackmanHarris => "blackman-harris".into(),
            Window::Kaiser { beta } => format!("kaiser:{beta}"),
        }
    }
}

impl fmt::Display for Window {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name())
    }
}

/// Modified Bessel function of the first kind, order 0 (power series; converges for all x).
pub fn bessel_i0(x: f64) -> f64 {
    let q = x * x / 4.0;
    let mut term = 1.0;
    let mut sum = 1.0;
    let mut k = 1.0;
    while term > sum * 1e-17 {
        term *= q / (k * k);
        sum += term;
        k += 1.0;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 512;

    fn check(w: Window, psl_db: f64, enbw: f64, tol_db: f64) {
        let got_psl = w.peak_sidelobe_db(N);
        let got_enbw = w.enbw_bins(N);
        assert!((got_psl - psl_db).abs() < tol_db, "{w}: side lobe {got_psl:.2} dB, textbook {psl_db}");
        assert!((got_enbw - enbw).abs() < 0.01, "{w}: ENBW {got_enbw:.4}, textbook {enbw}");
    }

    #[test]
    fn textbook_side_lobes_and_enbw() {
        // harris (1978), Table 1.
        check(Window::Rectangular, -13.26, 1.00, 0.1);
        check(Window::Hann, -31.47, 1.50, 0.1);
        check(Window::Hamming, -42.68, 1.36, 0.2);
        check(Window::Blackman, -58.11, 1.73, 0.2);
        check(Window::BlackmanHarris, -92.0, 2.00, 0.3);
        // Kaiser–Bessel, β = πα: α = 2, 2.5, 3, 3.5.
        check(Window::Kaiser { beta: 2.0 * PI }, -46.0, 1.50, 0.8);
        check(Window::Kaiser { beta: 2.5 * PI }, -57.0, 1.65, 0.8);
        check(Window::Kaiser { beta: 3.0 * PI }, -69.0, 1.80, 0.8);
        check(Window::Kaiser { beta: 3.5 * PI }, -82.0, 1.93, 0.8);
    }

    #[test]
    fn coherent_gains() {
        let cases = [
            (Window::Rectangular, 1.0),
            (Window::Hann, 0.5),
            (Window::Hamming, 0.54),
            (Window::Blackman, 0.42),
            (Window::BlackmanHarris, 0.35875),
        ];
        for (w, cg) in cases {
            assert!((w.coherent_gain(N) - cg).abs() < 1e-12, "{w}");
        }
    }

    #[test]
    fn periodic_and_symmetric_forms() {
        let p = Window::Hann.coefficients(8);
        assert!(p[0].abs() < 1e-15 && (p[4] - 1.0).abs() < 1e-15);
        let s = Window::Hann.symmetric(9);
        for (a, b) in p.iter().zip(&s) {
            assert!((a - b).abs() < 1e-15);
        }
        let s8 = Window::Hann.symmetric(8);
        assert!((s8[0] - s8[7]).abs() < 1e-15 && s8[0].abs() < 1e-15);
    }

    #[test]
    fn parsing() {
        assert_eq!(Window::parse("Hann").unwrap(), Window::Hann);
        assert_eq!(Window::parse("rect").unwrap(), Window::Rectangular);
        assert_eq!(Window::parse("bh4").unwrap(), Window::BlackmanHarris);
        assert_eq!(Window::parse("kaiser:8.6").unwrap(), Window::Kaiser { beta: 8.6 });
        for w in [Window::Hann, Window::Kaiser { beta: 3.5 }, Window::BlackmanHarris] {
            assert_eq!(Window::parse(&w.name()).unwrap(), w);
        }
        for bad in ["hannn", "kaiser", "kaiser:x", "kaiser:-1", "kaiser:nan", ""] {
            let e = Window::parse(bad).unwrap_err().to_string();
            assert!(e.contains("window") || e.contains("beta"), "{bad}: {e}");
        }
    }

    #[test]
    fn bessel_reference_values() {
        assert!((bessel_i0(0.0) - 1.0).abs() < 1e-15);
        assert!((bessel_i0(1.0) - 1.266_065_877_752_008_4).abs() < 1e-14);
        assert!((bessel_i0(10.0) - 2_815.716_628_466_254).abs() < 1e-8);
    }
}
