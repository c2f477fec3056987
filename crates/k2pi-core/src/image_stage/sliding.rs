//! The onboard integrator of scan images: per revolution one new [`ScanImage`] enters a
//! window of the last `window` scans and the oldest leaves; the window's mean in dB is
//! updated in one pass over the grid.
//!
//! # Semantics (those of [`ImageStage::integrate_into`](super::ImageStage::integrate_into))
//! - A fixed north-up grid of `width`² cells of `cell_m`, centred at `(centre_x_m,
//!   centre_y_m)` in the world (`image_from_world = (−centre_x_m, −centre_y_m, 0)`; cell
//!   `(i, j)` at `x = centre_x + (j − (W−1)/2)·c`, `y = centre_y + ((W−1)/2 − i)·c`), the same
//!   width as the scan images.
//! - Each scan is warped **once**, when pushed, rigidly into the grid (its
//!   `world_from_image`: a translation for a north-up scan image, plus a rotation if it was
//!   re-registered with [`ScanImage::moved`]), bilinear with 0 outside, exactly as
//!   `integrate_into` warps it (the same kernel: contiguous runs for |φ| < 20°, per-cell
//!   gathers otherwise): its linear power and its valid mask.
//! - The window's sums: power `S = Σ v_k`, mask `M = Σ m_k`; a cell with `M > 0.5` holds
//!   `10·log10(S / M)` dB, other cells are empty (NaN). No high-pass.
//!
//! # Exactness (no subtraction anywhere in the f32 sums)
//! - Power: the two-stack window of [`SlidingIntegrator`](crate::integrate::SlidingIntegrator):
//!   the older scans as suffix sums (slot of age `a` holds `Σ_{k ≥ a} v_k` of the older
//!   stack), the newer ones as their own contributions plus one running sum; the window sum
//!   is the oldest suffix plus the running sum. When the older stack runs out, the newer
//!   scans are turned into suffix sums in one tiled pass (once every `window` pushes). Every
//!   value is a sum of exactly the window's contributions with ≤ `window` f32 additions:
//!   the from-scratch sum up to addition order, however long it runs, whatever left.
//! - Mask: where all four taps of a cell are valid a scan's mask is exactly 1; those cells
//!   are counted in an integer count per cell (`u16`, added and removed exactly). The other
//!   cells of a scan (the data's edges: the disc's rim, empty wedges, the gate) keep their
//!   fractional mask in a short per-scan list; after the pass those cells are recomputed
//!   from the integer count plus the fractions of the window's scans, summed from scratch
//!   in age order.
//!
//! # Cost per push
//! One pass over the grid, row by row: the new scan's warped row (into its slot), the
//! running sum, the counts (the new scan's full stretches in, the leaving scan's out), and
//! the mean in dB of the row; then the edge cells. Plus, once every `window` pushes, the
//! suffix pass over the window's slots. Memory: `window + 1` f32 grids, one u16 grid, two
//! f32 grids of scratch/output.
//!
//! # Re-centring
//! Scans keep their cells while the window slides; when the vehicle drives away the grid
//! is re-centred by whole cells ([`SlidingScanIntegrator::recentre`]): every plane and list
//! is shifted exactly (no resampling), cells leaving the grid are dropped, and the cells
//! entering it start empty and fill as scans are pushed (their counts say how many scans
//! reached them; after `window` pushes the whole grid is the from-scratch mean again).

use super::{AffineMap, ScanImage, warp_row_within};
use crate::error::{K2piError, Result};
use crate::pose::Pose2;
use crate::range::fast_db;

/// Cells per tile of the suffix pass (16 KB per plane: the tile just written stays in L1).
const FLIP_TILE: usize = 4096;

/// The sliding-window integrator of scan images. See the module docs.
#[derive(Debug, Clone)]
pub struct SlidingScanIntegrator {
    width: usize,
    cell_m: f64,
    window: usize,
    centre_x_m: f64,
    centre_y_m: f64,
    /// `window` planes of W² (slot `s` at `s·W²`): a scan's warped power, or a suffix sum.
    slots: Vec<f32>,
    /// Per slot: the scan's cells whose mask is exactly 1, as flat `a..b` stretches within
    /// one row, increasing.
    full: Vec<Vec<(u32, u32)>>,
    /// Per slot: the scan's cells with a fractional mask (flat index increasing, mask).
    edges: Vec<Vec<(u32, f32)>>,
    /// Oldest slot, scans in the window, how many of the oldest are suffix sums.
    head: usize,
    len: usize,
    front: usize,
    /// Σ of the newer stack's contributions (garbage while `back_empty`).
    back: Vec<f32>,
    back_empty: bool,
    /// Per cell: scans of the window whose mask is exactly 1 there.
    counts: Vec<u16>,
    /// Scratch: the fractional mask sums at the edge cells.
    frac: Vec<f32>,
    mean_db: Vec<f32>,
    valid: usize,
    /// Row scratch: the new scan's warped power and mask, the edge cells' fractions (0
    /// between uses), the cursors into the older scans' edge lists.
    acc_row: Vec<f32>,
    cnt_row: Vec<f32>,
    frac_row: Vec<f32>,
    cursors: Vec<usize>,
    row_ends: Vec<usize>,
    /// The full stretches of the scan leaving in this push.
    leaving_full: Vec<(u32, u32)>,
    pushed: usize,
}

impl SlidingScanIntegrator {
    /// An empty window of `window` scans (1..=1000) on a `width`² grid (even, 4..=8192, the
    /// scan images' width) of `cell_m` cells centred at `(centre_x_m, centre_y_m)`.
    pub fn new(width: usize, cell_m: f64, window: usize, centre_x_m: f64, centre_y_m: f64) -> Result<Self> {
        if !(4..=8192).contains(&width) || !width.is_multiple_of(2) {
            return Err(K2piError::out_of_range("width", width, "an even number in 4..=8192"));
        }
        if !(cell_m.is_finite() && cell_m > 0.0) {
            return Err(K2piError::out_of_range("cell_m", cell_m, "> 0 and finite"));
        }
        if window == 0 || window > 1000 {
            return Err(K2piError::out_of_range("window", window, "1..=1000 scans"));
        }
        if !(centre_x_m.is_finite() && centre_y_m.is_finite()) {
            return Err(K2piError::out_of_range("centre", centre_x_m + centre_y_m, "finite (x_m, y_m)"));
        }
        let cells = width * width;
        Ok(Self {
            width,
            cell_m,
            window,
            centre_x_m,
            centre_y_m,
            slots: vec![0.0; window * cells],
            full: vec![Vec::new(); window],
            edges: vec![Vec::new(); window],
            head: 0,
            len: 0,
            front: 0,
            back: vec![0.0; cells],
            back_empty: true,
            counts: vec![0; cells],
            frac: vec![0.0; cells],
            mean_db: vec![f32::NAN; cells],
            valid: 0,
            acc_row: vec![0.0; width],
            cnt_row: vec![0.0; width],
            frac_row: vec![0.0; width],
            cursors: Vec::with_capacity(window),
            row_ends: Vec::with_capacity(window),
            leaving_full: Vec::new(),
            pushed: 0,
        })
    }

    /// Width = height in cells.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Cell size (m).
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// The window length.
    pub fn window(&self) -> usize {
        self.window
    }

    /// Scans in the window now (≤ `window`).
    pub fn scans(&self) -> usize {
        self.len
    }

    /// Scans pushed since the last reset.
    pub fn pushed(&self) -> usize {
        self.pushed
    }

    /// The grid centre in the world, `(x_m, y_m)`.
    pub fn centre_m(&self) -> (f64, f64) {
        (self.centre_x_m, self.centre_y_m)
    }

    /// The grid's frame: `image_from_world = (−centre_x_m, −centre_y_m, 0)` (north-up), as
    /// [`ImageStage::integrate_into`](super::ImageStage::integrate_into) takes it.
    pub fn image_from_world(&self) -> Pose2 {
        Pose2::new(-self.centre_x_m, -self.centre_y_m, 0.0)
    }

    /// The window's mean in dB, row-major W² (NaN = empty), as of the last push.
    pub fn mean_db(&self) -> &[f32] {
        &self.mean_db
    }

    /// Fraction of the grid's cells holding data.
    pub fn valid_fraction(&self) -> f64 {
        self.valid as f64 / (self.width * self.width) as f64
    }

    /// Forgets every scan (keeps the buffers and the centre).
    pub fn reset(&mut self) {
        self.head = 0;
        self.len = 0;
        self.front = 0;
        self.back_empty = true;
        self.counts.fill(0);
        self.mean_db.fill(f32::NAN);
        self.valid = 0;
        self.pushed = 0;
        self.full.iter_mut().for_each(Vec::clear);
        self.edges.iter_mut().for_each(Vec::clear);
    }

    /// The slot of the scan of age `a` (0 = oldest).
    fn slot_of_age(&self, a: usize) -> usize {
        (self.head + a) % self.window
    }

    /// Adds the newest scan (warped into the grid now); when the window is full the oldest
    /// leaves first. Updates [`Self::mean_db`]. Allocates only while the per-scan lists grow.
    pub fn push(&mut self, scan: &ScanImage) -> Result<()> {
        let w = self.width;
        let cells = w * w;
        if scan.width != w || scan.linear.len() != cells {
            return Err(K2piError::shape("scan", format!("a {w}x{w} scan image (the integrator's width)"), format!("{}x{}", scan.width, scan.width)));
        }
        let world_from_image = scan.world_from_image();
        if let Some(index) = world_from_image.to_array().iter().position(|v| !v.is_finite()) {
            return Err(K2piError::NonFinite { what: "scan.world_from_image".into(), index });
        }
        let map = AffineMap::new(w, self.cell_m, &self.image_from_world().compose(&world_from_image));
        // Everything is checked: from here on the push cannot fail.
        if self.len == self.window {
            self.pop_oldest();
        } else {
            self.leaving_full.clear();
        }
        let slot = self.slot_of_age(self.len);
        let front_slot = (self.front > 0).then_some(self.head);
        let mut full = std::mem::take(&mut self.full[slot]);
        let mut edges = std::mem::take(&mut self.edges[slot]);
        full.clear();
        edges.clear();
        let (slot_plane, front_plane) = planes(&mut self.slots, cells, slot, front_slot);
        let mut leaving = self.leaving_full.iter().peekable();
        // Per older scan (age order), the cursor into its edge list.
        let old = self.len;
        self.cursors.clear();
        self.cursors.resize(old, 0);
        self.row_ends.clear();
        self.row_ends.resize(old, 0);
        let mut valid = 0usize;
        for i in 0..w {
            let base = i * w;
            let (Some(s_row), Some(b_row), Some(c_row), Some(o_row)) = (
                slot_plane.get_mut(base..base + w),
                self.back.get_mut(base..base + w),
                self.counts.get_mut(base..base + w),
                self.mean_db.get_mut(base..base + w),
            ) else {
                break;
            };
            self.acc_row.fill(0.0);
            self.cnt_row.fill(0.0);
            warp_row_within(&scan.linear, w, Some(scan), None, scan.reach_px, &map, i, &mut self.acc_row, &mut self.cnt_row);
            let new_edges = edges.len();
            split_mask_row(&self.cnt_row, base, &mut full, &mut edges, c_row);
            while let Some(&&(a, b)) = leaving.peek() {
                if a as usize >= base + w {
                    break;
                }
                leaving.next();
                if let Some(seg) = c_row.get_mut((a as usize).saturating_sub(base)..(b as usize).saturating_sub(base)) {
                    seg.iter_mut().for_each(|c| *c = c.saturating_sub(1));
                }
            }
            let f_row = front_plane.and_then(|f| f.get(base..base + w));
            valid += fuse_row(&self.acc_row, s_row, b_row, f_row, c_row, o_row, self.back_empty);
            // The row's edge cells: integer count + the window's fractions (age order).
            let (head, win) = (self.head, self.window);
            let end = base + w;
            // This row's entries of each older scan: cursor..row_end (a few per row).
            for (a, (cur, to)) in self.cursors.iter().zip(self.row_ends.iter_mut()).enumerate() {
                let list = &self.edges[(head + a) % win];
                let n = list.get(*cur..).map_or(0, |l| l.iter().take_while(|&&(c, _)| (c as usize) < end).count());
                *to = cur + n;
                for &(c, m) in list.get(*cur..*to).unwrap_or(&[]) {
                    if let Some(f) = self.frac_row.get_mut((c as usize).wrapping_sub(base)) {
                        *f += m;
                    }
                }
            }
            for &(c, m) in edges.get(new_edges..).unwrap_or(&[]) {
                if let Some(f) = self.frac_row.get_mut((c as usize).wrapping_sub(base)) {
                    *f += m;
                }
            }
            let mut adjust = 0i64;
            let mut patch = |list: &[(u32, f32)], frac_row: &mut [f32]| {
                for &(c, _) in list {
                    let j = (c as usize).wrapping_sub(base);
                    let (Some(f), Some(&n), Some(&bv), Some(o)) = (frac_row.get_mut(j), c_row.get(j), b_row.get(j), o_row.get_mut(j)) else {
                        continue;
                    };
                    if f.is_nan() {
                        continue; // already patched (an edge of several scans)
                    }
                    let v = bv + f_row.and_then(|fr| fr.get(j)).copied().unwrap_or(0.0);
                    let (db, ok) = mean_cell(v, n as f32 + *f);
                    adjust += ok as i64 - (n > 0) as i64;
                    *o = db;
                    *f = f32::NAN;
                }
            };
            for (a, (&cur, &to)) in self.cursors.iter().zip(self.row_ends.iter()).enumerate() {
                patch(self.edges[(head + a) % win].get(cur..to).unwrap_or(&[]), &mut self.frac_row);
            }
            patch(edges.get(new_edges..).unwrap_or(&[]), &mut self.frac_row);
            valid = (valid as i64 + adjust).max(0) as usize;
            for (a, (cur, &to)) in self.cursors.iter_mut().zip(self.row_ends.iter()).enumerate() {
                for &(c, _) in self.edges[(head + a) % win].get(*cur..to).unwrap_or(&[]) {
                    if let Some(f) = self.frac_row.get_mut((c as usize).wrapping_sub(base)) {
                        *f = 0.0;
                    }
                }
                *cur = to;
            }
            for &(c, _) in edges.get(new_edges..).unwrap_or(&[]) {
                if let Some(f) = self.frac_row.get_mut((c as usize).wrapping_sub(base)) {
                    *f = 0.0;
                }
            }
        }
        self.full[slot] = full;
        self.edges[slot] = edges;
        self.back_empty = false;
        self.len += 1;
        self.pushed += 1;
        self.valid = valid;
        Ok(())
    }

    /// `frac` at every edge cell of the window's scans ← the sum of their fractional masks
    /// there, in age order (oldest first), from scratch.
    fn sum_edge_fractions(&mut self) {
        let (head, win) = (self.head, self.window);
        for a in 0..self.len {
            for &(c, _) in &self.edges[(head + a) % win] {
                if let Some(f) = self.frac.get_mut(c as usize) {
                    *f = 0.0;
                }
            }
        }
        for a in 0..self.len {
            for &(c, m) in &self.edges[(head + a) % win] {
                if let Some(f) = self.frac.get_mut(c as usize) {
                    *f += m;
                }
            }
        }
    }

    /// The window's mask sum per cell (`Σ m_k`; a cell holds data where it exceeds 0.5) into
    /// `out` (W²). Allocates nothing.
    pub fn mask_sums_into(&mut self, out: &mut [f32]) -> Result<()> {
        if out.len() != self.counts.len() {
            return Err(K2piError::shape("out", format!("{} cells", self.counts.len()), format!("{}", out.len())));
        }
        for (o, &n) in out.iter_mut().zip(&self.counts) {
            *o = n as f32;
        }
        self.sum_edge_fractions();
        let (head, win) = (self.head, self.window);
        for a in 0..self.len {
            for &(c, _) in &self.edges[(head + a) % win] {
                let c = c as usize;
                if let (Some(o), Some(&n), Some(&f)) = (out.get_mut(c), self.counts.get(c), self.frac.get(c)) {
                    *o = n as f32 + f;
                }
            }
        }
        Ok(())
    }

    /// The window's power sum per cell (`Σ v_k`, linear) into `out` (W²).
    pub fn power_sums_into(&self, out: &mut [f32]) -> Result<()> {
        let cells = self.counts.len();
        if out.len() != cells {
            return Err(K2piError::shape("out", format!("{cells} cells"), format!("{}", out.len())));
        }
        if self.len == 0 {
            out.fill(0.0);
            return Ok(());
        }
        let front = (self.front > 0).then(|| self.slots.get(self.head * cells..(self.head + 1) * cells)).flatten();
        let back = (!self.back_empty).then_some(&self.back[..]);
        for (k, o) in out.iter_mut().enumerate() {
            let f = front.and_then(|f| f.get(k)).copied().unwrap_or(0.0);
            let b = back.and_then(|b| b.get(k)).copied().unwrap_or(0.0);
            *o = f + b;
        }
        Ok(())
    }

    /// Removes the oldest scan (its counts in the next pass: `leaving_full`); turns the
    /// newer stack into suffix sums first if the older one is empty.
    fn pop_oldest(&mut self) {
        if self.len == 0 {
            return;
        }
        if self.front == 0 {
            self.flip();
            self.front = self.len;
            self.back_empty = true;
        }
        let head = self.head;
        std::mem::swap(&mut self.leaving_full, &mut self.full[head]);
        self.full[head].clear();
        self.edges[head].clear();
        self.head = (head + 1) % self.window;
        self.len -= 1;
        self.front -= 1;
    }

    /// Slot of age `a` ← its contribution + the suffix of age `a + 1`, newest to oldest, in
    /// tiles (each tile of the younger slot was just written and is still in cache).
    fn flip(&mut self) {
        let cells = self.width * self.width;
        let (head, win) = (self.head, self.window);
        for t0 in (0..cells).step_by(FLIP_TILE) {
            let t1 = (t0 + FLIP_TILE).min(cells);
            for a in (0..self.len.saturating_sub(1)).rev() {
                let (dst, src) = ((head + a) % win, (head + a + 1) % win);
                let (d, s) = planes(&mut self.slots, cells, dst, Some(src));
                if let (Some(d), Some(s)) = (d.get_mut(t0..t1), s.and_then(|s| s.get(t0..t1))) {
                    d.iter_mut().zip(s).for_each(|(d, &s)| *d += s);
                }
            }
        }
    }

    /// Shifts the grid by whole cells so that its centre is the nearest to `(x_m, y_m)`:
    /// every sum, count, list and the mean move exactly; cells leaving the grid are dropped,
    /// cells entering it start empty (see the module docs). Returns the shift in cells
    /// `(east, north)`.
    pub fn recentre(&mut self, x_m: f64, y_m: f64) -> Result<(i64, i64)> {
        if !(x_m.is_finite() && y_m.is_finite()) {
            return Err(K2piError::out_of_range("recentre (x_m, y_m)", x_m + y_m, "finite"));
        }
        let c = self.cell_m;
        let w = self.width as i64;
        let sx = ((x_m - self.centre_x_m) / c).round().clamp(-(w as f64), w as f64) as i64;
        let sy = ((y_m - self.centre_y_m) / c).round().clamp(-(w as f64), w as f64) as i64;
        if sx == 0 && sy == 0 {
            return Ok((0, 0));
        }
        self.shift_cells(sx, sy);
        Ok((sx, sy))
    }

    /// The grid moved by `(sx, sy)` whole cells east and north (|s| ≤ width).
    fn shift_cells(&mut self, sx: i64, sy: i64) {
        let w = self.width;
        let cells = w * w;
        for a in 0..self.len {
            let s = self.slot_of_age(a);
            if let Some(p) = self.slots.get_mut(s * cells..(s + 1) * cells) {
                shift_plane(p, w, sx, sy, 0.0);
            }
            let full = &mut self.full[s];
            let mut keep = 0;
            for k in 0..full.len() {
                let (a, b) = full[k];
                if let Some((na, nb)) = shift_stretch(a as usize, b as usize, w, sx, sy) {
                    full[keep] = (na as u32, nb as u32);
                    keep += 1;
                }
            }
            full.truncate(keep);
            self.edges[s].retain_mut(|(c, _)| match shift_stretch(*c as usize, *c as usize + 1, w, sx, sy) {
                Some((n, _)) => {
                    *c = n as u32;
                    true
                }
                None => false,
            });
        }
        if !self.back_empty {
            shift_plane(&mut self.back, w, sx, sy, 0.0);
        }
        shift_plane(&mut self.counts, w, sx, sy, 0);
        shift_plane(&mut self.mean_db, w, sx, sy, f32::NAN);
        self.valid = self.mean_db.iter().filter(|v| !v.is_nan()).count();
        self.centre_x_m += sx as f64 * self.cell_m;
        self.centre_y_m += sy as f64 * self.cell_m;
    }
}

/// The mutable plane `a` and (if given, ≠ a) the plane `b` of the slots.
fn planes(slots: &mut [f32], cells: usize, a: usize, b: Option<usize>) -> (&mut [f32], Option<&[f32]>) {
    match b {
        Some(b) if b != a => {
            let (lo, hi) = (a.min(b), a.max(b));
            let (left, right) = slots.split_at_mut(hi * cells);
            let (pa, pb) = (&mut left[lo * cells..(lo + 1) * cells], &mut right[..cells]);
            if a < b { (pa, Some(&*pb)) } else { (pb, Some(&*pa)) }
        }
        _ => {
            let pa = slots.get_mut(a * cells..(a + 1) * cells).unwrap_or(&mut []);
            (pa, None)
        }
    }
}

/// One warped row's mask (`cnt`, W cells of row `base / W`): the runs of cells with mask
/// exactly 1 go to `full` and add 1 to `counts` (the row's counts); the other non-zero
/// cells to `edges`. Blocks of 16 that are all 0 or all 1 are decided at once.
fn split_mask_row(cnt: &[f32], base: usize, full: &mut Vec<(u32, u32)>, edges: &mut Vec<(u32, f32)>, counts: &mut [u16]) {
    let w = cnt.len();
    let mut open: Option<usize> = None;
    let mut close = |open: &mut Option<usize>, end: usize, full: &mut Vec<(u32, u32)>| {
        if let Some(a) = open.take() {
            full.push(((base + a) as u32, (base + end) as u32));
            if let Some(seg) = counts.get_mut(a..end) {
                seg.iter_mut().for_each(|c| *c = c.saturating_add(1));
            }
        }
    };
    let mut j = 0;
    while j < w {
        let blk = &cnt[j..(j + 16).min(w)];
        let (mut any, mut all_one) = (0u32, true);
        for &c in blk {
            any |= c.to_bits();
            all_one &= c == 1.0;
        }
        if any == 0 {
            close(&mut open, j, full);
        } else if all_one {
            open.get_or_insert(j);
        } else {
            for (t, &c) in blk.iter().enumerate() {
                if c == 1.0 {
                    open.get_or_insert(j + t);
                } else {
                    close(&mut open, j + t, full);
                    if c != 0.0 {
                        edges.push(((base + j + t) as u32, c));
                    }
                }
            }
        }
        j += blk.len();
    }
    close(&mut open, w, full);
}

/// One row of the pass: the new scan's warped power `acc` into its slot `s` and the running
/// sum `b` (`b = acc` when the newer stack was empty), and the mean `o` from `f + b` (`f` the
/// older stack's suffix, if any) and the counts `c`; returns the cells holding data.
fn fuse_row(acc: &[f32], s: &mut [f32], b: &mut [f32], f: Option<&[f32]>, c: &[u16], o: &mut [f32], back_empty: bool) -> usize {
    if back_empty {
        b.copy_from_slice(acc);
    } else {
        b.iter_mut().zip(acc).for_each(|(b, &a)| *b += a);
    }
    s.copy_from_slice(acc);
    match f {
        Some(f) => mean_row_front(f, b, c, o),
        None => mean_row(b, c, o),
    }
}

/// `(dB, holds data)` of a cell with power sum `v` and mask sum `m`, as `integrate_into`.
#[inline(always)]
fn mean_cell(v: f32, m: f32) -> (f32, bool) {
    let ok = m > 0.5;
    let a1 = if v > 1e-30 { v } else { 1e-30 };
    let c1 = if m > 1e-6 { m } else { 1e-6 };
    let db = fast_db(a1 / c1);
    (if ok { db } else { f32::NAN }, ok)
}

/// The mean row from the running sum and the counts (no suffix: the older stack is empty);
/// returns the cells holding data (edge cells are patched afterwards).
fn mean_row(b: &[f32], c: &[u16], o: &mut [f32]) -> usize {
    let mut n_ok = 0u32;
    for ((o, &v), &n) in o.iter_mut().zip(b).zip(c) {
        let (db, ok) = mean_cell(v, n as f32);
        n_ok += ok as u32;
        *o = db;
    }
    n_ok as usize
}

/// [`mean_row`] with the older stack's suffix `f` added to the running sum.
fn mean_row_front(f: &[f32], b: &[f32], c: &[u16], o: &mut [f32]) -> usize {
    let mut n_ok = 0u32;
    for (((o, &fv), &bv), &n) in o.iter_mut().zip(f).zip(b).zip(c) {
        let (db, ok) = mean_cell(fv + bv, n as f32);
        n_ok += ok as u32;
        *o = db;
    }
    n_ok as usize
}

/// The flat stretch `a..b` (one row of a W-wide grid) after the grid moved by `(sx, sy)`
/// cells east/north (content moves west/south: new `[i][j]` = old `[i − sy][j + sx]`), or
/// `None` if it left the grid.
fn shift_stretch(a: usize, b: usize, w: usize, sx: i64, sy: i64) -> Option<(usize, usize)> {
    let (row, ca, cb) = ((a / w) as i64, (a % w) as i64, (a % w + (b - a)) as i64);
    let (nr, na, nb) = (row + sy, (ca - sx).max(0), (cb - sx).min(w as i64));
    if nr < 0 || nr >= w as i64 || na >= nb {
        return None;
    }
    let base = nr as usize * w;
    Some((base + na as usize, base + nb as usize))
}

/// Shifts a W² plane as [`shift_stretch`], filling the cells that enter with `fill`.
fn shift_plane<T: Copy>(p: &mut [T], w: usize, sx: i64, sy: i64, fill: T) {
    let wi = w as i64;
    if sx.abs() >= wi || sy.abs() >= wi {
        p.fill(fill);
        return;
    }
    // Columns: new j takes old j + sx for j in ja..jb; rows in the order that reads each
    // source row before it is overwritten.
    let (ja, jb) = ((-sx).max(0) as usize, (wi - sx).min(wi) as usize);
    for k in 0..w {
        let i = if sy > 0 { w - 1 - k } else { k };
        let r = i as i64 - sy;
        let dst = i * w;
        if r < 0 || r >= wi {
            if let Some(row) = p.get_mut(dst..dst + w) {
                row.fill(fill);
            }
            continue;
        }
        let src = r as usize * w;
        let s0 = (ja as i64 + sx) as usize;
        p.copy_within(src + s0..src + s0 + (jb - ja), dst + ja);
        if let Some(row) = p.get_mut(dst..dst + w) {
            row[..ja].fill(fill);
            row[jb..].fill(fill);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{NaiveCell, check_cell_against_naive, naive_sums, stage_for_tests};
    use super::super::{ImageStage, ImageStageConfig};
    use super::*;
    use crate::rng::Rng;
    use std::f64::consts::TAU;

    /// Scan images of a 72² × 0.5 m stage (ranges 3–18 m) along a looping track with the
    /// cases the window must survive: missing-azimuth wedges, re-registered copies (small
    /// yaw corrections on the run path, one large on the gather path), a scan partly outside
    /// the grid, one wholly outside, and one 10¹² times brighter than the rest.
    fn scan_sequence(count: usize, bright: usize) -> (ImageStage, Vec<ScanImage>) {
        let (w, cell) = (72usize, 0.5);
        let (stage, r) = stage_for_tests(w, cell);
        let mut stage = ImageStage::new(&r[..60], ImageStageConfig { north_up: true, ..*stage.config() }).unwrap();
        let n = 360;
        let mut rng = Rng::new(77);
        let mut scans = Vec::new();
        for k in 0..count {
            let wedge = (37 * k) % 300;
            let keep: Vec<usize> = (0..n).filter(|a| !(k % 3 == 0 && (wedge..wedge + 15).contains(a))).collect();
            let az: Vec<f64> = keep.iter().map(|&a| a as f64 * TAU / n as f64).collect();
            let level = if k == bright { 120.0 } else { 0.0 };
            let power: Vec<f32> = (0..keep.len() * 60).map(|_| (level + 5.0 + 20.0 * rng.uniform()) as f32).collect();
            let s = k as f64 * 0.45;
            let mut pose = Pose2::new(5.0 * s.cos(), 3.0 * s.sin(), 0.3 + 0.004 * k as f64);
            if k % 11 == 7 {
                pose.x_m += 14.0; // partly outside the 36 m grid
            }
            if k % 13 == 9 {
                pose.y_m += 400.0; // wholly outside
            }
            let rows: Vec<Pose2> = (0..n).map(|a| Pose2::new(pose.x_m + 2.0 * (a as f64 / n as f64 - 0.5), pose.y_m, pose.yaw_rad + 0.005 * a as f64 / n as f64)).collect();
            let mut img = ScanImage::new(w);
            stage.scan_image_into(&az, &power, pose, &rows, &mut img).unwrap();
            let img = match k % 5 {
                1 => img.moved(img.world_from_radar().compose(&Pose2::new(0.2, -0.1, 0.003))),
                3 => img.moved(img.world_from_radar().compose(&Pose2::new(-0.1, 0.0, -0.01))),
                _ if k % 17 == 4 => img.moved(img.world_from_radar().compose(&Pose2::new(0.0, 0.0, 0.5))),
                _ => img,
            };
            scans.push(img);
        }
        (stage, scans)
    }

    /// Compares the window with the from-scratch integration of `set` (oldest first) in the
    /// integrator's frame: `integrate_into` (f32, same kernel) and the naive f64 sums, on the
    /// cells `select` picks. Returns (valid cells checked, worst dB error against the naive).
    fn check(integ: &mut SlidingScanIntegrator, stage: &mut ImageStage, set: &[&ScanImage], select: &dyn Fn(usize) -> bool, tag: &str) -> (usize, f64) {
        let w = integ.width();
        let frame = integ.image_from_world();
        let mut want = vec![0.0f32; w * w];
        stage.integrate_into(set, frame, &mut want).unwrap();
        let (ns, nc) = naive_sums(set, w, integ.cell_m(), frame);
        let (mut ps, mut ms) = (vec![0.0f32; w * w], vec![0.0f32; w * w]);
        integ.power_sums_into(&mut ps).unwrap();
        integ.mask_sums_into(&mut ms).unwrap();
        let got = integ.mean_db();
        let (mut valid, mut worst) = (0usize, 0.0f64);
        for k in (0..w * w).filter(|&k| select(k)) {
            match check_cell_against_naive(tag, k, ps[k] as f64, ms[k] as f64, got[k], ns[k], nc[k]) {
                NaiveCell::Threshold => {}
                NaiveCell::Valid(err) => {
                    valid += 1;
                    worst = worst.max(err);
                    assert!((got[k] - want[k]).abs() < 1e-4, "{tag} cell {k}: {} vs {} dB (integrate_into)", got[k], want[k]);
                }
                NaiveCell::Empty => assert!(want[k].is_nan(), "{tag} cell {k}: integrate_into gives {} where the naive mask sum is {}", want[k], nc[k]),
            }
        }
        (valid, worst)
    }

    /// After every push of 45 scans through a window of 4 (the window wraps 11 times, the
    /// suffix pass runs 10 times) the mean equals the from-scratch integration of the last 4:
    /// sums and mask sums within 1e-5 relative of the naive f64 warp, the mean within
    /// 5e-4 dB of it and 1e-4 dB of `integrate_into`, the same empty cells. The scan 10¹²
    /// times brighter (pushed 6th) leaves without a trace: a running sum that subtracted it
    /// would keep ≈ 10¹²·2⁻²⁴ ≈ 6·10⁴ of it in cells whose power is 3–300.
    #[test]
    fn sliding_window_equals_the_from_scratch_integration() {
        let window = 4;
        let (mut stage, scans) = scan_sequence(45, 5);
        let w = stage.config().width;
        let mut integ = SlidingScanIntegrator::new(w, stage.config().cell_m, window, 0.0, 0.0).unwrap();
        let mut worst = 0.0f64;
        for (k, s) in scans.iter().enumerate() {
            integ.push(s).unwrap();
            let lo = (k + 1).saturating_sub(window);
            let set: Vec<&ScanImage> = scans[lo..=k].iter().collect();
            assert_eq!(integ.scans(), set.len());
            let (valid, wd) = check(&mut integ, &mut stage, &set, &|_| true, &format!("push {k}"));
            assert!(valid > w * w / 10, "push {k}: only {valid} valid cells");
            assert!((integ.valid_fraction() * (w * w) as f64 - integ.mean_db().iter().filter(|v| !v.is_nan()).count() as f64).abs() < 0.5);
            worst = worst.max(wd);
        }
        assert_eq!(integ.pushed(), 45);
        eprintln!("worst {worst:.2e} dB");
        // Reset: empty, and the next pushes start a new window.
        integ.reset();
        assert!(integ.mean_db().iter().all(|v| v.is_nan()) && integ.scans() == 0);
        integ.push(&scans[0]).unwrap();
        check(&mut integ, &mut stage, &[&scans[0]], &|_| true, "after reset");
    }

    /// A window of one scan is that scan's warp.
    #[test]
    fn window_of_one() {
        let (mut stage, scans) = scan_sequence(6, 99);
        let mut integ = SlidingScanIntegrator::new(72, 0.5, 1, 1.0, -2.0).unwrap();
        for (k, s) in scans.iter().enumerate() {
            integ.push(s).unwrap();
            check(&mut integ, &mut stage, &[s], &|_| true, &format!("push {k}"));
        }
    }

    /// Re-centring by whole cells: right after the shift the cells that stayed in the grid
    /// hold the from-scratch mean of the window on the new grid and the cells that entered
    /// are empty; while the window refills, the entered cells hold the mean of the scans
    /// pushed since; after `window` pushes the whole grid is from-scratch again.
    #[test]
    fn recentre_shifts_exactly() {
        let window = 5;
        let (mut stage, scans) = scan_sequence(16, 99);
        let w = 72usize;
        let mut integ = SlidingScanIntegrator::new(w, 0.5, window, 0.0, 0.0).unwrap();
        for s in &scans[..8] {
            integ.push(s).unwrap();
        }
        for (target, shift) in [((3.2, -1.7), (6i64, -3i64)), ((-4.0, 2.3), (-8, 5))] {
            let (cx, cy) = integ.centre_m();
            let got = integ.recentre(cx + target.0, cy + target.1).unwrap();
            assert_eq!(got, shift);
            let (ncx, ncy) = integ.centre_m();
            assert!((ncx - cx - shift.0 as f64 * 0.5).abs() < 1e-12 && (ncy - cy - shift.1 as f64 * 0.5).abs() < 1e-12);
            let stayed = move |k: usize| {
                let (i, j) = ((k / w) as i64 - shift.1, (k % w) as i64 + shift.0);
                i >= 0 && j >= 0 && i < w as i64 && j < w as i64
            };
            let pushed_before = integ.pushed();
            let last = |n: usize| -> Vec<&ScanImage> { scans[n.saturating_sub(window)..n].iter().collect() };
            check(&mut integ, &mut stage, &last(pushed_before), &stayed, "just shifted");
            assert!((0..w * w).filter(|&k| !stayed(k)).all(|k| integ.mean_db()[k].is_nan()));
            for n in pushed_before + 1..=pushed_before + 4 {
                integ.push(&scans[n - 1]).unwrap();
                check(&mut integ, &mut stage, &last(n), &stayed, &format!("shifted, push {n}"));
                let since: Vec<&ScanImage> = scans[pushed_before..n].iter().collect();
                check(&mut integ, &mut stage, &since, &|k| !stayed(k), &format!("entered cells, push {n}"));
            }
        }
        assert_eq!(integ.recentre(integ.centre_m().0 + 0.1, integ.centre_m().1).unwrap(), (0, 0));
        // A shift beyond the grid empties it.
        integ.recentre(1e6, 0.0).unwrap();
        assert!(integ.mean_db().iter().all(|v| v.is_nan()));
        assert!(integ.recentre(f64::NAN, 0.0).is_err());
    }

    /// Bad input is an error naming it, and leaves the window as it was.
    #[test]
    fn bad_input_is_an_error() {
        assert!(SlidingScanIntegrator::new(7, 0.5, 3, 0.0, 0.0).is_err());
        assert!(SlidingScanIntegrator::new(8, 0.0, 3, 0.0, 0.0).is_err());
        assert!(SlidingScanIntegrator::new(8, 0.5, 0, 0.0, 0.0).is_err());
        assert!(SlidingScanIntegrator::new(8, 0.5, 3, f64::NAN, 0.0).is_err());
        let (_, scans) = scan_sequence(1, 99);
        let mut integ = SlidingScanIntegrator::new(72, 0.5, 3, 0.0, 0.0).unwrap();
        integ.push(&scans[0]).unwrap();
        let before = integ.mean_db().to_vec();
        let e = integ.push(&ScanImage::new(16)).unwrap_err().to_string();
        assert!(e.contains("scan"), "{e}");
        let e = integ.push(&scans[0].moved(Pose2::new(f64::INFINITY, 0.0, 0.0))).unwrap_err().to_string();
        assert!(e.contains("world_from_image"), "{e}");
        assert_eq!(integ.scans(), 1);
        assert!(integ.mean_db().iter().zip(&before).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert!(integ.mask_sums_into(&mut [0.0; 3]).is_err());
        assert!(integ.power_sums_into(&mut [0.0; 3]).is_err());
    }
}
