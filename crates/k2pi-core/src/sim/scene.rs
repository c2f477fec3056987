//! The simulated scene: point scatterers drawn once from a scenario and a seed.
//!
//! - Ground clutter: weak scatterers uniform in each clutter rectangle, at z = 0, each
//!   with an exponentially distributed RCS of mean σ0/density (so the clutter power per
//!   m² is σ0 and a resolution cell holding many of them has Rayleigh amplitude).
//! - Walls and buildings: a dense line of scatterers (one per `spacing_m`, jittered
//!   along the wall and ±3 cm across it), exponential RCS of mean `rcs_per_m·spacing`,
//!   heights uniform in [0.3, min(height, 5)] m; the wall segments also occlude.
//! - Trees: clusters of scatterers uniform in a disc, heights in [2, height] m.
//! - Parked cars: 10 scatterers on the outline (the 4 corners carry half the RCS).
//! - Poles and road signs: one stable strong point reflector each (fixed RCS).
//! - Moving objects (cars, pedestrians): scatterers in the object's frame carried along
//!   a polyline at constant speed; their velocity enters the Doppler.
//!
//! Every scatterer has a uniform random phase φ_i (constant). Layout: structure of
//! arrays, so that the per-azimuth beam test streams through memory.

use super::scenario::{MoverKind, MoverSpec, Scenario};
use crate::pose::wrap_angle;
use crate::rng::Rng;
use std::f64::consts::{FRAC_PI_2, TAU};

/// Static point scatterers, structure of arrays.
#[derive(Debug, Clone, Default)]
pub struct Scatterers {
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub z_m: Vec<f64>,
    pub rcs_m2: Vec<f64>,
    pub phase_rad: Vec<f64>,
}

impl Scatterers {
    /// Number of scatterers.
    pub fn len(&self) -> usize {
        self.x_m.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.x_m.is_empty()
    }

    pub fn push(&mut self, x_m: f64, y_m: f64, z_m: f64, rcs_m2: f64, phase_rad: f64) {
        self.x_m.push(x_m);
        self.y_m.push(y_m);
        self.z_m.push(z_m);
        self.rcs_m2.push(rcs_m2);
        self.phase_rad.push(phase_rad);
    }

    pub fn clear(&mut self) {
        self.x_m.clear();
        self.y_m.clear();
        self.z_m.clear();
        self.rcs_m2.clear();
        self.phase_rad.clear();
    }
}

/// Static scatterers sorted into square cells, so that a beam visits only the cells
/// its wedge covers (counting sort; each cell's scatterers are contiguous).
#[derive(Debug, Clone, Default)]
pub struct CellIndex {
    x0_m: f64,
    y0_m: f64,
    cell_m: f64,
    nx: usize,
    ny: usize,
    /// Cell c holds points `start[c]..start[c + 1]`.
    start: Vec<usize>,
    /// The scatterers in cell order.
    pub points: Scatterers,
}

impl CellIndex {
    /// Indexes `sc` with square cells of `cell_m` metres.
    pub fn new(sc: &Scatterers, cell_m: f64) -> Self {
        let n = sc.len();
        if n == 0 {
            return Self { cell_m, nx: 0, ny: 0, start: vec![0], ..Self::default() };
        }
        let fold = |v: &[f64], f: fn(f64, f64) -> f64, init: f64| v.iter().copied().fold(init, f);
        let (x0, x1) = (fold(&sc.x_m, f64::min, f64::INFINITY), fold(&sc.x_m, f64::max, f64::NEG_INFINITY));
        let (y0, y1) = (fold(&sc.y_m, f64::min, f64::INFINITY), fold(&sc.y_m, f64::max, f64::NEG_INFINITY));
        let nx = (((x1 - x0) / cell_m).floor() as usize + 1).max(1);
        let ny = (((y1 - y0) / cell_m).floor() as usize + 1).max(1);
        let cell_of = |i: usize| {
            let ix = (((sc.x_m[i] - x0) / cell_m) as usize).min(nx - 1);
            let iy = (((sc.y_m[i] - y0) / cell_m) as usize).min(ny - 1);
            iy * nx + ix
        };
        let mut start = vec![0usize; nx * ny + 1];
        for i in 0..n {
            start[cell_of(i) + 1] += 1;
        }
        for c in 0..nx * ny {
            start[c + 1] += start[c];
        }
        let mut next = start.clone();
        let mut order = vec![0usize; n];
        for i in 0..n {
            let c = cell_of(i);
            order[next[c]] = i;
            next[c] += 1;
        }
        let mut points = Scatterers::default();
        for &i in &order {
            points.push(sc.x_m[i], sc.y_m[i], sc.z_m[i], sc.rcs_m2[i], sc.phase_rad[i]);
        }
        Self { x0_m: x0, y0_m: y0, cell_m, nx, ny, start, points }
    }

    /// Cell size (m).
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// Calls `f(range of point indices, cell centre x, cell centre y)` for every cell
    /// that overlaps the axis-aligned box [x_lo, x_hi] × [y_lo, y_hi].
    pub fn for_cells_in_box(&self, x_lo: f64, x_hi: f64, y_lo: f64, y_hi: f64, mut f: impl FnMut(std::ops::Range<usize>, f64, f64)) {
        if self.nx == 0 {
            return;
        }
        if x_hi < self.x0_m
            || y_hi < self.y0_m
            || x_lo > self.x0_m + self.nx as f64 * self.cell_m
            || y_lo > self.y0_m + self.ny as f64 * self.cell_m
        {
            return;
        }
        // Cell index of an offset from the origin, clamped to the grid.
        let to_ix = |offset_m: f64, n: usize| -> usize {
            // `as` saturates (NaN → 0), so no input can index out of the grid.
            (offset_m / self.cell_m).floor().clamp(0.0, (n - 1) as f64) as usize
        };
        let (ix0, ix1) = (to_ix(x_lo - self.x0_m, self.nx), to_ix(x_hi - self.x0_m, self.nx));
        let (iy0, iy1) = (to_ix(y_lo - self.y0_m, self.ny), to_ix(y_hi - self.y0_m, self.ny));
        for iy in iy0..=iy1 {
            let cy = self.y0_m + (iy as f64 + 0.5) * self.cell_m;
            for ix in ix0..=ix1 {
                let c = iy * self.nx + ix;
                let (a, b) = (self.start[c], self.start[c + 1]);
                if a < b {
                    f(a..b, self.x0_m + (ix as f64 + 0.5) * self.cell_m, cy);
                }
            }
        }
    }
}

/// An occluding wall segment [x0, y0, x1, y1] (m).
pub type Segment = [f64; 4];

/// One scatterer of a moving object, in the object's frame (x forward, y left).
#[derive(Debug, Clone, Copy)]
pub struct BodyScatterer {
    pub dx_m: f64,
    pub dy_m: f64,
    pub z_m: f64,
    pub rcs_m2: f64,
    pub phase_rad: f64,
}

/// A moving object: a body carried along a polyline at constant speed.
#[derive(Debug, Clone)]
pub struct Mover {
    path: Vec<[f64; 2]>,
    cum_m: Vec<f64>,
    closed: bool,
    speed_mps: f64,
    start_offset_m: f64,
    pub body: Vec<BodyScatterer>,
}

/// Position, yaw and velocity of a moving object at one instant.
#[derive(Debug, Clone, Copy)]
pub struct MoverState {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
}

impl Mover {
    fn new(spec: &MoverSpec, rng: &mut Rng) -> Self {
        let mut path = spec.waypoints.clone();
        if spec.closed {
            path.push(spec.waypoints[0]);
        }
        let mut cum_m = vec![0.0];
        for w in path.windows(2) {
            let l = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
            let last = cum_m.last().copied().unwrap_or(0.0);
            cum_m.push(last + l);
        }
        let body = match spec.kind {
            MoverKind::Pedestrian => vec![BodyScatterer {
                dx_m: 0.0,
                dy_m: 0.0,
                z_m: 1.2,
                rcs_m2: spec.rcs_m2,
                phase_rad: rng.uniform() * TAU,
            }],
            MoverKind::Car => car_body(4.5, 1.8, spec.rcs_m2, rng),
        };
        Self {
            path,
            cum_m,
            closed: spec.closed,
            speed_mps: spec.speed_mps,
            start_offset_m: spec.start_offset_m,
            body,
        }
    }

    /// The object's state at time `t_s`: closed paths loop, open ones go back and forth.
    pub fn state(&self, t_s: f64) -> MoverState {
        let total = self.cum_m.last().copied().unwrap_or(0.0);
        if total <= 0.0 || self.path.len() < 2 {
            let p = self.path.first().copied().unwrap_or([0.0, 0.0]);
            return MoverState { x_m: p[0], y_m: p[1], yaw_rad: 0.0, vx_mps: 0.0, vy_mps: 0.0 };
        }
        let u_raw = self.start_offset_m + self.speed_mps * t_s;
        let (u, forward) = if self.closed {
            (u_raw.rem_euclid(total), true)
        } else {
            let w = u_raw.rem_euclid(2.0 * total);
            if w <= total { (w, true) } else { (2.0 * total - w, false) }
        };
        let i = self.cum_m.partition_point(|&c| c <= u).clamp(1, self.path.len() - 1) - 1;
        let (a, b) = (self.path[i], self.path[i + 1]);
        let l = (self.cum_m[i + 1] - self.cum_m[i]).max(1e-12);
        let f = ((u - self.cum_m[i]) / l).clamp(0.0, 1.0);
        let (dx, dy) = ((b[0] - a[0]) / l, (b[1] - a[1]) / l);
        let sgn = if forward { 1.0 } else { -1.0 };
        MoverState {
            x_m: a[0] + f * (b[0] - a[0]),
            y_m: a[1] + f * (b[1] - a[1]),
            yaw_rad: (sgn * dy).atan2(sgn * dx),
            vx_mps: sgn * dx * self.speed_mps,
            vy_mps: sgn * dy * self.speed_mps,
        }
    }
}

fn exponential(rng: &mut Rng, mean: f64) -> f64 {
    -mean * (1.0 - rng.uniform()).ln()
}

/// Ten scatterers on a car's outline (x forward, y left); corners carry half the RCS.
fn car_body(length_m: f64, width_m: f64, rcs_m2: f64, rng: &mut Rng) -> Vec<BodyScatterer> {
    let (hl, hw) = (length_m / 2.0, width_m / 2.0);
    let corners = [(hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw)];
    let sides = [(0.0, hw), (0.0, -hw), (hl * 0.5, hw), (hl * 0.5, -hw), (hl, 0.0), (-hl, 0.0)];
    let mut out = Vec::with_capacity(10);
    for &(dx, dy) in &corners {
        out.push(BodyScatterer { dx_m: dx, dy_m: dy, z_m: 0.7, rcs_m2: rcs_m2 * 0.5 / 4.0, phase_rad: rng.uniform() * TAU });
    }
    for &(dx, dy) in &sides {
        out.push(BodyScatterer { dx_m: dx, dy_m: dy, z_m: 0.9, rcs_m2: rcs_m2 * 0.5 / 6.0, phase_rad: rng.uniform() * TAU });
    }
    out
}

/// The whole scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Every static scatterer.
    pub scatterers: Scatterers,
    /// Occluding wall segments.
    pub walls: Vec<Segment>,
    /// Moving objects.
    pub movers: Vec<Mover>,
    /// The static scatterers sorted into cells (what the beam searches).
    pub index: CellIndex,
}

/// Cell size of the scene's [`CellIndex`] (m).
pub const CELL_M: f64 = 8.0;

impl Scene {
    /// Draws the scene of `scenario` from `rng` (one fork per component).
    pub fn new(scenario: &Scenario, rng: &Rng) -> Self {
        let mut sc = Scatterers::default();
        let mut walls = Vec::new();

        let mut r = rng.fork(10);
        for c in &scenario.clutter {
            let [x0, y0, x1, y1] = c.area_m;
            let n = ((x1 - x0) * (y1 - y0) * c.density_per_m2).round() as usize;
            if n == 0 {
                continue;
            }
            let mean_rcs = c.sigma0_m2_per_m2 / c.density_per_m2;
            for _ in 0..n {
                let x = r.uniform_range(x0, x1);
                let y = r.uniform_range(y0, y1);
                let rcs = exponential(&mut r, mean_rcs);
                sc.push(x, y, 0.0, rcs, r.uniform() * TAU);
            }
        }

        let mut r = rng.fork(11);
        for w in &scenario.walls {
            let n = w.points.len();
            let n_seg = if w.closed { n } else { n - 1 };
            for k in 0..n_seg {
                let (a, b) = (w.points[k], w.points[(k + 1) % n]);
                if w.occludes {
                    walls.push([a[0], a[1], b[0], b[1]]);
                }
                let len = (b[0] - a[0]).hypot(b[1] - a[1]);
                if len <= 0.0 {
                    continue;
                }
                let m = (len / w.spacing_m).ceil().max(1.0) as usize;
                let step = len / m as f64;
                let (ux, uy) = ((b[0] - a[0]) / len, (b[1] - a[1]) / len);
                let zmax = w.height_m.min(5.0).max(0.3);
                for j in 0..m {
                    let along = (j as f64 + r.uniform()) * step;
                    let across = r.uniform_range(-0.03, 0.03);
                    let x = a[0] + ux * along - uy * across;
                    let y = a[1] + uy * along + ux * across;
                    let z = r.uniform_range(0.3, zmax.max(0.31));
                    let rcs = exponential(&mut r, w.rcs_per_m * step);
                    sc.push(x, y, z, rcs, r.uniform() * TAU);
                }
            }
        }

        let mut r = rng.fork(12);
        for t in &scenario.trees {
            for p in &t.positions {
                let mean = t.rcs_m2 / t.scatterers as f64;
                for _ in 0..t.scatterers {
                    let rad = t.radius_m * r.uniform().sqrt();
                    let ang = r.uniform() * TAU;
                    let z = r.uniform_range(2.0f64.min(t.height_m), t.height_m);
                    let rcs = exponential(&mut r, mean);
                    sc.push(p[0] + rad * ang.cos(), p[1] + rad * ang.sin(), z, rcs, r.uniform() * TAU);
                }
            }
        }

        let mut r = rng.fork(13);
        for c in &scenario.cars {
            for pl in &c.placements {
                let yaw = FRAC_PI_2 - pl[2].to_radians();
                let (s, co) = yaw.sin_cos();
                for b in car_body(c.length_m, c.width_m, c.rcs_m2, &mut r) {
                    sc.push(pl[0] + co * b.dx_m - s * b.dy_m, pl[1] + s * b.dx_m + co * b.dy_m, b.z_m, b.rcs_m2, b.phase_rad);
                }
            }
        }

        let mut r = rng.fork(14);
        for p in &scenario.points {
            for q in &p.positions {
                sc.push(q[0], q[1], p.height_m, p.rcs_m2, r.uniform() * TAU);
            }
        }

        let mut r = rng.fork(15);
        let movers = scenario.movers.iter().map(|m| Mover::new(m, &mut r)).collect();
        let index = CellIndex::new(&sc, CELL_M);
        Self { scatterers: sc, walls, movers, index }
    }
}

/// Distance from a point to a segment (m).
pub fn point_segment_distance(px: f64, py: f64, s: &Segment) -> f64 {
    let (dx, dy) = (s[2] - s[0], s[3] - s[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 { (((px - s[0]) * dx + (py - s[1]) * dy) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (px - s[0] - t * dx).hypot(py - s[1] - t * dy)
}

/// Body-frame point to world frame for a mover state.
pub fn body_to_world(st: &MoverState, b: &BodyScatterer) -> (f64, f64) {
    let (s, c) = wrap_angle(st.yaw_rad).sin_cos();
    (st.x_m + c * b.dx_m - s * b.dy_m, st.y_m + s * b.dx_m + c * b.dy_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clutter_count_and_mean_rcs() {
        let s = Scenario::from_toml_str(
            "[[clutter]]\narea_m = [0, 0, 100, 100]\ndensity_per_m2 = 2\nsigma0_m2_per_m2 = 0.02\n[trajectory]\nwaypoints = [[0,0]]\n",
        )
        .unwrap();
        let scene = Scene::new(&s, &Rng::new(5));
        assert_eq!(scene.scatterers.len(), 20000);
        let total: f64 = scene.scatterers.rcs_m2.iter().sum();
        assert!((total / 1e4 - 0.02).abs() < 0.001, "{}", total / 1e4);
    }

    #[test]
    fn cell_index_keeps_every_point_once() {
        let mut sc = Scatterers::default();
        let mut r = Rng::new(2);
        for _ in 0..1000 {
            sc.push(r.uniform_range(-50.0, 70.0), r.uniform_range(10.0, 40.0), 0.0, 1.0, r.uniform());
        }
        let idx = CellIndex::new(&sc, 8.0);
        let mut seen = 0;
        idx.for_cells_in_box(-1e9, 1e9, -1e9, 1e9, |rg, cx, cy| {
            for i in rg {
                assert!((idx.points.x_m[i] - cx).abs() <= 4.0 + 1e-9 || idx.points.x_m[i] >= 70.0 - 8.0);
                assert!((idx.points.y_m[i] - cy).abs() <= 4.0 + 1e-9 || idx.points.y_m[i] >= 40.0 - 8.0);
                seen += 1;
            }
        });
        assert_eq!(seen, 1000);
        let mut part = 0;
        idx.for_cells_in_box(0.0, 10.0, 0.0, 100.0, |rg, _, _| part += rg.len());
        let inside = (0..1000).filter(|&i| sc.x_m[i] >= 0.0 && sc.x_m[i] <= 10.0).count();
        let near = (0..1000).filter(|&i| sc.x_m[i] >= -8.0 && sc.x_m[i] <= 18.0).count();
        assert!(part >= inside && part <= near, "{inside} <= {part} <= {near}");
    }

    #[test]
    fn mover_goes_back_and_forth() {
        let spec = MoverSpec {
            kind: MoverKind::Pedestrian,
            waypoints: vec![[0.0, 0.0], [10.0, 0.0]],
            speed_mps: 1.0,
            closed: false,
            rcs_m2: 1.0,
            start_offset_m: 0.0,
        };
        let m = Mover::new(&spec, &mut Rng::new(1));
        let a = m.state(5.0);
        assert!((a.x_m - 5.0).abs() < 1e-12 && a.vx_mps == 1.0);
        let b = m.state(15.0);
        assert!((b.x_m - 5.0).abs() < 1e-12 && b.vx_mps == -1.0);
    }
}
