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

/// Modes of the symmetric table's pass (`CartesianPlan::quadrant_pass`).
const WRITE: u8 = 0;
const ADD: u8 = 1;
const LINEAR: u8 = 2;

/// The lookup table of one polar geometry onto one grid. See the module docs.
#[derive(Debug, Clone)]
pub struct CartesianPlan {
    grid: CartesianGrid,
    azimuths: usize,
    bins: usize,
    table: Table,
    valid_cells: usize,
    fill: f32,
}

/// How a plan stores its cells.
#[derive(Debug, Clone)]
enum Table {
    /// One entry per valid cell, in output order: `[i0, w]` with `i0` the flat index of
    /// (row a0, bin g0) in the polar array and `w` the azimuth weight toward row a0+1 (high
    /// 16 bits) and the range weight toward g0+1 (low 16 bits), both in units of 1/65535.
    /// `runs` are the runs of consecutive valid cells (first output cell, length); their
    /// entries follow one another in `lut`. Every other cell is empty.
    General { lut: Vec<[u32; 2]>, runs: Vec<(u32, u32)> },
    /// A mirror-symmetric geometry (see [`Quadrant`]): one entry per valid cell of the
    /// top-right quadrant, applied to the four mirror images.
    Quadrant(Quadrant),
}

/// The table of a geometry symmetric under x → −x and y → −y of the image: the radar at the
/// grid centre (no motion), an even width and height, and `N` uniformly spaced rows (`N`
/// even) whose angles are symmetric about the image axes (twice the first row's image angle
/// is a whole number of row steps — true for rows on whole degrees with a yaw on a half
/// degree, as in the WORKLOADS geometry). A cell of the top-right quadrant at fractional row
/// `f = a0 + wa` then has its mirrors at rows `C − f` (left-right and up-down mirrors, with
/// their own constant `C`) and `f + N/2` (point mirror), with the same range bin and weights,
/// so one entry serves four cells and the table is a quarter of the general one.
#[derive(Debug)]
struct Quadrant {
    /// Per top-half image row `i` (0..height/2): the valid columns `p_lo..p_hi` of the
    /// right half (column `width/2 + p`), and where their entries start in `lut`. The range
    /// grows with `p` along a row, so the valid cells of a quadrant row are one interval.
    rows: Vec<(u32, u32, u32)>,
    /// Per valid top-right cell, in row order: `[l << 16 | g0, wa << 16 | wr]` with `l` the
    /// row `a0` counted from `first_row` (the top-right quadrant sees only about N/4 + 1
    /// rows), weights in units of 1/65535 as in the general table.
    lut: Vec<[u32; 2]>,
    /// The polar row of `l = 0`.
    first_row: usize,
    /// Per local row `l` (`local_rows` + 1 of them): the flat offsets (row × bins) of the two
    /// rows to blend, A then B (value = A + wa·(B − A)), for the four mirrors: top-right
    /// (a0, a0+1), top-left (C1−a0, C1−a0−1), bottom-right (C2−a0, C2−a0−1), bottom-left
    /// (a0+N/2, a0+N/2+1), all mod N. Note B of row `l` is A of row `l + 1` for every mirror.
    row_offsets: Vec<[u32; 8]>,
    /// Bins per polar row.
    bins: usize,
    /// Scratch: `mirrored`, `(local_rows + 1) × bins`, the polar values of the four mirrors' A rows
    /// interleaved, `mirrored[l·bins + g] = [P(A0(l), g), P(A1(l), g), P(A2(l), g),
    /// P(A3(l), g)]`, filled at each apply (and one row of results), so that one cell's four mirrors are four lanes of
    /// contiguous loads. Locked for the duration of an apply; a concurrent apply on the same
    /// plan takes the slower path that reads the polar rows directly.
    scratch: std::sync::Mutex<QuadScratch>,
}

/// The per-apply buffers of a [`Quadrant`] table.
#[derive(Debug)]
struct QuadScratch {
    /// `(local rows + 1) × bins` interleaved mirror rows (see `Quadrant::scratch`).
    mirrored: Vec<[f32; 4]>,
    /// One quadrant row of results, four mirrors per cell.
    row: Vec<[f32; 4]>,
}

impl QuadScratch {
    fn new(rows: usize, bins: usize, half_width: usize) -> Self {
        Self {
            mirrored: vec![[0.0; 4]; rows * bins],
            row: vec![[0.0; 4]; half_width],
        }
    }
}

impl Clone for Quadrant {
    fn clone(&self) -> Self {
        let row_len = self.rows.iter().map(|r| (r.1 - r.0) as usize).max().unwrap_or(0);
        Self {
            rows: self.rows.clone(),
            lut: self.lut.clone(),
            first_row: self.first_row,
            row_offsets: self.row_offsets.clone(),
            bins: self.bins,
            scratch: std::sync::Mutex::new(QuadScratch::new(self.row_offsets.len(), self.bins, row_len)),
        }
    }
}

/// Where one cell falls in polar coordinates.
#[derive(Debug, Clone, Copy)]
struct PolarHit {
    row: usize,
    w_az: f64,
    g_f: f64,
    r_m: f64,
    gap_ok: bool,
}

/// The validated inputs of a plan build, shared by both table layouts.
struct Setup<'a> {
    grid: CartesianGrid,
    n: usize,
    bins: usize,
    theta0: f64,
    dir: f64,
    unwrapped: Vec<f64>,
    median_step: f64,
    r_first: f64,
    step: f64,
    gate_min: f64,
    gate_max: f64,
    max_gap: f64,
    poses: &'a [Pose2],
}

impl<'a> Setup<'a> {
    fn new(geometry: &PolarGeometry, grid: &CartesianGrid, frame_from_radar: &'a [Pose2]) -> Result<Self> {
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
        Ok(Self {
            grid: *grid,
            n,
            bins,
            theta0: geometry.azimuth_rad[0],
            dir: layout.direction,
            unwrapped: layout.unwrapped_rad,
            median_step: layout.median_step_rad,
            r_first,
            step: geometry.range.step_m,
            gate_min,
            gate_max,
            max_gap,
            poses: frame_from_radar,
        })
    }

    /// The row pair bracketing a radar-frame point, and its range.
    #[inline]
    fn locate(&self, qx: f64, qy: f64) -> PolarHit {
        let n = self.n;
        let u = &self.unwrapped;
        let theta = qy.atan2(qx);
        let uu = (self.dir * (theta - self.theta0)).rem_euclid(TAU);
        let i = u.partition_point(|v| *v <= uu).saturating_sub(1);
        let lo = u.get(i).copied().unwrap_or(0.0);
        let hi = u.get(i + 1).copied().unwrap_or(TAU);
        let gap = hi - lo;
        let r_m = qx.hypot(qy);
        PolarHit {
            row: i,
            w_az: ((uu - lo) / gap).clamp(0.0, 1.0),
            g_f: (r_m - self.r_first) / self.step,
            r_m,
            gap_ok: gap <= self.max_gap * (1.0 + 1e-9) && i < n,
        }
    }

    /// The table entry of a hit, or `None` for an empty cell: `(row, g0, wa, wr)` with the
    /// weights in units of 1/65535.
    #[inline]
    fn entry(&self, hit: &PolarHit) -> Option<(usize, usize, u32, u32)> {
        let bins = self.bins;
        let inside = hit.gap_ok
            && hit.r_m >= self.gate_min - 1e-12
            && hit.r_m <= self.gate_max + 1e-12
            && hit.g_f >= -1e-9
            && hit.g_f <= (bins - 1) as f64 + 1e-9;
        if !inside {
            return None;
        }
        let g_f = hit.g_f.clamp(0.0, (bins - 1) as f64);
        let g0 = (g_f.floor() as usize).min(bins - 2);
        let w_r = g_f - g0 as f64;
        let wa = (hit.w_az * WEIGHT_ONE as f64).round() as u32;
        let wr = (w_r * WEIGHT_ONE as f64).round() as u32;
        Some((hit.row, g0, wa, wr))
    }

    fn moving(&self) -> bool {
        self.poses.len() == self.n && self.n > 1
    }

    /// The polar hit of one cell (with the per-azimuth pose fixed point when moving).
    fn hit_of_cell(&self, i: usize, j: usize, ref_inv: &Pose2) -> PolarHit {
        let n = self.n;
        let (px, py) = self.grid.cell_centre(i, j);
        let (qx, qy) = ref_inv.transform_point(px, py);
        let mut hit = self.locate(qx, qy);
        if self.moving() {
            // Fixed-point iteration: the pose at the azimuth that sees the cell.
            for _ in 0..3 {
                let a = self.poses[hit.row.min(n - 1)];
                let b = self.poses[(hit.row + 1) % n];
                let pose = a.interpolate(&b, hit.w_az);
                let (qx, qy) = pose.inverse().transform_point(px, py);
                let next = self.locate(qx, qy);
                let same = next.row == hit.row;
                hit = next;
                if same {
                    break;
                }
            }
        }
        hit
    }

    /// The reference pose: the only one, or the middle one of a moving scan.
    fn reference(&self) -> Pose2 {
        self.poses[if self.moving() { self.n / 2 } else { 0 }]
    }

    /// The mirror constants `(C1, C2)` if this geometry is mirror symmetric (see
    /// [`Quadrant`]), else `None`.
    fn mirror_constants(&self) -> Option<(usize, usize)> {
        let (n, g) = (self.n, &self.grid);
        if self.moving() || n < 4 || n % 2 != 0 || g.width % 2 != 0 || g.height % 2 != 0 {
            return None;
        }
        if n > 1 << 16 || self.bins > 1 << 16 {
            return None;
        }
        let s = TAU / n as f64;
        // Uniform rows, no gap (the gap limit admits one step).
        if self.unwrapped.iter().enumerate().any(|(k, u)| (u - k as f64 * s).abs() > 1e-9 * s)
            || s > self.max_gap * (1.0 + 1e-9)
            || (self.median_step - s).abs() > 1e-9 * s
        {
            return None;
        }
        // The radar at the grid centre.
        let p = self.poses.first()?;
        let tol = 1e-9 * g.cell_m;
        if (p.x_m - g.centre_x_m).abs() > tol || (p.y_m - g.centre_y_m).abs() > tol {
            return None;
        }
        // Image angle ψ (CCW from image right) of row 0: the grid frame angle is ψ (world)
        // or ψ − π/2 (vehicle: x = up, y = −right); the radar angle is that minus the yaw.
        let frame_offset = match g.frame {
            ImageFrame::World => 0.0,
            ImageFrame::Vehicle => std::f64::consts::FRAC_PI_2,
        };
        let psi0 = self.theta0 + p.yaw_rad + frame_offset;
        let whole = |c: f64| -> Option<usize> {
            let r = c.round();
            ((c - r).abs() <= 1e-6).then(|| (r as i64).rem_euclid(n as i64) as usize)
        };
        let c1 = whole(self.dir * (std::f64::consts::PI - 2.0 * psi0) / s)?;
        let c2 = whole(-2.0 * self.dir * psi0 / s)?;
        Some((c1, c2))
    }
}

/// The disc a scan can reach: the bounding circle of its radar positions grown by the
/// gate. Cells outside it are empty whatever the pose, so the build skips them.
struct Reach {
    centre: (f64, f64),
    radius_m: f64,
}

impl Reach {
    fn new(setup: &Setup<'_>) -> Self {
        let k = setup.poses.len().max(1) as f64;
        let cx = setup.poses.iter().map(|p| p.x_m).sum::<f64>() / k;
        let cy = setup.poses.iter().map(|p| p.y_m).sum::<f64>() / k;
        let rho = setup.poses.iter().map(|p| (p.x_m - cx).hypot(p.y_m - cy)).fold(0.0, f64::max);
        // One cell of margin keeps every cell the per-cell test could accept.
        Self {
            centre: (cx, cy),
            radius_m: setup.gate_max + rho + setup.grid.cell_m,
        }
    }

    /// The columns `j_lo..j_hi` of image row `i` whose centres may lie inside the disc.
    fn columns(&self, grid: &CartesianGrid, i: usize) -> (usize, usize) {
        let w = grid.width;
        // Along an image row the cell centre moves by one cell per column, in the frame
        // direction of "right"; find the chord of the disc on that line.
        let (x0, y0) = grid.cell_centre(i, 0);
        let (x1, y1) = grid.cell_centre(i, w.saturating_sub(1).max(1).min(w - 1));
        let steps = (w.saturating_sub(1)).max(1) as f64;
        let (dx, dy) = ((x1 - x0) / steps, (y1 - y0) / steps);
        let (ex, ey) = (x0 - self.centre.0, y0 - self.centre.1);
        let a = dx * dx + dy * dy;
        if w < 2 || a <= 0.0 {
            return (0, w);
        }
        // |e + t·d|² = R²  →  a t² + 2 b t + c = 0
        let b = ex * dx + ey * dy;
        let c = ex * ex + ey * ey - self.radius_m * self.radius_m;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return (0, 0);
        }
        let sq = disc.sqrt();
        let t_lo = ((-b - sq) / a).floor().max(0.0);
        let t_hi = ((-b + sq) / a).ceil() + 1.0;
        let lo = (t_lo as usize).min(w);
        let hi = (t_hi.max(0.0) as usize).min(w);
        (lo, hi.max(lo))
    }
}

/// Per-row data of a motion-compensated plan: each row's pose (with its cosine and sine),
/// the yaw step to the next row, the row's direction in the radar frame and its angular
/// width. The solver finds, per cell, the fractional row `f = row + w` at which the cell,
/// seen from the pose interpolated at `f`, lies at the angle of `f` — the same fixed point
/// as [`Setup::hit_of_cell`], solved by a warm-started iteration with a small-angle
/// arctangent relative to the current row instead of `atan2` and a binary search.
struct MovingRows {
    x: Vec<f64>,
    y: Vec<f64>,
    /// The position one row later: row k+1's, and for the last row its own extrapolated
    /// by one more step (the next row in time is the start of the *next* revolution, not
    /// row 0 of this one, which was a whole turn earlier).
    next_x: Vec<f64>,
    next_y: Vec<f64>,
    yaw: Vec<f64>,
    cos: Vec<f64>,
    sin: Vec<f64>,
    /// Shortest-arc yaw from row k to row k+1 (mod n).
    dyaw: Vec<f64>,
    /// Unit vector of row k's antenna angle in the radar frame.
    e: Vec<(f64, f64)>,
    /// Angular width of row k: u[k+1] − u[k] (the last row: 2π − u[n−1]).
    gap: Vec<f64>,
}

impl MovingRows {
    fn new(setup: &Setup<'_>) -> Self {
        let n = setup.n;
        let p = setup.poses;
        let u = &setup.unwrapped;
        let next = |k: usize| -> (f64, f64) {
            if k + 1 < n {
                (p[k + 1].x_m, p[k + 1].y_m)
            } else {
                (2.0 * p[n - 1].x_m - p[n - 2].x_m, 2.0 * p[n - 1].y_m - p[n - 2].y_m)
            }
        };
        Self {
            x: p.iter().map(|q| q.x_m).collect(),
            y: p.iter().map(|q| q.y_m).collect(),
            next_x: (0..n).map(|k| next(k).0).collect(),
            next_y: (0..n).map(|k| next(k).1).collect(),
            yaw: p.iter().map(|q| q.yaw_rad).collect(),
            cos: p.iter().map(|q| q.yaw_rad.cos()).collect(),
            sin: p.iter().map(|q| q.yaw_rad.sin()).collect(),
            dyaw: (0..n)
                .map(|k| {
                    let k = if k + 1 < n { k } else { n - 2 }; // the last row: the previous step
                    crate::pose::wrap_angle(p[k + 1].yaw_rad - p[k].yaw_rad)
                })
                .collect(),
            e: (0..n)
                .map(|k| {
                    let th = setup.theta0 + setup.dir * u[k];
                    (th.cos(), th.sin())
                })
                .collect(),
            gap: (0..n)
                .map(|k| u.get(k + 1).copied().unwrap_or(TAU) - u[k])
                .collect(),
        }
    }

    /// The cell `p` (grid frame) in the radar frame of the pose interpolated at row `k`,
    /// weight `w` (translation linear, yaw on the shortest arc, as `Pose2::interpolate`;
    /// the last row extrapolates its own step instead of jumping back to row 0's pose).
    #[inline]
    fn to_radar(&self, k: usize, w: f64, p: (f64, f64)) -> (f64, f64) {
        let tx = self.x[k] + w * (self.next_x[k] - self.x[k]);
        let ty = self.y[k] + w * (self.next_y[k] - self.y[k]);
        let d = w * self.dyaw[k];
        let (c, s) = if d.abs() <= 0.05 {
            // sin/cos of a small angle by series (truncation < 1e-17), rotated onto row k's.
            let d2 = d * d;
            let sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)));
            let cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)));
            (self.cos[k] * cd - self.sin[k] * sd, self.sin[k] * cd + self.cos[k] * sd)
        } else {
            let (s, c) = (self.yaw[k] + d).sin_cos();
            (c, s)
        };
        let (ux, uy) = (p.0 - tx, p.1 - ty);
        (c * ux + s * uy, -s * ux + c * uy)
    }

    /// Locates a radar-frame point starting from row `k`: its angle from row k by a
    /// small-angle arctangent, then whole rows stepped off. Falls back to the exact
    /// `Setup::locate` when the point is more than a few degrees from row k.
    #[inline]
    fn locate_near(&self, setup: &Setup<'_>, k: usize, q: (f64, f64)) -> PolarHit {
        let n = self.x.len();
        let (ex, ey) = self.e[k];
        let cr = ex * q.1 - ey * q.0;
        let dt = ex * q.0 + ey * q.1;
        if !(dt > 0.0 && cr.abs() <= 0.1 * dt) {
            return setup.locate(q.0, q.1);
        }
        let t = cr / dt;
        let t2 = t * t;
        // atan(t) for |t| ≤ 0.1: the series to t^13 (truncation < 1e-15).
        let at = t * (1.0 - t2 * (1.0 / 3.0 - t2 * (1.0 / 5.0 - t2 * (1.0 / 7.0 - t2 * (1.0 / 9.0 - t2 * (1.0 / 11.0 - t2 / 13.0))))));
        let mut phi = setup.dir * at;
        let mut k = k;
        for _ in 0..8 {
            if phi < 0.0 {
                k = if k == 0 { n - 1 } else { k - 1 };
                phi += self.gap[k];
            } else if phi >= self.gap[k] {
                phi -= self.gap[k];
                k = if k + 1 == n { 0 } else { k + 1 };
            } else {
                break;
            }
        }
        if phi < 0.0 || phi >= self.gap[k] {
            return setup.locate(q.0, q.1);
        }
        let gap = self.gap[k];
        let r_m = (q.0 * q.0 + q.1 * q.1).sqrt();
        PolarHit {
            row: k,
            w_az: (phi / gap).clamp(0.0, 1.0),
            g_f: (r_m - setup.r_first) / setup.step,
            r_m,
            gap_ok: gap <= setup.max_gap * (1.0 + 1e-9),
        }
    }

    /// Solves one cell from the fractional row `guess` (or from the reference pose): returns
    /// the hit and its fractional row for the next cell's warm start.
    fn solve(&self, setup: &Setup<'_>, p: (f64, f64), guess: Option<f64>, ref_inv: &Pose2) -> (PolarHit, f64) {
        let n = self.x.len();
        let nf = n as f64;
        let mut hit = match guess {
            Some(f) => {
                let k = (f.floor() as usize).min(n - 1);
                self.locate_near(setup, k, self.to_radar(k, f - k as f64, p))
            }
            None => {
                let (qx, qy) = ref_inv.transform_point(p.0, p.1);
                setup.locate(qx, qy)
            }
        };
        let mut f = hit.row as f64 + hit.w_az;
        // Iterate to a fixed point of f (a contraction: the radar moves little in one row
        // compared with the distance to the cell); 1e-7 row is far below the 1/65535 weights.
        for _ in 0..40 {
            let q = self.to_radar(hit.row, hit.w_az, p);
            let next = self.locate_near(setup, hit.row, q);
            let f_next = next.row as f64 + next.w_az;
            let mut d = f_next - f;
            if d > nf / 2.0 {
                d -= nf;
            } else if d < -nf / 2.0 {
                d += nf;
            }
            hit = next;
            f = f_next;
            if d.abs() < 1e-7 {
                break;
            }
        }
        (hit, f)
    }
}

impl CartesianPlan {
    /// Builds the plan. `frame_from_radar` is the pose of the radar in the grid's frame:
    /// one pose (a scan at rest) or one per azimuth row (motion compensation: each row is
    /// placed with its own pose, interpolated between rows for the cells between them).
    ///
    /// A centred, mirror-symmetric geometry at rest (see [`CartesianPlan::is_symmetric`])
    /// stores a quarter of the table and applies it to the four mirror images; any other
    /// geometry stores one entry per cell. Both give the same image.
    pub fn new(geometry: &PolarGeometry, grid: &CartesianGrid, frame_from_radar: &[Pose2]) -> Result<Self> {
        let setup = Setup::new(geometry, grid, frame_from_radar)?;
        match setup.mirror_constants() {
            Some((c1, c2)) => Ok(Self::build_quadrant(&setup, c1, c2)),
            None => Ok(Self::build_general(&setup)),
        }
    }

    /// As [`CartesianPlan::new`] but always with the general (one entry per cell) table:
    /// the reference the symmetric layout is tested against, and for callers that want it.
    pub fn new_general(geometry: &PolarGeometry, grid: &CartesianGrid, frame_from_radar: &[Pose2]) -> Result<Self> {
        let setup = Setup::new(geometry, grid, frame_from_radar)?;
        Ok(Self::build_general(&setup))
    }

    fn build_general(setup: &Setup<'_>) -> Self {
        let grid = setup.grid;
        let bins = setup.bins;
        let ref_inv = setup.reference().inverse();
        let moving = setup.moving().then(|| MovingRows::new(setup));
        let reach = Reach::new(setup);
        let mut lut: Vec<[u32; 2]> = Vec::with_capacity(grid.cells());
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for i in 0..grid.height {
            let (j_lo, j_hi) = reach.columns(&grid, i);
            // Warm start of the motion fixed point: the previous cell's solution.
            let mut guess: Option<f64> = None;
            for j in j_lo..j_hi {
                let hit = match &moving {
                    Some(m) => {
                        let p = grid.cell_centre(i, j);
                        let (mut hit, mut f) = m.solve(setup, p, guess, &ref_inv);
                        if guess.is_some() && setup.entry(&hit).is_none() {
                            // Near the start/end seam a cell can be seen twice (at the start and
                            // at the end of the revolution): two fixed points. If the one
                            // continuous with the neighbour is out of the gate, take the one
                            // reached from the mid pose.
                            let (h, g) = m.solve(setup, p, None, &ref_inv);
                            if setup.entry(&h).is_some() {
                                (hit, f) = (h, g);
                            }
                        }
                        // Warm-start the next cell: the fixed point continuous along the row.
                        guess = Some(f);
                        hit
                    }
                    None => setup.hit_of_cell(i, j, &ref_inv),
                };
                if let Some((row, g0, wa, wr)) = setup.entry(&hit) {
                    lut.push([(row * bins + g0) as u32, (wa << 16) | wr]);
                    let cell = (i * grid.width + j) as u32;
                    match runs.last_mut() {
                        Some((start, len)) if *start + *len == cell => *len += 1,
                        _ => runs.push((cell, 1)),
                    }
                }
            }
        }
        let valid_cells = lut.len();
        Self {
            grid,
            azimuths: setup.n,
            bins,
            table: Table::General { lut, runs },
            valid_cells,
            fill: f32::NAN,
        }
    }

    fn build_quadrant(setup: &Setup<'_>, c1: usize, c2: usize) -> Self {
        let grid = setup.grid;
        let (n, bins) = (setup.n, setup.bins);
        let (hw, hh) = (grid.width / 2, grid.height / 2);
        let ref_inv = setup.reference().inverse();
        let mut rows = Vec::with_capacity(hh);
        let mut lut: Vec<[u32; 2]> = Vec::with_capacity(hw * hh);
        let mut symmetric = true;
        for i in 0..hh {
            let start = lut.len();
            let mut p_lo = None;
            let mut p_hi = 0;
            for p in 0..hw {
                let hit = setup.hit_of_cell(i, hw + p, &ref_inv);
                if let Some((row, g0, wa, wr)) = setup.entry(&hit) {
                    if p_lo.is_some() && p_hi != p {
                        symmetric = false; // not one interval (cannot happen for a disc)
                    }
                    p_lo.get_or_insert(p);
                    p_hi = p + 1;
                    lut.push([((row as u32) << 16) | g0 as u32, (wa << 16) | wr]);
                }
            }
            let p_lo = p_lo.unwrap_or(0);
            let p_hi = p_hi.max(p_lo);
            rows.push((p_lo as u32, p_hi as u32, start as u32));
        }
        if !symmetric {
            return Self::build_general(setup);
        }
        // The rows the top-right quadrant uses form one cyclic interval of about N/4 + 1
        // rows: find where it starts, and renumber the entries' rows from there.
        let mut used = vec![false; n];
        for e in &lut {
            if let Some(u) = used.get_mut((e[0] >> 16) as usize) {
                *u = true;
            }
        }
        let starts: Vec<usize> = (0..n).filter(|&a| used[a] && !used[(a + n - 1) % n]).collect();
        let (first_row, span) = match starts.as_slice() {
            [s] => (*s, (0..n).take_while(|k| used[(s + k) % n]).count()),
            _ => (0, n), // all rows used (a tiny grid) or none: number them from 0
        };
        for e in &mut lut {
            let a = (e[0] >> 16) as usize;
            let l = (a + n - first_row) % n;
            e[0] = ((l as u32) << 16) | (e[0] & 0xffff);
        }
        let half = n / 2;
        let b = bins as u32;
        let row_offsets: Vec<[u32; 8]> = (0..=span)
            .map(|l| {
                let a = (first_row + l) % n;
                let m1 = (c1 + n - a) % n;
                let m2 = (c2 + n - a) % n;
                let m3 = (a + half) % n;
                let rows = [a, (a + 1) % n, m1, (m1 + n - 1) % n, m2, (m2 + n - 1) % n, m3, (m3 + 1) % n];
                rows.map(|r| r as u32 * b)
            })
            .collect();
        let scratch = std::sync::Mutex::new(QuadScratch::new(row_offsets.len(), bins, hw));
        let valid_cells = 4 * lut.len();
        Self {
            grid,
            azimuths: n,
            bins,
            table: Table::Quadrant(Quadrant { rows, lut, first_row, row_offsets, bins, scratch }),
            valid_cells,
            fill: f32::NAN,
        }
    }

    /// `true` if this plan uses the mirror-symmetric (quarter) table: a centred grid of even
    /// size at rest, `N` even uniformly spaced azimuths symmetric about the image axes.
    pub fn is_symmetric(&self) -> bool {
        matches!(self.table, Table::Quadrant(_))
    }

    /// Calls `f(first cell, length)` for each run of consecutive valid cells (row-major
    /// cell indices), in increasing order.
    pub fn for_each_valid_run(&self, f: impl FnMut(usize, usize)) {
        self.for_each_run(f)
    }

    /// Calls `f(first cell, length)` for each run of consecutive valid cells, in order.
    fn for_each_run(&self, mut f: impl FnMut(usize, usize)) {
        match &self.table {
            Table::General { runs, .. } => {
                for &(start, len) in runs {
                    f(start as usize, len as usize);
                }
            }
            Table::Quadrant(q) => {
                let (w, h) = (self.grid.width, self.grid.height);
                let hw = w / 2;
                let rows_top = q.rows.iter().enumerate();
                let rows_bottom = q.rows.iter().enumerate().rev().map(|(i, r)| (h - 1 - i, r));
                for (i, &(lo, hi, _)) in rows_top.chain(rows_bottom) {
                    let (lo, hi) = (lo as usize, hi as usize);
                    if hi > lo {
                        f(i * w + hw - hi, hi - lo);
                        f(i * w + hw + lo, hi - lo);
                    }
                }
            }
        }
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
        self.for_each_run(|start, len| {
            if let Some(m) = mask.get_mut(start..start + len) {
                m.fill(true);
            }
        });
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
        crate::simd::dispatch_inline(#[inline(always)] || self.apply_at_level(power, out))
    }

    /// [`CartesianPlan::apply`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn apply_at_level(&self, power: &[f32], out: &mut [f32]) -> Result<()> {
        self.check(power, out.len(), "out")?;
        match &self.table {
            Table::General { lut, runs } => {
                // Each cell is written once: the gaps between runs get `fill`, the runs data.
                let mut next = 0usize;
                let mut off = 0usize;
                for &(start, len) in runs {
                    let (a, b) = (start as usize, (start + len) as usize);
                    if let Some(gap) = out.get_mut(next..a) {
                        gap.fill(self.fill);
                    }
                    let (Some(o), Some(e)) = (out.get_mut(a..b), lut.get(off..off + len as usize)) else {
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
            }
            Table::Quadrant(q) => {
                self.quadrant_pass::<WRITE>(q, power, out, None);
            }
        }
        Ok(())
    }

    /// Resamples `power_db` (dB, row-major (azimuths, bins)) and writes its linear power
    /// `10^(dB/10)` into `out`: exactly `apply` then [`db_to_linear_valid`]
    /// (`crate::integrate`), i.e. ≥ `f32::MIN_POSITIVE` where the sample is finite, 0 where it
    /// is NaN and in the empty cells (whatever `fill` is), in one pass for the symmetric
    /// table (no dB image written and read back; the empty cells skip the power). Returns
    /// the number of cells holding data. The 2^x polynomial is taken per group of 4 values
    /// instead of 64 (a group holding |dB| > 376 uses libm's exp), so only values next to such
    /// a sample can differ from the two-pass result, by ≤ 5e-6 relative. Allocates nothing.
    pub fn apply_db_to_linear(&self, power_db: &[f32], out: &mut [f32]) -> Result<usize> {
        crate::simd::dispatch_inline(#[inline(always)] || self.apply_db_to_linear_at_level(power_db, out))
    }

    /// [`CartesianPlan::apply_db_to_linear`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn apply_db_to_linear_at_level(&self, power_db: &[f32], out: &mut [f32]) -> Result<usize> {
        self.check(power_db, out.len(), "out")?;
        match &self.table {
            Table::General { lut, runs } => {
                // As `apply`, with 0 in the gaps and each run converted in place.
                let (mut next, mut off, mut valid) = (0usize, 0usize, 0usize);
                for &(start, len) in runs {
                    let (a, b) = (start as usize, (start + len) as usize);
                    if let Some(gap) = out.get_mut(next..a) {
                        gap.fill(0.0);
                    }
                    let (Some(o), Some(e)) = (out.get_mut(a..b), lut.get(off..off + len as usize)) else {
                        break; // unreachable: runs and lut are built together
                    };
                    for (o, &[k, w]) in o.iter_mut().zip(e) {
                        *o = self.sample(power_db, k, w);
                    }
                    valid += crate::integrate::db_to_linear_in_place(o);
                    off += len as usize;
                    next = b;
                }
                if let Some(tail) = out.get_mut(next..) {
                    tail.fill(0.0);
                }
                Ok(valid)
            }
            Table::Quadrant(q) => Ok(self.quadrant_pass::<LINEAR>(q, power_db, out, None)),
        }
    }

    /// [`CartesianPlan::apply_db_to_linear`] (the same values), also saying per image row
    /// whether every valid cell of the plan in that row received data (`full_rows[i]`,
    /// `height` flags): then the row's cells holding data are exactly the plan's. Known from
    /// the symmetric table's pass; the general table says `false` for every row.
    pub(crate) fn apply_db_to_linear_rows(&self, power_db: &[f32], out: &mut [f32], full_rows: &mut [bool]) -> Result<usize> {
        crate::simd::dispatch_inline(#[inline(always)] || self.apply_db_to_linear_rows_at_level(power_db, out, full_rows))
    }

    /// [`CartesianPlan::apply_db_to_linear_rows`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn apply_db_to_linear_rows_at_level(&self, power_db: &[f32], out: &mut [f32], full_rows: &mut [bool]) -> Result<usize> {
        if full_rows.len() != self.grid.height {
            return Err(K2piError::shape("full_rows", format!("{} flags", self.grid.height), format!("{}", full_rows.len())));
        }
        full_rows.fill(false);
        match &self.table {
            Table::Quadrant(q) => {
                self.check(power_db, out.len(), "out")?;
                Ok(self.quadrant_pass::<LINEAR>(q, power_db, out, Some(full_rows)))
            }
            Table::General { .. } => self.apply_db_to_linear_at_level(power_db, out),
        }
    }

    /// Resamples `power` and adds it into `sum`, counting each cell that received data in
    /// `counts` (the spatial integrator's inner loop). Allocates nothing.
    pub fn accumulate(&self, power: &[f32], sum: &mut [f32], counts: &mut [u32]) -> Result<()> {
        crate::simd::dispatch_inline(#[inline(always)] || self.accumulate_at_level(power, sum, counts))
    }

    /// [`CartesianPlan::accumulate`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn accumulate_at_level(&self, power: &[f32], sum: &mut [f32], counts: &mut [u32]) -> Result<()> {
        self.check(power, sum.len(), "sum")?;
        if counts.len() != sum.len() {
            return Err(K2piError::shape("counts", format!("{} values", sum.len()), format!("{}", counts.len())));
        }
        match &self.table {
            Table::General { lut, runs } => {
                let mut off = 0usize;
                for &(start, len) in runs {
                    let (a, b) = (start as usize, (start + len) as usize);
                    let (Some(s), Some(e)) = (sum.get_mut(a..b), lut.get(off..off + len as usize)) else {
                        break; // unreachable: runs and lut are built together
                    };
                    for (s, &[k, w]) in s.iter_mut().zip(e) {
                        *s += self.sample(power, k, w);
                    }
                    off += len as usize;
                }
            }
            Table::Quadrant(q) => {
                self.quadrant_pass::<ADD>(q, power, sum, None);
            }
        }
        // A separate pass so it vectorises.
        self.for_each_run(|start, len| {
            if let Some(c) = counts.get_mut(start..start + len) {
                for c in c.iter_mut() {
                    *c += 1;
                }
            }
        });
        Ok(())
    }

    /// The symmetric table's pass over the image: each quadrant row's entries give four
    /// image rows' cells (top right forward, top left backward, bottom right forward, bottom
    /// left backward). `MODE`: [`WRITE`] writes (and fills the empty cells), [`ADD`] adds,
    /// [`LINEAR`] writes the linear power of the dB samples (0 = empty, see
    /// [`CartesianPlan::apply_db_to_linear`]). Returns the cells written with data in
    /// [`LINEAR`] mode (0 otherwise).
    ///
    /// `full_rows` ([`LINEAR`] only): set `true` for the image rows whose plan cells all
    /// received data.
    #[inline(always)]
    fn quadrant_pass<const MODE: u8>(&self, q: &Quadrant, power: &[f32], out: &mut [f32], mut full_rows: Option<&mut [bool]>) -> usize {
        let (w, h) = (self.grid.width, self.grid.height);
        let (hw, hh) = (w / 2, h / 2);
        let bins = self.bins;
        let fill = if MODE == LINEAR { 0.0 } else { self.fill };
        let mut valid = 0usize;
        // Interleave the mirrors' rows once per call (≈ N/4 rows × bins × 4 values); if another
        // thread is applying this plan right now, read the polar rows directly instead.
        let mut guard = q.scratch.try_lock().ok();
        if let Some(s) = guard.as_deref_mut() {
            for (dst, t) in s.mirrored.chunks_exact_mut(bins).zip(&q.row_offsets) {
                let src = [0, 2, 4, 6].map(|k| power.get(t[k] as usize..t[k] as usize + bins).unwrap_or(&[]));
                let rows = src[0].iter().zip(src[1]).zip(src[2]).zip(src[3]);
                for (d, (((&p0, &p1), &p2), &p3)) in dst.iter_mut().zip(rows) {
                    *d = [p0, p1, p2, p3];
                }
            }
        }
        let scale = 1.0 / WEIGHT_ONE;
        let (top, bottom) = out.split_at_mut(hh * w);
        let pairs = top.chunks_exact_mut(w).zip(bottom.chunks_exact_mut(w).rev());
        for (i, ((trow, brow), &(lo, hi, off))) in pairs.zip(&q.rows).enumerate() {
            let (lo, hi, off) = (lo as usize, hi as usize, off as usize);
            let valid_before = valid;
            let (tl, tr) = trow.split_at_mut(hw);
            let (bl, br) = brow.split_at_mut(hw);
            if MODE != ADD {
                for half in [&mut *tl, &mut *bl] {
                    if let Some(s) = half.get_mut(..hw.saturating_sub(hi)) {
                        s.fill(fill);
                    }
                    if let Some(s) = half.get_mut(hw.saturating_sub(lo)..) {
                        s.fill(fill);
                    }
                }
                for half in [&mut *tr, &mut *br] {
                    if let Some(s) = half.get_mut(..lo.min(hw)) {
                        s.fill(fill);
                    }
                    if let Some(s) = half.get_mut(hi.min(hw)..) {
                        s.fill(fill);
                    }
                }
            }
            if hi <= lo {
                // No plan cell in these two rows: trivially all received data.
                if let Some(f) = full_rows.as_deref_mut() {
                    for r in [i, h - 1 - i] {
                        if let Some(x) = f.get_mut(r) {
                            *x = true;
                        }
                    }
                }
                continue;
            }
            let (Some(e), Some(o0), Some(o1), Some(o2), Some(o3)) = (
                q.lut.get(off..off + (hi - lo)),
                tr.get_mut(lo..hi),
                tl.get_mut(hw - hi..hw - lo),
                br.get_mut(lo..hi),
                bl.get_mut(hw - hi..hw - lo),
            ) else {
                continue; // unreachable: rows and lut are built together, lo <= hi <= hw
            };
            // LINEAR: the row buffer is converted in place as one slice (vectorised) before the
            // scatter; the direct path below converts per cell.
            let converted = MODE == LINEAR && guard.is_some();
            let mut cell_valid = 0usize;
            let mut put = |(((o0, o1), o2), o3): (((&mut f32, &mut f32), &mut f32), &mut f32), v: &[f32; 4]| {
                if MODE == ADD {
                    *o0 += v[0];
                    *o1 += v[1];
                    *o2 += v[2];
                    *o3 += v[3];
                } else if MODE == LINEAR && !converted {
                    let (l, n) = crate::integrate::db_to_linear4(*v);
                    cell_valid += n as usize;
                    (*o0, *o1, *o2, *o3) = (l[0], l[1], l[2], l[3]);
                } else {
                    (*o0, *o1, *o2, *o3) = (v[0], v[1], v[2], v[3]);
                }
            };
            match guard.as_deref_mut() {
                Some(QuadScratch { mirrored: m, row }) => {
                    // Pass 1: the four mirrors of each cell as four lanes (contiguous loads,
                    // vector arithmetic, one vector store); rows A at l, rows B at l + 1 (see
                    // `Quadrant::row_offsets`). Pass 2 scatters the lanes to the four rows.
                    let Some(row) = row.get_mut(..e.len()) else {
                        continue; // unreachable: the row buffer holds width/2 cells
                    };
                    for (v, &[lg, wt]) in row.iter_mut().zip(e) {
                        let k = ((lg >> 16) as usize) * bins + (lg & 0xffff) as usize;
                        let (Some(&[a0, a1]), Some(&[b0, b1])) = (m.get(k..k + 2), m.get(k + bins..k + bins + 2)) else {
                            continue; // unreachable: entries index inside the scratch
                        };
                        let wa = (wt >> 16) as f32 * scale;
                        let wr = (wt & 0xffff) as f32 * scale;
                        for l in 0..4 {
                            let x = a0[l] + wr * (a1[l] - a0[l]);
                            let y = b0[l] + wr * (b1[l] - b0[l]);
                            v[l] = x + wa * (y - x);
                        }
                    }
                    if MODE == LINEAR {
                        valid += crate::integrate::db_to_linear_in_place(row.as_flattened_mut());
                    }
                    // Pass 2: lane l to its image row, one tight loop per mirror (the left
                    // halves backward).
                    let row: &[[f32; 4]] = row;
                    if MODE == ADD {
                        o0.iter_mut().zip(row).for_each(|(o, v)| *o += v[0]);
                        o1.iter_mut().rev().zip(row).for_each(|(o, v)| *o += v[1]);
                        o2.iter_mut().zip(row).for_each(|(o, v)| *o += v[2]);
                        o3.iter_mut().rev().zip(row).for_each(|(o, v)| *o += v[3]);
                    } else {
                        o0.iter_mut().zip(row).for_each(|(o, v)| *o = v[0]);
                        o1.iter_mut().rev().zip(row).for_each(|(o, v)| *o = v[1]);
                        o2.iter_mut().zip(row).for_each(|(o, v)| *o = v[2]);
                        o3.iter_mut().rev().zip(row).for_each(|(o, v)| *o = v[3]);
                    }
                }
                None => {
                    let outs = o0.iter_mut().zip(o1.iter_mut().rev()).zip(o2).zip(o3.iter_mut().rev());
                    let Some(last) = power.len().checked_sub(2) else {
                        return valid; // unreachable: power.len() == azimuths·bins ≥ 4 was checked
                    };
                    for (o, &[lg, wt]) in outs.zip(e) {
                        let g0 = (lg & 0xffff) as usize;
                        let wa = (wt >> 16) as f32 * scale;
                        let wr = (wt & 0xffff) as f32 * scale;
                        let t = q.row_offsets.get((lg >> 16) as usize).copied().unwrap_or([0; 8]);
                        // The `min` clamps are no-ops for a valid plan; they drop the bounds checks.
                        let ia = [t[0], t[2], t[4], t[6]].map(|k| (k as usize + g0).min(last));
                        let ib = [t[1], t[3], t[5], t[7]].map(|k| (k as usize + g0).min(last));
                        let mut v = [0.0f32; 4];
                        for l in 0..4 {
                            let (pa0, pa1) = (power[ia[l]], power[ia[l] + 1]);
                            let (pb0, pb1) = (power[ib[l]], power[ib[l] + 1]);
                            let x = pa0 + wr * (pa1 - pa0);
                            let y = pb0 + wr * (pb1 - pb0);
                            v[l] = x + wa * (y - x);
                        }
                        put(o, &v);
                    }
                }
            }
            valid += cell_valid;
            // The four mirrors of these cells lie in image rows i and h − 1 − i: all of them
            // valid means both rows' plan cells are.
            if let Some(f) = full_rows.as_deref_mut()
                && valid - valid_before == 4 * (hi - lo)
            {
                for r in [i, h - 1 - i] {
                    if let Some(x) = f.get_mut(r) {
                        *x = true;
                    }
                }
            }
        }
        valid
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

    /// Naive f64 bilinear for rows `theta0 + dir·a·2π/n` (radar frame) at a grid-frame
    /// point seen from `pose`.
    #[allow(clippy::too_many_arguments)] // the reference spells out every input of the formula
    fn naive_rows(power: &[f32], n: usize, bins: usize, theta0: f64, dir: f64, pose: &Pose2, x: f64, y: f64) -> Option<f64> {
        let (qx, qy) = pose.inverse().transform_point(x, y);
        let r = qx.hypot(qy);
        let gf = (r - 3.0) / 0.25;
        if gf < -1e-9 || gf > (bins - 1) as f64 + 1e-9 {
            return None;
        }
        let gf = gf.clamp(0.0, (bins - 1) as f64);
        let af = (dir * (qy.atan2(qx) - theta0)).rem_euclid(TAU) / (TAU / n as f64);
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
    fn symmetric_table_matches_general_and_naive() {
        let bins = 120;
        let r: Vec<f64> = (0..bins).map(|g| 3.0 + g as f64 * 0.25).collect();
        let mut rng = crate::rng::Rng::new(11);
        // (rows, first row angle, direction, frame, pose, expected symmetric?)
        let cases = [
            // WORKLOADS: clockwise from north on whole degrees, north-up.
            (360, PI / 2.0, -1.0, ImageFrame::World, Pose2::identity(), true),
            (360, 0.0, 1.0, ImageFrame::Vehicle, Pose2::identity(), true),
            // Rows on half degrees and a yaw of 30.5°: still symmetric.
            (360, 0.5f64.to_radians(), 1.0, ImageFrame::World, Pose2::new(0.0, 0.0, 30.5f64.to_radians()), true),
            (400, -13.0 * TAU / 5600.0 * 0.0, -1.0, ImageFrame::Vehicle, Pose2::identity(), true),
            // Not symmetric: a yaw of 0.3 rad, an off-centre radar, an odd row count.
            (360, 0.0, 1.0, ImageFrame::World, Pose2::new(0.0, 0.0, 0.3), false),
            (360, 0.0, 1.0, ImageFrame::World, Pose2::new(0.4, -0.2, 0.0), false),
            (359, 0.0, 1.0, ImageFrame::World, Pose2::identity(), false),
        ];
        for (k, &(n, theta0, dir, frame, pose, symmetric)) in cases.iter().enumerate() {
            let az: Vec<f64> = (0..n).map(|a| theta0 + dir * a as f64 * TAU / n as f64).collect();
            let geo = PolarGeometry::new(&r, &az).unwrap();
            let grid = CartesianGrid::square(96, 0.6, frame);
            let plan = CartesianPlan::new(&geo, &grid, &[pose]).unwrap();
            assert_eq!(plan.is_symmetric(), symmetric, "case {k}");
            let general = CartesianPlan::new_general(&geo, &grid, &[pose]).unwrap();
            assert!(!general.is_symmetric());
            let power: Vec<f32> = (0..n * bins).map(|_| rng.uniform() as f32 * 40.0).collect();
            let mut out = vec![0.0; grid.cells()];
            let mut out_g = vec![0.0; grid.cells()];
            plan.apply(&power, &mut out).unwrap();
            general.apply(&power, &mut out_g).unwrap();
            assert_eq!(plan.valid_cells(), general.valid_cells(), "case {k}");
            assert_eq!(plan.valid_mask(), general.valid_mask(), "case {k}");
            let mut checked = 0;
            for i in 0..grid.height {
                for j in 0..grid.width {
                    let (x, y) = grid.cell_centre(i, j);
                    let (got, genl) = (out[i * grid.width + j], out_g[i * grid.width + j]);
                    match naive_rows(&power, n, bins, theta0, dir, &pose, x, y) {
                        Some(v) if !genl.is_nan() => {
                            assert!((got as f64 - v).abs() < 2e-3, "case {k} cell {i},{j}: {got} vs {v}");
                            assert!((genl as f64 - v).abs() < 2e-3, "case {k} cell {i},{j}: general {genl} vs {v}");
                            checked += 1;
                        }
                        _ => assert!(got.is_nan() && genl.is_nan(), "case {k} cell {i},{j}: {got} / {genl}"),
                    }
                }
            }
            // Only cells within 1e-9 bins of the range ends may differ in validity from the
            // naive test above.
            assert!(checked + 8 >= plan.valid_cells() && checked > 4000, "case {k}: {checked}");
            // dB → linear fused into the pass: the same values as the two passes (bit for
            // bit: every value is in the polynomial's range), 0 where a row is empty or the
            // cell is, whatever the fill.
            let mut nan_power = power.clone();
            for a in (3..n).step_by(17) {
                nan_power[a * bins..(a + 1) * bins].fill(f32::NAN);
            }
            for p in [plan.clone(), general.clone(), plan.clone().with_fill(-5.0), general.clone().with_fill(-5.0)] {
                let mut db = vec![0.0; grid.cells()];
                p.clone().with_fill(f32::NAN).apply(&nan_power, &mut db).unwrap();
                let mut want = vec![0.0; grid.cells()];
                let n_want = crate::integrate::db_to_linear_valid(&mut want, &db);
                let mut got = vec![7.0; grid.cells()];
                let n_got = p.apply_db_to_linear(&nan_power, &mut got).unwrap();
                assert_eq!(n_got, n_want, "case {k}");
                assert!(n_got > 1000 && n_got < plan.valid_cells(), "case {k}: {n_got}");
                for (g, w) in got.iter().zip(&want) {
                    assert_eq!(g.to_bits(), w.to_bits(), "case {k}: {g} vs {w}");
                }
            }
            // accumulate: the same values added, counts of one.
            let mut sum = vec![1.0; grid.cells()];
            let mut counts = vec![0; grid.cells()];
            plan.accumulate(&power, &mut sum, &mut counts).unwrap();
            for ((s, c), o) in sum.iter().zip(&counts).zip(&out) {
                if o.is_nan() {
                    assert!(*c == 0 && *s == 1.0);
                } else {
                    assert!(*c == 1 && (s - 1.0 - o).abs() < 1e-4);
                }
            }
        }
    }

    #[test]
    fn motion_compensated_plan_matches_a_converged_naive_fixed_point() {
        // 15 km/h with a 20°/s turn, clockwise and counter-clockwise rows, a grid off the
        // track: every cell's value against the naive f64 bilinear at the fixed point
        // f = row angle of the cell seen from the pose interpolated at f, found here by
        // iterating the exact atan2 / binary-search location 60 times from the mid pose.
        let (bins, r0, dr) = (160usize, 3.0, 0.25);
        let r: Vec<f64> = (0..bins).map(|g| r0 + g as f64 * dr).collect();
        let mut rng = crate::rng::Rng::new(21);
        for (n, dir) in [(360usize, 1.0), (400, -1.0)] {
            let az: Vec<f64> = (0..n).map(|a| 0.3 + dir * a as f64 * TAU / n as f64).collect();
            let geo = PolarGeometry::new(&r, &az).unwrap();
            let poses: Vec<Pose2> = (0..n)
                .map(|a| {
                    let t = a as f64 / n as f64;
                    Pose2::new(4.17 * t, 0.8 * t * t, 0.2 + 0.35 * t)
                })
                .collect();
            let grid = CartesianGrid {
                width: 150,
                height: 130,
                cell_m: 0.5,
                centre_x_m: 6.0,
                centre_y_m: -4.0,
                frame: ImageFrame::World,
            };
            let plan = CartesianPlan::new(&geo, &grid, &poses).unwrap();
            assert!(!plan.is_symmetric());
            let power: Vec<f32> = (0..n * bins).map(|_| rng.uniform() as f32 * 40.0).collect();
            let mut out = vec![0.0; grid.cells()];
            plan.apply(&power, &mut out).unwrap();
            let u = AzimuthLayout::new(&az).unwrap().unwrapped_rad;
            let (mut checked, mut worst, mut same_as_mid, mut unconverged) = (0usize, 0.0f64, 0usize, 0usize);
            for i in 0..grid.height {
                for j in 0..grid.width {
                    let (px, py) = grid.cell_centre(i, j);
                    let locate = |pose: &Pose2| -> (usize, f64, f64) {
                        let (qx, qy) = pose.inverse().transform_point(px, py);
                        let uu = (dir * (qy.atan2(qx) - az[0])).rem_euclid(TAU);
                        let k = u.partition_point(|v| *v <= uu) - 1;
                        let hi = if k + 1 < n { u[k + 1] } else { TAU };
                        (k, (uu - u[k]) / (hi - u[k]), qx.hypot(qy))
                    };
                    // The fixed points reached from five starting poses (near the start/end
                    // seam a cell can be seen both at the start and at the end of the turn).
                    let fixed_points: Vec<(usize, f64, f64)> = [n / 2, 0, n / 4, 3 * n / 4, n - 1]
                        .iter()
                        .map(|&start| {
                            let pose_at = |k: usize, w: f64| -> Pose2 {
                                let next = if k + 1 < n {
                                    poses[k + 1]
                                } else {
                                    let (a, b) = (poses[n - 2], poses[n - 1]);
                                    Pose2::new(2.0 * b.x_m - a.x_m, 2.0 * b.y_m - a.y_m, 2.0 * b.yaw_rad - a.yaw_rad)
                                };
                                poses[k].interpolate(&next, w)
                            };
                            let mut s = locate(&poses[start]);
                            let mut last = s;
                            for _ in 0..60 {
                                last = s;
                                s = locate(&pose_at(s.0, s.1));
                            }
                            if last.0 != s.0 || (last.1 - s.1).abs() > 1e-7 {
                                s.2 = f64::NAN; // not converged: no fixed point from this start
                            }
                            s
                        })
                        .collect();
                    let value = |(k, w, rr): (usize, f64, f64)| -> Option<f64> {
                        let gf = (rr - r0) / dr;
                        if !(1e-6..=(bins - 1) as f64 - 1e-6).contains(&gf) || gf.is_nan() {
                            return None;
                        }
                        let g0 = (gf.floor() as usize).min(bins - 2);
                        let wr = gf - g0 as f64;
                        let v = |a: usize, g: usize| power[a * bins + g] as f64;
                        let k1 = (k + 1) % n;
                        let lo = v(k, g0) * (1.0 - wr) + v(k, g0 + 1) * wr;
                        let hi = v(k1, g0) * (1.0 - wr) + v(k1, g0 + 1) * wr;
                        Some(lo * (1.0 - w) + hi * w)
                    };
                    let wants: Vec<Option<f64>> = fixed_points.iter().map(|&s| value(s)).collect();
                    let got = out[i * grid.width + j];
                    if fixed_points[0].2.is_nan() {
                        unconverged += 1;
                        continue; // the reference itself finds no fixed point from the mid pose
                    }
                    if wants.iter().all(|v| v.is_none()) {
                        continue; // outside the gate from every fixed point (or at its edge)
                    }
                    if got.is_nan() {
                        // Only allowed at the range edge of the plan's own fixed point.
                        let near_edge = fixed_points.iter().any(|&(_, _, rr)| {
                            let gf = (rr - r0) / dr;
                            !(gf >= 1e-3 && gf <= (bins - 1) as f64 - 1e-3)
                        });
                        assert!(near_edge, "n={n} cell {i},{j} empty, want {wants:?}");
                        continue;
                    }
                    let err = wants.iter().flatten().map(|v| (got as f64 - v).abs()).fold(f64::INFINITY, f64::min);
                    worst = worst.max(err);
                    if wants[0].is_some_and(|v| (got as f64 - v).abs() < 2e-3) {
                        same_as_mid += 1;
                    }
                    checked += 1;
                }
            }
            // Cells seen twice (at the start and at the end of the turn) have two fixed points;
            // the plan may take either. Most cells have one.
            assert!(same_as_mid as f64 >= 0.9 * checked as f64, "n={n}: {same_as_mid} of {checked}");
            // Cells in the seam wedge between the last ray of the turn and the first (which the
            // moving radar swept twice or not at all) have no fixed point: the iteration
            // cycles. They are a thin wedge; the plan gives them its last iterate.
            assert!(unconverged * 10 < checked, "n={n}: {unconverged} cells without a reference fixed point");
            assert!(worst < 2e-3, "n={n}: worst {worst}");
            assert!(checked > 10_000 && checked + unconverged + 200 >= plan.valid_cells(), "n={n}: {checked} of {}", plan.valid_cells());
        }
    }

    #[test]
    fn symmetric_table_without_its_scratch_gives_the_same_image() {
        // A concurrent apply finds the scratch locked and reads the polar rows directly.
        let az: Vec<f64> = (0..360).map(|a| PI / 2.0 - (a as f64).to_radians()).collect();
        let r: Vec<f64> = (0..100).map(|g| 3.0 + g as f64 * 0.25).collect();
        let geo = PolarGeometry::new(&r, &az).unwrap();
        let grid = CartesianGrid::square(128, 0.4, ImageFrame::World);
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).unwrap();
        let Table::Quadrant(q) = &plan.table else { panic!("expected the symmetric table") };
        let mut rng = crate::rng::Rng::new(8);
        let power: Vec<f32> = (0..360 * 100).map(|_| rng.uniform() as f32 * 30.0).collect();
        let mut a = vec![0.0; grid.cells()];
        let mut b = vec![0.0; grid.cells()];
        plan.apply(&power, &mut a).unwrap();
        {
            let _held = q.scratch.lock().unwrap();
            plan.apply(&power, &mut b).unwrap();
        }
        for (x, y) in a.iter().zip(&b) {
            assert!((x.is_nan() && y.is_nan()) || (x - y).abs() < 1e-5, "{x} vs {y}");
        }
        let copy = plan.clone();
        copy.apply(&power, &mut b).unwrap();
        assert!(a.iter().zip(&b).all(|(x, y)| (x.is_nan() && y.is_nan()) || x == y));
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
                if !(4.9..=27.8).contains(&r) || (deg > 44.01 && deg < 45.99) {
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
