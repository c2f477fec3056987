//! The global radar map: images mosaicked at their world poses, averaged in linear power.
//!
//! # Conventions
//! - The map is a north-up grid of `width × height` cells of `cell_m`; row 0 is the north
//!   edge. Cell `(i, j)` has its centre at world `x = x_left_m + (j + ½)·cell_m`,
//!   `y = y_top_m − (i + ½)·cell_m` (x east, y north, metres).
//! - An image (`rows × cols` cells of `image_cell_m`, row 0 at the top, values in dB, NaN =
//!   empty) is placed by `world_from_image`: its cell `(r, c)` has its centre at image-frame
//!   `x = (c − (cols−1)/2)·image_cell_m`, `y = ((rows−1)/2 − r)·image_cell_m` — the layout of
//!   the pipeline's integrated images (`docs/pipeline.md`).
//! - Each map cell whose centre falls inside the image (fractional row and column within
//!   `[0, rows−1] × [0, cols−1]`) samples it bilinearly: the linear power `10^(dB/10)` with
//!   empty cells as 0, and the valid fraction (the same bilinear weights on the finite mask).
//!   Where the valid fraction exceeds `min_valid` (all four taps valid, for the default
//!   0.99) the sample is added to the cell's sum and its count goes up by one. This is
//!   `scipy.ndimage.map_coordinates(order=1, mode="constant", cval=0)` on both arrays, the
//!   Python implementation this replaces (and the reference of its test).
//! - The map's value is `10·log10(sum / count)` dB where the count is > 0, NaN elsewhere.
//!
//! Cost: one bilinear sample per map cell inside each image's footprint (the map rows and
//! columns of the image's bounding box, each row's image coordinates stepped affinely).

use crate::error::{K2piError, Result};
use crate::pose::Pose2;

/// The map's grid (see the module docs). Distances in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapGrid {
    /// Columns (east).
    pub width: usize,
    /// Rows (south from the north edge).
    pub height: usize,
    /// Cell size (m).
    pub cell_m: f64,
    /// World x of the west edge of column 0 (m).
    pub x_left_m: f64,
    /// World y of the north edge of row 0 (m).
    pub y_top_m: f64,
}

impl MapGrid {
    /// Checks every field: a non-empty grid of at most 2²⁶ cells, a positive finite cell.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 || self.width.saturating_mul(self.height) > 1 << 26 {
            return Err(K2piError::invalid(
                "map grid",
                format!("{} × {} cells: must be non-empty and at most 2^26 cells", self.width, self.height),
            ));
        }
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return Err(K2piError::out_of_range("cell_m", self.cell_m, "> 0 and finite"));
        }
        if !(self.x_left_m.is_finite() && self.y_top_m.is_finite()) {
            return Err(K2piError::invalid("map origin (x_left_m, y_top_m)", "must be finite"));
        }
        Ok(())
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.width * self.height
    }
}

/// Accumulates images into a [`MapGrid`]. See the module docs.
#[derive(Debug, Clone)]
pub struct Mosaic {
    grid: MapGrid,
    sum: Vec<f64>,
    counts: Vec<u32>,
    images: usize,
    /// Per-image scratch: linear power (0 where empty) and the finite mask, as f64.
    linear: Vec<f64>,
    valid: Vec<f64>,
}

impl Mosaic {
    /// An empty mosaic on `grid`.
    pub fn new(grid: MapGrid) -> Result<Self> {
        grid.validate()?;
        Ok(Self { grid, sum: vec![0.0; grid.cells()], counts: vec![0; grid.cells()], images: 0, linear: Vec::new(), valid: Vec::new() })
    }

    /// The grid.
    pub fn grid(&self) -> &MapGrid {
        &self.grid
    }

    /// Images added so far.
    pub fn images(&self) -> usize {
        self.images
    }

    /// Per-cell number of images that covered the cell.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// Adds one image (`rows × cols`, row-major, dB, NaN = empty) placed by
    /// `world_from_image`; `min_valid` in [0, 1) is the bilinear valid fraction a sample
    /// needs (0.99: all four taps). Returns the number of map cells it added to.
    pub fn add_image_db(
        &mut self,
        image_db: &[f32],
        rows: usize,
        cols: usize,
        image_cell_m: f64,
        world_from_image: Pose2,
        min_valid: f64,
    ) -> Result<usize> {
        if rows < 2 || cols < 2 {
            return Err(K2piError::invalid("image", format!("{rows} × {cols} cells: needs at least 2 × 2")));
        }
        if image_db.len() != rows * cols {
            return Err(K2piError::shape("image", format!("{rows} × {cols} = {} values", rows * cols), format!("{} values", image_db.len())));
        }
        if !(image_cell_m.is_finite() && image_cell_m > 0.0) {
            return Err(K2piError::out_of_range("image_cell_m", image_cell_m, "> 0 and finite"));
        }
        if !(world_from_image.x_m.is_finite() && world_from_image.y_m.is_finite() && world_from_image.yaw_rad.is_finite()) {
            return Err(K2piError::invalid("world_from_image", "must be finite (x_m, y_m, yaw_rad)"));
        }
        if !(0.0..1.0).contains(&min_valid) {
            return Err(K2piError::out_of_range("min_valid", min_valid, "[0, 1)"));
        }
        self.linear.clear();
        self.valid.clear();
        for &v in image_db {
            let ok = v.is_finite();
            self.linear.push(if ok { 10f64.powf(v as f64 / 10.0) } else { 0.0 });
            self.valid.push(if ok { 1.0 } else { 0.0 });
        }
        let g = self.grid;
        let image_from_world = world_from_image.inverse();
        let (c, s) = (image_from_world.yaw_rad.cos(), image_from_world.yaw_rad.sin());
        let (hc, hr) = ((cols as f64 - 1.0) / 2.0, (rows as f64 - 1.0) / 2.0);
        // Image (row, col) of a world point, affine: col = (x_img)/ci + hc, row = hr − y_img/ci.
        let to_image = |wx: f64, wy: f64| {
            let lx = image_from_world.x_m + c * wx - s * wy;
            let ly = image_from_world.y_m + s * wx + c * wy;
            (hr - ly / image_cell_m, lx / image_cell_m + hc)
        };
        // The map cells of the image's bounding box (its four outer corners in the world).
        let (ex, ey) = ((hc + 1.0) * image_cell_m, (hr + 1.0) * image_cell_m);
        let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for (px, py) in [(-ex, -ey), (ex, -ey), (-ex, ey), (ex, ey)] {
            let (wx, wy) = world_from_image.transform_point(px, py);
            x_lo = x_lo.min(wx);
            x_hi = x_hi.max(wx);
            y_lo = y_lo.min(wy);
            y_hi = y_hi.max(wy);
        }
        let col_of = |x: f64| (x - g.x_left_m) / g.cell_m;
        let row_of = |y: f64| (g.y_top_m - y) / g.cell_m;
        let clamp = |v: f64, n: usize| v.clamp(0.0, n as f64) as usize;
        let (j0, j1) = (clamp(col_of(x_lo).floor(), g.width), clamp(col_of(x_hi).ceil() + 1.0, g.width));
        let (i0, i1) = (clamp(row_of(y_hi).floor(), g.height), clamp(row_of(y_lo).ceil() + 1.0, g.height));
        if i0 >= i1 || j0 >= j1 {
            self.images += 1;
            return Ok(0);
        }
        // One map column step east moves the image coordinates by a constant.
        let (r_a, c_a) = to_image(0.0, 0.0);
        let (r_b, c_b) = to_image(g.cell_m, 0.0);
        let (dr, dc) = (r_b - r_a, c_b - c_a);
        let (rmax, cmax) = ((rows - 1) as f64, (cols - 1) as f64);
        let mut added = 0usize;
        for i in i0..i1 {
            let wy = g.y_top_m - (i as f64 + 0.5) * g.cell_m;
            let wx0 = g.x_left_m + (j0 as f64 + 0.5) * g.cell_m;
            let (r_start, c_start) = to_image(wx0, wy);
            let row_off = i * g.width;
            for j in j0..j1 {
                let k = (j - j0) as f64;
                let (r, cc) = (r_start + k * dr, c_start + k * dc);
                if !(r >= 0.0 && r <= rmax && cc >= 0.0 && cc <= cmax) {
                    continue;
                }
                // Taps (r0, c0) … (r0+1, c0+1), clamped at the last row/column (weight 0 there).
                let (r0, c0) = ((r.floor() as usize).min(rows - 2), (cc.floor() as usize).min(cols - 2));
                let (wr, wc) = (r - r0 as f64, cc - c0 as f64);
                let k00 = r0 * cols + c0;
                let k10 = k00 + cols;
                let bil = |a: &[f64]| {
                    let top = a[k00] + wc * (a[k00 + 1] - a[k00]);
                    let bot = a[k10] + wc * (a[k10 + 1] - a[k10]);
                    top + wr * (bot - top)
                };
                if bil(&self.valid) > min_valid {
                    self.sum[row_off + j] += bil(&self.linear);
                    self.counts[row_off + j] += 1;
                    added += 1;
                }
            }
        }
        self.images += 1;
        Ok(added)
    }

    /// The mean in dB per cell into `out` (NaN where no image reached). Allocates nothing.
    pub fn mean_db_into(&self, out: &mut [f32]) -> Result<()> {
        if out.len() != self.sum.len() {
            return Err(K2piError::shape("out", format!("{} cells", self.sum.len()), format!("{}", out.len())));
        }
        for ((o, &s), &n) in out.iter_mut().zip(&self.sum).zip(&self.counts) {
            *o = if n == 0 { f32::NAN } else { (10.0 * (s / n as f64).max(1e-30).log10()) as f32 };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Per-cell reference: the cell centre to image coordinates by the pose's own inverse
    /// (no affine stepping), bilinear by the textbook formula.
    fn naive(grid: &MapGrid, images: &[(Vec<f32>, usize, usize, f64, Pose2)]) -> (Vec<f64>, Vec<u32>) {
        let mut sum = vec![0.0; grid.cells()];
        let mut cnt = vec![0u32; grid.cells()];
        for (img, rows, cols, cell, pose) in images {
            let inv = pose.inverse();
            for i in 0..grid.height {
                for j in 0..grid.width {
                    let wx = grid.x_left_m + (j as f64 + 0.5) * grid.cell_m;
                    let wy = grid.y_top_m - (i as f64 + 0.5) * grid.cell_m;
                    let (lx, ly) = inv.transform_point(wx, wy);
                    let c = lx / cell + (*cols as f64 - 1.0) / 2.0;
                    let r = (*rows as f64 - 1.0) / 2.0 - ly / cell;
                    if r < 0.0 || c < 0.0 || r > (*rows - 1) as f64 || c > (*cols - 1) as f64 {
                        continue;
                    }
                    let (mut v, mut m) = (0.0, 0.0);
                    for (dr, dc) in [(0usize, 0usize), (0, 1), (1, 0), (1, 1)] {
                        let (rr, ccc) = (r.floor() as usize + dr, c.floor() as usize + dc);
                        let w = (1.0 - (r - rr as f64).abs()).max(0.0) * (1.0 - (c - ccc as f64).abs()).max(0.0);
                        if w == 0.0 || rr >= *rows || ccc >= *cols {
                            continue;
                        }
                        let x = img[rr * cols + ccc];
                        if x.is_finite() {
                            v += w * 10f64.powf(x as f64 / 10.0);
                            m += w;
                        }
                    }
                    if m > 0.99 {
                        sum[i * grid.width + j] += v;
                        cnt[i * grid.width + j] += 1;
                    }
                }
            }
        }
        (sum, cnt)
    }

    #[test]
    fn matches_the_per_cell_reference_with_rotations_holes_and_edges() {
        let mut rng = Rng::new(7);
        let grid = MapGrid { width: 90, height: 70, cell_m: 0.5, x_left_m: -20.0, y_top_m: 15.0 };
        let mut images = Vec::new();
        for (k, (rows, cols, cell, yaw)) in [(40usize, 40usize, 0.8, 0.3f64), (31, 45, 0.6, -2.0), (40, 40, 0.8, 0.0), (20, 20, 0.4, std::f64::consts::FRAC_PI_2)].into_iter().enumerate() {
            let mut img: Vec<f32> = (0..rows * cols).map(|_| (rng.normal() * 5.0) as f32).collect();
            for (q, v) in img.iter_mut().enumerate() {
                if (q * 7 + k) % 23 == 0 {
                    *v = f32::NAN; // scattered empty cells
                }
            }
            // One image half outside the map (the east edge), one far outside it.
            let pose = match k {
                0 => Pose2::new(3.0, -4.0, yaw),
                1 => Pose2::new(20.0, 2.0, yaw),
                2 => Pose2::new(-1.3, 0.7, yaw),
                _ => Pose2::new(500.0, 0.0, yaw),
            };
            images.push((img, rows, cols, cell, pose));
        }
        let mut m = Mosaic::new(grid).unwrap();
        for (img, rows, cols, cell, pose) in &images {
            m.add_image_db(img, *rows, *cols, *cell, *pose, 0.99).unwrap();
        }
        let (sum, cnt) = naive(&grid, &images);
        assert_eq!(m.counts(), &cnt[..]);
        assert!(cnt.iter().any(|&c| c >= 3) && cnt.contains(&0));
        for (a, b) in m.sum.iter().zip(&sum) {
            assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{a} vs {b}");
        }
        let mut out = vec![0.0f32; grid.cells()];
        m.mean_db_into(&mut out).unwrap();
        for ((o, &s), &n) in out.iter().zip(&sum).zip(&cnt) {
            if n == 0 {
                assert!(o.is_nan());
            } else {
                assert!((*o as f64 - 10.0 * (s / n as f64).log10()).abs() < 1e-4);
            }
        }
        assert_eq!(m.images(), 4);
    }

    #[test]
    fn a_constant_image_at_a_known_place() {
        // 10 dB everywhere, image centred at (5, -5) with no rotation: exactly the cells whose
        // centres are within its extent get 10 dB and a count of 1.
        let grid = MapGrid { width: 40, height: 40, cell_m: 0.5, x_left_m: -10.0, y_top_m: 10.0 };
        let mut m = Mosaic::new(grid).unwrap();
        let added = m.add_image_db(&vec![10.0f32; 11 * 11], 11, 11, 1.0, Pose2::new(5.0, -5.0, 0.0), 0.99).unwrap();
        // Image centres span x ∈ [0, 10], y ∈ [−10, 0]: map cell centres −9.75 + 0.5 k.
        let inside = |v: f64, lo: f64, hi: f64| v >= lo - 1e-9 && v <= hi + 1e-9;
        let mut expect = 0;
        let mut out = vec![0.0f32; grid.cells()];
        m.mean_db_into(&mut out).unwrap();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (-10.0 + (j as f64 + 0.5) * 0.5, 10.0 - (i as f64 + 0.5) * 0.5);
                let v = out[i * 40 + j];
                if inside(x, 0.0, 10.0) && inside(y, -10.0, 0.0) {
                    expect += 1;
                    assert!((v - 10.0).abs() < 1e-5, "{v}");
                } else {
                    assert!(v.is_nan());
                }
            }
        }
        assert_eq!(added, expect);
        assert_eq!(expect, 20 * 20);
    }

    #[test]
    fn bad_input_is_an_error() {
        let grid = MapGrid { width: 10, height: 10, cell_m: 1.0, x_left_m: 0.0, y_top_m: 0.0 };
        assert!(Mosaic::new(MapGrid { cell_m: 0.0, ..grid }).is_err());
        assert!(Mosaic::new(MapGrid { width: 0, ..grid }).is_err());
        assert!(Mosaic::new(MapGrid { x_left_m: f64::NAN, ..grid }).is_err());
        let mut m = Mosaic::new(grid).unwrap();
        let p = Pose2::new(0.0, 0.0, 0.0);
        assert!(m.add_image_db(&[0.0; 15], 4, 4, 1.0, p, 0.99).is_err());
        assert!(m.add_image_db(&[0.0; 1], 1, 1, 1.0, p, 0.99).is_err());
        assert!(m.add_image_db(&[0.0; 16], 4, 4, -1.0, p, 0.99).is_err());
        assert!(m.add_image_db(&[0.0; 16], 4, 4, 1.0, Pose2::new(f64::NAN, 0.0, 0.0), 0.99).is_err());
        assert!(m.add_image_db(&[0.0; 16], 4, 4, 1.0, p, 1.0).is_err());
        assert!(m.mean_db_into(&mut [0.0; 3]).is_err());
        assert_eq!(m.images(), 0);
    }
}
