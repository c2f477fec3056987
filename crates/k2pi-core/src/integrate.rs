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
        crate::simd::dispatch_inline(#[inline(always)] || self.add_at_level(plan, power, scale))
    }

    /// [`SpatialIntegrator::add`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn add_at_level(&mut self, plan: &CartesianPlan, power: &[f32], scale: PowerScale) -> Result<()> {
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
        crate::simd::dispatch_inline(#[inline(always)] || self.mean_linear_into_at_level(out))
    }

    /// [`SpatialIntegrator::mean_linear_into`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn mean_linear_into_at_level(&self, out: &mut [f32]) -> Result<()> {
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
        crate::simd::dispatch_inline(#[inline(always)] || self.mean_db_into_at_level(out))
    }

    /// [`SpatialIntegrator::mean_db_into`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn mean_db_into_at_level(&self, out: &mut [f32]) -> Result<()> {
        self.mean_linear_into_at_level(out)?;
        db_of_mean_in_place(out, &self.counts);
        Ok(())
    }
}

/// The mean of the last `window` scans, updated scan by scan (the onboard integrator: per
/// revolution one scan enters and the oldest leaves, so its cost is one resample plus a few
/// passes over the grid instead of `window` resamples).
///
/// Exactness: sums are never decremented (no subtraction, so no cancellation and no drift
/// however many scans pass). The window is kept as two stacks: the older scans as suffix
/// sums (slot `i` holds the sum of the older scans from `i` on), the newer ones as their
/// own contributions with one running sum. The window sum is the oldest suffix plus the
/// running sum; when the older stack runs out, the newer scans are turned into suffix sums
/// (`window − 1` passes, once every `window` scans). Every result is thus a sum of exactly
/// the current scans' contributions with at most `window` f32 additions, the same error
/// class as a from-scratch [`SpatialIntegrator`] (relative ≤ `window`·2⁻²⁴ apart from it).
/// Counts are integers, added and removed exactly.
#[derive(Debug, Clone)]
pub struct SlidingIntegrator {
    grid: CartesianGrid,
    window: usize,
    /// Ring of `window` slots: a scan's linear contribution (0 where it is empty) or, for
    /// the older stack, a suffix sum.
    slots: Vec<Vec<f32>>,
    /// The valid runs (first cell, length) of each slot's scan.
    runs: Vec<Vec<(u32, u32)>>,
    /// Oldest slot, number of scans in the window, how many of the oldest are suffix sums.
    head: usize,
    len: usize,
    front: usize,
    /// Sum of the newer scans' contributions.
    back_sum: Vec<f32>,
    counts: Vec<u32>,
    scratch: Vec<f32>,
    pushed: usize,
}

impl SlidingIntegrator {
    /// An empty sliding window of `window` scans (≥ 1) on `grid`.
    pub fn new(grid: CartesianGrid, window: usize) -> Result<Self> {
        grid.validate()?;
        if window == 0 || window > 1000 {
            return Err(K2piError::out_of_range("window", window as f64, "1..=1000 scans"));
        }
        Ok(Self {
            grid,
            window,
            slots: vec![Vec::new(); window],
            runs: vec![Vec::new(); window],
            head: 0,
            len: 0,
            front: 0,
            back_sum: vec![0.0; grid.cells()],
            counts: vec![0; grid.cells()],
            scratch: Vec::new(),
            pushed: 0,
        })
    }

    /// The grid.
    pub fn grid(&self) -> &CartesianGrid {
        &self.grid
    }

    /// Scans in the window now (≤ `window`).
    pub fn scans(&self) -> usize {
        self.len
    }

    /// The window length.
    pub fn window(&self) -> usize {
        self.window
    }

    /// Scans pushed since the last reset.
    pub fn pushed(&self) -> usize {
        self.pushed
    }

    /// Forgets every scan (keeps the buffers).
    pub fn reset(&mut self) {
        self.head = 0;
        self.len = 0;
        self.front = 0;
        self.pushed = 0;
        self.back_sum.fill(0.0);
        self.counts.fill(0);
    }

    /// Adds the newest scan (`power` row-major (azimuths, bins) as `plan` expects, `plan`
    /// built on this grid); when the window is full the oldest scan leaves first.
    /// Allocates only while the window first fills (one grid per slot).
    pub fn push(&mut self, plan: &CartesianPlan, power: &[f32], scale: PowerScale) -> Result<()> {
        crate::simd::dispatch_inline(#[inline(always)] || self.push_at_level(plan, power, scale))
    }

    /// [`SlidingIntegrator::push`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn push_at_level(&mut self, plan: &CartesianPlan, power: &[f32], scale: PowerScale) -> Result<()> {
        if plan.grid() != &self.grid {
            return Err(K2piError::invalid("plan", "was built for a different grid than the integrator's"));
        }
        let (n, bins) = plan.polar_shape();
        if power.len() != n * bins {
            return Err(K2piError::shape("power", format!("({n}, {bins}) as planned"), format!("{} values", power.len())));
        }
        if let PowerScale::Log { db_per_unit } = scale
            && !(db_per_unit.is_finite() && db_per_unit > 0.0) {
            return Err(K2piError::out_of_range("db_per_unit", db_per_unit, "> 0"));
        }
        // Everything is checked: from here on the push cannot fail.
        if self.len == self.window {
            self.pop_oldest();
        }
        let linear: &[f32] = match scale {
            PowerScale::Linear => power,
            PowerScale::Log { db_per_unit } => {
                if self.scratch.len() != power.len() {
                    self.scratch.resize(power.len(), 0.0);
                }
                let k = (db_per_unit * std::f64::consts::LN_10 / 10.0) as f32;
                exp_scaled_into(&mut self.scratch, power, k);
                &self.scratch
            }
        };
        let w = self.window;
        let slot = (self.head + self.len) % w;
        let cells = self.grid.cells();
        let buf = &mut self.slots[slot];
        if buf.len() != cells {
            buf.resize(cells, 0.0);
        }
        buf.fill(0.0);
        plan.accumulate(linear, buf, &mut self.counts)?;
        let runs = &mut self.runs[slot];
        runs.clear();
        plan.for_each_valid_run(|start, len| runs.push((start as u32, len as u32)));
        for (s, &c) in self.back_sum.iter_mut().zip(buf.iter()) {
            *s += c;
        }
        self.len += 1;
        self.pushed += 1;
        Ok(())
    }

    /// Removes the oldest scan; turns the newer stack into suffix sums first if needed.
    #[inline(always)]
    fn pop_oldest(&mut self) {
        if self.len == 0 {
            return;
        }
        let w = self.window;
        if self.front == 0 {
            // Flip: slot k ← c_k + (suffix of k+1), newest to oldest. No subtraction.
            for age in (0..self.len.saturating_sub(1)).rev() {
                let (a, b) = ((self.head + age) % w, (self.head + age + 1) % w);
                let (lo, hi) = (a.min(b), a.max(b));
                let (left, right) = self.slots.split_at_mut(hi);
                let (dst, src) = if a < b { (&mut left[lo], &right[0]) } else { (&mut right[0], &left[lo]) };
                for (d, &s) in dst.iter_mut().zip(src.iter()) {
                    *d += s;
                }
            }
            self.front = self.len;
            self.back_sum.fill(0.0);
        }
        for &(start, len) in &self.runs[self.head] {
            let (a, b) = (start as usize, (start + len) as usize);
            if let Some(c) = self.counts.get_mut(a..b) {
                for c in c.iter_mut() {
                    *c = c.saturating_sub(1);
                }
            }
        }
        self.head = (self.head + 1) % w;
        self.len -= 1;
        self.front -= 1;
    }

    /// Per-cell count of the window's scans that reached the cell.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// Mean linear power of the window per cell into `out` (NaN where no scan of the
    /// window reached). Allocates nothing.
    pub fn mean_linear_into(&self, out: &mut [f32]) -> Result<()> {
        crate::simd::dispatch_inline(#[inline(always)] || self.mean_linear_into_at_level(out))
    }

    /// [`SlidingIntegrator::mean_linear_into`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn mean_linear_into_at_level(&self, out: &mut [f32]) -> Result<()> {
        if out.len() != self.back_sum.len() {
            return Err(K2piError::shape("out", format!("{} cells", self.back_sum.len()), format!("{}", out.len())));
        }
        let front = (self.front > 0).then(|| &self.slots[self.head]).filter(|s| s.len() == out.len());
        match front {
            Some(f) => {
                for (((o, &a), &b), &c) in out.iter_mut().zip(f.iter()).zip(&self.back_sum).zip(&self.counts) {
                    *o = if c == 0 { f32::NAN } else { (a + b) / c as f32 };
                }
            }
            None => {
                for ((o, &b), &c) in out.iter_mut().zip(&self.back_sum).zip(&self.counts) {
                    *o = if c == 0 { f32::NAN } else { b / c as f32 };
                }
            }
        }
        Ok(())
    }

    /// Mean power of the window in dB, 10·log10(mean linear) (NaN where no scan reached).
    pub fn mean_db_into(&self, out: &mut [f32]) -> Result<()> {
        crate::simd::dispatch_inline(#[inline(always)] || self.mean_db_into_at_level(out))
    }

    /// [`SlidingIntegrator::mean_db_into`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn mean_db_into_at_level(&self, out: &mut [f32]) -> Result<()> {
        self.mean_linear_into_at_level(out)?;
        db_of_mean_in_place(out, &self.counts);
        Ok(())
    }
}

/// Elements per block of the vectorised conversions below: each block takes the polynomial
/// path when all its inputs are in range, and the exact libm path otherwise.
const BLOCK: usize = 64;

/// 2^t for |t| ≤ 125 (the caller clamps): t = n + f with n the nearest integer, the
/// degree-7 Taylor series of 2^f on |f| ≤ ½ (relative error ≈ 2e-7, the rounding of f32)
/// times 2^n built from its exponent bits. Branch-free, so loops over it vectorise.
#[inline(always)]
fn pow2_poly(t: f32) -> f32 {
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
    // Round to nearest by the 1.5·2^23 trick (vectorises without SSE4.1 `round`); the sum's
    // low mantissa bits are n itself, so 2^n comes from integer lanes too (no float → int
    // conversion, whose saturating semantics keep LLVM from vectorising the loop).
    let big = t + 12_582_912.0;
    let n = big - 12_582_912.0;
    let f = t - n;
    let p = C[0] + f * (C[1] + f * (C[2] + f * (C[3] + f * (C[4] + f * (C[5] + f * (C[6] + f * C[7]))))));
    let ni = (big.to_bits() as i32).wrapping_sub(0x4B40_0000);
    p * f32::from_bits((ni.wrapping_add(127) as u32) << 23)
}

/// `dst[i] = exp(src[i] · k)` (dst.len() == src.len()). Polynomial 2^t (t = src·k·log2 e,
/// |t| ≤ 125, see [`pow2_poly`]) so the loop vectorises; blocks with any |t| > 125 or NaN
/// use `f32::exp` exactly.
#[inline(always)]
pub(crate) fn exp_scaled_into(dst: &mut [f32], src: &[f32], k: f32) {
    let k2 = k * std::f32::consts::LOG2_E;
    for (d, s) in dst.chunks_mut(BLOCK).zip(src.chunks(BLOCK)) {
        let mut ok = true;
        for (d, &v) in d.iter_mut().zip(s) {
            let t = v * k2;
            ok &= t.abs() <= 125.0;
            *d = pow2_poly(t.clamp(-125.0, 125.0));
        }
        if !ok {
            for (d, &v) in d.iter_mut().zip(s) {
                *d = (v * k).exp();
            }
        }
    }
}

/// `ln 10 / 10`: linear power = `exp(dB · DB_K)`.
const DB_K: f32 = (std::f64::consts::LN_10 / 10.0) as f32;

/// One value of the dB → linear conversions below, polynomial path: `(10^(v/10) clamped to
/// ≥ f32::MIN_POSITIVE, or 0 where v is not finite; whether v was finite; whether v was in the
/// polynomial's range)`. `abs() < ∞` is false for NaN and ±∞: one packed compare. Branch-free,
/// so the callers' loops vectorise.
#[inline(always)]
fn db_to_linear_poly(v: f32) -> (f32, bool, bool) {
    let finite = v.abs() < f32::INFINITY;
    let t = if finite { v * (DB_K * std::f32::consts::LOG2_E) } else { 0.0 };
    let e = pow2_poly(t.clamp(-125.0, 125.0));
    (if finite { e.max(f32::MIN_POSITIVE) } else { 0.0 }, finite, t.abs() <= 125.0)
}

/// The exact path of the same conversion (libm's exp), for a block with a value out of range.
#[inline]
fn db_to_linear_exact(v: f32) -> f32 {
    if v.is_finite() { (v * DB_K).exp().max(f32::MIN_POSITIVE) } else { 0.0 }
}

/// `dst[i] = 10^(src[i]/10)` clamped to ≥ `f32::MIN_POSITIVE` where `src[i]` is finite, and 0
/// where it is not (an empty cell); returns the number of finite values. The empty cells do
/// not send their block to the exact path (unlike [`exp_scaled_into`] on NaN); a block with a
/// finite value out of the polynomial's range (|dB| ≳ 376) uses `f32::exp` exactly. (The
/// reference of [`db_to_linear4`], which the scan images use.)
#[cfg(test)]
pub(crate) fn db_to_linear_valid(dst: &mut [f32], src: &[f32]) -> usize {
    let mut valid = 0usize;
    for (d, s) in dst.chunks_mut(BLOCK).zip(src.chunks(BLOCK)) {
        let mut ok = true;
        for (d, &v) in d.iter_mut().zip(s) {
            let (e, finite, in_range) = db_to_linear_poly(v);
            *d = e;
            ok &= in_range;
            valid += finite as usize;
        }
        if !ok {
            for (d, &v) in d.iter_mut().zip(s) {
                *d = db_to_linear_exact(v);
            }
        }
    }
    valid
}

/// [`db_to_linear_valid`] of 4 values (the polynomial unless one of them is out of its
/// range, then libm's exp for the 4), and how many were finite.
#[inline(always)]
pub(crate) fn db_to_linear4(v: [f32; 4]) -> ([f32; 4], u32) {
    let mut ok = true;
    let mut n_ok = 0u32;
    let mut d = [0.0f32; 4];
    for l in 0..4 {
        let (e, finite, in_range) = db_to_linear_poly(v[l]);
        d[l] = e;
        ok &= in_range;
        n_ok += finite as u32;
    }
    if !ok {
        for l in 0..4 {
            d[l] = db_to_linear_exact(v[l]);
        }
    }
    (d, n_ok)
}

/// [`db_to_linear_valid`] in place (the same blocks of 64, so the same values on the same
/// slice).
#[inline(always)]
pub(crate) fn db_to_linear_in_place(xs: &mut [f32]) -> usize {
    let mut valid = 0usize;
    for d in xs.chunks_mut(BLOCK) {
        let mut ok = true;
        let mut n_ok = 0u32;
        let mut exact = [0.0f32; BLOCK];
        for (x, e) in d.iter_mut().zip(exact.iter_mut()) {
            *e = *x;
            let (p, finite, in_range) = db_to_linear_poly(*x);
            *x = p;
            ok &= in_range;
            n_ok += finite as u32;
        }
        valid += n_ok as usize;
        if !ok {
            for (x, &v) in d.iter_mut().zip(exact.iter()) {
                *x = db_to_linear_exact(v);
            }
        }
    }
    valid
}

/// A mean linear power image (NaN where `counts` is 0) to dB in place, cells with no scan
/// kept NaN: the dB conversion's max() turns NaN into its other operand, so emptiness is
/// restored from the counts. Shared by both integrators.
#[inline(always)]
fn db_of_mean_in_place(out: &mut [f32], counts: &[u32]) {
    db_of_linear_in_place(out);
    for (o, &c) in out.iter_mut().zip(counts) {
        if c == 0 {
            *o = f32::NAN;
        }
    }
}

/// `x ← 10·log10(max(x, 1e-30))` in place. Polynomial ln on the mantissa (atanh series in
/// z = (m−1)/(m+1), |z| ≤ 0.2, truncation < 4e-9) for normal finite inputs so the loop
/// vectorises; blocks holding anything else (∞, NaN) use `f32::log10` exactly.
#[inline(always)]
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
    fn sliding_window_equals_the_from_scratch_mean_over_many_scans() {
        // 60 scans along a track (every third with per-azimuth poses), window 7: after every
        // push the sliding mean equals a from-scratch SpatialIntegrator of the same last
        // scans (counts exactly; means within 2·window·2⁻²⁴ relative: both are f32 sums of
        // ≤ window positive terms in different orders), with no growth over the run.
        let n = 120;
        let az: Vec<f64> = (0..n).map(|a| a as f64 * TAU / n as f64).collect();
        let r: Vec<f64> = (0..80).map(|g| 3.0 + g as f64 * 0.25).collect();
        let geo = PolarGeometry::new(&r, &az).unwrap();
        let grid = CartesianGrid { width: 90, height: 70, cell_m: 0.5, centre_x_m: 8.0, centre_y_m: 1.0, frame: ImageFrame::World };
        let window = 7;
        let mut sliding = SlidingIntegrator::new(grid, window).unwrap();
        let mut rng = Rng::new(17);
        let mut history: Vec<(CartesianPlan, Vec<f32>)> = Vec::new();
        let tol = 2.0 * window as f64 * 2f64.powi(-24);
        let mut worst = 0.0f64;
        for k in 0..60 {
            let s = k as f64 * 0.3;
            let poses: Vec<Pose2> = if k % 3 == 0 {
                (0..n).map(|a| Pose2::new(s + 0.3 * a as f64 / n as f64, 0.1 * s, 0.02 * s)).collect()
            } else {
                vec![Pose2::new(s, 0.1 * s, 0.02 * s)]
            };
            let plan = CartesianPlan::new(&geo, &grid, &poses).unwrap();
            // dB values with a wide spread (−40..+60 dB) so the linear sums span 10^10.
            let power: Vec<f32> = (0..n * 80).map(|_| (rng.uniform() * 100.0 - 40.0) as f32).collect();
            sliding.push(&plan, &power, PowerScale::Log { db_per_unit: 1.0 }).unwrap();
            history.push((plan, power));
            let mut scratch = SpatialIntegrator::new(grid).unwrap();
            for (p, v) in history.iter().rev().take(window) {
                scratch.add(p, v, PowerScale::Log { db_per_unit: 1.0 }).unwrap();
            }
            assert_eq!(sliding.counts(), scratch.counts(), "scan {k}");
            assert_eq!(sliding.scans(), window.min(k + 1));
            let mut a = vec![0.0; grid.cells()];
            let mut b = vec![0.0; grid.cells()];
            sliding.mean_linear_into(&mut a).unwrap();
            scratch.mean_linear_into(&mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                if y.is_nan() {
                    assert!(x.is_nan());
                } else {
                    worst = worst.max(((x - y) as f64 / *y as f64).abs());
                }
            }
            assert!(worst <= tol, "scan {k}: relative {worst} > {tol}");
        }
        assert!(worst > 0.0); // the two really sum in different orders
    }

    #[test]
    fn sliding_window_does_not_cancel_a_huge_scan_that_left() {
        // One scan 10^12 times brighter passes through a window of 4. Once it has left, the
        // mean is the from-scratch mean of the remaining scans to f32 rounding; a running
        // f32 sum that adds the newest and subtracts the oldest loses them entirely.
        let n = 90;
        let az: Vec<f64> = (0..n).map(|a| a as f64 * TAU / n as f64).collect();
        let r: Vec<f64> = (0..40).map(|g| 3.0 + g as f64 * 0.5).collect();
        let geo = PolarGeometry::new(&r, &az).unwrap();
        let grid = CartesianGrid::square(40, 1.0, ImageFrame::World);
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        let mut sliding = SlidingIntegrator::new(grid, 4).unwrap();
        let mut naive_sum = vec![0.0f32; grid.cells()];
        let mut ring: Vec<Vec<f32>> = Vec::new();
        let mut rng = Rng::new(3);
        let mut scans = Vec::new();
        for k in 0..12 {
            let level = if k == 2 { 1e12 } else { 1.0 };
            let p: Vec<f32> = (0..n * 40).map(|_| (level * (0.5 + rng.uniform())) as f32).collect();
            sliding.push(&plan, &p, PowerScale::Linear).unwrap();
            let mut img = vec![0.0f32; grid.cells()];
            let mut c = vec![0u32; grid.cells()];
            plan.accumulate(&p, &mut img, &mut c).unwrap();
            for (s, v) in naive_sum.iter_mut().zip(&img) {
                *s += v;
            }
            ring.push(img);
            if ring.len() > 4 {
                let old = ring.remove(0);
                for (s, v) in naive_sum.iter_mut().zip(&old) {
                    *s -= v;
                }
            }
            scans.push(p);
        }
        let mut scratch = SpatialIntegrator::new(grid).unwrap();
        for p in &scans[8..] {
            scratch.add(&plan, p, PowerScale::Linear).unwrap();
        }
        let mut a = vec![0.0; grid.cells()];
        let mut b = vec![0.0; grid.cells()];
        sliding.mean_linear_into(&mut a).unwrap();
        scratch.mean_linear_into(&mut b).unwrap();
        let (mut worst, mut naive_worst) = (0.0f64, 0.0f64);
        for ((x, y), (s, c)) in a.iter().zip(&b).zip(naive_sum.iter().zip(scratch.counts())) {
            if !y.is_nan() {
                worst = worst.max(((x - y) / y).abs() as f64);
                naive_worst = naive_worst.max(((s / *c as f32 - y) / y).abs() as f64);
            }
        }
        assert!(worst < 1e-6, "{worst}");
        assert!(naive_worst > 0.5, "the add/subtract running sum should have cancelled: {naive_worst}");
    }

    #[test]
    fn sliding_window_bad_input() {
        let grid = CartesianGrid::square(16, 1.0, ImageFrame::World);
        assert!(SlidingIntegrator::new(grid, 0).is_err());
        let mut s = SlidingIntegrator::new(grid, 3).unwrap();
        let az: Vec<f64> = (0..36).map(|a| a as f64 * TAU / 36.0).collect();
        let r: Vec<f64> = (0..10).map(|g| 3.0 + g as f64).collect();
        let geo = PolarGeometry::new(&r, &az).unwrap();
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        assert!(s.push(&plan, &[0.0; 10], PowerScale::Linear).is_err());
        assert!(s.push(&plan, &[0.0; 360], PowerScale::Log { db_per_unit: -1.0 }).is_err());
        let other = CartesianPlan::new(&geo, &CartesianGrid::square(8, 1.0, ImageFrame::World), &[Pose2::identity()]).unwrap();
        assert!(s.push(&other, &[0.0; 360], PowerScale::Linear).is_err());
        assert_eq!(s.scans(), 0);
        assert!(s.mean_linear_into(&mut [0.0; 3]).is_err());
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
        // dB → linear with empty cells: 0 and not counted, the rest as above.
        let mut lin = vec![0.0; src.len()];
        let valid = db_to_linear_valid(&mut lin, &src);
        assert_eq!(valid, src.iter().filter(|v| v.is_finite()).count());
        for (&v, &d) in src.iter().zip(&lin) {
            if !v.is_finite() {
                assert_eq!(d, 0.0, "{v}");
            } else {
                let truth = 10f64.powf(v as f64 / 10.0).max(f32::MIN_POSITIVE as f64);
                assert!(((d as f64 - truth) / truth).abs() < 5e-6 || (truth > f32::MAX as f64 && d.is_infinite()), "{v}: {d} vs {truth}");
            }
        }
        // In place: the same values.
        let mut inplace = src.clone();
        assert_eq!(db_to_linear_in_place(&mut inplace), valid);
        assert!(inplace.iter().zip(&lin).all(|(a, b)| a.to_bits() == b.to_bits()));
        // The 4-wide form (used where the polar → Cartesian pass cannot convert a row at a
        // time) is the same value for every group of 4 in a block without an out-of-range
        // value, and within the same bound otherwise.
        let mut four = src.clone();
        for b in four.chunks_mut(4) {
            let mut v = [f32::NAN; 4];
            v[..b.len()].copy_from_slice(b);
            let (d, _) = db_to_linear4(v);
            b.copy_from_slice(&d[..b.len()]);
        }
        for (g, (a, b)) in four.chunks(4).zip(lin.chunks(4)).enumerate() {
            let blk = (g * 4 / BLOCK) * BLOCK;
            let in_range = src[blk..(blk + BLOCK).min(src.len())].iter().all(|v| !v.is_finite() || v.abs() < 370.0);
            for (x, y) in a.iter().zip(b) {
                if in_range {
                    assert_eq!(x.to_bits(), y.to_bits(), "group {g}");
                } else {
                    assert!(x == y || ((x - y) / y).abs() < 5e-6, "group {g}: {x} vs {y}");
                }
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
