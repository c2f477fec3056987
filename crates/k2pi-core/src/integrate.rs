//! Spatial integration of scans into one fixed-frame grid (the paper's anti-speckle filter).
//!
//! Each scan is resampled by its own [`CartesianPlan`] (built on the integrator's grid, with
//! that scan's per-azimuth poses) and averaged **in linear power**: the integrator keeps a sum
//! of linear power and a count per cell; the mean is `sum / count`, and cells that no scan
//! reached are empty (NaN), not zero.
//!
//! Speckle is measured by the equivalent number of looks, `ENL = mean² / variance` of a
//! homogeneous region in linear power ([`equivalent_number_of_looks`]): fully developed
//! speckle has ENL = 1 per look, and averaging N independent looks multiplies it by N.

use crate::error::{K2piError, Result};
use crate::polar2cart::{CartesianGrid, CartesianPlan};

/// How the scan values relate to linear power.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PowerScale {
    /// Values are linear power already.
    Linear,
    /// Values are logarithmic: linear = 10^(value · db_per_unit / 10) (1.0 for dB).
    Log { db_per_unit: f64 },
}

/// Accumulates scans into one grid. See the module docs.
#[derive(Debug, Clone)]
pub struct SpatialIntegrator {
    grid: CartesianGrid,
    sum: Vec<f32>,
    counts: Vec<u32>,
    scratch: Vec<f32>,
    scans: usize,
}

impl SpatialIntegrator {
    /// An empty integrator on `grid`.
    pub fn new(grid: CartesianGrid) -> Result<Self> {
        grid.validate()?;
        Ok(Self {
            grid,
            sum: vec![0.0; grid.cells()],
            counts: vec![0; grid.cells()],
            scratch: Vec::new(),
            scans: 0,
        })
    }

    /// The grid.
    pub fn grid(&self) -> &CartesianGrid {
        &self.grid
    }

    /// Number of scans added since the last reset.
    pub fn scans(&self) -> usize {
        self.scans
    }

    /// Forgets every scan.
    pub fn reset(&mut self) {
        self.sum.fill(0.0);
        self.counts.fill(0);
        self.scans = 0;
    }

    /// Adds one scan: `power` row-major (azimuths, bins) as `plan` expects; `plan` must be
    /// built on this integrator's grid. Allocates only when the polar size changes.
    pub fn add(&mut self, plan: &CartesianPlan, power: &[f32], scale: PowerScale) -> Result<()> {
        if plan.grid() != &self.grid {
            return Err(K2piError::invalid(
                "plan",
                "was built for a different grid than the integrator's",
            ));
        }
        let (n, bins) = plan.polar_shape();
        if power.len() != n * bins {
            return Err(K2piError::shape("power", format!("({n}, {bins}) as planned"), format!("{} values", power.len())));
        }
        match scale {
            PowerScale::Linear => plan.accumulate(power, &mut self.sum, &mut self.counts)?,
            PowerScale::Log { db_per_unit } => {
                if !(db_per_unit.is_finite() && db_per_unit > 0.0) {
                    return Err(K2piError::out_of_range("db_per_unit", db_per_unit, "> 0"));
                }
                if self.scratch.len() != power.len() {
                    self.scratch.resize(power.len(), 0.0);
                }
                // 10^(v·k/10) = exp(v · k·ln10/10), once per polar bin (not per cell).
                let k = (db_per_unit * std::f64::consts::LN_10 / 10.0) as f32;
                exp_scaled_into(&mut self.scratch, power, k);
                plan.accumulate(&self.scratch, &mut self.sum, &mut self.counts)?;
            }
        }
        self.scans += 1;
        Ok(())
    }

    /// Per-cell count of scans that reached the cell.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// Mean linear power per cell into `out` (NaN where no scan reached). Allocates nothing.
    pub fn mean_linear_into(&self, out: &mut [f32]) -> Result<()> {
        if out.len() != self.sum.len() {
            return Err(K2piError::shape("out", format!("{} cells", self.sum.len()), format!("{}", out.len())));
        }
        for ((o, &s), &c) in out.iter_mut().zip(&self.sum).zip(&self.counts) {
            *o = if c == 0 { f32::NAN } else { s / c as f32 };
        }
        Ok(())
    }

    /// Mean power per cell in dB, 10·log10(mean linear) (NaN where no scan reached).
    pub fn mean_db_into(&self, out: &mut [f32]) -> Result<()> {
        self.mean_linear_into(out)?;
        db_of_linear_in_place(out);
        // NaN survives max() as the non-NaN operand, so restore emptiness explicitly.
        for (o, &c) in out.iter_mut().zip(&self.counts) {
            if c == 0 {
                *o = f32::NAN;
            }
        }
        Ok(())
    }
}

/// Elements per block of the vectorised conversions below: each block takes the polynomial
/// path when all its inputs are in range, and the exact libm path otherwise.
const BLOCK: usize = 64;

/// `dst[i] = exp(src[i] · k)` (dst.len() == src.len()). Polynomial 2^t (t = src·k·log2 e,
/// |t| ≤ 125, degree-7 Taylor of 2^f on |f| ≤ ½: relative error ≈ 2e-7, the rounding of f32)
/// so the loop vectorises; blocks with any |t| > 125 or NaN use `f32::exp` exactly.
fn exp_scaled_into(dst: &mut [f32], src: &[f32], k: f32) {
    let k2 = k * std::f32::consts::LOG2_E;
    const L: f32 = std::f32::consts::LN_2;
    const C: [f32; 8] = [
        1.0,
        L,
        L * L / 2.0,
        L * L * L / 6.0,
        L * L * L * L / 24.0,
        L * L * L * L * L / 120.0,
        L * L * L * L * L * L / 720.0,
        L * L * L * L * L * L * L / 5040.0,
    ];
    for (d, s) in dst.chunks_mut(BLOCK).zip(src.chunks(BLOCK)) {
        let mut ok = true;
        for (d, &v) in d.iter_mut().zip(s) {
            let t = v * k2;
            ok &= t.abs() <= 125.0;
            let t = t.clamp(-125.0, 125.0);
            // Round to nearest by the 1.5·2^23 trick (vectorises without SSE4.1 `round`).
            let n = (t + 12_582_912.0) - 12_582_912.0;
            let f = t - n;
            let p = C[0] + f * (C[1] + f * (C[2] + f * (C[3] + f * (C[4] + f * (C[5] + f * (C[6] + f * C[7]))))));
            let scale = f32::from_bits((((n as i32) + 127) as u32) << 23);
            *d = p * scale;
        }
        if !ok {
            for (d, &v) in d.iter_mut().zip(s) {
                *d = (v * k).exp();
            }
        }
    }
}

/// `x ← 10·log10(max(x, 1e-30))` in place. Polynomial ln on the mantissa (atanh series in
/// z = (m−1)/(m+1), |z| ≤ 0.2, truncation < 4e-9) for normal finite inputs so the loop
/// vectorises; blocks holding anything else (∞, NaN) use `f32::log10` exactly.
fn db_of_linear_in_place(xs: &mut [f32]) {
    const DB_PER_LN: f32 = 10.0 * std::f32::consts::LOG10_E;
    for blk in xs.chunks_mut(BLOCK) {
        let mut ok = true;
        for x in blk.iter() {
            let v = x.max(1e-30);
            ok &= v < f32::MAX;
        }
        if !ok {
            for x in blk.iter_mut() {
                *x = 10.0 * x.max(1e-30).log10();
            }
            continue;
        }
        for x in blk.iter_mut() {
            let v = x.max(1e-30);
            let bits = v.to_bits();
            let mut e = ((bits >> 23) & 0xff) as i32 - 127;
            let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
            let big = m > std::f32::consts::SQRT_2;
            m = if big { m * 0.5 } else { m };
            e += big as i32;
            let z = (m - 1.0) / (m + 1.0);
            let z2 = z * z;
            let ln_m = 2.0 * z * (1.0 + z2 * (1.0 / 3.0 + z2 * (1.0 / 5.0 + z2 * (1.0 / 7.0 + z2 * (1.0 / 9.0)))));
            *x = DB_PER_LN * (e as f32 * std::f32::consts::LN_2 + ln_m);
        }
    }
}

/// ENL = mean² / variance of the finite values of `linear_power` (population variance).
/// An error if fewer than 2 finite values or a zero variance.
pub fn equivalent_number_of_looks(linear_power: &[f32]) -> Result<f64> {
    let mut n = 0usize;
    let mut mean = 0.0f64;
    let mut m2 = 0.0f64;
    for &v in linear_power.iter().filter(|v| v.is_finite()) {
        n += 1;
        let d = v as f64 - mean;
        mean += d / n as f64;
        m2 += d * (v as f64 - mean);
    }
    if n < 2 {
        return Err(K2piError::Empty {
            what: "ENL region (finite values)".to_string(),
        });
    }
    let var = m2 / n as f64;
    if var <= 0.0 {
        return Err(K2piError::numerical("equivalent_number_of_looks", "zero variance"));
    }
    Ok(mean * mean / var)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::polar2cart::{ImageFrame, PolarGeometry};
    use crate::pose::Pose2;
    use crate::rng::Rng;
    use std::f64::consts::TAU;

    #[test]
    fn mean_of_constant_scans_and_counts() {
        let az: Vec<f64> = (0..360).map(|a| a as f64 * TAU / 360.0).collect();
        let r: Vec<f64> = (0..100).map(|g| 3.0 + g as f64 * 0.25).collect();
        let geo = PolarGeometry::new(&r, &az).unwrap();
        let grid = CartesianGrid::square(80, 0.5, ImageFrame::World);
        let mut integ = SpatialIntegrator::new(grid).unwrap();
        for (k, db) in [10.0f32, 20.0].iter().enumerate() {
            let plan = CartesianPlan::new(&geo, &grid, &[Pose2::new(k as f64 * 5.0, 0.0, 0.3)]).unwrap();
            integ.add(&plan, &vec![*db; 360 * 100], PowerScale::Log { db_per_unit: 1.0 }).unwrap();
        }
        let mut out = vec![0.0; grid.cells()];
        integ.mean_linear_into(&mut out).unwrap();
        let c = integ.counts();
        let mut seen = [0; 3];
        for (v, &n) in out.iter().zip(c) {
            seen[n as usize] += 1;
            match n {
                0 => assert!(v.is_nan()),
                1 => assert!((v - 10.0).abs() < 1e-3 || (v - 100.0).abs() < 1e-2),
                _ => assert!((v - 55.0).abs() < 1e-2),
            }
        }
        assert!(seen.iter().all(|&s| s > 0));
    }

    #[test]
    fn fast_conversions_match_libm() {
        // dB → linear over the whole useful range plus out-of-range and NaN blocks.
        let mut src: Vec<f32> = (0..20_000).map(|i| -200.0 + i as f32 * 0.02).collect();
        src.extend([f32::NAN, 500.0, -2000.0, f32::INFINITY, f32::NEG_INFINITY]);
        let k = (std::f64::consts::LN_10 / 10.0) as f32;
        let mut dst = vec![0.0; src.len()];
        exp_scaled_into(&mut dst, &src, k);
        for (&v, &d) in src.iter().zip(&dst) {
            let want = (v * k).exp();
            if want.is_nan() {
                assert!(d.is_nan(), "{v}");
            } else if want.is_infinite() || want == 0.0 {
                assert_eq!(d, want, "{v}");
            } else {
                // Against the f64 truth: the f32 argument's own rounding (|t| ≤ 125) bounds
                // both this and libm to a few 1e-6 relative.
                let truth = 10f64.powf(v as f64 / 10.0);
                assert!(((d as f64 - truth) / truth).abs() < 5e-6, "{v}: {d} vs {truth}");
                assert!(((want as f64 - truth) / truth).abs() < 5e-6, "{v}: libm {want}");
            }
        }
        // linear → dB, including 0 (floored at 1e-30), ∞ and NaN.
        let mut xs: Vec<f32> = (0..20_000).map(|i| 10f32.powf(-25.0 + i as f32 * 0.0025)).collect();
        xs.extend([0.0, f32::INFINITY, f32::NAN, 1.0, 55.0]);
        let mut db = xs.clone();
        db_of_linear_in_place(&mut db);
        for (&x, &d) in xs.iter().zip(&db) {
            let want = 10.0 * x.max(1e-30).log10();
            if want.is_finite() {
                assert!((d - want).abs() < 2e-5 * want.abs().max(1.0), "{x}: {d} vs {want}");
            } else {
                assert_eq!(d, want, "{x}");
            }
        }
    }

    #[test]
    fn enl_of_exponential_is_one() {
        let mut rng = Rng::new(5);
        let v: Vec<f32> = (0..200_000).map(|_| -(1.0 - rng.uniform()).ln() as f32).collect();
        let enl = equivalent_number_of_looks(&v).unwrap();
        assert!((enl - 1.0).abs() < 0.03, "{enl}");
        let avg: Vec<f32> = v.chunks(10).map(|c| c.iter().sum::<f32>() / 10.0).collect();
        let enl10 = equivalent_number_of_looks(&avg).unwrap();
        assert!((enl10 - 10.0).abs() < 0.6, "{enl10}");
        assert!(equivalent_number_of_looks(&[f32::NAN, 1.0]).is_err());
    }
}
