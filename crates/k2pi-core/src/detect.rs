//! Target detection: CFAR per azimuth on each ramp's power spectrum, sub-bin peak
//! refinement, and pairing of up- and down-ramp peaks into targets with range and radial
//! velocity.
//!
//! # CFAR ([`Cfar`])
//! On the calibrated *linear* power of one ramp, each cell under test `i` is compared with
//! `α·Z`, where `Z` is estimated from the training cells on both sides
//! (`guard_cells` cells next to `i` are skipped on each side, then `training_cells` per
//! side; near the edges only the cells that exist are used and `α` is recomputed for that
//! count):
//! - cell averaging (CA): `Z` = mean of the training cells and, for exponentially distributed
//!   noise power, `P_fa = (1 + α/N_t)^(−N_t)`, i.e. `α = N_t·(P_fa^(−1/N_t) − 1)`;
//! - ordered statistic (OS): `Z` = the k-th smallest training cell (k = ⌈rank·N_t⌉, rank
//!   3/4 by default) and `P_fa = Π_{i=0}^{k−1} (N_t − i)/(N_t − i + α)` (Rohling), solved for α
//!   by bisection.
//!
//! The threshold is given either as a false-alarm probability ([`Threshold::FalseAlarm`],
//! as above; exact for independent exponential cells — windowed bins are correlated, so the
//! real rate differs somewhat) or as a plain offset in dB over `Z`
//! ([`Threshold::OffsetDb`], `α = 10^(dB/10)` for both methods). A detection must also be
//! the maximum over `±guard_cells` (this rejects the side lobes of a strong target).
//!
//! # Sub-bin refinement ([`refine_peak`])
//! Gaussian interpolation (a parabola through the log power of the peak bin and its two
//! neighbours) gives a start; Newton's method then maximises `|X(ν)|²`, the discrete-time
//! Fourier transform of the windowed, de-meaned ramp evaluated at any frequency (with
//! its first and second derivatives, time centred on the ramp). The result is the
//! continuous-spectrum peak, unbiased by the window's shape or the FFT grid, and its power
//! is the peak power without scalloping loss.
//!
//! # Pairing ([`pair_peaks`])
//! Every up peak `f_up` and down peak `f_down` with `|f_up − f_down|/2 ≤ f_D,max` is a
//! candidate; its cost is `|f_D − f_D,s|/Δf + |P_up − P_down|/3 dB`, with `f_D = (f_up −
//! f_down)/2`, `f_D,s` the Doppler a stationary scatterer has at that azimuth and `Δf = fs/N`.
//! Candidates are taken greedily by increasing cost, each peak at most once. A pair
//! gives `range = (f_up + f_down)/2 / (2S/c)`, `radial_velocity = λ·(f_up − f_down)/4`
//! (positive: moving away) and `power_db` = the mean of the two linear peak powers, in dB.
//! Unpaired peaks and pairs whose range falls outside the gate are dropped.

use rustfft::num_complex::{Complex, Complex32};

use crate::error::{K2piError, Result};
use crate::range::{Beats, RangeProcessor, RangeScratch};

/// CFAR noise estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CfarMethod {
    /// Cell averaging.
    CellAveraging,
    /// Ordered statistic: the `rank`-quantile (0 < rank ≤ 1) of the training cells.
    OrderedStatistic {
        /// Quantile of the training cells used as the noise estimate (default 0.75).
        rank: f64,
    },
}

/// How the CFAR threshold factor α is set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Threshold {
    /// From a false-alarm probability per cell (0 < P_fa < 1).
    FalseAlarm(f64),
    /// A fixed factor over the noise estimate, in dB.
    OffsetDb(f64),
}

/// Parameters of a [`Cfar`] detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CfarConfig {
    /// Noise estimator.
    pub method: CfarMethod,
    /// Cells skipped on each side of the cell under test.
    pub guard_cells: usize,
    /// Training cells on each side.
    pub training_cells: usize,
    /// Threshold.
    pub threshold: Threshold,
}

impl Default for CfarConfig {
    fn default() -> Self {
        Self {
            method: CfarMethod::CellAveraging,
            guard_cells: 2,
            training_cells: 8,
            threshold: Threshold::FalseAlarm(1e-6),
        }
    }
}

/// A planned CFAR detector (α precomputed for every training-cell count).
#[derive(Debug, Clone)]
pub struct Cfar {
    config: CfarConfig,
    /// `alpha[nt]` for `nt` training cells (index 0 unused).
    alpha: Vec<f64>,
    /// `rank_index[nt]`: 0-based index of the order statistic (OS only).
    rank_index: Vec<usize>,
}

impl Cfar {
    /// Checks the parameters and precomputes the threshold factors.
    pub fn new(config: CfarConfig) -> Result<Self> {
        if config.training_cells == 0 || config.training_cells > 1000 {
            return Err(K2piError::out_of_range("training_cells", config.training_cells, "must be in [1, 1000]"));
        }
        if config.guard_cells > 1000 {
            return Err(K2piError::out_of_range("guard_cells", config.guard_cells, "must be in [0, 1000]"));
        }
        if let CfarMethod::OrderedStatistic { rank } = config.method
            && !(rank > 0.0 && rank <= 1.0) {
            return Err(K2piError::out_of_range("os_rank", rank, "must be in (0, 1]"));
        }
        match config.threshold {
            Threshold::FalseAlarm(p) if !(p > 0.0 && p < 1.0) => {
                return Err(K2piError::out_of_range("pfa", p, "must be in (0, 1)"));
            }
            Threshold::OffsetDb(d) if !(d.is_finite() && (0.0..=100.0).contains(&d)) => {
                return Err(K2piError::out_of_range("threshold_db", d, "must be in [0, 100] dB"));
            }
            _ => {}
        }
        let max_nt = 2 * config.training_cells;
        let mut alpha = vec![0.0; max_nt + 1];
        let mut rank_index = vec![0; max_nt + 1];
        for nt in 1..=max_nt {
            let k = match config.method {
                CfarMethod::CellAveraging => 0,
                CfarMethod::OrderedStatistic { rank } => ((rank * nt as f64).ceil() as usize).clamp(1, nt),
            };
            rank_index[nt] = k.saturating_sub(1);
            alpha[nt] = match (config.threshold, config.method) {
                (Threshold::OffsetDb(d), _) => 10f64.powf(d / 10.0),
                (Threshold::FalseAlarm(p), CfarMethod::CellAveraging) => nt as f64 * (p.powf(-1.0 / nt as f64) - 1.0),
                (Threshold::FalseAlarm(p), CfarMethod::OrderedStatistic { .. }) => os_alpha(p, nt, k),
            };
        }
        Ok(Self { config, alpha, rank_index })
    }

    /// The parameters.
    pub fn config(&self) -> &CfarConfig {
        &self.config
    }

    /// Threshold factor for `nt` training cells.
    pub fn alpha(&self, nt: usize) -> f64 {
        self.alpha.get(nt).copied().unwrap_or(f64::NAN)
    }

    /// Indices of the cells of `power` (linear) that exceed their threshold and are the
    /// maximum over `±guard_cells`; `hits` is cleared first; `work` is scratch.
    pub fn detect(&self, power: &[f32], work: &mut Vec<f32>, hits: &mut Vec<usize>) {
        hits.clear();
        let n = power.len();
        let g = self.config.guard_cells;
        let t = self.config.training_cells;
        for i in 0..n {
            let p = power[i];
            let a = i.saturating_sub(g);
            let b = (i + g + 1).min(n);
            if power[a..b].iter().enumerate().any(|(j, &q)| q > p || (q == p && a + j < i)) {
                continue;
            }
            work.clear();
            let l0 = i.saturating_sub(g + t);
            let l1 = i.saturating_sub(g);
            let r0 = (i + g + 1).min(n);
            let r1 = (i + g + 1 + t).min(n);
            work.extend_from_slice(&power[l0..l1]);
            work.extend_from_slice(&power[r0..r1]);
            let nt = work.len();
            if nt == 0 {
                continue;
            }
            let z = match self.config.method {
                CfarMethod::CellAveraging => work.iter().map(|&v| v as f64).sum::<f64>() / nt as f64,
                CfarMethod::OrderedStatistic { .. } => {
                    let k = self.rank_index[nt];
                    let (_, v, _) = work.select_nth_unstable_by(k, |x, y| x.total_cmp(y));
                    *v as f64
                }
            };
            if p as f64 > self.alpha[nt] * z {
                hits.push(i);
            }
        }
    }
}

/// OS-CFAR α for P_fa, `nt` training cells and order `k` (1-based), by bisection on log α.
fn os_alpha(pfa: f64, nt: usize, k: usize) -> f64 {
    let log_pfa = |alpha: f64| -> f64 {
        (0..k).map(|i| ((nt - i) as f64 / ((nt - i) as f64 + alpha)).ln()).sum()
    };
    let target = pfa.ln();
    let (mut lo, mut hi) = (1e-9f64, 1e12f64);
    for _ in 0..200 {
        let mid = (lo * hi).sqrt();
        if log_pfa(mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (lo * hi).sqrt()
}

/// Offset (in bins, in [−0.5, 0.5]) of the vertex of the parabola through the log powers
/// of three adjacent bins (Gaussian interpolation); 0 if the three do not make a peak.
pub fn gaussian_interpolate(p_left: f32, p_peak: f32, p_right: f32) -> f64 {
    let tiny = 1e-30f64;
    let (l, c, r) = (
        (p_left as f64).max(tiny).ln(),
        (p_peak as f64).max(tiny).ln(),
        (p_right as f64).max(tiny).ln(),
    );
    let den = l - 2.0 * c + r;
    if den >= 0.0 || !den.is_finite() {
        return 0.0;
    }
    (0.5 * (l - r) / den).clamp(-0.5, 0.5)
}

/// Refines a spectral peak of the (windowed) samples `y`: starting at `nu0` cycles per
/// sample, Newton iterations on `|X(ν)|²` with `X(ν) = Σ y_n·e^{−j2πν(n − (N−1)/2)}`.
/// Each step is limited to `max_step` cycles/sample and the result to `nu0 ± 2·max_step`;
/// if the curvature is not that of a maximum, the start is kept. Returns `(ν, |X(ν)|²)`.
pub fn refine_peak(y: &[Complex32], nu0: f64, max_step: f64) -> (f64, f64) {
    let mut nu = nu0;
    let (mut x, _, _) = dtft3(y, nu);
    for _ in 0..8 {
        let (xv, d1, d2) = dtft3(y, nu);
        x = xv;
        let g1 = 2.0 * (d1 * x.conj()).re;
        let g2 = 2.0 * (d1.norm_sqr() + (d2 * x.conj()).re);
        if !(g2 < 0.0) {
            break;
        }
        let step = (-g1 / g2).clamp(-max_step, max_step);
        let next = (nu + step).clamp(nu0 - 2.0 * max_step, nu0 + 2.0 * max_step);
        let done = (next - nu).abs() < 1e-9 * max_step;
        nu = next;
        if done {
            x = dtft3(y, nu).0;
            break;
        }
    }
    let xf = dtft3(y, nu).0;
    let _ = x;
    (nu, xf.norm_sqr())
}

/// `X(ν)`, `X'(ν)`, `X''(ν)` (derivatives in ν), time centred on the ramp.
fn dtft3(y: &[Complex32], nu: f64) -> (Complex<f64>, Complex<f64>, Complex<f64>) {
    let n = y.len();
    let c = (n as f64 - 1.0) / 2.0;
    let w = -std::f64::consts::TAU * nu;
    let step = Complex::<f64>::from_polar(1.0, w);
    let mut ph = Complex::<f64>::from_polar(1.0, -w * c);
    let (mut x0, mut x1, mut x2) = (Complex::new(0.0, 0.0), Complex::new(0.0, 0.0), Complex::new(0.0, 0.0));
    for (i, v) in y.iter().enumerate() {
        let t = i as f64 - c;
        let term = Complex::<f64>::new(v.re as f64, v.im as f64) * ph;
        x0 += term;
        x1 += term * t;
        x2 += term * (t * t);
        ph *= step;
    }
    let j2pi = Complex::<f64>::new(0.0, -std::f64::consts::TAU);
    (x0, x1 * j2pi, x2 * (j2pi * j2pi))
}

/// A refined spectral peak of one ramp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Beat frequency (Hz).
    pub frequency_hz: f64,
    /// Calibrated peak power (dB re unit amplitude, see [`crate::range`]).
    pub power_db: f64,
}

/// A target from an up/down pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Azimuth index in the revolution.
    pub azimuth: usize,
    /// Range (m).
    pub range_m: f64,
    /// Radial velocity (m/s, positive moving away).
    pub radial_velocity_mps: f64,
    /// Mean of the two ramps' peak powers (dB re unit amplitude).
    pub power_db: f64,
}

/// Parameters of the pairing step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairingConfig {
    /// Largest |radial velocity| considered (m/s).
    pub max_radial_velocity_mps: f64,
}

impl Default for PairingConfig {
    fn default() -> Self {
        Self {
            max_radial_velocity_mps: 20.0,
        }
    }
}

/// Pairs up- and down-ramp peaks (see the module documentation). `fd_stationary_hz` is
/// the Doppler of a stationary scatterer at this azimuth, `fd_max_hz` the largest |f_D|,
/// `bin_hz` the unpadded bin spacing fs/N. Appends `(up index, down index)` to `pairs`;
/// `work` is scratch.
pub fn pair_peaks(
    up: &[Peak],
    down: &[Peak],
    fd_stationary_hz: f64,
    fd_max_hz: f64,
    bin_hz: f64,
    work: &mut Vec<(f64, usize, usize)>,
    pairs: &mut Vec<(usize, usize)>,
) {
    work.clear();
    for (i, u) in up.iter().enumerate() {
        for (j, d) in down.iter().enumerate() {
            let fd = 0.5 * (u.frequency_hz - d.frequency_hz);
            if fd.abs() > fd_max_hz {
                continue;
            }
            let cost = (fd - fd_stationary_hz).abs() / bin_hz + (u.power_db - d.power_db).abs() / 3.0;
            work.push((cost, i, j));
        }
    }
    work.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut used_up: u128 = 0;
    let mut used_down: u128 = 0;
    for &(_, i, j) in work.iter() {
        // Bitsets cover 128 peaks per ramp; beyond that, fall back to a scan of `pairs`.
        let taken = if i < 128 && j < 128 {
            used_up & (1 << i) != 0 || used_down & (1 << j) != 0
        } else {
            pairs.iter().any(|&(a, b)| a == i || b == j)
        };
        if taken {
            continue;
        }
        if i < 128 {
            used_up |= 1 << i;
        }
        if j < 128 {
            used_down |= 1 << j;
        }
        pairs.push((i, j));
    }
}

/// Everything [`Detector::detect`] needs besides the range processor.
#[derive(Debug, Clone)]
pub struct Detector {
    cfar: Cfar,
    pairing: PairingConfig,
}

/// Working memory of a [`Detector`].
#[derive(Debug, Default)]
pub struct DetectScratch {
    work: Vec<f32>,
    hits: Vec<usize>,
    up: Vec<Peak>,
    down: Vec<Peak>,
    cand: Vec<(f64, usize, usize)>,
    pairs: Vec<(usize, usize)>,
}

impl Detector {
    /// A detector from its CFAR and pairing parameters.
    pub fn new(cfar: CfarConfig, pairing: PairingConfig) -> Result<Self> {
        let v = pairing.max_radial_velocity_mps;
        if !(v.is_finite() && v > 0.0 && v <= 1000.0) {
            return Err(K2piError::out_of_range("max_radial_velocity_mps", v, "must be in (0, 1000]"));
        }
        Ok(Self {
            cfar: Cfar::new(cfar)?,
            pairing,
        })
    }

    /// The CFAR plan.
    pub fn cfar(&self) -> &Cfar {
        &self.cfar
    }

    /// Refined CFAR peaks of one ramp (Doppler-free frequencies), appended to `peaks`.
    pub fn ramp_peaks(
        &self,
        rp: &RangeProcessor,
        x: Beats<'_>,
        band: (usize, usize),
        rs: &mut RangeScratch,
        ds: &mut DetectScratch,
        peaks_out: &mut Vec<Peak>,
    ) -> Result<()> {
        let (lo, hi) = band;
        rp.ramp_power(x, lo, hi, rs)?;
        let power = &rs.band[..hi - lo];
        self.cfar.detect(power, &mut ds.work, &mut ds.hits);
        let m = rp.fft_len() as f64;
        let n = rp.samples() as f64;
        let fs = rp.config().sample_rate_hz;
        let scale = 10f64.powf(rp.calibration_db(x.is_complex()) / 10.0);
        let start = peaks_out.len();
        for &k in &ds.hits {
            if k == 0 || k + 1 >= power.len() {
                continue;
            }
            let delta = gaussian_interpolate(power[k - 1], power[k], power[k + 1]);
            let nu0 = ((lo + k) as f64 + delta) / m;
            let (nu, p) = refine_peak(&rs.ywin[..rp.samples()], nu0, 0.5 / n);
            let f = nu * fs;
            // Two hits converging on the same peak (possible with zero padding): keep one.
            if peaks_out[start..].iter().any(|q| (q.frequency_hz - f).abs() < 0.1 * fs / n) {
                continue;
            }
            peaks_out.push(Peak {
                frequency_hz: f,
                power_db: 10.0 * (p * scale).max(1e-30).log10(),
            });
        }
        Ok(())
    }

    /// Targets of a revolution `(azimuths, 2, N)` appended to `out` (cleared first).
    #[allow(clippy::too_many_arguments)] // inputs, the output and the hot path's two reused scratch buffers
    pub fn detect(
        &self,
        rp: &RangeProcessor,
        beats: Beats<'_>,
        azimuths: usize,
        stationary_radial_velocity_mps: Option<&[f64]>,
        out: &mut Vec<Target>,
        rs: &mut RangeScratch,
        ds: &mut DetectScratch,
    ) -> Result<()> {
        out.clear();
        let n = rp.samples();
        if azimuths == 0 || beats.is_empty() {
            return Err(K2piError::Empty { what: "beats".into() });
        }
        if beats.len() != azimuths * 2 * n {
            return Err(K2piError::shape("beats", format!("(azimuths, 2, {n})"), format!("{} samples", beats.len())));
        }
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
        let cfg = rp.config();
        let hz_per_mps = cfg.doppler_hz_per_mps();
        let fd_max = self.pairing.max_radial_velocity_mps * hz_per_mps;
        let bin_hz = rp.bin_hz();
        let margin = (fd_max / bin_hz).ceil() as usize + self.cfar.config.guard_cells + 1;
        let top = if beats.is_complex() { rp.fft_len() } else { rp.fft_len() / 2 + 1 };
        let lo = rp.gate_lo().saturating_sub(margin).max(1);
        let hi = (rp.gate_hi() + margin).min(top);
        let bin_hz_unpadded = cfg.sample_rate_hz / n as f64;
        let bhm = cfg.beat_hz_per_m();
        let lambda = cfg.wavelength_m();
        for a in 0..azimuths {
            let mut up = std::mem::take(&mut ds.up);
            let mut down = std::mem::take(&mut ds.down);
            up.clear();
            down.clear();
            let shift_err = |e: K2piError, ramp: usize| match e {
                K2piError::NonFinite { index, what } => K2piError::NonFinite { what, index: (2 * a + ramp) * n + index },
                other => other,
            };
            let r_up = self
                .ramp_peaks(rp, beats_slice(&beats, 2 * a * n, n), (lo, hi), rs, ds, &mut up)
                .map_err(|e| shift_err(e, 0));
            let r_dn = match r_up {
                Ok(()) => self
                    .ramp_peaks(rp, beats_slice(&beats, (2 * a + 1) * n, n), (lo, hi), rs, ds, &mut down)
                    .map_err(|e| shift_err(e, 1)),
                Err(e) => Err(e),
            };
            if let Err(e) = r_dn {
                ds.up = up;
                ds.down = down;
                return Err(e);
            }
            let fd_s = stationary_radial_velocity_mps.map_or(0.0, |v| v[a] * hz_per_mps);
            ds.pairs.clear();
            pair_peaks(&up, &down, fd_s, fd_max, bin_hz_unpadded, &mut ds.cand, &mut ds.pairs);
            for &(i, j) in &ds.pairs {
                let (u, d) = (up[i], down[j]);
                let range_m = 0.5 * (u.frequency_hz + d.frequency_hz) / bhm;
                if range_m < cfg.range_min_m || range_m > cfg.range_max_m {
                    continue;
                }
                let p = 0.5 * (10f64.powf(u.power_db / 10.0) + 10f64.powf(d.power_db / 10.0));
                out.push(Target {
                    azimuth: a,
                    range_m,
                    radial_velocity_mps: lambda * (u.frequency_hz - d.frequency_hz) / 4.0,
                    power_db: 10.0 * p.log10(),
                });
            }
            ds.up = up;
            ds.down = down;
        }
        Ok(())
    }
}

fn beats_slice<'a>(b: &Beats<'a>, start: usize, n: usize) -> Beats<'a> {
    match *b {
        Beats::I16(x) => Beats::I16(&x[start..start + n]),
        Beats::F32(x) => Beats::F32(&x[start..start + n]),
        Beats::C32(x) => Beats::C32(&x[start..start + n]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RadarConfig;
    use crate::range::RangeOptions;
    use crate::rng::Rng;

    #[test]
    fn ca_alpha_matches_closed_form_and_os_alpha_solves_pfa() {
        let c = Cfar::new(CfarConfig::default()).unwrap();
        let a = c.alpha(16);
        assert!(((1.0 + a / 16.0).powf(-16.0) - 1e-6).abs() < 1e-12);
        let os = Cfar::new(CfarConfig { method: CfarMethod::OrderedStatistic { rank: 0.75 }, ..Default::default() }).unwrap();
        let k = 12;
        let a = os.alpha(16);
        let p: f64 = (0..k).map(|i| (16 - i) as f64 / ((16 - i) as f64 + a)).product();
        assert!((p / 1e-6 - 1.0).abs() < 1e-6, "{p}");
    }

    #[test]
    fn cfar_false_alarm_rate_on_exponential_noise() {
        // Independent exponential cells: the measured P_fa must match the design (1e-3).
        let mut rng = Rng::new(11);
        for method in [CfarMethod::CellAveraging, CfarMethod::OrderedStatistic { rank: 0.75 }] {
            let c = Cfar::new(CfarConfig { method, guard_cells: 0, training_cells: 16, threshold: Threshold::FalseAlarm(1e-3) }).unwrap();
            let x: Vec<f32> = (0..400_000).map(|_| -(1.0 - rng.uniform()).ln() as f32).collect();
            let mut work = Vec::new();
            let mut hits = Vec::new();
            c.detect(&x, &mut work, &mut hits);
            // guard 0: every cell is its own ±0 maximum, so hits / cells estimates P_fa.
            let rate = hits.len() as f64 / x.len() as f64;
            assert!(rate > 0.7e-3 && rate < 1.3e-3, "{method:?}: {rate}");
        }
    }

    #[test]
    fn refine_recovers_off_grid_frequency() {
        let n = 512;
        let w = crate::window::Window::Hann.coefficients(n);
        for &nu_true in &[40.0 / n as f64, 40.37 / n as f64, 97.5 / n as f64] {
            let y: Vec<Complex32> = (0..n)
                .map(|i| {
                    let v = (std::f64::consts::TAU * nu_true * i as f64 + 0.4).cos() * w[i];
                    Complex32::new(v as f32, 0.0)
                })
                .collect();
            let k = (nu_true * n as f64).round();
            let (nu, _) = refine_peak(&y, k / n as f64, 0.5 / n as f64);
            assert!(((nu - nu_true) * n as f64).abs() < 2e-4, "{} vs {}", nu * n as f64, nu_true * n as f64);
        }
    }

    #[test]
    fn detects_and_pairs_a_moving_target() {
        let cfg = RadarConfig::k2pi();
        let rp = RangeProcessor::new(&cfg, RangeOptions::default()).unwrap();
        let det = Detector::new(CfarConfig::default(), PairingConfig::default()).unwrap();
        let mut rs = rp.make_scratch();
        let mut ds = DetectScratch::default();
        let n = rp.samples();
        let fs = cfg.sample_rate_hz;
        let mut rng = Rng::new(3);
        let (r_m, v) = (57.31, 2.5);
        let f_r = r_m * cfg.beat_hz_per_m();
        let f_d = v * cfg.doppler_hz_per_mps();
        let mut x = vec![0i16; 2 * n];
        for i in 0..n {
            let t = i as f64 / fs;
            x[i] = (200.0 * (std::f64::consts::TAU * (f_r + f_d) * t).cos() + 2.0 * rng.normal()).round() as i16;
            x[n + i] = (200.0 * (std::f64::consts::TAU * (f_r - f_d) * t + 2.0).cos() + 2.0 * rng.normal()).round() as i16;
        }
        let mut out = Vec::new();
        det.detect(&rp, Beats::I16(&x), 1, Some(&[0.0]), &mut out, &mut rs, &mut ds).unwrap();
        assert_eq!(out.len(), 1, "{out:?}");
        assert!((out[0].range_m - r_m).abs() < 0.02, "{out:?}");
        assert!((out[0].radial_velocity_mps - v).abs() < 0.1, "{out:?}");
        assert!((out[0].power_db - 20.0 * 200f64.log10()).abs() < 0.5, "{out:?}");
    }
}
