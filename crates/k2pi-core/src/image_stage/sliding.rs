//! The onboard integrator of scan images: per revolution one new [`ScanImage`] enters a
//! window of the last `window` scans and the oldest leaves; the window's mean in dB is
//! updated in one pass over the grid, at the same cost for every push.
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
//! - Power: the scans are grouped in blocks of `B = ⌈window / 2⌉` consecutive pushes. The
//!   window `[t − window + 1, t]` is then always (a) a suffix of an older block, (b) at most
//!   one whole block, (c) the prefix of the current block up to `t`. The prefix is a running
//!   sum `P`; the last whole block's sum `T` is the prefix it ended with; the suffix sums of a
//!   block (`S_j = Σ_{k ≥ j}` of its scans, in place of its scans' own planes) are computed
//!   one per push while the next block fills, the last of them at the latest one push before it is first needed
//!   (module tests check every case: windows 1–7, 9 and 10). The window sum is `P + T + S` with
//!   the terms that take part: a sum of exactly the window's contributions with ≤ `window`
//!   f32 additions, the from-scratch sum up to addition order, however long it runs,
//!   whatever left. Unlike a two-stack queue there is no burst: every push does one warp, one
//!   suffix step and one sum.
//! - Mask: where all four taps of a cell are valid a scan's mask is exactly 1; those cells
//!   are counted in an integer count per cell (`u8`: a window holds ≤ 255 scans; added and removed exactly). The other
//!   cells of a scan (the data's edges: the disc's rim, empty wedges, the gate) keep their
//!   fractional mask in a short per-scan list; after the pass those cells are recomputed
//!   from the integer count plus the fractions of the window's scans, summed from scratch
//!   in age order.
//!
//! # Storage: a torus
//! The planes are stored with a movable origin: logical cell `(i, j)` lives at
//! `((i + row0) mod W, (j + col0) mod W)`. Re-centring the grid by whole cells
//! ([`SlidingScanIntegrator::recentre`]) only moves the origin and empties the cells that
//! enter the grid (those that left are the same storage); the mean (kept in logical order)
//! is shifted once. Cells leaving the grid are dropped; the cells entering it start empty
//! and fill as scans are pushed (their counts say how many scans reached them; after
//! `window` pushes the whole grid is the from-scratch mean again).
//!
//! # Cost per push
//! One pass over the grid, row by row: the new scan's warped row (into its slot and the
//! running sum `P`), one suffix step (one plane += another, most pushes), the window sum and
//! its mean in dB, the counts (the new scan's full stretches in, the leaving scan's out);
//! then the edge cells. Memory: `2·B` f32 slot planes (`window` or `window + 1`), `P`, `T`,
//! one u8 grid, the mean.

use super::{AffineMap, ScanImage, mean_cell_db, warp_row_within};
use crate::error::{K2piError, Result};
use crate::pose::Pose2;

/// Which stored planes make up the window sum besides the prefix `P`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct WindowTerms {
    /// The slot holding the oldest scans' suffix sum, if any.
    suffix: Option<usize>,
    /// Whether the last whole block's total `T` takes part.
    total: bool,
}

/// The sliding-window integrator of scan images. See the module docs.
#[derive(Debug, Clone)]
pub struct SlidingScanIntegrator {
    width: usize,
    cell_m: f64,
    window: usize,
    /// Scans per block, `⌈window / 2⌉`.
    block: usize,
    centre_x_m: f64,
    centre_y_m: f64,
    /// The storage origin: logical cell `(i, j)` is stored at `((i + row0) mod W, (j + col0)
    /// mod W)` (every plane, count and list index below is a storage index).
    row0: usize,
    col0: usize,
    /// `2·block` planes: scan `t` (pushes since reset) in slot `t mod 2·block`; its warped
    /// power, or (once the next block fills) its block's suffix sum from it.
    slots: Vec<Vec<f32>>,
    /// Per slot: the scan's cells whose mask is exactly 1, as storage `a..b` stretches within
    /// one storage row, increasing.
    full: Vec<Vec<(u32, u32)>>,
    /// Per slot: the scan's cells with a fractional mask (storage index increasing, mask).
    edges: Vec<Vec<(u32, f32)>>,
    /// `P`: Σ of the current block's scans; `T`: Σ of the previous block's.
    prefix: Vec<f32>,
    total: Vec<f32>,
    /// The terms of the last push's window sum.
    terms: WindowTerms,
    /// Per cell: scans of the window whose mask is exactly 1 there.
    counts: Vec<u8>,
    /// Scratch: the fractional mask sums at the edge cells.
    frac: Vec<f32>,
    /// The mean in logical (row-major, north-up) order.
    mean_db: Vec<f32>,
    valid: usize,
    /// Row scratch: the new scan's warped power and mask (logical order), the edge cells'
    /// fractions (storage order, 0 between uses), the cursors into the older scans' edge
    /// lists.
    acc_row: Vec<f32>,
    cnt_row: Vec<f32>,
    frac_row: Vec<f32>,
    cursors: Vec<usize>,
    row_ends: Vec<usize>,
    /// The slots of the older scans in the window, oldest first.
    older_slots: Vec<usize>,
    /// The full stretches of the scan leaving in this push.
    leaving_full: Vec<(u32, u32)>,
    len: usize,
    pushed: usize,
}

impl SlidingScanIntegrator {
    /// An empty window of `window` scans (1..=255: 255 planes of 1024² are already 1 GB) on a `width`² grid (even, 4..=8192, the
    /// scan images' width) of `cell_m` cells centred at `(centre_x_m, centre_y_m)`.
    pub fn new(
        width: usize,
        cell_m: f64,
        window: usize,
        centre_x_m: f64,
        centre_y_m: f64,
    ) -> Result<Self> {
        if !(4..=8192).contains(&width) || !width.is_multiple_of(2) {
            return Err(K2piError::out_of_range(
                "width",
                width,
                "an even number in 4..=8192",
            ));
        }
        if !(cell_m.is_finite() && cell_m > 0.0) {
            return Err(K2piError::out_of_range("cell_m", cell_m, "> 0 and finite"));
        }
        if window == 0 || window > usize::from(u8::MAX) {
            return Err(K2piError::out_of_range("window", window, "1..=255 scans"));
        }
        if !(centre_x_m.is_finite() && centre_y_m.is_finite()) {
            return Err(K2piError::out_of_range(
                "centre",
                centre_x_m + centre_y_m,
                "finite (x_m, y_m)",
            ));
        }
        let cells = width * width;
        let block = window.div_ceil(2);
        Ok(Self {
            width,
            cell_m,
            window,
            block,
            centre_x_m,
            centre_y_m,
            row0: 0,
            col0: 0,
            slots: vec![vec![0.0; cells]; 2 * block],
            full: vec![Vec::new(); 2 * block],
            edges: vec![Vec::new(); 2 * block],
            prefix: vec![0.0; cells],
            total: vec![0.0; cells],
            terms: WindowTerms::default(),
            counts: vec![0; cells],
            frac: vec![0.0; cells],
            mean_db: vec![f32::NAN; cells],
            valid: 0,
            acc_row: vec![0.0; width],
            cnt_row: vec![0.0; width],
            frac_row: vec![0.0; width],
            cursors: Vec::with_capacity(window),
            row_ends: Vec::with_capacity(window),
            older_slots: Vec::with_capacity(window),
            leaving_full: Vec::new(),
            len: 0,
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
        self.len = 0;
        self.pushed = 0;
        self.terms = WindowTerms::default();
        self.counts.fill(0);
        self.mean_db.fill(f32::NAN);
        self.valid = 0;
        self.full.iter_mut().for_each(Vec::clear);
        self.edges.iter_mut().for_each(Vec::clear);
    }

    /// The slot of scan `t` (pushes since reset).
    fn slot_of(&self, t: usize) -> usize {
        t % (2 * self.block)
    }

    /// For the push of scan `t`: the terms of its window sum, and the suffix step it does
    /// (`slot d += slot s`, turning the previous block into suffix sums from its end).
    ///
    /// With `t = b·B + p`, the window holds `older = min(window − 1 − p, b·B)` scans before
    /// the current block; they start at scan `t − p − older`, in block `b − 1` (`older ≤
    /// B`) or `b − 2`. Block `b − 1`'s suffix from position `j` is computed at push
    /// `p = B − 1 − j` of block `b` (`j = B − 2 … 1`; `j = B − 1` is the scan itself, `j = 0`
    /// is `T`), and first needed at `p = j + window − 1 − B ≥ B − 1 − j` (as `2B ≥ window`).
    fn plan(&self, t: usize) -> (WindowTerms, Option<(usize, usize)>) {
        let bsz = self.block;
        let (b, p) = (t / bsz, t % bsz);
        let older = (self.window - 1 - p).min(b * bsz);
        let terms = WindowTerms {
            suffix: (older != 0 && older != bsz).then(|| self.slot_of(t - p - older)),
            total: older >= bsz,
        };
        let step = (b >= 1 && p >= 1 && p + 2 <= bsz).then(|| {
            let first = (b - 1) * bsz + (bsz - 1 - p);
            (self.slot_of(first), self.slot_of(first + 1))
        });
        (terms, step)
    }

    /// Adds the newest scan (warped into the grid now); when the window is full the oldest
    /// leaves first. Updates [`Self::mean_db`]. Allocates only while the per-scan lists grow.
    pub fn push(&mut self, scan: &ScanImage) -> Result<()> {
        self.check_scan(scan)?;
        self.push_checked(scan);
        Ok(())
    }

    /// [`Self::recentre`] on `(x_m, y_m)` and [`Self::push`] in one pass: the grid follows the
    /// vehicle at every revolution for the price of emptying the cells that enter (the mean
    /// is rewritten by the push anyway). Returns the shift in cells `(east, north)`. On an
    /// error nothing has changed.
    pub fn push_at(&mut self, scan: &ScanImage, x_m: f64, y_m: f64) -> Result<(i64, i64)> {
        self.check_scan(scan)?;
        let (sx, sy) = self.shift_to(x_m, y_m)?;
        if (sx, sy) != (0, 0) {
            self.shift_cells(sx, sy, false);
        }
        self.push_checked(scan);
        Ok((sx, sy))
    }

    /// The errors of [`Self::push`]: a scan of another width, a non-finite pose.
    fn check_scan(&self, scan: &ScanImage) -> Result<()> {
        let w = self.width;
        if scan.width != w || scan.linear.len() != w * w {
            return Err(K2piError::shape(
                "scan",
                format!("a {w}x{w} scan image (the integrator's width)"),
                format!("{}x{}", scan.width, scan.width),
            ));
        }
        if let Some(index) = scan
            .world_from_image()
            .to_array()
            .iter()
            .position(|v| !v.is_finite())
        {
            return Err(K2piError::NonFinite {
                what: "scan.world_from_image".into(),
                index,
            });
        }
        Ok(())
    }

    /// [`Self::push`] of a checked scan: cannot fail. The pass runs compiled for the widest
    /// instruction set the CPU has ([`crate::simd::dispatch`]; the same bits on every level,
    /// tested).
    fn push_checked(&mut self, scan: &ScanImage) {
        crate::simd::dispatch_inline(#[inline(always)] || self.push_pass(scan));
    }

    /// [`Self::push_checked`], inlined into each level's version of the dispatch.
    #[inline(always)]
    fn push_pass(&mut self, scan: &ScanImage) {
        let w = self.width;
        let map = AffineMap::new(
            w,
            self.cell_m,
            &self.image_from_world().compose(&scan.world_from_image()),
        );
        let t = self.pushed;
        let (terms, step) = self.plan(t);
        let ring = 2 * self.block;
        let slot = self.slot_of(t);
        // The leaving scan's full stretches (its counts come off in the pass); its edges go.
        self.leaving_full.clear();
        if self.len == self.window {
            let leaving = self.slot_of(t - self.window);
            std::mem::swap(&mut self.leaving_full, &mut self.full[leaving]);
            self.edges[leaving].clear();
        }
        let older = self.len.min(self.window - 1);
        let first_of_block = t.is_multiple_of(self.block);
        if first_of_block {
            std::mem::swap(&mut self.prefix, &mut self.total);
        }
        let Self {
            slots,
            full: fulls,
            edges: edge_lists,
            prefix,
            total,
            counts,
            mean_db,
            acc_row,
            cnt_row,
            frac_row,
            cursors,
            row_ends,
            older_slots,
            leaving_full,
            row0,
            col0,
            ..
        } = self;
        let (row0, col0) = (*row0, *col0);
        let mut new_plane = std::mem::take(&mut slots[slot]);
        let mut full = std::mem::take(&mut fulls[slot]);
        let mut edges = std::mem::take(&mut edge_lists[slot]);
        full.clear();
        edges.clear();
        let mut step_plane = step.map(|(d, s)| (d, std::mem::take(&mut slots[d]), s));
        let mut leaving = leaving_full.iter().peekable();
        // Per older scan (age order: scans t − older … t − 1), the cursor into its edge list.
        older_slots.clear();
        older_slots.extend((0..older).map(|a| (t - older + a) % ring));
        cursors.clear();
        cursors.resize(older, 0);
        row_ends.clear();
        row_ends.resize(older, 0);
        let total_plane: Option<&[f32]> = terms.total.then_some(&total[..]);
        let mut valid = 0usize;
        for r in 0..w {
            let i = (r + w - row0) % w;
            let base = r * w;
            let row = base..base + w;
            acc_row.fill(0.0);
            cnt_row.fill(0.0);
            warp_row_within(
                &scan.linear,
                w,
                Some(scan),
                None,
                scan.reach_px,
                &map,
                i,
                acc_row,
                cnt_row,
            );
            // The storage row is the logical row turned by `col0`: two segments, storage
            // `lo..hi` holding logical `l..`, in storage order (so the lists stay sorted).
            let segs = [(0, col0, w - col0), (col0, w, 0)];
            let segs = segs.iter().filter(|&&(lo, hi, _)| lo < hi);
            let (Some(s_row), Some(p_row), Some(c_row)) = (
                new_plane.get_mut(row.clone()),
                prefix.get_mut(row.clone()),
                counts.get_mut(row.clone()),
            ) else {
                break;
            };
            let new_edges = edges.len();
            for &(lo, hi, l) in segs.clone() {
                let (acc, cnt) = (&acc_row[l..l + hi - lo], &cnt_row[l..l + hi - lo]);
                s_row[lo..hi].copy_from_slice(acc);
                if first_of_block {
                    p_row[lo..hi].copy_from_slice(acc);
                } else {
                    p_row[lo..hi]
                        .iter_mut()
                        .zip(acc)
                        .for_each(|(p, &a)| *p += a);
                }
                split_mask_row(cnt, base + lo, &mut full, &mut edges, &mut c_row[lo..hi]);
            }
            // The suffix step, before the sum (which may read the slot it wrote).
            if let Some((_, d, s)) = step_plane.as_mut()
                && let (Some(d_row), Some(s_row)) =
                    (d.get_mut(row.clone()), slots[*s].get(row.clone()))
            {
                d_row.iter_mut().zip(s_row).for_each(|(d, &s)| *d += s);
            }
            let suffix_row: Option<&[f32]> = terms.suffix.and_then(|s| match step_plane.as_ref() {
                Some((d, plane, _)) if *d == s => plane.get(row.clone()),
                _ => slots[s].get(row.clone()),
            });
            let t_row = total_plane.and_then(|tp| tp.get(row.clone()));
            while let Some(&&(a, b)) = leaving.peek() {
                if a as usize >= base + w {
                    break;
                }
                leaving.next();
                if let Some(seg) = c_row
                    .get_mut((a as usize).saturating_sub(base)..(b as usize).saturating_sub(base))
                {
                    seg.iter_mut().for_each(|c| *c = c.saturating_sub(1));
                }
            }
            let p_row: &[f32] = p_row;
            let c_row: &[u8] = c_row;
            let Some(out) = mean_db.get_mut(i * w..i * w + w) else {
                break;
            };
            for &(lo, hi, l) in segs {
                let (t_part, s_part) = (t_row.map(|r| &r[lo..hi]), suffix_row.map(|r| &r[lo..hi]));
                valid += mean_row(
                    &p_row[lo..hi],
                    t_part,
                    s_part,
                    &c_row[lo..hi],
                    &mut out[l..l + hi - lo],
                );
            }
            // The row's edge cells: integer count + the window's fractions (age order).
            let end = base + w;
            // This row's entries of each older scan: cursor..row_end (a few per row).
            for ((cur, to), &s) in cursors
                .iter()
                .zip(row_ends.iter_mut())
                .zip(older_slots.iter())
            {
                let list = &edge_lists[s];
                let n = list.get(*cur..).map_or(0, |l| {
                    l.iter().take_while(|&&(c, _)| (c as usize) < end).count()
                });
                *to = cur + n;
                for &(c, m) in list.get(*cur..*to).unwrap_or(&[]) {
                    if let Some(f) = frac_row.get_mut((c as usize).wrapping_sub(base)) {
                        *f += m;
                    }
                }
            }
            for &(c, m) in edges.get(new_edges..).unwrap_or(&[]) {
                if let Some(f) = frac_row.get_mut((c as usize).wrapping_sub(base)) {
                    *f += m;
                }
            }
            let mut adjust = 0i64;
            let mut patch = |list: &[(u32, f32)], frac_row: &mut [f32], out: &mut [f32]| {
                for &(c, _) in list {
                    let j = (c as usize).wrapping_sub(base);
                    let (Some(f), Some(&n), Some(&pv), Some(o)) = (
                        frac_row.get_mut(j),
                        c_row.get(j),
                        p_row.get(j),
                        out.get_mut((j + w - col0) % w),
                    ) else {
                        continue;
                    };
                    if f.is_nan() {
                        continue; // already patched (an edge of several scans)
                    }
                    let v = window_sum(
                        pv,
                        t_row.and_then(|tr| tr.get(j)).copied(),
                        suffix_row.and_then(|sr| sr.get(j)).copied(),
                    );
                    let (db, ok) = mean_cell_db(v, n as f32 + *f);
                    adjust += ok as i64 - (n > 0) as i64;
                    *o = db;
                    *f = f32::NAN;
                }
            };
            for ((&cur, &to), &s) in cursors.iter().zip(row_ends.iter()).zip(older_slots.iter()) {
                patch(edge_lists[s].get(cur..to).unwrap_or(&[]), frac_row, out);
            }
            patch(edges.get(new_edges..).unwrap_or(&[]), frac_row, out);
            valid = (valid as i64 + adjust).max(0) as usize;
            for ((cur, &to), &s) in cursors
                .iter_mut()
                .zip(row_ends.iter())
                .zip(older_slots.iter())
            {
                for &(c, _) in edge_lists[s].get(*cur..to).unwrap_or(&[]) {
                    if let Some(f) = frac_row.get_mut((c as usize).wrapping_sub(base)) {
                        *f = 0.0;
                    }
                }
                *cur = to;
            }
            for &(c, _) in edges.get(new_edges..).unwrap_or(&[]) {
                if let Some(f) = frac_row.get_mut((c as usize).wrapping_sub(base)) {
                    *f = 0.0;
                }
            }
        }
        slots[slot] = new_plane;
        if let Some((d, plane, _)) = step_plane {
            slots[d] = plane;
        }
        fulls[slot] = full;
        edge_lists[slot] = edges;
        self.terms = terms;
        self.len = older + 1;
        self.pushed += 1;
        self.valid = valid;
    }

    /// `frac` at every edge cell of the window's scans ← the sum of their fractional masks
    /// there, in age order (oldest first), from scratch.
    fn sum_edge_fractions(&mut self) {
        let ring = 2 * self.block;
        let first = self.pushed - self.len;
        for t in first..self.pushed {
            for &(c, _) in &self.edges[t % ring] {
                if let Some(f) = self.frac.get_mut(c as usize) {
                    *f = 0.0;
                }
            }
        }
        for t in first..self.pushed {
            for &(c, m) in &self.edges[t % ring] {
                if let Some(f) = self.frac.get_mut(c as usize) {
                    *f += m;
                }
            }
        }
    }

    /// The storage index of logical cell `k`.
    fn storage_of(&self, k: usize) -> usize {
        let w = self.width;
        ((k / w + self.row0) % w) * w + (k % w + self.col0) % w
    }

    /// The logical index of storage cell `c`.
    fn logical_of(&self, c: usize) -> usize {
        let w = self.width;
        ((c / w + w - self.row0) % w) * w + (c % w + w - self.col0) % w
    }

    /// The window's mask sum per cell (`Σ m_k`; a cell holds data where it exceeds 0.5) into
    /// `out` (W², logical order). Allocates nothing.
    pub fn mask_sums_into(&mut self, out: &mut [f32]) -> Result<()> {
        if out.len() != self.counts.len() {
            return Err(K2piError::shape(
                "out",
                format!("{} cells", self.counts.len()),
                format!("{}", out.len()),
            ));
        }
        self.sum_edge_fractions();
        let w = self.width;
        for (r, c_row) in self.counts.chunks_exact(w).enumerate() {
            let i = (r + w - self.row0) % w;
            if let Some(o_row) = out.get_mut(i * w..i * w + w) {
                for (j, o) in o_row.iter_mut().enumerate() {
                    *o = c_row.get((j + self.col0) % w).copied().unwrap_or(0) as f32;
                }
            }
        }
        let ring = 2 * self.block;
        for t in self.pushed - self.len..self.pushed {
            for &(c, _) in &self.edges[t % ring] {
                let c = c as usize;
                if let (Some(o), Some(&n), Some(&f)) = (
                    out.get_mut(self.logical_of(c)),
                    self.counts.get(c),
                    self.frac.get(c),
                ) {
                    *o = n as f32 + f;
                }
            }
        }
        Ok(())
    }

    /// The window's power sum per cell (`Σ v_k`, linear) into `out` (W², logical order).
    pub fn power_sums_into(&self, out: &mut [f32]) -> Result<()> {
        let cells = self.counts.len();
        if out.len() != cells {
            return Err(K2piError::shape(
                "out",
                format!("{cells} cells"),
                format!("{}", out.len()),
            ));
        }
        if self.len == 0 {
            out.fill(0.0);
            return Ok(());
        }
        let total = self.terms.total.then_some(&self.total[..]);
        let suffix = self
            .terms
            .suffix
            .and_then(|s| self.slots.get(s))
            .map(|p| &p[..]);
        for (k, o) in out.iter_mut().enumerate() {
            let c = self.storage_of(k);
            let p = self.prefix.get(c).copied().unwrap_or(0.0);
            *o = window_sum(
                p,
                total.and_then(|t| t.get(c)).copied(),
                suffix.and_then(|s| s.get(c)).copied(),
            );
        }
        Ok(())
    }

    /// Shifts the grid by whole cells so that its centre is the nearest to `(x_m, y_m)`:
    /// every sum, count, list and the mean move exactly; cells leaving the grid are dropped,
    /// cells entering it start empty (see the module docs). Returns the shift in cells
    /// `(east, north)`.
    pub fn recentre(&mut self, x_m: f64, y_m: f64) -> Result<(i64, i64)> {
        let (sx, sy) = self.shift_to(x_m, y_m)?;
        if (sx, sy) != (0, 0) {
            self.shift_cells(sx, sy, true);
        }
        Ok((sx, sy))
    }

    /// The whole-cell shift `(east, north)` that brings the centre nearest to `(x_m, y_m)`
    /// (clamped to ± width: beyond that the grid empties anyway).
    fn shift_to(&self, x_m: f64, y_m: f64) -> Result<(i64, i64)> {
        if !(x_m.is_finite() && y_m.is_finite()) {
            return Err(K2piError::out_of_range(
                "recentre (x_m, y_m)",
                x_m + y_m,
                "finite",
            ));
        }
        let c = self.cell_m;
        let w = self.width as f64;
        let sx = ((x_m - self.centre_x_m) / c).round().clamp(-w, w) as i64;
        let sy = ((y_m - self.centre_y_m) / c).round().clamp(-w, w) as i64;
        Ok((sx, sy))
    }

    /// The grid moved by `(sx, sy)` whole cells east and north (|s| ≤ width): new logical
    /// `[i][j]` = old `[i − sy][j + sx]`, i.e. the storage origin moves by `(−sy, +sx)`; the
    /// storage of the cells entering the grid (which held cells that left) is emptied. The
    /// mean (logical order) moves too if `shift_mean` (else the caller rewrites it).
    fn shift_cells(&mut self, sx: i64, sy: i64, shift_mean: bool) {
        let w = self.width;
        let wi = w as i64;
        if sx.abs() >= wi || sy.abs() >= wi {
            for p in self
                .slots
                .iter_mut()
                .chain([&mut self.prefix, &mut self.total])
            {
                p.fill(0.0);
            }
            self.counts.fill(0);
            self.full.iter_mut().for_each(Vec::clear);
            self.edges.iter_mut().for_each(Vec::clear);
            self.mean_db.fill(f32::NAN);
            self.valid = 0;
        } else {
            self.row0 = (self.row0 as i64 - sy).rem_euclid(wi) as usize;
            self.col0 = (self.col0 as i64 + sx).rem_euclid(wi) as usize;
            // The entering logical rows / columns, and their storage ranges (≤ 2 each).
            let (ra, rn) = if sy >= 0 {
                (0, sy as usize)
            } else {
                ((wi + sy) as usize, (-sy) as usize)
            };
            let (ca, cn) = if sx <= 0 {
                (0, (-sx) as usize)
            } else {
                ((wi - sx) as usize, sx as usize)
            };
            let rows = wrapped((ra + self.row0) % w, rn, w);
            let cols = wrapped((ca + self.col0) % w, cn, w);
            for p in self
                .slots
                .iter_mut()
                .chain([&mut self.prefix, &mut self.total])
            {
                clear_cells(p, w, &rows, &cols, 0.0);
            }
            clear_cells(&mut self.counts, w, &rows, &cols, 0);
            let cleared_row = |r: usize| rows.iter().any(|&(a, b)| (a..b).contains(&r));
            // The cleared columns as ≤ 2 increasing ranges; a stretch minus them is ≤ 3 pieces.
            let mut gaps = [(w, w); 2];
            for (g, &c) in gaps.iter_mut().zip(&cols) {
                *g = c;
            }
            gaps.sort_unstable();
            // Rebuilt in a scratch list (the leaving scan's, unused between pushes).
            let mut kept = std::mem::take(&mut self.leaving_full);
            for full in &mut self.full {
                kept.clear();
                for &(a, b) in full.iter() {
                    let (a, b) = (a as usize, b as usize);
                    let (r, mut lo, hi) = (a / w, a % w, a % w + (b - a));
                    if cleared_row(r) {
                        continue;
                    }
                    for &(g0, g1) in &gaps {
                        if lo < hi.min(g0) {
                            kept.push(((r * w + lo) as u32, (r * w + hi.min(g0)) as u32));
                        }
                        lo = lo.max(g1);
                    }
                    if lo < hi {
                        kept.push(((r * w + lo) as u32, (r * w + hi) as u32));
                    }
                }
                std::mem::swap(full, &mut kept);
            }
            kept.clear();
            self.leaving_full = kept;
            for edges in &mut self.edges {
                edges.retain(|&(c, _)| {
                    let (r, j) = (c as usize / w, c as usize % w);
                    !cleared_row(r) && !cols.iter().any(|&(a, b)| (a..b).contains(&j))
                });
            }
            if shift_mean {
                shift_plane(&mut self.mean_db, w, sx, sy, f32::NAN);
                self.valid = self.mean_db.iter().filter(|v| !v.is_nan()).count();
            }
        }
        self.centre_x_m += sx as f64 * self.cell_m;
        self.centre_y_m += sy as f64 * self.cell_m;
    }
}

/// The storage ranges of `n` consecutive indices from storage index `start` on a ring of `w`.
fn wrapped(start: usize, n: usize, w: usize) -> Vec<(usize, usize)> {
    match n {
        0 => Vec::new(),
        _ if start + n <= w => vec![(start, start + n)],
        _ => vec![(start, w), (0, start + n - w)],
    }
}

/// Sets the cells of the storage `rows` (whole rows) and `cols` (in every row) to `v`.
fn clear_cells<T: Copy>(
    p: &mut [T],
    w: usize,
    rows: &[(usize, usize)],
    cols: &[(usize, usize)],
    v: T,
) {
    for &(a, b) in rows {
        if let Some(seg) = p.get_mut(a * w..b * w) {
            seg.fill(v);
        }
    }
    if cols.is_empty() {
        return;
    }
    for row in p.chunks_exact_mut(w) {
        for &(a, b) in cols {
            if let Some(seg) = row.get_mut(a..b) {
                seg.fill(v);
            }
        }
    }
}

/// The window sum of a cell: the prefix, plus the block total and the suffix that take part.
#[inline(always)]
fn window_sum(p: f32, t: Option<f32>, s: Option<f32>) -> f32 {
    let mut v = p;
    if let Some(t) = t {
        v += t;
    }
    if let Some(s) = s {
        v += s;
    }
    v
}

/// One warped row's mask (`cnt`, W cells of storage row `base / W`): the runs of cells with
/// mask exactly 1 go to `full` and add 1 to `counts` (the row's counts); the other non-zero
/// cells to `edges`. Blocks of 16 that are all 0 or all 1 are decided at once.
#[inline(always)]
fn split_mask_row(
    cnt: &[f32],
    base: usize,
    full: &mut Vec<(u32, u32)>,
    edges: &mut Vec<(u32, f32)>,
    counts: &mut [u8],
) {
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

/// The mean row `o` from the window sum `p (+ t) (+ s)` and the counts `c` (edge cells are
/// patched afterwards); returns the cells holding data.
#[inline(always)]
fn mean_row(p: &[f32], t: Option<&[f32]>, s: Option<&[f32]>, c: &[u8], o: &mut [f32]) -> usize {
    match (t, s) {
        (None, None) => mean_row_of::<false, false>(p, p, p, c, o),
        (Some(t), None) => mean_row_of::<true, false>(p, t, p, c, o),
        (None, Some(s)) => mean_row_of::<false, true>(p, p, s, c, o),
        (Some(t), Some(s)) => mean_row_of::<true, true>(p, t, s, c, o),
    }
}

/// [`mean_row`] for one combination of terms (`T`, `S`: whether `t`, `s` are added), so that
/// each is one vectorised loop.
#[inline(always)]
fn mean_row_of<const T: bool, const S: bool>(
    p: &[f32],
    t: &[f32],
    s: &[f32],
    c: &[u8],
    o: &mut [f32],
) -> usize {
    let mut n_ok = 0u32;
    for ((((o, &pv), &tv), &sv), &n) in o.iter_mut().zip(p).zip(t).zip(s).zip(c) {
        let v = window_sum(pv, T.then_some(tv), S.then_some(sv));
        let (db, ok) = mean_cell_db(v, n as f32);
        n_ok += ok as u32;
        *o = db;
    }
    n_ok as usize
}

/// Shifts a W² plane (new `[i][j]` = old `[i − sy][j + sx]`), filling the cells that enter with `fill`.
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
        let mut stage = ImageStage::new(
            &r[..60],
            ImageStageConfig {
                north_up: true,
                ..*stage.config()
            },
        )
        .unwrap();
        let n = 360;
        let mut rng = Rng::new(77);
        let mut scans = Vec::new();
        for k in 0..count {
            let wedge = (37 * k) % 300;
            let keep: Vec<usize> = (0..n)
                .filter(|a| !(k % 3 == 0 && (wedge..wedge + 15).contains(a)))
                .collect();
            let az: Vec<f64> = keep.iter().map(|&a| a as f64 * TAU / n as f64).collect();
            let level = if k == bright { 120.0 } else { 0.0 };
            let power: Vec<f32> = (0..keep.len() * 60)
                .map(|_| (level + 5.0 + 20.0 * rng.uniform()) as f32)
                .collect();
            let s = k as f64 * 0.45;
            let mut pose = Pose2::new(5.0 * s.cos(), 3.0 * s.sin(), 0.3 + 0.004 * k as f64);
            if k % 11 == 7 {
                pose.x_m += 14.0; // partly outside the 36 m grid
            }
            if k % 13 == 9 {
                pose.y_m += 400.0; // wholly outside
            }
            let rows: Vec<Pose2> = (0..n)
                .map(|a| {
                    Pose2::new(
                        pose.x_m + 2.0 * (a as f64 / n as f64 - 0.5),
                        pose.y_m,
                        pose.yaw_rad + 0.005 * a as f64 / n as f64,
                    )
                })
                .collect();
            let mut img = ScanImage::new(w);
            stage
                .scan_image_into(&az, &power, pose, &rows, &mut img)
                .unwrap();
            let img = match k % 5 {
                1 => img.moved(
                    img.world_from_radar()
                        .compose(&Pose2::new(0.2, -0.1, 0.003)),
                ),
                3 => img.moved(
                    img.world_from_radar()
                        .compose(&Pose2::new(-0.1, 0.0, -0.01)),
                ),
                _ if k % 17 == 4 => {
                    img.moved(img.world_from_radar().compose(&Pose2::new(0.0, 0.0, 0.5)))
                }
                _ => img,
            };
            scans.push(img);
        }
        (stage, scans)
    }

    /// Compares the window with the from-scratch integration of `set` (oldest first) in the
    /// integrator's frame: `integrate_into` (f32, same kernel) and the naive f64 sums, on the
    /// cells `select` picks. Returns (valid cells checked, worst dB error against the naive).
    fn check(
        integ: &mut SlidingScanIntegrator,
        stage: &mut ImageStage,
        set: &[&ScanImage],
        select: &dyn Fn(usize) -> bool,
        tag: &str,
    ) -> (usize, f64) {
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
            match check_cell_against_naive(tag, k, ps[k] as f64, ms[k] as f64, got[k], ns[k], nc[k])
            {
                NaiveCell::Threshold => {}
                NaiveCell::Valid(err) => {
                    valid += 1;
                    worst = worst.max(err);
                    assert!(
                        (got[k] - want[k]).abs() < 1e-4,
                        "{tag} cell {k}: {} vs {} dB (integrate_into)",
                        got[k],
                        want[k]
                    );
                }
                NaiveCell::Empty => assert!(
                    want[k].is_nan(),
                    "{tag} cell {k}: integrate_into gives {} where the naive mask sum is {}",
                    want[k],
                    nc[k]
                ),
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
        let mut integ =
            SlidingScanIntegrator::new(w, stage.config().cell_m, window, 0.0, 0.0).unwrap();
        let mut worst = 0.0f64;
        for (k, s) in scans.iter().enumerate() {
            integ.push(s).unwrap();
            let lo = (k + 1).saturating_sub(window);
            let set: Vec<&ScanImage> = scans[lo..=k].iter().collect();
            assert_eq!(integ.scans(), set.len());
            let (valid, wd) = check(
                &mut integ,
                &mut stage,
                &set,
                &|_| true,
                &format!("push {k}"),
            );
            assert!(valid > w * w / 10, "push {k}: only {valid} valid cells");
            assert!(
                (integ.valid_fraction() * (w * w) as f64
                    - integ.mean_db().iter().filter(|v| !v.is_nan()).count() as f64)
                    .abs()
                    < 0.5
            );
            worst = worst.max(wd);
        }
        assert_eq!(integ.pushed(), 45);
        eprintln!("worst {worst:.2e} dB");
        // Reset: empty, and the next pushes start a new window.
        integ.reset();
        assert!(integ.mean_db().iter().all(|v| v.is_nan()) && integ.scans() == 0);
        integ.push(&scans[0]).unwrap();
        check(
            &mut integ,
            &mut stage,
            &[&scans[0]],
            &|_| true,
            "after reset",
        );
    }

    /// Every window length, odd and even (blocks of 1, 2, 3, 4 and 5 scans: every way the
    /// window splits into suffix, total and prefix, and every suffix step): after each of 26
    /// pushes the mean equals the from-scratch integration of the last `window` scans.
    #[test]
    fn every_window_length_is_exact() {
        let (mut stage, scans) = scan_sequence(26, 99);
        let w = stage.config().width;
        for window in [2, 3, 5, 6, 7, 9, 10] {
            let mut integ =
                SlidingScanIntegrator::new(w, stage.config().cell_m, window, 0.3, -0.2).unwrap();
            for (k, s) in scans.iter().enumerate() {
                integ.push(s).unwrap();
                let set: Vec<&ScanImage> =
                    scans[(k + 1).saturating_sub(window)..=k].iter().collect();
                assert_eq!(integ.scans(), set.len());
                let (valid, _) = check(
                    &mut integ,
                    &mut stage,
                    &set,
                    &|_| true,
                    &format!("window {window}, push {k}"),
                );
                assert!(
                    valid > w * w / 10,
                    "window {window}, push {k}: only {valid} valid cells"
                );
            }
        }
    }

    /// A window of one scan is that scan's warp.
    #[test]
    fn window_of_one() {
        let (mut stage, scans) = scan_sequence(6, 99);
        let mut integ = SlidingScanIntegrator::new(72, 0.5, 1, 1.0, -2.0).unwrap();
        for (k, s) in scans.iter().enumerate() {
            integ.push(s).unwrap();
            check(
                &mut integ,
                &mut stage,
                &[s],
                &|_| true,
                &format!("push {k}"),
            );
        }
    }

    /// Re-centring by whole cells: right after the shift the cells that stayed in the grid
    /// hold the from-scratch mean of the window on the new grid and the cells that entered
    /// are empty; while the window refills, the entered cells hold the mean of the scans
    /// pushed since; after `window` pushes the whole grid is from-scratch again.
    /// Windows of 5, 4 and 3 (the shifts land at different block positions), three shifts
    /// in a row so that the storage origin wraps.
    #[test]
    fn recentre_shifts_exactly() {
        for window in [5usize, 4, 3] {
            let (mut stage, scans) = scan_sequence(20, 99);
            let w = 72usize;
            let mut integ = SlidingScanIntegrator::new(w, 0.5, window, 0.0, 0.0).unwrap();
            for s in &scans[..8] {
                integ.push(s).unwrap();
            }
            for (target, shift) in [
                ((3.2, -1.7), (6i64, -3i64)),
                ((-4.0, 2.3), (-8, 5)),
                ((-20.2, -30.0), (-40, -60)),
            ] {
                let (cx, cy) = integ.centre_m();
                let got = integ.recentre(cx + target.0, cy + target.1).unwrap();
                assert_eq!(got, shift);
                let (ncx, ncy) = integ.centre_m();
                assert!(
                    (ncx - cx - shift.0 as f64 * 0.5).abs() < 1e-12
                        && (ncy - cy - shift.1 as f64 * 0.5).abs() < 1e-12
                );
                let stayed = move |k: usize| {
                    let (i, j) = ((k / w) as i64 - shift.1, (k % w) as i64 + shift.0);
                    i >= 0 && j >= 0 && i < w as i64 && j < w as i64
                };
                let pushed_before = integ.pushed();
                let last = |n: usize| -> Vec<&ScanImage> {
                    scans[n.saturating_sub(window)..n].iter().collect()
                };
                check(
                    &mut integ,
                    &mut stage,
                    &last(pushed_before),
                    &stayed,
                    "just shifted",
                );
                assert!(
                    (0..w * w)
                        .filter(|&k| !stayed(k))
                        .all(|k| integ.mean_db()[k].is_nan())
                );
                for n in pushed_before + 1..=pushed_before + 4 {
                    integ.push(&scans[n - 1]).unwrap();
                    check(
                        &mut integ,
                        &mut stage,
                        &last(n),
                        &stayed,
                        &format!("shifted, push {n}"),
                    );
                    let since: Vec<&ScanImage> = scans
                        [pushed_before.max(n.saturating_sub(window))..n]
                        .iter()
                        .collect();
                    check(
                        &mut integ,
                        &mut stage,
                        &since,
                        &|k| !stayed(k),
                        &format!("window {window}, shift {shift:?}, entered cells, push {n}"),
                    );
                }
            }
            assert_eq!(
                integ
                    .recentre(integ.centre_m().0 + 0.1, integ.centre_m().1)
                    .unwrap(),
                (0, 0)
            );
            // A shift beyond the grid empties it; the scans pushed after it are the whole window.
            integ.recentre(1e6, 0.0).unwrap();
            assert!(integ.mean_db().iter().all(|v| v.is_nan()));
            integ.recentre(0.0, 0.0).unwrap();
            for n in 1..=window + 1 {
                integ.push(&scans[n - 1]).unwrap();
                let set: Vec<&ScanImage> = scans[n.saturating_sub(window)..n].iter().collect();
                check(
                    &mut integ,
                    &mut stage,
                    &set,
                    &|_| true,
                    &format!("after emptying, push {n}"),
                );
            }
            assert!(integ.recentre(f64::NAN, 0.0).is_err());
        }
    }

    /// `push_at` (the grid follows every scan) is bit for bit `recentre` then `push`, and the
    /// window stays the from-scratch mean on the cells every scan of it could reach.
    #[test]
    fn push_at_is_recentre_then_push() {
        let window = 5;
        let (mut stage, scans) = scan_sequence(16, 99);
        let w = 72usize;
        let mut a = SlidingScanIntegrator::new(w, 0.5, window, 0.0, 0.0).unwrap();
        let mut b = a.clone();
        let (mut pa, mut pb, mut ma, mut mb) = (
            vec![0.0f32; w * w],
            vec![0.0f32; w * w],
            vec![0.0f32; w * w],
            vec![0.0f32; w * w],
        );
        let mut moved = 0i64;
        for (k, s) in scans.iter().enumerate() {
            let c = s.world_from_radar();
            let (x, y) = (c.x_m * 0.6, c.y_m * 0.6);
            let shift = a.recentre(x, y).unwrap();
            a.push(s).unwrap();
            assert_eq!(b.push_at(s, x, y).unwrap(), shift);
            moved += shift.0.abs() + shift.1.abs();
            assert_eq!(a.centre_m(), b.centre_m());
            assert!(
                a.mean_db()
                    .iter()
                    .zip(b.mean_db())
                    .all(|(u, v)| u.to_bits() == v.to_bits()),
                "push {k}"
            );
            assert_eq!(a.valid_fraction(), b.valid_fraction());
            a.power_sums_into(&mut pa).unwrap();
            b.power_sums_into(&mut pb).unwrap();
            a.mask_sums_into(&mut ma).unwrap();
            b.mask_sums_into(&mut mb).unwrap();
            assert!(pa == pb && ma == mb, "push {k}: sums differ");
        }
        assert!(moved > 20, "the grid hardly moved ({moved} cells)");
        // After `window` pushes without a move the grid is the from-scratch mean again.
        let (cx, cy) = b.centre_m();
        for scan in &scans[..window] {
            b.push_at(scan, cx, cy).unwrap();
        }
        let set: Vec<&ScanImage> = scans[..window].iter().collect();
        check(&mut b, &mut stage, &set, &|_| true, "settled");
        // Errors change nothing.
        let before = b.mean_db().to_vec();
        assert!(b.push_at(&ScanImage::new(16), 1.0, 1.0).is_err());
        assert!(b.push_at(&scans[0], f64::NAN, 1.0).is_err());
        assert_eq!(b.centre_m(), (cx, cy));
        assert_eq!(b.pushed(), 16 + window);
        assert!(
            b.mean_db()
                .iter()
                .zip(&before)
                .all(|(u, v)| u.to_bits() == v.to_bits())
        );
    }

    /// Bad input is an error naming it, and leaves the window as it was.
    #[test]
    fn bad_input_is_an_error() {
        assert!(SlidingScanIntegrator::new(7, 0.5, 3, 0.0, 0.0).is_err());
        assert!(SlidingScanIntegrator::new(8, 0.0, 3, 0.0, 0.0).is_err());
        assert!(SlidingScanIntegrator::new(8, 0.5, 0, 0.0, 0.0).is_err());
        assert!(SlidingScanIntegrator::new(8, 0.5, 256, 0.0, 0.0).is_err());
        assert!(SlidingScanIntegrator::new(8, 0.5, 255, 0.0, 0.0).is_ok());
        assert!(SlidingScanIntegrator::new(8, 0.5, 3, f64::NAN, 0.0).is_err());
        let (_, scans) = scan_sequence(1, 99);
        let mut integ = SlidingScanIntegrator::new(72, 0.5, 3, 0.0, 0.0).unwrap();
        integ.push(&scans[0]).unwrap();
        let before = integ.mean_db().to_vec();
        let e = integ.push(&ScanImage::new(16)).unwrap_err().to_string();
        assert!(e.contains("scan"), "{e}");
        let e = integ
            .push(&scans[0].moved(Pose2::new(f64::INFINITY, 0.0, 0.0)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("world_from_image"), "{e}");
        assert_eq!(integ.scans(), 1);
        assert!(
            integ
                .mean_db()
                .iter()
                .zip(&before)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        assert!(integ.mask_sums_into(&mut [0.0; 3]).is_err());
        assert!(integ.power_sums_into(&mut [0.0; 3]).is_err());
    }
}
