//! Polar → Cartesian resampling, planned once per geometry.
//!
//! A [`CartesianPlan`] is built from a polar geometry (range axis, azimuths), a
//! [`CartesianGrid`] and the pose of the radar in the grid's frame — one pose for a scan
//! taken at rest, or one pose per azimuth for a motion-compensated scan. It stores, per output
//! cell, the index of its bilinear neighbourhood and the two interpolation weights; `apply`
//! then only gathers and blends (no allocation, no trigonometry).
//!
//! # Image conventions (see also `docs/imaging.md`)
//! - Output images are row-major `(height, width)`; row 0 is the top of the picture.
//! - Cell `(i, j)` has its centre at `right_m = (j − (W−1)/2)·c` and
//!   `up_m = ((H−1)/2 − i)·c` from the grid centre (`c` = cell size); pixel centres, not
//!   corners, sit on these coordinates, so an even W has no cell exactly at the centre.
//! - [`ImageFrame::World`] (north-oriented): right = +x (east), up = +y (north);
//!   cell centre = `(centre_x + right, centre_y + up)` in the world frame.
//! - [`ImageFrame::Vehicle`] (radar referenced): up = vehicle +x (forward), right = vehicle −y
//!   (the vehicle's right side); cell centre = `(centre_x + up, centre_y − right)` in the
//!   vehicle frame.
//! - A cell at `(x, y)` in the radar frame has range `hypot(x, y)` and azimuth
//!   `atan2(y, x)` (CCW from the radar's x axis, which is the vehicle's forward axis).
//! - Bilinear in (azimuth, range) with 360° wrap: the last row interpolates with the first.
//! - Empty cells (range outside the gate or the range axis, or inside an azimuth gap wider
//!   than `max_azimuth_gap_rad`) receive `fill` (default NaN): never a zero that looks like
//!   data. [`CartesianPlan::valid_mask`] says which cells hold data.

use crate::error::{K2piError, Result, check_finite_f64};
use crate::pose::Pose2;
use crate::scan::{AzimuthLayout, RangeAxis};
use std::f64::consts::TAU;

/// Which frame the image axes follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFrame {
    /// Radar referenced: up = vehicle forward (+x), right = vehicle right (−y).
    Vehicle,
    /// North oriented: up = north (+y), right = east (+x).
    World,
}

/// A W×H grid of square cells of `cell_m`, centred at `(centre_x_m, centre_y_m)` in `frame`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianGrid {
    pub width: usize,
    pub height: usize,
    pub cell_m: f64,
    pub centre_x_m: f64,
    pub centre_y_m: f64,
    pub frame: ImageFrame,
}

impl CartesianGrid {
    /// A square grid centred on the frame origin.
    pub fn square(width: usize, cell_m: f64, frame: ImageFrame) -> Self {
        Self {
            width,
            height: width,
            cell_m,
            centre_x_m: 0.0,
            centre_y_m: 0.0,
            frame,
        }
    }

    /// Checks sizes and cell size.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 || self.width > 16384 || self.height > 16384 {
            return Err(K2piError::out_of_range(
                "grid width/height",
                format!("{}x{}", self.width, self.height),
                "1..=16384 cells",
            ));
        }
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return Err(K2piError::out_of_range("cell_m", self.cell_m, "> 0 and finite"));
        }
        if !(self.centre_x_m.is_finite() && self.centre_y_m.is_finite()) {
            return Err(K2piError::invalid("grid centre", "must be finite"));
        }
        Ok(())
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.width * self.height
    }

    /// Centre of cell (row i, column j) in the grid's frame.
    pub fn cell_centre(&self, i: usize, j: usize) -> (f64, f64) {
        let right = (j as f64 - (self.width as f64 - 1.0) / 2.0) * self.cell_m;
        let up = ((self.height as f64 - 1.0) / 2.0 - i as f64) * self.cell_m;
        match self.frame {
            ImageFrame::World => (self.centre_x_m + right, self.centre_y_m + up),
            ImageFrame::Vehicle => (self.centre_x_m + up, self.centre_y_m - right),
        }
    }

    /// Fractional (row, column) of a point of the grid's frame (inverse of `cell_centre`).
    pub fn cell_of(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let (right, up) = match self.frame {
            ImageFrame::World => (x_m - self.centre_x_m, y_m - self.centre_y_m),
            ImageFrame::Vehicle => (-(y_m - self.centre_y_m), x_m - self.centre_x_m),
        };
        (
            (self.height as f64 - 1.0) / 2.0 - up / self.cell_m,
            right / self.cell_m + (self.width as f64 - 1.0) / 2.0,
        )
    }
}

/// The polar side of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PolarGeometry {
    pub range: RangeAxis,
    /// Antenna angle of each row, CCW from the radar x axis (cyclically monotonic).
    pub azimuth_rad: Vec<f64>,
    /// Cells nearer than this are empty (m); `None`: the first bin.
    pub gate_min_m: Option<f64>,
    /// Cells farther than this are empty (m); `None`: the last bin.
    pub gate_max_m: Option<f64>,
    /// Two neighbouring rows farther apart than this do not interpolate: the cells between
    /// them are empty (a missing azimuth). `None`: 1.5 × the median row step.
    pub max_azimuth_gap_rad: Option<f64>,
}

impl PolarGeometry {
    /// A geometry from a range axis and azimuths, default gate and gap.
    pub fn new(range_m: &[f64], azimuth_rad: &[f64]) -> Result<Self> {
        Ok(Self {
            range: RangeAxis::from_samples(range_m)?,
            azimuth_rad: azimuth_rad.to_vec(),
            gate_min_m: None,
            gate_max_m: None,
            max_azimuth_gap_rad: None,
        })
    }
}

const WEIGHT_ONE: f32 = 65535.0;

/// The lookup table of one polar geometry onto one grid. See the module docs.
#[derive(Debug, Clone)]
pub struct CartesianPlan {
    grid: CartesianGrid,
    azimuths: usize,
    bins: usize,
    /// Per valid cell, in output order: `[i0, w]` with `i0` the flat index of (row a0, bin g0)
    /// in the polar array and `w` the azimuth weight toward row a0+1 (high 16 bits) and the
    /// range weight toward g0+1 (low 16 bits), both in units of 1/65535.
    lut: Vec<[u32; 2]>,
    /// Runs of consecutive valid cells: (first output cell, length); their entries follow
    /// one another in `lut`. Every other cell is empty.
    runs: Vec<(u32, u32)>,
    valid_cells: usize,
    fill: f32,
}

/// Where one cell falls in polar coordinates.
struct PolarHit {
    row: usize,
    w_az: f64,
    g_f: f64,
    r_m: f64,
    gap_ok: bool,
}

impl CartesianPlan {
    /// Builds the plan. `frame_from_radar` is the pose of the radar in the grid's frame:
    /// one pose (a scan at rest) or one per azimuth row (motion compensation: each row is
    /// placed with its own pose, interpolated between rows for the cells between them).
    pub fn new(geometry: &PolarGeometry, grid: &CartesianGrid, frame_from_radar: &[Pose2]) -> Result<Self> {
        grid.validate()?;
        let n = geometry.azimuth_rad.len();
        let layout = AzimuthLayout::new(&geometry.azimuth_rad)?;
        let bins = geometry.range.bins;
        if n.checked_mul(bins).is_none_or(|v| v >= u32::MAX as usize) {
            return Err(K2piError::shape("polar", "fewer than 2^32 values", format!("{n}x{bins}")));
        }
        if frame_from_radar.len() != 1 && frame_from_radar.len() != n {
            return Err(K2piError::shape(
                "frame_from_radar",
                format!("1 pose or {n} poses (one per azimuth)"),
                format!("{} poses", frame_from_radar.len()),
            ));
        }
        for (k, p) in frame_from_radar.iter().enumerate() {
            check_finite_f64("frame_from_radar", &p.to_array()).map_err(|_| {
                K2piError::invalid("frame_from_radar", format!("pose {k} is not finite"))
            })?;
        }
        let r_first = geometry.range.first_m;
        let r_last = geometry.range.range_m(bins - 1);
        let gate_min = geometry.gate_min_m.unwrap_or(r_first).max(r_first);
        let gate_max = geometry.gate_max_m.unwrap_or(r_last).min(r_last);
        if !(gate_min.is_finite() && gate_max.is_finite()) || gate_min >= gate_max {
            return Err(K2piError::invalid(
                "range gate",
                format!("gate {gate_min}..{gate_max} m leaves no range inside the axis {r_first}..{r_last} m"),
            ));
        }
        let max_gap = geometry
            .max_azimuth_gap_rad
            .unwrap_or(1.5 * layout.median_step_rad);
        if !(max_gap.is_finite() && max_gap > 0.0) {
            return Err(K2piError::out_of_range("max_azimuth_gap_rad", max_gap, "> 0"));
        }
        let theta0 = geometry.azimuth_rad[0];
        let u = &layout.unwrapped_rad;
        let dir = layout.direction;
        let step = geometry.range.step_m;
        // Finds the row pair bracketing a radar-frame point.
        let locate = |qx: f64, qy: f64| -> PolarHit {
            let theta = qy.atan2(qx);
            let uu = (dir * (theta - theta0)).rem_euclid(TAU);
            let i = u.partition_point(|v| *v <= uu).saturating_sub(1);
            let (lo, hi) = if i + 1 < n { (u[i], u[i + 1]) } else { (u[n - 1], TAU) };
            let gap = hi - lo;
            let r_m = qx.hypot(qy);
            PolarHit {
                row: i,
                w_az: ((uu - lo) / gap).clamp(0.0, 1.0),
                g_f: (r_m - r_first) / step,
                r_m,
                gap_ok: gap <= max_gap * (1.0 + 1e-9),
            }
        };
        let moving = frame_from_radar.len() == n && n > 1;
        let reference = frame_from_radar[if moving { n / 2 } else { 0 }];
        let ref_inv = reference.inverse();
        let cells = grid.cells();
        let mut lut: Vec<[u32; 2]> = Vec::with_capacity(cells);
        let mut runs: Vec<(u32, u32)> = Vec::new();
        let mut valid_cells = 0;
        for i in 0..grid.height {
            for j in 0..grid.width {
                let (px, py) = grid.cell_centre(i, j);
                let (qx, qy) = ref_inv.transform_point(px, py);
                let mut hit = locate(qx, qy);
                if moving {
                    // Fixed-point iteration: the pose at the azimuth that sees the cell.
                    for _ in 0..3 {
                        let a = frame_from_radar[hit.row];
                        let b = frame_from_radar[(hit.row + 1) % n];
                        let pose = a.interpolate(&b, hit.w_az);
                        let (qx, qy) = pose.inverse().transform_point(px, py);
                        let next = locate(qx, qy);
                        let same = next.row == hit.row;
                        hit = next;
                        if same {
                            break;
                        }
                    }
                }
                let inside = hit.gap_ok
                    && hit.r_m >= gate_min - 1e-12
                    && hit.r_m <= gate_max + 1e-12
                    && hit.g_f >= -1e-9
                    && hit.g_f <= (bins - 1) as f64 + 1e-9;
                if inside {
                    let g_f = hit.g_f.clamp(0.0, (bins - 1) as f64);
                    let g0 = (g_f.floor() as usize).min(bins - 2);
                    let w_r = g_f - g0 as f64;
                    let wa = (hit.w_az * WEIGHT_ONE as f64).round() as u32;
                    let wr = (w_r * WEIGHT_ONE as f64).round() as u32;
                    lut.push([(hit.row * bins + g0) as u32, (wa << 16) | wr]);
                    let cell = (i * grid.width + j) as u32;
                    match runs.last_mut() {
                        Some((start, len)) if *start + *len == cell => *len += 1,
                        _ => runs.push((cell, 1)),
                    }
                    valid_cells += 1;
                }
            }
        }
        Ok(Self {
            grid: *grid,
            azimuths: n,
            bins,
            lut,
            runs,
            valid_cells,
            fill: f32::NAN,
        })
    }

    /// Sets the value written to empty cells (default NaN).
    pub fn with_fill(mut self, fill: f32) -> Self {
        self.fill = fill;
        self
    }

    /// The value written to empty cells.
    pub fn fill(&self) -> f32 {
        self.fill
    }

    /// The output grid.
    pub fn grid(&self) -> &CartesianGrid {
        &self.grid
    }

    /// (azimuths, bins) of the polar input.
    pub fn polar_shape(&self) -> (usize, usize) {
        (self.azimuths, self.bins)
    }

    /// Number of cells that receive data.
    pub fn valid_cells(&self) -> usize {
        self.valid_cells
    }

    /// `true` for cells that receive data, row-major (height, width).
    pub fn valid_mask(&self) -> Vec<bool> {
        let mut mask = vec![false; self.grid.cells()];
        for &(start, len) in &self.runs {
            let (a, b) = (start as usize, (start + len) as usize);
            if let Some(m) = mask.get_mut(a..b) {
                m.fill(true);
            }
        }
        mask
    }

    fn check(&self, power: &[f32], out_len: usize, what: &str) -> Result<()> {
        if power.len() != self.azimuths * self.bins {
            return Err(K2piError::shape(
                "power",
                format!("({}, {}) as planned", self.azimuths, self.bins),
                format!("{} values", power.len()),
            ));
        }
        if out_len != self.grid.cells() {
            return Err(K2piError::shape(
                what,
                format!("({}, {}) as planned", self.grid.height, self.grid.width),
                format!("{out_len} values"),
            ));
        }
        Ok(())
    }

    /// Resamples `power` (row-major (azimuths, bins)) into `out` (row-major (height, width)).
    /// Allocates nothing.
    pub fn apply(&self, power: &[f32], out: &mut [f32]) -> Result<()> {
        self.check(power, out.len(), "out")?;
        // Each cell is written once: the gaps between runs get `fill`, the runs get data.
        let mut next = 0usize;
        let mut off = 0usize;
        for &(start, len) in &self.runs {
            let (a, b) = (start as usize, (start + len) as usize);
            if let Some(gap) = out.get_mut(next..a) {
                gap.fill(self.fill);
            }
            let (Some(o), Some(e)) = (out.get_mut(a..b), self.lut.get(off..off + len as usize)) else {
                break; // unreachable: runs and lut are built together
            };
            for (o, &[k, w]) in o.iter_mut().zip(e) {
                *o = self.sample(power, k, w);
            }
            off += len as usize;
            next = b;
        }
        if let Some(tail) = out.get_mut(next..) {
            tail.fill(self.fill);
        }
        Ok(())
    }

    /// Resamples `power` and adds it into `sum`, counting each cell that received data in
    /// `counts` (the spatial integrator's inner loop). Allocates nothing.
    pub fn accumulate(&self, power: &[f32], sum: &mut [f32], counts: &mut [u32]) -> Result<()> {
        self.check(power, sum.len(), "sum")?;
        if counts.len() != sum.len() {
            return Err(K2piError::shape("counts", format!("{} values", sum.len()), format!("{}", counts.len())));
        }
        let mut off = 0usize;
        for &(start, len) in &self.runs {
            let (a, b) = (start as usize, (start + len) as usize);
            let (Some(s), Some(c), Some(e)) = (sum.get_mut(a..b), counts.get_mut(a..b), self.lut.get(off..off + len as usize)) else {
                break; // unreachable: runs and lut are built together
            };
            for (s, &[k, w]) in s.iter_mut().zip(e) {
                *s += self.sample(power, k, w);
            }
            // A separate pass so it vectorises.
            for c in c.iter_mut() {
                *c += 1;
            }
            off += len as usize;
        }
        Ok(())
    }

    /// Bilinear sample of one cell. `power.len() == azimuths·bins` was checked by the caller;
    /// the `min` clamps (no-ops for a valid plan) let the compiler drop the bounds checks.
    #[inline(always)]
    fn sample(&self, power: &[f32], k: u32, w: u32) -> f32 {
        let len = power.len();
        let nb = self.bins;
        let last = len - nb;
        let i0 = (k as usize).min(len - 2);
        let i1 = (if i0 >= last { i0 - last } else { i0 + nb }).min(len - 2);
        let scale = 1.0 / WEIGHT_ONE;
        let wa = (w >> 16) as f32 * scale;
        let wr = (w & 0xffff) as f32 * scale;
        let (p00, p01) = (power[i0], power[i0 + 1]);
        let (p10, p11) = (power[i1], power[i1 + 1]);
        let a = p00 + wr * (p01 - p00);
        let b = p10 + wr * (p11 - p10);
        a + wa * (b - a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn geometry(n: usize, bins: usize) -> PolarGeometry {
        let az: Vec<f64> = (0..n).map(|a| a as f64 * TAU / n as f64).collect();
        let r: Vec<f64> = (0..bins).map(|g| 3.0 + g as f64 * 0.25).collect();
        PolarGeometry::new(&r, &az).unwrap()
    }

    /// The obvious reference: bilinear in (azimuth, range) at one point, in f64.
    fn naive(power: &[f32], n: usize, bins: usize, x: f64, y: f64) -> Option<f64> {
        let r = x.hypot(y);
        let gf = (r - 3.0) / 0.25;
        if gf < 0.0 || gf > (bins - 1) as f64 {
            return None;
        }
        let af = y.atan2(x).rem_euclid(TAU) / (TAU / n as f64);
        let a0 = af.floor() as usize % n;
        let a1 = (a0 + 1) % n;
        let wa = af - af.floor();
        let g0 = (gf.floor() as usize).min(bins - 2);
        let wr = gf - g0 as f64;
        let v = |a: usize, g: usize| power[a * bins + g] as f64;
        let lo = v(a0, g0) * (1.0 - wr) + v(a0, g0 + 1) * wr;
        let hi = v(a1, g0) * (1.0 - wr) + v(a1, g0 + 1) * wr;
        Some(lo * (1.0 - wa) + hi * wa)
    }

    #[test]
    fn matches_naive_bilinear_with_wrap() {
        let (n, bins) = (360, 100);
        let geo = geometry(n, bins);
        let grid = CartesianGrid::square(101, 0.5, ImageFrame::Vehicle);
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        let mut rng = crate::rng::Rng::new(7);
        let power: Vec<f32> = (0..n * bins).map(|_| rng.uniform() as f32 * 40.0).collect();
        let mut out = vec![0.0; grid.cells()];
        plan.apply(&power, &mut out).unwrap();
        let mut checked = 0;
        for i in 0..grid.height {
            for j in 0..grid.width {
                let (x, y) = grid.cell_centre(i, j);
                let got = out[i * grid.width + j];
                match naive(&power, n, bins, x, y) {
                    Some(v) => {
                        assert!((got as f64 - v).abs() < 2e-3, "cell {i},{j}: {got} vs {v}");
                        checked += 1;
                    }
                    None => assert!(got.is_nan(), "cell {i},{j} should be empty"),
                }
            }
        }
        assert!(checked > 5000);
        assert_eq!(checked, plan.valid_cells());
    }

    #[test]
    fn vehicle_frame_axes() {
        // Energy at azimuth 90° (vehicle left) must appear on the image's left half.
        let (n, bins) = (360, 100);
        let geo = geometry(n, bins);
        let grid = CartesianGrid::square(64, 1.0, ImageFrame::Vehicle);
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        let mut power = vec![0.0f32; n * bins];
        for a in 87..=93 {
            for g in 0..bins {
                power[a * bins + g] = 1.0;
            }
        }
        let mut out = vec![0.0; grid.cells()];
        plan.apply(&power, &mut out).unwrap();
        let row = 32 * 64;
        assert!(out[row + 10] > 0.5 && out[row + 53] < 1e-6);
        // North-up with yaw = 90° (vehicle facing north): azimuth 0 is up.
        let gridw = CartesianGrid::square(64, 1.0, ImageFrame::World);
        let planw = CartesianPlan::new(&geo, &gridw, &[Pose2::new(0.0, 0.0, PI / 2.0)]).unwrap();
        let mut p0 = vec![0.0f32; n * bins];
        for a in [358, 359, 0, 1, 2] {
            for g in 0..bins {
                p0[a * bins + g] = 1.0;
            }
        }
        planw.apply(&p0, &mut out).unwrap();
        assert!(out[10 * 64 + 31] > 0.4 && out[53 * 64 + 31] < 1e-6);
    }

    #[test]
    fn gaps_and_gate_are_empty() {
        let (n, bins) = (360, 100);
        let mut geo = geometry(n, bins);
        geo.azimuth_rad.remove(45); // one missing azimuth: 44° → 46° is a 2° gap
        geo.gate_min_m = Some(5.0);
        let grid = CartesianGrid::square(101, 0.5, ImageFrame::Vehicle);
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        let power = vec![1.0f32; (n - 1) * bins];
        let mut out = vec![0.0; grid.cells()];
        plan.apply(&power, &mut out).unwrap();
        for i in 0..grid.height {
            for j in 0..grid.width {
                let (x, y) = grid.cell_centre(i, j);
                let r = x.hypot(y);
                let deg = y.atan2(x).rem_euclid(TAU).to_degrees();
                let v = out[i * grid.width + j];
                if r < 4.9 || r > 27.8 || (deg > 44.01 && deg < 45.99) {
                    assert!(v.is_nan(), "{i},{j} r={r} deg={deg}");
                } else if r > 5.1 && r < 27.6 && !(43.9..=46.1).contains(&deg) {
                    assert!((v - 1.0).abs() < 1e-5, "{i},{j} r={r} deg={deg} v={v}");
                }
            }
        }
        // Allowing 2.5 steps bridges the single missing row.
        geo.max_azimuth_gap_rad = Some(2.5f64.to_radians());
        let plan2 = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        assert!(plan2.valid_cells() > plan.valid_cells());
    }

    #[test]
    fn clockwise_rows_same_picture() {
        let (n, bins) = (360, 60);
        let geo = geometry(n, bins);
        let mut rng = crate::rng::Rng::new(3);
        let power: Vec<f32> = (0..n * bins).map(|_| rng.uniform() as f32).collect();
        // Same data with rows reversed and angles reversed.
        let mut az_cw = geo.azimuth_rad.clone();
        az_cw.reverse();
        let mut p_cw = Vec::with_capacity(power.len());
        for a in (0..n).rev() {
            p_cw.extend_from_slice(&power[a * bins..(a + 1) * bins]);
        }
        let r: Vec<f64> = (0..bins).map(|g| 3.0 + g as f64 * 0.25).collect();
        let geo_cw = PolarGeometry::new(&r, &az_cw).unwrap();
        let grid = CartesianGrid::square(80, 0.4, ImageFrame::Vehicle);
        let a = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        let b = CartesianPlan::new(&geo_cw, &grid, &[Pose2::identity()]).unwrap();
        let mut oa = vec![0.0; grid.cells()];
        let mut ob = vec![0.0; grid.cells()];
        a.apply(&power, &mut oa).unwrap();
        b.apply(&p_cw, &mut ob).unwrap();
        for (x, y) in oa.iter().zip(&ob) {
            assert!((x.is_nan() && y.is_nan()) || (x - y).abs() < 1e-4);
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let geo = geometry(36, 10);
        let grid = CartesianGrid::square(16, 1.0, ImageFrame::Vehicle);
        assert!(CartesianPlan::new(&geo, &grid, &[Pose2::identity(); 5]).is_err());
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        let mut out = vec![0.0; 16 * 16];
        assert!(matches!(plan.apply(&[0.0; 10], &mut out), Err(K2piError::Shape { .. })));
        assert!(matches!(plan.apply(&[0.0; 360], &mut out[..10]), Err(K2piError::Shape { .. })));
        let bad = CartesianGrid::square(0, 1.0, ImageFrame::Vehicle);
        assert!(CartesianPlan::new(&geo, &bad, &[Pose2::identity()]).is_err());
    }
}
