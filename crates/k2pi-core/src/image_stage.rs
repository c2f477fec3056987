//! The Scan-SLAM pipeline's image stage: one revolution's polar spectra → a
//! motion-compensated Cartesian *scan image*, and the last few scan images → the north-up,
//! high-passed *integrated image* that is matched against the landmark frames.
//!
//! Planned once ([`ImageStage::new`]: range axis, azimuth grid, one [`CartesianPlan`], blur
//! kernels, scratch buffers); [`ImageStage::scan_image_into`] and
//! [`ImageStage::integrate_into`] then allocate nothing (the scan images are caller-owned
//! [`ScanImage`]s, reused).
//!
//! # Scan image (one revolution)
//! - Row `a` of the revolution's polar grid is the output azimuth `θ_a = a·2π/n` (CCW from the
//!   radar x axis). A measured azimuth goes to row `round(mod(azimuth, 2π)/step) mod n`; rows
//!   that no azimuth reached are empty (NaN). [`row_times`] gives the time of each row
//!   (linear in the row index between measured rows, clamped at the ends).
//! - Motion compensation: the caller gives `world_from_radar` at the scan's mid time
//!   (the reference) and at each row's time. The output point at range `r` along `θ_a` in the
//!   image frame (below) is looked up in the polar data at the range and azimuth at which the
//!   radar *of the row looking that way* saw it (`radar_k_from_image`), bilinear in (azimuth,
//!   range) with 360° wrap.
//!   NaN (an empty row, or outside the range axis) propagates: a sample that touches an empty
//!   row is empty.
//! - Slant → ground range: the image is of the ground plane; an echo at ground range `ρ`
//!   is at slant range `sqrt(ρ² + Δh²)` (`Δh` = mount height − typical target height).
//! - Optional per-range-ring normalisation: subtract the median over azimuth of each range
//!   column (finite values; an empty column is left alone).
//! - The image frame ([`ScanImage::world_from_image`]) is the radar frame at mid time
//!   (`north_up = false`: image x = radar x, image up = radar y), or, with `north_up = true`
//!   (the default), **north-up at the radar's mid position**: `(x_mid, y_mid, 0)` (image
//!   x = east, up = north), so that integrating scans into a north-up frame needs no
//!   rotation, only a translation (plus the small yaw corrections of re-registered scans).
//!   Row `a` of the compensated polar grid is the direction `θ_a = a·2π/n` in the image
//!   frame, the world direction `φ_a = θ_a + yaw(world_from_image)`. It is looked up with the
//!   pose of the row `k` that looks along it, the fixed point of `k = row(φ_a − yaw_k)` (`yaw_k`
//!   the yaw of row `k`'s pose; from `k = row(φ_a − yaw_mid)`, each step ω/Ω closer, ≤ 4
//!   steps): in a turn at ω the row of `φ_a − yaw_mid` is up to ω/2Ω of a revolution away
//!   (12 rows at 24°/s), and its pose would place the data it looks up that far off in time
//!   (0.8 m at 17 m in `turning_radar_places_a_late_target`). What is left is the rounding to
//!   a row (half a row of time, ≈ 1.4 ms at 1 rev/s) and the parallax of near targets (the
//!   row is chosen for the direction, not for each range bin). Then one fixed [`CartesianPlan`]
//!   (world layout, radar at the centre, identity pose): row 0 is the top, cell `(i, j)` is at
//!   `x = (j − (W−1)/2)·c`, `y = ((W−1)/2 − i)·c` in the image frame.
//! - Stored in linear power, `10^(dB/10)`, with 0 marking an empty cell (a valid cell's
//!   power is clamped to ≥ `f32::MIN_POSITIVE`, so `> 0` *is* the valid mask).
//!
//! # Integrated image (the last N scans)
//! - Each scan image, drawn in its own frame A ([`ScanImage::world_from_image`]), is warped
//!   rigidly into the image frame B (`image_from_world ∘ world_from_image`), bilinear with
//!   0 outside the source image (OpenCV's `warpAffine(..., WARP_INVERSE_MAP,
//!   BORDER_CONSTANT, 0)`), and both its linear power and its valid mask are summed. When
//!   the warp's rotation is small (|φ| < 20°: north-up images into a north-up frame), an
//!   output row splits into runs of cells whose four taps are at a constant offset, i.e.
//!   contiguous slices of two source rows, blended with weights linear in the column
//!   (vectorised, no gathers; the same bilinear values). Other rotations gather per cell.
//! - Summed in bands of 16 output rows, scan after scan; where a cell's four taps are all
//!   valid (each [`ScanImage`]'s index of valid runs) its mask is exactly 1 and is counted
//!   by stretch instead of blended (see `ImageStage::sum_bands`; docs/imaging.md).
//! - A cell whose summed mask exceeds 0.5 holds `10·log10(sum power / sum mask)` dB;
//!   other cells are empty (NaN).
//! - High-pass (`highpass_sigma_m` > 0): subtract the normalised Gaussian blur of the
//!   valid cells (`blur(image·valid) / blur(valid)`, σ in cells = σ_m / cell, kernel
//!   truncated at 4σ, mirror-reflected border as scipy's `mode="reflect"`). Up to σ = 8 cells
//!   the blur is the exact separable FIR; above, it is computed on a k×k box-decimated grid
//!   (k the largest divisor of W with k ≤ σ/2.5: 8 at the pipeline's σ = 20 cells) with the
//!   σ reduced by the variance the box and the bilinear upsampling add — within 0.1 dB
//!   (≈0.5 % of a 20 dB background range) of the exact blur (tested).
//! - Then (high-pass or normalisation on) `max(value, floor_db)` on the valid cells.

use crate::error::{K2piError, Result, check_finite_f64};
use crate::polar2cart::{CartesianGrid, CartesianPlan, ImageFrame, PolarGeometry};
use crate::pose::Pose2;
use crate::range::fast_db;
use crate::scan::RangeAxis;
use std::f64::consts::TAU;

mod sliding;
pub use sliding::SlidingScanIntegrator;

/// Configuration of an [`ImageStage`]. Distances in m, angles in rad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageStageConfig {
    /// Rows of the revolution's polar grid (azimuths per revolution), ≥ 2.
    pub azimuths: usize,
    /// Square image width = height in cells (even).
    pub width: usize,
    /// Cell size (m).
    pub cell_m: f64,
    /// Nearer cells are empty (m).
    pub gate_min_m: f64,
    /// Wider azimuth holes stay empty (rad); the polar grid itself is uniform, so this only
    /// matters when it is below one step.
    pub max_azimuth_gap_rad: f64,
    /// Mount height minus the typical target height (m), for slant → ground range.
    pub height_difference_m: f64,
    /// Each row resampled from its own pose (`false`: every row at the reference pose).
    pub motion_compensation: bool,
    /// Subtract each range ring's median over azimuth.
    pub normalise: bool,
    /// σ of the high-pass's Gaussian (m); 0 = off.
    pub highpass_sigma_m: f64,
    /// Floor (dB) of the high-passed / normalised image.
    pub floor_db: f32,
    /// Draw the scan image north-up at the radar's mid position (`true`) instead of in the
    /// radar frame at mid time (`false`): integrating north-up images into a north-up frame
    /// needs only translations and small rotations (the contiguous-run warp).
    pub north_up: bool,
}

impl ImageStageConfig {
    /// Defaults of the pipeline (`[imaging]`) for a given number of azimuths.
    pub fn new(azimuths: usize) -> Self {
        Self {
            azimuths,
            width: 256,
            cell_m: 0.8,
            gate_min_m: 4.0,
            max_azimuth_gap_rad: 4f64.to_radians(),
            height_difference_m: 0.0,
            motion_compensation: true,
            normalise: false,
            highpass_sigma_m: 4.0,
            floor_db: 0.0,
            north_up: true,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if !(2..=100_000).contains(&self.azimuths) {
            return Err(K2piError::out_of_range("azimuths", self.azimuths, "2..=100000"));
        }
        if self.width < 4 || self.width > 8192 || !self.width.is_multiple_of(2) {
            return Err(K2piError::out_of_range("width", self.width, "an even number in 4..=8192"));
        }
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return Err(K2piError::out_of_range("cell_m", self.cell_m, "> 0 and finite"));
        }
        if !(self.gate_min_m.is_finite() && self.gate_min_m >= 0.0) {
            return Err(K2piError::out_of_range("gate_min_m", self.gate_min_m, ">= 0 and finite"));
        }
        if !(self.max_azimuth_gap_rad.is_finite() && self.max_azimuth_gap_rad > 0.0) {
            return Err(K2piError::out_of_range("max_azimuth_gap_rad", self.max_azimuth_gap_rad, "> 0 and finite"));
        }
        if !self.height_difference_m.is_finite() {
            return Err(K2piError::out_of_range("height_difference_m", self.height_difference_m, "finite"));
        }
        if !(self.highpass_sigma_m.is_finite() && self.highpass_sigma_m >= 0.0) {
            return Err(K2piError::out_of_range("highpass_sigma_m", self.highpass_sigma_m, ">= 0 and finite (0 = off)"));
        }
        if !self.floor_db.is_finite() {
            return Err(K2piError::out_of_range("floor_db", self.floor_db, "finite"));
        }
        Ok(())
    }
}

/// One scan image (see the module docs): linear power, 0 = empty, row-major (W, W), and the
/// pose of its frame (`world_from_radar` at the scan's mid time). Caller-owned and reused.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanImage {
    width: usize,
    linear: Vec<f32>,
    world_from_radar: Pose2,
    /// The image frame in the radar frame at mid time: the image is drawn north-up at the
    /// radar's mid position, so this is the rotation by −yaw (identity for [`ScanImage::new`]).
    radar_from_image: Pose2,
    valid_cells: usize,
    /// Per image row, the columns `lo..hi` that may hold data (0 outside): the plan's
    /// reach, so that warps skip the empty corners. All columns for [`ScanImage::new`].
    spans: Vec<(u32, u32)>,
    /// Every cell holding data is within this many cells of the image centre (∞ for
    /// [`ScanImage::new`]).
    reach_px: f64,
    /// The runs of consecutive valid cells (`> 0`) of each image row, row by row: row `y`'s
    /// runs (`lo..hi` columns, increasing, disjoint) are `valid_runs[run_rows[y]..run_rows[y + 1]]`.
    /// A warp's output cell whose four taps lie in runs of their rows has a valid mask of
    /// exactly 1, so the integration skips the mask arithmetic there.
    valid_runs: Vec<(u32, u32)>,
    run_rows: Vec<u32>,
}

impl ScanImage {
    /// An empty (all-invalid) image of `width`².
    pub fn new(width: usize) -> Self {
        Self {
            width,
            linear: vec![0.0; width * width],
            world_from_radar: Pose2::identity(),
            radar_from_image: Pose2::identity(),
            valid_cells: 0,
            spans: vec![(0, width as u32); width],
            reach_px: f64::INFINITY,
            valid_runs: Vec::new(),
            run_rows: vec![0; width + 1],
        }
    }

    /// The valid runs of row `y` (see `valid_runs`); empty outside the image.
    fn runs_of_row(&self, y: usize) -> &[(u32, u32)] {
        match (self.run_rows.get(y), self.run_rows.get(y + 1)) {
            (Some(&a), Some(&b)) => self.valid_runs.get(a as usize..b as usize).unwrap_or(&[]),
            _ => &[],
        }
    }

    /// Recomputes `valid_runs` / `run_rows` from the image (cells outside `spans` are 0).
    /// Blocks of 16 cells that are all valid or all empty are decided by one count.
    #[cfg(test)]
    fn index_valid_runs(&mut self) {
        self.index_valid_runs_known(None);
    }

    /// [`ScanImage::index_valid_runs`], where `known` may say for some rows what their runs
    /// are ([`KnownRuns`]); the other rows are scanned.
    #[inline(always)]
    fn index_valid_runs_known(&mut self, known: Option<KnownRuns<'_>>) {
        let w = self.width;
        self.valid_runs.clear();
        self.run_rows.clear();
        self.run_rows.push(0);
        for (y, row) in self.linear.chunks_exact(w).enumerate() {
            if let Some(KnownRuns { runs, run_rows, full }) = known
                && let (Some(true), Some(&a), Some(&b)) = (full.get(y), run_rows.get(y), run_rows.get(y + 1))
                && let Some(r) = runs.get(a as usize..b as usize)
            {
                self.valid_runs.extend_from_slice(r);
                self.run_rows.push(self.valid_runs.len() as u32);
                continue;
            }
            let (lo, hi) = self.spans.get(y).map_or((0, 0), |&(a, b)| (a as usize, (b as usize).min(w)));
            let mut open: Option<usize> = None;
            let mut j = lo;
            let runs = &mut self.valid_runs;
            let mut close = |open: &mut Option<usize>, end: usize| {
                if let Some(a) = open.take() {
                    runs.push((a as u32, end as u32));
                }
            };
            while j < hi {
                let blk = &row[j..(j + 16).min(hi)];
                let n_ok = blk.iter().map(|&v| (v > 0.0) as u32).sum::<u32>() as usize;
                if n_ok == blk.len() {
                    open.get_or_insert(j);
                } else if n_ok == 0 {
                    close(&mut open, j);
                } else {
                    for (t, &v) in blk.iter().enumerate() {
                        if v > 0.0 {
                            open.get_or_insert(j + t);
                        } else {
                            close(&mut open, j + t);
                        }
                    }
                }
                j += blk.len();
            }
            close(&mut open, hi);
            self.run_rows.push(self.valid_runs.len() as u32);
        }
    }

    /// Width = height in cells.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Linear power, 0 where empty, row-major (W, W).
    pub fn linear_power(&self) -> &[f32] {
        &self.linear
    }

    /// The image frame's pose in the world (`world_from_radar` at the scan's mid time).
    pub fn world_from_radar(&self) -> Pose2 {
        self.world_from_radar
    }

    /// The pose of the image's own frame (its grid: x right, y up, origin at the centre) in
    /// the world: `world_from_radar ∘ radar_from_image`. For an image made by
    /// [`ImageStage::scan_image_into`] that is `(x_mid, y_mid, 0)`: north-up at the radar.
    pub fn world_from_image(&self) -> Pose2 {
        self.world_from_radar.compose(&self.radar_from_image)
    }

    /// The same image with its frame at another pose (`world_from_radar`): for a caller
    /// that re-registers scans (e.g. at a filter's corrected pose) after they were made.
    /// The image stays attached to the radar (`radar_from_image` is kept): a yaw correction
    /// turns the image with the radar.
    pub fn moved(&self, world_from_radar: Pose2) -> Self {
        Self { world_from_radar, ..self.clone() }
    }

    /// Number of cells holding data.
    pub fn valid_cells(&self) -> usize {
        self.valid_cells
    }
}

/// Rows whose valid runs are known without scanning them: for a row `y` with `full[y]`, the
/// cells holding data are exactly the plan's, whose maximal runs (the layout of
/// `ScanImage::valid_runs`) are `runs[run_rows[y]..run_rows[y + 1]]`.
#[derive(Debug, Clone, Copy)]
struct KnownRuns<'a> {
    runs: &'a [(u32, u32)],
    run_rows: &'a [u32],
    full: &'a [bool],
}

/// Time of each row of the revolution's polar grid (see the module docs) into `out`
/// (`azimuths` values), and returns the scan's mid time `(t_first + t_last) / 2`.
pub fn row_times(t_s: &[f64], azimuth_rad: &[f64], out: &mut [f64]) -> Result<f64> {
    let n = out.len();
    if t_s.is_empty() {
        return Err(K2piError::Empty { what: "t_s".into() });
    }
    if t_s.len() != azimuth_rad.len() {
        return Err(K2piError::shape("azimuth_rad", format!("({},) like t_s", t_s.len()), format!("({},)", azimuth_rad.len())));
    }
    if n < 2 {
        return Err(K2piError::shape("out", "at least 2 rows", format!("{n}")));
    }
    check_finite_f64("t_s", t_s)?;
    check_finite_f64("azimuth_rad", azimuth_rad)?;
    let step = TAU / n as f64;
    // Scatter each measured azimuth's time into its row (a later azimuth wins), then
    // interpolate linearly in the row index between measured rows, clamping at the ends.
    out.fill(f64::NAN);
    for (&t, &a) in t_s.iter().zip(azimuth_rad) {
        let row = row_of(a, step, n);
        if let Some(o) = out.get_mut(row) {
            *o = t;
        }
    }
    let first = out.iter().position(|v| !v.is_nan()).unwrap_or(0);
    let last = out.iter().rposition(|v| !v.is_nan()).unwrap_or(0);
    let (t_first_row, t_last_row) = (out[first], out[last]);
    out[..first].fill(t_first_row);
    out[last + 1..].fill(t_last_row);
    let mut prev = first;
    for k in first + 1..=last {
        if !out[k].is_nan() {
            let (t0, t1) = (out[prev], out[k]);
            let span = (k - prev) as f64;
            for (m, o) in out[prev + 1..k].iter_mut().enumerate() {
                *o = t0 + (t1 - t0) * (m + 1) as f64 / span;
            }
            prev = k;
        }
    }
    Ok(0.5 * (t_s[0] + t_s[t_s.len() - 1]))
}

/// The row of the polar grid an azimuth goes to.
fn row_of(azimuth_rad: f64, step: f64, n: usize) -> usize {
    ((azimuth_rad.rem_euclid(TAU) / step).round() as usize) % n
}

/// The planned image stage. See the module docs.
#[derive(Debug, Clone)]
pub struct ImageStage {
    cfg: ImageStageConfig,
    range: RangeAxis,
    range_m: Vec<f64>,
    plan: CartesianPlan,
    /// (cos θ_a, sin θ_a) of the output rows.
    row_dir: Vec<(f64, f64)>,
    /// The range axis in f32, and per-row scratch of fractional (row, bin) coordinates.
    range_f32: Vec<f32>,
    af: Vec<f32>,
    gf: Vec<f32>,
    /// Per-row scratch: flat indices of the taps (row a0, bin g0) and (row a0+1, bin g0).
    i0: Vec<u32>,
    i1: Vec<u32>,
    /// Sample every bin by [`sample_polar`] (the reference of the index path; tests only).
    per_bin_gather: bool,
    full: Vec<f32>,
    comp: Vec<f32>,
    column: Vec<f32>,
    acc: Vec<f32>,
    cnt: Vec<f32>,
    maps: Vec<AffineMap>,
    /// The band's counted stretches (see [`FullCounts`]).
    events: Vec<u64>,
    blur: Option<Blur>,
    /// Per image row, the hull `lo..hi` of the plan's valid cells (see [`ScanImage`]).
    spans: Vec<(u32, u32)>,
    /// The farthest valid cell centre of the plan from the image centre (cells).
    reach_px: f64,
    /// Per output row of the last integration, the columns `lo..hi` outside which no scan
    /// reached (empty cells): the per-cell passes after the warps skip the rest.
    extents: Vec<(u32, u32)>,
    /// Every row's extent the whole row (the reference of the extents; tests only).
    full_extents: bool,
    /// The plan's valid cells as maximal runs per image row (the layout of
    /// `ScanImage::valid_runs`), and per image row whether the last scan image filled all of
    /// its plan cells (then its runs are these).
    plan_runs: Vec<(u32, u32)>,
    plan_run_rows: Vec<u32>,
    full_rows: Vec<bool>,
}

impl ImageStage {
    /// Plans the stage for spectra on `range_m` (uniform, increasing).
    pub fn new(range_m: &[f64], cfg: ImageStageConfig) -> Result<Self> {
        cfg.validate()?;
        let range = RangeAxis::from_samples(range_m)?;
        let n = cfg.azimuths;
        let step = TAU / n as f64;
        let az: Vec<f64> = (0..n).map(|a| a as f64 * step).collect();
        let mut geo = PolarGeometry::new(range_m, &az)?;
        geo.gate_min_m = Some(cfg.gate_min_m);
        geo.max_azimuth_gap_rad = Some(cfg.max_azimuth_gap_rad);
        let grid = CartesianGrid::square(cfg.width, cfg.cell_m, ImageFrame::World);
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()])?.with_fill(f32::NAN);
        let cells = grid.cells();
        let w = cfg.width;
        let mut spans = vec![(u32::MAX, 0u32); w];
        plan.for_each_valid_run(|mut start, mut len| {
            // A run of the general table may continue onto the next row.
            while len > 0 {
                let (row, col) = (start / w, start % w);
                let take = len.min(w - col);
                if let Some(s) = spans.get_mut(row) {
                    *s = (s.0.min(col as u32), s.1.max((col + take) as u32));
                }
                start += take;
                len -= take;
            }
        });
        // The plan's runs per row, sorted and merged where they touch.
        let mut by_row: Vec<(usize, u32, u32)> = Vec::new();
        plan.for_each_valid_run(|mut start, mut len| {
            while len > 0 {
                let (row, col) = (start / w, start % w);
                let take = len.min(w - col);
                by_row.push((row, col as u32, (col + take) as u32));
                start += take;
                len -= take;
            }
        });
        by_row.sort_unstable();
        let mut plan_runs: Vec<(u32, u32)> = Vec::with_capacity(by_row.len());
        let mut plan_run_rows = vec![0u32; w + 1];
        // plan_run_rows[y] = where row y's runs start (rows before the first run start at 0).
        let mut cur_row = 0usize;
        for &(row, a, b) in &by_row {
            while cur_row < row.min(w) {
                cur_row += 1;
                if let Some(r) = plan_run_rows.get_mut(cur_row) {
                    *r = plan_runs.len() as u32;
                }
            }
            let row_start = plan_run_rows.get(cur_row).copied().unwrap_or(0) as usize;
            let n = plan_runs.len();
            match plan_runs.last_mut() {
                Some(last) if n > row_start && last.1 == a => last.1 = b,
                _ => plan_runs.push((a, b)),
            }
        }
        while cur_row < w {
            cur_row += 1;
            if let Some(r) = plan_run_rows.get_mut(cur_row) {
                *r = plan_runs.len() as u32;
            }
        }
        let c = (w as f64 - 1.0) / 2.0;
        let mut reach_px = 0.0f64;
        for (row, s) in spans.iter_mut().enumerate() {
            if s.0 >= s.1 {
                *s = (0, 0);
            } else {
                let dy = row as f64 - c;
                let dx = (s.0 as f64 - c).abs().max((s.1 as f64 - 1.0 - c).abs());
                reach_px = reach_px.max(dx.hypot(dy));
            }
        }
        let sigma_cells = cfg.highpass_sigma_m / cfg.cell_m;
        let blur = if cfg.highpass_sigma_m > 0.0 { Some(Blur::new(cfg.width, sigma_cells)?) } else { None };
        Ok(Self {
            cfg,
            range,
            range_m: range_m.to_vec(),
            plan,
            row_dir: az.iter().map(|a| (a.cos(), a.sin())).collect(),
            range_f32: range_m.iter().map(|&r| r as f32).collect(),
            af: vec![0.0; range.bins],
            gf: vec![0.0; range.bins],
            i0: vec![0; range.bins],
            i1: vec![0; range.bins],
            per_bin_gather: false,
            full: vec![f32::NAN; n * range.bins],
            comp: vec![f32::NAN; n * range.bins],
            column: Vec::with_capacity(n),
            acc: vec![0.0; cells],
            cnt: vec![0.0; cells],
            maps: Vec::with_capacity(16),
            events: Vec::with_capacity(1 << 14),
            blur,
            spans,
            reach_px,
            extents: Vec::with_capacity(w),
            full_extents: false,
            plan_runs,
            plan_run_rows,
            full_rows: vec![false; w],
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ImageStageConfig {
        &self.cfg
    }

    /// The range axis of the spectra (m).
    pub fn range_m(&self) -> &[f64] {
        &self.range_m
    }

    /// Cells of the scan image's plan that can hold data (range gate).
    pub fn plan_valid_cells(&self) -> usize {
        self.plan.valid_cells()
    }

    /// One revolution → `out`. `azimuth_rad` (m,) and `power` (m, bins) row-major dB are the
    /// measured azimuths; `world_from_radar_mid` is the reference pose and
    /// `world_from_radar_rows` (`azimuths` poses) the pose at each row's time
    /// ([`row_times`]). Allocates nothing when `out` already has this width.
    ///
    /// Runs compiled for the widest instruction set the CPU has ([`crate::simd::dispatch`]:
    /// the same bits on every level, tested).
    pub fn scan_image_into(
        &mut self,
        azimuth_rad: &[f64],
        power: &[f32],
        world_from_radar_mid: Pose2,
        world_from_radar_rows: &[Pose2],
        out: &mut ScanImage,
    ) -> Result<()> {
        crate::simd::dispatch_inline(#[inline(always)] || self.scan_image_at_level(azimuth_rad, power, world_from_radar_mid, world_from_radar_rows, out))
    }

    /// [`ImageStage::scan_image_into`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn scan_image_at_level(
        &mut self,
        azimuth_rad: &[f64],
        power: &[f32],
        world_from_radar_mid: Pose2,
        world_from_radar_rows: &[Pose2],
        out: &mut ScanImage,
    ) -> Result<()> {
        let n = self.cfg.azimuths;
        let bins = self.range.bins;
        let m = azimuth_rad.len();
        if m == 0 {
            return Err(K2piError::Empty { what: "azimuth_rad".into() });
        }
        if power.len() != m * bins {
            return Err(K2piError::shape("power", format!("({m}, {bins}) = (len(azimuth_rad), range bins)"), format!("{} values", power.len())));
        }
        if world_from_radar_rows.len() != n {
            return Err(K2piError::shape("world_from_radar_rows", format!("({n}, 3): one pose per row"), format!("{} poses", world_from_radar_rows.len())));
        }
        check_finite_f64("azimuth_rad", azimuth_rad)?;
        check_finite_f64("world_from_radar_mid", &world_from_radar_mid.to_array())?;
        for (k, p) in world_from_radar_rows.iter().enumerate() {
            if !(p.x_m.is_finite() && p.y_m.is_finite() && p.yaw_rad.is_finite()) {
                return Err(K2piError::NonFinite { what: "world_from_radar_rows".into(), index: k });
            }
        }
        let step = TAU / n as f64;
        // Scatter the measured azimuths into the full grid.
        self.full.fill(f32::NAN);
        for (k, &a) in azimuth_rad.iter().enumerate() {
            let row = row_of(a, step, n);
            if let (Some(dst), Some(src)) = (self.full.get_mut(row * bins..(row + 1) * bins), power.get(k * bins..(k + 1) * bins)) {
                dst.copy_from_slice(src);
            }
        }
        // Motion-compensated polar resampling into the north-up image frame at the mid position.
        let (world_from_image, shift) = if self.cfg.north_up {
            // First guess: output row a (world direction θ_a) is seen by the row nearest θ_a − yaw_mid.
            let shift = ((world_from_radar_mid.yaw_rad / step).round() as i64).rem_euclid(n as i64) as usize;
            (Pose2::new(world_from_radar_mid.x_m, world_from_radar_mid.y_m, 0.0), shift)
        } else {
            (world_from_radar_mid, 0)
        };
        let ref_inv = world_from_image.inverse();
        let r0 = self.range.first_m;
        let inv_dr = 1.0 / self.range.step_m;
        let g_max = (bins - 1) as f64;
        let dh2 = self.cfg.height_difference_m * self.cfg.height_difference_m;
        let inv_step = 1.0 / step;
        let g_hi = g_max as f32 + 1e-4;
        let (r0f, inv_drf, dh2f, inv_stepf) = (r0 as f32, inv_dr as f32, dh2 as f32, inv_step as f32);
        // Flat tap indices fit u32 (and the f32 floor trick's 2^22) for any practical grid.
        let small_index = (n * bins) < (1usize << 31) && n < (1 << 22) && (2..(1 << 22)).contains(&bins) && !self.per_bin_gather;
        for (a, &(ca, sa)) in self.row_dir.iter().enumerate() {
            // radar_k_from_image = (image⁻¹ ∘ world_from_radar_k)⁻¹, k the row looking along θ_a.
            let mut k = if a >= shift { a - shift } else { a + n - shift };
            if self.cfg.motion_compensation {
                // (world_from_radar_rows has n poses: checked above.)
                // The radar looks along world direction φ at the row whose encoder azimuth is
                // φ − yaw(row): in a turn that is not the row of φ − yaw_mid (24°/s shifts it by
                // up to 12 rows at the ends of a revolution). Fixed point, each step ω/Ω closer.
                let phi = a as f64 * step + world_from_image.yaw_rad;
                for _ in 0..4 {
                    let next = row_of(phi - world_from_radar_rows[k].yaw_rad, step, n);
                    if next == k {
                        break;
                    }
                    k = next;
                }
            }
            let world_from_radar_k = match world_from_radar_rows.get(k) {
                Some(p) if self.cfg.motion_compensation => *p,
                _ => world_from_radar_mid,
            };
            let k_from_ref = ref_inv.compose(&world_from_radar_k).inverse();
            let (s, c) = k_from_ref.yaw_rad.sin_cos();
            // Direction of row a seen from radar k, and its origin.
            let (ux, uy) = ((c * ca - s * sa) as f32, (s * ca + c * sa) as f32);
            let (tx, ty) = (k_from_ref.x_m as f32, k_from_ref.y_m as f32);
            // Pass 1 (vectorised, f32: ≲1e-6 rad, ≲1e-5 m): polar coordinates of every bin.
            for ((&r, af), gf) in self.range_f32.iter().zip(self.af.iter_mut()).zip(self.gf.iter_mut()) {
                let qx = tx + r * ux;
                let qy = ty + r * uy;
                let rs = (qx * qx + qy * qy + dh2f).sqrt();
                let az = fast_atan2_f32(qy, qx);
                let az = if az < 0.0 { az + std::f32::consts::TAU } else { az };
                *af = az * inv_stepf;
                *gf = (rs - r0f) * inv_drf;
            }
            let Some(row_out) = self.comp.get_mut(a * bins..(a + 1) * bins) else { break };
            if !small_index {
                for ((o, &af), &gf) in row_out.iter_mut().zip(&self.af).zip(&self.gf) {
                    *o = if gf >= -1e-4 && gf <= g_hi {
                        sample_polar(&self.full, n, bins, af as f64, (gf as f64).clamp(0.0, g_max))
                    } else {
                        f32::NAN
                    };
                }
                continue;
            }
            // Pass 1b (vectorised): the taps' flat indices and weights of `sample_polar`,
            // the same values (x − floor x is exact in f32 as in f64); u32::MAX = outside.
            let (nf, bins_m2, g_maxf) = (n as u32, bins as u32 - 2, g_max as f32);
            for (((af, gf), i0), i1) in self.af.iter_mut().zip(self.gf.iter_mut()).zip(self.i0.iter_mut()).zip(self.i1.iter_mut()) {
                let ok = *gf >= -1e-4 && *gf <= g_hi;
                let (a0f, a0) = floor_small_f32(*af);
                // (A NaN coordinate gives garbage indices: wrapping arithmetic, and the gather's
                // bounds check turns them into an empty sample.)
                let a0 = if a0 >= nf { a0.wrapping_sub(nf) } else { a0 };
                let a1 = if a0.wrapping_add(1) == nf { 0 } else { a0.wrapping_add(1) };
                let g = gf.clamp(0.0, g_maxf);
                let (_, g0) = floor_small_f32(g);
                let g0 = g0.min(bins_m2);
                *af -= a0f;
                *gf = g - g0 as f32;
                *i0 = if ok { a0.wrapping_mul(bins as u32).wrapping_add(g0) } else { u32::MAX };
                *i1 = a1.wrapping_mul(bins as u32).wrapping_add(g0);
            }
            // Pass 2: the gathers (two pairs of contiguous taps per bin).
            for ((((o, &wa), &wr), &i0), &i1) in row_out.iter_mut().zip(&self.af).zip(&self.gf).zip(&self.i0).zip(&self.i1) {
                let (i0, i1) = (i0 as usize, i1 as usize);
                *o = match (self.full.get(i0..i0 + 2), self.full.get(i1..i1 + 2)) {
                    (Some(p), Some(q)) => {
                        let lo = p[0] * (1.0 - wr) + p[1] * wr;
                        let hi = q[0] * (1.0 - wr) + q[1] * wr;
                        lo * (1.0 - wa) + hi * wa
                    }
                    _ => f32::NAN,
                };
            }
        }
        if self.cfg.normalise {
            subtract_ring_median(&mut self.comp, n, bins, &mut self.column);
        }
        if out.width != self.cfg.width || out.linear.len() != self.cfg.width * self.cfg.width {
            *out = ScanImage::new(self.cfg.width);
        }
        // Resampled and converted to linear power in one pass (no dB image in between).
        let valid = self.plan.apply_db_to_linear_rows(&self.comp, &mut out.linear, &mut self.full_rows)?;
        out.valid_cells = valid;
        out.world_from_radar = world_from_radar_mid;
        out.radar_from_image = world_from_radar_mid.inverse().compose(&world_from_image);
        out.spans.clone_from(&self.spans);
        out.reach_px = self.reach_px;
        // The rows whose plan cells all received data have the plan's runs; the rest are scanned.
        let known = (!self.per_bin_gather).then_some(KnownRuns { runs: &self.plan_runs, run_rows: &self.plan_run_rows, full: &self.full_rows });
        out.index_valid_runs_known(known);
        Ok(())
    }

    /// The integrated image (dB, NaN = empty; see the module docs) of `scans` in the image
    /// frame `image_from_world` into `out` (W², row-major). Returns the valid-cell fraction.
    /// Allocates nothing.
    ///
    /// Runs compiled for the widest instruction set the CPU has ([`crate::simd::dispatch`]:
    /// the same bits on every level, tested).
    pub fn integrate_into(&mut self, scans: &[&ScanImage], image_from_world: Pose2, out: &mut [f32]) -> Result<f64> {
        crate::simd::dispatch_inline(#[inline(always)] || self.integrate_at_level(scans, image_from_world, out))
    }

    /// [`ImageStage::integrate_into`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn integrate_at_level(&mut self, scans: &[&ScanImage], image_from_world: Pose2, out: &mut [f32]) -> Result<f64> {
        let w = self.cfg.width;
        if out.len() != w * w {
            return Err(K2piError::shape("out", format!("({w}, {w})"), format!("{} values", out.len())));
        }
        let mut valid = 0usize;
        // The high-pass's decimation runs on each band's dB rows while they are in cache.
        let mut blur = self.blur.take();
        let band_rows = blur.as_ref().map_or(BAND_ROWS, Blur::band_rows);
        let summed = self.sum_bands(scans, image_from_world, band_rows, #[inline(always)] |i0, acc, cnt, ext| {
            let Some(o_band) = out.get_mut(i0 * w..i0 * w + acc.len()) else { return };
            // Only the columns some scan reached (`ext`, per row) can hold data: the rest
            // are empty without the arithmetic.
            for (((o_row, a_row), c_row), &(lo, hi)) in o_band.chunks_exact_mut(w).zip(acc.chunks_exact(w)).zip(cnt.chunks_exact(w)).zip(ext) {
                let (lo, hi) = (lo as usize, (hi as usize).min(w));
                let (lo, hi) = if lo < hi { (lo, hi) } else { (0, 0) };
                let (Some(o), Some(a_in), Some(c_in)) = (o_row.get_mut(lo..hi), a_row.get(lo..hi), c_row.get(lo..hi)) else { continue };
                // A u32 count and plain compares (the sums are never NaN) keep this loop 4
                // lanes wide: a usize count and f32::max's NaN rules made it 2.
                let mut n_ok = 0u32;
                for ((o, &a), &c) in o.iter_mut().zip(a_in).zip(c_in) {
                    let (db, ok) = mean_cell_db(a, c);
                    n_ok += ok as u32;
                    *o = db;
                }
                valid += n_ok as usize;
                o_row[..lo].fill(f32::NAN);
                o_row[hi..].fill(f32::NAN);
            }
            if let Some(b) = blur.as_mut() {
                b.decimate_band(i0, o_band, ext);
            }
        });
        self.blur = blur;
        summed?;
        let floor = self.cfg.floor_db;
        if let Some(blur) = self.blur.as_mut() {
            blur.highpass(out, &mut self.acc, &mut self.cnt, floor, true, Some(&self.extents));
        } else if self.cfg.normalise {
            for o in out.iter_mut() {
                if !o.is_nan() {
                    *o = o.max(floor);
                }
            }
        }
        Ok(valid as f64 / (w * w) as f64)
    }

    /// The summed warped linear power and valid mask of `scans` in the frame
    /// `image_from_world`, band by band: `per_band(i0, sum, mask_sum)` for the output rows
    /// `i0..i0 + sum.len() / W` (row-major).
    ///
    /// Band by band ([`BAND_ROWS`] output rows): every scan's contribution to the band goes
    /// into two cache-resident band buffers, scan after scan (each scan's source rows are
    /// read as one sequential stream, which the hardware prefetcher follows; row after row
    /// across all scans jumps between 2N pages per row and waits for memory). Where a cell's
    /// four taps are all valid, its mask (exactly 1) is not blended but counted by stretch
    /// ([`FullCounts`]) and added once per band.
    ///
    /// `per_band`'s last argument is, per band row, the output columns `lo..hi` outside
    /// which no scan added anything (sum and mask sum 0 there); the same extents end up in
    /// `self.extents` for the whole image.
    #[inline(always)]
    fn sum_bands(&mut self, scans: &[&ScanImage], image_from_world: Pose2, band_rows: usize, mut per_band: impl FnMut(usize, &[f32], &[f32], &[(u32, u32)])) -> Result<()> {
        let w = self.cfg.width;
        if scans.is_empty() {
            return Err(K2piError::Empty { what: "scans".into() });
        }
        check_finite_f64("image_from_world", &image_from_world.to_array())?;
        for (k, s) in scans.iter().enumerate() {
            if s.width != w || s.linear.len() != w * w {
                return Err(K2piError::shape(format!("scans[{k}]"), format!("a {w}x{w} scan image"), format!("{}x{}", s.width, s.width)));
            }
            if let Some(index) = s.world_from_image().to_array().iter().position(|v| !v.is_finite()) {
                return Err(K2piError::NonFinite { what: format!("scans[{k}].world_from_image"), index });
            }
        }
        self.maps.clear();
        for s in scans {
            let b_from_a = image_from_world.compose(&s.world_from_image());
            self.maps.push(AffineMap::new(w, self.cfg.cell_m, &b_from_a));
        }
        let band = band_rows.clamp(1, w);
        let (Some(acc_band), Some(cnt_band)) = (self.acc.get_mut(..band * w), self.cnt.get_mut(..band * w)) else {
            return Err(K2piError::shape("scratch", format!("{}", band * w), "fewer"));
        };
        self.extents.clear();
        self.extents.resize(w, (u32::MAX, 0));
        for i0 in (0..w).step_by(band) {
            let rows = band.min(w - i0);
            let (acc, cnt) = (&mut acc_band[..rows * w], &mut cnt_band[..rows * w]);
            acc.fill(0.0);
            cnt.fill(0.0);
            self.events.clear();
            let Some(ext) = self.extents.get_mut(i0..i0 + rows) else { break };
            for (s, m) in scans.iter().zip(&self.maps) {
                for (r, ((acc_row, cnt_row), e)) in acc.chunks_exact_mut(w).zip(cnt.chunks_exact_mut(w)).zip(ext.iter_mut()).enumerate() {
                    let mut full = FullCounts { events: &mut self.events, row: r as u64 };
                    warp_row_within(&s.linear, w, Some(s), Some(&mut full), s.reach_px, m, i0 + r, acc_row, cnt_row);
                    // The columns `warp_row_within` may have touched (its own bounds).
                    let (ja, jb) = if self.full_extents { (0, w) } else { touched_columns(s, w, m, i0 + r) };
                    if ja < jb {
                        *e = (e.0.min(ja as u32), e.1.max(jb as u32));
                    }
                }
            }
            for e in ext.iter_mut() {
                if e.0 >= e.1 {
                    *e = (0, 0);
                }
            }
            add_full_counts(&mut self.events, cnt, w);
            per_band(i0, acc, cnt, ext);
        }
        Ok(())
    }
}

/// `src` (W², drawn in frame A, map layout, frame origin at the image centre) resampled
/// into frame B (`b_from_a`), bilinear, 0 outside the source, into `out`. Cells of `cell_m`.
pub fn warp_rigid(src: &[f32], width: usize, cell_m: f64, b_from_a: Pose2, out: &mut [f32]) -> Result<()> {
    if width == 0 || src.len() != width * width {
        return Err(K2piError::shape("src", format!("({width}, {width})"), format!("{} values", src.len())));
    }
    if out.len() != src.len() {
        return Err(K2piError::shape("out", format!("({width}, {width})"), format!("{} values", out.len())));
    }
    if !(cell_m.is_finite() && cell_m > 0.0) {
        return Err(K2piError::out_of_range("cell_m", cell_m, "> 0 and finite"));
    }
    check_finite_f64("b_from_a", &b_from_a.to_array())?;
    let m = AffineMap::new(width, cell_m, &b_from_a);
    out.fill(0.0);
    for i in 0..width {
        let row = &mut out[i * width..(i + 1) * width];
        for (j, o) in row.iter_mut().enumerate() {
            let (x, y) = m.at(i, j);
            *o = bilinear_zero(src, width, x, y).0;
        }
    }
    Ok(())
}

/// Inverse map of a rigid warp in pixels: source (col, row) = A·(col, row) + b.
#[derive(Debug, Clone, Copy)]
struct AffineMap {
    a00: f64,
    a01: f64,
    a10: f64,
    a11: f64,
    b0: f64,
    b1: f64,
}

impl AffineMap {
    /// pix_a = c + D R D (pix_b − c) + D t / cell, D = diag(1, −1), from `a_from_b`.
    /// A rotation below 1e-12 rad (e.g. the rounding left by composing a yaw with its
    /// inverse) is taken as none: it moves no tap by more than 1e-8 cell in a 8192² image,
    /// and a pure translation has constant bilinear weights along a row.
    fn new(width: usize, cell_m: f64, b_from_a: &Pose2) -> Self {
        let a_from_b = b_from_a.inverse();
        let (s, c) = a_from_b.yaw_rad.sin_cos();
        let (s, c) = if s.abs() < 1e-12 && c > 0.0 { (0.0, 1.0) } else { (s, c) };
        let cc = (width as f64 - 1.0) / 2.0;
        let (a00, a01, a10, a11) = (c, s, -s, c);
        Self {
            a00,
            a01,
            a10,
            a11,
            b0: cc + a_from_b.x_m / cell_m - (a00 * cc + a01 * cc),
            b1: cc - a_from_b.y_m / cell_m - (a10 * cc + a11 * cc),
        }
    }

    #[inline(always)]
    fn at(&self, i: usize, j: usize) -> (f64, f64) {
        let (col, row) = (j as f64, i as f64);
        (self.a00 * col + self.a01 * row + self.b0, self.a10 * col + self.a11 * row + self.b1)
    }
}

/// `v.floor()` without the libm call (baseline x86-64 has no SSE4.1 `roundsd`): exact by
/// truncation below 2^52, libm beyond (and for NaN, ±∞).
#[inline(always)]
fn floor_f64(v: f64) -> f64 {
    if v.abs() < 4.0e15 {
        let t = v as i64 as f64;
        if t > v { t - 1.0 } else { t }
    } else {
        v.floor()
    }
}

/// Bilinear at (x = col, y = row) with zeros outside; returns (value, weight of the valid
/// taps) where a tap is valid when its value is > 0.
#[inline(always)]
fn bilinear_zero(src: &[f32], w: usize, x: f64, y: f64) -> (f32, f32) {
    if !(x > -1.0 && y > -1.0 && x < w as f64 && y < w as f64) {
        return (0.0, 0.0);
    }
    let (xf, yf) = (floor_f64(x), floor_f64(y));
    if !(xf >= -1.0 && yf >= -1.0 && xf < w as f64 && yf < w as f64) {
        return (0.0, 0.0);
    }
    let (fx, fy) = ((x - xf) as f32, (y - yf) as f32);
    let (x0, y0) = (xf as i64, yf as i64);
    let tap = |yy: i64, xx: i64| -> f32 {
        if xx < 0 || yy < 0 || xx >= w as i64 || yy >= w as i64 {
            0.0
        } else {
            src.get(yy as usize * w + xx as usize).copied().unwrap_or(0.0)
        }
    };
    let (p00, p01, p10, p11) = (tap(y0, x0), tap(y0, x0 + 1), tap(y0 + 1, x0), tap(y0 + 1, x0 + 1));
    let m = |p: f32| if p > 0.0 { 1.0f32 } else { 0.0 };
    let (w00, w01, w10, w11) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy);
    (
        w00 * p00 + w01 * p01 + w10 * p10 + w11 * p11,
        w00 * m(p00) + w01 * m(p01) + w10 * m(p10) + w11 * m(p11),
    )
}

/// Adds the warped `src` (linear power, 0 = empty) into `acc` and its warped valid mask into
/// `cnt` (whole images; the tests' reference for the row-wise warp).
#[cfg(test)]
fn warp_accumulate(src: &[f32], w: usize, m: &AffineMap, acc: &mut [f32], cnt: &mut [f32]) {
    for (i, (acc_row, cnt_row)) in acc.chunks_exact_mut(w).zip(cnt.chunks_exact_mut(w)).enumerate() {
        warp_row(src, w, m, i, acc_row, cnt_row);
    }
}

/// Output row `i` of [`warp_accumulate`] into the row buffers `acc_row`, `cnt_row` (W each).
#[cfg(test)]
fn warp_row(src: &[f32], w: usize, m: &AffineMap, i: usize, acc_row: &mut [f32], cnt_row: &mut [f32]) {
    warp_row_within(src, w, None, None, f64::INFINITY, m, i, acc_row, cnt_row)
}

/// Where [`warp_runs`] records the stretches whose mask is exactly 1 instead of adding 1 to
/// each of their cells: per stretch `a..b` of band row `row`, the events `(row, a, +1)` and
/// `(row, b, −1)` packed as `row << 40 | column << 8 | (1 ± 1)`; [`add_full_counts`] adds
/// them up once per band (one pass instead of one per scan).
#[derive(Debug)]
struct FullCounts<'a> {
    events: &'a mut Vec<u64>,
    row: u64,
}

impl FullCounts<'_> {
    #[inline(always)]
    fn stretch(&mut self, a: usize, b: usize) {
        self.events.push(self.row << 40 | (a as u64) << 8 | 2);
        self.events.push(self.row << 40 | (b as u64) << 8);
    }
}

/// Adds the counted stretches of [`FullCounts`] into the band's mask sums `cnt` (rows of
/// `w`): sorted, each row's events give the number of stretches covering each column.
#[inline(always)]
fn add_full_counts(events: &mut [u64], cnt: &mut [f32], w: usize) {
    events.sort_unstable();
    let (mut row, mut col, mut depth) = (u64::MAX, 0usize, 0i64);
    for &e in events.iter() {
        let (r, c, d) = (e >> 40, ((e >> 8) & 0xffff_ffff) as usize, (e & 0xff) as i64 - 1);
        if r != row {
            (row, col, depth) = (r, c, 0);
        }
        if depth != 0 && c > col {
            let base = r as usize * w;
            if let Some(seg) = cnt.get_mut(base + col..base + c.min(w)) {
                let k = depth as f32;
                for v in seg.iter_mut() {
                    *v += k;
                }
            }
        }
        depth += d;
        col = c;
    }
}

/// The integrated mean of one cell, `(dB, holds data)`: `10·log10(v / m)` (fast log, `v`
/// floored at 1e-30 and `m` at 1e-6) where the mask sum `m` exceeds 0.5, else NaN. One
/// definition for `integrate_into` and the sliding window, so that the two cannot drift.
#[inline(always)]
pub(crate) fn mean_cell_db(v: f32, m: f32) -> (f32, bool) {
    let ok = m > 0.5;
    let a1 = if v > 1e-30 { v } else { 1e-30 };
    let c1 = if m > 1e-6 { m } else { 1e-6 };
    let db = fast_db(a1 / c1);
    (if ok { db } else { f32::NAN }, ok)
}

/// [`warp_row`] where `scan` (if given; its image is `src`) bounds the columns of each
/// source row `y` that may hold data (`scan.spans[y]`, `lo..hi`; the cells outside are 0):
/// output cells whose four taps all fall outside are skipped (they add 0 to both sums), and
/// the cells whose four taps are all valid (`scan`'s valid runs) add exactly 1 to the mask
/// sum without the mask arithmetic. Used on the small-rotation path; on the
/// per-cell path the output columns whose source point is farther than `reach_px` cells
/// (+2) from the source image's centre are skipped likewise (the data disc of the plan).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn warp_row_within(
    src: &[f32],
    w: usize,
    scan: Option<&ScanImage>,
    full: Option<&mut FullCounts<'_>>,
    reach_px: f64,
    m: &AffineMap,
    i: usize,
    acc_row: &mut [f32],
    cnt_row: &mut [f32],
) {
    let hi = (w - 1) as f64;
    let len = src.len();
    if acc_row.len() < w || cnt_row.len() < w || len != w * w {
        return;
    }
    {
        let (x0, y0) = m.at(i, 0);
        // Columns where 0 <= x < w−1 and 0 <= y < w−1, shrunk by one cell each side for safety.
        let (mut lo, mut up) = (0.0f64, w as f64 - 1.0);
        for (start, slope) in [(x0, m.a00), (y0, m.a10)] {
            if slope.abs() < 1e-12 {
                if !(start >= 0.0 && start < hi) {
                    lo = 1.0;
                    up = 0.0;
                }
            } else {
                let (ja, jb) = ((0.0 - start) / slope, (hi - start) / slope);
                let (ja, jb) = if ja < jb { (ja, jb) } else { (jb, ja) };
                lo = lo.max(ja);
                up = up.min(jb);
            }
        }
        let j_lo = if lo > up { w } else { (lo.ceil() as usize + 1).min(w) };
        let j_hi = if lo > up { w } else { ((up.floor().max(0.0) as usize).saturating_sub(1)).min(w - 1) + 1 };
        let (j_lo, j_hi) = if j_lo >= j_hi { (w, w) } else { (j_lo, j_hi) };
        if m.a00 >= SMALL_ROTATION_COS {
            // Only the columns whose taps can reach the source rows' data.
            let (ja, jb) = match scan {
                Some(sc) => data_columns(&sc.spans, w, m, i),
                None => (0, w),
            };
            for j in (ja..j_lo.min(jb)).chain(j_hi.max(j_lo).max(ja)..jb) {
                let (x, y) = m.at(i, j);
                let (v, c) = bilinear_zero(src, w, x, y);
                acc_row[j] += v;
                cnt_row[j] += c;
            }
            let (ra, rb) = (j_lo.max(ja), j_hi.min(jb));
            if ra < rb {
                warp_runs(src, w, scan, full, m, i, ra, rb, acc_row, cnt_row);
            }
            return;
        }
        let (da, db) = disc_columns(w, reach_px, m, i);
        for j in (da..j_lo.min(db)).chain(j_hi.max(j_lo).max(da)..db) {
            let (x, y) = m.at(i, j);
            let (v, c) = bilinear_zero(src, w, x, y);
            acc_row[j] += v;
            cnt_row[j] += c;
        }
        let (j_lo, j_hi) = (j_lo.max(da), j_hi.min(db));
        if j_lo >= j_hi {
            return;
        }
        // Interior: 0 <= x, y < w−1, so all four taps exist. Coordinates in 32.32 fixed point,
        // advanced by an integer add per cell (exact to < 1e-6 px over a row).
        const ONE: f64 = 4_294_967_296.0; // 2^32
        let (xs, ys) = m.at(i, j_lo);
        let (mut xf, mut yf) = ((xs * ONE).round() as i64, (ys * ONE).round() as i64);
        let (dxf, dyf) = ((m.a00 * ONE).round() as i64, (m.a10 * ONE).round() as i64);
        let frac = |v: i64| ((v as u64 & 0xffff_ffff) >> 8) as f32 * (1.0 / 16_777_216.0);
        let (Some(acc_in), Some(cnt_in)) = (acc_row.get_mut(j_lo..j_hi), cnt_row.get_mut(j_lo..j_hi)) else {
            return;
        };
        // Four cells at a time: scalar gathers, then the blends as 4-lane array arithmetic
        // (the compiler vectorises it); the mask's weights branch-free.
        let mut a4s = acc_in.chunks_exact_mut(4);
        let mut c4s = cnt_in.chunks_exact_mut(4);
        for (a4, c4) in (&mut a4s).zip(&mut c4s) {
            let mut p = [[0.0f32; 4]; 4];
            let (mut fx, mut fy) = ([0.0f32; 4], [0.0f32; 4]);
            for l in 0..4 {
                let (xi, yi) = (((xf >> 32) as usize).min(w - 2), ((yf >> 32) as usize).min(w - 2));
                fx[l] = frac(xf);
                fy[l] = frac(yf);
                xf += dxf;
                yf += dyf;
                // One bounds check for the four taps (always inside for the interior span).
                if let Some(q) = src.get(yi * w + xi..yi * w + xi + w + 2) {
                    p[0][l] = q[0];
                    p[1][l] = q[1];
                    p[2][l] = q[w];
                    p[3][l] = q[w + 1];
                }
            }
            let mut v = [0.0f32; 4];
            let mut m = [0.0f32; 4];
            for l in 0..4 {
                let top = p[0][l] + fx[l] * (p[1][l] - p[0][l]);
                let bot = p[2][l] + fx[l] * (p[3][l] - p[2][l]);
                v[l] = top + fy[l] * (bot - top);
                let m00 = if p[0][l] > 0.0 { 1.0 } else { 0.0 };
                let m01 = if p[1][l] > 0.0 { 1.0 } else { 0.0 };
                let m10 = if p[2][l] > 0.0 { 1.0 } else { 0.0 };
                let m11 = if p[3][l] > 0.0 { 1.0 } else { 0.0 };
                let mt = m00 + fx[l] * (m01 - m00);
                let mb = m10 + fx[l] * (m11 - m10);
                m[l] = mt + fy[l] * (mb - mt);
            }
            for l in 0..4 {
                a4[l] += v[l];
                c4[l] += m[l];
            }
        }
        for (a, c) in a4s.into_remainder().iter_mut().zip(c4s.into_remainder().iter_mut()) {
            let (xi, yi) = (((xf >> 32) as usize).min(w - 2), ((yf >> 32) as usize).min(w - 2));
            let (fx, fy) = (frac(xf), frac(yf));
            xf += dxf;
            yf += dyf;
            let Some(q) = src.get(yi * w + xi..yi * w + xi + w + 2) else { continue };
            let (p00, p01, p10, p11) = (q[0], q[1], q[w], q[w + 1]);
            let top = p00 + fx * (p01 - p00);
            let bot = p10 + fx * (p11 - p10);
            *a += top + fy * (bot - top);
            let mk = |v: f32| if v > 0.0 { 1.0f32 } else { 0.0 };
            let mt = mk(p00) + fx * (mk(p01) - mk(p00));
            let mb = mk(p10) + fx * (mk(p11) - mk(p10));
            *c += mt + fy * (mb - mt);
        }
    }
}

/// The output columns `ja..jb` of row `i` (for `a00 > 0`) whose bilinear taps can touch a
/// source cell inside `spans` (per source row, the columns `lo..hi` that may hold data):
/// the hull of the spans of the source rows this output row crosses, widened by one cell.
#[inline(always)]
fn data_columns(spans: &[(u32, u32)], w: usize, m: &AffineMap, i: usize) -> (usize, usize) {
    let (x0, y0) = m.at(i, 0);
    let (_, y1) = m.at(i, w - 1);
    let (ya, yb) = (y0.min(y1).floor() - 1.0, y0.max(y1).floor() + 2.0);
    let (ya, yb) = (ya.clamp(0.0, w as f64) as usize, yb.clamp(0.0, w as f64) as usize);
    let (mut lo, mut hi) = (u32::MAX, 0u32);
    for &(a, b) in spans.get(ya..yb).unwrap_or(&[]) {
        if a < b {
            lo = lo.min(a);
            hi = hi.max(b);
        }
    }
    if lo >= hi || m.a00 <= 0.0 {
        return (0, if lo >= hi { 0 } else { w });
    }
    // Taps floor(x), floor(x)+1 meet lo..hi iff lo − 1 ≤ x < hi; x(j) = x0 + a00·j.
    let ja = ((lo as f64 - 1.0 - x0) / m.a00).floor() - 1.0;
    let jb = ((hi as f64 - x0) / m.a00).ceil() + 1.0;
    (ja.clamp(0.0, w as f64) as usize, jb.clamp(0.0, w as f64) as usize)
}

/// The output columns of row `i` outside which [`warp_row_within`] (with `scan` as its
/// source, as in `ImageStage::sum_bands`) adds nothing: [`data_columns`] on the
/// small-rotation path, [`disc_columns`] on the per-cell path.
#[inline(always)]
fn touched_columns(scan: &ScanImage, w: usize, m: &AffineMap, i: usize) -> (usize, usize) {
    if m.a00 >= SMALL_ROTATION_COS { data_columns(&scan.spans, w, m, i) } else { disc_columns(w, scan.reach_px, m, i) }
}

/// The output columns `ja..jb` of row `i` whose source point lies within `reach_px + 2`
/// cells of the source image's centre (all columns for an infinite reach). The map is a
/// rotation: along the row the source point moves by a unit vector, so this is a chord.
#[inline(always)]
fn disc_columns(w: usize, reach_px: f64, m: &AffineMap, i: usize) -> (usize, usize) {
    if !reach_px.is_finite() {
        return (0, w);
    }
    let c = (w as f64 - 1.0) / 2.0;
    let (x0, y0) = m.at(i, 0);
    let (ex, ey) = (x0 - c, y0 - c);
    let (dx, dy) = (m.a00, m.a10);
    let rho = reach_px + 2.0;
    let b = ex * dx + ey * dy;
    let disc = b * b - (ex * ex + ey * ey) + rho * rho;
    if !(disc >= 0.0) {
        return (0, 0);
    }
    let h = disc.sqrt();
    let (ja, jb) = ((-b - h).floor() - 1.0, (-b + h).ceil() + 2.0);
    (ja.clamp(0.0, w as f64) as usize, jb.clamp(0.0, w as f64) as usize)
}

/// Output rows per band of [`ImageStage::integrate_into`]: 2 × 16 rows × 1024 × 4 B = 128 KB
/// of band buffers stay in L2 while every scan adds into them.
const BAND_ROWS: usize = 16;

/// Warps with a rotation below ≈20° (cos φ ≥ this) take the contiguous-run path.
const SMALL_ROTATION_COS: f64 = 0.94;

/// Ramp 0, 1, 2, … as f32 (the run offsets `t` of [`warp_runs`], so that its blend loop reads
/// them as a slice and vectorises).
static RAMP: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();

/// Longest run of [`warp_runs`] (longer runs are split).
const RAMP_LEN: usize = 4096;

fn ramp(len: usize) -> &'static [f32] {
    let r = RAMP.get_or_init(|| (0..RAMP_LEN).map(|t| t as f32).collect());
    r.get(..len).unwrap_or(r)
}

/// The interior span `j_lo..j_hi` of output row `i` (all four taps inside) for a small
/// rotation (`a00 = cos φ ≥ 0.94`): split into runs of cells whose taps sit at a constant
/// offset (`floor(x) − j` and `floor(y)` constant), so that the four taps of a run are two
/// contiguous slices of two source rows and the weights are linear in the column: the
/// same bilinear values as the per-cell gather, as packed arithmetic. A run ends where
/// `floor(y)` steps (every ≈ 1/|sin φ| cells) or `floor(x) − j` steps (every
/// ≈ 1/(1 − cos φ) cells); a pure translation is one run per row.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn warp_runs(
    src: &[f32],
    w: usize,
    scan: Option<&ScanImage>,
    mut full: Option<&mut FullCounts<'_>>,
    m: &AffineMap,
    i: usize,
    j_lo: usize,
    j_hi: usize,
    acc_row: &mut [f32],
    cnt_row: &mut [f32],
) {
    let du = m.a00 - 1.0; // ≤ 0: x − j drifts down by 1 − cos φ per cell
    let dv = m.a10;
    let mut j = j_lo;
    while j < j_hi {
        let (x, y) = m.at(i, j);
        let (xf, yf) = (floor_f64(x), floor_f64(y));
        let (u, v) = (x - xf, y - yf);
        let mut len = j_hi - j;
        // u + du·t ≥ 0 for t ≤ u/(−du); v + dv·t in [0, 1) for t < (1 − v)/dv or t ≤ v/(−dv).
        if du < 0.0 {
            len = len.min(floor_f64((u / -du).min(1e9)) as usize + 1);
        }
        if dv > 0.0 {
            len = len.min((-floor_f64(-(1.0 - v) / dv)).clamp(1.0, 1e9) as usize);
        } else if dv < 0.0 {
            len = len.min(floor_f64((v / -dv).min(1e9)) as usize + 1);
        }
        let len = len.clamp(1, RAMP_LEN);
        let (x0, y0) = (xf as i64, yf as i64);
        let base = (y0.max(0) as usize) * w + x0.max(0) as usize;
        let taps = (x0 >= 0 && y0 >= 0 && (x0 as usize) + len < w && (y0 as usize) + 1 < w)
            .then(|| (src.get(base..base + len + 1), src.get(base + w..base + w + len + 1)));
        let (Some((Some(r0), Some(r1))), Some(acc), Some(cnt)) = (taps, acc_row.get_mut(j..j + len), cnt_row.get_mut(j..j + len)) else {
            // Rounding at a run's end put a tap outside: this cell by the per-cell path.
            let (vv, cc) = bilinear_zero(src, w, x, y);
            if let (Some(a), Some(c)) = (acc_row.get_mut(j), cnt_row.get_mut(j)) {
                *a += vv;
                *c += cc;
            }
            j += 1;
            continue;
        };
        let run = Run { r0, r1, u: u as f32, du: du as f32, v: v as f32, dv: dv as f32 };
        match scan {
            // Split the run into the stretches whose four taps are all valid (mask exactly
            // 1: value only) and the rest (value and mask).
            Some(sc) => {
                let (ra, rb) = (sc.runs_of_row(y0 as usize), sc.runs_of_row(y0 as usize + 1));
                for_each_stretch(ra, rb, x0, len, #[inline(always)] |t0, t1, all_valid| {
                    if let (Some(a), Some(c)) = (acc.get_mut(t0..t1), cnt.get_mut(t0..t1)) {
                        if !all_valid {
                            run.add_masked(t0, a, c);
                        } else if let Some(f) = full.as_deref_mut() {
                            run.add_full::<false>(t0, a, c);
                            f.stretch(j + t0, j + t1);
                        } else {
                            run.add_full::<true>(t0, a, c);
                        }
                    }
                });
            }
            None => run.add_masked(0, acc, cnt),
        }
        j += len;
    }
}

/// Calls `f(t0, t1, full)` for consecutive stretches covering `0..len` of a run whose taps
/// are columns `x0 + t` and `x0 + t + 1` of two source rows with valid runs `ra` and `rb`:
/// `full` when all four taps of every cell of the stretch are valid. The taps of cell `t`
/// are in a run `lo..hi` of a row iff `lo − x0 ≤ t < hi − 1 − x0`.
#[inline(always)]
fn for_each_stretch(ra: &[(u32, u32)], rb: &[(u32, u32)], x0: i64, len: usize, mut f: impl FnMut(usize, usize, bool)) {
    let span = |r: &(u32, u32)| ((r.0 as i64 - x0).max(0), (r.1 as i64 - 1 - x0).min(len as i64));
    let (mut p, mut q) = (0usize, 0usize);
    let mut t = 0i64;
    let n = len as i64;
    while t < n {
        // The next stretch at or after t where both rows' runs overlap.
        let mut next: Option<(i64, i64)> = None;
        while let (Some(a), Some(b)) = (ra.get(p), rb.get(q)) {
            let ((a0, a1), (b0, b1)) = (span(a), span(b));
            if a1 <= t || a1 <= a0 {
                p += 1;
                continue;
            }
            if b1 <= t || b1 <= b0 {
                q += 1;
                continue;
            }
            let (s0, s1) = (a0.max(b0).max(t), a1.min(b1));
            if s0 < s1 {
                next = Some((s0, s1));
                break;
            }
            if a1 <= b1 {
                p += 1;
            } else {
                q += 1;
            }
        }
        match next {
            Some((s0, s1)) => {
                if s0 > t {
                    f(t as usize, s0 as usize, false);
                }
                f(s0 as usize, s1 as usize, true);
                t = s1;
            }
            None => {
                f(t as usize, len, false);
                t = n;
            }
        }
    }
}

/// One run of [`warp_runs`]: taps `r0[t], r0[t+1], r1[t], r1[t+1]`, weights
/// `fx = u + du·t`, `fy = v + dv·t`.
#[derive(Debug, Clone, Copy)]
struct Run<'a> {
    r0: &'a [f32],
    r1: &'a [f32],
    u: f32,
    du: f32,
    v: f32,
    dv: f32,
}

impl Run<'_> {
    /// Cells `t0..t0 + acc.len()` of the run: value into `acc`, mask (exactly 1: the caller
    /// checked that every tap is valid) into `cnt`. A translation (`du = dv = 0`) has
    /// constant weights, so the loop holds the three blends only.
    #[inline(always)]
    fn add_full<const COUNT: bool>(&self, t0: usize, acc: &mut [f32], cnt: &mut [f32]) {
        let n = acc.len();
        let (Some(a0), Some(a1), Some(b0), Some(b1)) = (self.r0.get(t0..t0 + n), self.r0.get(t0 + 1..t0 + 1 + n), self.r1.get(t0..t0 + n), self.r1.get(t0 + 1..t0 + 1 + n)) else {
            return;
        };
        let Some(cnt) = cnt.get_mut(..n) else { return };
        if self.du == 0.0 && self.dv == 0.0 {
            let (fx, fy) = (self.u, self.v);
            for k in 0..n {
                let top = a0[k] + fx * (a1[k] - a0[k]);
                let bot = b0[k] + fx * (b1[k] - b0[k]);
                acc[k] += top + fy * (bot - top);
                if COUNT {
                    cnt[k] += 1.0;
                }
            }
            return;
        }
        let t = ramp(t0 + n);
        let Some(t) = t.get(t0..t0 + n) else { return };
        for k in 0..n {
            let fx = self.u + self.du * t[k];
            let fy = self.v + self.dv * t[k];
            let top = a0[k] + fx * (a1[k] - a0[k]);
            let bot = b0[k] + fx * (b1[k] - b0[k]);
            acc[k] += top + fy * (bot - top);
            if COUNT {
                cnt[k] += 1.0;
            }
        }
    }

    /// Cells `t0..t0 + acc.len()` of the run, value and valid mask (`p > 0`) blended alike.
    #[inline(always)]
    fn add_masked(&self, t0: usize, acc: &mut [f32], cnt: &mut [f32]) {
        let n = acc.len();
        let (Some(a0), Some(a1), Some(b0), Some(b1)) = (self.r0.get(t0..t0 + n), self.r0.get(t0 + 1..t0 + 1 + n), self.r1.get(t0..t0 + n), self.r1.get(t0 + 1..t0 + 1 + n)) else {
            return;
        };
        let Some(cnt) = cnt.get_mut(..n) else { return };
        let t = ramp(t0 + n);
        let Some(t) = t.get(t0..t0 + n) else { return };
        let mk = |v: f32| if v > 0.0 { 1.0f32 } else { 0.0 };
        for k in 0..n {
            let fx = self.u + self.du * t[k];
            let fy = self.v + self.dv * t[k];
            let (p00, p01, p10, p11) = (a0[k], a1[k], b0[k], b1[k]);
            let top = p00 + fx * (p01 - p00);
            let bot = p10 + fx * (p11 - p10);
            acc[k] += top + fy * (bot - top);
            let (m00, m01, m10, m11) = (mk(p00), mk(p01), mk(p10), mk(p11));
            let mt = m00 + fx * (m01 - m00);
            let mb = m10 + fx * (m11 - m10);
            cnt[k] += mt + fy * (mb - mt);
        }
    }
}

/// `(floor x, floor x as u32)` for `0 ≤ x < 2^22` without a float → int conversion (which
/// LLVM does not vectorise): `x + 1.5·2^23` rounds to the nearest integer in its low mantissa
/// bits, then one down where that rounded up.
#[inline(always)]
fn floor_small_f32(x: f32) -> (f32, u32) {
    let big = x + 12_582_912.0;
    let r = big - 12_582_912.0;
    let ri = big.to_bits().wrapping_sub(0x4B40_0000);
    let up = r > x;
    (if up { r - 1.0 } else { r }, ri.wrapping_sub(up as u32))
}

/// Bilinear sample of the (n, bins) polar grid at fractional (row, bin), rows wrapping
/// (row n ≡ row 0), `gf` in [0, bins−1]. NaN neighbours propagate.
#[inline(always)]
fn sample_polar(full: &[f32], n: usize, bins: usize, af: f64, gf: f64) -> f32 {
    // af in [0, n] (n ≡ 0): truncation is the floor.
    let a0f = af.max(0.0) as usize;
    let wa = (af - a0f as f64) as f32;
    let a0 = if a0f >= n { a0f - n } else { a0f };
    let a1 = if a0 + 1 == n { 0 } else { a0 + 1 };
    let g0 = (gf as usize).min(bins - 2);
    let wr = (gf - g0 as f64) as f32;
    let v = |a: usize, g: usize| full.get(a * bins + g).copied().unwrap_or(f32::NAN);
    let lo = v(a0, g0) * (1.0 - wr) + v(a0, g0 + 1) * wr;
    let hi = v(a1, g0) * (1.0 - wr) + v(a1, g0 + 1) * wr;
    lo * (1.0 - wa) + hi * wa
}

/// (Test reference of [`fast_atan2_f32`].) atan2 to ~1e-8 rad without libm: octant reduction, one argument halving
/// (atan z = 2·atan(z / (1 + √(1+z²))), |z| ≤ tan π/8) and an odd Taylor series to z¹⁵.
#[cfg(test)]
fn fast_atan2(y: f64, x: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let mx = ax.max(ay);
    let z = if mx > 0.0 { ax.min(ay) / mx } else { 0.0 };
    let h = z / (1.0 + (1.0 + z * z).sqrt());
    let h2 = h * h;
    let p = 1.0
        + h2 * (-1.0 / 3.0
            + h2 * (1.0 / 5.0 + h2 * (-1.0 / 7.0 + h2 * (1.0 / 9.0 + h2 * (-1.0 / 11.0 + h2 * (1.0 / 13.0 + h2 * (-1.0 / 15.0)))))));
    let mut r = 2.0 * h * p;
    if ay > ax {
        r = FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 { -r } else { r }
}

/// [`fast_atan2`] in f32 (error ≲ 3e-7 rad), branch-free so that loops over it vectorise.
#[inline(always)]
fn fast_atan2_f32(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let mx = ax.max(ay);
    let z = if mx > 0.0 { ax.min(ay) / mx } else { 0.0 };
    let h = z / (1.0 + (1.0 + z * z).sqrt());
    let h2 = h * h;
    let p = 1.0 + h2 * (-1.0 / 3.0 + h2 * (1.0 / 5.0 + h2 * (-1.0 / 7.0 + h2 * (1.0 / 9.0 + h2 * (-1.0 / 11.0 + h2 * (1.0 / 13.0))))));
    let r = 2.0 * h * p;
    let r = if ay > ax { std::f32::consts::FRAC_PI_2 - r } else { r };
    let r = if x < 0.0 { std::f32::consts::PI - r } else { r };
    if y < 0.0 { -r } else { r }
}

/// Subtracts from each column (range ring) of the (n, bins) grid its median over the finite
/// rows (numpy's `nanmedian`: the mean of the two middle values for an even count).
#[inline(always)]
fn subtract_ring_median(comp: &mut [f32], n: usize, bins: usize, column: &mut Vec<f32>) {
    for g in 0..bins {
        column.clear();
        column.extend((0..n).filter_map(|a| comp.get(a * bins + g).copied()).filter(|v| v.is_finite()));
        let k = column.len();
        if k == 0 {
            continue;
        }
        let mid = k / 2;
        let (_, &mut upper, _) = column.select_nth_unstable_by(mid, f32::total_cmp);
        let med = if k % 2 == 1 {
            upper
        } else {
            let lower = column[..mid].iter().copied().fold(f32::NEG_INFINITY, f32::max);
            0.5 * (lower + upper)
        };
        for a in 0..n {
            if let Some(v) = comp.get_mut(a * bins + g) {
                *v -= med;
            }
        }
    }
}


/// The high-pass: the normalised Gaussian blur of an image's valid cells, subtracted
/// (see the module docs). Exact separable FIR up to σ = 8 cells, else on a decimated grid.
#[derive(Debug, Clone)]
struct Blur {
    width: usize,
    /// Decimation factor (1 = exact FIR on the full grid).
    k: usize,
    /// Normalised kernel taps (2r+1).
    taps: Vec<f32>,
    /// Coarse images (k > 1), the FIR scratch and its padded row.
    coarse_a: Vec<f32>,
    coarse_b: Vec<f32>,
    tmp_a: Vec<f32>,
    tmp_b: Vec<f32>,
    pad: Vec<f32>,
    /// Coarse rows upsampled along x (k > 1): (W/k, W) each.
    hup_a: Vec<f32>,
    hup_b: Vec<f32>,
    /// Bilinear upsampling table (k > 1): for fine index i, coarse (i0, i1, weight of i1).
    up: Vec<(u32, u32, f32)>,
    /// Row buffers of the decimation (k > 1): W each.
    row_s: Vec<f32>,
    row_c: Vec<f32>,
}

/// Above this σ (cells) the blur runs on a decimated grid.
const EXACT_SIGMA_MAX: f64 = 8.0;

/// The decimated blur's factor `k` is the largest divisor of the width with
/// `k ≤ σ / SIGMA_PER_FACTOR`: the coarse σ is then ≥ ≈2.3 coarse cells. Against the exact
/// normalised Gaussian, worst 0.06–0.09 dB, rms 0.01–0.02 dB at σ = 16–30 cells on a
/// speckled 20 dB background (σ/4, the factor before, gave 0.02–0.03 dB worst: k = 8 instead of
/// 4 at the pipeline's σ = 20 cells makes the coarse FIR 8× cheaper); tested.
const SIGMA_PER_FACTOR: f64 = 2.5;

impl Blur {
    fn new(width: usize, sigma_cells: f64) -> Result<Self> {
        if !(sigma_cells.is_finite() && sigma_cells > 0.0) {
            return Err(K2piError::out_of_range("highpass sigma (cells)", sigma_cells, "> 0"));
        }
        let mut k = 1;
        if sigma_cells > EXACT_SIGMA_MAX {
            let kmax = (sigma_cells / SIGMA_PER_FACTOR).floor() as usize;
            k = (1..=kmax.max(1)).rev().find(|d| width.is_multiple_of(*d)).unwrap_or(1);
        }
        // Variance the box (k²−1)/12 and the bilinear upsampling k²/6 add (fine cells²).
        let sigma_c = if k > 1 {
            let kk = (k * k) as f64;
            ((sigma_cells * sigma_cells - (kk - 1.0) / 12.0 - kk / 6.0).max(0.25) / kk).sqrt()
        } else {
            sigma_cells
        };
        let wc = width / k;
        let r = ((4.0 * sigma_c + 0.5) as usize).min(4 * wc).max(1);
        let mut taps: Vec<f32> = (0..=2 * r)
            .map(|t| {
                let x = t as f64 - r as f64;
                (-0.5 * x * x / (sigma_c * sigma_c)).exp() as f32
            })
            .collect();
        let sum: f32 = taps.iter().sum();
        taps.iter_mut().for_each(|t| *t /= sum);
        let cells_c = wc * wc;
        let dec = k > 1;
        // Coarse sample I sits at fine coordinate I·k + (k−1)/2; clamped at the border.
        let off = (k as f64 - 1.0) / 2.0;
        let up = if dec {
            (0..width)
                .map(|i| {
                    let u = ((i as f64 - off) / k as f64).clamp(0.0, (wc - 1) as f64);
                    let u0 = (u as usize).min(wc.saturating_sub(2));
                    let u1 = (u0 + 1).min(wc - 1);
                    (u0 as u32, u1 as u32, (u - u0 as f64) as f32)
                })
                .collect()
        } else {
            Vec::new()
        };
        Ok(Self {
            width,
            k,
            taps,
            coarse_a: vec![0.0; if dec { cells_c } else { 0 }],
            coarse_b: vec![0.0; if dec { cells_c } else { 0 }],
            tmp_a: vec![0.0; cells_c],
            tmp_b: vec![0.0; cells_c],
            pad: vec![0.0; wc + 2 * r],
            hup_a: vec![0.0; if dec { wc * width } else { 0 }],
            hup_b: vec![0.0; if dec { wc * width } else { 0 }],
            up,
            row_s: vec![0.0; if dec { width } else { 0 }],
            row_c: vec![0.0; if dec { width } else { 0 }],
        })
    }

    /// Output rows per band of the integration that feeds this blur: a multiple of the
    /// decimation factor, so that each band decimates its own rows ([`Blur::decimate_band`]).
    fn band_rows(&self) -> usize {
        self.k * (BAND_ROWS / self.k).max(1)
    }

    /// The decimation (k > 1) of the fine rows `i0..i0 + band.len() / W` (`i0` and the row
    /// count multiples of k) into the coarse images, while they are in cache; then
    /// [`Blur::highpass`] with `decimated = true` skips its own pass over the image.
    /// `ext`: per band row, the columns `lo..hi` outside which the row is empty (NaN).
    #[inline(always)]
    fn decimate_band(&mut self, i0: usize, band: &[f32], ext: &[(u32, u32)]) {
        let (w, k) = (self.width, self.k);
        if k == 1 {
            return;
        }
        let wc = w / k;
        for (q, rows) in band.chunks_exact(k * w).enumerate() {
            let ci = i0 / k + q;
            let (Some(s_row), Some(c_row)) = (self.coarse_a.get_mut(ci * wc..(ci + 1) * wc), self.coarse_b.get_mut(ci * wc..(ci + 1) * wc)) else { return };
            // The hull of the k rows' extents (an empty cell adds +0 to both sums).
            let (lo, hi) = ext.get(q * k..(q + 1) * k).unwrap_or(&[]).iter().fold((w, 0), |(a, b), &(lo, hi)| {
                if lo < hi { (a.min(lo as usize), b.max(hi as usize)) } else { (a, b) }
            });
            decimate_row(rows, w, k, (lo, hi), s_row, c_row, &mut self.row_s, &mut self.row_c);
        }
    }

    /// `img` (W², dB, NaN = empty) ← `max(img − blur(img·valid)/blur(valid), floor)` on the
    /// valid cells. `fa`, `fb`: W² scratch. `decimated`: the coarse images already hold the
    /// decimation of `img` ([`Blur::decimate_band`] over every row).
    /// `extents` (if given): per row, the columns `lo..hi` outside which `img` is empty.
    #[inline(always)]
    fn highpass(&mut self, img: &mut [f32], fa: &mut [f32], fb: &mut [f32], floor: f32, decimated: bool, extents: Option<&[(u32, u32)]>) {
        let (w, k) = (self.width, self.k);
        if k == 1 {
            for ((f, wt), &v) in fa.iter_mut().zip(fb.iter_mut()).zip(img.iter()) {
                let ok = !v.is_nan();
                *f = if ok { v } else { 0.0 };
                *wt = if ok { 1.0 } else { 0.0 };
            }
            fir2(fa, &mut self.tmp_a, w, &self.taps, &mut self.pad);
            fir2(fb, &mut self.tmp_b, w, &self.taps, &mut self.pad);
            for ((o, &bf), &bw) in img.iter_mut().zip(fa.iter()).zip(fb.iter()) {
                let bw = if bw > 1e-6 { bw } else { 1e-6 };
                let v = *o - bf / bw;
                let v = if v > floor { v } else { floor };
                *o = if o.is_nan() { *o } else { v };
            }
            return;
        }
        let wc = w / k;
        if !decimated {
            decimate_valid(img, w, k, &mut self.coarse_a, &mut self.coarse_b, &mut self.row_s, &mut self.row_c);
        }
        fir2(&mut self.coarse_a, &mut self.tmp_a, wc, &self.taps, &mut self.pad);
        fir2(&mut self.coarse_b, &mut self.tmp_b, wc, &self.taps, &mut self.pad);
        // Upsample along x once per coarse row, then along y per fine row, fused with the
        // subtraction.
        for (coarse, hup) in [(&self.coarse_a, &mut self.hup_a), (&self.coarse_b, &mut self.hup_b)] {
            for (c_row, h_row) in coarse.chunks_exact(wc).zip(hup.chunks_exact_mut(w)) {
                for (h, &(q0, q1, fx)) in h_row.iter_mut().zip(&self.up) {
                    let (a, b) = (c_row.get(q0 as usize).copied().unwrap_or(0.0), c_row.get(q1 as usize).copied().unwrap_or(0.0));
                    *h = a + fx * (b - a);
                }
            }
        }
        for (i, o_row) in img.chunks_exact_mut(w).enumerate() {
            let Some(&(r0, r1, fy)) = self.up.get(i) else { return };
            // Empty cells stay empty: only the row's extent.
            let (lo, hi) = match extents.and_then(|e| e.get(i)) {
                Some(&(lo, hi)) if lo < hi => ((lo as usize).min(w), (hi as usize).min(w)),
                Some(_) => continue,
                None => (0, w),
            };
            let Some(o_row) = o_row.get_mut(lo..hi) else { continue };
            let (r0, r1) = (r0 as usize * w, r1 as usize * w);
            let (Some(a0), Some(a1), Some(b0), Some(b1)) =
                (self.hup_a.get(r0 + lo..r0 + hi), self.hup_a.get(r1 + lo..r1 + hi), self.hup_b.get(r0 + lo..r0 + hi), self.hup_b.get(r1 + lo..r1 + hi))
            else {
                return;
            };
            for ((((o, &a0), &a1), &b0), &b1) in o_row.iter_mut().zip(a0).zip(a1).zip(b0).zip(b1) {
                let bf = a0 + fy * (a1 - a0);
                let bw = b0 + fy * (b1 - b0);
                let bw = if bw > 1e-6 { bw } else { 1e-6 };
                let v = *o - bf / bw;
                let v = if v > floor { v } else { floor };
                *o = if o.is_nan() { *o } else { v };
            }
        }
    }
}

/// k×k block means of the valid values (NaN = 0) and of the valid mask of the (w, w) image
/// into the (w/k, w/k) `sum` and `count`. The k fine rows of a block row are first summed
/// into the row buffers `rs`, `rc` (w each; contiguous adds, vectorised), then each row
/// buffer is summed in blocks of k (a k-th of the cells).
#[inline(always)]
fn decimate_valid(img: &[f32], w: usize, k: usize, sum: &mut [f32], count: &mut [f32], rs: &mut [f32], rc: &mut [f32]) {
    let wc = w / k;
    for (ci, (s_row, c_row)) in sum.chunks_exact_mut(wc).zip(count.chunks_exact_mut(wc)).enumerate().take(wc) {
        let Some(rows) = img.get(ci * k * w..(ci + 1) * k * w) else { return };
        decimate_row(rows, w, k, (0, w), s_row, c_row, rs, rc);
    }
}

/// One coarse row of [`decimate_valid`] from its `k` fine rows `rows` (k·w values), whose
/// cells outside the columns `ext` (`lo..hi`) are empty: they would add +0 to sums that
/// start at +0 (never −0), so they are skipped.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn decimate_row(rows: &[f32], w: usize, k: usize, ext: (usize, usize), s_row: &mut [f32], c_row: &mut [f32], rs: &mut [f32], rc: &mut [f32]) {
    let wc = w / k;
    let inv = 1.0 / (k * k) as f32;
    let (Some(rs), Some(rc)) = (rs.get_mut(..wc * k), rc.get_mut(..wc * k)) else { return };
    rs.fill(0.0);
    rc.fill(0.0);
    let (lo, hi) = (ext.0.min(wc * k), ext.1.min(wc * k));
    let (lo, hi) = if lo < hi { (lo, hi) } else { (0, 0) };
    let (Some(rs_in), Some(rc_in)) = (rs.get_mut(lo..hi), rc.get_mut(lo..hi)) else { return };
    for r in 0..k {
        let Some(row) = rows.get(r * w + lo..r * w + hi) else { return };
        for ((s, c), &v) in rs_in.iter_mut().zip(rc_in.iter_mut()).zip(row) {
            let ok = !v.is_nan();
            *s += if ok { v } else { 0.0 };
            *c += if ok { 1.0 } else { 0.0 };
        }
    }
    for ((s, c), (bs, bc)) in s_row.iter_mut().zip(c_row.iter_mut()).zip(rs.chunks_exact(k).zip(rc.chunks_exact(k))) {
        *s = bs.iter().sum::<f32>() * inv;
        *c = bc.iter().sum::<f32>() * inv;
    }
}

/// Mirror index (scipy `reflect`: … 1 0 | 0 1 … n−1 | n−1 n−2 …).
#[inline(always)]
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let p = 2 * n;
    let m = i.rem_euclid(p);
    (if m < n { m } else { p - 1 - m }) as usize
}

/// Columns per register block of [`fir2`]: 4 SSE vectors of accumulators.
const FIR_BLOCK: usize = 16;

/// Separable FIR of the (w, w) image `img` in place (`tmp`: w² scratch, `pad`: ≥ w + 2r).
/// Per output cell `c0·v + Σ_d c_d·(v₋d + v₊d)`, d = 1..r in order (the kernel is symmetric),
/// mirror-reflected at the border. Blocks of [`FIR_BLOCK`] output cells keep their sums in
/// registers over all taps (two loads per tap instead of a load and a store of the sums
/// too); the same operations in the same order per cell as one pass per tap, so the same
/// values bit for bit (tested against [`fir2_reference`]).
#[inline(always)]
fn fir2(img: &mut [f32], tmp: &mut [f32], w: usize, taps: &[f32], pad: &mut [f32]) {
    let r = taps.len() / 2;
    let c0 = taps.get(r).copied().unwrap_or(1.0);
    let (Some(coef), Some(img_all), Some(tmp_all)) = (taps.get(r + 1..), img.get(..w * w), tmp.get_mut(..w * w)) else { return };
    let nb = w / FIR_BLOCK;
    // Vertical: tmp row i from the rows reflect(i ± d).
    for (i, out) in tmp_all.chunks_exact_mut(w).enumerate() {
        let Some(mid) = img_all.get(i * w..(i + 1) * w) else { return };
        let row_at = |d: usize| fir_rows_at(i, d, w);
        for b in 0..nb {
            let j = b * FIR_BLOCK;
            let Some(v) = block(mid, j) else { return };
            let mut acc = [0.0f32; FIR_BLOCK];
            for l in 0..FIR_BLOCK {
                acc[l] = c0 * v[l];
            }
            for (d, &c) in (1..=r).zip(coef) {
                let (u, n) = row_at(d);
                let (Some(a), Some(z)) = (block(img_all, u + j), block(img_all, n + j)) else { return };
                for l in 0..FIR_BLOCK {
                    acc[l] += c * (a[l] + z[l]);
                }
            }
            if let Some(o) = out.get_mut(j..j + FIR_BLOCK) {
                o.copy_from_slice(&acc);
            }
        }
        // The columns past the last whole block, one pass per tap.
        let j0 = nb * FIR_BLOCK;
        let (Some(o), Some(m)) = (out.get_mut(j0..), mid.get(j0..)) else { return };
        for (o, &v) in o.iter_mut().zip(m) {
            *o = c0 * v;
        }
        for (d, &c) in (1..=r).zip(coef) {
            let (u, n) = row_at(d);
            let (Some(ru), Some(rd)) = (img_all.get(u + j0..u + w), img_all.get(n + j0..n + w)) else { return };
            for ((o, &a), &b) in o.iter_mut().zip(ru).zip(rd) {
                *o += c * (a + b);
            }
        }
    }
    // Horizontal, each row through a reflected, padded copy (only the 2r edge cells need
    // the reflection).
    let Some(pad) = pad.get_mut(..w + 2 * r) else { return };
    for (row, out) in tmp_all.chunks_exact(w).zip(img.chunks_exact_mut(w)) {
        pad[r..r + w].copy_from_slice(row);
        for p in (0..r).chain(r + w..w + 2 * r) {
            pad[p] = row[reflect(p as isize - r as isize, w)];
        }
        let pad: &[f32] = pad;
        for b in 0..nb {
            let j = b * FIR_BLOCK;
            let Some(v) = block(pad, r + j) else { return };
            let mut acc = [0.0f32; FIR_BLOCK];
            for l in 0..FIR_BLOCK {
                acc[l] = c0 * v[l];
            }
            for (d, &c) in (1..=r).zip(coef) {
                let (Some(a), Some(z)) = (block(pad, r + j - d), block(pad, r + j + d)) else { return };
                for l in 0..FIR_BLOCK {
                    acc[l] += c * (a[l] + z[l]);
                }
            }
            if let Some(o) = out.get_mut(j..j + FIR_BLOCK) {
                o.copy_from_slice(&acc);
            }
        }
        let j0 = nb * FIR_BLOCK;
        let (Some(o), Some(m)) = (out.get_mut(j0..), pad.get(r + j0..r + w)) else { return };
        for (o, &v) in o.iter_mut().zip(m) {
            *o = c0 * v;
        }
        for (d, &c) in (1..=r).zip(coef) {
            for ((o, &a), &b) in o.iter_mut().zip(&pad[r + j0 - d..r - d + w]).zip(&pad[r + j0 + d..r + d + w]) {
                *o += c * (a + b);
            }
        }
    }
}

/// The offsets of the rows `i − d` and `i + d` (mirror-reflected) of a (w, w) image: the
/// vertical taps of [`fir2`] (a function, so that it is inlined for certain: as a closure it
/// stayed out of line, a call per tap and block).
#[inline(always)]
fn fir_rows_at(i: usize, d: usize, w: usize) -> (usize, usize) {
    let up = if d <= i { i - d } else { reflect(i as isize - d as isize, w) };
    let dn = if i + d < w { i + d } else { reflect((i + d) as isize, w) };
    (up * w, dn * w)
}

/// The [`FIR_BLOCK`] values of `v` from `j` (None past the end).
#[inline(always)]
fn block(v: &[f32], j: usize) -> Option<&[f32; FIR_BLOCK]> {
    v.get(j..j + FIR_BLOCK).and_then(|s| s.try_into().ok())
}

/// The per-tap passes form of [`fir2`] (its reference: the same sums in the same order).
#[cfg(test)]
fn fir2_reference(img: &mut [f32], tmp: &mut [f32], w: usize, taps: &[f32], pad: &mut [f32]) {
    let r = taps.len() / 2;
    let c0 = taps.get(r).copied().unwrap_or(1.0);
    // Vertical: tmp row i = Σ_t taps[t]·img row reflect(i + t − r); the kernel is symmetric,
    // so each pair of rows at ±d shares one multiply.
    for i in 0..w {
        let (Some(out), Some(mid)) = (tmp.get_mut(i * w..(i + 1) * w), img.get(i * w..(i + 1) * w)) else { return };
        for (o, &v) in out.iter_mut().zip(mid) {
            *o = c0 * v;
        }
        for d in 1..=r {
            let c = taps[r + d];
            let (up, dn) = (reflect(i as isize - d as isize, w), reflect(i as isize + d as isize, w));
            let (Some(ru), Some(rd)) = (img.get(up * w..(up + 1) * w), img.get(dn * w..(dn + 1) * w)) else { return };
            for ((o, &a), &b) in out.iter_mut().zip(ru).zip(rd) {
                *o += c * (a + b);
            }
        }
    }
    // Horizontal, each row through a reflected, padded copy (only the 2r edge cells need
    // the reflection).
    let Some(pad) = pad.get_mut(..w + 2 * r) else { return };
    for i in 0..w {
        let (Some(row), Some(out)) = (tmp.get(i * w..(i + 1) * w), img.get_mut(i * w..(i + 1) * w)) else { return };
        pad[r..r + w].copy_from_slice(row);
        for p in (0..r).chain(r + w..w + 2 * r) {
            pad[p] = row[reflect(p as isize - r as isize, w)];
        }
        for (o, &v) in out.iter_mut().zip(&pad[r..r + w]) {
            *o = c0 * v;
        }
        for d in 1..=r {
            let c = taps[r + d];
            for ((o, &a), &b) in out.iter_mut().zip(&pad[r - d..r - d + w]).zip(&pad[r + d..r + d + w]) {
                *o += c * (a + b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn fast_atan2_matches_libm() {
        let mut rng = Rng::new(11);
        for _ in 0..200_000 {
            let x = rng.normal() * 10f64.powf(rng.uniform() * 6.0 - 3.0);
            let y = rng.normal() * 10f64.powf(rng.uniform() * 6.0 - 3.0);
            assert!((fast_atan2(y, x) - y.atan2(x)).abs() < 5e-8, "{y} {x}");
        }
        for (y, x) in [(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0), (1.0, 1.0), (-1.0, -1.0), (0.0, 0.0)] {
            assert!((fast_atan2(y, x) - f64::atan2(y, x)).abs() < 5e-8, "{y} {x}");
            assert!((fast_atan2_f32(y as f32, x as f32) as f64 - f64::atan2(y, x)).abs() < 5e-7, "{y} {x}");
        }
        for _ in 0..200_000 {
            let (x, y) = ((rng.normal() * 50.0) as f32, (rng.normal() * 50.0) as f32);
            let want = (y as f64).atan2(x as f64);
            assert!((fast_atan2_f32(y, x) as f64 - want).abs() < 5e-7, "{y} {x}");
        }
    }

    #[test]
    fn row_times_interpolate_missing_rows() {
        let n = 8;
        let step = TAU / n as f64;
        // Rows 1, 2, 5, 6 measured (row 5 at −3 steps ≡ 5).
        let t = [1.0, 2.0, 5.0, 6.0];
        let az = [step, 2.0 * step, -3.0 * step, 6.0 * step + 0.3 * step];
        let mut out = vec![0.0; n];
        let mid = row_times(&t, &az, &mut out).unwrap();
        assert_eq!(mid, 3.5);
        let want = [1.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 6.0];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-12, "{out:?}");
        }
        assert!(row_times(&[], &[], &mut out).is_err());
        assert!(row_times(&[1.0], &[0.0, 1.0], &mut out).is_err());
        assert!(row_times(&[f64::NAN], &[0.0], &mut out).is_err());
    }

    /// Naive reference of `warp_rigid`: every pixel by the explicit pose algebra.
    #[test]
    fn warp_matches_pose_algebra() {
        let w = 48;
        let cell = 0.5;
        let mut rng = Rng::new(3);
        let src: Vec<f32> = (0..w * w).map(|_| rng.uniform() as f32 + 0.1).collect();
        let b_from_a = Pose2::new(1.3, -2.2, 0.21);
        let mut out = vec![0.0; w * w];
        warp_rigid(&src, w, cell, b_from_a, &mut out).unwrap();
        let c = (w as f64 - 1.0) / 2.0;
        let a_from_b = b_from_a.inverse();
        for i in 0..w {
            for j in 0..w {
                // Cell (i, j) of B in metres, into A, back to (col, row).
                let (xb, yb) = ((j as f64 - c) * cell, (c - i as f64) * cell);
                let (xa, ya) = a_from_b.transform_point(xb, yb);
                let (col, row) = (xa / cell + c, c - ya / cell);
                let mut want = 0.0f64;
                let (c0, r0) = (col.floor(), row.floor());
                for (dr, dc) in [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0)] {
                    let (rr, cc) = (r0 + dr, c0 + dc);
                    if rr >= 0.0 && cc >= 0.0 && rr < w as f64 && cc < w as f64 {
                        let wgt = (1.0 - (row - rr).abs()) * (1.0 - (col - cc).abs());
                        want += wgt * src[rr as usize * w + cc as usize] as f64;
                    }
                }
                let got = out[i * w + j] as f64;
                assert!((got - want).abs() < 1e-4, "{i},{j}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn fused_accumulate_equals_warp_of_values_and_masks() {
        let w = 64;
        let mut rng = Rng::new(5);
        let src: Vec<f32> = (0..w * w).map(|_| if rng.uniform() < 0.2 { 0.0 } else { rng.uniform() as f32 + 0.01 }).collect();
        let mask: Vec<f32> = src.iter().map(|&v| if v > 0.0 { 1.0 } else { 0.0 }).collect();
        // Per-cell gathers (0.4, −2.9, π/2 rad) and the contiguous runs of small rotations
        // (|φ| < 20°: 0, 1e-9, ±0.01, −0.2, 0.33, −0.34 rad; translations by fractions of a cell).
        let poses = [
            Pose2::new(3.1, -1.7, 0.4),
            Pose2::new(0.0, 0.0, 0.0),
            Pose2::new(-20.0, 5.0, -2.9),
            Pose2::new(0.2, 0.1, std::f64::consts::FRAC_PI_2),
            Pose2::new(0.37, -0.61, 0.0),
            Pose2::new(0.1, 0.05, 1e-9),
            Pose2::new(1.3, -2.2, 0.01),
            Pose2::new(-0.45, 0.77, -0.01),
            Pose2::new(-4.45, 2.77, -0.2),
            Pose2::new(5.0, 3.0, 0.33),
            Pose2::new(2.0, 0.0, -0.34),
        ];
        for pose in poses {
            let m = AffineMap::new(w, 0.7, &pose);
            let mut acc = vec![0.0; w * w];
            let mut cnt = vec![0.0; w * w];
            warp_accumulate(&src, w, &m, &mut acc, &mut cnt);
            let mut a = vec![0.0; w * w];
            let mut c = vec![0.0; w * w];
            warp_rigid(&src, w, 0.7, pose, &mut a).unwrap();
            warp_rigid(&mask, w, 0.7, pose, &mut c).unwrap();
            for k in 0..w * w {
                assert!((acc[k] - a[k]).abs() < 1e-5 && (cnt[k] - c[k]).abs() < 1e-5, "{pose:?} cell {k}: {} {} vs {} {}", acc[k], cnt[k], a[k], c[k]);
            }
        }
    }

    /// The Gaussian of σ truncated at 4σ: (radius, taps for −r..=r, their sum).
    fn gaussian_taps(sigma: f64) -> (isize, Vec<f64>, f64) {
        let r = (4.0 * sigma + 0.5) as isize;
        let g: Vec<f64> = (-r..=r).map(|x| (-0.5 * (x * x) as f64 / (sigma * sigma)).exp()).collect();
        let s = g.iter().sum();
        (r, g, s)
    }

    /// Naive f64 2-D Gaussian with mirror border, truncated at 4σ.
    fn naive_blur(img: &[f32], w: usize, sigma: f64) -> Vec<f64> {
        let (r, g, s) = gaussian_taps(sigma);
        let mut out = vec![0.0; w * w];
        for i in 0..w {
            for j in 0..w {
                let mut acc = 0.0;
                for (di, gi) in (-r..=r).zip(&g) {
                    for (dj, gj) in (-r..=r).zip(&g) {
                        let (ii, jj) = (reflect(i as isize + di, w), reflect(j as isize + dj, w));
                        acc += gi * gj * img[ii * w + jj] as f64;
                    }
                }
                out[i * w + j] = acc / (s * s);
            }
        }
        out
    }

    /// [`naive_blur`] as two 1-D passes (the same Gaussian, f64; fast enough for 512²).
    fn separable_blur(img: &[f32], w: usize, sigma: f64) -> Vec<f64> {
        let (r, g, s) = gaussian_taps(sigma);
        let mut tmp = vec![0.0; w * w];
        for i in 0..w {
            for j in 0..w {
                let a: f64 = (-r..=r).zip(&g).map(|(d, gi)| gi * img[reflect(i as isize + d, w) * w + j] as f64).sum();
                tmp[i * w + j] = a / s;
            }
        }
        let mut out = vec![0.0; w * w];
        for i in 0..w {
            for j in 0..w {
                let a: f64 = (-r..=r).zip(&g).map(|(d, gj)| gj * tmp[i * w + reflect(j as isize + d, w)]).sum();
                out[i * w + j] = a / s;
            }
        }
        out
    }

    /// The decimated high-pass at the pipeline's ratio (σ = 20 cells, 4 m at 0.2 m; k = 8) and
    /// around it, on a radar-like disc (empty centre and corners) of speckle (5 dB) with sparse
    /// 30 dB targets over a 20 dB background swing, against the exact normalised Gaussian
    /// (f64, separable, mirror border, 4σ): worst error ≤ 0.1 dB, rms ≤ 0.025 dB (seen: σ 20:
    /// 0.058 / 0.0125, σ 16 (k = 4): 0.034 / 0.008, σ 30 (k = 8): 0.033 / 0.007).
    #[test]
    fn highpass_decimated_at_the_pipeline_ratio_against_exact() {
        let w = 512;
        let mut rng = Rng::new(9);
        let c = (w as f64 - 1.0) / 2.0;
        let img: Vec<f32> = (0..w * w)
            .map(|k| {
                let (i, j) = ((k / w) as f64, (k % w) as f64);
                let rr = (i - c).hypot(j - c);
                if rr > 0.48 * w as f64 || rr < 20.0 {
                    f32::NAN
                } else {
                    let target = if rng.uniform() < 0.01 { 30.0 } else { 0.0 };
                    (20.0 + 10.0 * ((i - 30.0).hypot(j - 20.0) / 45.0).cos() + 5.0 * rng.normal() + target) as f32
                }
            })
            .collect();
        let filled: Vec<f32> = img.iter().map(|v| if v.is_nan() { 0.0 } else { *v }).collect();
        let wts: Vec<f32> = img.iter().map(|v| if v.is_nan() { 0.0 } else { 1.0 }).collect();
        for (sigma, k_want) in [(20.0, 8), (16.0, 4), (30.0, 8)] {
            let (bf, bw) = (separable_blur(&filled, w, sigma), separable_blur(&wts, w, sigma));
            let mut blur = Blur::new(w, sigma).unwrap();
            assert_eq!(blur.k, k_want, "σ {sigma}");
            let mut got = img.clone();
            let (mut fa, mut fb) = (vec![0.0; w * w], vec![0.0; w * w]);
            blur.highpass(&mut got, &mut fa, &mut fb, -1e9, false, None);
            let (mut worst, mut sum2, mut n) = (0.0f64, 0.0f64, 0.0f64);
            for k in 0..w * w {
                if img[k].is_nan() {
                    assert!(got[k].is_nan());
                    continue;
                }
                let e = (got[k] as f64 - (img[k] as f64 - bf[k] / bw[k].max(1e-6))).abs();
                worst = worst.max(e);
                sum2 += e * e;
                n += 1.0;
            }
            let rms = (sum2 / n).sqrt();
            eprintln!("σ {sigma} k {}: worst {worst:.4} dB, rms {rms:.4} dB", blur.k);
            assert!(worst <= 0.1 && rms <= 0.025, "σ {sigma}: worst {worst} dB, rms {rms} dB");
        }
    }

    #[test]
    fn highpass_exact_and_decimated_against_naive() {
        let w = 64;
        let mut rng = Rng::new(9);
        // A smooth background plus speckle-like noise, like the dB images, with an empty
        // corner (NaN) as outside a radar disc.
        let img: Vec<f32> = (0..w * w)
            .map(|k| {
                let (i, j) = ((k / w) as f64, (k % w) as f64);
                if i + j < 20.0 {
                    f32::NAN
                } else {
                    (20.0 + 10.0 * ((i - 30.0).hypot(j - 20.0) / 15.0).cos() + 5.0 * rng.normal()) as f32
                }
            })
            .collect();
        let filled: Vec<f32> = img.iter().map(|v| if v.is_nan() { 0.0 } else { *v }).collect();
        let wts: Vec<f32> = img.iter().map(|v| if v.is_nan() { 0.0 } else { 1.0 }).collect();
        for (sigma, tol_db) in [(2.5, 1e-4), (6.0, 1e-4), (9.0, 0.1), (12.0, 0.1)] {
            let (bf, bw) = (naive_blur(&filled, w, sigma), naive_blur(&wts, w, sigma));
            let mut blur = Blur::new(w, sigma).unwrap();
            assert_eq!(blur.k > 1, sigma > EXACT_SIGMA_MAX);
            let mut got = img.clone();
            let (mut fa, mut fb) = (vec![0.0; w * w], vec![0.0; w * w]);
            blur.highpass(&mut got, &mut fa, &mut fb, -1e9, false, None);
            let mut worst = 0.0f64;
            for k in 0..w * w {
                if img[k].is_nan() {
                    assert!(got[k].is_nan());
                    continue;
                }
                let want = img[k] as f64 - bf[k] / bw[k].max(1e-6);
                worst = worst.max((got[k] as f64 - want).abs());
            }
            // The blurred background spans ≈20 dB: 0.1 dB is 0.5 % of it (seen: 0.027 at σ 9,
            // k = 2; 0.064 at σ 12, k = 4 on this 16² coarse grid).
            assert!(worst <= tol_db, "σ={sigma}: worst error {worst} dB");
            let mut floored = img.clone();
            blur.highpass(&mut floored, &mut fa, &mut fb, 0.0, false, None);
            assert!(floored.iter().all(|v| v.is_nan() || *v >= 0.0));
        }
    }

    pub(super) fn stage_for_tests(width: usize, cell: f64) -> (ImageStage, Vec<f64>) {
        let r: Vec<f64> = (0..200).map(|g| 3.0 + g as f64 * 0.25).collect();
        let mut cfg = ImageStageConfig::new(360);
        cfg.width = width;
        cfg.cell_m = cell;
        cfg.gate_min_m = 3.0;
        cfg.highpass_sigma_m = 0.0;
        (ImageStage::new(&r, cfg).unwrap(), r)
    }

    /// Polar power (rows × range bins of `r`, 0.25 m apart) of one point target at world
    /// `target` seen from each row's pose: a 40 dB Gaussian blob one row and one bin wide,
    /// row `a` looking along `a·2π/rows`.
    fn point_target_power(rows: &[Pose2], r: &[f64], target: (f64, f64)) -> Vec<f32> {
        let step = TAU / rows.len() as f64;
        let mut power = vec![0.0f32; rows.len() * r.len()];
        for (a, pose) in rows.iter().enumerate() {
            let (qx, qy) = pose.inverse().transform_point(target.0, target.1);
            let (rng_m, az) = (qx.hypot(qy), qy.atan2(qx).rem_euclid(TAU));
            let da = wrap_angle_f(az - a as f64 * step).abs() / step;
            for (g, &rg) in r.iter().enumerate() {
                let dg = (rg - rng_m).abs() / 0.25;
                power[a * r.len() + g] = (40.0 * (-(da * da + dg * dg) / 2.0).exp()) as f32;
            }
        }
        power
    }

    /// A point target seen by a moving radar lands where it is, in the mid-time radar frame.
    #[test]
    fn motion_compensation_places_a_point_target() {
        let (mut stage, r) = stage_for_tests(128, 0.5);
        let n = 360;
        let step = TAU / n as f64;
        // The radar drives +x at 4 m/s over 1 s; yaw turns 0.1 rad; rows in time order.
        let pose = |a: usize| Pose2::new(-2.0 + 4.0 * a as f64 / n as f64, 0.0, -0.05 + 0.1 * a as f64 / n as f64);
        let target = (12.0, 18.0); // world
        let rows: Vec<Pose2> = (0..n).map(pose).collect();
        let power = point_target_power(&rows, &r, target);
        let az: Vec<f64> = (0..n).map(|a| a as f64 * step).collect();
        let mid = Pose2::new(0.0, 0.0, 0.0);
        let mut img = ScanImage::new(128);
        stage.scan_image_into(&az, &power, mid, &rows, &mut img).unwrap();
        let peak = (0..128 * 128).max_by(|&a, &b| img.linear[a].total_cmp(&img.linear[b])).unwrap();
        let (i, j) = (peak / 128, peak % 128);
        let x = (j as f64 - 63.5) * 0.5;
        let y = (63.5 - i as f64) * 0.5;
        assert!((x - target.0).abs() <= 0.6 && (y - target.1).abs() <= 0.6, "peak at ({x}, {y})");
        // Without compensation the target smears/moves: the rows near 56° (where it is
        // seen) were taken ≈0.16 s before mid time at x ≈ −0.6 m and yaw −0.034.
        let mut stage2 = ImageStage::new(&r, ImageStageConfig { motion_compensation: false, ..*stage.config() }).unwrap();
        let mut img2 = ScanImage::new(128);
        stage2.scan_image_into(&az, &power, mid, &rows, &mut img2).unwrap();
        let peak2 = (0..128 * 128).max_by(|&a, &b| img2.linear[a].total_cmp(&img2.linear[b])).unwrap();
        assert_ne!(peak, peak2);
    }

    /// Power-weighted centroid (image x, y in m) of the cells within 3 dB of the peak.
    fn peak_centroid(img: &ScanImage, w: usize, cell: f64) -> (f64, f64) {
        let peak = img.linear.iter().cloned().fold(0.0f32, f32::max);
        let c = (w as f64 - 1.0) / 2.0;
        let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
        for (idx, &v) in img.linear.iter().enumerate() {
            if v >= 0.5 * peak {
                let (i, j) = (idx / w, idx % w);
                sx += v as f64 * (j as f64 - c) * cell;
                sy += v as f64 * (c - i as f64) * cell;
                sw += v as f64;
            }
        }
        (sx / sw, sy / sw)
    }

    /// In a fast turn the row that looks along a world direction is not the row of that
    /// direction minus the *mid* yaw: at ω rad per revolution it is ω/2π of the way to the
    /// next one per row of time from mid. A target seen a quarter revolution after mid
    /// (turning 1 rad per revolution) lands where it is, both north-up and in the radar frame;
    /// looked up with the pose of the row of `θ − yaw_mid` it would sit ≈ 1 m off.
    #[test]
    fn turning_radar_places_a_late_target() {
        let (w, cell) = (400, 0.1);
        let (stage, r) = stage_for_tests(w, cell);
        let n = 360;
        let step = TAU / n as f64;
        let omega = 1.0; // rad per revolution
        for north_up in [true, false] {
            let mut stage = ImageStage::new(&r, ImageStageConfig { north_up, ..*stage.config() }).unwrap();
            for yaw0 in [0.3f64, -2.0] {
                // Rows in time order, slow drive (0.2 m per revolution) so the parallax is small.
                let pose = |a: usize| {
                    let u = a as f64 / n as f64 - 0.5;
                    Pose2::new(0.2 * u, 0.0, yaw0 + omega * u)
                };
                let rows: Vec<Pose2> = (0..n).map(pose).collect();
                let mid = pose(n / 2);
                // Seen by row 3n/4 (a quarter revolution after mid) along its encoder angle, 17 m away.
                let seen_by = pose(3 * n / 4);
                let look = (3 * n / 4) as f64 * step;
                let target = seen_by.transform_point(17.0 * look.cos(), 17.0 * look.sin());
                let power = point_target_power(&rows, &r, target);
                let az: Vec<f64> = (0..n).map(|a| a as f64 * step).collect();
                let mut img = ScanImage::new(w);
                stage.scan_image_into(&az, &power, mid, &rows, &mut img).unwrap();
                let (x, y) = peak_centroid(&img, w, cell);
                let want = img.world_from_image().inverse().transform_point(target.0, target.1);
                let err = (x - want.0).hypot(y - want.1);
                assert!(err <= 0.12, "north_up {north_up}, yaw0 {yaw0}: centroid ({x:.3}, {y:.3}), target ({:.3}, {:.3}), {err:.3} m off", want.0, want.1);
            }
        }
    }

    /// The image is north-up at the radar's mid position whatever the radar's yaw: a target
    /// lands at its world offset from the mid position, and with the rows' poses turning
    /// through the revolution the motion compensation still places it.
    #[test]
    fn scan_image_is_north_up_at_the_mid_position() {
        let (stage, r) = stage_for_tests(128, 0.5);
        let mut stage = ImageStage::new(&r, ImageStageConfig { north_up: true, ..*stage.config() }).unwrap();
        let n = 360;
        let step = TAU / n as f64;
        for yaw0 in [1.0f64, -2.4, 3.0] {
            let pose = |a: usize| Pose2::new(5.0 + 3.0 * a as f64 / n as f64, -7.0, yaw0 + 0.1 * a as f64 / n as f64);
            let target = (5.0 + 1.5 - 9.0, -7.0 + 14.0); // world
            let rows: Vec<Pose2> = (0..n).map(pose).collect();
            let power = point_target_power(&rows, &r, target);
            let az: Vec<f64> = (0..n).map(|a| a as f64 * step).collect();
            let mid = Pose2::new(6.5, -7.0, yaw0 + 0.05);
            let mut img = ScanImage::new(128);
            stage.scan_image_into(&az, &power, mid, &rows, &mut img).unwrap();
            let f = img.world_from_image();
            assert!((f.x_m - 6.5).abs() < 1e-12 && (f.y_m + 7.0).abs() < 1e-12 && f.yaw_rad.abs() < 1e-12, "{f:?}");
            assert_eq!(img.world_from_radar(), mid);
            let peak = (0..128 * 128).max_by(|&a, &b| img.linear[a].total_cmp(&img.linear[b])).unwrap();
            let (i, j) = (peak / 128, peak % 128);
            let (x, y) = ((j as f64 - 63.5) * 0.5, (63.5 - i as f64) * 0.5);
            assert!((x - (target.0 - 6.5)).abs() <= 0.6 && (y - (target.1 + 7.0)).abs() <= 0.6, "yaw {yaw0}: peak at ({x}, {y})");
            // A moved image keeps its attachment to the radar: turned by the yaw change.
            let m = img.moved(Pose2::new(0.0, 0.0, mid.yaw_rad + 0.2));
            assert!((m.world_from_image().yaw_rad - 0.2).abs() < 1e-12);
        }
    }

    /// Skipping the output cells whose taps miss the source rows' data spans (run path) or
    /// the data disc (gather path) changes nothing: the same integrated image as with every
    /// column taken.
    #[test]
    fn data_spans_skip_only_empty_cells() {
        for north_up in [true, false] {
        let (stage, r) = stage_for_tests(160, 0.6);
        let mut stage = ImageStage::new(&r, ImageStageConfig { north_up, ..*stage.config() }).unwrap();
        let n = 360;
        let mut rng = Rng::new(4);
        let az: Vec<f64> = (0..n).map(|a| a as f64 * TAU / n as f64).collect();
        let mut scans = Vec::new();
        for k in 0..3 {
            let power: Vec<f32> = (0..n * r.len()).map(|_| (10.0 + 5.0 * rng.uniform()) as f32).collect();
            let pose = Pose2::new(4.0 * k as f64, 1.5 * k as f64, 0.3 * k as f64);
            let mut s = ScanImage::new(160);
            stage.scan_image_into(&az, &power, pose, &vec![pose; n], &mut s).unwrap();
            assert!(s.spans.iter().any(|&(a, b)| a > 0 && b < 160 && a < b));
            scans.push(s.moved(Pose2::new(pose.x_m, pose.y_m, pose.yaw_rad + 0.004 * k as f64)));
        }
        let full: Vec<ScanImage> = scans.iter().map(|s| ScanImage { spans: vec![(0, 160); 160], reach_px: f64::INFINITY, ..s.clone() }).collect();
        // Runs (small rotations) and the per-cell gathers (0.9, −2.5 rad) with the disc limit.
        for image_from_world in [Pose2::new(-3.3, -1.2, 0.0), Pose2::new(-3.3, -1.2, 0.05), Pose2::new(-3.3, -1.2, 0.9), Pose2::new(8.0, 2.0, -2.5)] {
            let mut a = vec![0.0; 160 * 160];
            let mut b = vec![0.0; 160 * 160];
            let fa = stage.integrate_into(&[&scans[0], &scans[1], &scans[2]], image_from_world, &mut a).unwrap();
            let fb = stage.integrate_into(&[&full[0], &full[1], &full[2]], image_from_world, &mut b).unwrap();
            assert_eq!(fa, fb);
            for (x, y) in a.iter().zip(&b) {
                assert!(x.is_nan() == y.is_nan() && (x.is_nan() || (x - y).abs() < 1e-4), "{x} vs {y}");
            }
        }
    }
    }

    /// What one cell of an integration is, checked against the naive f64 sums.
    pub(super) enum NaiveCell {
        /// The naive mask sum is within 1e-4 of the 0.5 validity threshold: either answer is right.
        Threshold,
        /// A valid cell: the mean's error in dB against the naive mean.
        Valid(f64),
        /// An empty cell (checked: the mean is NaN).
        Empty,
    }

    /// Checks cell `k` of an integration (power sum, mask sum, mean dB) against the naive sums
    /// `ns`, `nc` of [`naive_sums`]: the sums within 1e-5 relative (plus 1e-5 absolute) and,
    /// away from the validity threshold, the mean within 5e-4 dB of the naive mean or the cell
    /// empty where the naive mask sum is ≤ 0.5. `what` names the case in the messages.
    pub(super) fn check_cell_against_naive(what: &str, k: usize, sum: f64, mask: f64, db: f32, ns: f64, nc: f64) -> NaiveCell {
        assert!((sum - ns).abs() <= 1e-5 * (ns + 1.0), "{what} cell {k}: power sum {sum} vs {ns}");
        assert!((mask - nc).abs() <= 1e-5 * (nc + 1.0), "{what} cell {k}: mask sum {mask} vs {nc}");
        if (nc - 0.5).abs() < 1e-4 {
            return NaiveCell::Threshold;
        }
        if nc > 0.5 {
            let truth = 10.0 * (ns.max(1e-30) / nc).log10();
            let err = (db as f64 - truth).abs();
            assert!(err < 5e-4, "{what} cell {k}: {db} vs {truth} dB (naive)");
            NaiveCell::Valid(err)
        } else {
            assert!(db.is_nan(), "{what} cell {k}: {db} where the naive mask sum is {nc}");
            NaiveCell::Empty
        }
    }

    /// Naive reference of the integration's sums: every output cell of every scan by the
    /// explicit pose algebra in f64 (cell centre in B → A → (col, row)), the four bilinear
    /// taps with 0 outside the image, the valid mask `p > 0` blended alike.
    pub(super) fn naive_sums(scans: &[&ScanImage], w: usize, cell: f64, image_from_world: Pose2) -> (Vec<f64>, Vec<f64>) {
        let c = (w as f64 - 1.0) / 2.0;
        let mut sum = vec![0.0f64; w * w];
        let mut cnt = vec![0.0f64; w * w];
        for s in scans {
            let a_from_b = image_from_world.compose(&s.world_from_image()).inverse();
            for i in 0..w {
                for j in 0..w {
                    let (xb, yb) = ((j as f64 - c) * cell, (c - i as f64) * cell);
                    let (xa, ya) = a_from_b.transform_point(xb, yb);
                    let (col, row) = (xa / cell + c, c - ya / cell);
                    let (c0, r0) = (col.floor(), row.floor());
                    for (dr, dc) in [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0)] {
                        let (rr, cc) = (r0 + dr, c0 + dc);
                        if rr >= 0.0 && cc >= 0.0 && rr < w as f64 && cc < w as f64 {
                            let wgt = (1.0 - (row - rr).abs()) * (1.0 - (col - cc).abs());
                            let p = s.linear[rr as usize * w + cc as usize] as f64;
                            sum[i * w + j] += wgt * p;
                            cnt[i * w + j] += if p > 0.0 { wgt } else { 0.0 };
                        }
                    }
                }
            }
        }
        (sum, cnt)
    }

    /// The banded integration (value-only stretches counted by events, masked edges, runs and
    /// per-cell gathers) equals the naive per-cell reference: sums and mask sums within
    /// 1e-5·(value + 1) (f32 blends with f32 weights; seen ≤ 2e-7 on the translations, ≤ 1e-6
    /// with rotations), the mean in dB within 5e-4 dB
    /// (the fast log's error bound is 3e-4 dB), and the same valid cells. Scans with missing
    /// azimuth wedges, empty rows and scattered empty cells; translations, rotations that
    /// stay on the run path (|φ| < 20°) and that fall off it; scans partly and wholly
    /// outside the frame; one scan alone.
    #[test]
    fn banded_integration_equals_the_naive_reference() {
        let (w, cell) = (72usize, 0.5);
        let (stage, r) = stage_for_tests(w, cell);
        let mut stage = ImageStage::new(&r[..60], ImageStageConfig { north_up: true, ..*stage.config() }).unwrap();
        let n = 360;
        let mut rng = Rng::new(23);
        let mut scans = Vec::new();
        for k in 0..4 {
            // Missing azimuths: a wedge of 12 rows (and every 37th row) never measured.
            let keep: Vec<usize> = (0..n).filter(|a| !(100 + 20 * k..112 + 20 * k).contains(a) && a % 37 != 5).collect();
            let az: Vec<f64> = keep.iter().map(|&a| a as f64 * TAU / n as f64).collect();
            let power: Vec<f32> = (0..keep.len() * 60).map(|_| (5.0 + 20.0 * rng.uniform()) as f32).collect();
            let pose = Pose2::new(1.5 * k as f64, -0.7 * k as f64, 0.4 + 0.9 * k as f64);
            let rows: Vec<Pose2> = (0..n).map(|a| Pose2::new(pose.x_m + 0.6 * (a as f64 / n as f64 - 0.5), pose.y_m, pose.yaw_rad)).collect();
            let mut s = ScanImage::new(w);
            stage.scan_image_into(&az, &power, pose, &rows, &mut s).unwrap();
            scans.push(s);
        }
        // Empty rows and scattered empty cells inside the data, re-indexed.
        for y in [30usize, 31, 44] {
            scans[1].linear[y * w..(y + 1) * w].fill(0.0);
        }
        for _ in 0..150 {
            let k = rng.below((w * w) as u64) as usize;
            scans[2].linear[k] = 0.0;
        }
        for s in scans.iter_mut().skip(1).take(2) {
            s.index_valid_runs();
            s.valid_cells = s.linear.iter().filter(|&&v| v > 0.0).count();
        }
        // Re-registered (turned) copies: small yaw corrections (run path) and large ones.
        let turned = |s: &ScanImage, d: f64| s.moved(s.world_from_radar().compose(&Pose2::new(0.3, -0.2, d)));
        let cases: Vec<(Vec<ScanImage>, Pose2)> = vec![
            (vec![scans[0].clone()], Pose2::new(-0.3, 0.2, 0.0)),
            (scans.clone(), Pose2::new(-2.0, 1.0, 0.0)),
            (scans.iter().enumerate().map(|(k, s)| turned(s, 0.004 * (k as f64 - 1.5))).collect(), Pose2::new(-2.0, 1.0, 0.0)),
            (scans.iter().enumerate().map(|(k, s)| turned(s, [0.2, -0.33, 0.05, 1e-13][k])).collect(), Pose2::new(-1.0, 0.5, 0.01)),
            (scans.iter().enumerate().map(|(k, s)| turned(s, [0.5, -2.0, std::f64::consts::PI, 0.0][k])).collect(), Pose2::new(-1.0, 0.5, 0.0)),
            // Partly outside (by ±0.6 of the frame), and one scan wholly outside.
            (scans.clone(), Pose2::new(0.6 * w as f64 * cell, -0.3 * w as f64 * cell, 0.02)),
            (vec![scans[3].clone(), scans[0].clone()], Pose2::new(-0.55 * w as f64 * cell, 0.1, 0.0)),
            (vec![scans[0].clone(), turned(&scans[1], 0.0).moved(Pose2::new(1000.0, 0.0, 0.0))], Pose2::new(0.0, 0.0, 0.0)),
        ];
        let mut sums = vec![0.0f32; w * w];
        let mut cnts = vec![0.0f32; w * w];
        let mut out = vec![0.0f32; w * w];
        for (case, (set, frame)) in cases.iter().enumerate() {
            let refs: Vec<&ScanImage> = set.iter().collect();
            stage
                .sum_bands(&refs, *frame, BAND_ROWS, |i0, acc, cnt, _| {
                    sums[i0 * w..i0 * w + acc.len()].copy_from_slice(acc);
                    cnts[i0 * w..i0 * w + cnt.len()].copy_from_slice(cnt);
                })
                .unwrap();
            let frac = stage.integrate_into(&refs, *frame, &mut out).unwrap();
            let (ns, nc) = naive_sums(&refs, w, cell, *frame);
            let (mut valid, mut worst_rel, mut worst_db) = (0usize, 0.0f64, 0.0f64);
            for k in 0..w * w {
                let (gs, gc) = (sums[k] as f64, cnts[k] as f64);
                worst_rel = worst_rel.max((gs - ns[k]).abs() / (ns[k] + 1.0)).max((gc - nc[k]).abs() / (nc[k] + 1.0));
                if let NaiveCell::Valid(err) = check_cell_against_naive(&format!("case {case}"), k, gs, gc, out[k], ns[k], nc[k]) {
                    valid += 1;
                    worst_db = worst_db.max(err);
                }
            }
            assert!(valid > w * w / 10, "case {case}: only {valid} valid cells");
            assert!((frac - valid as f64 / (w * w) as f64).abs() < 1e-3, "case {case}: fraction {frac}");
            eprintln!("case {case}: {valid} valid, worst relative {worst_rel:.2e}, worst {worst_db:.2e} dB");
        }
        // The index of valid runs is what the image holds.
        for s in &scans {
            for y in 0..w {
                let mut want = Vec::new();
                let mut j = 0;
                while j < w {
                    if s.linear[y * w + j] > 0.0 {
                        let a = j;
                        while j < w && s.linear[y * w + j] > 0.0 {
                            j += 1;
                        }
                        want.push((a as u32, j as u32));
                    }
                    j += 1;
                }
                assert_eq!(s.runs_of_row(y), &want[..], "row {y}");
            }
        }
    }

    /// Bad input to the integration is an error value naming the problem, never a panic.
    #[test]
    fn integration_bad_input_is_an_error() {
        let (mut stage, r) = stage_for_tests(32, 0.5);
        let az: Vec<f64> = (0..360).map(|a| a as f64 * TAU / 360.0).collect();
        let power = vec![10.0f32; 360 * r.len()];
        let mut s = ScanImage::new(32);
        let p = Pose2::new(1.0, 2.0, 0.3);
        stage.scan_image_into(&az, &power, p, &vec![p; 360], &mut s).unwrap();
        let mut out = vec![0.0f32; 32 * 32];
        let msg = |e: K2piError| e.to_string();
        let e = msg(stage.integrate_into(&[], Pose2::identity(), &mut out).unwrap_err());
        assert!(e.contains("scans"), "{e}");
        let e = msg(stage.integrate_into(&[&s], Pose2::identity(), &mut out[..31]).unwrap_err());
        assert!(e.contains("out"), "{e}");
        let other = ScanImage::new(16);
        let e = msg(stage.integrate_into(&[&s, &other], Pose2::identity(), &mut out).unwrap_err());
        assert!(e.contains("scans[1]"), "{e}");
        let e = msg(stage.integrate_into(&[&s], Pose2::new(f64::NAN, 0.0, 0.0), &mut out).unwrap_err());
        assert!(e.contains("image_from_world"), "{e}");
        let bad = s.moved(Pose2::new(0.0, f64::INFINITY, 0.0));
        let e = msg(stage.integrate_into(&[&s, &bad], Pose2::identity(), &mut out).unwrap_err());
        assert!(e.contains("scans[1]"), "{e}");
        // A frame that sees none of the scans is not an error: every cell empty.
        let frac = stage.integrate_into(&[&s], Pose2::new(1e4, 0.0, 0.0), &mut out).unwrap();
        assert_eq!(frac, 0.0);
        assert!(out.iter().all(|v| v.is_nan()));
    }

    /// The scan image's polar resampling by precomputed tap indices (pass 1b) gives the same
    /// image, bit for bit, as sampling each bin by `sample_polar` (f64 coordinates), with
    /// motion, slant range, missing rows and bins falling outside the range axis.
    #[test]
    fn indexed_polar_gather_equals_the_per_bin_sample() {
        let (stage, r) = stage_for_tests(96, 0.6);
        let cfg = ImageStageConfig { height_difference_m: 1.7, ..*stage.config() };
        let mut fast = ImageStage::new(&r, cfg).unwrap();
        let mut slow = ImageStage::new(&r, cfg).unwrap();
        slow.per_bin_gather = true;
        let n = 360;
        let mut rng = Rng::new(31);
        let keep: Vec<usize> = (0..n).filter(|a| a % 29 != 3).collect();
        let az: Vec<f64> = keep.iter().map(|&a| a as f64 * TAU / n as f64).collect();
        let power: Vec<f32> = (0..keep.len() * r.len()).map(|_| (rng.uniform() * 50.0) as f32).collect();
        let rows: Vec<Pose2> = (0..n).map(|a| Pose2::new(-2.0 + 4.0 * a as f64 / n as f64, 0.3, 0.7 + 0.1 * a as f64 / n as f64)).collect();
        let (mut a, mut b) = (ScanImage::new(96), ScanImage::new(96));
        fast.scan_image_into(&az, &power, rows[180], &rows, &mut a).unwrap();
        slow.scan_image_into(&az, &power, rows[180], &rows, &mut b).unwrap();
        assert!(a.valid_cells() > 3000 && a.valid_cells() == b.valid_cells());
        for (x, y) in a.linear.iter().zip(&b.linear) {
            assert_eq!(x.to_bits(), y.to_bits());
        }
        for (x, y) in fast.comp.iter().zip(&slow.comp) {
            assert!(x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()));
        }
        assert!(fast.comp.iter().any(|v| v.is_nan()) && fast.comp.iter().any(|v| !v.is_nan()));
    }

    /// The high-pass's decimation fused into the integration's bands gives the same image,
    /// bit for bit, as the high-pass run on the finished integrated image.
    #[test]
    fn fused_highpass_decimation_is_the_same_image() {
        let (w, cell) = (72usize, 0.5);
        let (base, r) = stage_for_tests(w, cell);
        for sigma_m in [6.0, 9.0] {
            let cfg = ImageStageConfig { highpass_sigma_m: sigma_m, ..*base.config() };
            let mut stage = ImageStage::new(&r, cfg).unwrap();
            let k = stage.blur.as_ref().unwrap().k;
            assert!(k > 1 && stage.blur.as_ref().unwrap().band_rows().is_multiple_of(k), "σ {sigma_m}: k {k}");
            let mut plain = ImageStage::new(&r, ImageStageConfig { highpass_sigma_m: 0.0, ..cfg }).unwrap();
            let n = 360;
            let mut rng = Rng::new(41);
            let az: Vec<f64> = (0..n).map(|a| a as f64 * TAU / n as f64).collect();
            let mut scans = Vec::new();
            for q in 0..3 {
                let power: Vec<f32> = (0..n * r.len()).map(|_| (10.0 + 10.0 * rng.uniform()) as f32).collect();
                let p = Pose2::new(2.0 * q as f64, 0.5, 0.2 * q as f64);
                let mut s = ScanImage::new(w);
                stage.scan_image_into(&az, &power, p, &vec![p; n], &mut s).unwrap();
                scans.push(s);
            }
            let refs: Vec<&ScanImage> = scans.iter().collect();
            let frame = Pose2::new(-2.0, -0.5, 0.003);
            let mut fused = vec![0.0; w * w];
            stage.integrate_into(&refs, frame, &mut fused).unwrap();
            let mut want = vec![0.0; w * w];
            plain.integrate_into(&refs, frame, &mut want).unwrap();
            let (mut fa, mut fb) = (vec![0.0; w * w], vec![0.0; w * w]);
            let mut blur = Blur::new(w, sigma_m / cell).unwrap();
            blur.highpass(&mut want, &mut fa, &mut fb, cfg.floor_db, false, None);
            assert!(want.iter().filter(|v| !v.is_nan()).count() > w * w / 3);
            for (x, y) in fused.iter().zip(&want) {
                assert!(x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()), "{x} vs {y}");
            }
        }
    }

    /// The register-blocked FIR gives the per-tap passes' values bit for bit: whole blocks
    /// and a tail, radii below and above the width (reflections of reflections).
    #[test]
    fn blocked_fir_equals_the_per_tap_passes() {
        let mut rng = Rng::new(53);
        for (w, r) in [(256usize, 20usize), (37, 5), (16, 3), (20, 30), (64, 1)] {
            let taps: Vec<f32> = (0..=2 * r).map(|t| (-0.5 * ((t as f64 - r as f64) / (0.3 * r as f64 + 0.5)).powi(2)).exp() as f32).collect();
            let img: Vec<f32> = (0..w * w).map(|_| (rng.normal() * 10.0) as f32).collect();
            let (mut a, mut b) = (img.clone(), img.clone());
            let (mut ta, mut tb) = (vec![0.0; w * w], vec![0.0; w * w]);
            let (mut pa, mut pb) = (vec![0.0; w + 2 * r], vec![0.0; w + 2 * r]);
            fir2(&mut a, &mut ta, w, &taps, &mut pa);
            fir2_reference(&mut b, &mut tb, w, &taps, &mut pb);
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "w {w} r {r}");
            assert!(a.iter().zip(&img).any(|(x, y)| x != y));
        }
    }

    /// Restricting the per-cell passes after the warps (mean dB, decimation, high-pass) to
    /// the columns the scans reached gives the same image bit for bit as running them over
    /// every column: translations, small and large rotations, scans partly and wholly
    /// outside the frame, exact (σ ≤ 8 cells) and decimated high-pass.
    #[test]
    fn row_extents_give_the_same_image() {
        let (w, cell) = (96usize, 0.5);
        let (base, r) = stage_for_tests(w, cell);
        // Data out to 17.75 m in a ±24 m image: the corners are empty.
        let r = &r[..60];
        let n = 360;
        let mut rng = Rng::new(61);
        let keep: Vec<usize> = (0..n).filter(|a| !(200..215).contains(a)).collect();
        let az: Vec<f64> = keep.iter().map(|&a| a as f64 * TAU / n as f64).collect();
        for sigma_m in [0.0, 3.0, 9.0] {
            let cfg = ImageStageConfig { highpass_sigma_m: sigma_m, ..*base.config() };
            let mut fast = ImageStage::new(r, cfg).unwrap();
            let mut slow = ImageStage::new(r, cfg).unwrap();
            slow.full_extents = true;
            let mut scans = Vec::new();
            for q in 0..3 {
                let power: Vec<f32> = (0..keep.len() * r.len()).map(|_| (10.0 + 10.0 * rng.uniform()) as f32).collect();
                let p = Pose2::new(2.0 * q as f64, 0.5 - q as f64, 0.2 * q as f64);
                let rows: Vec<Pose2> = (0..n).map(|a| Pose2::new(p.x_m + 0.5 * a as f64 / n as f64, p.y_m, p.yaw_rad)).collect();
                let mut s = ScanImage::new(w);
                fast.scan_image_into(&az, &power, p, &rows, &mut s).unwrap();
                scans.push(s);
            }
            let turned = |s: &ScanImage, d: f64| s.moved(s.world_from_radar().compose(&Pose2::new(0.0, 0.0, d)));
            let sets: Vec<(Vec<ScanImage>, Pose2)> = vec![
                (scans.clone(), Pose2::new(-2.0, -0.5, 0.0)),
                (scans.iter().enumerate().map(|(k, s)| turned(s, 0.01 * k as f64)).collect(), Pose2::new(-1.0, 0.3, 0.0)),
                (scans.iter().enumerate().map(|(k, s)| turned(s, 0.7 * k as f64)).collect(), Pose2::new(-1.0, 0.3, 0.2)),
                (scans.clone(), Pose2::new(0.6 * w as f64 * cell, -0.3 * w as f64 * cell, 0.02)),
                (vec![scans[0].clone(), scans[1].moved(Pose2::new(1000.0, 0.0, 0.0))], Pose2::new(0.0, 0.0, 0.0)),
            ];
            for (case, (set, frame)) in sets.iter().enumerate() {
                let refs: Vec<&ScanImage> = set.iter().collect();
                let (mut a, mut b) = (vec![0.0; w * w], vec![0.0; w * w]);
                let fa = fast.integrate_into(&refs, *frame, &mut a).unwrap();
                let fb = slow.integrate_into(&refs, *frame, &mut b).unwrap();
                assert_eq!(fa, fb, "σ {sigma_m} case {case}");
                assert!(fa > 0.1, "σ {sigma_m} case {case}: {fa}");
                assert!(fast.extents.iter().any(|&(lo, hi)| hi - lo < w as u32), "σ {sigma_m} case {case}: no row skipped anything");
                for (x, y) in a.iter().zip(&b) {
                    assert!(x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()), "σ {sigma_m} case {case}: {x} vs {y}");
                }
            }
        }
    }

    /// The scan image's index of valid runs taken from the plan for the rows the symmetric
    /// pass filled completely is the index scanned from the image: at rest and moving (bins
    /// beyond the range axis), with missing rows and a gap wider than the limit, on the
    /// symmetric table and on a general one (an odd number of rows).
    #[test]
    fn valid_runs_from_the_plan_equal_the_scanned_index() {
        let (base, r) = stage_for_tests(80, 0.5);
        let mut rng = Rng::new(71);
        for (n, moving, missing) in [(360usize, false, false), (360, true, false), (360, true, true), (359, true, false)] {
            let mut stage = ImageStage::new(&r, ImageStageConfig { azimuths: n, ..*base.config() }).unwrap();
            let keep: Vec<usize> = (0..n).filter(|a| !missing || !((40..52).contains(a) || a % 31 == 7)).collect();
            let az: Vec<f64> = keep.iter().map(|&a| a as f64 * TAU / n as f64).collect();
            let power: Vec<f32> = (0..keep.len() * r.len()).map(|_| (10.0 + 10.0 * rng.uniform()) as f32).collect();
            let p = Pose2::new(1.0, -2.0, 0.3);
            let rows: Vec<Pose2> = (0..n).map(|a| if moving { Pose2::new(p.x_m + 6.0 * (a as f64 / n as f64 - 0.5), p.y_m, p.yaw_rad) } else { p }).collect();
            let mut s = ScanImage::new(80);
            stage.scan_image_into(&az, &power, p, &rows, &mut s).unwrap();
            let mut scanned = s.clone();
            scanned.index_valid_runs();
            assert_eq!(s.valid_runs, scanned.valid_runs, "n {n} moving {moving} missing {missing}");
            assert_eq!(s.run_rows, scanned.run_rows, "n {n} moving {moving} missing {missing}");
            let full = stage.full_rows.iter().filter(|&&f| f).count();
            let symmetric = stage.plan.is_symmetric();
            assert_eq!(symmetric, n % 2 == 0, "n {n}");
            assert!(!symmetric || (full > 0) != missing, "n {n} moving {moving} missing {missing}: {full} full rows");
            assert!(s.valid_cells() > 1000 && (s.valid_cells() < stage.plan_valid_cells()) == (moving || missing), "{} of {}", s.valid_cells(), stage.plan_valid_cells());
        }
    }

    fn wrap_angle_f(a: f64) -> f64 {
        crate::pose::wrap_angle(a)
    }

    #[test]
    fn integrated_image_of_identical_scans_is_the_scan() {
        let (stage, r) = stage_for_tests(96, 0.6);
        let mut stage = ImageStage::new(&r, ImageStageConfig { north_up: false, ..*stage.config() }).unwrap();
        let n = 360;
        let mut rng = Rng::new(2);
        let power: Vec<f32> = (0..n * r.len()).map(|_| (10.0 + 5.0 * rng.uniform()) as f32).collect();
        let az: Vec<f64> = (0..n).map(|a| a as f64 * TAU / n as f64).collect();
        let pose = Pose2::new(10.0, -4.0, 0.7);
        let rows = vec![pose; n];
        let mut a = ScanImage::new(96);
        let mut b = ScanImage::new(96);
        stage.scan_image_into(&az, &power, pose, &rows, &mut a).unwrap();
        stage.scan_image_into(&az, &power, pose, &rows, &mut b).unwrap();
        let mut out = vec![0.0; 96 * 96];
        // image frame = the scan's own frame (here the radar frame): identity warp.
        let f = a.world_from_image();
        assert!((f.yaw_rad - 0.7).abs() < 1e-12 && (f.x_m - 10.0).abs() < 1e-12 && (f.y_m + 4.0).abs() < 1e-12, "{f:?}");
        let frac = stage.integrate_into(&[&a, &b], a.world_from_image().inverse(), &mut out).unwrap();
        assert!(frac > 0.3);
        let mut checked = 0;
        for (o, &l) in out.iter().zip(&a.linear) {
            if l > 0.0 {
                assert!((o - 10.0 * l.log10()).abs() < 1e-3, "{o} vs {}", 10.0 * l.log10());
                checked += 1;
            } else {
                assert!(o.is_nan());
            }
        }
        assert_eq!(checked as f64 / (96.0 * 96.0), frac);
        // Bad input is an error, not a panic.
        assert!(stage.integrate_into(&[], pose, &mut out).is_err());
        assert!(stage.integrate_into(&[&a], pose, &mut out[..10]).is_err());
        assert!(stage.scan_image_into(&az, &power[..10], pose, &rows, &mut a).is_err());
        assert!(stage.scan_image_into(&az, &power, pose, &rows[..3], &mut a).is_err());
        assert!(stage.scan_image_into(&az, &power, Pose2::new(f64::NAN, 0.0, 0.0), &rows, &mut a).is_err());
        let small = ScanImage::new(8);
        assert!(stage.integrate_into(&[&small], pose, &mut out).is_err());
        assert!(ImageStage::new(&r, ImageStageConfig { width: 7, ..*stage.config() }).is_err());
    }
}
